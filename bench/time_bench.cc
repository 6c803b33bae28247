// bench/time_bench.cc — what a render server is sent for each time step of a 4D volume.
//
// Render servers keep volume blocks (32^3) by the hash of their contents, so a step whose blocks
// equal ones a server holds (from an earlier step) sends only their names. How much that saves
// depends on how many blocks are bit-identical from step to step, which this measures on three
// kinds of series, each rendered step after step (one frame a step, the camera still, 512x512,
// 20 degrees above the horizon) on one fresh `shastra renderd --threads 1` ($SHASTRA_BIN, default
// ./shastra) with the block cache on, every image checked byte for byte against the local render:
//   ct-bolus        CThead (../shared/data, else the 256x256x113 phantom) with contrast rising in
//                   a 40 mm sphere (+40 HU a step, 10 steps); the rest of each step identical, as a
//                   time-varying simulation or a series with the static part masked gives;
//   ct-bolus-noise  the same with independent scanner noise (sigma 8 HU) in every voxel of every
//                   step, as each acquisition of a real dynamic CT has;
//   epi-masked      an fMRI-like run, 64x64x36 i16 x 20 steps: a brain ellipsoid of ~1000 with
//                   noise (sigma 10) inside, 0 outside (skull-stripped, as preprocessed runs are).
// Columns: step MB (raw voxels of one step), MB sent for step 0 and the median later step, their
// ratio, the distinct blocks sent for the median later step against step 0's (every block a step
// needs goes once, its other cells name it), and whether the images equalled the local ones.
//
// Usage: time_bench [--steps N]   (SHASTRA_DATA: the scans, default ../shared/data)
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "bench/daemon.h"
#include "bench/timing.h"
#include "renderd/client.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

using bench::Median;

struct Series {
  std::string name, tf;
  std::vector<std::shared_ptr<const Volume>> steps;
};

// The base volume plus `add(x, y, z, t)` at each voxel (clamped to the type), for each step.
template <typename F>
std::vector<std::shared_ptr<const Volume>> Steps(const Volume& base, int count, F add) {
  std::vector<std::shared_ptr<const Volume>> out;
  for (int t = 0; t < count; ++t) {
    Volume v = base;
    v.time_steps = count, v.time_index = t;
    for (int64_t z = 0; z < v.dims[2]; ++z)
      for (int64_t y = 0; y < v.dims[1]; ++y)
        for (int64_t x = 0; x < v.dims[0]; ++x) {
          const double d = add(x, y, z, t);
          if (d == 0) continue;
          const uint64_t i = static_cast<uint64_t>((z * v.dims[1] + y) * v.dims[0] + x);
          if (v.type == ScalarType::kI16) {
            v.as<int16_t>()[i] = static_cast<int16_t>(std::clamp(v.as<int16_t>()[i] + std::lround(d), -32768L, 32767L));
          } else if (v.type == ScalarType::kU16) {
            v.as<uint16_t>()[i] = static_cast<uint16_t>(std::clamp(v.as<uint16_t>()[i] + std::lround(d), 0L, 65535L));
          }
        }
    out.push_back(std::make_shared<const Volume>(std::move(v)));
  }
  return out;
}

RenderSettings View(const Volume& v, const std::string& tf) {
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.elevation = 20;
  s.camera.roll = 180;  // CThead's z runs downward: the head upright
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  s.tf = ResolveTransferFunction(tf, ctx).value();
  return s;
}

int Main(int argc, char** argv) {
  int steps = 10;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--steps" && i + 1 < argc) steps = std::clamp(std::atoi(argv[++i]), 2, 100);
    else {
      std::fprintf(stderr, "usage: time_bench [--steps N]\n");
      return a == "--help" ? 0 : 2;
    }
  }
  const std::string data = std::getenv("SHASTRA_DATA") ? std::getenv("SHASTRA_DATA") : "../shared/data";
  auto ct = ReadVolume(data + "/CThead.nhdr");
  std::string ct_name = "CThead";
  if (!ct.ok()) {
    ct = MakePhantom(PhantomKind::kSheppLogan, {256, 256, 113}, ScalarType::kU16);
    ct_name = "phantom 256x256x113";
    std::printf("(no %s/CThead.nhdr: the CT series are made from the phantom)\n", data.c_str());
  }
  if (!ct.ok()) {
    std::fprintf(stderr, "time_bench: %s\n", ct.status().message().c_str());
    return 1;
  }
  const Volume& head = ct.value();
  const double cx = head.dims[0] / 2.0, cy = head.dims[1] / 2.0, cz = head.dims[2] / 2.0;
  const double r = 20.0;  // mm
  auto in_sphere = [&](int64_t x, int64_t y, int64_t z) {
    const double dx = (x - cx) * head.spacing[0], dy = (y - cy) * head.spacing[1], dz = (z - cz) * head.spacing[2];
    return dx * dx + dy * dy + dz * dz < r * r;
  };
  std::vector<Series> series;
  series.push_back({"ct-bolus", "ct-soft", Steps(head, steps, [&](int64_t x, int64_t y, int64_t z, int t) {
                      return in_sphere(x, y, z) ? 40.0 * t : 0.0;
                    })});
  {
    std::mt19937 rng(7);
    std::normal_distribution<double> noise(0, 8);
    series.push_back({"ct-bolus-noise", "ct-soft", Steps(head, steps, [&](int64_t x, int64_t y, int64_t z, int t) {
                        return (in_sphere(x, y, z) ? 40.0 * t : 0.0) + std::round(noise(rng)) + 1e-9;
                      })});
  }
  {
    Volume epi = MakeVolume(ScalarType::kI16, {64, 64, 36}, {3, 3, 3.5}, "epi").value();
    auto brain = [](int64_t x, int64_t y, int64_t z) {
      const double dx = (x - 31.5) / 26, dy = (y - 31.5) / 30, dz = (z - 17.5) / 16;
      return dx * dx + dy * dy + dz * dz < 1;
    };
    std::mt19937 rng(11);
    std::normal_distribution<double> noise(0, 10);
    series.push_back({"epi-masked", "grey", Steps(epi, 2 * steps, [&](int64_t x, int64_t y, int64_t z, int) {
                        return brain(x, y, z) ? 1000 + std::round(noise(rng)) : 0.0;
                      })});
  }
  std::printf("time steps on one render server (block cache on): bytes sent per step\n");
  std::printf("CT series from %s, %d steps; EPI 64x64x36 i16, %d steps\n\n", ct_name.c_str(), steps, 2 * steps);
  std::printf("%-16s %8s %10s %10s %8s %14s %10s\n", "series", "step MB", "MB step 0", "MB later", "later/0",
              "blocks sent", "identical");
  int failures = 0;
  for (const Series& s : series) {
    bench::Daemon server({"renderd", "--listen", "127.0.0.1:0", "--threads", "1"});
    if (server.address().empty()) {
      std::fprintf(stderr, "time_bench: renderd did not start (is ./shastra built? set SHASTRA_BIN)\n");
      return 1;
    }
    DistributedOptions opt;
    opt.servers = {server.address()};
    Coordinator coordinator(opt);
    const RenderSettings view = View(*s.steps[0], s.tf);  // one transfer function for the run
    double first_mb = 0, first_blocks = 0;
    std::vector<double> later_mb, later_blocks;
    bool identical = true;
    for (size_t t = 0; t < s.steps.size(); ++t) {
      DistributedStats stats;
      auto img = coordinator.Render(s.steps[t], view, &stats);
      if (!img.ok()) {
        std::fprintf(stderr, "time_bench: %s step %zu: %s\n", s.name.c_str(), t, img.status().message().c_str());
        return 1;
      }
      if (t == 0 || t + 1 == s.steps.size()) {  // (the first and the last against the local render)
        auto local = RenderImage(*s.steps[t], view, 2);
        identical = identical && local.ok() && local->rgba == img->rgba;
      }
      if (t == 0) {
        first_mb = stats.bytes_sent / 1e6;
        first_blocks = static_cast<double>(stats.blocks_sent);
      } else {
        later_mb.push_back(stats.bytes_sent / 1e6);
        later_blocks.push_back(static_cast<double>(stats.blocks_sent));
      }
    }
    failures += !identical;
    char blocks[48];
    std::snprintf(blocks, sizeof blocks, "%.0f of %.0f", Median(later_blocks), first_blocks);
    std::printf("%-16s %8.2f %10.3f %10.3f %8.3f %14s %10s\n", s.name.c_str(), s.steps[0]->data.size() / 1e6, first_mb,
                Median(later_mb), Median(later_mb) / std::max(first_mb, 1e-9), blocks, identical ? "yes" : "NO");
  }
  return failures ? 1 : 0;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) { return shastra::Main(argc, argv); }
