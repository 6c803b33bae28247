// XS's X11 backend under Xvfb: MIT-SHM and the plain XImage path show the same pixels.
#include <catch2/catch.hpp>

#include <X11/Xlib.h>
#include <X11/extensions/XShm.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <unistd.h>

#include <climits>
#include <cstdlib>

#include "tests/test_util.h"
#include "xs/xs.h"

namespace shastra {
namespace {

using test::TempDir;

using test::kXvfb;
bool HaveXvfb() { return test::HaveXvfb("XS's window backend"); }

// Every value of red and green, most of blue, varying from pixel to pixel.
xs::Canvas Pattern(int w, int h, int seed) {
  xs::Canvas c(w, h);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      uint8_t* p = c.pixel(x, y);
      p[0] = static_cast<uint8_t>(x + seed);
      p[1] = static_cast<uint8_t>(x + y);
      p[2] = static_cast<uint8_t>(x * 7 + y * 3 + seed);
      p[3] = 255;  // Capture reads back opaque pixels
    }
  }
  return c;
}

// Presents `c` at (x, y) and reads that rectangle back from the X server.
xs::Canvas RoundTrip(xs::Surface* s, const xs::Canvas& c, int x, int y) {
  REQUIRE(s->Present(c, x, y).ok());
  auto back = s->Capture(x, y, c.width, c.height);
  REQUIRE(back.ok());
  return std::move(back.value());
}

// Run by the test below, inside xvfb-run. Hidden, but a filter of exclusions alone ("~[long]", as
// `make test` gives) still selects it: without the variable that test sets it does nothing.
TEST_CASE("XS Surface on a real X display (run by the [gui] test under Xvfb)", "[.xs-surface-on-display]") {
  if (!std::getenv("SHASTRA_XS_SURFACE_CHILD")) return;
  unsetenv("SHASTRA_NO_SHM");
  Display* d = XOpenDisplay(nullptr);
  REQUIRE(d != nullptr);
  const ::Window w = XCreateSimpleWindow(d, DefaultRootWindow(d), 0, 0, 400, 300, 0, 0, 0);
  XSelectInput(d, w, StructureNotifyMask);
  XMapWindow(d, w);
  for (XEvent e; XNextEvent(d, &e), e.type != MapNotify;) {
  }
  const xs::Canvas big = Pattern(300, 200, 0), small = Pattern(64, 48, 91);

  auto shared = xs::Surface::Attach(d, w);
  REQUIRE(shared.ok());
  xs::Surface& s = *shared.value();
  CHECK_FALSE(s.shared_memory());  // nothing presented yet
  const xs::Canvas shm_big = RoundTrip(&s, big, 0, 0);
  // Xvfb has MIT-SHM and is reached on a Unix socket: the shared path must be the one taken.
  REQUIRE(XShmQueryExtension(d));
  CHECK(s.shared_memory());
  CHECK(shm_big.rgba == big.rgba);
  // Another size makes a new segment; the same size again reuses it.
  const xs::Canvas shm_small = RoundTrip(&s, small, 10, 20);
  CHECK(s.shared_memory());
  CHECK(shm_small.rgba == small.rgba);
  CHECK(RoundTrip(&s, big, 0, 0).rgba == big.rgba);
  CHECK(RoundTrip(&s, Pattern(300, 200, 5), 0, 0).rgba == Pattern(300, 200, 5).rgba);
  CHECK(s.shared_memory());

  // SHASTRA_NO_SHM at Attach: the plain XImage path, the same pixels.
  setenv("SHASTRA_NO_SHM", "1", 1);
  auto plain = xs::Surface::Attach(d, w);
  unsetenv("SHASTRA_NO_SHM");
  REQUIRE(plain.ok());
  xs::Surface& p = *plain.value();
  CHECK(RoundTrip(&p, Pattern(300, 200, 5), 0, 0).rgba != big.rgba);  // a change the next check must undo
  CHECK(RoundTrip(&p, big, 0, 0).rgba == shm_big.rgba);
  CHECK_FALSE(p.shared_memory());
  CHECK(RoundTrip(&p, small, 10, 20).rgba == shm_small.rgba);
  CHECK_FALSE(p.shared_memory());
  // SHASTRA_NO_SHM=0 does not turn it off.
  setenv("SHASTRA_NO_SHM", "0", 1);
  auto zero = xs::Surface::Attach(d, w);
  unsetenv("SHASTRA_NO_SHM");
  REQUIRE(zero.ok());
  CHECK(RoundTrip(zero.value().get(), small, 0, 0).rgba == small.rgba);
  CHECK(zero.value()->shared_memory());

  shared.value().reset();  // detaches and frees the segments before the display goes
  plain.value().reset();
  zero.value().reset();
  XDestroyWindow(d, w);
  XCloseDisplay(d);
}

TEST_CASE("XS Surface shows a canvas pixel for pixel through MIT-SHM and plain XImages, at two sizes", "[gui][integration]") {
  if (!HaveXvfb()) return;
  char self[PATH_MAX] = {};
  REQUIRE(::readlink("/proc/self/exe", self, sizeof self - 1) > 0);
  // This test binary again, on a display of its own, running only the case above. RunShastra
  // puts the shastra binary's path after the prefix: it is the shell's $0, unused; $1 is us.
  std::vector<std::string> prefix = kXvfb;
  prefix.insert(prefix.end(), {"/bin/sh", "-c", "SHASTRA_XS_SURFACE_CHILD=1 exec \"$1\" '[.xs-surface-on-display]'"});
  auto run = test::RunShastra({self}, prefix);
  INFO(run.out << run.err);
  CHECK(run.exit_code == 0);
  CHECK_THAT(run.out, Catch::Contains("All tests passed"));
}

// A 64x64x48 phantom as DIR/head.nrrd.
void MakeHead(const TempDir& dir) { test::WritePhantom(dir.file("head.nrrd"), 64, 64, 48); }

TEST_CASE("POLY's panel is the ray caster's image through MIT-SHM and with SHASTRA_NO_SHM=1 alike", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  auto run = [&](const std::string& shot, const std::vector<std::string>& env) {
    test::WriteFile(dir.file(shot + ".script"), "load head " + dir.file("head.nrrd") + "\nview head azimuth 30\nscreenshot " +
                                                   dir.file(shot) + "\nquit\n");
    std::vector<std::string> prefix = kXvfb;
    prefix.push_back("/usr/bin/env");
    prefix.insert(prefix.end(), env.begin(), env.end());
    return test::RunShastra({"poly", "--script", dir.file(shot + ".script")}, prefix);
  };
  auto shm = run("shm.png", {"-u", "SHASTRA_NO_SHM"});
  auto plain = run("plain.png", {"SHASTRA_NO_SHM=1"});
  INFO(shm.out << shm.err << "\n---\n" << plain.out << plain.err);
  REQUIRE(shm.exit_code == 0);
  REQUIRE(plain.exit_code == 0);
  // The first Present says which path it took, once.
  CHECK_THAT(shm.err, Catch::Contains("xs: MIT-SHM on\n") && !Catch::Contains("MIT-SHM off"));
  CHECK_THAT(plain.err, Catch::Contains("xs: MIT-SHM off (SHASTRA_NO_SHM is set)\n") && !Catch::Contains("MIT-SHM on"));
  const std::string a = test::ReadFileBytes(dir.file("shm.png")), b = test::ReadFileBytes(dir.file("plain.png"));
  CHECK(!a.empty());
  CHECK(a == b);
  REQUIRE(test::RunShastra({"render", dir.file("head.nrrd"), "-o", dir.file("ref.png"), "--size", "512x512", "--azimuth", "30"})
              .exit_code == 0);
  auto shot = xs::ReadPng(dir.file("shm.png")), ref = xs::ReadPng(dir.file("ref.png"));
  REQUIRE((shot.ok() && ref.ok()));
  CHECK(shot->rgba == ref->rgba);
}

}  // namespace
}  // namespace shastra
