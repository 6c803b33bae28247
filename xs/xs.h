// xs/xs.h — SHASTRA's machine-independent graphics layer (the paper's XS library).
//
// For now: an RGBA8 canvas with a depth plane, and image files. Later the X11 window backend and
// the OSMesa off-screen backend draw into the same Canvas. xs/ knows nothing of volumes or the
// network. Nothing here is shared between threads; a Canvas is a plain value.
#ifndef SHASTRA_XS_XS_H_
#define SHASTRA_XS_XS_H_

#include <cstdint>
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

// Writes the canvas as an 8-bit PNG; with alpha=false the alpha channel is dropped (RGB).
Status WritePng(const Canvas& canvas, const std::string& path, bool alpha);
// Writes a 16-bit greyscale PNG of `values` (width*height, row 0 at the top).
Status WritePng16(const std::vector<uint16_t>& values, int width, int height,
                  const std::string& path);
// Reads an 8-bit RGB or RGBA PNG (any colour type libpng can convert) into a canvas.
Result<Canvas> ReadPng(const std::string& path);

}  // namespace shastra::xs

#endif  // SHASTRA_XS_XS_H_
