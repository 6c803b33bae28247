// bench/dist_bench.cc — the distributed renderer on loopback: speedup, overhead, bytes, codecs.
//
// The volume is the paper's skull size, the 512x512x113 u16 Shepp-Logan phantom, rendered to
// 512x512 (trilinear, gradient shading, ct-bone, step 0.5) for a rotating view (3 degrees a
// frame). Render servers are real `shastra renderd` processes on 127.0.0.1 started by this
// program ($SHASTRA_BIN, default ./shastra), fresh for each configuration so that their block
// caches start empty. Every configuration runs the same frames; the first frame (block hashes,
// the first transfer of the volume, classification) is reported apart from the median of the
// later ones. Every distributed frame is checked byte for byte against the local render.
//
// Rows:
//   local-tN        Renderer::Create + Render in this process, N threads (what shastra render does)
//   1srv-tN         one renderd with N threads
//   2srv-t1         two renderd with 1 thread each (this machine has 2 cores)
//   ...-nocache     the same without the block cache (every frame sends each cell's footprint)
//   ...-tls         the same with a shared secret: every connection is TLS 1.3 (xdr/conn.h)
// Figures: parallel efficiency = T(1srv-t1) / (2 * T(2srv-t1)); distributed overhead =
// T(1srv-tAll) / T(local-tAll) - 1, both on the later frames; the cost of TLS = T(X-tls) / T(X).
//
// The codec table: the volume cut into the cache's 32^3 blocks, each coded alone as the wire
// does; ratio = raw / coded bytes, and single-thread encode and decode throughput. For the
// phantom and, when ../shared/data is there, the real CT scans.
//
// Usage: dist_bench [--frames N] [--cells SIZE] [--in-flight N] [--only SUBSTRING]
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "base/malloc_tuning.h"
#include "bench/daemon.h"
#include "bench/timing.h"
#include "renderd/client.h"
#include "renderd/protocol.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xdr/conn.h"

namespace shastra {
namespace {

using bench::Clock;
using bench::Median;
using bench::Ms;

// A renderd child process; killed on destruction.
class Renderd : public bench::Daemon {
 public:
  Renderd(int threads, const std::string& secret_file)
      : bench::Daemon(Args(threads, secret_file)) {}

 private:
  static std::vector<std::string> Args(int threads, const std::string& secret_file) {
    std::vector<std::string> args = {"renderd", "--listen", "127.0.0.1:0", "--threads", std::to_string(threads)};
    if (!secret_file.empty()) args.insert(args.end(), {"--secret-file", secret_file});
    return args;
  }
};

struct Row {
  std::string name;
  double first_ms = 0, later_ms = 0;
  double first_mb = 0, later_mb = 0;
  bool identical = true;
};

RenderSettings View(const Volume& v, double azimuth) {
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.azimuth = azimuth;
  s.camera.elevation = 10;
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  s.tf = ResolveTransferFunction("ct-bone", ctx).value();
  return s;
}

Result<Row> RunLocal(const Volume& v, int threads, int frames, std::vector<std::vector<uint8_t>>* images) {
  Row row;
  row.name = "local-t" + std::to_string(threads);
  const Brick brick = WholeBrick(v);
  std::vector<double> later;
  std::shared_ptr<const BlockGrid> grid;
  std::shared_ptr<const GradientVolume> gradients;
  std::unique_ptr<Renderer> previous;
  for (int f = 0; f < frames; ++f) {
    const auto t0 = Clock::now();
    if (!grid) grid = BlockGrid::Build(brick, threads);
    if (!gradients) gradients = GradientVolume::Build(brick, threads);
    const RenderSettings s = View(v, 3.0 * f);
    auto r = Renderer::Create(brick, s, grid, previous.get(), gradients);
    if (!r.ok()) return r.status();
    RenderedImage img = r.value()->Render({0, 0, s.width, s.height}, threads);
    const double ms = Ms(t0, Clock::now());
    if (f == 0) row.first_ms = ms;
    else later.push_back(ms);
    images->push_back(std::move(img.rgba));
    previous = std::move(r.value());
  }
  row.later_ms = Median(later);
  return row;
}

Result<Row> RunDistributed(const std::string& name, const std::shared_ptr<const Volume>& v, int servers, int threads,
                           bool cache, const std::string& secret_file, int cell, int in_flight, int frames,
                           const std::vector<std::vector<uint8_t>>& reference) {
  std::vector<std::unique_ptr<Renderd>> procs;
  DistributedOptions opt;
  if (!secret_file.empty()) {
    auto secret = xdr::ReadSecretFile(secret_file);
    if (!secret.ok()) return secret.status();
    opt.secret = secret.value();
  }
  for (int i = 0; i < servers; ++i) {
    procs.push_back(std::make_unique<Renderd>(threads, secret_file));
    if (procs.back()->address().empty()) return IoError("renderd did not start (is ./shastra built? set SHASTRA_BIN)");
    opt.servers.push_back(procs.back()->address());
  }
  opt.cell_size = cell;
  opt.cache = cache;
  opt.in_flight = in_flight;
  Coordinator coordinator(opt);
  Row row;
  row.name = name;
  std::vector<double> later, later_mb;
  for (int f = 0; f < frames; ++f) {
    DistributedStats stats;
    const auto t0 = Clock::now();
    auto img = coordinator.Render(v, View(*v, 3.0 * f), &stats);
    const double ms = Ms(t0, Clock::now());
    if (!img.ok()) return img.status();
    row.identical = row.identical && img->rgba == reference[static_cast<size_t>(f)];
    if (f == 0) {
      row.first_ms = ms;
      row.first_mb = stats.bytes_sent / 1e6;
    } else {
      later.push_back(ms);
      later_mb.push_back(stats.bytes_sent / 1e6);
    }
  }
  row.later_ms = Median(later);
  row.later_mb = Median(later_mb);
  return row;
}

void CodecTable(const std::string& label, const Volume& v) {
  const BlockIndex index = BuildBlockIndex(v, kBlockSide, 1);
  const int vs = static_cast<int>(ScalarSize(v.type));
  std::vector<std::vector<uint8_t>> blocks;
  size_t raw = 0;
  for (int64_t bz = 0; bz < index.grid[2]; ++bz)
    for (int64_t by = 0; by < index.grid[1]; ++by)
      for (int64_t bx = 0; bx < index.grid[0]; ++bx) {
        blocks.push_back(ExtractBlock(v, kBlockSide, bx, by, bz));
        raw += blocks.back().size();
      }
  for (xdr::Codec codec : {xdr::Codec::kNone, xdr::Codec::kRle0, xdr::Codec::kZstd}) {
    size_t coded = 0;
    std::vector<std::vector<uint8_t>> out;
    const auto t0 = Clock::now();
    for (const auto& b : blocks) out.push_back(xdr::Encode(codec, b.data(), b.size(), vs));
    const double enc = Ms(t0, Clock::now());
    for (const auto& o : out) coded += o.size();
    const auto t1 = Clock::now();
    bool ok = true;
    for (size_t i = 0; i < out.size(); ++i) {
      auto back = xdr::Decode(codec, out[i].data(), out[i].size(), blocks[i].size(), vs);
      ok = ok && back.ok() && back.value() == blocks[i];
    }
    const double dec = Ms(t1, Clock::now());
    std::printf("%-34s %-5s %8.2f:1 %10.0f %10.0f %s\n", label.c_str(), xdr::CodecName(codec),
                static_cast<double>(raw) / static_cast<double>(coded), raw / 1e3 / std::max(enc, 1e-3),
                raw / 1e3 / std::max(dec, 1e-3), ok ? "" : "ROUND TRIP FAILED");
  }
}

int Main(int argc, char** argv) {
  int frames = 12, cell = 64, in_flight = 3;
  std::string only;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--frames" && i + 1 < argc) frames = std::max(2, std::atoi(argv[++i]));
    else if (a == "--cells" && i + 1 < argc) cell = std::max(8, std::atoi(argv[++i]));
    else if (a == "--in-flight" && i + 1 < argc) in_flight = std::max(1, std::atoi(argv[++i]));
    else if (a == "--only" && i + 1 < argc) only = argv[++i];
    else {
      std::fprintf(stderr, "usage: dist_bench [--frames N] [--cells SIZE] [--in-flight N] [--only SUBSTRING]\n");
      return a == "--help" ? 0 : 2;
    }
  }
  ::signal(SIGPIPE, SIG_IGN);
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  auto phantom = MakePhantom(PhantomKind::kSheppLogan, {512, 512, 113}, ScalarType::kU16);
  if (!phantom.ok()) return 1;
  const auto volume = std::make_shared<const Volume>(std::move(phantom.value()));
  std::printf("dist_bench: 512x512x113 u16 phantom -> 512x512, trilinear, gradient, ct-bone, %d frames turning 3 deg, "
              "equal:%d cells, %d cells in flight per server, %d cores\n\n",
              frames, cell, in_flight, cores);
  std::vector<std::vector<uint8_t>> reference;
  std::vector<Row> rows;
  int rc = 0;
  auto keep = [&](Result<Row> r, const char* what) {
    if (!r.ok()) {
      std::fprintf(stderr, "dist_bench: %s: %s\n", what, r.status().message().c_str());
      rc = 1;
      return;
    }
    rows.push_back(r.value());
  };
  keep(RunLocal(*volume, cores, frames, &reference), "local");
  std::vector<std::vector<uint8_t>> ignored;
  if (cores > 1) keep(RunLocal(*volume, 1, frames, &ignored), "local 1 thread");
  struct Dist {
    std::string name;
    int servers, threads;
    bool cache, tls;
  };
  const std::vector<Dist> dists = {{"1srv-t" + std::to_string(cores), 1, cores, true, false},
                                   {"1srv-t1", 1, 1, true, false},
                                   {"2srv-t1", 2, 1, true, false},
                                   {"2srv-t1-nocache", 2, 1, false, false},
                                   {"1srv-t" + std::to_string(cores) + "-nocache", 1, cores, false, false},
                                   {"2srv-t1-tls", 2, 1, true, true},
                                   {"2srv-t1-nocache-tls", 2, 1, false, true}};
  // The secret of the -tls rows, in a private file as the daemons require.
  const std::string secret_file = std::filesystem::temp_directory_path() / ("dist_bench." + std::to_string(::getpid()));
  {
    const int fd = ::open(secret_file.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW, 0600);
    const char kSecret[] = "dist_bench: a secret for the TLS rows only\n";
    if (fd < 0 || ::write(fd, kSecret, sizeof kSecret - 1) != static_cast<ssize_t>(sizeof kSecret - 1)) return 1;
    ::close(fd);
  }
  for (const auto& d : dists) {
    if (!only.empty() && d.name.find(only) == std::string::npos) continue;
    keep(RunDistributed(d.name, volume, d.servers, d.threads, d.cache, d.tls ? secret_file : "", cell, in_flight,
                        frames, reference),
         d.name.c_str());
  }
  ::unlink(secret_file.c_str());
  std::printf("%-20s %10s %10s %10s %10s %s\n", "config", "1st ms", "later ms", "1st MB", "later MB", "image");
  auto find = [&](const std::string& n) -> const Row* {
    for (const auto& r : rows)
      if (r.name == n) return &r;
    return nullptr;
  };
  for (const auto& r : rows) {
    std::printf("%-20s %10.1f %10.1f %10.3f %10.3f %s\n", r.name.c_str(), r.first_ms, r.later_ms, r.first_mb,
                r.later_mb, r.identical ? "= local" : "DIFFERS");
    if (!r.identical) rc = 1;
  }
  const Row *s1 = find("1srv-t1"), *s2 = find("2srv-t1"), *loc = find("local-t" + std::to_string(cores)),
            *one = find("1srv-t" + std::to_string(cores));
  std::printf("\n");
  if (s1 && s2) {
    std::printf("parallel efficiency, 2 servers x 1 thread vs 1 server x 1 thread: %.0f%% (speedup %.2fx)\n",
                100.0 * s1->later_ms / (2 * s2->later_ms), s1->later_ms / s2->later_ms);
    // What this machine's cores give the local renderer itself (vCPUs may share a core).
    const Row *l1 = find("local-t1"), *l2 = find("local-t2");
    if (l1 && l2 && cores >= 2) {
      const double local_speedup = l1->later_ms / l2->later_ms;
      std::printf("the local renderer's own speedup, 1 -> 2 threads, on this machine: %.2fx; the 2 servers reach %.0f%% "
                  "of it\n",
                  local_speedup, 100.0 * (s1->later_ms / s2->later_ms) / local_speedup);
    }
  }
  if (loc && one) {
    std::printf("distributed overhead, 1 server x %d threads vs local x %d threads: %+.0f%% (first frame %+.0f%%)\n",
                cores, cores, 100.0 * (one->later_ms / loc->later_ms - 1), 100.0 * (one->first_ms / loc->first_ms - 1));
  }
  for (const char* base : {"2srv-t1", "2srv-t1-nocache"}) {
    const Row *plain = find(base), *tls = find(std::string(base) + "-tls");
    if (plain && tls) {
      std::printf("cost of TLS, %s: later frames x%.3f, first frame x%.3f\n", base, tls->later_ms / plain->later_ms,
                  tls->first_ms / plain->first_ms);
    }
  }
  std::printf("\n%-34s %-5s %10s %10s %10s\n", "codec (32^3 blocks, one at a time)", "codec", "ratio", "enc MB/s",
              "dec MB/s");
  CodecTable("phantom 512x512x113 u16", *volume);
  for (const char* name : {"CThead.nhdr", "InVesalius_Cranium.nhdr"}) {
    const std::string path = "../shared/data/" + std::string(name);
    if (!std::filesystem::exists(path)) continue;
    auto v = ReadVolume(path);
    if (!v.ok()) {
      std::fprintf(stderr, "dist_bench: %s: %s\n", path.c_str(), v.status().message().c_str());
      continue;
    }
    char label[96];
    std::snprintf(label, sizeof label, "%s %lldx%lldx%lld", name, static_cast<long long>(v->dims[0]),
                  static_cast<long long>(v->dims[1]), static_cast<long long>(v->dims[2]));
    CodecTable(label, v.value());
  }
  return rc;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) {
  shastra::KeepFrameBuffers();  // as shastra render does
  return shastra::Main(argc, argv);
}
