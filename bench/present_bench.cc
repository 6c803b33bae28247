// bench/present_bench.cc — xs::Surface::Present into an X window, through MIT-SHM and through
// plain XImages (SHASTRA_NO_SHM at Attach), at the GUI's panel size and larger. Each frame is
// Present + XSync, so both paths are timed until the server has the pixels.
// Without DISPLAY it runs itself again under xvfb-run. Usage: present_bench [--frames N]
#include <X11/Xlib.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "xs/xs.h"

namespace shastra {
namespace {

using Clock = std::chrono::steady_clock;

int Main(int argc, char** argv) {
  int frames = 100;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (std::strcmp(argv[i], "--frames") == 0) frames = std::max(1, std::atoi(argv[i + 1]));
  }
  if (!std::getenv("DISPLAY")) {
    std::vector<char*> args = {const_cast<char*>("xvfb-run"), const_cast<char*>("-a"), const_cast<char*>("-s"),
                               const_cast<char*>("-screen 0 1280x1024x24")};
    for (int i = 0; i < argc; ++i) args.push_back(argv[i]);
    args.push_back(nullptr);
    ::execvp("xvfb-run", args.data());
    std::fprintf(stderr, "present_bench: error: no DISPLAY, and xvfb-run cannot be run (scripts/deps.sh installs xvfb)\n");
    return 1;
  }
  Display* d = XOpenDisplay(nullptr);
  if (!d) {
    std::fprintf(stderr, "present_bench: error: cannot open the X display %s\n", std::getenv("DISPLAY"));
    return 1;
  }
  const ::Window w = XCreateSimpleWindow(d, DefaultRootWindow(d), 0, 0, 1024, 1024, 0, 0, 0);
  XSelectInput(d, w, StructureNotifyMask);
  XMapWindow(d, w);
  for (XEvent e; XNextEvent(d, &e), e.type != MapNotify;) {
  }
  std::printf("present_bench: %d frames each, Present + XSync, display %s\n", frames, std::getenv("DISPLAY"));
  std::printf("%-10s %-6s %9s %9s %9s %9s\n", "size", "path", "median", "min", "max", "MB/s");
  int rc = 0;
  for (int size : {512, 1024}) {
    xs::Canvas c(size, size);
    for (size_t i = 0; i < c.rgba.size(); ++i) c.rgba[i] = static_cast<uint8_t>(i * 37 + i / 4096);
    for (bool shared : {true, false}) {
      if (shared) unsetenv("SHASTRA_NO_SHM");
      else setenv("SHASTRA_NO_SHM", "1", 1);
      auto s = xs::Surface::Attach(d, w);
      if (!s.ok()) {
        std::fprintf(stderr, "present_bench: error: %s\n", s.status().message().c_str());
        return 1;
      }
      std::vector<double> ms;
      for (int f = 0; f <= frames; ++f) {
        c.rgba[0] = static_cast<uint8_t>(f);
        const auto t0 = Clock::now();
        if (!s.value()->Present(c).ok()) rc = 1;
        XSync(d, False);
        if (f > 0) ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());  // frame 0 warms up
      }
      std::sort(ms.begin(), ms.end());
      const double median = ms[ms.size() / 2];
      const char* path = s.value()->shared_memory() ? "shm" : "plain";
      if (shared != s.value()->shared_memory()) path = shared ? "plain!" : "shm!";  // MIT-SHM fell back
      std::printf("%-10s %-6s %7.2fms %7.2fms %7.2fms %9.0f\n", (std::to_string(size) + "x" + std::to_string(size)).c_str(),
                  path, median, ms.front(), ms.back(), 4.0 * size * size / 1e6 / (median / 1e3));
    }
  }
  unsetenv("SHASTRA_NO_SHM");
  XDestroyWindow(d, w);
  XCloseDisplay(d);
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) { return shastra::Main(argc, argv); }
