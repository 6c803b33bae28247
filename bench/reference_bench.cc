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
// directory empty (each block hashed when first named). Every frame is rendered by each config
// in turn (local flat, local by brick, then each pair of servers), so that each frame's figures
// come from the same moment of a machine whose speed drifts, and is compared byte for byte with
// the local one. Reported: the first frame and the median of the later ones, and against the
// local renders (flat: x; by brick, what `shastra render` does: xb) the first frame's ratio and
// the median of the later frames' ratios to the same frame's, and each server's peak RSS against
// the volume's size. The targets on this machine: frame 0 <= 3x local's, later frames <=
// 1.3x, peak RSS <= 0.75x.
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
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <tuple>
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
  double lo = 0, hi = 0;
  uint64_t volume_bytes = 0;
  auto phantom = MakePhantom(PhantomKind::kSheppLogan, {512, 512, depth}, ScalarType::kU16);
  if (!phantom.ok() || !WriteNrrd(phantom.value(), path, /*gzip=*/false).ok()) {
    std::fprintf(stderr, "reference_bench: cannot write %s\n", path.c_str());
    return 1;
  }
  const Volume& v = phantom.value();
  volume_bytes = v.data.size();
  ComputeRange(v, &lo, &hi);
  std::printf("reference_bench: 512x512x%lld u16 phantom (%.0f MiB) -> 512x512, trilinear, gradient, ct-bone, "
              "elevation %g, %d frames turning 3 deg; local on %d threads; each frame rendered by every config in "
              "turn\n\n",
              static_cast<long long>(depth), volume_bytes / 1048576.0, g_elevation, frames, cores);
  // Local, as before records by brick: the grid and every voxel's records made before the first
  // frame (reported apart); and from records by brick, made as each frame's renderer asks (the
  // first frame pays for them), as `shastra render` does and as a render server holds its part.
  const Brick brick = WholeBrick(v);
  auto t0 = Clock::now();
  auto grid = BlockGrid::Build(brick, cores);
  double prep_ms = Ms(t0, Clock::now());
  std::shared_ptr<GradientVolume> records;  // made after the first frame by brick (see below)
  auto bricked = GradientVolume::BrickedFor(brick, *grid, uint64_t{1} << 31);
  const BrickedRecords* store = bricked->bricked();
  {
    auto mapped = MappedVolume::Open(path);
    if (!mapped.ok()) return 1;
    const auto t = Clock::now();
    MappedBlockIndex(*mapped.value(), kBlockSide, cores);
    std::printf("the client's block index of the file (SHA-256 of every block, once; kept): %.0f ms\n\n", Ms(t, Clock::now()));
  }
  // Two servers with their default budgets, with and without the host index; then two whose
  // --cache-mb is half the volume each (together they hold it: issue 14's "a volume larger than
  // a server's --cache-mb still renders on the fast path"), whose records give up what they have
  // not used lately to make room.
  const uint64_t half_mb = volume_bytes / 2 >> 20;
  struct Config {
    std::string name;
    std::unique_ptr<bench::Daemon> a, b;
    std::unique_ptr<Coordinator> coordinator;
    bool failed = false;
    std::map<std::tuple<int, int, int, int>, int> last_server;  // per cell rectangle, last frame's server
  };
  std::vector<Config> configs(3);
  auto mapped = MappedVolume::Open(path);
  if (!mapped.ok()) {
    std::fprintf(stderr, "reference_bench: %s\n", mapped.status().message().c_str());
    return 1;
  }
  for (int config = 0; config < 3; ++config) {
    Config& c = configs[static_cast<size_t>(config)];
    const bool host_index = config != 1;
    c.name = host_index ? "2srv-t1, host index" : "2srv-t1, no host index";
    std::vector<std::string> args = {"renderd", "--listen", "127.0.0.1:0", "--threads", "1", "--data-root", (dir / "data").string()};
    if (config == 2) {
      c.name += ", --cache-mb " + std::to_string(half_mb);
      args.push_back("--cache-mb");
      args.push_back(std::to_string(half_mb));
    }
    if (!host_index) ::setenv("XDG_CACHE_HOME", (dir / "empty-cache").c_str(), 1);
    c.a = std::make_unique<bench::Daemon>(args);
    c.b = std::make_unique<bench::Daemon>(args);
    ::setenv("XDG_CACHE_HOME", (dir / "cache").c_str(), 1);
    if (c.a->address().empty() || c.b->address().empty()) {
      std::fprintf(stderr, "reference_bench: renderd did not start (is ./shastra built? set SHASTRA_BIN)\n");
      return 1;
    }
    DistributedOptions opt;
    opt.servers = {c.a->address(), c.b->address()};
    c.coordinator = std::make_unique<Coordinator>(opt);
  }
  // Frame by frame, every config in turn: each frame's figures of all configs come from the
  // same moment of this machine, whose speed drifts by a fifth between runs.
  const bool verbose = std::getenv("REFBENCH_VERBOSE") != nullptr;
  const size_t nrows = 2 + configs.size();
  std::vector<std::vector<double>> ms(nrows, std::vector<double>(static_cast<size_t>(frames), 0));
  std::vector<bool> identical(nrows, true);
  std::unique_ptr<Renderer> previous_flat, previous_brick;
  int rc = 0;
  for (int f = 0; f < frames; ++f) {
    const size_t fi = static_cast<size_t>(f);
    const RenderSettings view = View(lo, hi, 3.0 * f);
    // By brick first: its first frame makes its records before the flat ones exist (with 1.9 GB
    // of them resident, the same frame took twice as long here).
    auto t = Clock::now();
    auto r = Renderer::Create(brick, view, grid, previous_brick.get(), bricked);
    if (!r.ok() || !r.value()->PrepareRecords({}, {}, cores)) return 1;
    const std::vector<uint8_t> by_brick = r.value()->Render({0, 0, 512, 512}, cores).rgba;
    ms[1][fi] = Ms(t, Clock::now());
    previous_brick = std::move(r.value());
    if (!records) {
      t0 = Clock::now();
      records = GradientVolume::Build(brick, cores);
      prep_ms += Ms(t0, Clock::now());
    }
    t = Clock::now();
    r = Renderer::Create(brick, view, grid, previous_flat.get(), records);
    if (!r.ok()) return 1;
    const std::vector<uint8_t> reference = r.value()->Render({0, 0, 512, 512}, cores).rgba;
    ms[0][fi] = Ms(t, Clock::now());
    previous_flat = std::move(r.value());
    identical[1] = identical[1] && by_brick == reference;
    for (size_t k = 0; k < configs.size(); ++k) {
      Config& c = configs[k];
      if (c.failed) continue;
      DistributedStats stats;
      const double cpu0 = bench::ReadTaskCpu(::getpid(), "").total(), cpu_a = c.a->CpuSeconds(), cpu_b = c.b->CpuSeconds();
      t = Clock::now();
      auto img = c.coordinator->Render(mapped.value(), view, &stats);
      ms[2 + k][fi] = Ms(t, Clock::now());
      if (!img.ok()) {
        std::fprintf(stderr, "reference_bench: %s: %s\n", c.name.c_str(), img.status().message().c_str());
        c.failed = true;
        rc = 1;
        continue;
      }
      identical[2 + k] = identical[2 + k] && img->rgba == reference;
      // Cells rendered on another server than last frame's (a band border that moved, a steal):
      // each costs its new server the records its old one had.
      size_t moved = 0;
      std::map<std::tuple<int, int, int, int>, int> now;
      for (size_t i = 0; i < stats.cell_rects.size() && i < stats.cell_server.size(); ++i) {
        const Rect& r = stats.cell_rects[i];
        const auto key = std::make_tuple(r.x, r.y, r.w, r.h);
        now[key] = stats.cell_server[i];
        if (auto it = c.last_server.find(key); it != c.last_server.end() && it->second != stats.cell_server[i]) ++moved;
      }
      c.last_server = std::move(now);
      if (verbose) {
        double cast[2] = {0, 0};
        for (size_t i = 0; i < stats.cell_seconds.size() && i < stats.cell_server.size(); ++i) {
          if (stats.cell_server[i] == 0 || stats.cell_server[i] == 1) cast[stats.cell_server[i]] += stats.cell_seconds[i];
        }
        std::fprintf(stderr,
                     "%s, frame %d: %.1f ms (plan %.1f), %zu cells, %zu stolen, %zu moved, %zu first read; cpu ms client %.0f, servers %.0f %.0f; cast ms %.1f %.1f; last result ms %.1f %.1f\n",
                     c.name.c_str(), f, ms[2 + k][fi], 1e3 * stats.plan_seconds, stats.cells, stats.stolen, moved,
                     stats.blocks_first_read, 1e3 * (bench::ReadTaskCpu(::getpid(), "").total() - cpu0),
                     1e3 * (c.a->CpuSeconds() - cpu_a), 1e3 * (c.b->CpuSeconds() - cpu_b), 1e3 * cast[0], 1e3 * cast[1],
                     1e3 * stats.server_done_seconds[0], 1e3 * stats.server_done_seconds[1]);
      }
    }
  }
  if (verbose) {
    for (const Config& c : configs) {
      for (pid_t pid : {c.a->pid(), c.b->pid()}) {
        const std::string cmd = "grep -E 'VmHWM|RssAnon|RssFile' /proc/" + std::to_string(pid) + "/status | tr '\\n' ' ' >&2; echo >&2;"
                                "awk '/^[0-9a-f]+-/{m=$0} /^Rss:/{if ($2>4096) print $2\" kB \" m}' /proc/" + std::to_string(pid) + "/smaps | sort -rn | head -6 >&2";
        if (std::system(cmd.c_str()) != 0) std::fprintf(stderr, "(no status)\n");
      }
    }
  }
  // Per row: the first frame, the median of the later ones, and the median over the later
  // frames of each frame's ratio to the same frame's local renders (flat, by brick).
  const auto later = [&](size_t row) { return Median(std::vector<double>(ms[row].begin() + 1, ms[row].end())); };
  const auto mean = [&](size_t row) {  // of the later frames: what the median leaves out, the stalls
    double sum = 0;
    for (size_t f = 1; f < ms[row].size(); ++f) sum += ms[row][f];
    return ms[row].size() > 1 ? sum / static_cast<double>(ms[row].size() - 1) : 0.0;
  };
  const auto paired = [&](size_t row, size_t base) {
    std::vector<double> q;
    for (size_t f = 1; f < ms[row].size(); ++f) q.push_back(ms[row][f] / std::max(ms[base][f], 1e-3));
    return Median(q);
  };
  char name[128];
  std::snprintf(name, sizeof name, "local-t%d (grid+records %d ms before)", cores, static_cast<int>(prep_ms));
  std::printf("%-44s %7s %8s %6s %6s %7s %7s %7s %17s %s\n", "config", "1st ms", "later ms", "mean", "1st x",
              "later x", "1st xb", "later xb", "peak RSS / volume", "image");
  std::printf("%-44s %7.0f %8.1f %6.1f %6s %7s %7s %7s %17s\n", name, ms[0][0], later(0), mean(0), "1", "1", "", "", "");
  std::snprintf(name, sizeof name, "local-t%d, records by brick (%.0f MiB)", cores, store->bytes() / 1048576.0);
  std::printf("%-44s %7.0f %8.1f %6.1f %6.2f %7.2f %7s %7s %17s %s\n", name, ms[1][0], later(1), mean(1),
              ms[1][0] / std::max(ms[0][0], 1e-3),
              paired(1, 0), "1", "1", "", identical[1] ? "identical" : "DIFFERS");
  if (!identical[1]) rc = 1;
  for (size_t k = 0; k < configs.size(); ++k) {
    const Config& c = configs[k];
    const size_t row = 2 + k;
    char rss[64];
    std::snprintf(rss, sizeof rss, "%.2f / %.2f", c.a->PeakRssKb() * 1024.0 / volume_bytes, c.b->PeakRssKb() * 1024.0 / volume_bytes);
    std::printf("%-44s %7.0f %8.1f %6.1f %6.2f %7.2f %7.2f %7.2f %17s %s\n", c.name.c_str(), ms[row][0], later(row), mean(row),
                ms[row][0] / std::max(ms[0][0], 1e-3), paired(row, 0), ms[row][0] / std::max(ms[1][0], 1e-3), paired(row, 1), rss,
                c.failed ? "FAILED" : identical[row] ? "identical" : "DIFFERS");
    if (!identical[row]) rc = 1;
  }
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) {
  shastra::KeepFrameBuffers();  // as shastra render does
  return shastra::Main(argc, argv);
}
