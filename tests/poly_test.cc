// POLY's engine and command language, and `shastra poly --ascii` as a process.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <boost/archive/text_oarchive.hpp>
#include <boost/serialization/map.hpp>
#include <boost/serialization/string.hpp>
#include <cmath>
#include <sstream>

#include "kernel/kernel.h"
#include "poly/commands.h"
#include "poly/engine.h"
#include "poly/network.h"
#include "volume/extract.h"
#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

using test::TempDir;

bool Ok(const std::string& r) { return r.rfind("ok", 0) == 0; }

std::string PhantomFile(const TempDir& dir) { return test::WritePhantom(dir.file("head.nrrd"), 40, 36, 30); }

TEST_CASE("Interpreter commands change the view and render what shastra render renders", "[poly]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  CHECK_THAT(in.Execute("load head " + path), Catch::StartsWith("ok head 40x36x30 u16"));
  CHECK(in.Execute("view head azimuth 35") == "ok");
  CHECK(in.Execute("view head elevation -10") == "ok");
  CHECK(in.Execute("tf head preset ct-skin") == "ok");
  CHECK(in.Execute("shading head zbuffer") == "ok");
  CHECK(in.Execute("cutaway head add box:50%,-1,50%,101%,50%,101%") == "ok");
  CHECK_THAT(in.Execute("show head"), Catch::Contains("azimuth=35") && Catch::Contains("tf=ct-skin") &&
                                          Catch::Contains("cutaways=box:"));
  CHECK_THAT(in.Execute("render head " + dir.file("poly.png") + " 64x48"), Catch::StartsWith("ok wrote"));
  // The same view through the engine's settings and straight through the renderer.
  auto vol = ReadVolume(path);
  REQUIRE(vol.ok());
  RenderSettings s;
  s.width = 64, s.height = 48;
  s.camera.azimuth = 35, s.camera.elevation = -10;
  s.shading = Shading::kZBuffer;
  TfContext ctx;
  ComputeRange(vol.value(), &ctx.data_min, &ctx.data_max);
  s.tf = ResolveTransferFunction("ct-skin", ctx).value();
  s.cutaways = {ParseCutaway("box:50%,-1,50%,101%,50%,101%", vol->dims).value()};
  auto direct = RenderImage(vol.value(), s, 1);
  auto via = engine.Render("head", 64, 48, 1);
  REQUIRE(direct.ok());
  REQUIRE(via.ok());
  CHECK(via->rgba == direct->rgba);
}

TEST_CASE("time NAME T shows a 4D volume's time step; next and previous wrap round; bad steps are refused", "[poly]") {
  TempDir dir;
  const std::string path = test::WriteMovingCube(dir.file("run.nrrd"), 4);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  CHECK_THAT(in.Execute("load run " + path), Catch::StartsWith("ok run 48x48x48 u16") && Catch::Contains("4 time steps"));
  CHECK(in.Execute("time run") == "ok volume run at time step 0 of 4");
  CHECK(in.Execute("view side of run") == "ok view side shows run");
  CHECK(in.Execute("time side 2") == "ok volume run at time step 2 of 4");  // a view names its volume
  CHECK_THAT(in.Execute("show run"), Catch::Contains("time=2/4"));
  // What is rendered is that step, as shastra render --time 2 renders it.
  CHECK_THAT(in.Execute("render run " + dir.file("poly.png") + " 48x48"), Catch::StartsWith("ok wrote"));
  auto via = engine.Render("run", 48, 48, 1);
  ReadOptions o;
  o.time = 2;
  auto step = ReadVolume(path, o);
  REQUIRE(step.ok());
  auto settings = engine.ViewSettings("run", 48, 48);
  REQUIRE(settings.ok());
  auto direct = RenderImage(step.value(), settings.value(), 1);
  REQUIRE(via.ok());
  REQUIRE(direct.ok());
  CHECK(via->rgba == direct->rgba);
  o.time = 0;
  auto first = RenderImage(ReadVolume(path, o).value(), settings.value(), 1);
  REQUIRE(first.ok());
  CHECK(via->rgba != first->rgba);
  CHECK(engine.VolumeOf("run").value()->time_index == 2);  // only the step in use is held
  CHECK(in.Execute("time run next") == "ok volume run at time step 3 of 4");
  CHECK(in.Execute("time run next") == "ok volume run at time step 0 of 4");
  CHECK(in.Execute("time run previous") == "ok volume run at time step 3 of 4");
  CHECK_THAT(in.Execute("time run 4"), Catch::StartsWith("error") && Catch::Contains("has 4 time steps (0..3)"));
  CHECK_THAT(in.Execute("time run -1"), Catch::StartsWith("error") && Catch::Contains("not a time step"));
  CHECK_THAT(in.Execute("time run 1.5"), Catch::StartsWith("error") && Catch::Contains("not a time step"));
  CHECK_THAT(in.Execute("time nobody 1"), Catch::StartsWith("error") && Catch::Contains("no volume or view"));
  CHECK(in.Execute("time run") == "ok volume run at time step 3 of 4");  // unchanged by the errors
  // A volume of one step has only step 0; loading a new file starts at its first step.
  CHECK_THAT(in.Execute("load head " + PhantomFile(dir)), Catch::StartsWith("ok"));
  CHECK_THAT(in.Execute("time head 1"), Catch::StartsWith("error") && Catch::Contains("has 1 time step (0)"));
  CHECK_THAT(in.Execute("load run " + path), Catch::StartsWith("ok"));
  CHECK(in.Execute("time run") == "ok volume run at time step 0 of 4");
  // A state in which someone set a step the file lacks: the render says so.
  session::Action a;
  a.user = "bo", a.object = "volume/run", a.attr = "time", a.value = "9";
  REQUIRE(engine.Apply(a).ok());
  CHECK_THAT(in.Execute("render run " + dir.file("x.png") + " 16x16"), Catch::Contains("has 4 time steps (0..3), not 9"));
  a.value = "x";
  CHECK_FALSE(engine.Apply(a).ok());  // not a step: refused where every action is checked
}

TEST_CASE("view NAME from SIDE and orient NAME CODE show the patient as shastra render --view and --orient do",
          "[poly][orient]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  CHECK(in.Execute("orient head") == "ok volume head is LPS, axial (assumed: the file does not say)");
  CHECK(in.Execute("orient head lpi") == "ok volume head is LPI, axial (set in the session)");
  CHECK(in.Execute("orient head") == "ok volume head is LPI, axial (set in the session)");
  CHECK(in.Execute("view head azimuth 40") == "ok");
  CHECK(in.Execute("view head from left") == "ok");  // the turns start again from the named side
  CHECK_THAT(in.Execute("show head"), Catch::Contains("from=left") && !Catch::Contains("azimuth"));
  CHECK(in.Execute("view head elevation 15") == "ok");
  REQUIRE(Ok(in.Execute("render head " + dir.file("poly.png") + " 64x48")));
  REQUIRE(test::RunShastra({"render", path, "--orient", "LPI", "--view", "left", "--elevation", "15", "--size", "64x48",
                            "-o", dir.file("cli.png")}).exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("poly.png")) == test::ReadFileBytes(dir.file("cli.png")));
  // Slices in the reading convention, as shastra slice gives them.
  CHECK(Ok(in.Execute("mode head slice")));
  CHECK(Ok(in.Execute("slice head y 20")));
  auto slice = engine.Render("head", 64, 64, 1);
  REQUIRE(slice.ok());
  CHECK(Ok(in.Execute("orient head file")));
  CHECK(in.Execute("orient head") == "ok volume head is LPS, axial (assumed: the file does not say)");
  auto plain = engine.Render("head", 64, 64, 1);
  REQUIRE(plain.ok());
  CHECK(slice->rgba != plain->rgba);  // LPI's coronal slice is LPS's upside down
  CHECK_THAT(in.Execute("orient head LLS"), Catch::StartsWith("error") && Catch::Contains("same direction"));
  CHECK_THAT(in.Execute("view head from front"), Catch::StartsWith("error") && Catch::Contains("anterior, posterior"));
}

// A CT in HU (i16, 40^3, 1 mm): air, a head (a ball of 40 HU) and, unless `head_only`, a table
// (a slab of 300 HU) 4 mm below it.
std::string WriteHeadOnTable(const std::string& path, bool head_only) {
  std::vector<int16_t> v(40 * 40 * 40, -1000);
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 40; ++x) {
        const int dx = x - 20, dy = y - 20, dz = z - 24;
        int16_t& at = v[static_cast<size_t>((z * 40 + y) * 40 + x)];
        if (dx * dx + dy * dy + dz * dz <= 100) at = 40;
        if (!head_only && z >= 6 && z <= 9) at = 300;
      }
  test::WriteFile(path, "NRRD0004\ntype: int16\ndimension: 3\nsizes: 40 40 40\nendian: little\nencoding: raw\n\n" +
                            std::string(reinterpret_cast<const char*>(v.data()), v.size() * 2));
  return path;
}

TEST_CASE("remove-table NAME on shows only the largest body, as render --remove-table does", "[poly][presets]") {
  TempDir dir;
  const std::string both = WriteHeadOnTable(dir.file("both.nrrd"), false);
  const std::string head = WriteHeadOnTable(dir.file("head.nrrd"), true);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load ct " + both)));
  REQUIRE(Ok(in.Execute("tf ct preset ct-skin")));
  auto with = engine.Render("ct", 48, 48, 1);
  CHECK(in.Execute("remove-table ct on") == "ok volume ct: only the largest body is shown");
  auto without = engine.Render("ct", 48, 48, 1);
  REQUIRE(Ok(in.Execute("load alone " + head)));
  REQUIRE(Ok(in.Execute("tf alone preset ct-skin")));
  auto alone = engine.Render("alone", 48, 48, 1);
  REQUIRE((with.ok() && without.ok() && alone.ok()));
  CHECK(with->rgba != without->rgba);
  CHECK(without->rgba == alone->rgba);  // the table gone, the head as it is
  CHECK(in.Execute("remove-table ct off") == "ok volume ct: every body is shown");
  CHECK(engine.Render("ct", 48, 48, 1)->rgba == with->rgba);
  CHECK_THAT(in.Execute("remove-table ct maybe"), Catch::Contains("usage: remove-table NAME on|off"));
  // Slices of a CT in HU: the head's brain window by default; a preset by name.
  REQUIRE(Ok(in.Execute("mode ct slice")));
  auto brain = engine.Render("ct", 40, 40, 1);
  CHECK(in.Execute("windowlevel ct preset bone") == "ok window 2800 level 600 (bone)");
  CHECK_THAT(in.Execute("show ct"), Catch::Contains("level=600") && Catch::Contains("window=2800"));
  auto bone = engine.Render("ct", 40, 40, 1);
  CHECK(in.Execute("windowlevel ct preset brain") == "ok window 80 level 40 (brain)");
  auto brain_again = engine.Render("ct", 40, 40, 1);
  REQUIRE((brain.ok() && bone.ok() && brain_again.ok()));
  CHECK(brain->rgba == brain_again->rgba);  // the default was the brain window
  CHECK(brain->rgba != bone->rgba);
  CHECK_THAT(in.Execute("windowlevel ct preset liver"), Catch::Contains("is not brain, subdural"));
  REQUIRE(Ok(in.Execute("mode ct volume")));
  // The command line's flag does the same.
  REQUIRE(test::RunShastra({"render", both, "--remove-table", "--tf", "ct-skin", "--size", "48x48", "-o",
                            dir.file("cli.png")}).exit_code == 0);
  REQUIRE(test::RunShastra({"render", head, "--tf", "ct-skin", "--size", "48x48", "-o", dir.file("alone.png")}).exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("cli.png")) == test::ReadFileBytes(dir.file("alone.png")));
}

TEST_CASE("render NAME,NAME OUT,OUT renders views differing in cutaways in one pass, each as alone", "[poly][views]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  REQUIRE(Ok(in.Execute("view cut of head")));
  REQUIRE(Ok(in.Execute("view deep of head")));
  REQUIRE(Ok(in.Execute("view slab of head")));
  for (const char* v : {"head", "cut", "deep", "slab"}) {
    REQUIRE(Ok(in.Execute(std::string("view ") + v + " azimuth 30")));
    REQUIRE(Ok(in.Execute(std::string("tf ") + v + " preset ct-skin")));
  }
  REQUIRE(Ok(in.Execute("cutaway cut add box:50%,-1,50%,101%,50%,101%")));
  REQUIRE(Ok(in.Execute("cutaway deep add plane:0,-1,0,-10")));
  REQUIRE(Ok(in.Execute("mode slab slice")));  // not a volume render: rendered on its own
  const std::string all = dir.file("a.png") + "," + dir.file("b.png") + "," + dir.file("c.png") + "," + dir.file("d.png");
  const std::string r = in.Execute("render head,cut,deep,slab " + all + " 64x48");
  CHECK_THAT(r, Catch::StartsWith("ok rendered 4 views: ") && Catch::Contains("% of samples shared; wrote "));
  const int pct = std::atoi(r.c_str() + std::string("ok rendered 4 views: ").size());
  CHECK(pct > 0);
  CHECK(pct < 100);  // the cut views see deeper than the uncut one
  // Each file is the one rendering that view alone writes.
  const char* alone[] = {"head", "cut", "deep", "slab"};
  const char* files[] = {"a.png", "b.png", "c.png", "d.png"};
  for (int i = 0; i < 4; ++i) {
    INFO(alone[i]);
    REQUIRE(Ok(in.Execute(std::string("render ") + alone[i] + " " + dir.file("one.png") + " 64x48")));
    CHECK(test::ReadFileBytes(dir.file("one.png")) == test::ReadFileBytes(dir.file(files[i])));
  }
  CHECK(test::ReadFileBytes(dir.file("a.png")) != test::ReadFileBytes(dir.file("b.png")));
  // Mismatched lists are refused before anything is written.
  CHECK_THAT(in.Execute("render head,cut " + dir.file("x.png") + " 64x48"),
             Catch::Contains("2 views need as many outputs"));
  CHECK_THAT(in.Execute("render head,cut " + dir.file("x.png") + "," + dir.file("x.png")),
             Catch::Contains("two views would write"));
  CHECK_THAT(in.Execute("render head,nope " + dir.file("x.png") + "," + dir.file("y.png")), Catch::Contains("nope"));
  CHECK(::access(dir.file("x.png").c_str(), F_OK) != 0);
}

TEST_CASE("render NAME,NAME on render servers casts each cell once for the views, each as alone", "[poly][views][integration]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  test::Process server;
  const std::string address = test::StartDaemon(&server, "renderd", {"--threads", "1"}, dir.file("r.log"));
  REQUIRE(!address.empty());
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  REQUIRE(Ok(in.Execute("view cut of head")));
  REQUIRE(Ok(in.Execute("cutaway cut add box:50%,-1,50%,101%,50%,101%")));
  REQUIRE(Ok(in.Execute("render-on servers " + address)));
  SharedSamples shared;
  auto both = engine.RenderViews({"head", "cut"}, 48, 40, 1, &shared);
  REQUIRE(both.ok());
  CHECK(shared.shared > 0);
  CHECK(!engine.last_cells().empty());  // rendered on the server
  for (size_t i = 0; i < 2; ++i) {
    auto alone = engine.Render(i == 0 ? "head" : "cut", 48, 40, 1);
    REQUIRE(alone.ok());
    CHECK(both.value()[i].rgba == alone->rgba);
  }
  CHECK(both.value()[0].rgba != both.value()[1].rgba);
}

TEST_CASE("A misspelt view name is an error naming the views, not a new view", "[poly]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  REQUIRE(Ok(in.Execute("view left of head")));
  const std::string before = engine.state().Digest();
  CHECK_THAT(in.Execute("view haed azimuth 30"),
             Catch::StartsWith("error: no view 'haed'; did you mean 'head'?") && Catch::Contains("views: head, left") &&
                 Catch::Contains("view haed of VOLUME"));
  CHECK_THAT(in.Execute("cutaway lfet add box:0,0,0,1,1,1"), Catch::Contains("did you mean 'left'?"));
  CHECK_THAT(in.Execute("tf nobody preset ct-skin"), Catch::Contains("no view 'nobody'"));
  // What is wrong with the value is said first.
  CHECK_THAT(in.Execute("view haed azimuth lots"), Catch::Contains("azimuth: 'lots' is not a number"));
  CHECK(engine.state().Digest() == before);
  CHECK(engine.state().objects.count("view/haed") == 0);
  // The view of a loaded volume and a made view take attributes as before.
  CHECK(in.Execute("view head azimuth 30") == "ok");
  CHECK(in.Execute("view left azimuth 60") == "ok");
}

TEST_CASE("Interpreter renders cross sections and isosurfaces of a view too", "[poly]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  CHECK(in.Execute("mode head slice") == "ok");
  CHECK(in.Execute("slice head y 17") == "ok");
  auto slice = engine.Render("head", 40, 30, 1);
  REQUIRE(slice.ok());
  auto vol = ReadVolume(path);
  SliceSpec spec;
  spec.axis = 1, spec.index = 17, spec.width = 40, spec.height = 30;
  auto direct = ExtractSlice(vol.value(), spec);
  REQUIRE(direct.ok());
  // The phantom is a head CT stored as HU + 1024: the brain window, as shastra slice gives it.
  Window brain;
  REQUIRE(DefaultCtWindow(vol.value(), &brain) == "brain");
  CHECK(brain.level == 1064);
  CHECK(slice->rgba == ApplyWindow(direct.value(), brain, Colormap::kGrey).rgba);
  // Data that is no CT (8-bit values) gets the slice's 1st..99th percentile.
  Volume mri = vol.value();
  mri.type = ScalarType::kU8;
  mri.data.resize(mri.voxel_count());
  for (uint64_t i = 0; i < mri.voxel_count(); ++i) mri.data[i] = static_cast<uint8_t>(vol->value(i) / 10);
  Window none;
  CHECK(DefaultCtWindow(mri, &none).empty());
  CHECK(CtOffset(mri) == -1);
  CHECK(CtOffset(vol.value()) == 1024);
  // Window/level instead of the default window.
  CHECK(in.Execute("windowlevel head 500 1000") == "ok");
  auto windowed = engine.Render("head", 40, 30, 1);
  REQUIRE(windowed.ok());
  CHECK(windowed->rgba == ApplyWindow(direct.value(), Window{1000, 500}, Colormap::kGrey).rgba);
  CHECK_THAT(in.Execute("windowlevel head 0 1000"), Catch::Contains("positive"));
  CHECK_THAT(in.Execute("slice head y 36"), Catch::StartsWith("ok"));
  CHECK_THAT(in.Execute("render head " + dir.file("x.png") + " 40x30"), Catch::Contains("outside 0..35 on axis y"));
  CHECK_THAT(in.Execute("slice head w 3"), Catch::Contains("not x, y or z"));
  CHECK(in.Execute("mode head iso") == "ok");
  CHECK(in.Execute("iso head 1800") == "ok");
  auto iso = engine.Render("head", 48, 48, 1);
  REQUIRE(iso.ok());
  // The mesh (OSMesa, the ray caster's camera) lines up with the ray caster's own view of the
  // same isosurface: the same pixels covered, at about the same depth.
  CHECK(in.Execute("view head azimuth 35") == "ok");
  CHECK(in.Execute("view head elevation 20") == "ok");
  CHECK(in.Execute("view head zoom 2.5") == "ok");
  CHECK(in.Execute("iso head 500") == "ok");  // the head's outside: solid behind it (the skull alone is a thin shell)
  auto mesh = engine.Render("head", 96, 96, 1);
  REQUIRE(mesh.ok());
  // The process's one GL context, used at another size in between, draws the same frame again.
  REQUIRE(engine.Render("head", 40, 72, 1).ok());
  auto again = engine.Render("head", 96, 96, 1);
  REQUIRE(again.ok());
  CHECK((again->rgba == mesh->rgba && again->depth == mesh->depth));
  auto settings = engine.ViewSettings("head", 96, 96);
  REQUIRE(settings.ok());
  settings->tf = TransferFunction{};
  settings->tf.opacity = {{499, 0}, {500, 1}};
  settings->tf.color = {{500, 1, 1, 1}};
  settings->shading = Shading::kNone;
  settings->jitter = false;
  auto cast = RenderImage(vol.value(), settings.value(), 1);
  REQUIRE(cast.ok());
  size_t agree = 0, both = 0, close = 0, only_mesh = 0;
  for (size_t i = 0; i < mesh->depth.size(); ++i) {
    const bool a = mesh->depth[i] != kNoDepth, b = cast->depth[i] != kNoDepth;
    agree += a == b;
    only_mesh += a && !b;
    if (a && b) {
      ++both;
      close += std::fabs(mesh->depth[i] - cast->depth[i]) < 2.0f;  // millimetres
    }
  }
  const size_t either = both + (mesh->depth.size() - agree);
  INFO(agree << " of " << mesh->depth.size() << " agree; " << both << " of " << either << " covered by both; " << close
             << " within 2 mm; " << only_mesh << " only in the mesh");
  CHECK(both * 100 > either * 85);  // the silhouettes overlap (intersection over union > 0.85)
  CHECK(both > 1000);
  CHECK(close > both * 9 / 10);
  CHECK(in.Execute("mode head volume") == "ok");
  auto volume = engine.Render("head", 48, 48, 1);
  REQUIRE(volume.ok());
  CHECK(iso->rgba != volume->rgba);
  const size_t hit = static_cast<size_t>(std::count_if(iso->depth.begin(), iso->depth.end(), [](float d) { return d != kNoDepth; }));
  CHECK(hit > 48 * 48 / 40);  // an opaque surface covers part of the image (the skull, ~5% here)
}

TEST_CASE("Edited transfer-function points carry their own colours; the others keep the preset's", "[poly]") {
  auto points = ParseTfPoints("900:0;1000:0.6:#ff8000;1100:0");
  REQUIRE(points.ok());
  REQUIRE(points->size() == 3);
  CHECK_FALSE(points.value()[0].has_color);
  CHECK(points.value()[1].has_color);
  CHECK(points.value()[1].rgb == std::array<uint8_t, 3>{255, 128, 0});
  CHECK(FormatTfPoints(points.value()) == "900:0;1000:0.6:#ff8000;1100:0");
  for (const char* bad : {"900:0;1000:0.6:#ff80", "900:0:red", "900:2", "900", "1000:0;900:0", "900:0:#ff8000:1", "900:0:"}) {
    CAPTURE(bad);
    CHECK_FALSE(ParseTfPoints(bad).ok());
  }
  CHECK_THAT(ParseTfPoints("900:0:#12345g").status().message(), Catch::Contains("is not #RRGGBB"));
  // Through a view: the coloured point's colour, and the preset's colour at the others' values.
  TempDir dir;
  const std::string path = PhantomFile(dir);
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  auto preset = engine.ViewSettings("head", 8, 8);
  REQUIRE(preset.ok());
  CHECK(in.Execute("opacity head 900:0;1000:0.6;1100:0") == "ok");
  auto plain = engine.ViewSettings("head", 8, 8);
  REQUIRE(plain.ok());
  CHECK(plain->tf.Color(1000) == preset->tf.Color(1000));  // no colours given: the preset's stay
  CHECK(in.Execute("opacity head 900:0;1000:0.6:#ff8000;1100:0") == "ok");
  auto coloured = engine.ViewSettings("head", 8, 8);
  REQUIRE(coloured.ok());
  CHECK(coloured->tf.Color(1000) == std::array<double, 3>{1.0, 128 / 255.0, 0.0});
  CHECK(coloured->tf.Color(900) == preset->tf.Color(900));
  CHECK(coloured->tf.Color(1100) == preset->tf.Color(1100));
  CHECK_THAT(in.Execute("opacity head 900:0:#ff80"), Catch::StartsWith("error: opacity: colour '#ff80'"));
}

TEST_CASE("save-state writes the shared state as text; load-state makes it the state again, or changes nothing", "[poly]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);  // absolute, as save-state writes it
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE(Ok(in.Execute("load head " + path)));
  REQUIRE(Ok(in.Execute("view head azimuth 35")));
  REQUIRE(Ok(in.Execute("opacity head 900:0;1000:0.6:#ff8000;1100:0")));
  REQUIRE(Ok(in.Execute("view side of head")));
  const std::string before = engine.state().Digest();
  CHECK(in.Execute("save-state " + dir.file("s.state")) == "ok saved 3 objects (4 attributes) to " + dir.file("s.state"));
  CHECK_THAT(test::ReadFileBytes(dir.file("s.state")), Catch::Contains("view/head azimuth 35\n") &&
                                                          Catch::Contains("volume/head path " + path + "\n"));
  REQUIRE(Ok(in.Execute("unload head")));
  REQUIRE(Ok(in.Execute("view side zoom 2")));
  CHECK_THAT(in.Execute("load-state " + dir.file("s.state")), Catch::StartsWith("ok loaded 3 objects from "));
  CHECK(engine.state().Digest() == before);
  auto img = engine.Render("head", 16, 16, 1);
  CHECK(img.ok());
  // A wrong line names itself, and nothing changes; so does a file that is not there.
  test::WriteFile(dir.file("bad.state"), "# a comment\nview/head azimuth 10\nview/head zoom lots\n");
  CHECK_THAT(in.Execute("load-state " + dir.file("bad.state")), Catch::Contains("bad.state:3: zoom: 'lots' is not a number"));
  test::WriteFile(dir.file("odd.state"), "head azimuth 10\n");
  CHECK_THAT(in.Execute("load-state " + dir.file("odd.state")), Catch::Contains("odd.state:1: 'head' is not volume/NAME or view/NAME"));
  test::WriteFile(dir.file("long.state"), "view/head azimuth 10 20\n");
  CHECK_THAT(in.Execute("load-state " + dir.file("long.state")), Catch::Contains("expected OBJECT ATTRIBUTE VALUE"));
  CHECK_THAT(in.Execute("load-state " + dir.file("none.state")), Catch::Contains("cannot open"));
  CHECK(engine.state().Digest() == before);
  CHECK_THAT(in.Execute("save-state " + dir.file("no/such/dir/s.state")), Catch::StartsWith("error: save-state: cannot write"));
}

TEST_CASE("Interpreter errors name what was wrong and change nothing", "[poly]") {
  TempDir dir;
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  const std::string before = engine.state().Digest();
  CHECK_THAT(in.Execute("load head " + dir.file("missing.nrrd")), Catch::StartsWith("error:") && Catch::Contains("missing.nrrd"));
  CHECK_THAT(in.Execute("view head spin 3"), Catch::Contains("not azimuth, elevation"));
  CHECK_THAT(in.Execute("view head azimuth lots"), Catch::Contains("azimuth: 'lots' is not a number"));
  CHECK_THAT(in.Execute("tf head preset rainbow"), Catch::Contains("not ct-bone"));
  CHECK_THAT(in.Execute("cutaway head add box:1,2"), Catch::StartsWith("error: cutaway:"));
  CHECK_THAT(in.Execute("mode head hologram"), Catch::Contains("not volume, iso or slice"));
  // A view that does not exist is not made by setting one of its attributes (a typo).
  CHECK_THAT(in.Execute("view head azimuth 30"), Catch::Contains("no view 'head'") && Catch::Contains("load NAME PATH"));
  CHECK_THAT(in.Execute("render head " + dir.file("x.png")), Catch::Contains("no volume 'head' is loaded"));
  CHECK_THAT(in.Execute("frobnicate"), Catch::Contains("unknown command") && Catch::Contains("help"));
  CHECK_THAT(in.Execute("load bad/name " + dir.file("x")), Catch::Contains("is not a name"));
  CHECK_THAT(in.Execute("render-options codec lzma"), Catch::Contains("codec 'lzma' is not rle0, zstd or none"));
  CHECK_THAT(in.Execute("render-options partition equal:0"), Catch::Contains("partition 'equal:0' is not equal:SIZE"));
  CHECK_THAT(in.Execute("render-options partition adaptive:9,3"), Catch::Contains("0 <= MIN_KB < MAX_KB"));
  CHECK_THAT(in.Execute("render-options in-flight"), Catch::StartsWith("error: usage: render-options"));
  CHECK(in.Execute("render-options") == "ok render-options partition=equal:64 codec=rle0 in-flight=3 cache=on servers=0");
  CHECK(in.Execute("render-options partition adaptive:16,512 cache off") ==
        "ok render-options partition=adaptive:16,512 codec=rle0 in-flight=3 cache=off servers=0");
  CHECK_THAT(in.Execute("view head pan 3"), Catch::Contains("pan: '3' is not X,Y"));
  CHECK(engine.state().Digest() == before);
  CHECK(in.Execute("# a comment") == "ok");
  CHECK(in.Execute("") == "ok");
  CHECK_THAT(in.Execute("help"), Catch::Contains("load NAME PATH") && Catch::Contains("render NAME OUT.png"));
  // help NAME: only that command's lines, with what each does.
  const std::string view = in.Execute("help view");
  CHECK_THAT(view, Catch::StartsWith("ok view NAME azimuth") && Catch::Contains("view NAME of VOLUME: another view") &&
                       !Catch::Contains("load NAME PATH"));
  CHECK_THAT(in.Execute("help load-state"), Catch::Contains("save-state FILE | load-state FILE: write the shared state"));
  CHECK_THAT(in.Execute("help frob"), Catch::StartsWith("error: help: no command 'frob'"));
  CHECK_FALSE(in.done());
  CHECK(in.Execute("quit") == "ok bye");
  CHECK(in.done());
}

TEST_CASE("SharedState: the same actions in the same order give the same digest; snapshots round-trip", "[poly]") {
  poly::Engine a, b;
  std::vector<session::Action> actions;
  for (int i = 0; i < 50; ++i) {
    session::Action act;
    act.seq = static_cast<uint64_t>(i + 1);
    act.user = i % 2 ? "ana" : "bo";
    act.object = "view/v" + std::to_string(i % 3);
    act.attr = i % 4 ? "azimuth" : "zoom";
    act.value = std::to_string(1 + i);
    actions.push_back(act);
  }
  for (const auto& act : actions) {
    REQUIRE(a.Apply(act).ok());
    REQUIRE(b.Apply(act).ok());
  }
  CHECK(a.state().Digest() == b.state().Digest());
  CHECK(a.state().seq == 50);
  // Another order, another state.
  poly::Engine c;
  for (auto it = actions.rbegin(); it != actions.rend(); ++it) REQUIRE(c.Apply(*it).ok());
  CHECK(c.state().Digest() != a.state().Digest());
  // A snapshot restores the same state.
  auto restored = session::SharedState::Load(a.state().Save());
  REQUIRE(restored.ok());
  CHECK(restored->Digest() == a.state().Digest());
  CHECK(restored->seq == 50);
  // It keeps who set each volume's path; an archive from before path_setters loads with none.
  session::SharedState paths;
  REQUIRE(paths.Apply({1, "bo", "volume/x", "path", "/data/x.nrrd"}).ok());
  REQUIRE(paths.Apply({2, "ana", "volume/y", "path", "/data/y.nrrd"}).ok());
  REQUIRE(paths.Apply({3, "ana", "volume/y", "*", ""}).ok());
  auto kept = session::SharedState::Load(paths.Save());
  REQUIRE(kept.ok());
  CHECK(kept->path_setters == std::map<std::string, std::string>{{"volume/x", "bo"}});
  std::ostringstream old_archive;  // objects and seq only, as written before
  {
    boost::archive::text_oarchive ar(old_archive);
    ar << paths.objects << paths.seq;
  }
  auto old = session::SharedState::Load(old_archive.str());
  REQUIRE(old.ok());
  CHECK(old->Digest() == paths.Digest());
  CHECK(old->path_setters.empty());
  auto broken = session::SharedState::Load("22 serialization::archive 19 garbage");
  REQUIRE_FALSE(broken.ok());
  CHECK(broken.status().code() == Code::kCorrupt);
  // Removing an object.
  session::Action rm;
  rm.object = "view/v0", rm.attr = "*";
  REQUIRE(a.Apply(rm).ok());
  CHECK(a.state().objects.count("view/v0") == 0);
}

// bo's action, as the session link applies it in ana's engine.
Status SetBy(poly::Engine* e, const std::string& user, const std::string& name, const std::string& path) {
  session::Action a;
  a.user = user, a.object = "volume/" + name, a.attr = "path", a.value = path;
  return e->Apply(a);
}

TEST_CASE("A volume path someone else set opens only under a data root (realpath) or once trusted", "[poly][security]") {
  TempDir dir;
  REQUIRE(::mkdir(dir.file("root").c_str(), 0700) == 0);
  const std::string inside = test::WritePhantom(dir.file("root/in.nrrd"), 8, 8, 8);
  const std::string outside = test::WritePhantom(dir.file("out.nrrd"), 8, 8, 8);
  REQUIRE(::symlink(outside.c_str(), dir.file("root/link.nrrd").c_str()) == 0);
  poly::Engine e;
  CHECK_THAT(e.SetDataRoots({dir.file("nowhere")}).message(), Catch::Contains("--data-root") && Catch::Contains("nowhere"));
  REQUIRE(e.SetDataRoots({dir.file("root/")}).ok());
  // Under the root: opened (by its resolved name), and no refusal is queued.
  REQUIRE(SetBy(&e, "bo", "x", inside).ok());
  CHECK(e.TakeRefusals().empty());
  CHECK(e.OpenVolume("x").ok());
  // Outside it, by name, by `..` and by a symlink inside the root: refused, naming who and how.
  for (const std::string& path : {outside, dir.file("root/../out.nrrd"), dir.file("root/link.nrrd")}) {
    INFO(path);
    REQUIRE(SetBy(&e, "bo", "x", path).ok());
    const auto refused = e.TakeRefusals();
    REQUIRE(refused.size() == 1);
    CHECK((refused[0].name == "x" && refused[0].user == "bo" && refused[0].path == path));
    auto v = e.OpenVolume("x");
    REQUIRE_FALSE(v.ok());
    CHECK_THAT(v.status().message(), Catch::Contains("'bo' set its path") && Catch::Contains("allow volume x") &&
                                         Catch::Contains("--data-root"));
  }
  // Trusted (this user typed it or agreed to it): opened as it is.
  e.Trust(dir.file("root/link.nrrd"));
  CHECK(e.OpenVolume("x").ok());
  // A snapshot's volumes are checked the same way; it does not say who set them.
  session::SharedState snap;
  snap.objects["volume/y"]["path"] = outside;
  e.Reset(snap);
  const auto refused = e.TakeRefusals();
  REQUIRE(refused.size() == 1);
  CHECK(refused[0].user.empty());
  CHECK_THAT(e.OpenVolume("y").status().message(), Catch::Contains("snapshot"));
}

TEST_CASE("A FIFO named *.nii, a device or a socket is refused at once, never read", "[poly][security]") {
  TempDir dir;
  REQUIRE(::mkfifo(dir.file("pipe.nii").c_str(), 0600) == 0);
  REQUIRE(::mkfifo(dir.file("pipe.nrrd").c_str(), 0600) == 0);
  for (const std::string& path : {dir.file("pipe.nii"), dir.file("pipe.nrrd"), std::string("/dev/zero")}) {
    INFO(path);
    auto v = ReadVolume(path);  // no writer on the FIFO: a blocking open would never return
    REQUIRE_FALSE(v.ok());
    CHECK(v.status().code() == Code::kUnsupported);
    CHECK_THAT(v.status().message(), Catch::Contains("only regular files and DICOM directories"));
  }
  CHECK_THAT(ReadVolume(dir.file("pipe.nii")).status().message(), Catch::Contains("is a FIFO"));
  CHECK_THAT(ReadNifti(dir.file("pipe.nii")).status().message(), Catch::Contains("is a FIFO"));
  CHECK_THAT(ReadVolume("/dev/zero").status().message(), Catch::Contains("character device"));
  // A directory that is no DICOM series is refused too, after a bounded scan.
  test::WriteFile(dir.file("notes.txt"), "not a slice\n");
  CHECK_THAT(ReadVolume(dir.path()).status().message(), Catch::Contains("no DICOM images found"));
}

TEST_CASE("Notice::Line prints a typed notice as the ASCII interface's event line", "[poly]") {
  using T = poly::Notice::Type;
  // A manager's event: its fields, the empty ones left out.
  CHECK(poly::Notice::Of(xdr::SessionEvent{7, "say", "ana", "hello there", "", ""}).Line() == "event say ana hello there");
  CHECK(poly::Notice::Of(xdr::SessionEvent{0, "perms", "bob", "", "access,browse", ""}).Line() ==
        "event perms bob access,browse");
  CHECK(poly::Notice::Of(xdr::SessionEvent{0, "joined", "bob", "", "", ""}).Line() == "event joined bob");
  // The link's own news keeps its sentences (man shastra-poly(1)).
  CHECK(poly::Notice{T::kLost, "lost", "h:1", "connection reset", "", ""}.Line() ==
        "event lost h:1 (connection reset); reconnecting");
  CHECK(poly::Notice{T::kReconnected, "reconnected", "h:1", "42", "", ""}.Line() == "event reconnected h:1 after seq 42");
  CHECK(poly::Notice{T::kGaveUp, "gave-up", "h:1", "", "", ""}.Line() == "event gave up on h:1");
  CHECK(poly::Notice{T::kBadSnapshot, "error", "", "line 3: no '='", "", ""}.Line() ==
        "event error: bad snapshot from the manager: line 3: no '='");
}

TEST_CASE("shastra poly --ascii answers one line per command and registers with a kernel", "[poly][integration]") {
  TempDir dir;
  const std::string path = PhantomFile(dir);
  test::WriteFile(dir.file("script"), "load head " + path + "\nview head azimuth 20\nrender head " + dir.file("s.png") +
                                          " 32x32\nview head tilt 3\nstate\nquit\nview head azimuth 99\n");
  auto r = test::RunShastra({"poly", "--ascii", "--script", dir.file("script"), "--user", "ana"});
  CHECK(r.exit_code == 1);  // the script had an error
  const auto lines = std::count(r.out.begin(), r.out.end(), '\n');
  CHECK(lines == 6);  // nothing after quit
  CHECK_THAT(r.out, Catch::Contains("ok wrote") && Catch::Contains("error: view: 'tilt'") && Catch::Contains("ok seq 0 digest"));
  auto gui = test::RunShastra({"poly"});
  CHECK(gui.exit_code == 2);
  CHECK_THAT(gui.err, Catch::Contains("--ascii"));
  // Registered in the kernel's directory under the user's name while it runs.
  test::Process k;
  const std::string ka = test::StartDaemon(&k, "kernel", {}, dir.file("k.log"));
  REQUIRE(!ka.empty());
  // A POLY reading its commands from a FIFO: registered (its readiness line) while it waits.
  const std::string fifo = dir.file("in");
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  test::Process p;
  const std::string ready = p.Start({"poly", "--ascii", "--script", fifo, "--user", "ana", "--kernel", ka},
                                    "poly registered", dir.file("p.log"));
  REQUIRE(!ready.empty());
  auto dir_now = kernel::List(ka, "", 5000);
  REQUIRE(dir_now.ok());
  CHECK(std::any_of(dir_now->entries.begin(), dir_now->entries.end(),
                    [](const auto& e) { return e.service == "poly" && e.user == "ana"; }));
  CHECK_THAT(test::RunShastra({"ls", "--kernel", ka}).out, Catch::Contains("poly") && Catch::Contains("ana"));
  {
    const int w = ::open(fifo.c_str(), O_WRONLY);
    REQUIRE(w >= 0);
    const std::string quit = "quit\n";
    REQUIRE(::write(w, quit.data(), quit.size()) == static_cast<ssize_t>(quit.size()));
    ::close(w);
  }
  // Gone from the directory once it has quit.
  CHECK(test::Eventually([&] {
    auto d = kernel::List(ka, "", 5000);
    return d.ok() && std::none_of(d->entries.begin(), d->entries.end(), [](const auto& e) { return e.service == "poly"; });
  }));
}

}  // namespace
}  // namespace shastra
