// XS's OSMesa backend (xs/xs.h: RenderMesh): meshes drawn off screen with the ray caster's camera.
// libOSMesa is loaded when the first mesh is drawn, not linked: it brings LLVM (llvmpipe), 45 MB
// resident in every process that maps it, and only POLY's iso surfaces use it — the daemons and
// the other tools never do.
#include <GL/gl.h>
#include <GL/osmesa.h>
#include <dlfcn.h>

#include <mutex>
#include <string>

#include "xs/xs.h"

namespace shastra::xs {

namespace {

#define SHASTRA_OSMESA_FUNCTIONS(X) \
  X(OSMesaCreateContextExt) X(OSMesaMakeCurrent) X(glViewport) X(glClearColor) X(glClearDepth) X(glClear) X(glMatrixMode) X(glLoadIdentity) X(glOrtho) X(glFrustum) X(glLightfv) X(glLightModeli) X(glMultMatrixd) X(glTranslated) X(glEnable) X(glColorMaterial) X(glEnableClientState) X(glVertexPointer) X(glNormalPointer) X(glDrawElements) X(glFinish) X(glReadPixels) X(glColor3ub)

// The entry points, from the library (none when it cannot be loaded: `error` says why).
struct OsMesa {
#define SHASTRA_OSMESA_POINTER(name) decltype(&::name) name = nullptr;
  SHASTRA_OSMESA_FUNCTIONS(SHASTRA_OSMESA_POINTER)
#undef SHASTRA_OSMESA_POINTER
  std::string error;
};

const OsMesa& Api() {
  static const OsMesa api = [] {
    OsMesa a;
    void* lib = nullptr;
    for (const char* name : {"libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so"}) {
      if ((lib = ::dlopen(name, RTLD_NOW | RTLD_LOCAL)) != nullptr) break;
    }
    if (!lib) {
      const char* why = ::dlerror();
      a.error = std::string("xs: cannot load libOSMesa (") + (why ? why : "not found") +
                "); install libosmesa6 (scripts/deps.sh) to draw iso surfaces";
      return a;
    }
#define SHASTRA_OSMESA_LOAD(name)                                                   \
    a.name = reinterpret_cast<decltype(a.name)>(::dlsym(lib, #name));               \
    if (!a.name && a.error.empty()) a.error = "xs: libOSMesa has no " #name "; reinstall libosmesa6 (scripts/deps.sh)";
    SHASTRA_OSMESA_FUNCTIONS(SHASTRA_OSMESA_LOAD)
#undef SHASTRA_OSMESA_LOAD
    return a;  // the library stays loaded for the process
  }();
  return api;
}

}  // namespace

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
  const OsMesa& gl = Api();
  if (!gl.error.empty()) return Unavailable(gl.error);
  if (!ctx) ctx = gl.OSMesaCreateContextExt(OSMESA_RGBA, 24, 0, 0, nullptr);
  if (!ctx) return Internal("xs: OSMesa could not create a GL context (libosmesa6 missing or broken? run scripts/deps.sh)");
  std::vector<uint8_t> buffer(static_cast<size_t>(cam.width) * cam.height * 4);
  if (!gl.OSMesaMakeCurrent(ctx, buffer.data(), GL_UNSIGNED_BYTE, cam.width, cam.height)) {
    return Internal("xs: OSMesa could not bind a " + std::to_string(cam.width) + "x" + std::to_string(cam.height) + " image (out of memory?); try a smaller view");
  }
  gl.glViewport(0, 0, cam.width, cam.height);
  gl.glClearColor(background[0] / 255.0f, background[1] / 255.0f, background[2] / 255.0f, 1);
  gl.glClearDepth(1);
  gl.glClear(GL_COLOR_BUFFER_BIT | GL_DEPTH_BUFFER_BIT);
  gl.glMatrixMode(GL_PROJECTION);
  gl.glLoadIdentity();
  const double n = cam.near, f = cam.far;
  if (cam.orthographic) {
    gl.glOrtho(-cam.half_width, cam.half_width, -cam.half_height, cam.half_height, n, f);
  } else {
    gl.glFrustum(-cam.half_width * n, cam.half_width * n, -cam.half_height * n, cam.half_height * n, n, f);
  }
  gl.glMatrixMode(GL_MODELVIEW);
  gl.glLoadIdentity();
  // A headlight at the eye, set before the view transform (eye coordinates).
  const GLfloat light_pos[4] = {0, 0, 0, 1}, white[4] = {0.9f, 0.9f, 0.9f, 1}, ambient[4] = {0.2f, 0.2f, 0.2f, 1};
  gl.glLightfv(GL_LIGHT0, GL_POSITION, light_pos);
  gl.glLightfv(GL_LIGHT0, GL_DIFFUSE, white);
  gl.glLightfv(GL_LIGHT0, GL_AMBIENT, ambient);
  gl.glLightModeli(GL_LIGHT_MODEL_TWO_SIDE, GL_TRUE);
  // The view: rows right, up, -forward; then the eye to the origin.
  const GLdouble m[16] = {cam.right[0], cam.up[0], -cam.forward[0], 0, cam.right[1], cam.up[1], -cam.forward[1], 0,
                          cam.right[2], cam.up[2], -cam.forward[2], 0, 0, 0, 0, 1};
  gl.glMultMatrixd(m);
  gl.glTranslated(-cam.eye[0], -cam.eye[1], -cam.eye[2]);
  gl.glEnable(GL_DEPTH_TEST);
  gl.glEnable(GL_LIGHTING);
  gl.glEnable(GL_LIGHT0);
  gl.glEnable(GL_NORMALIZE);
  gl.glEnable(GL_COLOR_MATERIAL);
  gl.glColorMaterial(GL_FRONT_AND_BACK, GL_AMBIENT_AND_DIFFUSE);
  gl.glColor3ub(rgb[0], rgb[1], rgb[2]);
  gl.glEnableClientState(GL_VERTEX_ARRAY);
  gl.glEnableClientState(GL_NORMAL_ARRAY);
  gl.glVertexPointer(3, GL_FLOAT, 0, positions.data());
  gl.glNormalPointer(GL_FLOAT, 0, normals.data());
  gl.glDrawElements(GL_TRIANGLES, static_cast<GLsizei>(indices.size()), GL_UNSIGNED_INT, indices.data());
  gl.glFinish();
  std::vector<GLfloat> depth(static_cast<size_t>(cam.width) * cam.height);
  gl.glReadPixels(0, 0, cam.width, cam.height, GL_DEPTH_COMPONENT, GL_FLOAT, depth.data());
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
