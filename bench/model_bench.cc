// bench/model_bench.cc — past this machine, by model (issue 14, item 6): the distributed frame
// time for N render servers, predicted from costs measured here, checked against real runs here,
// and printed as the paper's timing table for 1, 2, 4, ... 64 servers.
//
// 1. Profile. In this one process, on one thread, every piece of work a distributed frame is
//    made of, done by the code that does it in a frame: the client's block index, plan,
//    request encoding (renderd/protocol.h, xdr/messages.h), result decoding and assembly
//    (renderd/assemble.h); the server's request decoding and PrepareCell, and
//    RenderPreparedCell from an assembled volume (renderd/server.h) — that is, per cell, per
//    frame, per volume block. Blocks: the rle0 coding (client) and the decoding, SHA-256 check,
//    copy and gradient records (server), the last spread over the voxels from one PrepareCell
//    that admits the whole volume. Nothing is scaled: the 460 MB volume is profiled the same way.
//    Then what the profile cannot time (sockets, wake-ups, hand-offs between threads) per cell,
//    from one real renderd rendering one view over and over, and per block sent, from that
//    renderd's first frame (MeasureOverheads); the per-cell ones again with two renderds sharing
//    this machine, for the models of the 2-server validations.
// 2. Model. A discrete-event simulation of Coordinator::Render, frame after frame: the real
//    CellScheduler (renderd/cell_scheduler.h) hands the cells out, with the owners, places,
//    affinities and patience the Coordinator gives it (bands of rows splitting last frame's cost
//    evenly, else a server holding more of the cell's bytes; steals by what the thief has
//    rendered before, costly ones after the patience); each server's thread on the client keeps
//    `in_flight` cells outstanding; each message crosses its link (bandwidth shared fairly by the
//    connections on it, then the one-way latency); each server's loop thread prepares cells in
//    message order (admitting the blocks it lacks, refreshing its grid by the server's rule) and
//    its worker casts them (a new classification after a grid refresh; the part of a cell whose
//    blocks are not yet in the grid cast as without skipping); results are decoded on the server's
//    client thread and pasted under the client's one mutex. CPUs are shared by the threads that
//    are busy on them; with more busy than CPUs, the one busy the longest keeps a CPU and the
//    others share the rest (Engine::Share). The per-server block traffic comes out of the client's
//    picture of each server's cache, as in the Coordinator.
// 3. Validation. Real renderds (--threads 1), 1 and 2 of them, on loopback and, when this runs as
//    root and network namespaces work, behind tc-shaped veth links at 1 Gbit and 10 Mbit (as
//    scripts/net-bench.sh sets them up), each run --passes times (3), the fastest pass kept of
//    those through which this VM kept its speed (Steady: the fixed work below took within 10% as
//    long before the run as after; any pass when none did; 'passes' says how many of all). The model
//    of a run puts every thread on this machine's 2 vCPUs, less what other work took of them in
//    that run (/proc/stat; at least half are ours), at a speed measured apart from the phase it
//    is checked against (this VM drifts by a third within minutes): the speed of a fixed piece
//    of work (Calibrate: frame 1's casts) timed just before and after the run against its time
//    when profiled (frame 0 of a pass the VM did not keep its speed through at the speed our
//    threads had in frames 1..: the CPU seconds the model charges, at the profile's speed, over
//    those our processes were charged). Predicted / measured for the first frame and the mean
//    of the later frames (Summarize says why not their median), and the bytes sent; above 15%
//    off it prints "MODEL OFF BY X%" and the exit status is 1.
// 4. The table: N = 1, 2, 4, ... 64 servers, each on a machine of its own (--server-cores cores of
//    this machine's speed), the client on one of --client-cores, at loopback speed, 1 Gbit and
//    10 Mbit (one link per machine: the client's link carries every server's traffic), first
//    frame and later frames, speed-up against 1 server, for the 512x512x113 phantom and the
//    paper's 460 MB size (512x512x920). N > 2 is the model's alone.
// 5. Where each curve flattens (doubling N saves less than 15%) and why: the bound that the frame
//    time has reached there, from the simulation's own busy times.
//
// Usage: model_bench [--quick] [--frames N] [--passes N] [--no-net] [--no-freddy] [--cells SIZE]
//                    [--in-flight N] [--client-cores N] [--server-cores N]
// MODEL_BENCH_LOGS=DIR keeps the validation renderds' logs (a line per cell: its time, blocks);
// MODEL_BENCH_DEBUG=1 prints the model's busy times per frame.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sched.h>
#include <signal.h>
#include <sys/mount.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <functional>
#include <future>
#include <limits>
#include <map>
#include <memory>
#include <queue>
#include <string>
#include <thread>
#include <unordered_map>
#include <unordered_set>
#include <vector>

#include "base/malloc_tuning.h"
#include "base/parallel.h"
#include "base/subprocess.h"
#include "bench/daemon.h"
#include "renderd/assemble.h"
#include "renderd/cell_scheduler.h"
#include "renderd/client.h"
#include "renderd/protocol.h"
#include "renderd/server.h"
#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {
namespace {

using Clock = std::chrono::steady_clock;

double Seconds(Clock::time_point a, Clock::time_point b) { return std::chrono::duration<double>(b - a).count(); }

template <typename Fn>
double Time(Fn&& fn) {
  const auto t0 = Clock::now();
  fn();
  return Seconds(t0, Clock::now());
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

constexpr xdr::Codec kCodec = xdr::Codec::kRle0;  // the Coordinator's default
constexpr uint32_t kVersion = xdr::kMaxVersion;   // what the renderds here negotiate
constexpr double kOffLimit = 0.15;                // the item's tolerance

struct Options {
  int frames = 10;
  int cell = 64;
  int in_flight = 3;
  int passes = 3;  // of each validation run
  bool net = true;
  bool freddy = true;
  double client_cores = 2, server_cores = 2;
};

// ---- The scenes ---------------------------------------------------------------------------------

struct Scene {
  std::string name;  // for the tables
  std::shared_ptr<const Volume> volume;
  std::vector<RenderSettings> views;  // one per frame: turning 3 degrees a frame, as dist_bench
};

RenderSettings View(const TransferFunction& tf, double azimuth) {
  RenderSettings s;
  s.width = s.height = 512;
  s.camera.azimuth = azimuth;
  s.camera.elevation = 10;
  s.tf = tf;
  return s;
}

Result<Scene> MakeScene(const std::string& name, const Dims& dims, int frames) {
  auto phantom = MakePhantom(PhantomKind::kSheppLogan, dims, ScalarType::kU16);
  if (!phantom.ok()) return phantom.status();
  Scene scene;
  scene.name = name;
  scene.volume = std::make_shared<const Volume>(std::move(phantom.value()));
  TfContext ctx;
  ComputeRange(*scene.volume, &ctx.data_min, &ctx.data_max);
  auto tf = ResolveTransferFunction("ct-bone", ctx);
  if (!tf.ok()) return tf.status();
  for (int f = 0; f < frames; ++f) scene.views.push_back(View(tf.value(), 3.0 * f));
  return scene;
}

// ---- What else runs here ---------------------------------------------------------------------------

// This VM is shared (other tenants of the host, other work on it): the model of a run here needs
// to know how much of the 2 vCPUs our processes had. /proc/stat's CPU time, in seconds: user time
// at nice <= 0 and at nice > 0, kernel time, and steal (the host ran another VM).
struct SystemCpu {
  double user = 0, nice = 0, system = 0, steal = 0;
};
SystemCpu ReadSystemCpu() {
  SystemCpu c;
  FILE* f = std::fopen("/proc/stat", "r");
  if (!f) return c;
  unsigned long long v[8] = {};
  const int n = std::fscanf(f, "cpu %llu %llu %llu %llu %llu %llu %llu %llu", &v[0], &v[1], &v[2], &v[3], &v[4], &v[5],
                            &v[6], &v[7]);
  std::fclose(f);
  if (n < 8) return c;
  const double tick = static_cast<double>(::sysconf(_SC_CLK_TCK));
  c.user = static_cast<double>(v[0]) / tick;
  c.nice = static_cast<double>(v[1]) / tick;
  c.system = static_cast<double>(v[2] + v[5] + v[6]) / tick;
  c.steal = static_cast<double>(v[7]) / tick;
  return c;
}

using bench::ReadTaskCpu;
using bench::TaskCpu;

// Over a window: the CPUs' worth that other processes (and the host's steal) took, and the CPU
// seconds that ours used.
struct CpuUse {
  double others = 0;  // CPUs' worth
  double ours = 0;    // seconds
  double wall = 0;    // seconds
};
struct CpuSnapshot {
  Clock::time_point t;
  SystemCpu system;
  TaskCpu ours;
  static CpuSnapshot Take(const std::vector<pid_t>& ours) {
    CpuSnapshot s;
    s.t = Clock::now();
    s.system = ReadSystemCpu();
    for (pid_t p : ours) {
      const TaskCpu c = ReadTaskCpu(p, "");
      s.ours.user += c.user, s.ours.system += c.system;
    }
    return s;
  }
};
CpuUse Between(const CpuSnapshot& a, const CpuSnapshot& b) {
  CpuUse u;
  u.wall = Seconds(a.t, b.t);
  u.ours = (b.ours.user - a.ours.user) + (b.ours.system - a.ours.system);
  const double busy = (b.system.user - a.system.user) + (b.system.nice - a.system.nice) +
                      (b.system.system - a.system.system) + (b.system.steal - a.system.steal);
  u.others = std::max(0.0, (busy - u.ours) / std::max(u.wall, 1e-3));
  return u;
}

// MODEL_BENCH_DEBUG: every thread of our processes, its CPU seconds (user, system) by "pid/tid comm".
std::map<std::string, TaskCpu> TaskTable(const std::vector<pid_t>& pids) {
  std::map<std::string, TaskCpu> t;
  for (pid_t pid : pids) {
    const std::string dir = "/proc/" + std::to_string(pid) + "/task";
    std::error_code ec;
    for (const auto& e : std::filesystem::directory_iterator(dir, ec)) {
      const std::string tid = e.path().filename().string();
      std::string comm;
      if (FILE* f = std::fopen((e.path() / "comm").c_str(), "r")) {
        char b[64] = {};
        if (std::fgets(b, sizeof b, f)) comm = b;
        std::fclose(f);
        if (!comm.empty() && comm.back() == '\n') comm.pop_back();
      }
      t[std::to_string(pid) + "/" + tid + " " + comm] = ReadTaskCpu(pid, tid);
    }
  }
  return t;
}
void PrintTaskDiff(const std::map<std::string, TaskCpu>& a, const std::map<std::string, TaskCpu>& b, int frames) {
  for (const auto& [k, v] : b) {
    auto it = a.find(k);
    const double u = v.user - (it == a.end() ? 0 : it->second.user);
    const double s = v.system - (it == a.end() ? 0 : it->second.system);
    if (u + s < 0.005) continue;
    std::printf("    %-32s user %6.1f sys %6.1f ms a frame\n", k.c_str(), 1e3 * u / frames, 1e3 * s / frames);
  }
}

// ---- 1. The profile -----------------------------------------------------------------------------

// One cell of one frame: what it costs wherever it goes. Seconds of one thread of this machine.
struct CellProfile {
  size_t id = 0;  // position in PartitionEqual's order: the same rectangle every frame
  Rect rect;
  uint64_t voxels = 0;         // footprint voxels: the first frame's order (heaviest first)
  std::vector<size_t> blocks;  // cache blocks the footprint needs
  uint64_t request_bytes = 0;  // on the wire, every block named and none sent
  double encode = 0;           // client: MakeBlockCellRequest + EncodeCellRequest, no block data
  double prepare = 0;          // server loop: DecodeCellRequest + PrepareCell, every block held
  double cast = 0;             // server worker: RenderPreparedCell from the assembled volume
  double cast_seconds = 0;     // the cast's own seconds (CellResult.seconds: the next frame's order)
  double noskip = 1;           // cast without empty-space skipping / cast (frame 0; later frames by id)
  double result_encode = 0;    // server worker: EncodeCellResult (rle0)
  uint64_t result_bytes = 0;
  double result_decode = 0;  // client: DecodeCellResult
  double add = 0;            // client: ImageAssembler::Add, under the Coordinator's mutex
  uint64_t samples = 0;
};

struct FrameProfile {
  std::vector<CellProfile> cells;  // the cells that need a server
  int height = 0;                  // of the image (the owners' bands)
  double plan = 0;                 // client: partition, footprints and their blocks (1 thread)
  double finish = 0;               // client: ImageAssembler::Finish
};

struct BlockProfile {
  size_t same = 0;             // the first block with its hash: blocks are sent and cached by hash
  uint64_t raw = 0, wire = 0;  // voxel bytes; bytes its data adds to a request
  double encode = 0;           // client: rle0
  double admit = 0;            // server loop: decode, SHA-256 check, copy and gradient records
  double admit_cached = 0;     // the same when its hash is in the cache already: copy and records
};

struct Profile {
  std::string scene;
  std::vector<FrameProfile> frames;
  std::vector<BlockProfile> blocks;
  double index = 0;               // client: BuildBlockIndex on one thread
  double classify = 0;            // server worker: a Renderer::Create that classifies anew
  double grid_copy = 0;           // server loop: the grid copied at a refresh
  double grid_per_block = 0;      // server loop: BlockGrid::Refresh over one cache block
  double records_per_mvoxel = 0;  // server loop: copy + gradient records per million voxels (for the report)
  double admit_all = 0;           // server loop: PrepareCell of the whole volume (for the report)
  double slot_setup = 0;          // server loop: a server's first request of the volume, besides its blocks
  uint64_t query_bytes = 0, state_bytes = 0;  // CACHE_QUERY and CACHE_STATE on the wire
  double query_server = 0;                    // server loop: answering the CACHE_QUERY
  double profile_seconds = 0;                 // how long profiling took
  double others = 0;                          // CPUs' worth other processes kept busy meanwhile (CpuSnapshot)
  double calibration = 0;                     // Calibrate's time when profiled (this VM's speed then)
  std::vector<PreparedCell> calibration_cells;  // frame 1's cells, prepared (Calibrate casts them)
  // What a cell costs a real renderd and client besides the work timed above (sockets, the asio
  // loop's reads and wake-ups, hand-offs between threads, a frame's threads): CPU seconds a cell,
  // from MeasureOverheads. Zero until measured (the table's machines get them as well).
  double cell_loop = 0, cell_worker = 0, cell_client = 0;
  // The same with two renderds sharing this machine's CPUs (the 2-server validation runs): each
  // result and request then wakes a thread that takes a CPU from the other server's cast, and the
  // switches cost CPU too. Zero until measured; used only for models of two or more servers on one
  // machine (the table's servers have machines of their own).
  double shared_cell_loop = 0, shared_cell_worker = 0, shared_cell_client = 0;
  bool shared_measured = false;
  // The same for a block sent with a request (the client's request copies and its socket write of
  // the block's bytes; the server's read and decode of them): CPU seconds a block, from the first
  // frame of the same renderd.
  double block_loop = 0, block_client = 0;
  std::shared_ptr<BlockCache> cache;
  std::shared_ptr<VolumeStore> store;
};

uint64_t Pad4(uint64_t n) { return (4 - n % 4) % 4; }

// Wire bytes of a message body as the Coordinator counts them (the body and its 4-byte record mark).
uint64_t WireBytes(const std::vector<uint8_t>& body) { return body.size() + 4; }

// A fixed piece of work on one thread, to tell this VM's speed at one moment against another:
// the casts of frame 1's cells from the profile's assembled volume (most of a later frame's work,
// memory-bound as it is), the faster of two. (A cache-resident 128x128 cast of a 96^3 phantom
// was used before: it said this VM ran 1.23-1.39x faster during a run whose real frames matched
// the profile's speed within 11%.)
double Calibrate(const Profile& p) {
  double best = std::numeric_limits<double>::infinity();
  for (int k = 0; k < 2; ++k) {
    double t = 0;
    for (const PreparedCell& c : p.calibration_cells) t += Time([&] { (void)RenderPreparedCell(c, 1); });
    best = std::min(best, t);
  }
  return best;
}

// `fn`'s result (seconds) as a child process of this one gives it: a fresh address space for
// what it allocates, as a fresh server has.
Result<double> TimeInChild(const std::function<double()>& fn) {
  int fds[2];
  if (::pipe(fds) != 0) return IoError(std::string("pipe: ") + std::strerror(errno));
  const pid_t pid = ::fork();
  if (pid < 0) return IoError(std::string("fork: ") + std::strerror(errno));
  if (pid == 0) {
    ::close(fds[0]);
    KeepCellBuffers();  // as shastra renderd does
    const double t = fn();
    const ssize_t n = ::write(fds[1], &t, sizeof t);
    ::_exit(n == static_cast<ssize_t>(sizeof t) ? 0 : 1);
  }
  ::close(fds[1]);
  double t = -1;
  const ssize_t n = ::read(fds[0], &t, sizeof t);
  ::close(fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);
  if (n != static_cast<ssize_t>(sizeof t) || !WIFEXITED(status) || WEXITSTATUS(status) != 0) {
    return Internal("the profile's child process did not report");
  }
  return t;
}

Result<Profile> MeasureProfile(const Scene& scene, const Options& opt) {
  const auto t_start = Clock::now();
  const CpuSnapshot cpu0 = CpuSnapshot::Take({::getpid()});
  const Volume& v = *scene.volume;
  const int vs = static_cast<int>(ScalarSize(v.type));
  Profile p;
  p.scene = scene.name;
  BlockIndex index;
  p.index = Time([&] { index = BuildBlockIndex(v, kBlockSide, 1); });
  const size_t nblocks = index.count();

  // Blocks: their coding on the client, their decoding and check on the server.
  p.blocks.resize(nblocks);
  std::unordered_map<xdr::BlockHash, size_t, BlockHashOf> first_of;
  for (size_t i = 0; i < nblocks; ++i) p.blocks[i].same = first_of.emplace(index.hashes[i], i).first->second;
  double sum_decode_hash = 0;
  uint64_t all_voxels = 0;
  for (size_t i = 0; i < nblocks; ++i) {
    const auto [bx, by, bz] = index.coords(i);
    const std::vector<uint8_t> raw = ExtractBlock(v, kBlockSide, bx, by, bz);
    const int64_t dims[3] = {v.dims[0], v.dims[1], v.dims[2]};
    const auto ext = xdr::BlockExtent(dims, kBlockSide, static_cast<uint32_t>(bx), static_cast<uint32_t>(by),
                                      static_cast<uint32_t>(bz));
    BlockProfile& b = p.blocks[i];
    b.raw = raw.size();
    std::vector<uint8_t> coded;
    // What MakeBlockCellRequest does for a block it sends: take it out of the volume, code it.
    b.encode = Time([&] {
      const std::vector<uint8_t> taken = ExtractBlock(v, kBlockSide, bx, by, bz);
      coded = xdr::Encode(kCodec, taken.data(), taken.size(), vs);
    });
    // In a request a block with data carries has_data, raw_size and the coded bytes as opaque.
    b.wire = 8 + 4 + coded.size() + Pad4(coded.size());
    bool same = false;
    const double dh = Time([&] {
      auto back = xdr::Decode(kCodec, coded.data(), coded.size(), raw.size(), vs);
      same = back.ok() && HashBlock(v.type, ext, back->data(), back->size()) == index.hashes[i];
    });
    if (!same) return Internal("block " + std::to_string(i) + " does not survive rle0 and its hash");
    b.admit = dh;
    sum_decode_hash += dh;
    all_voxels += raw.size() / static_cast<uint64_t>(vs);
  }

  // The server's store, filled by one request that sends the whole volume: what admitting the
  // blocks costs besides decoding and checking them is spread over their voxels. Timed in a
  // child process, as a fresh renderd does it: its store's memory is new to it, and on this VM
  // first touches of fresh pages cost as much again as the copy (a second pass in this process,
  // on memory it had freed, took 0.6 of the time and made the model's first frames 20-30% short).
  {
    CellFootprint whole;
    whole.z0 = 0;
    whole.z1 = v.dims[2];
    whole.slices.assign(static_cast<size_t>(v.dims[2]), SliceRect{0, 0, v.dims[0], v.dims[1]});
    std::vector<size_t> all(nblocks);
    for (size_t i = 0; i < nblocks; ++i) all[i] = i;
    auto admit = [&](std::shared_ptr<BlockCache>* cache_out, std::shared_ptr<VolumeStore>* store_out) -> Result<double> {
      xdr::CellRequest req = MakeBlockCellRequest(v, scene.views[0], {0, 0, 1, 1}, whole, index, all,
                                                  std::vector<bool>(nblocks, true), kCodec);
      auto cache = std::make_shared<BlockCache>(uint64_t{4096} << 20);
      auto store = std::make_shared<VolumeStore>(uint64_t{4096} << 20);
      Status st;
      const double t = Time([&] {
        auto prepared = PrepareCell(std::move(req), cache.get(), 0, store.get());
        st = prepared.status();
      });
      if (!st.ok()) return st;
      if (cache_out) *cache_out = std::move(cache), *store_out = std::move(store);
      return t;
    };
    // The fastest of three children: one alone varied by a fifth between runs of the bench.
    p.admit_all = std::numeric_limits<double>::infinity();
    for (int k = 0; k < 3; ++k) {
      auto fresh = TimeInChild([&]() -> double {
        auto t = admit(nullptr, nullptr);
        return t.ok() ? t.value() : -1;
      });
      if (!fresh.ok()) return fresh.status();
      if (fresh.value() < 0) return Internal("admitting the whole volume failed in the profile's child");
      p.admit_all = std::min(p.admit_all, fresh.value());
    }
    // What a server's first request of a volume costs whatever it brings (the slot, its grid
    // and bookkeeping for the whole volume): one block of the middle of it, in fresh children.
    {
      const size_t mid = nblocks / 2;
      const auto [bx, by, bz] = index.coords(mid);
      CellFootprint one;
      one.z0 = bz * kBlockSide;
      one.z1 = std::min<int64_t>(one.z0 + kBlockSide, v.dims[2]);
      one.slices.assign(static_cast<size_t>(one.z1 - one.z0),
                        SliceRect{bx * kBlockSide, by * kBlockSide, std::min<int64_t>((bx + 1) * kBlockSide, v.dims[0]),
                                  std::min<int64_t>((by + 1) * kBlockSide, v.dims[1])});
      p.slot_setup = std::numeric_limits<double>::infinity();
      for (int k = 0; k < 3; ++k) {
        auto t = TimeInChild([&]() -> double {
          xdr::CellRequest req =
              MakeBlockCellRequest(v, scene.views[0], {0, 0, 1, 1}, one, index, {mid}, {true}, kCodec);
          BlockCache cache(uint64_t{4096} << 20);
          VolumeStore store(uint64_t{4096} << 20);
          bool ok = false;
          const double seconds = Time([&] { ok = PrepareCell(std::move(req), &cache, 0, &store).ok(); });
          return ok ? seconds : -1;
        });
        if (!t.ok()) return t.status();
        if (t.value() < 0) return Internal("admitting one block failed in the profile's child");
        p.slot_setup = std::min(p.slot_setup, t.value());
      }
      p.slot_setup = std::max(0.0, p.slot_setup - p.blocks[mid].admit);
    }
    auto here = admit(&p.cache, &p.store);  // what the frames' profile below reads from
    if (!here.ok()) return here.status();
    // The grid refresh that PrepareCell made at the end, measured alone on a grid of its own.
    const Brick brick = WholeBrick(v);
    auto grid = BlockGrid::Unknown(brick);
    p.grid_copy = Time([&] { auto copy = std::make_shared<BlockGrid>(*grid); });
    const double refresh = Time([&] {
      for (size_t i = 0; i < nblocks; ++i) {
        const auto [bx, by, bz] = index.coords(i);
        const Dims lo{bx * kBlockSide, by * kBlockSide, bz * kBlockSide};
        const Dims hi{std::min<int64_t>(lo[0] + kBlockSide, v.dims[0]),
                      std::min<int64_t>(lo[1] + kBlockSide, v.dims[1]),
                      std::min<int64_t>(lo[2] + kBlockSide, v.dims[2])};
        grid->Refresh(brick, lo, hi, [](const Dims&, const Dims&) { return true; });
      }
    });
    p.grid_per_block = refresh / static_cast<double>(nblocks);
    const double rest = std::max(0.0, p.admit_all - p.slot_setup - sum_decode_hash - refresh - p.grid_copy);
    p.records_per_mvoxel = rest / (static_cast<double>(all_voxels) / 1e6);
    for (size_t i = 0; i < nblocks; ++i) {
      p.blocks[i].admit_cached =
          rest * static_cast<double>(p.blocks[i].raw / static_cast<uint64_t>(vs)) / static_cast<double>(all_voxels);
      p.blocks[i].admit += p.blocks[i].admit_cached;
    }
  }

  // The cache query a server is sent once per connection and volume.
  {
    xdr::CacheQuery q;
    q.block_side = index.side;
    q.hashes = index.hashes;
    p.query_bytes = WireBytes(xdr::EncodeCacheQuery(q, 1));
    xdr::CacheState state;
    state.held.assign(nblocks, 0);
    p.state_bytes = WireBytes(xdr::EncodeCacheState(state, 1));
    p.query_server = Time([&] {
      size_t held = 0;
      for (const auto& h : q.hashes) held += p.cache->Get(h) ? 1 : 0;
      if (held > nblocks) std::abort();
    });
  }

  // Frames: every cell through the client's and the server's code, one after the other. Frame 0
  // twice, the first pass not kept: it makes the classification and the leap maps, which the
  // model charges apart (`classify`, after each grid refresh).
  const int stencil = StencilRadius(scene.views[0]);
  std::unordered_map<size_t, double> noskip_by_id;
  uint32_t id = 1;
  for (size_t pass = 0; pass <= scene.views.size(); ++pass) {
    const size_t f = pass == 0 ? 0 : pass - 1;
    const RenderSettings& s = scene.views[f];
    FrameProfile fp;
    fp.height = s.height;
    std::vector<Rect> cells;
    std::vector<CellFootprint> footprints;
    std::vector<std::vector<size_t>> blocks;
    const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
    fp.plan = Time([&] {
      cells = PartitionEqual(s.width, s.height, opt.cell);
      footprints.resize(cells.size());
      blocks.resize(cells.size());
      for (size_t i = 0; i < cells.size(); ++i) {
        footprints[i] = ComputeFootprint(geo, v.dims, cells[i], stencil);
        if (footprints[i].voxels() > 0) blocks[i] = FootprintBlocks(footprints[i], index);
      }
    });
    std::vector<Rect> work;
    for (size_t i = 0; i < cells.size(); ++i) {
      if (footprints[i].voxels() > 0) work.push_back(cells[i]);
    }
    ImageAssembler assembler(s, geo, work);
    for (size_t i = 0; i < cells.size(); ++i) {
      if (footprints[i].voxels() == 0) continue;
      CellProfile c;
      c.id = i;
      c.rect = cells[i];
      c.voxels = footprints[i].voxels();
      c.blocks = blocks[i];
      std::vector<uint8_t> body;
      c.encode = Time([&] {
        xdr::CellRequest req = MakeBlockCellRequest(v, s, cells[i], footprints[i], index, blocks[i],
                                                    std::vector<bool>(blocks[i].size(), false), kCodec);
        body = xdr::EncodeCellRequest(req, id++, kVersion);
      });
      c.request_bytes = WireBytes(body);
      Result<PreparedCell> prepared = Internal("not prepared");
      c.prepare = Time([&] {
        xdr::Decoder d(body.data(), body.size());
        xdr::Header h;
        xdr::CellRequest req;
        if (!xdr::DecodeHeader(&d, &h) || !xdr::DecodeCellRequest(&d, &req, kVersion)) return;
        prepared = PrepareCell(std::move(req), p.cache.get(), 0, p.store.get());
      });
      if (!prepared.ok()) return prepared.status();
      if (!prepared->whole) return Internal("cell " + RectText(cells[i]) + " is not cast from the assembled volume");
      // Twice, the faster kept: a cell is a few milliseconds, and another tenant's burst would
      // otherwise land on a few cells of the profile at random. (The second cast finds the
      // records in the caches: 6% faster here over a run.)
      Result<xdr::CellResult> result = Internal("not cast");
      c.cast = std::numeric_limits<double>::infinity();
      for (int k = 0; k < 2; ++k) {
        Result<xdr::CellResult> r = Internal("not cast");
        const double t = Time([&] { r = RenderPreparedCell(prepared.value(), 1); });
        if (!r.ok()) return r.status();
        if (t < c.cast) c.cast = t, result = std::move(r);
      }
      if (pass == 2) p.calibration_cells.push_back(prepared.value());
      c.cast_seconds = result->seconds;
      c.samples = result->samples;
      result->codec = static_cast<uint32_t>(kCodec);
      std::vector<uint8_t> reply;
      c.result_encode = Time([&] { reply = xdr::EncodeCellResult(result.value(), id, kVersion); });
      c.result_bytes = WireBytes(reply);
      xdr::CellResult back;
      bool ok = false;
      c.result_decode = Time([&] {
        xdr::Decoder d(reply.data(), reply.size());
        xdr::Header h;
        ok = xdr::DecodeHeader(&d, &h) && xdr::DecodeCellResult(&d, &back, kVersion);
      });
      if (!ok) return Internal("a cell result does not decode");
      c.add = Time([&] { assembler.Add(back); });
      fp.cells.push_back(std::move(c));
    }
    fp.finish = Time([&] { RenderedImage img = assembler.Finish(); });
    if (pass > 0) p.frames.push_back(std::move(fp));
  }

  // Frame 0 once more without empty-space skipping: what a cell costs where the server's grid
  // does not know its blocks yet (they span the whole range there, so nothing is skipped).
  {
    RenderSettings s = scene.views[0];
    s.empty_space_skipping = false;
    for (CellProfile& c : p.frames[0].cells) {
      const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
      const CellFootprint fp = ComputeFootprint(geo, v.dims, c.rect, stencil);
      xdr::CellRequest req =
          MakeBlockCellRequest(v, s, c.rect, fp, index, c.blocks, std::vector<bool>(c.blocks.size(), false), kCodec);
      auto prepared = PrepareCell(std::move(req), p.cache.get(), 0, p.store.get());
      if (!prepared.ok()) return prepared.status();
      Status st;
      const double t = Time([&] { st = RenderPreparedCell(prepared.value(), 1).status(); });
      if (!st.ok()) return st;
      c.noskip = std::max(1.0, t / std::max(c.cast, 1e-6));
      noskip_by_id[c.id] = c.noskip;
    }
    for (size_t f = 1; f < p.frames.size(); ++f) {
      for (CellProfile& c : p.frames[f].cells) {
        auto it = noskip_by_id.find(c.id);
        c.noskip = it != noskip_by_id.end() ? it->second : 1;
      }
    }
  }

  // A classification anew (after each grid refresh the server's next cell makes one): a one-pixel
  // cell, alternating two transfer functions so that no renderer shares the previous one's.
  {
    std::vector<double> times;
    for (int k = 0; k < 6; ++k) {
      RenderSettings s = scene.views[0];
      if (k % 2) {
        for (auto& pt : s.tf.opacity) pt.alpha *= 0.999;
      }
      const Rect one{s.width / 2, s.height / 2, 1, 1};  // the volume's centre is in view
      const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
      const CellFootprint fp = ComputeFootprint(geo, v.dims, one, stencil);
      if (fp.voxels() == 0) return Internal("the image's centre misses the volume");
      const std::vector<size_t> need = FootprintBlocks(fp, index);
      xdr::CellRequest req =
          MakeBlockCellRequest(v, s, one, fp, index, need, std::vector<bool>(need.size(), false), kCodec);
      auto prepared = PrepareCell(std::move(req), p.cache.get(), 0, p.store.get());
      if (!prepared.ok()) return prepared.status();
      Status st;
      times.push_back(Time([&] { st = RenderPreparedCell(prepared.value(), 1).status(); }));
      if (!st.ok()) return st;
    }
    p.classify = Median(times);
  }
  p.profile_seconds = Seconds(t_start, Clock::now());
  p.others = Between(cpu0, CpuSnapshot::Take({::getpid()})).others;
  p.calibration = Calibrate(p);
  if (std::getenv("MODEL_BENCH_DEBUG")) {
    std::printf("  [the cells' own cast seconds by frame:");
    for (const auto& f : p.frames) {
      double all = 0;
      for (const auto& c : f.cells) all += c.cast_seconds;
      std::printf(" %.1f", 1e3 * all);
    }
    std::printf(" ms]\n");
  }
  return p;
}

// ---- 2. The model ---------------------------------------------------------------------------------

// Work in FIFO queues (threads, connections) on resources shared by the queues busy on them at
// the moment: a CPU with `capacity(k)` threads' worth for k busy threads (see Share for how), a
// link with its bandwidth in bytes per second whatever k, evenly. Time is simulated; nothing
// sleeps.
class Engine {
 public:
  using Capacity = std::function<double(int busy)>;
  // `occupied`, for CPUs: how many CPUs k busy threads occupy (what CPU time they are charged).
  int AddResource(Capacity capacity, Capacity occupied = nullptr) {
    Resource r;
    r.capacity = std::move(capacity);
    r.occupied = std::move(occupied);
    resources_.push_back(std::move(r));
    return static_cast<int>(resources_.size() - 1);
  }
  double charged(int resource) const { return resources_[static_cast<size_t>(resource)].charged; }
  double queue_charged(int queue) const { return queues_[static_cast<size_t>(queue)].charged; }
  int AddQueue(int resource) {
    Queue q;
    q.resource = resource;
    queues_.push_back(std::move(q));
    return static_cast<int>(queues_.size() - 1);
  }
  // `work` in the resource's units (seconds of one thread, bytes); `done` runs when it is finished.
  void Push(int queue, double work, std::function<void()> done) {
    Queue& q = queues_[static_cast<size_t>(queue)];
    if (q.jobs.empty()) q.since = now_;
    q.jobs.push_back({std::max(0.0, work), std::max(0.0, work), std::move(done)});
    resources_[static_cast<size_t>(q.resource)].pushed += std::max(0.0, work);
  }
  double pushed(int resource) const { return resources_[static_cast<size_t>(resource)].pushed; }
  void At(double t, std::function<void()> fn) { events_.push({t, seq_++, std::move(fn)}); }
  double now() const { return now_; }
  double busy(int queue) const { return queues_[static_cast<size_t>(queue)].busy; }
  void ResetBusy() {
    for (auto& q : queues_) q.busy = 0;
  }
  void Run();

 private:
  void Share();
  struct Job {
    double work, remaining;
    std::function<void()> done;
  };
  struct Queue {
    int resource = 0;
    std::deque<Job> jobs;
    double since = 0;    // when it last went from idle to busy
    double rate = 0;     // its share of its resource now
    double busy = 0;     // time with a job at its head
    double charged = 0;  // CPU seconds (its share of the CPUs its resource's busy threads occupy)
  };
  struct Resource {
    Capacity capacity;
    int active = 0;
    double rate = 0;
    double pushed = 0;  // all the work given to it
    Capacity occupied;
    double charged = 0;  // CPU seconds
  };
  struct Event {
    double t;
    uint64_t seq;
    std::function<void()> fn;
    bool operator>(const Event& o) const { return t != o.t ? t > o.t : seq > o.seq; }
  };
  std::vector<Resource> resources_;
  std::vector<Queue> queues_;
  std::priority_queue<Event, std::vector<Event>, std::greater<>> events_;
  double now_ = 0;
  uint64_t seq_ = 0;
};

// Each busy queue's share of its resource. A link's bandwidth is shared evenly. A CPU resource's
// is not, when more threads are busy than it has CPUs (and it has a CPU and a half or more; less
// is time-sliced evenly): the thread busy the longest keeps a whole CPU and those that woke since
// share the rest, as the kernel leaves a running thread its CPU and puts the one that wakes on
// the other. Measured: a fresh renderd's loop thread, busy
// through a first frame while the client's thread and the worker come and go, ran 97% of it
// where the model's, shared evenly, ran 88%; and with two servers and the client on the two
// vCPUs the model's later frames were 5-20% short (two full runs with this rule: every later
// frame within 15%, 20 of 24 checks against 26 of 36 in three runs without it).
void Engine::Share() {
  for (auto& q : queues_) q.rate = resources_[static_cast<size_t>(q.resource)].rate;
  for (size_t ri = 0; ri < resources_.size(); ++ri) {
    Resource& r = resources_[ri];
    if (!r.occupied || r.active < 2) continue;
    const double whole = r.capacity(r.active), one = r.capacity(1);
    if (whole >= one * r.active - 1e-12) continue;  // a CPU each
    if (whole < 1.5 * one) continue;                 // under a CPU and a half: time slices, evenly
    Queue* first = nullptr;
    for (auto& q : queues_) {
      if (q.resource == static_cast<int>(ri) && !q.jobs.empty() && (!first || q.since < first->since)) first = &q;
    }
    const double rest = (whole - one) / (r.active - 1);
    for (auto& q : queues_) {
      if (q.resource == static_cast<int>(ri) && !q.jobs.empty()) q.rate = &q == first ? one : rest;
    }
  }
}

void Engine::Run() {
  constexpr double kInf = std::numeric_limits<double>::infinity();
  while (true) {
    for (auto& r : resources_) r.active = 0;
    for (const auto& q : queues_) {
      if (!q.jobs.empty()) ++resources_[static_cast<size_t>(q.resource)].active;
    }
    for (auto& r : resources_) r.rate = r.active ? r.capacity(r.active) / r.active : 0;
    Share();
    double dt = kInf;
    for (const auto& q : queues_) {
      if (!q.jobs.empty()) dt = std::min(dt, q.jobs.front().remaining / q.rate);
    }
    const bool event_first = !events_.empty() && events_.top().t <= now_ + dt;
    if (!event_first && dt == kInf) return;
    const double step = event_first ? std::max(0.0, events_.top().t - now_) : dt;
    for (auto& q : queues_) {
      if (q.jobs.empty()) continue;
      q.jobs.front().remaining -= step * q.rate;
      q.busy += step;
    }
    for (auto& r : resources_) {
      if (r.active && r.occupied) r.charged += step * r.occupied(r.active);
    }
    for (auto& q : queues_) {
      const Resource& r = resources_[static_cast<size_t>(q.resource)];
      if (!q.jobs.empty() && r.occupied) q.charged += step * r.occupied(r.active) * q.rate / (r.rate * r.active);
    }
    now_ += step;
    if (event_first) {
      std::function<void()> fn = events_.top().fn;
      events_.pop();
      fn();
      continue;
    }
    std::vector<std::function<void()>> done;
    for (auto& q : queues_) {
      if (!q.jobs.empty() && q.jobs.front().remaining <= 1e-9 * std::max(1e-6, q.jobs.front().work)) {
        done.push_back(std::move(q.jobs.front().done));
        q.jobs.pop_front();
      }
    }
    for (auto& fn : done) fn();
  }
}

struct HostSpec {
  double cores = 2;  // threads' worth when as many threads are busy (or more)
  double speed = 1;  // one thread's work per second, in the profile's seconds
  double Capacity(int busy) const { return speed * std::min<double>(busy, cores); }
  // CPUs its busy threads occupy (the CPU time they are charged).
  double Occupied(int busy) const { return std::min<double>(busy, cores); }
};

struct LinkSpec {
  std::string name;
  double bytes_per_s = 1e9;
  double latency = 25e-6;  // one way
  bool shared = false;     // one link at the client for every server (else one per server)
};

struct ModelConfig {
  int servers = 1;
  int in_flight = 3;
  LinkSpec link;
  bool one_machine = false;  // client and servers on this machine (the validation runs)
  HostSpec machine;          // when one_machine
  HostSpec client, server;   // otherwise
  int client_threads = 2;    // the client's ParallelFor width (index, plan)
};

struct FramePrediction {
  double seconds = 0;
  uint64_t sent = 0, received = 0;
  size_t blocks_sent = 0, stolen = 0;
  size_t blocks_admitted = 0;  // places in the servers' assembled volumes filled (sent, or equal to one sent)
  // Where the time went, for the analysis (seconds of this frame):
  double worker_busiest = 0;  // the busiest server's worker: casts (with their unskipped parts, classifications)
  double cast_share = 0;      // the frame's casts (as profiled) / servers: what a perfect split would give each
  double loop_busiest = 0;    // the busiest server's loop thread: requests, and admitting the blocks it lacked
  double largest_cell = 0;    // the one costliest cell: prepare + cast
  double client_serial = 0;   // index + plan + finish (one thread's wall at client_threads) + the paste mutex
  double link_busiest = 0;    // the busiest link, either direction
  double worker_charged = 0;  // CPU seconds of the servers' workers in this frame
  double loop_charged = 0;    // CPU seconds of the servers' loop threads in this frame
  double client_charged = 0;  // CPU seconds of the client's threads in this frame
  double cpu_charged = 0;     // CPU seconds of every thread in this frame
};

// One simulated run: the frames of a profile, one after the other, with fresh servers.
class RunModel {
 public:
  RunModel(const Profile& p, const ModelConfig& c) : p_(p), c_(c) {
    const bool shared = c_.one_machine && c_.servers >= 2 && p_.shared_measured;
    cell_loop_ = shared ? p_.shared_cell_loop : p_.cell_loop;
    cell_worker_ = shared ? p_.shared_cell_worker : p_.cell_worker;
    cell_client_ = shared ? p_.shared_cell_client : p_.cell_client;
  }
  std::vector<FramePrediction> Run();
  // The CPU seconds the run's threads were charged, and its servers' workers alone.
  double cpu_charged() const {
    double w = 0;
    for (int r : cpus_) w += e_.charged(r);
    return w;
  }
  double worker_charged() const {
    double w = 0;
    for (const Server& sv : servers_) w += e_.queue_charged(sv.worker);
    return w;
  }
  double loop_charged() const {
    double w = 0;
    for (const Server& sv : servers_) w += e_.queue_charged(sv.loop);
    return w;
  }
  double client_charged() const {
    double w = e_.queue_charged(mutex_);
    for (int q : main_) w += e_.queue_charged(q);
    for (const Server& sv : servers_) w += e_.queue_charged(sv.ct);
    return w;
  }

 private:
  struct Server {
    int ct = 0, up = 0, down = 0, loop = 0, worker = 0;
    bool connected = false, busy = false;
    int outstanding = 0;
    std::deque<size_t> inbox;          // results arrived, not yet read
    std::unordered_set<size_t> held;   // the client's picture of its cache, by hash (= its cache: no eviction)
    std::vector<char> rendered;        // blocks of the cells it has rendered (the steals' affinity)
    bool retry_set = false;            // a wake-up for a costly steal's patience is pending
    std::vector<char> known, in_grid;  // its assembled volume
    std::vector<size_t> dirty;
    size_t clean = 0;
    int grid_version = 0, worker_version = -1;  // the grid of the last renderer its worker made
    bool has_slot = false;                      // its store has a slot for the volume
  };
  void StartFrame();
  void Connect(size_t s);
  void Step(size_t s);
  void Send(size_t s, size_t cell);
  void Arrive(size_t s, size_t cell, const std::vector<size_t>& fresh);
  void CellDone();
  void EndFrame();
  void Parallel(double work, std::function<void()> done);
  double Latency() const { return c_.link.latency; }
  uint64_t BlockBytes(const std::vector<size_t>& blocks) const {
    uint64_t n = 0;
    for (size_t b : blocks) n += p_.blocks[b].raw;
    return n;
  }

  const Profile& p_;
  const ModelConfig& c_;
  Engine e_;
  double cell_loop_ = 0, cell_worker_ = 0, cell_client_ = 0;  // the per-cell overheads for this config
  std::vector<Server> servers_;
  std::vector<int> main_;  // the client's ParallelFor threads (main_[0]: the caller's)
  int mutex_ = 0;
  std::vector<int> link_queues_;
  std::vector<int> cpus_;  // the CPU resources
  double workers_before_ = 0, loops_before_ = 0, client_before_ = 0, cpu_before_ = 0;
  size_t frame_ = 0;
  double frame_start_ = 0;
  const FrameProfile* fp_ = nullptr;
  std::vector<size_t> order_;  // work position -> index in fp_->cells
  std::unique_ptr<CellScheduler> sched_;
  size_t done_ = 0;
  std::unordered_map<size_t, int> last_server_;      // by cell id
  std::unordered_map<size_t, int> last_wanted_;      // by cell id: its band in last frame's split
  double patience_ = 0;                              // this frame's, for costly steals
  double last_gap_ = 0;             // the longest time between two results from one server (this frame so far)
  std::vector<double> result_at_;  // per server: when its last result came this frame (negative: none)
  std::unordered_map<size_t, double> last_seconds_;  // by cell id
  std::unordered_map<size_t, double> seconds_;       // this frame's, by cell id
  FramePrediction cur_;
  double serial_ = 0;
  std::vector<FramePrediction> out_;
};

void RunModel::Parallel(double work, std::function<void()> done) {
  auto left = std::make_shared<int>(static_cast<int>(main_.size()));
  auto fn = std::make_shared<std::function<void()>>(std::move(done));
  for (int q : main_) {
    e_.Push(q, work / static_cast<double>(main_.size()), [left, fn] {
      if (--*left == 0) (*fn)();
    });
  }
}

std::vector<FramePrediction> RunModel::Run() {
  const size_t n = static_cast<size_t>(c_.servers);
  int client_cpu = 0;
  std::vector<int> server_cpu(n);
  if (c_.one_machine) {
    const HostSpec m = c_.machine;
    client_cpu = e_.AddResource([m](int k) { return m.Capacity(k); }, [m](int k) { return m.Occupied(k); });
    for (auto& r : server_cpu) r = client_cpu;
  } else {
    const HostSpec ch = c_.client, sh = c_.server;
    client_cpu = e_.AddResource([ch](int k) { return ch.Capacity(k); }, [ch](int k) { return ch.Occupied(k); });
    for (auto& r : server_cpu) {
      r = e_.AddResource([sh](int k) { return sh.Capacity(k); }, [sh](int k) { return sh.Occupied(k); });
    }
  }
  cpus_.push_back(client_cpu);
  if (!c_.one_machine) cpus_.insert(cpus_.end(), server_cpu.begin(), server_cpu.end());
  const double bw = c_.link.bytes_per_s;
  int shared_up = -1, shared_down = -1;
  if (c_.link.shared) {
    shared_up = e_.AddResource([bw](int) { return bw; });
    shared_down = e_.AddResource([bw](int) { return bw; });
  }
  for (int k = 0; k < std::max(1, c_.client_threads); ++k) main_.push_back(e_.AddQueue(client_cpu));
  mutex_ = e_.AddQueue(client_cpu);
  const size_t nblocks = p_.blocks.size();
  servers_.resize(n);
  for (size_t s = 0; s < n; ++s) {
    Server& sv = servers_[s];
    sv.ct = e_.AddQueue(client_cpu);
    sv.up = e_.AddQueue(c_.link.shared ? shared_up : e_.AddResource([bw](int) { return bw; }));
    sv.down = e_.AddQueue(c_.link.shared ? shared_down : e_.AddResource([bw](int) { return bw; }));
    sv.loop = e_.AddQueue(server_cpu[s]);
    sv.worker = e_.AddQueue(server_cpu[s]);
    sv.known.assign(nblocks, 0);
    sv.in_grid.assign(nblocks, 0);
    link_queues_.push_back(sv.up);
    link_queues_.push_back(sv.down);
  }
  StartFrame();
  e_.Run();
  return out_;
}

void RunModel::StartFrame() {
  if (frame_ >= p_.frames.size()) return;
  fp_ = &p_.frames[frame_];
  frame_start_ = e_.now();
  e_.ResetBusy();
  cur_ = FramePrediction();
  serial_ = 0;
  done_ = 0;
  // The Coordinator's order: heaviest first by last frame's cast seconds, else by footprint voxels.
  order_.resize(fp_->cells.size());
  for (size_t i = 0; i < order_.size(); ++i) order_[i] = i;
  auto cost = [&](size_t i) {
    auto it = last_seconds_.find(fp_->cells[i].id);
    return it != last_seconds_.end() ? it->second : 1e-9 * static_cast<double>(fp_->cells[i].voxels);
  };
  std::stable_sort(order_.begin(), order_.end(), [&](size_t a, size_t b) { return cost(a) > cost(b); });
  // Owners, as Coordinator::Impl::Owners: BandOwners (renderd/cell_scheduler.h) of last frame's
  // cast seconds of the same cell, else footprint voxels, and the bytes each server holds; a move
  // the last frame's split did not make too waits a frame (BandOwners' wanted_before).
  const size_t n = servers_.size();
  std::vector<int> owner(order_.size(), -1);
  std::vector<std::string> names;
  std::vector<double> place;
  std::vector<std::vector<float>> affinity(order_.size(), std::vector<float>(n, 0.0f));
  for (size_t w = 0; w < order_.size(); ++w) {
    const CellProfile& c = fp_->cells[order_[w]];
    names.push_back("cell " + RectText(c.rect));
    place.push_back(c.rect.y + c.rect.h / 2.0);
    for (size_t s = 0; s < n; ++s) {
      size_t read = 0;
      for (size_t b : c.blocks) read += servers_[s].rendered.size() > b && servers_[s].rendered[b];
      affinity[w][s] = c.blocks.empty() ? 0.0f : static_cast<float>(read) / static_cast<float>(c.blocks.size());
    }
  }
  if (n >= 2) {
    std::vector<int> row(order_.size()), column(order_.size()), previous(order_.size(), -1), before(order_.size(), -1);
    std::vector<double> costs(order_.size());
    std::vector<std::vector<uint64_t>> held(order_.size(), std::vector<uint64_t>(n, 0));
    for (size_t w = 0; w < order_.size(); ++w) {
      const CellProfile& c = fp_->cells[order_[w]];
      row[w] = 2 * c.rect.y + c.rect.h, column[w] = 2 * c.rect.x + c.rect.w;
      costs[w] = cost(order_[w]);
      if (auto it = last_server_.find(c.id); it != last_server_.end()) previous[w] = it->second;
      if (auto it = last_wanted_.find(c.id); it != last_wanted_.end()) before[w] = it->second;
      for (size_t s = 0; s < n; ++s) {
        for (size_t b : c.blocks) held[w][s] += servers_[s].held.count(p_.blocks[b].same) ? p_.blocks[b].raw : 0;
      }
    }
    std::vector<int> wanted;
    owner = BandOwners(row, column, costs, n, held, previous, before, &wanted);
    last_wanted_.clear();
    for (size_t w = 0; w < order_.size() && w < wanted.size(); ++w) last_wanted_[fp_->cells[order_[w]].id] = wanted[w];
  }
  sched_ = std::make_unique<CellScheduler>(std::move(names), n, [] {}, owner, place, affinity);
  // The Coordinator's patience for costly steals: four of the last frame's longest cells or gaps
  // between two results from one server.
  double longest = 0;
  for (const auto& [id, sec] : last_seconds_) longest = std::max(longest, sec);
  patience_ = StealPatience(longest, last_gap_);
  if (patience_ > 0) sched_->SetPatience(patience_, [this] { return e_.now(); });
  last_gap_ = 0;
  result_at_.assign(servers_.size(), -1.0);
  const double index = frame_ == 0 ? p_.index : 0;
  const double wall_share = 1.0 / static_cast<double>(main_.size());
  serial_ += (index + fp_->plan) * wall_share;
  auto go = [this] {
    Parallel(fp_->plan, [this] {
      for (size_t s = 0; s < servers_.size(); ++s) {
        if (servers_[s].connected)
          Step(s);
        else
          Connect(s);
      }
    });
  };
  if (index > 0)
    Parallel(index, go);
  else
    go();
}

// Open (TCP's handshake and HELLO: two round trips) and Synchronize (CACHE_QUERY, CACHE_STATE).
void RunModel::Connect(size_t s) {
  e_.At(e_.now() + 4 * Latency(), [this, s] {
    Server& sv = servers_[s];
    e_.Push(sv.up, static_cast<double>(p_.query_bytes), [this, s] {
      e_.At(e_.now() + Latency(), [this, s] {
        Server& sv = servers_[s];
        e_.Push(sv.loop, p_.query_server, [this, s] {
          e_.Push(servers_[s].down, static_cast<double>(p_.state_bytes), [this, s] {
            e_.At(e_.now() + Latency(), [this, s] {
              servers_[s].connected = true;
              Step(s);
            });
          });
        });
      });
    });
  });
}

// The server's thread on the client, as Coordinator::Impl::Serve: top up to in_flight cells, then
// read one answer (decode it, paste it under the mutex), and again.
void RunModel::Step(size_t s) {
  Server& sv = servers_[s];
  if (sv.busy || !sv.connected) return;
  size_t w;
  if (sv.outstanding < std::max(1, c_.in_flight) && sched_->TryTake(s, &w)) return Send(s, w);
  if (sv.inbox.empty()) {
    // Waiting for an answer, or (none outstanding) for work: WaitForWork wakes when a costly
    // steal's patience has run out.
    if (sv.outstanding == 0 && patience_ > 0 && !sv.retry_set && done_ < fp_->cells.size()) {
      sv.retry_set = true;
      const size_t frame = frame_;
      e_.At(e_.now() + patience_ / 4, [this, s, frame] {
        servers_[s].retry_set = false;
        if (frame == frame_) Step(s);
      });
    }
    return;
  }
  const size_t cell = sv.inbox.front();
  sv.inbox.pop_front();
  sv.busy = true;
  const CellProfile& c = fp_->cells[order_[cell]];
  e_.Push(sv.ct, c.result_decode + cell_client_, [this, s, cell, &c] {
    e_.Push(mutex_, c.add, [this, s, cell] {
      Server& sv = servers_[s];
      sched_->Finish(cell, s);
      if (result_at_[s] >= 0) last_gap_ = std::max(last_gap_, e_.now() - result_at_[s]);
      result_at_[s] = e_.now();
      if (sv.rendered.size() != p_.blocks.size()) sv.rendered.assign(p_.blocks.size(), 0);
      for (size_t b : fp_->cells[order_[cell]].blocks) sv.rendered[b] = 1;
      --sv.outstanding;
      sv.busy = false;
      CellDone();
      Step(s);
    });
  });
}

void RunModel::Send(size_t s, size_t cell) {
  Server& sv = servers_[s];
  const CellProfile& c = fp_->cells[order_[cell]];
  std::vector<size_t> fresh;  // blocks whose data goes with the request
  double encode = c.encode;
  uint64_t bytes = c.request_bytes;
  for (size_t b : c.blocks) {
    if (sv.held.insert(p_.blocks[b].same).second) {
      fresh.push_back(b);
      encode += p_.blocks[b].encode + p_.block_client;
      bytes += p_.blocks[b].wire;
    }
  }
  cur_.sent += bytes;
  cur_.blocks_sent += fresh.size();
  ++sv.outstanding;
  sv.busy = true;
  e_.Push(sv.ct, encode, [this, s, cell, bytes, fresh] {
    Server& sv = servers_[s];
    e_.Push(sv.up, static_cast<double>(bytes), [this, s, cell, fresh] {
      e_.At(e_.now() + Latency(), [this, s, cell, fresh] { Arrive(s, cell, fresh); });
    });
    sv.busy = false;
    Step(s);
  });
}

// The request is in: the loop thread decodes it and admits its blocks (PrepareCell, with
// VolumeStore::Admit's grid rule), then the worker casts it and the loop sends the answer.
void RunModel::Arrive(size_t s, size_t cell, const std::vector<size_t>& fresh) {
  Server& sv = servers_[s];
  const CellProfile& c = fp_->cells[order_[cell]];
  double prepare = c.prepare;
  if (!sv.has_slot && !c.blocks.empty()) prepare += p_.slot_setup, sv.has_slot = true;
  prepare += cell_loop_ + p_.block_loop * static_cast<double>(fresh.size());
  size_t added = 0;
  // Every block of the cell its assembled volume lacks: decoded and checked when its data came with
  // this request, else (its hash was sent before, for another place) taken from the cache.
  const std::unordered_set<size_t> sent(fresh.begin(), fresh.end());
  for (size_t b : c.blocks) {
    if (sv.known[b]) continue;
    sv.known[b] = 1;
    sv.dirty.push_back(b);
    prepare += sent.count(b) ? p_.blocks[b].admit : p_.blocks[b].admit_cached;
    ++added;
    ++cur_.blocks_admitted;
  }
  const size_t dirty = sv.dirty.size();
  if (dirty > 0 && (64 * added >= sv.clean || 8 * dirty >= std::max<size_t>(64, sv.clean) ||
                    (added == 0 && 64 * dirty >= sv.clean))) {
    prepare += p_.grid_copy + p_.grid_per_block * static_cast<double>(dirty);
    for (size_t b : sv.dirty) sv.in_grid[b] = 1;
    sv.clean += dirty;
    sv.dirty.clear();
    ++sv.grid_version;
  }
  size_t unknown = 0;
  for (size_t b : c.blocks) unknown += sv.in_grid[b] ? 0 : 1;
  const double u = c.blocks.empty() ? 0 : static_cast<double>(unknown) / static_cast<double>(c.blocks.size());
  double cast = c.cast * (1 + u * (c.noskip - 1)) + c.result_encode + cell_worker_;
  const double own = c.cast_seconds * (1 + u * (c.noskip - 1));  // the cast's own work, as its server times it
  if (sv.grid_version != sv.worker_version) {
    cast += p_.classify;
    sv.worker_version = sv.grid_version;
  }
  cur_.largest_cell = std::max(cur_.largest_cell, prepare + cast);
  e_.Push(sv.loop, prepare, [this, s, cell, cast, own, &c] {
    // What its CellResult says it took, as a server measures it: the cast's wall time, so with
    // whatever the threads sharing the CPUs took from it meanwhile (a quarter more on this VM's 2
    // vCPUs with two servers and the client). The next frame's order and bands go by it.
    auto start = std::make_shared<double>(0);
    e_.Push(servers_[s].worker, 0, [this, start] { *start = e_.now(); });
    e_.Push(servers_[s].worker, cast, [this, s, cell, cast, own, start, &c] {
      seconds_[c.id] = (e_.now() - *start) * own / std::max(cast, 1e-12);
      // The answer goes out from the loop thread, behind whatever it is preparing.
      e_.Push(servers_[s].loop, 0, [this, s, cell, &c] {
        cur_.received += c.result_bytes;
        e_.Push(servers_[s].down, static_cast<double>(c.result_bytes), [this, s, cell] {
          e_.At(e_.now() + Latency(), [this, s, cell] {
            servers_[s].inbox.push_back(cell);
            Step(s);
          });
        });
      });
    });
  });
}

void RunModel::CellDone() {
  if (++done_ < fp_->cells.size()) return;
  e_.Push(main_[0], fp_->finish, [this] { EndFrame(); });
}

void RunModel::EndFrame() {
  cur_.seconds = e_.now() - frame_start_;
  cur_.stolen = sched_->stolen();
  serial_ += fp_->finish + e_.busy(mutex_);
  cur_.client_serial = serial_;
  for (const Server& sv : servers_) {
    cur_.worker_busiest = std::max(cur_.worker_busiest, e_.busy(sv.worker));
    cur_.loop_busiest = std::max(cur_.loop_busiest, e_.busy(sv.loop));
  }
  for (const CellProfile& c : fp_->cells) cur_.cast_share += c.cast;
  cur_.cast_share /= static_cast<double>(servers_.size());
  for (int q : link_queues_) cur_.link_busiest = std::max(cur_.link_busiest, e_.busy(q));
  const double workers = worker_charged(), cpu = cpu_charged(), loops = loop_charged(), client = client_charged();
  cur_.worker_charged = workers - workers_before_;
  cur_.loop_charged = loops - loops_before_;
  cur_.client_charged = client - client_before_;
  cur_.cpu_charged = cpu - cpu_before_;
  workers_before_ = workers;
  loops_before_ = loops;
  client_before_ = client;
  cpu_before_ = cpu;
  for (size_t w = 0; w < order_.size(); ++w) {
    const CellProfile& c = fp_->cells[order_[w]];
    last_server_[c.id] = sched_->server_of(w);
    last_seconds_[c.id] = seconds_.count(c.id) ? seconds_[c.id] : c.cast_seconds;
  }
  // Cells that left the view are forgotten, as the Coordinator's maps are rebuilt every frame.
  std::unordered_map<size_t, int> keep_server;
  std::unordered_map<size_t, double> keep_seconds;
  for (size_t w = 0; w < order_.size(); ++w) {
    const size_t id = fp_->cells[order_[w]].id;
    keep_server[id] = last_server_[id];
    keep_seconds[id] = last_seconds_[id];
  }
  last_server_ = std::move(keep_server);
  last_seconds_ = std::move(keep_seconds);
  seconds_.clear();
  if (std::getenv("MODEL_BENCH_DEBUG")) {
    std::printf("  [model %d servers, frame %zu: %.1f ms; main %.1f mutex %.1f;", c_.servers, frame_,
                cur_.seconds * 1e3, e_.busy(main_[0]) * 1e3, e_.busy(mutex_) * 1e3);
    for (const Server& sv : servers_) {
      std::printf(" | ct %.1f up %.1f loop %.1f worker %.1f down %.1f", e_.busy(sv.ct) * 1e3, e_.busy(sv.up) * 1e3,
                  e_.busy(sv.loop) * 1e3, e_.busy(sv.worker) * 1e3, e_.busy(sv.down) * 1e3);
    }
    std::printf("; stolen %zu, blocks %zu]\n", cur_.stolen, cur_.blocks_sent);
  }
  out_.push_back(cur_);
  ++frame_;
  StartFrame();
}

struct Summary {
  double first_charged = 0, later_charged = 0;  // CPU seconds of every thread: frame 0, frames 1..
  double first = 0, later = 0;                  // seconds (later: the mean of frames 1..)
  double later_median = 0;                      // seconds
  double first_mb = 0, later_mb = 0;            // sent (later: the mean)
  double later_back_mb = 0;
  FramePrediction first_frame, later_frame;  // the frames themselves (later: the one nearest the mean)
};

// Later frames by their mean: which later frame pays for moving blocks between servers (the
// bands following the turn, a steal) follows cast times measured to the tenth of a millisecond,
// so a real run and its model put that cost in different frames (model_bench --frames 13, two
// servers: frame 1 at 115 ms in the model, 44-120 ms in three real runs, the others 18-47 ms in
// both); their medians then compare different frames, their means the same work.
Summary Summarize(const std::vector<FramePrediction>& frames) {
  Summary s;
  if (frames.empty()) return s;
  s.first = frames[0].seconds;
  s.first_mb = frames[0].sent / 1e6;
  s.first_frame = frames[0];
  std::vector<FramePrediction> later(frames.begin() + 1, frames.end());
  if (later.empty()) return s;
  std::vector<double> ms;
  const double n = static_cast<double>(later.size());
  for (const auto& f : later) {
    ms.push_back(f.seconds);
    s.later += f.seconds / n, s.later_mb += f.sent / 1e6 / n, s.later_back_mb += f.received / 1e6 / n;
  }
  s.later_median = Median(ms);
  s.later_frame = *std::min_element(later.begin(), later.end(), [&](const auto& a, const auto& b) {
    return std::abs(a.seconds - s.later) < std::abs(b.seconds - s.later);
  });
  return s;
}

Summary Predict(const Profile& p, const ModelConfig& c) {
  RunModel m(p, c);
  const std::vector<FramePrediction> frames = m.Run();
  Summary s = Summarize(frames);
  if (!frames.empty()) s.first_charged = frames[0].cpu_charged;
  for (size_t f = 1; f < frames.size(); ++f) s.later_charged += frames[f].cpu_charged;
  return s;
}

// ---- 3. Real runs -------------------------------------------------------------------------------

struct Measured {
  Summary summary;
  size_t stolen_later = 0;
};

// Frames of the scene through a Coordinator on `servers` (fresh renderds), timed as dist_bench does.
Result<Measured> RunReal(const Scene& scene, const std::vector<std::string>& servers, const Options& opt,
                         const std::function<void(size_t frame)>& after_frame = nullptr) {
  DistributedOptions d;
  d.servers = servers;
  d.cell_size = opt.cell;
  d.in_flight = opt.in_flight;
  d.codec = kCodec;
  d.timeout_ms = 600000;
  Coordinator coordinator(d);
  std::vector<FramePrediction> frames;
  std::vector<double> stolen;
  for (const RenderSettings& s : scene.views) {
    DistributedStats stats;
    Result<RenderedImage> img = Internal("not rendered");
    const double t = Time([&] { img = coordinator.Render(scene.volume, s, &stats); });
    if (!img.ok()) return img.status();
    if (after_frame) after_frame(frames.size());
    if (std::getenv("MODEL_BENCH_DEBUG")) {
      std::printf("  [real %zu servers, frame %zu: %.1f ms; plan %.1f", servers.size(), frames.size(), 1e3 * t,
                  1e3 * stats.plan_seconds);
      for (size_t k = 0; k < servers.size(); ++k) {
        double cast = 0;
        int cells = 0;
        for (size_t i = 0; i < stats.cell_server.size(); ++i) {
          if (stats.cell_server[i] == static_cast<int>(k)) cast += stats.cell_seconds[i], ++cells;
        }
        std::printf(" | %d cells cast %.1f done %.1f", cells, 1e3 * cast,
                    k < stats.server_done_seconds.size() ? 1e3 * stats.server_done_seconds[k] : -1.0);
      }
      double all = 0;
      for (double c : stats.cell_seconds) all += c;
      std::printf("; stolen %zu, blocks %zu; cells cast %.1f ms in all]\n", stats.stolen, stats.blocks_sent, 1e3 * all);
    }
    FramePrediction f;
    f.seconds = t;
    f.sent = stats.bytes_sent;
    f.received = stats.bytes_received;
    f.blocks_sent = stats.blocks_sent;
    f.stolen = stats.stolen;
    frames.push_back(f);
    if (frames.size() > 1) stolen.push_back(static_cast<double>(stats.stolen));
  }
  Measured m;
  m.summary = Summarize(frames);
  m.stolen_later = static_cast<size_t>(Median(stolen));
  return m;
}

// Runs argv (looked up in PATH) to its end; its stderr is the error's text.
Status RunCommand(const std::vector<std::string>& argv) {
  int err[2];
  if (::pipe(err) != 0) return IoError(std::string("pipe: ") + std::strerror(errno));
  SpawnOptions o;
  o.fds = {{1, kDevNull}, {2, err[1]}};
  o.search_path = true;
  auto pid = Spawn(argv, o);
  ::close(err[1]);
  std::string text;
  char buf[256];
  for (ssize_t n; (n = ::read(err[0], buf, sizeof buf)) > 0;) text.append(buf, static_cast<size_t>(n));
  ::close(err[0]);
  if (!pid.ok()) return pid.status();
  int status = 0;
  ::waitpid(pid.value(), &status, 0);
  if (WIFEXITED(status) && WEXITSTATUS(status) == 0) return Status::Ok();
  std::string line;
  for (const auto& a : argv) line += (line.empty() ? "" : " ") + a;
  while (!text.empty() && (text.back() == '\n' || text.back() == ' ')) text.pop_back();
  return IoError("'" + line + "' failed: " + text.substr(0, 200));
}

// What a signal must undo: our namespaces (their mount points) and our renderds. Written only by
// the main thread before the runs that need them; read by the handler.
constexpr int kMaxCleanup = 16;
char g_netns_paths[kMaxCleanup][96];
std::atomic<int> g_netns_count{0};
pid_t g_children[kMaxCleanup];
std::atomic<int> g_child_count{0};

void OnSignal(int sig) {
  for (int i = 0; i < g_child_count.load(); ++i) {
    if (g_children[i] > 0) ::kill(g_children[i], SIGKILL), ::waitpid(g_children[i], nullptr, 0);
  }
  for (int i = 0; i < g_netns_count.load(); ++i) {
    ::umount2(g_netns_paths[i], MNT_DETACH);
    ::unlink(g_netns_paths[i]);
  }
  ::signal(sig, SIG_DFL);
  ::raise(sig);
}

void NoteChild(pid_t pid, bool add) {
  const int n = g_child_count.load();
  if (add) {
    for (int i = 0; i < n; ++i) {
      if (g_children[i] <= 0) {
        g_children[i] = pid;
        return;
      }
    }
    if (n < kMaxCleanup) {
      g_children[n] = pid;
      g_child_count.store(n + 1);
    }
    return;
  }
  for (int i = 0; i < n; ++i) {
    if (g_children[i] == pid) g_children[i] = -1;
  }
}

Status EnterNetns(const std::string& ns) {
  const std::string path = "/run/netns/" + ns;
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) return IoError(path + ": " + std::strerror(errno));
  const int rc = ::setns(fd, CLONE_NEWNET);
  const int saved = errno;
  ::close(fd);
  if (rc != 0) return IoError("setns " + path + ": " + std::strerror(saved));
  return Status::Ok();
}

// Runs fn on a thread of its own in network namespace `ns` ("": this one). The threads it starts
// (the Coordinator's) are in it too: a thread's namespace is inherited by the threads it creates.
template <typename T>
Result<T> InNetns(const std::string& ns, const std::function<Result<T>()>& fn) {
  Result<T> out = Internal("not run");
  std::thread t([&] {
    if (!ns.empty()) {
      Status st = EnterNetns(ns);
      if (!st.ok()) {
        out = st;
        return;
      }
    }
    out = fn();
  });
  t.join();
  return out;
}

// A renderd (--threads 1) on `ip`, in network namespace `ns` ("": this one, as bench::Daemon) by
// `ip netns exec NS $SHASTRA_BIN renderd ...` (ip execs it: the pid is the renderd's); its log goes
// to `log` ("": nowhere). Killed on destruction.
class Renderd {
 public:
  Renderd(const std::string& ns, const std::string& ip, const std::string& log) {
    const char* bin = std::getenv("SHASTRA_BIN");
    std::vector<std::string> argv = {bin ? bin : "./shastra", "renderd", "--listen", ip + ":0", "--threads", "1"};
    if (!ns.empty()) {
      argv.insert(argv.begin(), {"ip", "netns", "exec", ns});
      argv.push_back("--insecure");  // not loopback: it would want a secret
    }
    if (!log.empty()) argv.insert(argv.end(), {"--log-level", "debug"});  // a line per cell
    int out[2];
    if (::pipe(out) != 0) return;
    const int err = log.empty() ? kDevNull : ::open(log.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    SpawnOptions o;
    o.fds = {{1, out[1]}, {2, err < 0 ? kDevNull : err}};
    o.search_path = !ns.empty();
    auto pid = Spawn(argv, o);
    pid_ = pid.ok() ? pid.value() : -1;
    if (pid_ > 0) NoteChild(pid_, true);
    ::close(out[1]);
    if (err >= 0) ::close(err);
    std::string line;
    char c;
    while (::read(out[0], &c, 1) == 1 && c != '\n') line += c;
    ::close(out[0]);
    const std::string ready = "renderd listening on ";
    if (line.rfind(ready, 0) == 0) address_ = line.substr(ready.size());
  }
  ~Renderd() {
    if (pid_ <= 0) return;
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
    NoteChild(pid_, false);
  }
  Renderd(const Renderd&) = delete;
  Renderd& operator=(const Renderd&) = delete;
  const std::string& address() const { return address_; }
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  std::string address_;
};

// Fresh renderds for one run; their logs in $MODEL_BENCH_LOGS/NAME-sK.log when that is set.
Result<std::vector<std::unique_ptr<Renderd>>> StartServers(int n, const std::string& name,
                                                           const std::function<std::string(size_t)>& ns,
                                                           const std::function<std::string(size_t)>& ip) {
  std::vector<std::unique_ptr<Renderd>> procs;
  const char* logs = std::getenv("MODEL_BENCH_LOGS");
  for (size_t k = 0; k < static_cast<size_t>(n); ++k) {
    const std::string log = logs ? std::string(logs) + "/" + name + "-s" + std::to_string(k + 1) + ".log" : "";
    procs.push_back(std::make_unique<Renderd>(ns(k), ip(k), log));
    if (procs.back()->address().empty()) {
      return IoError("renderd did not start" + (ns(k).empty() ? std::string(" (is ./shastra built? set SHASTRA_BIN)")
                                                              : " in namespace " + ns(k)));
    }
  }
  return procs;
}

// As scripts/net-bench.sh: the client in a namespace of its own, each server in its own, joined
// by a veth pair (10.78.N.1 at the client, 10.78.N.2 at server N), both ends shaped with tbf.
// Everything made is deleted on destruction (the veths go with their namespaces).
class NetLab {
 public:
  static Result<std::unique_ptr<NetLab>> Create(int servers) {
    auto lab = std::unique_ptr<NetLab>(new NetLab());
    const std::string pid = std::to_string(::getpid());
    lab->client_ = "shm-c-" + pid;
    SHASTRA_RETURN_IF_ERROR(lab->AddNetns(lab->client_));
    for (int n = 1; n <= servers; ++n) {
      const std::string ns = "shm-s" + std::to_string(n) + "-" + pid;
      SHASTRA_RETURN_IF_ERROR(lab->AddNetns(ns));
      lab->servers_.push_back(ns);
      const std::string vc = "shm" + pid + "c" + std::to_string(n), vs = "shm" + pid + "s" + std::to_string(n);
      const std::string net = "10.78." + std::to_string(n);
      SHASTRA_RETURN_IF_ERROR(RunCommand(
          {"ip", "link", "add", vc, "netns", lab->client_, "type", "veth", "peer", "name", vs, "netns", ns}));
      SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "-n", lab->client_, "addr", "add", net + ".1/24", "dev", vc}));
      SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "-n", lab->client_, "link", "set", vc, "up"}));
      SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "-n", ns, "addr", "add", net + ".2/24", "dev", vs}));
      SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "-n", ns, "link", "set", vs, "up"}));
      lab->devices_.push_back({vc, vs});
    }
    return lab;
  }
  ~NetLab() {
    for (auto it = made_.rbegin(); it != made_.rend(); ++it) (void)RunCommand({"ip", "netns", "delete", *it});
    g_netns_count.store(0);
  }
  NetLab(const NetLab&) = delete;
  NetLab& operator=(const NetLab&) = delete;
  // Both ends of every link at `rate` (tc's syntax, "10mbit"), as net-bench: burst 32kbit latency 50ms.
  Status Shape(const std::string& rate) {
    for (size_t n = 0; n < servers_.size(); ++n) {
      for (const auto& [ns, dev] :
           {std::pair{client_, devices_[n].first}, std::pair{servers_[n], devices_[n].second}}) {
        SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "netns", "exec", ns, "tc", "qdisc", "replace", "dev", dev, "root",
                                            "tbf", "rate", rate, "burst", "32kbit", "latency", "50ms"}));
      }
    }
    return Status::Ok();
  }
  const std::string& client() const { return client_; }
  const std::string& server(size_t n) const { return servers_[n]; }
  static std::string ServerIp(size_t n) { return "10.78." + std::to_string(n + 1) + ".2"; }

 private:
  NetLab() = default;
  Status AddNetns(const std::string& ns) {
    SHASTRA_RETURN_IF_ERROR(RunCommand({"ip", "netns", "add", ns}));
    made_.push_back(ns);
    const int k = g_netns_count.load();
    if (k < kMaxCleanup) {
      std::snprintf(g_netns_paths[k], sizeof g_netns_paths[k], "/run/netns/%s", ns.c_str());
      g_netns_count.store(k + 1);
    }
    return RunCommand({"ip", "-n", ns, "link", "set", "lo", "up"});
  }
  std::string client_;
  std::vector<std::string> servers_, made_;
  std::vector<std::pair<std::string, std::string>> devices_;
};

// The link between the client's namespace and a server's, measured with TCP as the renderds use
// it: the median round trip of one byte each way (no Nagle), and one bulk transfer's goodput.
struct LinkMeasure {
  double bytes_per_s = 0, rtt = 0;
};

bool WriteAll(int fd, const uint8_t* p, size_t n) {
  while (n > 0) {
    const ssize_t k = ::write(fd, p, n);
    if (k <= 0) return false;
    p += k, n -= static_cast<size_t>(k);
  }
  return true;
}
bool ReadAll(int fd, uint8_t* p, size_t n) {
  while (n > 0) {
    const ssize_t k = ::read(fd, p, n);
    if (k <= 0) return false;
    p += k, n -= static_cast<size_t>(k);
  }
  return true;
}

Result<LinkMeasure> ProbeLink(const std::string& client_ns, const std::string& server_ns, const std::string& ip,
                              size_t bytes) {
  constexpr int kPings = 40;
  std::promise<int> port_promise;
  auto port_future = port_promise.get_future();
  Result<int> served = Internal("not run");
  std::thread server([&] {
    served = InNetns<int>(server_ns, [&]() -> Result<int> {
      const int ls = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
      sockaddr_in a{};
      a.sin_family = AF_INET;
      ::inet_pton(AF_INET, ip.c_str(), &a.sin_addr);
      socklen_t len = sizeof a;
      if (ls < 0 || ::bind(ls, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 || ::listen(ls, 1) != 0 ||
          ::getsockname(ls, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
        port_promise.set_value(-1);
        if (ls >= 0) ::close(ls);
        return IoError("probe listener on " + ip + ": " + std::strerror(errno));
      }
      port_promise.set_value(ntohs(a.sin_port));
      const int c = ::accept(ls, nullptr, nullptr);
      ::close(ls);
      if (c < 0) return IoError(std::string("probe accept: ") + std::strerror(errno));
      const int one = 1;
      ::setsockopt(c, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
      uint8_t b = 0;
      bool ok = true;
      for (int k = 0; k < kPings && ok; ++k) ok = ReadAll(c, &b, 1) && WriteAll(c, &b, 1);
      std::vector<uint8_t> buf(1 << 16);
      for (size_t left = bytes; ok && left > 0;) {
        const ssize_t n = ::read(c, buf.data(), std::min(left, buf.size()));
        if (n <= 0)
          ok = false;
        else
          left -= static_cast<size_t>(n);
      }
      ok = ok && WriteAll(c, &b, 1);
      ::close(c);
      return ok ? Result<int>(0) : Result<int>(IoError("probe: the transfer broke off"));
    });
  });
  const int port = port_future.get();
  Result<LinkMeasure> measured = InNetns<LinkMeasure>(client_ns, [&]() -> Result<LinkMeasure> {
    if (port < 0) return IoError("no probe listener");
    const int s = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(port));
    ::inet_pton(AF_INET, ip.c_str(), &a.sin_addr);
    if (s < 0 || ::connect(s, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
      if (s >= 0) ::close(s);
      return IoError("probe connect to " + ip + ": " + std::strerror(errno));
    }
    const int one = 1;
    ::setsockopt(s, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    std::vector<double> rtts;
    uint8_t b = 1;
    bool ok = true;
    for (int k = 0; k < kPings && ok; ++k) {
      rtts.push_back(Time([&] { ok = WriteAll(s, &b, 1) && ReadAll(s, &b, 1); }));
    }
    const std::vector<uint8_t> buf(bytes, 0x5a);
    const double t = Time([&] { ok = ok && WriteAll(s, buf.data(), buf.size()) && ReadAll(s, &b, 1); });
    ::close(s);
    if (!ok) return IoError("probe: the transfer to " + ip + " broke off");
    LinkMeasure m;
    m.rtt = Median(rtts);
    m.bytes_per_s = static_cast<double>(bytes) / std::max(1e-6, t - m.rtt);
    return m;
  });
  server.join();
  if (!served.ok()) return served.status();
  return measured;
}

// ---- Validation ---------------------------------------------------------------------------------

struct Check {
  std::string link;
  int servers = 0;
  int passes = 1;
  int steady = 0;  // passes through which this VM kept its speed (Steady)
  // Each figure from the fastest steady pass (interference only ever adds time; any pass when
  // none was steady), with the model of that pass, what the others took of the CPUs and the speed
  // our threads had.
  struct Figure {
    double real = 0, model = 0, model_profile_speed = 0, real_mb = 0, model_mb = 0;
    double others = 0;
    double speed = 1;  // of our threads, against the profile's (from the other phase)
  };
  Figure first, later;
};

bool g_failed = false;

void PrintCheck(const Check& c) {
  auto line = [&](const char* kind, const Check::Figure& f) {
    const double ratio = f.model / std::max(f.real, 1e-9);
    char verdict[64] = "ok";
    if (std::fabs(ratio - 1) > kOffLimit) {
      std::snprintf(verdict, sizeof verdict, "MODEL OFF BY %.0f%%", 100 * (ratio - 1));
      g_failed = true;
    }
    char speed[16];
    std::snprintf(speed, sizeof speed, "%.2f", f.speed);
    char passes[16];
    std::snprintf(passes, sizeof passes, "%d/%d", c.steady, c.passes);
    std::printf("%-9s %7d %6s %6.2f %6s  %-6s %9.1f %9.1f %9.1f %7.3f %8.3f %8.3f   %s\n", c.link.c_str(), c.servers,
                passes, f.others, speed, kind, f.real * 1e3, f.model * 1e3, f.model_profile_speed * 1e3, ratio,
                f.real_mb, f.model_mb, verdict);
  };
  line("first", c.first);
  line("later", c.later);
  std::fflush(stdout);
}

// Per-cell overheads (Profile::cell_loop, cell_worker, cell_client): one fresh renderd renders
// frame 0's view, then frame 1's view `kOverheadFrames` times over (every block held after the
// first, nothing moves), and the CPU seconds its loop thread, its worker and this process's threads
// (the Coordinator's) used in those frames, less what the profile charges them for the same cells,
// over the cells. Then the per-block overheads (Profile::block_loop, block_client) from frame 0,
// which sends every block its cells need: the CPU seconds of its loop thread and of the client in
// it, less what the model of that frame charges them (the per-cell overheads included), over the
// blocks sent. Not a validation run: the view does not turn.
constexpr int kOverheadFrames = 30;
// CPU seconds of a process's threads to the nanosecond (/proc/PID/task/TID/schedstat; /proc's stat
// counts 10 ms ticks): its main thread's (`main`), else all the others'.
double ScheduledSeconds(pid_t pid, bool main) {
  double total = 0;
  std::error_code ec;
  for (const auto& e : std::filesystem::directory_iterator("/proc/" + std::to_string(pid) + "/task", ec)) {
    const bool is_main = e.path().filename().string() == std::to_string(pid);
    if (is_main != main) continue;
    if (FILE* f = std::fopen((e.path() / "schedstat").c_str(), "r")) {
      unsigned long long ns = 0;
      if (std::fscanf(f, "%llu", &ns) == 1) total += 1e-9 * static_cast<double>(ns);
      std::fclose(f);
    }
  }
  return total;
}
ModelConfig ValidationConfig(int servers, const LinkMeasure& link, const std::string& name, double others, double speed,
                             const Options& opt);

Status MeasureOverheads(const Scene& scene, const Options& opt, Profile* p) {
  Scene repeat = scene;
  repeat.views.assign(kOverheadFrames + 1, scene.views[1]);
  repeat.views[0] = scene.views[0];
  auto self = [] {
    struct rusage u;
    ::getrusage(RUSAGE_SELF, &u);
    return static_cast<double>(u.ru_utime.tv_sec + u.ru_stime.tv_sec) +
           1e-6 * static_cast<double>(u.ru_utime.tv_usec + u.ru_stime.tv_usec);
  };
  struct Mark {
    double loop = 0, worker = 0, client = 0;
  };
  // The CPU seconds so far of the renderds' loop threads, of their workers, and of this process.
  auto mark = [&](const std::vector<std::unique_ptr<Renderd>>& rs) {
    Mark m{0, 0, self()};
    for (const auto& r : rs) m.loop += ScheduledSeconds(r->pid(), true), m.worker += ScheduledSeconds(r->pid(), false);
    return m;
  };
  const FrameProfile& fp = p->frames[1];
  double c_loop = 0, c_worker = 0, c_client = fp.plan + fp.finish;
  for (const CellProfile& c : fp.cells) {
    c_loop += c.prepare, c_worker += c.cast + c.result_encode, c_client += c.encode + c.result_decode + c.add;
  }
  const double cells = static_cast<double>(fp.cells.size()) * kOverheadFrames;
  // `repeat` on n fresh renderds: the marks before it, after its frame 0 and at its end. Every cell
  // is charged once, whichever server cast it, so with two the charges come from their sums.
  struct Run {
    Mark start, after0, end;
  };
  auto run = [&](int n) -> Result<Run> {
    auto procs = StartServers(n, "overheads", [](size_t) { return std::string(); },
                              [](size_t) { return std::string("127.0.0.1"); });
    if (!procs.ok()) return procs.status();
    std::vector<std::string> addresses;
    for (const auto& r : procs.value()) addresses.push_back(r->address());
    Run out;
    out.start = mark(procs.value());
    auto m = RunReal(repeat, addresses, opt, [&](size_t f) {
      if (f == 0) out.after0 = mark(procs.value());
    });
    if (!m.ok()) return m.status();
    out.end = mark(procs.value());
    return out;
  };
  // Per cell: the later frames' CPU seconds less the profile's charges for their cells.
  auto per_cell = [&](const Run& r, double* loop, double* worker, double* client) {
    *loop = std::max(0.0, (r.end.loop - r.after0.loop - kOverheadFrames * c_loop) / cells);
    *worker = std::max(0.0, (r.end.worker - r.after0.worker - kOverheadFrames * c_worker) / cells);
    *client = std::max(0.0, (r.end.client - r.after0.client - kOverheadFrames * c_client) / cells);
  };
  auto one = run(1);
  if (!one.ok()) return one.status();
  const Run& r1 = one.value();
  per_cell(r1, &p->cell_loop, &p->cell_worker, &p->cell_client);
  std::printf(
      "per-cell overheads (one renderd, frame 1's view %d times): loop %.3f ms, worker %.3f ms, client %.3f ms a cell "
      "(CPU: loop %.1f, worker %.1f, client %.1f ms a frame; the profile charges %.1f, %.1f, %.1f)\n",
      kOverheadFrames, 1e3 * p->cell_loop, 1e3 * p->cell_worker, 1e3 * p->cell_client,
      1e3 * (r1.end.loop - r1.after0.loop) / kOverheadFrames, 1e3 * (r1.end.worker - r1.after0.worker) / kOverheadFrames,
      1e3 * (r1.end.client - r1.after0.client) / kOverheadFrames, 1e3 * c_loop, 1e3 * c_worker, 1e3 * c_client);
  // Frame 0 against its model (the link does not change what the threads are charged).
  p->block_loop = p->block_client = 0;
  ModelConfig c = ValidationConfig(1, LinkMeasure{1e9, 50e-6}, "loopback", 0, 1, opt);
  const FramePrediction f0 = Predict(*p, c).first_frame;
  const double loop0 = r1.after0.loop - r1.start.loop, worker0 = r1.after0.worker - r1.start.worker;
  const double client0 = r1.after0.client - r1.start.client;
  const double blocks = static_cast<double>(std::max<size_t>(1, f0.blocks_sent));
  p->block_loop = std::max(0.0, (loop0 - f0.loop_charged) / blocks);
  p->block_client = std::max(0.0, (client0 - f0.client_charged) / blocks);
  std::printf(
      "per-block overheads (its first frame, %zu blocks sent): loop %.1f us, client %.1f us a block (CPU: loop %.0f, "
      "worker %.0f, client %.0f ms; the model charges %.0f, %.0f, %.0f)\n",
      f0.blocks_sent, 1e6 * p->block_loop, 1e6 * p->block_client, 1e3 * loop0, 1e3 * worker0, 1e3 * client0,
      1e3 * f0.loop_charged, 1e3 * f0.worker_charged, 1e3 * f0.client_charged);
  // The per-cell overheads again with two renderds on this machine.
  auto two = run(2);
  if (!two.ok()) return two.status();
  const Run& r2 = two.value();
  per_cell(r2, &p->shared_cell_loop, &p->shared_cell_worker, &p->shared_cell_client);
  p->shared_measured = true;
  std::printf(
      "per-cell overheads with two renderds on this machine (the 2-server validations' model): loop %.3f ms, "
      "worker %.3f ms, client %.3f ms a cell (CPU: loops %.1f, workers %.1f, client %.1f ms a frame)\n",
      1e3 * p->shared_cell_loop, 1e3 * p->shared_cell_worker, 1e3 * p->shared_cell_client,
      1e3 * (r2.end.loop - r2.after0.loop) / kOverheadFrames, 1e3 * (r2.end.worker - r2.after0.worker) / kOverheadFrames,
      1e3 * (r2.end.client - r2.after0.client) / kOverheadFrames);
  return Status::Ok();
}

void PrintCheckHeader() {
  std::printf("%-9s %7s %6s %6s %6s  %-6s %9s %9s %9s %7s %8s %8s   %s\n", "link", "servers", "passes", "others",
              "speed", "frame", "real ms", "model ms", "(at 1.0)", "ratio", "real MB", "model MB", "verdict");
}

// The model of a run here: every thread on this machine's CPUs less what the others took, at
// `speed` (one thread's work per second, against the profile's). The kernel here shares the CPUs
// fairly between sessions (sched_autogroup), whatever their nice: against the others' work in
// one other session, ours get at least half of them, however much of the idle time the others
// filled while ours waited (on a slow link they take most of it).
ModelConfig ValidationConfig(int servers, const LinkMeasure& link, const std::string& name, double others, double speed,
                             const Options& opt) {
  ModelConfig c;
  c.servers = servers;
  c.in_flight = opt.in_flight;
  c.link = {name, link.bytes_per_s, link.rtt / 2, false};
  c.one_machine = true;
  c.machine.cores = std::max(HardwareThreads() / 2.0, HardwareThreads() - others);
  c.machine.speed = speed;
  c.client_threads = HardwareThreads();
  return c;
}

// Whether this VM kept its speed through a run: the fixed work (Calibrate) took within 10% as long
// before it as after. This VM runs at two speeds about a quarter apart (the fixed work took
// 29.5-31 or 37-38.5 ms in one stop, nothing between) and goes from one to the other within
// seconds; a pass across such a change has no one speed for its model.
bool Steady(double before, double after) {
  return before > 0 && after > 0 && std::fabs(before - after) <= 0.1 * std::min(before, after);
}

// One validation: `passes` times fresh renderds, the run, and the model of the run. This VM's speed
// drifts by a third within minutes (other tenants of the host; other work here), so the model of a
// phase (frame 0; frames 1..) is given what our threads had: the CPUs less what the others took in
// that phase (CpuSnapshot), and the speed of our threads in the *other* phase of the same run (the
// CPU seconds the model charges its threads for that phase, at the profile's speed, over those our
// processes, this one and the renderds, used in it), so that the time a phase is checked against
// is not what set its speed; the two phases are seconds apart. '(at 1.0)' is the model at the
// profile's speed.
Result<Check> Validate(const std::string& link_name, int servers, int passes, const LinkMeasure& link, const Profile& p,
                       const Scene& scene, const Options& opt, const std::string& client_ns,
                       const std::function<Result<std::vector<std::unique_ptr<Renderd>>>()>& start) {
  Check c;
  c.link = link_name;
  c.servers = servers;
  c.passes = passes;
  bool kept_steady = false;  // whether the figures kept are a steady pass's
  for (int pass = 0; pass < passes; ++pass) {
    const double before = Calibrate(p);
    auto procs = start();
    if (!procs.ok()) return procs.status();
    std::vector<std::string> addresses;
    std::vector<pid_t> ours = {::getpid()};
    for (const auto& r : procs.value()) addresses.push_back(r->address()), ours.push_back(r->pid());
    const bool debug = std::getenv("MODEL_BENCH_DEBUG") != nullptr;
    const CpuSnapshot s0 = CpuSnapshot::Take(ours);
    CpuSnapshot s1;
    std::map<std::string, TaskCpu> t0, t1, t2;
    if (debug) t0 = TaskTable(ours);
    auto m = InNetns<Measured>(client_ns, [&] {
      return RunReal(scene, addresses, opt, [&](size_t f) {
        if (f == 0) s1 = CpuSnapshot::Take(ours);
        if (f == 0 && debug) t1 = TaskTable(ours);
        if (f + 1 == scene.views.size() && debug) t2 = TaskTable(ours);
      });
    });
    if (!m.ok()) return m.status();
    const CpuSnapshot s2 = CpuSnapshot::Take(ours);
    if (debug) {
      std::printf("  [%s %d: frame 0, each thread]\n", link_name.c_str(), servers);
      PrintTaskDiff(t0, t1, 1);
      std::printf("  [%s %d: later frames, each thread]\n", link_name.c_str(), servers);
      PrintTaskDiff(t1, t2, std::max(1, static_cast<int>(scene.views.size()) - 1));
    }
    const Summary& real = m->summary;
    const CpuUse cpu_first = Between(s0, s1), cpu_later = Between(s1, s2);
    // Each phase's CPU seconds at the profile's speed (what the model charges does not depend on
    // the CPUs it has: work over speed), against what our processes used in it.
    const Summary at_one = Predict(p, ValidationConfig(servers, link, link_name, cpu_first.others, 1, opt));
    auto speed_of = [](double charged, const CpuUse& cpu) {
      return cpu.ours >= 0.1 ? std::clamp(charged / cpu.ours, 0.2, 5.0) : 1.0;  // below, 10 ms ticks say too little
    };
    const double speed_later = speed_of(at_one.later_charged, cpu_later);
    // This VM's speed around the run: the fixed work's time then against now.
    const double after = Calibrate(p);
    const double speed_now = std::clamp(p.calibration / (0.5 * (before + after)), 0.2, 5.0);
    if (std::getenv("MODEL_BENCH_DEBUG")) {
      std::printf("  [calibration: profiled %.1f ms, before %.1f, after %.1f]\n", 1e3 * p.calibration, 1e3 * before,
                  1e3 * after);
    }
    if (std::getenv("MODEL_BENCH_DEBUG")) {
      std::printf(
          "  [%s %d: frame 0 ours %.2f s in %.2f s, others %.2f, model %.2f s; later ours %.2f s in %.2f s, "
          "others %.2f, model %.2f s]\n",
          link_name.c_str(), servers, cpu_first.ours, cpu_first.wall, cpu_first.others, at_one.first_charged,
          cpu_later.ours, cpu_later.wall, cpu_later.others, at_one.later_charged);
    }
    // A phase's model gets a speed measured apart from it: the time it is checked against is not
    // what set it.
    auto model = [&](const CpuUse& cpu, double speed, bool first) {
      Check::Figure fig;
      fig.others = cpu.others;
      fig.speed = speed;
      const Summary at_profile_speed = Predict(p, ValidationConfig(servers, link, link_name, cpu.others, 1, opt));
      const Summary calibrated = Predict(p, ValidationConfig(servers, link, link_name, cpu.others, speed, opt));
      fig.real = first ? real.first : real.later;
      fig.real_mb = first ? real.first_mb : real.later_mb;
      fig.model = first ? calibrated.first : calibrated.later;
      fig.model_mb = first ? calibrated.first_mb : calibrated.later_mb;
      fig.model_profile_speed = first ? at_profile_speed.first : at_profile_speed.later;
      return fig;
    };
    // Frames 1.. run at this VM's speed around the run (the fixed work), not at frame 0's CPU
    // seconds against the model's charge, which hold what the profile does not time (a fresh
    // server's first touches of its memory, its connections) and made later frames look a fifth
    // slower. A pass through which this VM changed speed has no speed that holds for both phases:
    // a steady one is kept before it (the stop before this rule put its 15-24% misses of first
    // frames down to such passes). In a steady pass frame 0 runs at the fixed work's speed too;
    // in another at the speed our threads had in frames 1.. (their CPU seconds against the
    // model's charge), which also holds what the model does not charge those frames: used for
    // both, it made every 1-server first frame 14-22% slow in the model where the fixed work's
    // speed gave 4-11% (two full runs).
    const bool steady = Steady(before, after);
    c.steady += steady ? 1 : 0;
    const double speed_first = steady ? speed_now : speed_later;
    const bool better = pass == 0 || (steady && !kept_steady);
    if (better || (steady == kept_steady && real.first < c.first.real)) c.first = model(cpu_first, speed_first, true);
    if (better || (steady == kept_steady && real.later < c.later.real)) c.later = model(cpu_later, speed_now, false);
    kept_steady = kept_steady || steady;
  }
  return c;
}

// ---- 4, 5. The table and where it flattens -------------------------------------------------------

const std::vector<int> kServerCounts = {1, 2, 4, 8, 16, 32, 64};

struct Curve {
  std::string scene, link;
  size_t blocks = 0;          // in the volume
  double cell_blocks = 0;     // the mean share of them a cell of frame 0 needs
  std::vector<Summary> by_n;  // per kServerCounts
};

void PrintTable(const std::vector<Curve>& curves) {
  std::printf("%-24s %-9s %-8s", "volume", "link", "frame");
  for (int n : kServerCounts) {
    char h[16];
    std::snprintf(h, sizeof h, n > 2 ? "%d*" : "%d", n);
    std::printf(" %8s", h);
  }
  std::printf("\n");
  for (const Curve& c : curves) {
    for (int kind = 0; kind < 2; ++kind) {
      std::printf("%-24s %-9s %-8s", c.scene.c_str(), c.link.c_str(), kind == 0 ? "first s" : "later s");
      for (const Summary& s : c.by_n) std::printf(" %8.3f", kind == 0 ? s.first : s.later);
      std::printf("\n%-24s %-9s %-8s", "", "", "speed-up");
      const double base = kind == 0 ? c.by_n[0].first : c.by_n[0].later;
      for (const Summary& s : c.by_n) std::printf(" %8.2f", base / std::max(1e-9, kind == 0 ? s.first : s.later));
      std::printf("\n");
    }
  }
}

// Where doubling the servers first saves less than 15%, and what the frame is made of there: the
// casts (what more servers share), against what they do not share or what grows with them.
void PrintFlattening(const Curve& c) {
  for (int kind = 0; kind < 2; ++kind) {
    auto t = [&](size_t i) { return kind == 0 ? c.by_n[i].first : c.by_n[i].later; };
    size_t at = c.by_n.size();
    for (size_t i = 0; i + 1 < c.by_n.size(); ++i) {
      if (t(i) / std::max(1e-9, t(i + 1)) < 1.15) {
        at = i + 1;
        break;
      }
    }
    std::printf("- %s, %s, %s frames: ", c.scene.c_str(), c.link.c_str(), kind == 0 ? "first" : "later");
    if (at == c.by_n.size()) {
      std::printf("not flat by 64 servers (32 -> 64: %.2fx).\n", t(c.by_n.size() - 2) / t(c.by_n.size() - 1));
      continue;
    }
    const FramePrediction& f = kind == 0 ? c.by_n[at].first_frame : c.by_n[at].later_frame;
    const int n0 = kServerCounts[at - 1], n1 = kServerCounts[at];
    const double total = f.seconds;
    std::printf(
        "flat from %d server%s (%d -> %d: %.2fx). At %d, a %.3f s frame: busiest worker %.3f s (a perfect split "
        "of the casts: %.3f), busiest loop %.3f s (%zu blocks sent), client serial %.3f s, busiest link %.3f s, "
        "costliest cell %.3f s. ",
        n0, n0 == 1 ? "" : "s", n0, n1, t(at - 1) / t(at), n1, total, f.worker_busiest, f.cast_share, f.loop_busiest,
        f.blocks_sent, f.client_serial, f.link_busiest, f.largest_cell);
    struct Part {
      double s;
      std::string why;
    };
    const std::vector<Part> parts = {
        {f.link_busiest,
         "the link: the client's one link carries every server's bytes, and they do not shrink with more "
         "servers (each fetches its own copy of the blocks its cells share with its neighbours')"},
        {f.client_serial,
         "the client's serial work: the block index, the plan (footprints and their blocks for every "
         "cell), pasting under its one mutex and the finish do not shrink with more servers"},
        {f.loop_busiest,
         kind == 0
             ? "admitting blocks: a server decodes, checks (SHA-256) and makes the gradient records of every block "
               "its cells need, on its one loop thread, before it casts them; a cell's frustum crosses the whole "
               "depth (a cell needs " +
                   std::to_string(static_cast<int>(100 * c.cell_blocks + 0.5)) +
                   "% of the volume's blocks on average), so a server's share does not fall as 1/N (the servers "
                   "admitted " +
                   std::to_string(f.blocks_admitted) + " blocks for the volume's " + std::to_string(c.blocks) + ")"
             : "moving blocks: cells change servers every frame (a server that runs out of its own steals the "
               "lightest queued cell of the busiest), and the new one must be sent their blocks, decode, check "
               "and make records of them, and cast them unskipped until its grid is refreshed"},
        {f.largest_cell, "the costliest cell: a cell is never split, so the frame waits for the slowest one"},
        {f.worker_busiest - f.cast_share,
         "imbalance: the busiest server casts more than its share (cells owned by "
         "bands of the image, and unskipped casts after steals)"},
    };
    const Part* why = &parts[0];
    for (const Part& p : parts) {
      if (p.s > why->s) why = &p;
    }
    std::printf("Why: %s (%.0f%% of the frame).\n", why->why.c_str(), 100 * why->s / std::max(total, 1e-9));
  }
}

void PrintProfile(const Profile& p) {
  double cast = 0, prepare = 0, encode = 0, decode = 0, add = 0, rencode = 0;
  uint64_t result_bytes = 0, request_bytes = 0, samples = 0, wire = 0, raw = 0;
  size_t cells = 0;
  for (size_t f = 1; f < p.frames.size(); ++f) {
    for (const CellProfile& c : p.frames[f].cells) {
      cast += c.cast, prepare += c.prepare, encode += c.encode, decode += c.result_decode, add += c.add;
      rencode += c.result_encode, result_bytes += c.result_bytes, request_bytes += c.request_bytes;
      samples += c.samples;
      ++cells;
    }
  }
  const double later = std::max<size_t>(1, p.frames.size() - 1);
  double block_encode = 0, block_admit = 0;
  for (const auto& b : p.blocks) block_encode += b.encode, block_admit += b.admit, wire += b.wire, raw += b.raw;
  double noskip = 0;
  for (const auto& c : p.frames[0].cells) noskip += c.cast * c.noskip;
  double cast0 = 0;
  for (const auto& c : p.frames[0].cells) cast0 += c.cast;
  std::printf("profile of %s (%.1f s to measure), one thread, per later frame (mean of %zu):\n", p.scene.c_str(),
              p.profile_seconds, p.frames.size() - 1);
  std::printf(
      "  %zu cells; casts %.1f ms (%.1f ns a sample), server prepare %.2f ms, result encode %.2f ms; client plan "
      "%.2f ms, encode %.2f ms, decode %.2f ms, paste %.2f ms, finish %.2f ms; %.3f MB out, %.3f MB back\n",
      static_cast<size_t>(cells / later), cast / later * 1e3, cast / std::max<uint64_t>(1, samples) * 1e9,
      prepare / later * 1e3, rencode / later * 1e3,
      [&] {
        double s = 0;
        for (size_t f = 1; f < p.frames.size(); ++f) s += p.frames[f].plan;
        return s / later * 1e3;
      }(),
      encode / later * 1e3, decode / later * 1e3, add / later * 1e3,
      [&] {
        double s = 0;
        for (size_t f = 1; f < p.frames.size(); ++f) s += p.frames[f].finish;
        return s / later * 1e3;
      }(),
      request_bytes / later / 1e6, result_bytes / later / 1e6);
  std::printf(
      "  first frame: block index %.0f ms; %zu blocks, %.1f MB raw, %.1f MB coded; coding %.0f ms (client), "
      "admitting %.0f ms (server: decode + SHA-256 + copy + records; PrepareCell of the whole volume took %.0f ms, "
      "%.1f ms of it a server's first request of the volume whatever it brings); "
      "frame 0 casts %.1f ms, %.1f ms without skipping; a new classification %.1f ms; a grid refresh %.2f ms + "
      "%.3f ms a block\n",
      p.index * 1e3, p.blocks.size(), raw / 1e6, wire / 1e6, block_encode * 1e3, block_admit * 1e3, p.admit_all * 1e3,
      p.slot_setup * 1e3, cast0 * 1e3, noskip * 1e3, p.classify * 1e3, p.grid_copy * 1e3, p.grid_per_block * 1e3);
}

int Main(int argc, char** argv) {
  KeepFrameBuffers();  // the client's heap as shastra render has it
  Options opt;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--quick")
      opt.frames = 4, opt.passes = 1, opt.net = false, opt.freddy = false;
    else if (a == "--passes" && i + 1 < argc)
      opt.passes = std::max(1, std::atoi(argv[++i]));
    else if (a == "--frames" && i + 1 < argc)
      opt.frames = std::max(2, std::atoi(argv[++i]));
    else if (a == "--no-net")
      opt.net = false;
    else if (a == "--no-freddy")
      opt.freddy = false;
    else if (a == "--cells" && i + 1 < argc)
      opt.cell = std::max(8, std::atoi(argv[++i]));
    else if (a == "--in-flight" && i + 1 < argc)
      opt.in_flight = std::max(1, std::atoi(argv[++i]));
    else if (a == "--client-cores" && i + 1 < argc)
      opt.client_cores = std::max(1.0, std::atof(argv[++i]));
    else if (a == "--server-cores" && i + 1 < argc)
      opt.server_cores = std::max(1.0, std::atof(argv[++i]));
    else {
      std::fprintf(stderr,
                   "usage: model_bench [--quick] [--frames N] [--passes N] [--no-net] [--no-freddy] [--cells SIZE] "
                   "[--in-flight N] "
                   "[--client-cores N] [--server-cores N]\n");
      return a == "--help" ? 0 : 2;
    }
  }
  ::signal(SIGPIPE, SIG_IGN);
  ::signal(SIGINT, OnSignal);
  ::signal(SIGTERM, OnSignal);
  ::signal(SIGHUP, OnSignal);
  std::printf(
      "model_bench: phantoms -> 512x512, trilinear, gradient, ct-bone, %d frames turning 3 deg, equal:%d cells, "
      "%d in flight per server, renderd --threads 1, %d cores here\n\n",
      opt.frames, opt.cell, opt.in_flight, HardwareThreads());
  std::fflush(stdout);
  auto fail = [](const std::string& what, const Status& st) {
    std::fprintf(stderr, "model_bench: error: %s: %s\n", what.c_str(), st.message().c_str());
    return 1;
  };

  auto skull = MakeScene("skull 512x512x113", {512, 512, 113}, opt.frames);
  if (!skull.ok()) return fail("phantom", skull.status());
  auto profile = MeasureProfile(skull.value(), opt);
  if (!profile.ok()) return fail("profile", profile.status());
  PrintProfile(profile.value());
  if (Status st = MeasureOverheads(skull.value(), opt, &profile.value()); !st.ok()) return fail("overheads", st);

  // Validation on loopback.
  std::printf(
      "\nvalidation: real renderds (--threads 1) against the model of the same run, every thread on this "
      "machine, less the CPUs' worth that other processes took ('others': /proc/stat less our processes, steal "
      "included; ours get at least half the CPUs, as the kernel shares them between sessions; %.2f during the "
      "profile), at the speed our threads had in the run's other phase ('speed': the CPU seconds the model charges "
      "its threads for frames 1.. (or frame 0) over those our processes used in them, given to the model of frame 0 "
      "(or frames 1..); '(at 1.0)': the model at the profile's speed)\n",
      profile->others);
  auto loop_link = ProbeLink("", "", "127.0.0.1", size_t{64} << 20);
  if (!loop_link.ok()) return fail("loopback probe", loop_link.status());
  std::printf("loopback: %.0f MB/s, round trip %.0f us\n", loop_link->bytes_per_s / 1e6, loop_link->rtt * 1e6);
  PrintCheckHeader();
  for (int n : {1, 2}) {
    auto c = Validate("loopback", n, opt.passes, loop_link.value(), profile.value(), skull.value(), opt, "", [n] {
      return StartServers(
          n, "loopback-" + std::to_string(n), [](size_t) { return std::string(); },
          [](size_t) { return std::string("127.0.0.1"); });
    });
    if (!c.ok()) return fail("loopback run", c.status());
    PrintCheck(c.value());
  }

  // Validation behind shaped links.
  if (opt.net) {
    if (::geteuid() != 0) {
      std::printf("netns: skipped: not root (network namespaces, veth and tc need it); validated on loopback only\n");
    } else {
      auto lab = NetLab::Create(2);
      if (!lab.ok()) {
        std::printf("netns: skipped: %s\n", lab.status().message().c_str());
      } else {
        for (const auto& [rate, probe_bytes] : {std::pair<std::string, size_t>{"1gbit", size_t{32} << 20},
                                                std::pair<std::string, size_t>{"10mbit", size_t{1536} << 10}}) {
          if (Status st = lab.value()->Shape(rate); !st.ok()) {
            std::printf("netns: skipped: %s\n", st.message().c_str());
            break;
          }
          auto link = ProbeLink(lab.value()->client(), lab.value()->server(0), NetLab::ServerIp(0), probe_bytes);
          if (!link.ok()) return fail("probe at " + rate, link.status());
          std::printf("%s (tbf, veth per server): %.3f MB/s, round trip %.0f us\n", rate.c_str(),
                      link->bytes_per_s / 1e6, link->rtt * 1e6);
          for (int n : {1, 2}) {
            NetLab* l = lab.value().get();
            auto c = Validate(rate, n, opt.passes, link.value(), profile.value(), skull.value(), opt, l->client(),
                              [n, l, rate] {
                                return StartServers(
                                    n, rate + "-" + std::to_string(n), [l](size_t k) { return l->server(k); },
                                    [](size_t k) { return NetLab::ServerIp(k); });
                              });
            if (!c.ok()) return fail("run at " + rate, c.status());
            PrintCheck(c.value());
          }
        }
      }
    }
  }
  std::printf("\n");

  // The profiles the table is made of: the skull's, and the paper's 460 MB size.
  std::vector<Profile> profiles;
  profile->store.reset();
  profile->cache.reset();
  profiles.push_back(std::move(profile.value()));
  if (opt.freddy) {
    std::printf("making the 512x512x920 phantom (the paper's 460 MB Freddy size) and profiling it ...\n");
    std::fflush(stdout);
    Options fopt = opt;
    auto freddy = MakeScene("freddy 512x512x920", {512, 512, 920}, opt.frames);
    if (!freddy.ok()) return fail("phantom 512x512x920", freddy.status());
    auto fp = MeasureProfile(freddy.value(), fopt);
    if (!fp.ok()) return fail("profile 512x512x920", fp.status());
    // The per-cell overheads are the skull's: the same messages, the same threads.
    fp->cell_loop = profiles[0].cell_loop, fp->cell_worker = profiles[0].cell_worker;
    fp->cell_client = profiles[0].cell_client;
    fp->shared_cell_loop = profiles[0].shared_cell_loop, fp->shared_cell_worker = profiles[0].shared_cell_worker;
    fp->shared_cell_client = profiles[0].shared_cell_client, fp->shared_measured = profiles[0].shared_measured;
    fp->block_loop = profiles[0].block_loop, fp->block_client = profiles[0].block_client;
    fp->store.reset();
    fp->cache.reset();
    PrintProfile(fp.value());
    profiles.push_back(std::move(fp.value()));
  }

  // The links of the table: one per machine, the client's shared by all servers.
  std::vector<LinkSpec> links = {{"loopback", loop_link->bytes_per_s, loop_link->rtt / 2, true},
                                 {"1gbit", 1e9 / 8 * 1448 / 1514, 50e-6, true},
                                 {"10mbit", 1e7 / 8 * 1448 / 1514, 50e-6, true}};
  std::vector<Curve> curves;
  for (const Profile& p : profiles) {
    for (const LinkSpec& l : links) {
      Curve c;
      c.scene = p.scene;
      c.link = l.name;
      c.blocks = p.blocks.size();
      for (const CellProfile& cell : p.frames[0].cells) c.cell_blocks += static_cast<double>(cell.blocks.size());
      c.cell_blocks /=
          static_cast<double>(std::max<size_t>(1, p.frames[0].cells.size()) * std::max<size_t>(1, c.blocks));
      for (int n : kServerCounts) {
        ModelConfig m;
        m.servers = n;
        m.in_flight = opt.in_flight;
        m.link = l;
        m.client.cores = opt.client_cores;
        m.server.cores = opt.server_cores;
        m.client_threads = static_cast<int>(opt.client_cores);
        c.by_n.push_back(Predict(p, m));
      }
      curves.push_back(std::move(c));
    }
  }
  std::printf(
      "\nframe time by render servers, seconds (* = MODEL only; 1 and 2 are validated above on this machine). Each "
      "server a machine of its own with %.0f cores of this machine's speed (renderd --threads 1: the cast on one, "
      "its loop on another), the client on %.0f; one link per machine, so the client's link carries every "
      "server's traffic: loopback speed (%.0f MB/s), 1 Gbit and 10 Mbit Ethernet (TCP goodput %.1f and %.2f "
      "MB/s, 0.1 ms round trip). 'first': the first frame, fresh servers, the volume sent as blocks; 'later': the "
      "mean of frames 1..%d, turning 3 degrees a frame.\n",
      opt.server_cores, opt.client_cores, loop_link->bytes_per_s / 1e6, links[1].bytes_per_s / 1e6,
      links[2].bytes_per_s / 1e6, opt.frames - 1);
  PrintTable(curves);
  std::printf(
      "(the paper, 1994, 10 Mbit Ethernet, seconds until the image: skull 255 on an Indigo, 195 with 2 IPX "
      "servers, 165 with 4; Freddy 2340, 1640, 1390)\n");
  std::printf("\nwhere the curves flatten (doubling the servers saves less than 15%%), from the model's busy times:\n");
  for (const Curve& c : curves) PrintFlattening(c);
  if (g_failed) {
    std::printf(
        "\nmodel_bench: the model is off by more than %.0f%% on at least one validation run (see MODEL OFF BY above)\n",
        100 * kOffLimit);
    return 1;
  }
  return 0;
}

}  // namespace
}  // namespace shastra

int main(int argc, char** argv) { return shastra::Main(argc, argv); }
