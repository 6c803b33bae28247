// XS's X11 backend (xs/xs.h: Surface): Xlib images, through MIT-SHM shared memory when the X
// server has the extension and shares our memory, else the plain XPutImage path.
#include <X11/Xlib.h>
#include <X11/Xutil.h>
#include <X11/extensions/XShm.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <sys/ipc.h>
#include <sys/shm.h>
#include <sys/socket.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <mutex>

#include "base/log.h"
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

// Whether the connection to the X server is a Unix-domain socket, i.e. the server runs on this
// host and can attach our segment. A TCP display, even "localhost:10", may be an ssh tunnel to
// another host, where the same segment id would name some other segment or none.
bool LocalConnection(Display* display) {
  sockaddr_storage addr{};
  socklen_t len = sizeof addr;
  return getsockname(ConnectionNumber(display), reinterpret_cast<sockaddr*>(&addr), &len) == 0 &&
         addr.ss_family == AF_UNIX;
}

// The X error code caught while TrapErrors is the handler (the handler is process-wide in Xlib,
// and Surfaces are used on one thread: see xs.h).
int g_trapped_error = 0;
int TrapErrors(Display*, XErrorEvent* event) {
  g_trapped_error = event->error_code;
  return 0;
}

// Says on stderr which path Present takes, once, and again only if that changes (a later Surface
// falling back): "xs: MIT-SHM on" or "xs: MIT-SHM off (why)".
void NotePath(const std::string& text) {
  static std::mutex mu;
  static std::string said;
  std::lock_guard<std::mutex> lock(mu);
  if (text == said) return;
  said = text;
  LogEvent("xs", "%s", text.c_str());
}

// A shared-memory XImage attached to the X server, and its segment; released in the destructor.
// The segment is marked for removal as soon as the server has attached it, so it goes away with
// the last detach even if this process dies first.
class ShmImage {
 public:
  ShmImage() = default;
  ShmImage(const ShmImage&) = delete;
  ShmImage& operator=(const ShmImage&) = delete;
  ~ShmImage() {
    if (attached_) XShmDetach(display_, &info_);
    if (image_) {
      image_->data = nullptr;  // the segment is not Xlib's to free
      XDestroyImage(image_);
    }
    if (info_.shmaddr) shmdt(info_.shmaddr);
  }

  // An image of w x h for the window's visual, or a sentence saying why not (then nothing is held).
  static std::unique_ptr<ShmImage> Create(Display* display, Visual* visual, int depth, int w, int h,
                                          std::string* why) {
    auto s = std::unique_ptr<ShmImage>(new ShmImage);
    s->display_ = display;
    s->image_ = XShmCreateImage(display, visual, static_cast<unsigned>(depth), ZPixmap, nullptr, &s->info_,
                                static_cast<unsigned>(w), static_cast<unsigned>(h));
    if (!s->image_) {
      *why = "XShmCreateImage failed";
      return nullptr;
    }
    const size_t bytes = static_cast<size_t>(s->image_->bytes_per_line) * static_cast<size_t>(h);
    s->info_.shmid = shmget(IPC_PRIVATE, bytes, IPC_CREAT | 0600);
    if (s->info_.shmid < 0) {
      *why = std::string("shmget of ") + std::to_string(bytes) + " bytes: " + std::strerror(errno);
      return nullptr;
    }
    void* at = shmat(s->info_.shmid, nullptr, 0);
    if (at == reinterpret_cast<void*>(-1)) {
      *why = std::string("shmat: ") + std::strerror(errno);
      shmctl(s->info_.shmid, IPC_RMID, nullptr);
      return nullptr;
    }
    s->info_.shmaddr = s->image_->data = static_cast<char*>(at);
    s->info_.readOnly = False;
    // A server that cannot reach the segment (another host, another user) answers BadAccess,
    // which Xlib's default handler would make fatal: catch it instead. The XSync before drains
    // errors of earlier requests to the handler they belong to.
    XSync(display, False);
    g_trapped_error = 0;
    XErrorHandler old = XSetErrorHandler(TrapErrors);
    const bool sent = XShmAttach(display, &s->info_);
    XSync(display, False);
    XSetErrorHandler(old);
    shmctl(s->info_.shmid, IPC_RMID, nullptr);  // the server has attached it, or never will
    if (!sent || g_trapped_error != 0) {
      char text[128] = "";
      if (g_trapped_error) XGetErrorText(display, g_trapped_error, text, sizeof text);
      *why = std::string("XShmAttach: the X server could not attach the segment: ") +
             (g_trapped_error ? text : "request not sent");
      return nullptr;
    }
    s->attached_ = true;
    return s;
  }

  XImage* image() const { return image_; }

 private:
  Display* display_ = nullptr;
  XShmSegmentInfo info_{};
  XImage* image_ = nullptr;
  bool attached_ = false;
};

}  // namespace

struct Surface::Impl {
  Display* display = nullptr;
  ::Window window = 0;
  GC gc = nullptr;
  Visual* visual = nullptr;
  int depth = 0;
  int rs = 0, rb = 0, gs = 0, gb = 0, bs = 0, bb = 0;
  // Each 8-bit channel value as its part of a pixel value (the visual's masks), for Pack.
  uint32_t red[256] = {}, green[256] = {}, blue[256] = {};
  // MIT-SHM: tried until it fails once (then `shm_off` says why, and Present stays plain).
  std::string shm_off;
  std::unique_ptr<ShmImage> shm;
  bool last_shared = false;  // the last Present went through `shm`
  int noted = -1;            // last_shared as NotePath was last told it (-1: not yet)

  // An RGB colour as the visual's pixel value.
  uint32_t Pack(const uint8_t rgb[3]) const { return red[rgb[0]] | green[rgb[1]] | blue[rgb[2]]; }

  // Writes the canvas's pixels into img (of the canvas's size). A 32-bit pixel layout, the usual
  // one of 24- and 32-bit TrueColor, is written a word at a time in the image's byte order, as
  // XPutPixel would (so the bytes are the same); any other layout goes through XPutPixel.
  void Fill(const Canvas& c, XImage* img) const {
    if (img->format == ZPixmap && img->bits_per_pixel == 32) {
      const bool swap = (img->byte_order == LSBFirst) != (std::endian::native == std::endian::little);
      for (int y = 0; y < c.height; ++y) {
        const uint8_t* src = c.pixel(0, y);
        char* row = img->data + static_cast<size_t>(y) * static_cast<size_t>(img->bytes_per_line);
        for (int x = 0; x < c.width; ++x, src += 4) {
          uint32_t v = Pack(src);
          if (swap) v = __builtin_bswap32(v);
          std::memcpy(row + 4 * static_cast<size_t>(x), &v, 4);
        }
      }
      return;
    }
    for (int y = 0; y < c.height; ++y) {
      for (int x = 0; x < c.width; ++x) XPutPixel(img, x, y, Pack(c.pixel(x, y)));
    }
  }

  // Puts the canvas through a shared-memory image, made or remade for its size. False when MIT-SHM
  // is off, or has just failed (and is then off for good, `shm_off` saying why).
  bool PresentShared(const Canvas& c, int x, int y) {
    if (!shm_off.empty()) return false;
    if (!shm || shm->image()->width != c.width || shm->image()->height != c.height) {
      shm.reset();
      std::string why;
      shm = ShmImage::Create(display, visual, depth, c.width, c.height, &why);
      if (!shm) {
        shm_off = why;
        return false;
      }
    }
    // The XSync of the last Present means the server is done reading the segment: rewrite it.
    Fill(c, shm->image());
    XShmPutImage(display, window, gc, shm->image(), 0, 0, x, y, static_cast<unsigned>(c.width),
                 static_cast<unsigned>(c.height), False);
    // Wait until the server has copied the pixels out, so that the next Present (or the
    // destructor) may touch the segment. A completion event would save the round trip, but it
    // never comes if the request fails (window gone), and waiting for it would then hang.
    XSync(display, False);
    return true;
  }
};

Surface::Surface(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}

Surface::~Surface() {
  if (!impl_) return;
  impl_->shm.reset();
  if (impl_->gc) XFreeGC(impl_->display, impl_->gc);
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
  // The top `bits` of each 8-bit value (or all 8 at the top of a wider channel, which is what
  // Capture reads back from it).
  auto scale = [](uint32_t v, int bits, int shift) {
    return (bits <= 8 ? v >> (8 - bits) : v << (bits - 8)) << shift;
  };
  for (uint32_t v = 0; v < 256; ++v) {
    impl->red[v] = scale(v, impl->rb, impl->rs);
    impl->green[v] = scale(v, impl->gb, impl->gs);
    impl->blue[v] = scale(v, impl->bb, impl->bs);
  }
  impl->gc = XCreateGC(impl->display, window, 0, nullptr);
  const char* no_shm = std::getenv("SHASTRA_NO_SHM");
  if (no_shm && *no_shm && std::strcmp(no_shm, "0") != 0) {
    impl->shm_off = "SHASTRA_NO_SHM is set";
  } else if (!XShmQueryExtension(impl->display)) {
    impl->shm_off = "the X server has no MIT-SHM extension";
  } else if (!LocalConnection(impl->display)) {
    impl->shm_off = "the X display is not on a local socket";
  }
  return std::unique_ptr<Surface>(new Surface(std::move(impl)));
}

bool Surface::shared_memory() const { return impl_->last_shared; }

Status Surface::Present(const Canvas& c, int x, int y) {
  Impl& m = *impl_;
  if (c.width <= 0 || c.height <= 0) return Status::Ok();  // nothing to draw (and no 0-byte segment)
  m.last_shared = m.PresentShared(c, x, y);
  if (m.noted != m.last_shared) {
    m.noted = m.last_shared;
    NotePath(m.last_shared ? "MIT-SHM on" : "MIT-SHM off (" + m.shm_off + ")");
  }
  if (m.last_shared) return Status::Ok();
  XImage* img = XCreateImage(m.display, m.visual, static_cast<unsigned>(m.depth), ZPixmap, 0, nullptr,
                             static_cast<unsigned>(c.width), static_cast<unsigned>(c.height), 32, 0);
  if (!img) return Internal("xs: Xlib could not make a " + std::to_string(c.width) + "x" + std::to_string(c.height) + " image (XCreateImage); check the display's depth");
  img->data = static_cast<char*>(std::malloc(static_cast<size_t>(img->bytes_per_line) * c.height));
  if (!img->data) {
    XDestroyImage(img);
    return Internal("xs: out of memory for a " + std::to_string(c.width) + "x" + std::to_string(c.height) + " image");
  }
  m.Fill(c, img);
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
