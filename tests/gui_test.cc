// POLY's Motif GUI under Xvfb: the view panel shows exactly what the ray caster renders.
#include <catch2/catch.hpp>

#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <cstdio>
#include <sstream>
#include <thread>

#include "tests/test_util.h"
#include "xs/xs.h"

namespace shastra {
namespace {

using test::TempDir;

using test::kXvfb;
bool HaveXvfb() { return test::HaveXvfb("the GUI"); }

// A 64x64x48 phantom as DIR/head.nrrd.
void MakeHead(const TempDir& dir) { test::WritePhantom(dir.file("head.nrrd"), 64, 64, 48); }

// Whether the script's `progress` line says that the last render reported all its parts (done ==
// total, more than one) in `unit`.
bool ProgressComplete(const std::string& out, const std::string& unit) {
  const auto at = out.find("ok progress ");
  if (at == std::string::npos) return false;
  long long done = 0, total = 0;
  char rest[64] = {};
  if (std::sscanf(out.c_str() + at, "ok progress %lld/%lld %63[^\n;]", &done, &total, rest) != 3) return false;
  return done == total && total > 1 && unit == rest;
}

// Whether the screenshot `shot` has the pixels of `shastra render head.nrrd --size 512x512 VIEW...`.
bool SameAsRender(const TempDir& dir, const std::string& shot, const std::vector<std::string>& view,
                  const std::string& size = "512x512") {
  const std::string ref = shot + ".ref.png";
  std::vector<std::string> args = {"render", dir.file("head.nrrd"), "-o", ref, "--size", size};
  args.insert(args.end(), view.begin(), view.end());
  REQUIRE(test::RunShastra(args).exit_code == 0);
  auto a = xs::ReadPng(shot), b = xs::ReadPng(ref);
  REQUIRE((a.ok() && b.ok()));
  return a->width == b->width && a->rgba == b->rgba;
}

TEST_CASE("The GUI's view panel equals the ray caster's PNG of the same view; the TF changes it", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") +
                                          "\nview head azimuth 30\nscreenshot " + dir.file("panel.png") +
                                          "\ntf head preset ct-skin\nscreenshot " + dir.file("skin.png") +
                                          "\nopacity head 900:0;1000:0.6;1100:0\nscreenshot " + dir.file("edited.png") +
                                          "\nscreenshot " + dir.file("window.png") + " window\nprogress\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script"), "--user", "ana"}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  CHECK_THAT(gui.out, Catch::Contains("ok wrote " + dir.file("panel.png")) && Catch::Contains("ok bye"));
  CHECK(ProgressComplete(gui.out, "tiles"));  // local renders report their tiles
  CHECK(SameAsRender(dir, dir.file("panel.png"), {"--azimuth", "30"}));  // what the X server shows, pixel for pixel
  auto panel = xs::ReadPng(dir.file("panel.png"));
  REQUIRE(panel.ok());
  auto skin = xs::ReadPng(dir.file("skin.png"));
  REQUIRE(skin.ok());
  CHECK(skin->rgba != panel->rgba);  // the transfer function changed the image
  auto edited = xs::ReadPng(dir.file("edited.png"));
  REQUIRE(edited.ok());
  CHECK(edited->rgba != skin->rgba);  // so did the opacity curve the TF editor sets
  auto window = xs::ReadPng(dir.file("window.png"));
  REQUIRE(window.ok());
  CHECK(window->width >= 512);
  CHECK(window->height > 512);  // menu bar and status line around the panel
  // An error in a script is reported and makes the exit status 1; the GUI still quits.
  test::WriteFile(dir.file("bad"), "view nothing spin 3\nquit\n");
  auto bad = test::RunShastra({"poly", "--script", dir.file("bad")}, kXvfb);
  CHECK(bad.exit_code == 1);
  CHECK_THAT(bad.out, Catch::Contains("error: view: 'spin'"));
}

TEST_CASE("The time bar's slider and Play step through a 4D volume; each step shows what render --time shows",
          "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  test::WriteMovingCube(dir.file("head.nrrd"), 4);  // (named so SameAsRender renders it)
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\ntf head preset grey\nscreenshot " +
                                          dir.file("t0.png") + "\ntimeslider 2\nscreenshot " + dir.file("t2.png") +
                                          "\nplay 3\nscreenshot " + dir.file("t1.png") + "\nscreenshot " +
                                          dir.file("window.png") + " window\nplay on\nplay off\ntime head\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script"), "--user", "ana"}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  CHECK_THAT(gui.out, Catch::Contains("ok volume head at time step 2 of 4"));
  CHECK_THAT(gui.out, Catch::Contains("ok played 3 steps: volume head at time step 1 of 4"));  // 2 -> 3, 0, 1
  CHECK_THAT(gui.out, Catch::Contains("ok play on") && Catch::Contains("ok play off"));
  for (int t : {0, 2, 1}) {
    INFO("step " << t);
    CHECK(SameAsRender(dir, dir.file("t" + std::to_string(t) + ".png"), {"--tf", "grey", "--time", std::to_string(t)}));
  }
  CHECK(test::ReadFileBytes(dir.file("t0.png")) != test::ReadFileBytes(dir.file("t2.png")));
  // A volume of one step: the bar is there but does nothing, and says why when scripted.
  test::WritePhantom(dir.file("one.nrrd"), 32, 32, 32);
  test::WriteFile(dir.file("one"), "load one " + dir.file("one.nrrd") + "\nplay 2\nquit\n");
  auto one = test::RunShastra({"poly", "--script", dir.file("one")}, kXvfb);
  CHECK(one.exit_code == 1);
  CHECK_THAT(one.out, Catch::Contains("error: play: the volume shown has one time step"));
}

TEST_CASE("The TF editor's point colours render as a transfer-function file's colours do", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\nview head azimuth 30" +
                                          "\nopacity head 900:0;1000:0.6;1100:0\ntfcolor 0 #ff0000\ntfcolor 1 #ff0000"
                                          "\ntfcolor 2 #00ff00\nscreenshot " + dir.file("coloured.png") +
                                          "\nscreenshot " + dir.file("dialog.png") + " colour" +
                                          "\ntfcolor 1 preset\nshow head\ntfcolor 3 #ffffff\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 1);  // the last line is an error
  test::WriteFile(dir.file("red-green.tf"), "opacity 900 0\nopacity 1000 0.6\nopacity 1100 0\n"
                                            "color 900 1 0 0\ncolor 1000 1 0 0\ncolor 1100 0 1 0\n");
  CHECK(SameAsRender(dir, dir.file("coloured.png"), {"--azimuth", "30", "--tf", dir.file("red-green.tf")}));
  auto dialog = xs::ReadPng(dir.file("dialog.png"));
  REQUIRE(dialog.ok());
  CHECK(dialog->width >= 256);  // the colour dialog opened on the point
  // Back to the preset's colour: that point loses its own, the others keep theirs.
  CHECK_THAT(gui.out, Catch::Contains("opacity=900:0:#ff0000;1000:0.6;1100:0:#00ff00"));
  CHECK_THAT(gui.out, Catch::Contains("error: tfcolor: '3' is not a point of the curve (0..2)"));
}

TEST_CASE("The view panel follows the window's size and still shows the ray caster's pixels", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\nview head azimuth 30\nresize 640 400\nscreenshot " +
                                          dir.file("wide.png") + "\nscreenshot " + dir.file("window.png") + " window\nresize 20 20\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  CHECK(gui.exit_code == 1);  // the last resize is refused
  CHECK_THAT(gui.out, Catch::Contains("ok resize 640x400") && Catch::Contains("error: usage: resize WIDTH HEIGHT"));
  CHECK(SameAsRender(dir, dir.file("wide.png"), {"--azimuth", "30"}, "640x400"));
  auto w = xs::ReadPng(dir.file("window.png"));
  REQUIRE(w.ok());
  CHECK(w->width == 640);  // the TF editor and the status line widened with it
}

TEST_CASE("A line typed into the command field is run like a script line", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\ntype view head azimuth 30\ntype view head spin 3\n"
                                          "screenshot " + dir.file("typed.png") + "\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  CHECK(gui.exit_code == 1);  // the typed error counts as the script's
  CHECK_THAT(gui.out, Catch::Contains("error: view: 'spin' is not azimuth"));
  CHECK(SameAsRender(dir, dir.file("typed.png"), {"--azimuth", "30"}));
}

TEST_CASE("The GUI's help lists the command language and the GUI's own commands", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  test::WriteFile(dir.file("script"), "help\nhelp slider\nhelp load\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  CHECK(gui.exit_code == 0);
  CHECK_THAT(gui.out, Catch::Contains("load NAME PATH") && Catch::Contains("render NAME OUT.png") &&
                          Catch::Contains("screenshot FILE.png") && Catch::Contains("slider x0|y0|z0") &&
                          Catch::Contains("window collab|controls|render|help"));
  CHECK_THAT(gui.out, Catch::Contains("ok slider x0|y0|z0|x1|y1|z1") && Catch::Contains("ok load NAME PATH: load a volume"));
}

TEST_CASE("A state saved by one GUI shows the same view in another", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("first"), "load head " + dir.file("head.nrrd") + "\nview head azimuth 30\n"
                                         "cutaway head add box:50%,-1,50%,101%,50%,101%\nsave-state " + dir.file("s.state") + "\nquit\n");
  test::WriteFile(dir.file("second"), "load-state " + dir.file("s.state") + "\nscreenshot " + dir.file("restored.png") + "\nquit\n");
  for (const char* script : {"first", "second"}) {
    auto gui = test::RunShastra({"poly", "--script", dir.file(script)}, kXvfb);
    INFO(gui.out << gui.err);
    REQUIRE(gui.exit_code == 0);
  }
  CHECK(SameAsRender(dir, dir.file("restored.png"), {"--azimuth", "30", "--cutaway", "box:50%,-1,50%,101%,50%,101%"}));
}

TEST_CASE("File > Open recent lists what was opened, newest first, and opens it again", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  REQUIRE(test::RunShastra({"phantom", "--size", "32x32x24", "-o", dir.file("small.nrrd")}).exit_code == 0);
  const std::string config = dir.file("config");
  std::vector<std::string> prefix = {"/usr/bin/env", "XDG_CONFIG_HOME=" + config};
  prefix.insert(prefix.end(), kXvfb.begin(), kXvfb.end());
  test::WriteFile(dir.file("first"), "recent\nload head " + dir.file("head.nrrd") + "\nload small " + dir.file("small.nrrd") +
                                         "\nload head " + dir.file("head.nrrd") + "\nquit\n");
  auto first = test::RunShastra({"poly", "--script", dir.file("first")}, prefix);
  INFO(first.out << first.err);
  REQUIRE(first.exit_code == 0);
  CHECK_THAT(first.out, Catch::Contains("ok recent 0"));
  // A later POLY: both files, the one opened last on top and listed once; opening entry 2 loads it.
  test::WriteFile(dir.file("second"), "recent\nrecent 2\nrecent 3\nquit\n");
  auto second = test::RunShastra({"poly", "--script", dir.file("second")}, prefix);
  INFO(second.out << second.err);
  CHECK_THAT(second.out, Catch::Contains("ok recent 2: 1 " + dir.file("head.nrrd") + "; 2 " + dir.file("small.nrrd")));
  CHECK_THAT(second.out, Catch::Contains("ok small 32x32x24 u16"));
  CHECK_THAT(second.out, Catch::Contains("error: recent: '3' is not 1..2"));
  CHECK(test::ReadFileBytes(config + "/shastra/recent") == dir.file("small.nrrd") + "\n" + dir.file("head.nrrd") + "\n");
}

TEST_CASE("The GUI's cutaway sliders cut the view as the command line's --cutaway does", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  // The sliders speak millimetres from each axis' first face (1 mm voxels here), HU (the default
  // CT preset: stored - 1024) and slice numbers; a value past a slider's end stops there.
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") +
                                          "\nview head azimuth 30\nwindow controls\nslider x0 32\nslider z0 24\n"
                                          "slider x1 1000\nslider y1 1000\nslider z1 1000\nscreenshot " + dir.file("cut.png") +
                                          "\nchoose plane y\nslider plane 48\nscreenshot " + dir.file("plane.png") +
                                          "\nchoose flip on\nscreenshot " + dir.file("flipped.png") +
                                          "\nchoose flip off\nchoose plane x\nslider plane 32\nslider tilt1 30\nscreenshot " +
                                          dir.file("tilted.png") + "\nscreenshot " + dir.file("controls.png") + " controls" +
                                          "\nmode head slice\nchoose axis x\nslider slice 15\nslider window 1250\nslider level -24"
                                          "\nscreenshot " + dir.file("slice.png") + "\nmode head iso\nslider iso -524\nshow head\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  // x from 32 mm (voxel 31.5, the middle of 64), z from 24 mm (23.5), the far ends a millimetre
  // past the last faces; the same octant as box:50%,0%,50%,101%,101%,101%.
  const std::string box = "box:31.5,-0.5,23.5,64.5,64.5,48.5";
  CHECK(SameAsRender(dir, dir.file("cut.png"), {"--azimuth", "30", "--cutaway", box}));
  CHECK(SameAsRender(dir, dir.file("cut.png"), {"--azimuth", "30", "--cutaway", "box:50%,0%,50%,101%,101%,101%"}));
  // A plane across y 48 mm in (voxel 47.5) with the box, then the other side of it.
  CHECK(SameAsRender(dir, dir.file("plane.png"), {"--azimuth", "30", "--cutaway", box, "--cutaway", "plane:0,1,0,47.5"}));
  CHECK(SameAsRender(dir, dir.file("flipped.png"), {"--azimuth", "30", "--cutaway", box, "--cutaway", "plane:0,-1,0,-47.5"}));
  // Tilted 30 degrees from x toward y through the centre (31.5, 31.5, 23.5): n = (cos 30, sin 30, 0).
  CHECK(SameAsRender(dir, dir.file("tilted.png"), {"--azimuth", "30", "--cutaway", box, "--cutaway", "plane:0.866025,0.5,0,43.0298"}));
  CHECK_THAT(gui.out, Catch::Contains("cutaways=" + box + ";plane:0.866025,0.5,0,43.0298"));
  // The cross section across x at slice 15, windowed 1250 HU wide at -24 HU (stored 1000).
  CHECK_THAT(gui.out, Catch::Contains("axis=x") && Catch::Contains("index=15") && Catch::Contains("mode=iso"));
  auto slice = test::RunShastra({"slice", dir.file("head.nrrd"), "--axis", "x", "--index", "15", "--size", "512x512",
                                 "--window", "1250", "--level", "1000", "-o", dir.file("slice.ref.png")});
  REQUIRE(slice.exit_code == 0);
  auto a = xs::ReadPng(dir.file("slice.png")), b = xs::ReadPng(dir.file("slice.ref.png"));
  REQUIRE((a.ok() && b.ok()));
  CHECK(a->rgba == b->rgba);
  CHECK_THAT(gui.out, Catch::Contains("iso=500"));  // -524 HU: stored 500
  auto shot = xs::ReadPng(dir.file("controls.png"));
  REQUIRE(shot.ok());
  CHECK(shot->height > 300);
  test::WriteFile(dir.file("bad"), "load head " + dir.file("head.nrrd") + "\nslider level 40HU\nquit\n");
  auto bad = test::RunShastra({"poly", "--script", dir.file("bad")}, kXvfb);
  CHECK_THAT(bad.out, Catch::Contains("error: slider level: '40HU' is not a number"));
}

TEST_CASE("Two view panels of one volume show different cutaways (Figure 2)", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") +
                                          "\nview head azimuth 30\npanel left\ncutaway left add box:50%,-1,50%,101%,50%,101%"
                                          "\nview left azimuth 60\nscreenshot " + dir.file("main.png") + "\nscreenshot " +
                                          dir.file("left.png") + " panel left\nresize 300 200 panel left\nscreenshot " +
                                          dir.file("small.png") + " panel left\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  CHECK(SameAsRender(dir, dir.file("main.png"), {"--azimuth", "30"}));
  CHECK(SameAsRender(dir, dir.file("left.png"), {"--azimuth", "60", "--cutaway", "box:50%,-1,50%,101%,50%,101%"}));
  // That panel's window made smaller: the panel renders at its new size.
  CHECK_THAT(gui.out, Catch::Contains("ok resize 300x200"));
  CHECK(SameAsRender(dir, dir.file("small.png"), {"--azimuth", "60", "--cutaway", "box:50%,-1,50%,101%,50%,101%"}, "300x200"));
}

TEST_CASE("Panels that differ only in cutaways are rendered in one pass, each as alone (paper §4)", "[gui][integration][views]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  // (One further panel: a second one would open on top of it, and a screenshot reads the screen.)
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\npanel left" +
                                          "\ncutaway head add plane:0,-1,0,-20" +
                                          "\ncutaway left add box:50%,-1,50%,101%,50%,101%\nprogress\nscreenshot " +
                                          dir.file("main.png") + "\nscreenshot " + dir.file("left.png") +
                                          " panel left\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  CHECK_THAT(gui.out, Catch::Contains("; 2 views in one pass: ") && Catch::Contains("% of samples shared"));
  CHECK(SameAsRender(dir, dir.file("main.png"), {"--cutaway", "plane:0,-1,0,-20"}));
  CHECK(SameAsRender(dir, dir.file("left.png"), {"--cutaway", "box:50%,-1,50%,101%,50%,101%"}));
}

TEST_CASE("The GUI renders on render servers to the same pixels and shows their cells (Figure 3)", "[gui][integration][renderd]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  test::Process a, b;
  std::string servers;
  for (test::Process* p : {&a, &b}) {
    const std::string address = test::StartDaemon(p, "renderd", {"--threads", "1"}, dir.file("r" + std::to_string(p == &a) + ".log"));
    REQUIRE(!address.empty());
    servers += (servers.empty() ? "" : ",") + address;
  }
  MakeHead(dir);
  // Where and how through the Render options window, as a user would set it.
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\nrender-dialog where servers " + servers +
                                          " cells equal:128 codec zstd in-flight 2 apply"
                                          "\nview head azimuth 30\nscreenshot " + dir.file("dist.png") +
                                          "\nprogress\noverlay on\nscreenshot " + dir.file("cells.png") + "\nprogress\n"
                                          "window render\nrender-dialog apply\nrender-options\n"
                                          "render-dialog codec lzma apply\nrender-dialog where local apply\nprogress\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 1);  // the lzma line is an error, and only it
  CHECK_THAT(gui.out, Catch::Contains("ok rendering on 2 servers") && Catch::Contains("ok overlay on: 16 cells"));
  // The window showed the options in force: applying it again changes nothing.
  CHECK_THAT(gui.out, Catch::Contains("ok render-options partition=equal:128 codec=zstd in-flight=2 cache=on servers=2\n"
                                      "error: render-dialog: codec 'lzma' is not rle0, zstd or none\n"));
  // Locally again from the window: the next render is a local one (tiles, not cells).
  CHECK_THAT(gui.out, Catch::Contains("; ok rendering locally\nok progress "));
  CHECK_THAT(gui.out, Catch::EndsWith(" tiles\nok bye\n"));
  // The progress bar followed the cells as the servers sent them, up to all of them.
  CHECK(ProgressComplete(gui.out, "cells on 2 servers"));
  // The progress said how many volume blocks went out (all of them in the first frame, which may
  // be the dialog's own render before the screenshot's), of how many in view.
  CHECK_THAT(gui.out, Catch::Matches("(.|\n)*ok wrote [^\n]*dist.png\nok progress [0-9]+/[0-9]+ cells on 2 servers; "
                                     "blocks sent [0-9]+ \\([1-9][0-9]* in view\\)\n(.|\n)*"));
  CHECK(SameAsRender(dir, dir.file("dist.png"), {"--azimuth", "30"}));  // distributed or not, the same pixels
  CHECK(test::DrawnOver(dir.file("cells.png"), dir.file("dist.png")));  // the overlay tints the cells
}

// The centre of the lit pixels of an image and how many there are.
struct Lit {
  double x = 0, y = 0;
  long count = 0;
};
Lit LitPixels(const std::string& path) {
  auto img = xs::ReadPng(path);
  REQUIRE(img.ok());
  Lit l;
  for (int y = 0; y < img->height; ++y)
    for (int x = 0; x < img->width; ++x) {
      const uint8_t* p = img->pixel(x, y);
      if (p[0] + p[1] + p[2] < 30) continue;
      l.x += x, l.y += y, ++l.count;
    }
  if (l.count) l.x /= l.count, l.y /= l.count;
  return l;
}

// The camera a script's `drag` line reports: "ok drag azimuth=A elevation=E zoom=Z pan=X,Y" (the
// n-th such line), as `shastra render` options.
std::vector<std::string> DragCamera(const std::string& out, int n) {
  size_t at = 0;
  for (int i = 0; i <= n; ++i) {
    at = out.find("ok drag ", i == 0 ? 0 : at + 1);
    REQUIRE(at != std::string::npos);
  }
  std::istringstream line(out.substr(at + 8, out.find('\n', at) - at - 8));
  std::vector<std::string> args;
  std::string kv;
  while (line >> kv) {
    const auto eq = kv.find('=');
    args.push_back("--" + kv.substr(0, eq));
    args.push_back(kv.substr(eq + 1));
  }
  return args;
}

// The lit part of `after` lies `dx` pixels right of `before`'s and not up or down (a pan that
// followed the mouse); `after`'s lit pixels.
Lit CheckFollowed(const std::string& before, const std::string& after, double dx) {
  const Lit a = LitPixels(before), b = LitPixels(after);
  REQUIRE(a.count > 1000);
  CHECK(b.x - a.x == Approx(dx).margin(1.5));
  CHECK(b.y - a.y == Approx(0).margin(1.5));
  return b;
}

TEST_CASE("The view panel's mouse: drag turns, shift-drag pans with the mouse, right-drag zooms", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\nscreenshot " + dir.file("a.png") +
                                          "\ndrag 256 256 306 256 shift\nscreenshot " + dir.file("panned.png") +
                                          "\ndrag 256 300 256 250 right\nscreenshot " + dir.file("zoomed.png") +
                                          "\ndrag 200 200 240 220\nscreenshot " + dir.file("turned.png") +
                                          "\ndrag 300 300 280 300 middle\nscreenshot " + dir.file("middle.png") + "\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  // Shift-drag 50 pixels right: the volume follows the mouse, 50 pixels right, not up or down.
  const Lit panned = CheckFollowed(dir.file("a.png"), dir.file("panned.png"), 50);
  CHECK(SameAsRender(dir, dir.file("panned.png"), DragCamera(gui.out, 0)));
  // Right-drag 50 pixels up: closer, so more of the panel is lit.
  CHECK(LitPixels(dir.file("zoomed.png")).count > panned.count * 1.2);
  CHECK(SameAsRender(dir, dir.file("zoomed.png"), DragCamera(gui.out, 1)));
  // A plain drag turns it: 0.5 degree per pixel.
  CHECK_THAT(gui.out, Catch::Contains("ok drag azimuth=20.000000 elevation=10.000000"));
  CHECK(SameAsRender(dir, dir.file("turned.png"), DragCamera(gui.out, 2)));
  // The middle button pans too (20 pixels left).
  CHECK(LitPixels(dir.file("middle.png")).x - LitPixels(dir.file("turned.png")).x == Approx(-20).margin(1.5));
  // A drag that is not one is refused with its usage.
  test::WriteFile(dir.file("bad"), "load head " + dir.file("head.nrrd") + "\ndrag 1 2 3\nquit\n");
  auto bad = test::RunShastra({"poly", "--script", dir.file("bad")}, kXvfb);
  CHECK_THAT(bad.out, Catch::Contains("error: usage: drag X0 Y0 X1 Y1"));
}

TEST_CASE("On a mirrored grid (left-handed in the patient) the panel's drags still follow the mouse", "[gui][integration]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  // RPS: the grid's x runs to the patient's right, so its image is shown flipped left to right.
  test::WriteFile(dir.file("script"), "load head " + dir.file("head.nrrd") + "\norient head RPS\nscreenshot " +
                                          dir.file("a.png") + "\ndrag 256 256 306 256 shift\nscreenshot " +
                                          dir.file("panned.png") + "\ndrag 200 200 240 200\nscreenshot " +
                                          dir.file("turned.png") + "\noverlay on\nquit\n");
  auto gui = test::RunShastra({"poly", "--script", dir.file("script")}, kXvfb);
  INFO(gui.out << gui.err);
  REQUIRE(gui.exit_code == 0);
  // Shift-drag 50 pixels right: what is shown moves 50 pixels right, as on a right-handed grid.
  CheckFollowed(dir.file("a.png"), dir.file("panned.png"), 50);
  std::vector<std::string> view = DragCamera(gui.out, 0);
  view.insert(view.end(), {"--orient", "RPS"});
  CHECK(SameAsRender(dir, dir.file("panned.png"), view));
  // A drag 40 pixels right turns the camera the other way round the grid than on a right-handed
  // one (20 degrees back), which is the same way round the patient.
  CHECK_THAT(gui.out, Catch::Contains("ok drag azimuth=-20.000000 elevation=0.000000"));
  view = DragCamera(gui.out, 1);
  view.insert(view.end(), {"--orient", "RPS"});
  CHECK(SameAsRender(dir, dir.file("turned.png"), view));
}

// A saturated participant colour (the palette's), not part of a grey-to-white render.
bool Participant(const xs::Canvas& c, int x, int y) {
  const uint8_t* p = c.pixel(x, y);
  const int hi = std::max({p[0], p[1], p[2]}), lo = std::min({p[0], p[1], p[2]});
  return hi >= 200 && hi - lo >= 100;
}

TEST_CASE("Two GUIs in one session see each other's telepointer and camera glyph", "[gui][integration][session]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::Process m;
  const std::string addr = test::StartDaemon(&m, "session", {"--state", dir.file("s.state")}, dir.file("m.log"));
  REQUIRE(!addr.empty());
  test::WriteFile(dir.file("ana"), "load head " + dir.file("head.nrrd") + "\ncollab create " + addr +
                                       "\nsession mode unregulated\nsession default access,browse\nwait asks bo\n"
                                       "session admit bo\nwait say bo\n"
                                       "pointer 100 120\nwait viewpos bo\nscreenshot " + dir.file("ana.png") +
                                       "\nview head roll 90\nscreenshot " + dir.file("ana-rolled.png") +
                                       "\nwindow collab\nscreenshot " + dir.file("collab.png") + " collab\nquit\n");
  test::WriteFile(dir.file("bo"), "collab request " + addr + "\nwait joined bo\nprivacy camera private\nsay ready\n"
                                      "wait pointer ana\nscreenshot " + dir.file("bo.png") +
                                      "\nview head azimuth 40\ntf head preset ct-skin\nscreenshot " + dir.file("bo-window.png") +
                                      " window\nquit\n");
  // Both windows on one X display; bo starts once ana's session exists.
  const std::string ana_out = dir.file("ana.out"), bo_out = dir.file("bo.out");
  std::vector<std::string> prefix = kXvfb;
  prefix.insert(prefix.end(), {"/bin/sh", "-c",
                               "\"$0\" poly --script " + dir.file("ana") + " --user ana --position +0+0 > " + ana_out + " 2>&1 & " +
                                   "n=0; until grep -q created " + ana_out + " 2>/dev/null; do n=$((n+1)); " +
                                   "if [ $n -gt 1200 ]; then echo 'ana never created the session' >&2; kill $!; exit 1; fi; " +
                                   "sleep 0.05; done; \"$0\" poly --script " +
                                   dir.file("bo") + " --user bo --data-root " + dir.path() + " --position +640+0 > " + bo_out + " 2>&1; wait"});
  auto run = test::RunShastra({}, prefix);
  INFO(test::ReadFileBytes(ana_out) << "\n---\n" << test::ReadFileBytes(bo_out));
  REQUIRE(run.exit_code == 0);
  auto bo = xs::ReadPng(dir.file("bo.png"));
  auto ana = xs::ReadPng(dir.file("ana.png"));
  REQUIRE(bo.ok());
  REQUIRE(ana.ok());
  // bo may browse (turn its own view) but not modify: the refusal is on its status line.
  CHECK_THAT(test::ReadFileBytes(bo_out), Catch::Contains("error: you lack Modify permission"));
  // ana's telepointer in bo's view, where ana put it (the cross's centre).
  CHECK(Participant(bo.value(), 100, 120));
  CHECK_FALSE(Participant(bo.value(), 300, 400));
  // The collaboration window (participants, baton and hot-spot buttons, chat) opened and drew.
  auto collab = xs::ReadPng(dir.file("collab.png"));
  REQUIRE(collab.ok());
  CHECK(collab->width >= 400);
  CHECK_THAT(test::ReadFileBytes(ana_out), Catch::Contains("ok collaboration window"));
  // bo's camera (turned 40 degrees privately) drawn in ana's view to the right of the volume.
  CHECK(Participant(ana.value(), 394, 256));
  CHECK_FALSE(Participant(ana.value(), 118, 256));
  // With ana's camera rolled 90 degrees, bo's camera is above the volume in her image: the glyph
  // is projected through her whole camera, not placed by the difference of angles.
  auto rolled = xs::ReadPng(dir.file("ana-rolled.png"));
  REQUIRE(rolled.ok());
  CHECK(Participant(rolled.value(), 256, 118));
  CHECK_FALSE(Participant(rolled.value(), 394, 256));
}

TEST_CASE("The collaboration window invites from the kernel's directory; the invitee's answer joins", "[gui][integration][session][kernel]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  MakeHead(dir);
  test::Process k;
  const std::string ka = test::StartDaemon(&k, "kernel", {"--state-dir", dir.path()}, dir.file("k.log"));
  REQUIRE(!ka.empty());
  test::WriteFile(dir.file("ana"), "load head " + dir.file("head.nrrd") + "\ncollab create\n"
                                       "directory wait bo\ndirectory invite bo\nwait joined bo\ndirectory\n"
                                       "screenshot " + dir.file("collab.png") + " collab\nwait say bo\n"
                                       "collab permit bo access,browse\nwho\nquit\n");
  test::WriteFile(dir.file("bo"), "wait invited ana\nanswer yes\nrender head " + dir.file("bo.png") + " 32x32\nanswer yes\nsay thanks\nwait perms ana\nquit\n");
  const std::string ana_out = dir.file("ana.out"), bo_out = dir.file("bo.out");
  std::vector<std::string> prefix = kXvfb;
  prefix.insert(prefix.end(), {"/bin/sh", "-c",
                               "\"$0\" poly --kernel " + ka + " --script " + dir.file("ana") + " --user ana > " + ana_out +
                                   " 2>&1 & \"$0\" poly --kernel " + ka + " --script " + dir.file("bo") + " --user bo --data-root " + dir.path() + " --position +640+0 > " +
                                   bo_out + " 2>&1; wait $!"});
  auto run = test::RunShastra({}, prefix);
  const std::string ana = test::ReadFileBytes(ana_out), bo = test::ReadFileBytes(bo_out);
  INFO(ana << "\n---\n" << bo);
  REQUIRE(run.exit_code == 0);
  CHECK_THAT(ana, Catch::Contains("ok session 127.0.0.1:") && Catch::Contains("created; you lead it"));
  CHECK_THAT(ana, Catch::Contains("ok directory has bo") && Catch::Contains("event note ana invited bo"));
  // The leader's permission toggles for bo: Browse only now.
  CHECK_THAT(ana, Catch::Contains("bo participant access,browse\n") || Catch::Contains("bo participant access,browse away\n"));
  CHECK_THAT(bo, Catch::Contains("event perms ana bo access,browse"));
  CHECK_THAT(bo, Catch::Contains("event invited ana 127.0.0.1:"));
  // Accepting joined the session and brought ana's volume along.
  CHECK_THAT(bo, Catch::Contains("ok joined") && Catch::Contains("ok wrote " + dir.file("bo.png")));
  CHECK_THAT(bo, Catch::Contains("error: answer: no invitation, request or refused volume to answer"));  // answered once
  CHECK_THAT(ana, Catch::Contains("event joined bo") && Catch::Contains("ok users 2: ana bo"));
  auto collab = xs::ReadPng(dir.file("collab.png"));
  REQUIRE(collab.ok());
  CHECK(collab->height >= 400);  // participants, directory, privacy toggles and chat
}

TEST_CASE("The GUI refuses a volume path another member set until its user answers the question", "[gui][integration][session][security]") {
  if (!HaveXvfb()) return;
  TempDir dir;
  const std::string secret = test::WritePhantom(dir.file("secret.nrrd"), 16, 16, 8);
  test::Process m;
  const std::string addr = test::StartDaemon(&m, "session", {"--state", dir.file("s.state")}, dir.file("m.log"));
  REQUIRE(!addr.empty());
  test::Interactive bo;
  REQUIRE(bo.Start({"poly", "--ascii", "--user", "bo"}, dir.file("bo.log")));
  REQUIRE(bo.Command("session create " + addr).rfind("ok", 0) == 0);
  REQUIRE(bo.Command("session mode unregulated").rfind("ok", 0) == 0);
  const std::string invited = bo.Command("session invite ana");
  REQUIRE(invited.rfind("ok", 0) == 0);
  const size_t code_at = invited.find("invitation code ") + std::strlen("invitation code ");
  const std::string code = invited.substr(code_at, 16);
  // ana's GUI, no --data-root: bo's path is refused, the GUI keeps answering, then she agrees.
  test::WriteFile(dir.file("ana"), "collab join " + addr + " " + code + "\nwait volume-refused bo\nrender x " + dir.file("before.png") +
                                       " 32x32\nstate\nanswer yes\nrender x " + dir.file("after.png") +
                                       " 32x32\nsay done\nquit\n");
  const std::string ana_out = dir.file("ana.out");
  std::vector<std::string> prefix = kXvfb;
  prefix.insert(prefix.end(), {"/bin/sh", "-c", "\"$0\" poly --script " + dir.file("ana") + " --user ana > " + ana_out + " 2>&1"});
  test::RunResult run;
  std::thread gui([&] { run = test::RunShastra({}, prefix); });
  const bool joined = bo.WaitEvent("event joined ana", 120000);
  if (joined) CHECK(bo.Command("load x " + secret).rfind("ok", 0) == 0);
  const bool done = joined && bo.WaitEvent("event say ana done", 120000);
  if (!done) bo.Command("session leave");  // ana's script then fails its wait and quits
  gui.join();
  const std::string ana = test::ReadFileBytes(ana_out);
  INFO(ana);
  REQUIRE(joined);
  CHECK(done);
  CHECK(run.exit_code == 1);  // the refused render is an error line of the script
  CHECK_THAT(ana, Catch::Contains("event volume-refused bo x '" + secret + "'") && Catch::Contains("allow volume x"));
  CHECK_THAT(ana, Catch::Contains("error: volume 'x': 'bo' set its path to '" + secret + "'"));
  CHECK_THAT(ana, Catch::Contains("ok seq"));  // answering while refused
  CHECK_THAT(ana, Catch::Contains("ok x 16x16x8 u16 from '" + secret + "' (set by bo)"));
  CHECK_THAT(ana, Catch::Contains("ok wrote " + dir.file("after.png")));
  CHECK(xs::ReadPng(dir.file("after.png")).ok());
  CHECK_FALSE(xs::ReadPng(dir.file("before.png")).ok());
}

TEST_CASE("XS overlay primitives draw where they should", "[gui]") {
  xs::Canvas c(32, 32);
  const uint8_t red[3] = {255, 0, 0};
  xs::DrawLine(&c, 0, 0, 31, 31, red);
  for (int i = 0; i < 32; ++i) CHECK(c.pixel(i, i)[0] == 255);
  CHECK(c.pixel(5, 6)[0] == 0);
  xs::FillRect(&c, 10, 2, 4, 3, red);
  CHECK(c.pixel(12, 3)[0] == 255);
  CHECK(c.pixel(14, 3)[0] == 0);
  xs::Canvas m(21, 21);
  xs::DrawMarker(&m, 10, 10, 6, red);
  CHECK(m.pixel(10, 4)[0] == 255);   // the circle's top and the cross
  CHECK(m.pixel(16, 10)[0] == 255);
  CHECK(m.pixel(13, 13)[0] == 0);    // inside, off the cross
  const auto before = m.rgba;
  xs::DrawMarker(&m, -50, -50, 3, red);  // wholly outside: clipped, nothing drawn
  CHECK(m.rgba == before);
}

}  // namespace
}  // namespace shastra
