// xs/xs.h — SHASTRA's machine-independent graphics layer (the paper's XS library).
//
// An RGBA8 canvas with a depth plane that everything draws into; 2D overlay primitives; image
// files; and the window backend (Surface) that shows a canvas in an X window and reads a
// window back (screenshots). POLY draws only through XS: it never calls Xlib itself. xs/ knows
// nothing of volumes or the network. Nothing here is shared between threads, except that
// RenderMesh may be called from any thread (its one GL context serves one call at a time).
#ifndef SHASTRA_XS_XS_H_
#define SHASTRA_XS_XS_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"

namespace shastra::xs {

// Straight (not premultiplied) 8-bit RGBA pixels, row 0 at the top, plus one float depth per pixel.
struct Canvas {
  int width = 0, height = 0;
  std::vector<uint8_t> rgba;   // 4 * width * height
  std::vector<float> depth;    // width * height, or empty when there is no depth plane

  Canvas() = default;
  Canvas(int w, int h) : width(w), height(h), rgba(static_cast<size_t>(w) * h * 4, 0) {}
  uint8_t* pixel(int x, int y) { return &rgba[(static_cast<size_t>(y) * width + x) * 4]; }
  const uint8_t* pixel(int x, int y) const { return &rgba[(static_cast<size_t>(y) * width + x) * 4]; }
};

// Draws the outline of a rectangle (clipped to the canvas), and blends a tint into its inside.
void DrawRectOutline(Canvas* canvas, int x, int y, int w, int h, const uint8_t rgb[3]);
void TintRect(Canvas* canvas, int x, int y, int w, int h, const uint8_t rgb[3], float amount);

// Overlay primitives (clipped to the canvas): a line (Bresenham), a filled rectangle, and a
// marker (a cross in a circle of radius r) such as a telepointer.
void DrawLine(Canvas* canvas, int x0, int y0, int x1, int y1, const uint8_t rgb[3]);
void FillRect(Canvas* canvas, int x, int y, int w, int h, const uint8_t rgb[3]);
void DrawMarker(Canvas* canvas, int x, int y, int r, const uint8_t rgb[3]);

// Shows canvases in an X window and reads windows back. The display and window are the X
// ones of the toolkit's widget (XtDisplay, XtWindow), passed opaquely; Surface does the Xlib.
// The display must outlive the Surface.
//
// Present puts images through MIT-SHM shared memory when the server has the extension, is
// reached on a local (Unix) socket and attaches the segment; else, and always when the
// environment variable SHASTRA_NO_SHM is set (to anything but "" or "0") at Attach, through a
// plain XImage sent over the connection. Both give the same pixels. A segment that cannot be made
// or attached (BadAccess is caught, not fatal) turns shared memory off for that Surface for good.
// The first Present of the process says on stderr which path it takes, as the log line
// "xs: MIT-SHM on" or "xs: MIT-SHM off (why)", and says it again only when that changes.
class Surface {
 public:
  static Result<std::unique_ptr<Surface>> Attach(void* display, unsigned long window);
  ~Surface();
  Surface(const Surface&) = delete;
  Surface& operator=(const Surface&) = delete;
  // Draws the canvas at (x, y) of the window (alpha ignored: composite first). Through shared
  // memory it returns once the server has copied the pixels (a round trip); the segment is kept
  // for the next canvas of the same size and made again for another size.
  Status Present(const Canvas& canvas, int x = 0, int y = 0);
  // Whether the last Present went through MIT-SHM (false before the first).
  bool shared_memory() const;
  // The window's pixels in (x, y, w, h), as the X server has them.
  Result<Canvas> Capture(int x, int y, int w, int h);
  // A line of text with its baseline at (x, y), in the server's default font (overlay labels).
  void DrawText(int x, int y, const std::string& text, const uint8_t rgb[3]);

 private:
  struct Impl;
  explicit Surface(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Waits until the X server has done every request sent so far (and queued its events): what a
// caller needs before reading back a window it just changed.
void Sync(void* display);

// Sends a mouse drag to an X window through the X server, as a user's would arrive (scripts
// and tests drive the GUI's mouse bindings with it): button 1..3 pressed at (x0, y0), `steps`
// motions on the straight line to (x1, y1), and the release there; Shift held when `shift`.
// The events are queued when this returns (XSync); the toolkit's loop then dispatches them.
Status SendDrag(void* display, unsigned long window, int x0, int y0, int x1, int y1, int button, bool shift, int steps);

// The OSMesa off-screen 3D backend: triangle meshes with depth and a headlight, through a camera
// given as the ray caster's (eye, frame, image-plane half extents), so that a mesh and a volume
// rendering of the same view line up. Positions and normals are in that camera's world frame.
struct MeshCamera {
  double eye[3], forward[3], right[3], up[3];
  bool orthographic = false;
  double half_width = 1, half_height = 1;  // of the image plane at distance 1, or in world units
  double near = 0.1, far = 1000;
  int width = 0, height = 0;
};
// A depth plane's "nothing drawn" (the same value as the ray caster's kNoDepth).
constexpr float kNoDepth = 3.0e38f;
// Renders into a canvas (opaque background where nothing is drawn); depth holds each pixel's
// distance along `forward` (kNoDepth where nothing was drawn).
Result<Canvas> RenderMesh(const std::vector<float>& positions, const std::vector<float>& normals,
                          const std::vector<uint32_t>& indices, const MeshCamera& camera, const uint8_t rgb[3],
                          const uint8_t background[3]);

// Whether `path` may be written as a PNG: a name ending in another image format's extension
// (.jpg, .jpeg, .tif, .tiff, .bmp, .gif, .webp, .ppm, .pgm, any case) is refused, naming the file
// and what to do, rather than filled with PNG bytes under a misleading name.
Status CheckPngPath(const std::string& path);
// Writes the canvas as an 8-bit PNG; with alpha=false the alpha channel is dropped (RGB). Both
// writers refuse a path CheckPngPath refuses.
Status WritePng(const Canvas& canvas, const std::string& path, bool alpha);
// Writes a 16-bit greyscale PNG of `values` (width*height, row 0 at the top).
Status WritePng16(const std::vector<uint16_t>& values, int width, int height,
                  const std::string& path);
// Reads an 8-bit RGB or RGBA PNG (any colour type libpng can convert) into a canvas.
Result<Canvas> ReadPng(const std::string& path);

}  // namespace shastra::xs

#endif  // SHASTRA_XS_XS_H_
