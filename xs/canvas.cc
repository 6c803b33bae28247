// XS's 2D overlay primitives on a Canvas (xs/xs.h): clipped to the canvas, opaque RGB.
#include <algorithm>
#include <cstdlib>
#include <utility>

#include "xs/xs.h"

namespace shastra::xs {

namespace {

void Put(Canvas* c, int x, int y, const uint8_t rgb[3]) {
  if (x < 0 || y < 0 || x >= c->width || y >= c->height) return;
  uint8_t* p = c->pixel(x, y);
  p[0] = rgb[0], p[1] = rgb[1], p[2] = rgb[2], p[3] = 255;
}

}  // namespace

void DrawRectOutline(Canvas* c, int x, int y, int w, int h, const uint8_t rgb[3]) {
  for (int i = x; i < x + w; ++i) Put(c, i, y, rgb), Put(c, i, y + h - 1, rgb);
  for (int j = y; j < y + h; ++j) Put(c, x, j, rgb), Put(c, x + w - 1, j, rgb);
}

void TintRect(Canvas* c, int x, int y, int w, int h, const uint8_t rgb[3], float amount) {
  int x0 = std::max(0, x), y0 = std::max(0, y);
  int x1 = std::min(c->width, x + w), y1 = std::min(c->height, y + h);
  for (int j = y0; j < y1; ++j) {
    for (int i = x0; i < x1; ++i) {
      uint8_t* p = c->pixel(i, j);
      for (int k = 0; k < 3; ++k) {
        p[k] = static_cast<uint8_t>(p[k] * (1 - amount) + rgb[k] * amount + 0.5f);
      }
      p[3] = 255;
    }
  }
}

void DrawLine(Canvas* c, int x0, int y0, int x1, int y1, const uint8_t rgb[3]) {
  const int dx = std::abs(x1 - x0), sx = x0 < x1 ? 1 : -1;
  const int dy = -std::abs(y1 - y0), sy = y0 < y1 ? 1 : -1;
  int err = dx + dy;
  for (int guard = 0; guard < 1 << 16; ++guard) {
    Put(c, x0, y0, rgb);
    if (x0 == x1 && y0 == y1) break;
    const int e2 = 2 * err;
    if (e2 >= dy) err += dy, x0 += sx;
    if (e2 <= dx) err += dx, y0 += sy;
  }
}

void FillRect(Canvas* c, int x, int y, int w, int h, const uint8_t rgb[3]) {
  for (int yy = std::max(0, y); yy < std::min(c->height, y + h); ++yy)
    for (int xx = std::max(0, x); xx < std::min(c->width, x + w); ++xx) Put(c, xx, yy, rgb);
}

void DrawMarker(Canvas* c, int x, int y, int r, const uint8_t rgb[3]) {
  DrawLine(c, x - r, y, x + r, y, rgb);
  DrawLine(c, x, y - r, x, y + r, rgb);
  // The circle by the midpoint algorithm.
  int px = r, py = 0, err = 1 - r;
  while (px >= py) {
    for (auto [ox, oy] : {std::pair{px, py}, {py, px}, {-py, px}, {-px, py}, {-px, -py}, {-py, -px}, {py, -px}, {px, -py}}) {
      Put(c, x + ox, y + oy, rgb);
    }
    ++py;
    if (err < 0) {
      err += 2 * py + 1;
    } else {
      --px;
      err += 2 * (py - px) + 1;
    }
  }
}

}  // namespace shastra::xs
