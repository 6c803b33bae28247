// bench/reference_bench.cc — big volumes named by their file (data by reference) on render servers.
//
// The paper's "Freddy" size, a 512x512x920 u16 Shepp-Logan phantom (460 MiB), written as raw NRRD
// to a temporary directory, rendered to 512x512 (trilinear, gradient shading, ct-bone, camera 10
// degrees above the horizon) for 6 frames turning 3 degrees: locally on every core, from the flat
// records (every voxel's, made before the first frame) and from records by brick (made as the
// first frame needs them, near the bone: what `shastra render` now uses), then on two fresh
// `renderd --threads 1 --data-root DIR` ($SHASTRA_BIN,
// default ./shastra) that read the file themselves — once with the client's block index of the
// file where the servers look for it (one user on one host), once with the servers' cache
// directory empty (each block hashed when first named). Every distributed frame is compared byte
// for byte with the local one. Reported: the first frame and the median of the later ones, their
// ratios to local, and each server's peak RSS against the volume's size. The targets on
// this machine: frame 0 <= 3x local's, later frames <= 1.3x, peak RSS <= 0.75x.
//
// The client's block index of the file is made before the servers start (a user rendering a file
// again has it; the first time costs a pass of SHA-256, reported on its own line).
//
// Then the same with the host index on two servers whose --cache-mb is half the volume each.
//
// Usage: reference_bench [--frames N] [--depth Z] [--elevation DEG]   (Z slices instead of 920)
// REFBENCH_VERBOSE=1 adds each distributed frame's time, cells and steals, each server's cast
// time and when its last result came (after the plan), and each server's memory at the end, on
// stderr.
#include <signal.h>
#include <stdlib.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "base/malloc_tuning.h"
#include "bench/daemon.h"
#include "bench/timing.h"
#include "renderd/client.h"
#include "renderd/index_cache.h"
#include "volume/bricked_records.h"
#include "volume/mapped.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

using bench::Clock;
using bench::Median;
using bench::Ms;

double g_elevation = 10;

RenderSettings View(double lo, double hi, double azimuth) {
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.azimuth = azimuth;
  s.camera.elevation = g_elevation;
  TfContext ctx;
  ctx.data_min = lo, ctx.data_max = hi;
  s.tf = ResolveTransferFunction("ct-bone", ctx).value();
  return s;
}

struct Row {
  std::string name;
  double first_ms = 0, later_ms = 0;
  long rss_kb[2] = {0, 0};
  bool identical = true;
};

int Main(int argc, char** argv) {
  int frames = 6;
  int64_t depth = 920;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--frames" && i + 1 < argc) frames = std::max(2, std::atoi(argv[++i]));
    else if (a == "--depth" && i + 1 < argc) depth = std::max(8, std::atoi(argv[++i]));
    else if (a == "--elevation" && i + 1 < argc) g_elevation = std::atof(argv[++i]);
    else {
      std::fprintf(stderr, "usage: reference_bench [--frames N] [--depth Z] [--elevation DEG]\n");
      return a == "--help" ? 0 : 2;
    }
  }
  ::signal(SIGPIPE, SIG_IGN);
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::path dir = fs::temp_directory_path() / ("reference_bench." + std::to_string(::getpid()));
  fs::create_directories(dir / "data", ec);
  fs::create_directories(dir / "empty-cache", ec);
  const std::string path = (dir / "data" / "freddy.nrrd").string();
  struct Cleanup {
    fs::path d;
    ~Cleanup() {
      std::error_code e;
      fs::remove_all(d, e);
    }
  } cleanup{dir};
  // The client's (and the first servers') cache of block indexes: this run's own.
  ::setenv("XDG_CACHE_HOME", (dir / "cache").c_str(), 1);
  std::vector<std::vector<uint8_t>> reference;
  Row local;
  std::vector<Row> local_rows;
  double lo = 0, hi = 0;
  uint64_t volume_bytes = 0;
  {
    auto phantom = MakePhantom(PhantomKind::kSheppLogan, {512, 512, depth}, ScalarType::kU16);
    if (!phantom.ok() || !WriteNrrd(phantom.value(), path, /*gzip=*/false).ok()) {
      std::fprintf(stderr, "reference_bench: cannot write %s\n", path.c_str());
      return 1;
    }
    const Volume& v = phantom.value();
    volume_bytes = v.data.size();
    ComputeRange(v, &lo, &hi);
    std::printf("reference_bench: 512x512x%lld u16 phantom (%.0f MiB) -> 512x512, trilinear, gradient, ct-bone, "
                "elevation %g, %d frames turning 3 deg; local on %d threads\n\n",
                static_cast<long long>(depth), volume_bytes / 1048576.0, g_elevation, frames, cores);
    // Local, as shastra render: the grid and records made before the first frame, reported apart.
    const Brick brick = WholeBrick(v);
    const auto t0 = Clock::now();
    auto grid = BlockGrid::Build(brick, cores);
    auto records = GradientVolume::Build(brick, cores);
    const double prep_ms = Ms(t0, Clock::now());
    std::unique_ptr<Renderer> previous;
    std::vector<double> later;
    for (int f = 0; f < frames; ++f) {
      const auto t = Clock::now();
      auto r = Renderer::Create(brick, View(lo, hi, 3.0 * f), grid, previous.get(), records);
      if (!r.ok()) return 1;
      RenderedImage img = r.value()->Render({0, 0, 512, 512}, cores);
      const double ms = Ms(t, Clock::now());
      if (f == 0) local.first_ms = ms;
      else later.push_back(ms);
      reference.push_back(std::move(img.rgba));
      previous = std::move(r.value());
    }
    local.later_ms = Median(later);
    local.name = "local-t" + std::to_string(cores) + " (grid+records " + std::to_string(static_cast<int>(prep_ms)) + " ms before)";
    // The same frames from records by brick, made as each frame's renderer asks (the first frame
    // pays for them): what a render server holds for its part of the image.
    auto store = std::make_shared<BrickedRecords>(v.dims, records->compact(), uint64_t{1} << 31);
    auto bricked = GradientVolume::Bricked(store);
    previous.reset();
    std::vector<double> blater;
    Row row;
    for (int f = 0; f < frames; ++f) {
      const auto t = Clock::now();
      auto r = Renderer::Create(brick, View(lo, hi, 3.0 * f), grid, previous.get(), bricked);
      if (!r.ok() || !r.value()->PrepareRecords({}, {}, cores)) return 1;
      RenderedImage img = r.value()->Render({0, 0, 512, 512}, cores);
      const double ms = Ms(t, Clock::now());
      if (f == 0) row.first_ms = ms;
      else blater.push_back(ms);
      row.identical = row.identical && img.rgba == reference[static_cast<size_t>(f)];
      previous = std::move(r.value());
    }
    row.later_ms = Median(blater);
    char name[128];
    std::snprintf(name, sizeof name, "local-t%d, records by brick (%.0f MiB)", cores, store->bytes() / 1048576.0);
    row.name = name;
    local_rows.push_back(row);
    previous.reset();
  }
  {
    auto mapped = MappedVolume::Open(path);
    if (!mapped.ok()) return 1;
    const auto t = Clock::now();
    MappedBlockIndex(*mapped.value(), kBlockSide, cores);
    std::printf("the client's block index of the file (SHA-256 of every block, once; kept): %.0f ms\n\n", Ms(t, Clock::now()));
  }
  std::vector<Row> rows;
  int rc = 0;
  // Two servers with their default budgets, with and without the host index; then two whose
  // --cache-mb is half the volume each (together they hold it: issue 14's "a volume larger than
  // a server's --cache-mb still renders on the fast path"), whose records give up what they have
  // not used lately to make room.
  const uint64_t half_mb = volume_bytes / 2 >> 20;
  for (int config = 0; config < 3; ++config) {
    const bool host_index = config != 1;
    Row row;
    row.name = host_index ? "2srv-t1, host index" : "2srv-t1, no host index";
    std::vector<std::string> args = {"renderd", "--listen", "127.0.0.1:0", "--threads", "1", "--data-root", (dir / "data").string()};
    if (config == 2) {
      row.name += ", --cache-mb " + std::to_string(half_mb);
      args.push_back("--cache-mb");
      args.push_back(std::to_string(half_mb));
    }
    if (!host_index) ::setenv("XDG_CACHE_HOME", (dir / "empty-cache").c_str(), 1);
    bench::Daemon a(args);
    bench::Daemon b(args);
    ::setenv("XDG_CACHE_HOME", (dir / "cache").c_str(), 1);
    if (a.address().empty() || b.address().empty()) {
      std::fprintf(stderr, "reference_bench: renderd did not start (is ./shastra built? set SHASTRA_BIN)\n");
      return 1;
    }
    auto mapped = MappedVolume::Open(path);
    if (!mapped.ok()) {
      std::fprintf(stderr, "reference_bench: %s\n", mapped.status().message().c_str());
      return 1;
    }
    DistributedOptions opt;
    opt.servers = {a.address(), b.address()};
    Coordinator coordinator(opt);
    std::vector<double> later;
    const bool verbose = std::getenv("REFBENCH_VERBOSE") != nullptr;
    for (int f = 0; f < frames; ++f) {
      DistributedStats stats;
      const double cpu0 = bench::ReadTaskCpu(::getpid(), "").total(), cpu_a = a.CpuSeconds(), cpu_b = b.CpuSeconds();
      const auto t = Clock::now();
      auto img = coordinator.Render(mapped.value(), View(lo, hi, 3.0 * f), &stats);
      const double ms = Ms(t, Clock::now());
      if (!img.ok()) {
        std::fprintf(stderr, "reference_bench: %s: %s\n", row.name.c_str(), img.status().message().c_str());
        rc = 1;
        break;
      }
      row.identical = row.identical && img->rgba == reference[static_cast<size_t>(f)];
      if (verbose) {
        double cast[2] = {0, 0};
        for (size_t i = 0; i < stats.cell_seconds.size() && i < stats.cell_server.size(); ++i) {
          if (stats.cell_server[i] == 0 || stats.cell_server[i] == 1) cast[stats.cell_server[i]] += stats.cell_seconds[i];
        }
        std::fprintf(stderr,
                     "frame %d: %.1f ms (plan %.1f), %zu cells, %zu stolen, %zu first read; cpu ms client %.0f, servers %.0f %.0f; cast ms %.1f %.1f; last result ms %.1f %.1f\n",
                     f, ms, 1e3 * stats.plan_seconds, stats.cells, stats.stolen, stats.blocks_first_read, 1e3 * (bench::ReadTaskCpu(::getpid(), "").total() - cpu0),
                     1e3 * (a.CpuSeconds() - cpu_a), 1e3 * (b.CpuSeconds() - cpu_b), 1e3 * cast[0], 1e3 * cast[1],
                     1e3 * stats.server_done_seconds[0], 1e3 * stats.server_done_seconds[1]);
      }
      if (f == 0) row.first_ms = ms;
      else later.push_back(ms);
    }
    row.later_ms = Median(later);
    row.rss_kb[0] = a.PeakRssKb(), row.rss_kb[1] = b.PeakRssKb();
    if (std::getenv("REFBENCH_VERBOSE")) {
      for (pid_t pid : {a.pid(), b.pid()}) {
        const std::string cmd = "grep -E 'VmHWM|RssAnon|RssFile' /proc/" + std::to_string(pid) + "/status | tr '\\n' ' ' >&2; echo >&2;"
                                "awk '/^[0-9a-f]+-/{m=$0} /^Rss:/{if ($2>4096) print $2\" kB \" m}' /proc/" + std::to_string(pid) + "/smaps | sort -rn | head -6 >&2";
        if (std::system(cmd.c_str()) != 0) std::fprintf(stderr, "(no status)\n");
      }
    }
    rows.push_back(row);
  }
  std::printf("%-44s %9s %9s %8s %8s %17s %s\n", "config", "1st ms", "later ms", "1st x", "later x", "peak RSS / volume",
              "image");
  std::printf("%-44s %9.0f %9.1f %8s %8s %17s\n", local.name.c_str(), local.first_ms, local.later_ms, "1", "1", "");
  for (const Row& r : local_rows) {
    std::printf("%-44s %9.0f %9.1f %8.2f %8.2f %17s %s\n", r.name.c_str(), r.first_ms, r.later_ms,
                r.first_ms / std::max(local.first_ms, 1e-3), r.later_ms / std::max(local.later_ms, 1e-3), "",
                r.identical ? "identical" : "DIFFERS");
    if (!r.identical) rc = 1;
  }
  for (const Row& r : rows) {
    char rss[64];
    std::snprintf(rss, sizeof rss, "%.2f / %.2f", r.rss_kb[0] * 1024.0 / volume_bytes, r.rss_kb[1] * 1024.0 / volume_bytes);
    std::printf("%-44s %9.0f %9.1f %8.2f %8.2f %17s %s\n", r.name.c_str(), r.first_ms, r.later_ms,
                r.first_ms / std::max(local.first_ms, 1e-3), r.later_ms / std::max(local.later_ms, 1e-3), rss,
                r.identical ? "identical" : "DIFFERS");
    if (!r.identical) rc = 1;
  }
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) {
  shastra::KeepFrameBuffers();  // as shastra render does
  return shastra::Main(argc, argv);
}
