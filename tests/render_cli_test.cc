// `shastra render` and `make demo` end to end, through the real binary; real scans when present.
#include <catch2/catch.hpp>

#include <png.h>

#include <cstring>

#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra {
namespace {

using test::RunShastra;
using test::TempDir;

// Fraction of pixels that differ from the background, and how many distinct grey levels appear:
// a shaded image has both many covered pixels and many levels.
struct ImageFacts {
  double covered = 0;
  int levels = 0;
};
ImageFacts Facts(const xs::Canvas& c) {
  ImageFacts f;
  std::vector<bool> seen(256, false);
  size_t covered = 0;
  for (size_t i = 0; i < c.rgba.size(); i += 4) {
    if (c.rgba[i] || c.rgba[i + 1] || c.rgba[i + 2]) ++covered;
    seen[c.rgba[i + 1]] = true;
  }
  f.covered = static_cast<double>(covered) / (c.rgba.size() / 4);
  for (bool s : seen) f.levels += s;
  return f;
}

TEST_CASE("make demo runs end to end and writes a shaded PNG", "[cli][demo]") {
  TempDir dir;
  // The same recipe as the README's first command, on a small phantom in a scratch directory.
  const std::string cmd = "make -s --no-print-directory demo DEMO_SIZE=48x48x48 DEMO_DIR=" + dir.path() + " > " +
                          dir.file("log") + " 2>&1";
  const int rc = std::system(cmd.c_str());
  INFO(test::ReadFileBytes(dir.file("log")));
  REQUIRE(rc == 0);
  auto png = xs::ReadPng(dir.file("demo.png"));
  REQUIRE(png.ok());
  CHECK(png->width == 512);
  CHECK(png->height == 512);
  const ImageFacts f = Facts(png.value());
  CHECK(f.covered > 0.2);
  CHECK(f.levels > 50);
}

TEST_CASE("shastra render writes the image, the depth image and statistics", "[cli]") {
  TempDir dir;
  REQUIRE(RunShastra({"phantom", "--size", "40x40x40", "-o", dir.file("p.nrrd")}).exit_code == 0);
  auto r = RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("a.png"), "--size", "64x48", "--depth",
                       dir.file("d.png"), "--stats", "--tf", "ct-bone", "--threads", "1"});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("rays ") && Catch::Contains("samples ") && Catch::Contains("skipped ") &&
                        Catch::Contains("terminated "));
  auto img = xs::ReadPng(dir.file("a.png"));
  REQUIRE(img.ok());
  CHECK(img->width == 64);
  CHECK(img->height == 48);
  // The depth image is 16-bit grey: 65535 where nothing was hit, smaller where the skull is.
  png_image depth;
  std::memset(&depth, 0, sizeof depth);
  depth.version = PNG_IMAGE_VERSION;
  REQUIRE(png_image_begin_read_from_file(&depth, dir.file("d.png").c_str()));
  CHECK((depth.format & PNG_FORMAT_FLAG_LINEAR) != 0);
  depth.format = PNG_FORMAT_LINEAR_Y;
  std::vector<uint16_t> d(64 * 48);
  REQUIRE(png_image_finish_read(&depth, nullptr, d.data(), 0, nullptr));
  CHECK(d[0] == 65535);                  // a corner: background
  CHECK(d[24 * 64 + 32] < 65535);        // the centre: the skull
  // Same bytes with more threads.
  REQUIRE(RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("b.png"), "--size", "64x48", "--tf", "ct-bone",
                      "--threads", "3"}).exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("a.png")) == test::ReadFileBytes(dir.file("b.png")));
}

TEST_CASE("shastra render --frames reports per-frame times and writes every frame", "[cli]") {
  TempDir dir;
  REQUIRE(RunShastra({"phantom", "--size", "32x32x32", "-o", dir.file("p.nrrd")}).exit_code == 0);
  auto r = RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("f-%02d.png"), "--size", "32x32", "--frames",
                       "3", "--rotate", "30"});
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("frames: 3") && Catch::Contains("median") && Catch::Contains("max"));
  for (const char* f : {"f-00.png", "f-01.png", "f-02.png"}) CHECK(xs::ReadPng(dir.file(f)).ok());
  CHECK(test::ReadFileBytes(dir.file("f-00.png")) != test::ReadFileBytes(dir.file("f-01.png")));
  // --pan moves every frame's camera after --rotate has turned it: frame 1 is the 30-degree view panned.
  REQUIRE(RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("g-%02d.png"), "--size", "32x32", "--frames", "2",
                      "--rotate", "30", "--pan", "4,-2"}).exit_code == 0);
  REQUIRE(RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("g.png"), "--size", "32x32", "--azimuth", "30",
                      "--pan", "4,-2"}).exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("g-01.png")) == test::ReadFileBytes(dir.file("g.png")));
  CHECK(test::ReadFileBytes(dir.file("g-01.png")) != test::ReadFileBytes(dir.file("f-01.png")));
}

TEST_CASE("shastra render --frames N --time-step K animates through a 4D file's time steps", "[cli]") {
  TempDir dir;
  const std::string file = test::WriteMovingCube(dir.file("run.nrrd"), 4);
  const std::vector<std::string> look = {"--size", "48x48", "--tf", "grey", "--elevation", "20"};
  auto with = [&](std::vector<std::string> args) {
    args.insert(args.end(), look.begin(), look.end());
    return RunShastra(args);
  };
  std::vector<std::string> single;
  for (int t = 0; t < 4; ++t) {
    REQUIRE(with({"render", file, "--time", std::to_string(t), "-o", dir.file("t" + std::to_string(t) + ".png")}).exit_code == 0);
    single.push_back(test::ReadFileBytes(dir.file("t" + std::to_string(t) + ".png")));
  }
  CHECK(single[0] != single[1]);
  // From step 1, 2 steps a frame, wrapping round: 1, 3, 1, 3 (the camera stays: --rotate is 0).
  auto r = with({"render", file, "--time", "1", "--frames", "4", "--time-step", "2", "-o", dir.file("a-%d.png")});
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("showing 2 of 4 time steps (from 1, +2 a frame)"));
  for (int f = 0; f < 4; ++f) {
    INFO("frame " << f);
    CHECK(test::ReadFileBytes(dir.file("a-" + std::to_string(f) + ".png")) == single[f % 2 ? 3 : 1]);
  }
  // Backwards, on a render server: every frame as the local step, and only the blocks the cube
  // moved through are sent again (the server caches blocks by their contents).
  test::Process server;
  const std::string addr = test::StartDaemon(&server, "renderd", {"--threads", "1"}, dir.file("r.log"));
  REQUIRE(!addr.empty());
  for (const bool send : {true, false}) {
    INFO((send ? "voxels sent" : "by reference"));
    std::vector<std::string> args = {"render", file, "--time", "3", "--frames", "4", "--time-step", "-1", "--servers",
                                     addr, "--stats", "-o", dir.file("s-%d.png")};
    if (send) args.push_back("--send-data");
    auto d = with(args);
    REQUIRE(d.exit_code == 0);
    for (int f = 0; f < 4; ++f) {
      INFO("frame " << f);
      CHECK(test::ReadFileBytes(dir.file("s-" + std::to_string(f) + ".png")) == single[3 - f]);
    }
    if (!send) continue;
    std::vector<double> mb;
    for (size_t at = d.out.find("frame "); at != std::string::npos; at = d.out.find("\nframe ", at + 1)) {
      const size_t sent = d.out.find(" cells, ", at);
      if (sent == std::string::npos) break;
      mb.push_back(std::atof(d.out.c_str() + sent + 8));
    }
    REQUIRE(mb.size() == 4);
    INFO(d.out);
    CHECK(mb[0] > 0.05);  // the whole step (48^3 u16 = 0.22 MB before compression)
    for (int f = 1; f < 4; ++f) CHECK(mb[f] < 0.5 * mb[0]);
  }
  // A file of one step, or --time-step without --frames: refused, saying why.
  REQUIRE(RunShastra({"phantom", "--size", "16x16x16", "-o", dir.file("one.nrrd")}).exit_code == 0);
  auto one = RunShastra({"render", dir.file("one.nrrd"), "--frames", "2", "--time-step", "1", "-o", dir.file("x.png")});
  CHECK(one.exit_code != 0);
  CHECK_THAT(one.err, Catch::Contains("--time-step needs a file of several time steps"));
  auto lone = RunShastra({"render", file, "--time-step", "1", "-o", dir.file("x.png")});
  CHECK(lone.exit_code == 2);
  CHECK_THAT(lone.err, Catch::Contains("--time-step needs --frames N"));
}

TEST_CASE("shastra render rejects bad options with exit status 2 and names them", "[cli]") {
  TempDir dir;
  REQUIRE(RunShastra({"phantom", "--size", "16x16x16", "-o", dir.file("p.nrrd")}).exit_code == 0);
  struct Case {
    std::vector<std::string> extra;
    const char* words;
  };
  const std::vector<Case> cases = {
      {{"--sampler", "cubic"}, "--sampler"},   {{"--shading", "phong"}, "--shading"},
      {{"--size", "0x10"}, "--size"},          {{"--step", "0"}, "--step"},
      {{"--tf", "no-such-tf"}, "ct-bone"},     {{"--cutaway", "box:1,2"}, "--cutaway"},
      {{"--termination", "2"}, "--termination"}, {{"--azimth", "3"}, "did you mean --azimuth"},
      {{"--at", "1,2,3"}, "--eye"},            {{"--threads", "zero"}, "--threads"},
      {{"--pan", "5"}, "--pan: '5' needs 2 comma-separated numbers"},
  };
  for (const auto& c : cases) {
    std::vector<std::string> args = {"render", dir.file("p.nrrd"), "-o", dir.file("x.png")};
    args.insert(args.end(), c.extra.begin(), c.extra.end());
    auto r = RunShastra(args);
    INFO(c.extra[0] << " -> " << r.err);
    CHECK(r.exit_code == 2);
    CHECK_THAT(r.err, Catch::StartsWith("shastra render: error:") && Catch::Contains(c.words));
  }
  auto missing = RunShastra({"render", dir.file("nope.nrrd"), "-o", dir.file("x.png")});
  CHECK(missing.exit_code == 1);
  CHECK_THAT(missing.err, Catch::Contains("nope.nrrd"));
  auto unwritable = RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("no/such/dir/x.png")});
  CHECK(unwritable.exit_code == 1);
  CHECK_THAT(unwritable.err, Catch::Contains("x.png"));
}

TEST_CASE("Real CT scans render to non-blank shaded images", "[render][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found (a fresh clone has no ../shared): skipping the real-scan renders");
    return;
  }
  struct Scan {
    const char* file;
    const char* tf;
    double roll, azimuth;
  };
  for (const Scan& s : {Scan{"CThead.nhdr", "ct-bone", 180, 30}, Scan{"InVesalius_Cranium.nhdr", "ct-skin", 0, 180}}) {
    auto vol = ReadVolume(data + "/" + s.file);
    REQUIRE(vol.ok());
    RenderSettings settings;
    settings.width = settings.height = 128;
    settings.camera.roll = s.roll;
    settings.camera.azimuth = s.azimuth;
    TfContext ctx;
    ComputeRange(vol.value(), &ctx.data_min, &ctx.data_max);
    auto tf = ResolveTransferFunction(s.tf, ctx);
    REQUIRE(tf.ok());
    settings.tf = tf.value();
    for (Shading shading : {Shading::kZBuffer, Shading::kGradient}) {
      settings.shading = shading;
      auto img = RenderImage(vol.value(), settings, 2);
      REQUIRE(img.ok());
      xs::Canvas c(128, 128);
      c.rgba = img->rgba;
      const ImageFacts f = Facts(c);
      INFO(s.file << " " << ShadingName(shading) << " covered " << f.covered << " levels " << f.levels);
      CHECK(f.covered > 0.08);
      CHECK(f.levels > 60);  // shaded, not a flat silhouette
      CHECK(img->stats.terminated > 1000);
    }
  }
}

}  // namespace
}  // namespace shastra
