#include "base/parallel.h"
#include "poly/coordinator.h"

#include <sys/eventfd.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <list>
#include <map>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "renderd/cell.h"
#include "xdr/conn.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {

namespace {

// What the client believes a server's block cache holds: a mirror of its LRU with the capacity
// the server reported (only hashes and sizes matter: the value is unused). Wrong beliefs cost one
// round trip (ERROR kMissingData, then the data).
using HeldSet = BlockLru<char>;

}  // namespace

Status ParsePartition(const std::string& spec, DistributedOptions* options) {
  const char* usage = " is not equal:SIZE (pixels, 1..16384) or adaptive:MIN_KB,MAX_KB (0 <= MIN_KB < MAX_KB)";
  char* end = nullptr;
  if (spec.rfind("equal:", 0) == 0) {
    const long size = std::strtol(spec.c_str() + 6, &end, 10);
    if (spec.size() == 6 || *end != '\0' || size < 1 || size > 16384) return InvalidArgument("partition " + Quote(spec, 40) + usage);
    options->partition = DistributedOptions::Partition::kEqual;
    options->cell_size = static_cast<int>(size);
    return Status::Ok();
  }
  if (spec.rfind("adaptive:", 0) == 0) {
    const double lo = std::strtod(spec.c_str() + 9, &end);
    if (end == spec.c_str() + 9 || *end != ',') return InvalidArgument("partition " + Quote(spec, 40) + usage);
    const char* second = end + 1;
    const double hi = std::strtod(second, &end);
    if (end == second || *end != '\0' || !(lo >= 0 && hi > lo && hi < 1e9)) return InvalidArgument("partition " + Quote(spec, 40) + usage);
    options->partition = DistributedOptions::Partition::kAdaptive;
    options->bounds.min_bytes = static_cast<uint64_t>(lo * 1024);
    options->bounds.max_bytes = static_cast<uint64_t>(hi * 1024);
    return Status::Ok();
  }
  return InvalidArgument("partition " + Quote(spec, 40) + usage);
}

std::string PartitionSpec(const DistributedOptions& options) {
  if (options.partition == DistributedOptions::Partition::kEqual) return "equal:" + std::to_string(options.cell_size);
  char buf[64];
  std::snprintf(buf, sizeof buf, "adaptive:%.6g,%.6g", options.bounds.min_bytes / 1024.0, options.bounds.max_bytes / 1024.0);
  return buf;
}

Result<std::vector<std::string>> ParseServerList(const std::string& text) {
  std::vector<std::string> out;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t comma = text.find(',', start);
    std::string s = text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (s.empty() || s.rfind(':') == std::string::npos) {
      return InvalidArgument("--servers " + Quote(text) + ": each server must be HOST:PORT, comma-separated");
    }
    out.push_back(s);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

struct Coordinator::Impl {
  struct Server {
    std::string name;
    std::unique_ptr<xdr::Client> conn;
    uint32_t version = 0;
    const Volume* queried = nullptr;  // the volume whose blocks `held` was last synchronized for
    HeldSet held;
    uint32_t next_id = 1;
  };
  DistributedOptions options;
  std::vector<Server> servers;
  std::shared_ptr<const Volume> volume;
  BlockIndex index;
  int wake_fd = -1;
  // Seconds each cell took last frame (by rectangle): the next frame's scheduling order.
  static uint64_t Key(const Rect& r) {
    return (static_cast<uint64_t>(r.x) << 48) ^ (static_cast<uint64_t>(r.y) << 32) ^ (static_cast<uint64_t>(r.w) << 16) ^
           static_cast<uint64_t>(r.h);
  }
  std::unordered_map<uint64_t, double> last_seconds;

  // Connects, says HELLO and authenticates, recording the negotiated version. *woken: the frame
  // ended first.
  Status Open(Server* sv, bool* woken) {
    auto conn = std::make_unique<xdr::Client>();
    SHASTRA_RETURN_IF_ERROR(conn->Open(sv->name, "client", options.secret, options.timeout_ms, wake_fd, woken));
    sv->conn = std::move(conn);
    sv->version = sv->conn->version();
    sv->queried = nullptr;
    sv->held.Reset(0);
    return Status::Ok();
  }

  // Asks the server which of the volume's blocks it already holds (version 2).
  Status Synchronize(Server* sv, bool* woken) {
    xdr::CacheQuery q;
    q.block_side = index.side;
    q.hashes = index.hashes;
    SHASTRA_RETURN_IF_ERROR(sv->conn->Send(xdr::EncodeCacheQuery(q, sv->next_id++)));
    auto reply = sv->conn->Receive(wake_fd, woken);
    if (!reply.ok()) return reply.status();
    xdr::Decoder d(reply->data(), reply->size());
    xdr::Header h;
    xdr::CacheState state;
    if (!xdr::DecodeHeader(&d, &h)) return d.status();
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) return IoError(xdr::ErrorText(&d));
    if (h.type != static_cast<uint32_t>(xdr::MsgType::kCacheState) || !xdr::DecodeCacheState(&d, &state) ||
        state.held.size() != q.hashes.size()) {
      return Corrupt("bad CACHE_STATE reply: " + d.status().message());
    }
    sv->held.Reset(state.capacity);
    for (size_t i = 0; i < state.held.size(); ++i) {
      if (state.held[i]) sv->held.Insert(index.hashes[i], 0, BlockBytes(i));
    }
    sv->queried = volume.get();
    return Status::Ok();
  }

  uint64_t BlockBytes(size_t i) const {
    const int64_t dims[3] = {volume->dims[0], volume->dims[1], volume->dims[2]};
    const auto [bx, by, bz] = index.coords(i);
    const auto e = xdr::BlockExtent(dims, index.side, static_cast<uint32_t>(bx), static_cast<uint32_t>(by),
                                    static_cast<uint32_t>(bz));
    return static_cast<uint64_t>(e[0] * e[1] * e[2]) * ScalarSize(volume->type);
  }
};

Coordinator::Coordinator(DistributedOptions options) : impl_(std::make_unique<Impl>()) {
  impl_->options = std::move(options);
  for (const auto& name : impl_->options.servers) {
    impl_->servers.emplace_back();
    impl_->servers.back().name = name;
  }
  impl_->wake_fd = ::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
}

Coordinator::~Coordinator() {
  if (impl_->wake_fd >= 0) ::close(impl_->wake_fd);
}

Result<RenderedImage> Coordinator::Render(std::shared_ptr<const Volume> volume_ptr, const RenderSettings& settings,
                                          DistributedStats* stats, const Progress& progress) {
  Impl& im = *impl_;
  const DistributedOptions& options = im.options;
  const Volume& volume = *volume_ptr;
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(settings));
  if (options.servers.empty()) return InvalidArgument("--servers: no render server given");
  if (im.wake_fd < 0) return IoError(std::string("eventfd: ") + std::strerror(errno));
  *stats = DistributedStats();
  if (im.volume != volume_ptr) {
    im.volume = volume_ptr;
    if (options.cache) {
      im.index = BuildBlockIndex(volume, kBlockSide, HardwareThreads());
    }
  }
  uint64_t drain;
  while (::read(im.wake_fd, &drain, sizeof drain) > 0) {
  }
  const ViewGeometry geo(volume.dims, volume.spacing, settings.camera, settings.width, settings.height);
  const int stencil = StencilRadius(settings);
  std::vector<Rect> cells;
  std::vector<CellFootprint> all;  // each cell's footprint
  if (options.partition == DistributedOptions::Partition::kEqual) {
    cells = PartitionEqual(settings.width, settings.height, options.cell_size);
    all.resize(cells.size());
    ParallelFor(std::min(HardwareThreads(), 8), static_cast<int64_t>(cells.size()), [&](int64_t i) {
      all[static_cast<size_t>(i)] = ComputeFootprint(geo, volume.dims, cells[static_cast<size_t>(i)], stencil);
    });
  } else {
    cells = PartitionAdaptive(geo, volume.dims, volume.type, settings.width, settings.height, stencil, options.bounds,
                              &all);
  }
  // Cells whose frustum misses the volume need no server: their pixels are "nothing hit".
  // Heaviest first (longest-processing-time order), so that no server is left with a big cell
  // while the others idle at the end of the frame: the cost is what the cell took last frame,
  // else its footprint's voxels.
  std::vector<size_t> order;
  for (size_t i = 0; i < cells.size(); ++i) {
    if (all[i].voxels() > 0) order.push_back(i);
  }
  auto cost = [&](size_t i) {
    auto it = im.last_seconds.find(Impl::Key(cells[i]));
    return it != im.last_seconds.end() ? it->second : 1e-9 * static_cast<double>(all[i].voxels());
  };
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return cost(a) > cost(b); });
  std::vector<Rect> work;
  std::vector<CellFootprint> footprints;
  for (size_t i : order) {
    work.push_back(cells[i]);
    footprints.push_back(std::move(all[i]));
  }
  const size_t nservers = im.servers.size();
  stats->cells = work.size();
  stats->cell_rects = work;
  stats->cell_server.assign(work.size(), -1);

  // Shared state, guarded by mu.
  std::mutex mu;
  std::condition_variable cv;
  std::deque<size_t> queue;
  for (size_t i = 0; i < work.size(); ++i) queue.push_back(i);
  std::vector<std::vector<char>> refused(work.size(), std::vector<char>(nservers, 0));
  std::vector<std::vector<std::string>> cell_why(work.size());
  std::vector<char> alive(nservers, 1), done(work.size(), 0);
  size_t done_count = 0, live = nservers;
  std::string abort_reason;
  bool woke = false;
  ImageAssembler assembler(settings, geo, work);
  std::vector<double> seconds(work.size(), 0);

  const auto cell_name = [&](size_t c) { return "cell " + RectText(work[c]); };
  // Under mu: has the frame ended (all in, no server left, or a cell no live server will take)?
  const auto check_end = [&] {
    if (abort_reason.empty()) {
      for (size_t c : queue) {
        bool someone = false;
        for (size_t s = 0; s < nservers; ++s) someone = someone || (alive[s] && !refused[c][s]);
        if (someone || live == 0) continue;
        std::string why;
        for (const auto& w : cell_why[c]) why += (why.empty() ? "" : "; ") + w;
        abort_reason = cell_name(c) + " was refused by every render server (" + why + ")";
        break;
      }
    }
    const bool over = done_count == work.size() || live == 0 || !abort_reason.empty();
    if (over && !woke) {
      woke = true;
      const uint64_t one = 1;
      if (::write(im.wake_fd, &one, sizeof one) < 0) {
      }
    }
    cv.notify_all();
  };
  // Under mu: the next queued cell this server has not refused.
  const auto take = [&](size_t s, size_t* cell) {
    for (auto it = queue.begin(); it != queue.end(); ++it) {
      if (refused[*it][s]) continue;
      *cell = *it;
      queue.erase(it);
      return true;
    }
    return false;
  };

  auto serve = [&](size_t si) {
    Impl::Server& sv = im.servers[si];
    struct Sent {
      uint32_t id;
      size_t cell;
      bool all_data;
    };
    std::deque<Sent> outstanding;
    const auto drop = [&] {
      sv.conn.reset();
      sv.queried = nullptr;
    };
    auto fail = [&](const std::string& why) {
      drop();
      std::lock_guard<std::mutex> lock(mu);
      for (const auto& o : outstanding) {
        if (!done[o.cell]) queue.push_front(o.cell), ++stats->requeued;
      }
      stats->server_failures.push_back(sv.name + ": " + why);
      alive[si] = 0;
      --live;
      check_end();
    };
    // Leaves this frame without blame (it ended without needing this server).
    auto leave = [&] {
      if (!outstanding.empty()) drop();  // their answers would arrive in the next frame
      std::lock_guard<std::mutex> lock(mu);
      alive[si] = 0;
      --live;
      check_end();
    };
    bool woken = false;
    if (!sv.conn) {
      if (Status st = im.Open(&sv, &woken); !st.ok()) {
        // A server that has not even said HELLO when the others are done is noted, not waited for.
        return fail(woken ? "no answer to HELLO before the frame was done" : st.message());
      }
    }
    const bool blocks = options.cache && sv.version >= 2;
    if (blocks && sv.queried != &volume) {
      if (Status st = im.Synchronize(&sv, &woken); !st.ok()) {
        drop();
        return woken ? leave() : fail(st.message());
      }
    }
    const size_t vs = ScalarSize(volume.type);
    auto send_cell = [&](size_t cell, bool all_data) -> Status {
      xdr::CellRequest req;
      size_t nsent = 0, nref = 0;
      if (blocks) {
        const std::vector<size_t> need = FootprintBlocks(footprints[cell], im.index);
        std::vector<bool> send(need.size());
        for (size_t k = 0; k < need.size(); ++k) {
          send[k] = all_data || !sv.held.Find(im.index.hashes[need[k]]);
          if (send[k]) sv.held.Insert(im.index.hashes[need[k]], 0, im.BlockBytes(need[k]));
          (send[k] ? nsent : nref) += 1;
        }
        req = MakeBlockCellRequest(volume, settings, work[cell], footprints[cell], im.index, need, send, options.codec);
      } else {
        req = MakeCellRequest(volume, settings, work[cell], footprints[cell], options.codec);
      }
      uint64_t raw = req.raw_size;
      for (const auto& b : req.blocks) raw += b.raw_size;
      const uint32_t id = sv.next_id++;
      const auto body = xdr::EncodeCellRequest(req, id, sv.version);
      outstanding.push_back({id, cell, all_data || !blocks});
      {
        std::lock_guard<std::mutex> lock(mu);
        stats->bytes_sent += body.size() + 4;
        stats->raw_bytes += raw;
        stats->blocks_sent += nsent;
        stats->blocks_referenced += nref;
        if (!all_data) stats->footprint_bytes += footprints[cell].voxels() * vs;
      }
      return sv.conn->Send(body);
    };
    while (true) {
      // Top up to `in_flight` outstanding cells.
      while (static_cast<int>(outstanding.size()) < std::max(1, options.in_flight)) {
        size_t cell;
        {
          std::lock_guard<std::mutex> lock(mu);
          if (!abort_reason.empty() || !take(si, &cell)) break;
        }
        if (Status s = send_cell(cell, false); !s.ok()) return fail(s.message());
      }
      if (outstanding.empty()) {
        // Nothing to send now: wait until the queue has a cell for us (a failed server's or a
        // refused one), or the frame is over.
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] {
          if (done_count == work.size() || live == 0 || !abort_reason.empty()) return true;
          for (size_t c : queue) {
            if (!refused[c][si]) return true;
          }
          return false;
        });
        if (done_count == work.size() || !abort_reason.empty()) {
          lock.unlock();
          return leave();
        }
        continue;
      }
      auto reply = sv.conn->Receive(im.wake_fd, &woken);
      if (woken) return leave();
      if (!reply.ok()) return fail(reply.status().message());
      xdr::Decoder d(reply->data(), reply->size());
      xdr::Header h;
      if (!xdr::DecodeHeader(&d, &h)) return fail(d.status().message());
      // Results come back in the order the server finished them, not the order they were sent.
      auto it = std::find_if(outstanding.begin(), outstanding.end(), [&](const Sent& o) { return o.id == h.request_id; });
      if (it == outstanding.end()) return fail("answer to unknown request " + std::to_string(h.request_id));
      const Sent sent = *it;
      outstanding.erase(it);
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
        xdr::Error e;
        if (!xdr::DecodeError(&d, &e)) return fail("malformed ERROR message");
        if (e.code == static_cast<uint32_t>(xdr::WireError::kMissingData) && !sent.all_data) {
          // The server evicted (or never had) blocks we named: send this cell again with all its data.
          for (size_t b : FootprintBlocks(footprints[sent.cell], im.index)) sv.held.Erase(im.index.hashes[b]);
          {
            std::lock_guard<std::mutex> lock(mu);
            ++stats->resent;
          }
          if (Status s = send_cell(sent.cell, true); !s.ok()) return fail(s.message());
          continue;
        }
        // This cell failed on this server only: another server gets it; this one goes on.
        std::lock_guard<std::mutex> lock(mu);
        const std::string why = sv.name + ": " + cell_name(sent.cell) + ": ERROR " + std::to_string(e.code) + ": " + e.text;
        stats->cell_errors.push_back(why);
        cell_why[sent.cell].push_back(why);
        refused[sent.cell][si] = 1;
        if (!done[sent.cell]) queue.push_back(sent.cell), ++stats->requeued;
        check_end();
        continue;
      }
      xdr::CellResult res;
      if (h.type != static_cast<uint32_t>(xdr::MsgType::kCellResult) || !xdr::DecodeCellResult(&d, &res, sv.version)) {
        return fail("malformed CELL_RESULT: " + d.status().message());
      }
      const Rect& want = work[sent.cell];
      if (res.x != want.x || res.y != want.y || res.w != want.w || res.h != want.h) return fail("result for the wrong cell");
      std::lock_guard<std::mutex> lock(mu);
      stats->bytes_received += reply->size() + 4;
      if (!done[sent.cell]) {
        done[sent.cell] = 1;
        ++done_count;
        assembler.Add(res);
        seconds[sent.cell] = res.seconds;
        stats->cell_server[sent.cell] = static_cast<int>(si);
      }
      check_end();
    }
  };

  std::vector<std::thread> threads;
  size_t finished = 0;  // server threads done with this frame (guarded by mu)
  for (size_t i = 0; i < nservers; ++i) {
    threads.emplace_back([&, i] {
      serve(i);
      std::lock_guard<std::mutex> lock(mu);
      ++finished;
      cv.notify_all();
    });
  }
  // This thread reports progress as cells arrive (check_end wakes it for each) until every
  // server thread is done; progress callbacks therefore run on the caller's thread.
  {
    const auto& report = progress ? progress : options.progress;
    std::unique_lock<std::mutex> lock(mu);
    size_t reported = 0;
    while (true) {
      if (report && done_count != reported) {
        reported = done_count;
        const uint64_t sent = stats->bytes_sent;
        lock.unlock();
        report(reported, work.size(), sent);
        lock.lock();
        continue;
      }
      if (finished == nservers) break;
      cv.wait(lock);
    }
  }
  for (auto& t : threads) t.join();
  im.last_seconds.clear();
  for (size_t i = 0; i < work.size(); ++i) {
    if (done[i]) im.last_seconds[Impl::Key(work[i])] = seconds[i];
  }
  if (!abort_reason.empty()) return IoError("distributed render failed: " + abort_reason);
  if (done_count != work.size()) {
    std::string why;
    for (const auto& f : stats->server_failures) why += (why.empty() ? "" : "; ") + f;
    return IoError("distributed render failed: " + std::to_string(work.size() - done_count) + " of " +
                   std::to_string(work.size()) + " cells unrendered, no render server left (" + why + ")");
  }
  return assembler.Finish();
}

void DrawCellOverlay(xs::Canvas* canvas, const std::vector<Rect>& cells, const std::vector<int>& servers, int scale) {
  static const uint8_t kTints[][3] = {{230, 60, 60}, {60, 200, 60}, {70, 110, 240}, {230, 200, 40},
                                      {200, 80, 220}, {40, 210, 210}, {240, 140, 40}, {150, 150, 150}};
  for (size_t i = 0; i < cells.size(); ++i) {
    const uint8_t* tint = kTints[static_cast<size_t>(std::max(0, i < servers.size() ? servers[i] : 0)) % 8];
    const Rect& r = cells[i];
    xs::TintRect(canvas, r.x * scale, r.y * scale, r.w * scale, r.h * scale, tint, 0.3f);
    xs::DrawRectOutline(canvas, r.x * scale, r.y * scale, r.w * scale, r.h * scale, tint);
  }
}

Result<RenderedImage> RenderDistributed(const Volume& volume, const RenderSettings& settings,
                                        const DistributedOptions& options, DistributedStats* stats) {
  Coordinator coordinator(options);
  // Not owned: the volume outlives this one frame.
  return coordinator.Render(std::shared_ptr<const Volume>(&volume, [](const Volume*) {}), settings, stats);
}

}  // namespace shastra
