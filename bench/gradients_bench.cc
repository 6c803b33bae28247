// bench/gradients_bench.cc — trilinear casting from precomputed gradient records (what local
// renders use) against casting straight from the voxels (GradientVolume::Direct: what render
// servers use), on the scenes users look at: the real CT scans with a bone and a translucent
// skin-over-bone transfer function, and the paper's "Freddy" size (512x512x920 u16 Shepp–Logan
// phantom), camera 20 degrees above the horizon, 512x512, one thread, best of --repeat in this one
// process. Each pair of images is compared byte for byte; a difference fails the benchmark.
// Usage: gradients_bench [--repeat N] [--no-freddy]   (SHASTRA_DATA: the scans, default ../shared/data)
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

struct Row {
  std::string scene;
  double build = 0, records = 1e30, direct = 1e30;
  bool same = true;
};

// One scene: builds the records once (timed), then casts with each `repeat` times.
Row Measure(const std::string& name, const Volume& v, const std::string& tf, int repeat) {
  Row row;
  row.scene = name;
  const Brick brick = WholeBrick(v);
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.elevation = 20;
  s.camera.azimuth = 30;
  s.shading = Shading::kGradient;
  s.sampler = Sampler::kTrilinear;
  s.tf = ResolveTransferFunction(tf, ctx).value();
  const auto grid = BlockGrid::Build(brick, 1);
  const auto t0 = Clock::now();
  const auto records = GradientVolume::Build(brick, 1);
  row.build = Seconds(t0, Clock::now());
  auto with_records = Renderer::Create(brick, s, grid, nullptr, records);
  auto direct = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Direct(brick));
  if (!with_records.ok() || !direct.ok()) {
    std::fprintf(stderr, "gradients_bench: error: %s\n",
                 (with_records.ok() ? direct.status() : with_records.status()).ToString().c_str());
    std::exit(1);
  }
  const Rect all{0, 0, s.width, s.height};
  for (int i = 0; i < repeat; ++i) {
    const auto a = Clock::now();
    const CellImage ra = with_records.value()->Cast(all, 1);
    const auto b = Clock::now();
    const CellImage rd = direct.value()->Cast(all, 1);
    const auto c = Clock::now();
    row.records = std::min(row.records, Seconds(a, b));
    row.direct = std::min(row.direct, Seconds(b, c));
    row.same = row.same && ra.rgba == rd.rgba &&
               std::memcmp(ra.depth.data(), rd.depth.data(), ra.depth.size() * sizeof(float)) == 0;
  }
  return row;
}

int Main(int argc, char** argv) {
  int repeat = 3;
  bool freddy = true;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--repeat" && i + 1 < argc) {
      repeat = std::max(1, std::atoi(argv[++i]));
    } else if (a == "--no-freddy") {
      freddy = false;
    } else {
      std::fprintf(stderr, "usage: gradients_bench [--repeat N] [--no-freddy]\n"
                           "  trilinear casting from gradient records against casting from the voxels (render servers)\n");
      return a == "--help" ? 0 : 2;
    }
  }
  std::vector<Row> rows;
  const std::string data = std::getenv("SHASTRA_DATA") ? std::getenv("SHASTRA_DATA") : "../shared/data";
  auto head = ReadVolume(data + "/CThead.nhdr");
  if (head.ok()) {
    rows.push_back(Measure("CThead, ct-bone", head.value(), "ct-bone", repeat));
    rows.push_back(Measure("CThead, ct-skin-bone (translucent skin over bone)", head.value(), "ct-skin-bone", repeat));
  } else {
    std::printf("(CThead not read: %s; the scans are skipped)\n", head.status().message().c_str());
  }
  if (freddy) {
    auto f = MakePhantom(PhantomKind::kSheppLogan, {512, 512, 920}, ScalarType::kU16);
    if (!f.ok()) {
      std::fprintf(stderr, "gradients_bench: error: %s\n", f.status().ToString().c_str());
      return 1;
    }
    rows.push_back(Measure("Freddy size (512x512x920 u16 phantom), ct-bone", f.value(), "ct-bone", repeat));
  }
  std::printf("%-50s %12s %12s %12s %7s %s\n", "scene (512x512, elevation 20, 1 thread)", "build rec.", "cast rec.",
              "cast direct", "ratio", "bytes");
  bool ok = true;
  for (const Row& r : rows) {
    std::printf("%-50s %10.0f ms %10.0f ms %10.0f ms %7.2f %s\n", r.scene.c_str(), r.build * 1e3, r.records * 1e3,
                r.direct * 1e3, r.direct / r.records, r.same ? "identical" : "DIFFER");
    ok = ok && r.same;
  }
  return ok ? 0 : 1;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) { return shastra::Main(argc, argv); }
