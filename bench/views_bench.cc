// bench/views_bench.cc — views that differ only in their cutaways, cast in one pass
// (Renderer::RenderViews, the paper's §4 "render the parts common to both views only once")
// against rendering each view on its own, on CThead (../shared/data, or $SHASTRA_DATA; the
// 256^3 Shepp-Logan phantom when it is absent, said so): 512x512, trilinear, gradient shading,
// the camera 15 degrees above the head's horizon (CThead's z runs from the top of the head down:
// roll 180), a translucent skin over bone (ct-skin-bone; ct-skin is now an opaque skin) and bone (ct-bone). Two views: the whole head
// and the head with the octant towards the eye cut away; four views: four different octants
// towards the eye cut away. Separate renders share the grid, records and classification (as
// POLY's do from frame to frame): only the casting differs. Each side runs --passes times in
// turns; its figure is its fastest pass (interference only adds time). Every image is compared
// byte for byte with its separate render; a difference fails the benchmark. The last rows do the
// same on two render servers (2 x renderd --threads 1, $SHASTRA_BIN, default ./shastra).
// Usage: views_bench [--passes N] [--threads N]
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "base/malloc_tuning.h"
#include "bench/daemon.h"
#include "bench/timing.h"
#include "renderd/client.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

using bench::Clock;
using bench::Ms;

Cutaway Octant(const Dims& d, bool high_x, bool high_z) {
  // Towards the eye: low y (the eye is on the -y side at azimuth 0).
  Cutaway c;
  c.kind = Cutaway::Kind::kBox;
  const double hx = 0.5 * (d[0] - 1), hy = 0.5 * (d[1] - 1), hz = 0.5 * (d[2] - 1);
  c.v = {high_x ? hx : -1.0, -1.0, high_z ? hz : -1.0, high_x ? d[0] + 0.0 : hx, hy, high_z ? d[2] + 0.0 : hz};
  return c;
}

struct Row {
  std::string name;
  double separate = 1e30, together = 1e30, shared = 0;
  bool identical = true;
};

// The scene: 512x512, 15 degrees above the head's horizon, trilinear, gradient shading, `tf`.
RenderSettings Scene(const Volume& v, const char* tf) {
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.elevation = -15;
  s.camera.roll = 180;
  s.sampler = Sampler::kTrilinear;
  s.shading = Shading::kGradient;
  s.tf = ResolveTransferFunction(tf, ctx).value();
  return s;
}

Row Measure(const std::string& name, const Volume& v, const char* tf, const ViewCuts& views, int threads, int passes) {
  Row row;
  row.name = name;
  const Brick brick = WholeBrick(v);
  const RenderSettings s = Scene(v, tf);
  const auto grid = BlockGrid::Build(brick, threads);
  const auto records = GradientVolume::Build(brick, threads);
  auto base = Renderer::Create(brick, s, grid, nullptr, records);
  if (!base.ok()) {
    std::fprintf(stderr, "views_bench: %s\n", base.status().ToString().c_str());
    std::exit(1);
  }
  std::vector<std::unique_ptr<Renderer>> alone;
  for (const auto& cuts : views) {
    RenderSettings one = s;
    one.cutaways = cuts;
    alone.push_back(std::move(Renderer::Create(brick, one, grid, base.value().get(), records).value()));
  }
  const Rect all{0, 0, s.width, s.height};
  std::vector<std::vector<uint8_t>> reference(views.size());
  for (int p = 0; p < passes; ++p) {
    auto t0 = Clock::now();
    for (size_t i = 0; i < views.size(); ++i) reference[i] = alone[i]->Render(all, threads).rgba;
    row.separate = std::min(row.separate, Ms(t0, Clock::now()));
    SharedSamples shared;
    t0 = Clock::now();
    const std::vector<RenderedImage> imgs = base.value()->RenderViews(all, views, threads, &shared);
    row.together = std::min(row.together, Ms(t0, Clock::now()));
    row.shared = shared.SharedFraction();
    for (size_t i = 0; i < views.size(); ++i) row.identical = row.identical && imgs[i].rgba == reference[i];
  }
  return row;
}

// The same on two `renderd --threads 1` ($SHASTRA_BIN, default ./shastra): each view's frame on
// its own (Coordinator::Render, the block cache warm) against the views in one frame
// (Coordinator::RenderViews: each cell cast once for all of them on its server).
Row MeasureServers(const std::string& name, const Volume& v, const char* tf, const ViewCuts& views, int passes) {
  Row row;
  row.name = name;
  bench::Daemon a({"renderd", "--listen", "127.0.0.1:0", "--threads", "1"});
  bench::Daemon b({"renderd", "--listen", "127.0.0.1:0", "--threads", "1"});
  if (a.address().empty() || b.address().empty()) {
    std::fprintf(stderr, "views_bench: renderd did not start (is ./shastra built? set SHASTRA_BIN)\n");
    std::exit(1);
  }
  const RenderSettings s = Scene(v, tf);
  DistributedOptions opt;
  opt.servers = {a.address(), b.address()};
  Coordinator coordinator(opt);
  const auto volume = std::shared_ptr<const Volume>(&v, [](const Volume*) {});
  DistributedStats stats;
  (void)coordinator.Render(volume, s, &stats);  // the servers' caches filled first
  std::vector<std::vector<uint8_t>> reference(views.size());
  for (int p = 0; p < passes; ++p) {
    auto t0 = Clock::now();
    for (size_t i = 0; i < views.size(); ++i) {
      RenderSettings one = s;
      one.cutaways = views[i];
      auto img = coordinator.Render(volume, one, &stats);
      if (!img.ok()) std::exit(1);
      reference[i] = img->rgba;
    }
    row.separate = std::min(row.separate, Ms(t0, Clock::now()));
    SharedSamples shared;
    t0 = Clock::now();
    auto imgs = coordinator.RenderViews(volume, s, views, &stats, &shared);
    row.together = std::min(row.together, Ms(t0, Clock::now()));
    if (!imgs.ok()) std::exit(1);
    row.shared = shared.SharedFraction();
    for (size_t i = 0; i < views.size(); ++i) row.identical = row.identical && imgs.value()[i].rgba == reference[i];
  }
  return row;
}

int Main(int argc, char** argv) {
  int passes = 3, threads = 2;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--passes") && i + 1 < argc) passes = std::max(1, std::atoi(argv[++i]));
    else if (!std::strcmp(argv[i], "--threads") && i + 1 < argc) threads = std::max(1, std::atoi(argv[++i]));
    else {
      std::fprintf(stderr, "usage: views_bench [--passes N] [--threads N]\n");
      return 2;
    }
  }
  const std::string data = std::getenv("SHASTRA_DATA") ? std::getenv("SHASTRA_DATA") : "../shared/data";
  auto ct = ReadVolume(data + "/CThead.nhdr");
  std::string what = "CThead";
  if (!ct.ok()) {
    std::printf("views_bench: no CThead (%s); the 256^3 Shepp-Logan phantom instead\n", ct.status().message().c_str());
    ct = MakePhantom(PhantomKind::kSheppLogan, {256, 256, 256}, ScalarType::kU16);
    what = "phantom";
  }
  if (!ct.ok()) return 1;
  const Volume& v = ct.value();
  std::printf("views_bench: %s %lldx%lldx%lld, 512x512, %d threads, fastest of %d passes in turns\n\n", what.c_str(),
              static_cast<long long>(v.dims[0]), static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]),
              threads, passes);
  const ViewCuts two = {{}, {Octant(v.dims, true, false)}};
  const ViewCuts four = {{Octant(v.dims, false, false)}, {Octant(v.dims, true, false)}, {Octant(v.dims, false, true)},
                         {Octant(v.dims, true, true)}};
  std::vector<Row> rows;
  for (const char* tf : {"ct-skin-bone", "ct-bone"}) {
    rows.push_back(Measure(std::string("2 views (none, an octant), ") + tf, v, tf, two, threads, passes));
    rows.push_back(Measure(std::string("4 views (4 octants), ") + tf, v, tf, four, threads, passes));
  }
  rows.push_back(MeasureServers("2 renderd: 2 views, ct-skin-bone", v, "ct-skin-bone", two, passes));
  rows.push_back(MeasureServers("2 renderd: 4 octants, ct-skin-bone", v, "ct-skin-bone", four, passes));
  std::printf("%-38s %12s %12s %7s %8s %s\n", "scene", "separate ms", "one pass ms", "ratio", "shared", "images");
  int rc = 0;
  for (const Row& r : rows) {
    std::printf("%-38s %12.1f %12.1f %7.2f %7.0f%% %s\n", r.name.c_str(), r.separate, r.together,
                r.together / r.separate, 100.0 * r.shared, r.identical ? "identical" : "DIFFER");
    if (!r.identical) rc = 1;
  }
  std::printf("\ntargets: 2 views <= 0.65 of separate, 4 views <= 0.45\n");
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) {
  shastra::KeepFrameBuffers();  // as shastra render does
  return shastra::Main(argc, argv);
}
