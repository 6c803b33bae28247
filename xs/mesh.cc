// XS's OSMesa backend (xs/xs.h: RenderMesh): meshes drawn off screen with the ray caster's camera.
#include <GL/gl.h>
#include <GL/osmesa.h>

#include <mutex>

#include "xs/xs.h"

namespace shastra::xs {

Result<Canvas> RenderMesh(const std::vector<float>& positions, const std::vector<float>& normals,
                          const std::vector<uint32_t>& indices, const MeshCamera& cam, const uint8_t rgb[3],
                          const uint8_t background[3]) {
  if (cam.width < 1 || cam.height < 1 || cam.width > 16384 || cam.height > 16384) {
    return InvalidArgument("xs: mesh image size " + std::to_string(cam.width) + "x" + std::to_string(cam.height) +
                           " is outside 1..16384 on a side; ask for a smaller view");
  }
  if (normals.size() != positions.size()) {
    return InvalidArgument("xs: " + std::to_string(positions.size()) + " position and " + std::to_string(normals.size()) +
                           " normal components: a mesh needs one normal per vertex");
  }
  // One GL context for the process, made once and used by one call at a time (OSMesa makes it
  // current for the calling thread, on this call's buffer). Every state a frame uses is set below.
  static std::mutex mu;
  static OSMesaContext ctx = nullptr;
  std::lock_guard<std::mutex> lock(mu);
  if (!ctx) ctx = OSMesaCreateContextExt(OSMESA_RGBA, 24, 0, 0, nullptr);
  if (!ctx) return Internal("xs: OSMesa could not create a GL context (libosmesa6 missing or broken? run scripts/deps.sh)");
  std::vector<uint8_t> buffer(static_cast<size_t>(cam.width) * cam.height * 4);
  if (!OSMesaMakeCurrent(ctx, buffer.data(), GL_UNSIGNED_BYTE, cam.width, cam.height)) {
    return Internal("xs: OSMesa could not bind a " + std::to_string(cam.width) + "x" + std::to_string(cam.height) + " image (out of memory?); try a smaller view");
  }
  glViewport(0, 0, cam.width, cam.height);
  glClearColor(background[0] / 255.0f, background[1] / 255.0f, background[2] / 255.0f, 1);
  glClearDepth(1);
  glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  glMatrixMode(GL_PROJECTION);
  glLoadIdentity();
  const double n = cam.near, f = cam.far;
  if (cam.orthographic) {
    glOrtho(-cam.half_width, cam.half_width, -cam.half_height, cam.half_height, n, f);
  } else {
    glFrustum(-cam.half_width * n, cam.half_width * n, -cam.half_height * n, cam.half_height * n, n, f);
  }
  glMatrixMode(GL_MODELVIEW);
  glLoadIdentity();
  // A headlight at the eye, set before the view transform (eye coordinates).
  const GLfloat light_pos[4] = {0, 0, 0, 1}, white[4] = {0.9f, 0.9f, 0.9f, 1}, ambient[4] = {0.2f, 0.2f, 0.2f, 1};
  glLightfv(GL_LIGHT0, GL_POSITION, light_pos);
  glLightfv(GL_LIGHT0, GL_DIFFUSE, white);
  glLightfv(GL_LIGHT0, GL_AMBIENT, ambient);
  glLightModeli(GL_LIGHT_MODEL_TWO_SIDE, GL_TRUE);
  // The view: rows right, up, -forward; then the eye to the origin.
  const GLdouble m[16] = {cam.right[0], cam.up[0], -cam.forward[0], 0, cam.right[1], cam.up[1], -cam.forward[1], 0,
                          cam.right[2], cam.up[2], -cam.forward[2], 0, 0, 0, 0, 1};
  glMultMatrixd(m);
  glTranslated(-cam.eye[0], -cam.eye[1], -cam.eye[2]);
  glEnable(GL_DEPTH_TEST);
  glEnable(GL_LIGHTING);
  glEnable(GL_LIGHT0);
  glEnable(GL_NORMALIZE);
  glEnable(GL_COLOR_MATERIAL);
  glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE);
  glColor3ub(rgb[0], rgb[1], rgb[2]);
  glEnableClientState(GL_VERTEX_ARRAY);
  glEnableClientState(GL_NORMAL_ARRAY);
  glVertexPointer(3, GL_FLOAT, 0, positions.data());
  glNormalPointer(GL_FLOAT, 0, normals.data());
  glDrawElements(GL_TRIANGLES, static_cast<GLsizei>(indices.size()), GL_UNSIGNED_INT, indices.data());
  glFinish();
  std::vector<GLfloat> depth(static_cast<size_t>(cam.width) * cam.height);
  glReadPixels(0, 0, cam.width, cam.height, GL_DEPTH_COMPONENT, GL_FLOAT, depth.data());
  // GL's rows run bottom up; the canvas's top down.
  Canvas c(cam.width, cam.height);
  c.depth.assign(static_cast<size_t>(cam.width) * cam.height, kNoDepth);
  for (int y = 0; y < cam.height; ++y) {
    const size_t src = static_cast<size_t>(cam.height - 1 - y) * cam.width;
    std::copy(&buffer[src * 4], &buffer[(src + cam.width) * 4], &c.rgba[static_cast<size_t>(y) * cam.width * 4]);
    for (int x = 0; x < cam.width; ++x) {
      const double d = depth[src + x];
      if (d >= 1.0) continue;
      const double z_ndc = 2 * d - 1;
      c.depth[static_cast<size_t>(y) * cam.width + x] =
          static_cast<float>(cam.orthographic ? n + (z_ndc + 1) / 2 * (f - n) : 2 * f * n / (f + n - z_ndc * (f - n)));
    }
  }
  return c;
}

}  // namespace shastra::xs
