// XS's synthetic input and synchronisation (xs/xs.h: SendDrag, Sync).
#include <X11/Xlib.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <string>

#include "xs/xs.h"

namespace shastra::xs {

void Sync(void* display) {
  if (display) XSync(static_cast<Display*>(display), False);
}

Status SendDrag(void* display, unsigned long window, int x0, int y0, int x1, int y1, int button, bool shift, int steps) {
  auto* d = static_cast<Display*>(display);
  if (!d || !window) return InvalidArgument("xs: no X window to send the drag to (not realized yet?)");
  if (button < 1 || button > 3) return InvalidArgument("xs: button " + std::to_string(button) + " is not 1, 2 or 3");
  if (steps < 1) steps = 1;
  static const unsigned kButtons[] = {Button1, Button2, Button3};
  static const unsigned kMasks[] = {Button1Mask, Button2Mask, Button3Mask};
  const unsigned modifiers = shift ? ShiftMask : 0;
  auto send = [&](int type, int x, int y, unsigned state) -> bool {
    XEvent ev{};
    ev.type = type;
    if (type == MotionNotify) {
      XMotionEvent& m = ev.xmotion;
      m.display = d, m.window = window, m.root = DefaultRootWindow(d), m.same_screen = True;
      m.x = x, m.y = y, m.state = state, m.time = CurrentTime;
    } else {
      XButtonEvent& b = ev.xbutton;
      b.display = d, b.window = window, b.root = DefaultRootWindow(d), b.same_screen = True;
      b.x = x, b.y = y, b.state = state, b.button = kButtons[button - 1], b.time = CurrentTime;
    }
    const long mask = type == ButtonPress ? ButtonPressMask : type == ButtonRelease ? ButtonReleaseMask : PointerMotionMask | ButtonMotionMask;
    return XSendEvent(d, window, True, mask, &ev) != 0;
  };
  bool ok = send(ButtonPress, x0, y0, modifiers);
  for (int i = 1; i <= steps && ok; ++i) {
    ok = send(MotionNotify, x0 + (x1 - x0) * i / steps, y0 + (y1 - y0) * i / steps, modifiers | kMasks[button - 1]);
  }
  ok = ok && send(ButtonRelease, x1, y1, modifiers | kMasks[button - 1]);
  XSync(d, False);
  if (!ok) return IoError("xs: the X server refused a synthetic event (XSendEvent)");
  return Status::Ok();
}

}  // namespace shastra::xs
