// XS's X11 backend (xs/xs.h: Surface).
#include <X11/Xlib.h>
#include <X11/Xutil.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <algorithm>
#include <cstdlib>

#include "xs/xs.h"

namespace shastra::xs {

namespace {

// Position of the lowest set bit and the width of a mask (for TrueColor visuals).
void MaskShift(unsigned long mask, int* shift, int* bits) {
  *shift = 0, *bits = 0;
  if (!mask) return;
  while (!(mask & 1)) mask >>= 1, ++*shift;
  while (mask & 1) mask >>= 1, ++*bits;
}

}  // namespace

struct Surface::Impl {
  Display* display = nullptr;
  ::Window window = 0;
  GC gc = nullptr;
  Visual* visual = nullptr;
  int depth = 0;
  int rs = 0, rb = 0, gs = 0, gb = 0, bs = 0, bb = 0;
  // An RGB colour as the visual's pixel value.
  unsigned long Pack(const uint8_t rgb[3]) const {
    auto scale = [](uint8_t v, int bits) { return static_cast<unsigned long>(v) >> (8 - bits); };
    return (scale(rgb[0], rb) << rs) | (scale(rgb[1], gb) << gs) | (scale(rgb[2], bb) << bs);
  }
};

Surface::Surface(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Surface::~Surface() {
  if (impl_ && impl_->gc) XFreeGC(impl_->display, impl_->gc);
}

Result<std::unique_ptr<Surface>> Surface::Attach(void* display, unsigned long window) {
  auto impl = std::make_unique<Impl>();
  impl->display = static_cast<Display*>(display);
  impl->window = window;
  XWindowAttributes attr;
  if (!impl->display || !window || !XGetWindowAttributes(impl->display, window, &attr)) {
    return InvalidArgument("xs: no such X window (the widget is not realized yet, or the display is gone)");
  }
  impl->visual = attr.visual;
  impl->depth = attr.depth;
  if (attr.visual->c_class != TrueColor || attr.depth < 15) {
    return Unsupported("xs: the X visual is not TrueColor of 15 bits or more (depth " + std::to_string(attr.depth) +
                       "); start the X server with 24-bit colour (e.g. Xvfb -screen 0 1280x1024x24)");
  }
  MaskShift(attr.visual->red_mask, &impl->rs, &impl->rb);
  MaskShift(attr.visual->green_mask, &impl->gs, &impl->gb);
  MaskShift(attr.visual->blue_mask, &impl->bs, &impl->bb);
  impl->gc = XCreateGC(impl->display, window, 0, nullptr);
  return std::unique_ptr<Surface>(new Surface(std::move(impl)));
}

Status Surface::Present(const Canvas& c, int x, int y) {
  Impl& m = *impl_;
  XImage* img = XCreateImage(m.display, m.visual, static_cast<unsigned>(m.depth), ZPixmap, 0, nullptr,
                             static_cast<unsigned>(c.width), static_cast<unsigned>(c.height), 32, 0);
  if (!img) return Internal("xs: the X server refused a " + std::to_string(c.width) + "x" + std::to_string(c.height) + " image (XCreateImage); check the display's depth");
  img->data = static_cast<char*>(std::malloc(static_cast<size_t>(img->bytes_per_line) * c.height));
  if (!img->data) {
    XDestroyImage(img);
    return Internal("xs: out of memory for a " + std::to_string(c.width) + "x" + std::to_string(c.height) + " image");
  }
  for (int yy = 0; yy < c.height; ++yy) {
    for (int xx = 0; xx < c.width; ++xx) XPutPixel(img, xx, yy, m.Pack(c.pixel(xx, yy)));
  }
  XPutImage(m.display, m.window, m.gc, img, 0, 0, x, y, static_cast<unsigned>(c.width), static_cast<unsigned>(c.height));
  XDestroyImage(img);  // frees data too
  XFlush(m.display);
  return Status::Ok();
}

void Surface::DrawText(int x, int y, const std::string& text, const uint8_t rgb[3]) {
  Impl& m = *impl_;
  XSetForeground(m.display, m.gc, m.Pack(rgb));
  XDrawString(m.display, m.window, m.gc, x, y, text.c_str(), static_cast<int>(text.size()));
  XFlush(m.display);
}

Result<Canvas> Surface::Capture(int x, int y, int w, int h) {
  Impl& m = *impl_;
  XSync(m.display, False);
  XImage* img = XGetImage(m.display, m.window, x, y, static_cast<unsigned>(w), static_cast<unsigned>(h), AllPlanes, ZPixmap);
  if (!img) return IoError("xs: XGetImage failed (is the window mapped and on screen?)");
  Canvas c(w, h);
  auto expand = [](unsigned long v, int bits) {
    return static_cast<uint8_t>(bits >= 8 ? v >> (bits - 8) : (v << (8 - bits)) | (v >> (2 * bits - 8 > 0 ? 2 * bits - 8 : 0)));
  };
  for (int yy = 0; yy < h; ++yy) {
    for (int xx = 0; xx < w; ++xx) {
      const unsigned long px = XGetPixel(img, xx, yy);
      uint8_t* p = c.pixel(xx, yy);
      p[0] = expand((px >> m.rs) & ((1ul << m.rb) - 1), m.rb);
      p[1] = expand((px >> m.gs) & ((1ul << m.gb) - 1), m.gb);
      p[2] = expand((px >> m.bs) & ((1ul << m.bb) - 1), m.bb);
      p[3] = 255;
    }
  }
  XDestroyImage(img);
  return c;
}

}  // namespace shastra::xs
