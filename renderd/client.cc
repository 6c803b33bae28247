// renderd/client.cc — the Coordinator: one frame over a set of render servers (renderd/client.h).
#include "renderd/client.h"

#include <sys/eventfd.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstring>
#include <deque>
#include <latch>
#include <mutex>
#include <new>
#include <thread>
#include <unordered_map>

#include "base/parallel.h"
#include "renderd/assemble.h"
#include "renderd/cell_scheduler.h"
#include "renderd/index_cache.h"
#include "renderd/protocol.h"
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
    if (s.empty()) return InvalidArgument("--servers " + Quote(text) + ": each server must be HOST:PORT, comma-separated");
    if (auto split = xdr::SplitHostPort(s, "--servers entry"); !split.ok()) {
      return InvalidArgument(split.status().message() + "; --servers takes HOST:PORT,HOST:PORT,...");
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
    bool no_source = false;           // it said it cannot read the volume's file: send the data
    std::string source_note;          // why, when it said so while synchronizing (reported once)
    bool mapped = false;              // it answered SOURCE_QUERY: it holds the whole volume from the file
    bool old = false;                 // it does not know SOURCE_QUERY (an older renderd)
    uint32_t next_id = 1;
    // Per block of `index`: a cell it cast read it (what it has prepared for: records by brick,
    // file pages), for steals. Touched by its own thread during a frame.
    std::vector<uint8_t> rendered;
  };
  DistributedOptions options;
  std::vector<Server> servers;
  std::shared_ptr<const Volume> volume;      // its geometry (the data is empty for a mapped file)
  std::shared_ptr<const MappedVolume> mapped;  // data by reference: the file, else null
  VoxelView voxels;                          // where the voxels lie
  xdr::WireSource source;                    // with `mapped`: what requests name
  BlockIndex index;
  xdr::BlockHash index_digest{};             // with `mapped`: BlockListDigest(index.hashes), for mode 3
  bool index_cached = false;                 // the mapped file's hashes came from the cache
  double index_seconds = 0;                  // what making (or loading) them took, not yet reported
  int wake_fd = -1;
  // Seconds each cell took last frame (by rectangle): the next frame's scheduling order.
  static uint64_t Key(const Rect& r) {
    return (static_cast<uint64_t>(r.x) << 48) ^ (static_cast<uint64_t>(r.y) << 32) ^ (static_cast<uint64_t>(r.w) << 16) ^
           static_cast<uint64_t>(r.h);
  }
  std::unordered_map<uint64_t, double> last_seconds;
  double last_gap = 0;  // the last frame's longest time between two results from one server
  std::unordered_map<uint64_t, int> last_server;  // which server rendered each cell last frame
  std::unordered_map<uint64_t, int> last_wanted;  // each cell's band in last frame's split (BandOwners)
  // What the last frame's cells cost, per tile of kCostTile^2 pixels (seconds, each cell's spread
  // evenly over its pixels), for an image of cost_w x cost_h: where the next frame's bands lie.
  static constexpr int kCostTile = 16;
  std::vector<double> cost_tiles;
  int cost_w = 0, cost_h = 0;
  void NoteCosts(const std::vector<Rect>& work, const std::vector<double>& seconds, const std::vector<char>& done,
                 int width, int height);
  double CostOf(const Rect& r) const;
  // Calls visit(tile index, pixels of r in it) for the cost tiles r meets.
  template <typename Visit>
  void ForCostTiles(const Rect& r, Visit&& visit) const {
    const int tw = (cost_w + kCostTile - 1) / kCostTile, th = (cost_h + kCostTile - 1) / kCostTile;
    for (int ty = std::max(0, r.y / kCostTile); ty <= (r.y + r.h - 1) / kCostTile && ty < th; ++ty)
      for (int tx = std::max(0, r.x / kCostTile); tx <= (r.x + r.w - 1) / kCostTile && tx < tw; ++tx) {
        const int x0 = std::max(r.x, tx * kCostTile), x1 = std::min(r.x + r.w, (tx + 1) * kCostTile);
        const int y0 = std::max(r.y, ty * kCostTile), y1 = std::min(r.y + r.h, (ty + 1) * kCostTile);
        if (x1 > x0 && y1 > y0) visit(static_cast<size_t>(ty) * static_cast<size_t>(tw) + static_cast<size_t>(tx), (x1 - x0) * (y1 - y0));
      }
  }
  // Per cell and server, the part of the cell's blocks that cells the server cast have read.
  std::vector<std::vector<float>> Affinity(const std::vector<std::vector<size_t>>& blocks) const;
  // Each cell's owner for the scheduler (cache affinity; see Owners in client.cc); *wanted: each
  // cell's band in this frame's split (for the next frame's, BandOwners' wanted_before).
  std::vector<int> Owners(const std::vector<Rect>& work, const std::vector<CellFootprint>& footprints,
                          const std::vector<std::vector<size_t>>& blocks, int width, int height,
                          std::vector<int>* wanted) const;

  // Connects, says HELLO and authenticates, recording the negotiated version. *woken: the frame
  // ended first.
  Status Open(Server* sv, bool* woken) {
    auto conn = std::make_unique<xdr::Client>();
    SHASTRA_RETURN_IF_ERROR(conn->Open(sv->name, "client", options.secret, options.timeout_ms, wake_fd, woken));
    sv->conn = std::move(conn);
    sv->version = sv->conn->version();
    sv->queried = nullptr;
    sv->held.Reset(0);
    sv->no_source = false;
    return Status::Ok();
  }

  // Asks the server which of the volume's blocks it already holds (version 2). For a mapped file
  // the question names the file (SOURCE_QUERY): a server that sees it takes the whole volume from
  // it at once; one that cannot says why (ERROR 13), is sent the data from then on and asked
  // again plainly.
  Status Synchronize(Server* sv, bool* woken) {
    std::vector<uint8_t> reply_body;
    const auto ask = [&](const std::vector<uint8_t>& body, xdr::Header* h) -> Status {
      SHASTRA_RETURN_IF_ERROR(sv->conn->Send(body));
      auto reply = sv->conn->Receive(wake_fd, woken);
      if (!reply.ok()) return reply.status();
      reply_body = std::move(reply.value());
      xdr::Decoder d(reply_body.data(), reply_body.size());
      if (!xdr::DecodeHeader(&d, h)) return d.status();
      return Status::Ok();
    };
    // The last reply's body after its header (which `ask` has decoded).
    const auto payload = [&] {
      xdr::Decoder d(reply_body.data(), reply_body.size());
      xdr::Header skip;
      xdr::DecodeHeader(&d, &skip);
      return d;
    };
    xdr::Header h;
    bool answered = false;
    sv->no_source = false;  // asked again for each volume
    if (mapped && sv->old) sv->no_source = true;
    if (mapped && !sv->old) {
      xdr::SourceQuery q;
      q.block_side = index.side;
      q.scalar_type = static_cast<uint32_t>(volume->type);
      for (int a = 0; a < 3; ++a) q.dims[a] = volume->dims[a], q.spacing[a] = volume->spacing[a];
      q.source = source;
      q.hashes = index.hashes;
      SHASTRA_RETURN_IF_ERROR(ask(xdr::EncodeSourceQuery(q, sv->next_id++), &h));
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
        xdr::Decoder d = payload();
        xdr::Error e;
        if (!xdr::DecodeError(&d, &e)) return Corrupt("malformed ERROR reply");
        if (e.code == static_cast<uint32_t>(xdr::WireError::kNoSource)) {
          sv->no_source = true;
          sv->source_note = sv->name + ": " + e.text;
        } else if (e.code == static_cast<uint32_t>(xdr::WireError::kUnknownType)) {
          // An older renderd: it knows neither this nor mode 2, and closed the connection.
          sv->old = true;
          SHASTRA_RETURN_IF_ERROR(Open(sv, woken));
          sv->no_source = true;
        } else {
          return IoError(e.text);
        }
      } else {
        answered = true;
      }
    }
    if (!answered) {
      xdr::CacheQuery q;
      q.block_side = index.side;
      q.hashes = index.hashes;
      SHASTRA_RETURN_IF_ERROR(ask(xdr::EncodeCacheQuery(q, sv->next_id++), &h));
    }
    xdr::Decoder d = payload();
    xdr::CacheState state;
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) return IoError(xdr::ErrorText(&d));
    if (h.type != static_cast<uint32_t>(xdr::MsgType::kCacheState) || !xdr::DecodeCacheState(&d, &state) ||
        state.held.size() != index.hashes.size()) {
      return Corrupt("bad CACHE_STATE reply: " + d.status().message());
    }
    sv->held.Reset(state.capacity);
    for (size_t i = 0; i < state.held.size(); ++i) {
      if (state.held[i]) sv->held.Insert(index.hashes[i], 0, BlockBytes(i));
    }
    // It took the whole volume from the file when it says it holds every block.
    sv->mapped = answered && std::all_of(state.held.begin(), state.held.end(), [](uint8_t h) { return h != 0; });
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

  // One frame, as the server threads share it.
  struct Frame {
    const RenderSettings& settings;
    const Volume& volume;  // the geometry; the voxels are Impl::voxels
    const std::vector<Rect>& work;
    const std::vector<CellFootprint>& footprints;
    const std::vector<std::vector<size_t>>& blocks;  // each cell's cache blocks (cache mode; else empty)
    CellScheduler& sched;
    std::vector<ImageAssembler>& assemblers;  // one per view: built while the first cells go (assembled)
    std::latch& assembled;                    // counted down once `assemblers` are built
    size_t nviews;                            // assemblers.size() once built
    const ViewCuts* views;                     // several views at once (protocol 3), else null
    SharedSamples* shared;                     // what the servers' passes shared (views)
    DistributedStats* stats;
    std::mutex& mu;                // the byte counters of *stats, the assembler and `seconds`
    std::vector<double>& seconds;  // what each cell took on its server
    std::chrono::steady_clock::time_point sent_from;  // the plan's end: the first cell is sent
    // Under mu: when each server's last result came (seconds from sent_from; negative: none yet),
    // and the longest time between two results from one server (StealPatience).
    std::vector<double> result_at = {};
    double longest_gap = 0;
  };

  // The thread of server si for one frame: connects (and synchronizes its cache picture) if
  // needed, keeps `in_flight` cells outstanding, and hands results, refusals and its own failure
  // to the scheduler.
  void Serve(Frame& f, size_t si);
  // Whether a cell sent to `sv` names the mapped file for the blocks the server lacks (mode 2).
  bool ByFile(const Server& sv, bool blocks, bool all_data) const {
    return blocks && mapped && !sv.no_source && !all_data;
  }
  // Sends one cell: the blocks its footprint needs, with the data of those the server lacks (or
  // of all of them: all_data), or its footprint voxels inline (protocol version 1, no cache).
  Status SendCell(Frame& f, Server& sv, bool blocks, size_t cell, bool all_data);
  // The volume (in memory, or mapped from its file) the next frames render.
  void UseVolume(std::shared_ptr<const Volume> volume);
  Status UseMapped(std::shared_ptr<const MappedVolume> mapped);
  // Render (views null) and RenderViews: an image per view.
  Result<std::vector<RenderedImage>> RenderFrame(const RenderSettings& settings, const ViewCuts* views,
                                                 DistributedStats* stats, SharedSamples* shared, const Progress& progress);
  // The frame's cells that need a server (their frustum meets the volume), heaviest first, their
  // footprints and (cache mode) their cache blocks.
  void Plan(const Volume& volume, const RenderSettings& settings, const ViewGeometry& geo, std::vector<Rect>* work,
            std::vector<CellFootprint>* footprints, std::vector<std::vector<size_t>>* blocks) const;
  // A cell sent and not yet answered.
  struct Sent {
    uint32_t id;
    size_t cell;
    bool all_data;
    bool by_file;  // a mode 2 request: the server was to read the blocks it lacks from the file
  };
  // SendCell, noting the cell as outstanding first (so a failed send puts it back in the queue).
  Status Send(Frame& f, Server& sv, bool blocks, size_t cell, bool all_data, std::deque<Sent>* outstanding);
  // One reply from server si: a result is pasted, a refusal re-queued, a missing-data answer sent
  // again with all its data. An error (its message) means the server is to be dropped.
  Status Answer(Frame& f, size_t si, bool blocks, const std::vector<uint8_t>& reply, std::deque<Sent>* outstanding);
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

Status Coordinator::Impl::SendCell(Frame& f, Server& sv, bool blocks, size_t cell, bool all_data) {
  xdr::CellRequest req;
  size_t nsent = 0, nref = 0, nfile = 0;
  if (blocks) {
    const std::vector<size_t>& need = f.blocks[cell];
    // By reference, the blocks the server lacks are named for it to read from the file.
    const bool by_file = ByFile(sv, blocks, all_data);
    if (by_file && sv.mapped && sv.version >= 4) {
      // It took the whole file and holds every block: they are named by place (mode 3), not
      // one by one by hash (24 KB a cell of a big volume, and a lookup each on both sides).
      req = MakePlacedCellRequest(voxels, source, index_digest, f.settings, f.work[cell], f.footprints[cell], index,
                                  need, options.codec);
      nref = need.size();
    } else {
      std::vector<bool> send(need.size());
      for (size_t k = 0; k < need.size(); ++k) {
        send[k] = all_data || !sv.held.Find(index.hashes[need[k]]);
        if (send[k]) sv.held.Insert(index.hashes[need[k]], 0, BlockBytes(need[k]));
        (send[k] ? (by_file ? nfile : nsent) : nref) += 1;
      }
      if (by_file) {
        std::vector<bool> held(need.size());
        for (size_t k = 0; k < need.size(); ++k) held[k] = !send[k];
        req = MakeSourceCellRequest(voxels, source, f.settings, f.work[cell], f.footprints[cell], index, need, held,
                                    options.codec);
      } else {
        req = MakeBlockCellRequest(voxels, f.settings, f.work[cell], f.footprints[cell], index, need, send,
                                   options.codec);
      }
    }
  } else {
    req = MakeCellRequest(voxels, f.settings, f.work[cell], f.footprints[cell], options.codec);
  }
  if (f.views) ViewsToWire(*f.views, &req);
  uint64_t raw = req.raw_size;
  for (const auto& b : req.blocks) raw += b.raw_size;
  const uint32_t id = sv.next_id++;
  const auto body = xdr::EncodeCellRequest(req, id, sv.version);
  {
    std::lock_guard<std::mutex> lock(f.mu);
    f.stats->bytes_sent += body.size() + 4;
    f.stats->raw_bytes += raw;
    f.stats->blocks_sent += nsent;
    f.stats->blocks_referenced += nref;
    f.stats->blocks_by_file += nfile;
    if (req.mode == 3) f.stats->blocks_by_place += nref;
    if (!all_data) f.stats->footprint_bytes += f.footprints[cell].voxels() * ScalarSize(f.volume.type);
  }
  return sv.conn->Send(body);
}

Status Coordinator::Impl::Send(Frame& f, Server& sv, bool blocks, size_t cell, bool all_data,
                               std::deque<Sent>* outstanding) {
  outstanding->push_back({sv.next_id, cell, all_data || !blocks, ByFile(sv, blocks, all_data)});
  return SendCell(f, sv, blocks, cell, all_data);
}

Status Coordinator::Impl::Answer(Frame& f, size_t si, bool blocks, const std::vector<uint8_t>& reply,
                                 std::deque<Sent>* outstanding) {
  Server& sv = servers[si];
  xdr::Decoder d(reply.data(), reply.size());
  xdr::Header h;
  if (!xdr::DecodeHeader(&d, &h)) return d.status();
  // Results come back in the order the server finished them, not the order they were sent.
  auto it = std::find_if(outstanding->begin(), outstanding->end(), [&](const Sent& o) { return o.id == h.request_id; });
  if (it == outstanding->end()) return IoError("answer to unknown request " + std::to_string(h.request_id));
  const Sent sent = *it;
  outstanding->erase(it);
  // A bad answer fails this server with the cell still counted as its own, so that the cell goes
  // back in the queue with the others it had outstanding (and the frame does not wait for it).
  const auto bad = [&](const std::string& why) {
    outstanding->push_back(sent);
    return Corrupt(why);
  };
  if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
    xdr::Error e;
    if (!xdr::DecodeError(&d, &e)) return bad("malformed ERROR message");
    if (e.code == static_cast<uint32_t>(xdr::WireError::kMissingData) && !sent.all_data) {
      // The server evicted (or never had) blocks we named: send this cell again with all its data.
      for (size_t b : f.blocks[sent.cell]) sv.held.Erase(index.hashes[b]);
      if (sent.by_file && sv.mapped) {
        // It no longer holds the file's volume (mode 3 named it): blocks by hash from now on, and
        // the next frame asks it again.
        sv.mapped = false;
        sv.queried = nullptr;
      }
      {
        std::lock_guard<std::mutex> lock(f.mu);
        ++f.stats->resent;
      }
      return Send(f, sv, blocks, sent.cell, true, outstanding);
    }
    if (e.code == static_cast<uint32_t>(xdr::WireError::kNoSource) && sent.by_file) {
      // It cannot read the file (or has another one there): from now on it is sent the data (the
      // cells already sent by file get the same answer and are sent again too).
      for (size_t b : f.blocks[sent.cell]) sv.held.Erase(index.hashes[b]);
      {
        std::lock_guard<std::mutex> lock(f.mu);
        if (!sv.no_source) f.stats->source_refused.push_back(sv.name + ": " + e.text);
        ++f.stats->resent;
      }
      sv.no_source = true;
      sv.mapped = false;
      return Send(f, sv, blocks, sent.cell, true, outstanding);
    }
    // This cell failed on this server only: another server gets it; this one goes on.
    f.sched.Refuse(sent.cell, si,
                   sv.name + ": " + "cell " + RectText(f.work[sent.cell]) + ": ERROR " + std::to_string(e.code) +
                       ": " + e.text);
    return Status::Ok();
  }
  xdr::CellResult res;
  if (h.type != static_cast<uint32_t>(xdr::MsgType::kCellResult) || !xdr::DecodeCellResult(&d, &res, sv.version)) {
    return bad("malformed CELL_RESULT: " + d.status().message());
  }
  const Rect& want = f.work[sent.cell];
  if (res.x != want.x || res.y != want.y || res.w != want.w || res.h != want.h) return bad("result for the wrong cell");
  if (res.more.size() + 1 != f.nviews) {
    return bad("result with " + std::to_string(res.more.size() + 1) + " views for a request of " +
               std::to_string(f.nviews));
  }
  size_t first_read = 0;
  if (sent.cell < f.blocks.size()) {  // (cache mode: blocks per cell)
    if (sv.rendered.size() != index.hashes.size()) sv.rendered.assign(index.hashes.size(), 0);
    for (size_t b : f.blocks[sent.cell]) {
      if (b < sv.rendered.size()) first_read += !sv.rendered[b], sv.rendered[b] = 1;
    }
  }
  f.assembled.wait();
  if (f.assemblers.size() != f.nviews) return IoError("no image to paste results into (out of memory)");
  std::lock_guard<std::mutex> lock(f.mu);
  f.stats->blocks_first_read += first_read;
  f.stats->bytes_received += reply.size() + 4;
  if (f.sched.Finish(sent.cell, si)) {
    f.assemblers[0].Add(res);
    for (size_t v = 1; v < f.assemblers.size(); ++v) {
      xdr::CellResult one;
      one.x = res.x, one.y = res.y, one.w = res.w, one.h = res.h;
      xdr::CellResult::ViewPixels& px = res.more[v - 1];
      one.rgba = std::move(px.rgba), one.depth = std::move(px.depth);
      one.rays = px.rays, one.samples = px.samples, one.skipped = px.skipped, one.terminated = px.terminated;
      one.seconds = res.seconds;
      f.assemblers[v].Add(one);
    }
    if (f.shared) f.shared->Add({res.evaluated, res.wanted, res.shared});
    f.seconds[sent.cell] = res.seconds;
    const double at = std::chrono::duration<double>(std::chrono::steady_clock::now() - f.sent_from).count();
    f.stats->server_done_seconds[si] = at;
    if (si < f.result_at.size()) {
      if (f.result_at[si] >= 0) f.longest_gap = std::max(f.longest_gap, at - f.result_at[si]);
      f.result_at[si] = at;
    }
  }
  return Status::Ok();
}

void Coordinator::Impl::Serve(Frame& f, size_t si) {
  Server& sv = servers[si];
  std::deque<Sent> outstanding;
  const auto drop = [&] {
    sv.conn.reset();
    sv.queried = nullptr;
  };
  auto fail = [&](const std::string& why) {
    drop();
    std::vector<size_t> cells;
    for (const auto& o : outstanding) cells.push_back(o.cell);
    f.sched.Fail(si, cells, sv.name + ": " + why);
  };
  // Leaves this frame without blame (it ended without needing this server).
  auto leave = [&] {
    if (!outstanding.empty()) drop();  // their answers would arrive in the next frame
    f.sched.Leave(si);
  };
  bool woken = false;
  if (!sv.conn) {
    if (Status st = Open(&sv, &woken); !st.ok()) {
      // A server that has not even said HELLO when the others are done is noted, not waited for.
      return fail(woken ? "no answer to HELLO before the frame was done" : st.message());
    }
  }
  if (f.views && sv.version < 3) {
    return fail("speaks protocol " + std::to_string(sv.version) + "; several views at once need 3 (upgrade it)");
  }
  const bool blocks = options.cache && sv.version >= 2;
  if (blocks && sv.queried != &f.volume) {
    if (Status st = Synchronize(&sv, &woken); !st.ok()) {
      drop();
      return woken ? leave() : fail(st.message());
    }
    if (!sv.source_note.empty()) {
      std::lock_guard<std::mutex> lock(f.mu);
      f.stats->source_refused.push_back(std::move(sv.source_note));
      sv.source_note.clear();
    }
  }
  if (blocks && sv.mapped && mapped) {
    std::lock_guard<std::mutex> lock(f.mu);
    ++f.stats->servers_mapped;
  }
  while (true) {
    // Top up to `in_flight` outstanding cells.
    while (static_cast<int>(outstanding.size()) < std::max(1, options.in_flight)) {
      size_t cell;
      if (!f.sched.TryTake(si, &cell)) break;
      if (Status s = Send(f, sv, blocks, cell, false, &outstanding); !s.ok()) return fail(s.message());
    }
    if (outstanding.empty()) {
      // Nothing to send now: wait until the queue has a cell for us (a failed server's or a
      // refused one), or the frame is over.
      if (!f.sched.WaitForWork(si)) return leave();
      continue;
    }
    auto reply = sv.conn->Receive(wake_fd, &woken);
    if (woken) return leave();
    if (!reply.ok()) return fail(reply.status().message());
    if (Status st = Answer(f, si, blocks, reply.value(), &outstanding); !st.ok()) return fail(st.message());
  }
}

// Each cell's place for the scheduler's steals: the row of its centre (owners hold bands of rows).
static std::vector<double> Places(const std::vector<Rect>& work) {
  std::vector<double> place;
  place.reserve(work.size());
  for (const Rect& r : work) place.push_back(r.y + r.h / 2.0);
  return place;
}

// Each cell's owner (cache affinity: BandOwners in renderd/cell_scheduler.h): bands splitting the
// last frame's cost where there was one (so the bands move as the view turns and stay put when it
// does not), else footprint voxels; then what each server holds of a cell's blocks' bytes (the
// client's picture of each cache). The scheduler still lets a free server steal, at the border
// first, and what the thief has read before first. A cell changes server only when two frames'
// splits in a row give it the new band (last_wanted): with the split of one frame's costs
// alone, reference_bench (460 MB by reference on 2 renderd, 20 frames, five alternating runs of
// each) moved 7-72 cells a run and its later frames took 48-61 ms on average; with two, 1-8 and
// 38-47 ms (medians 36.8-42.6 ms against 36.4-45.0).
std::vector<int> Coordinator::Impl::Owners(const std::vector<Rect>& work, const std::vector<CellFootprint>& footprints,
                                           const std::vector<std::vector<size_t>>& blocks, int width, int height,
                                           std::vector<int>* wanted) const {
  const size_t n = servers.size();
  if (n < 2 || work.empty()) return std::vector<int>(work.size(), -1);
  const bool measured = cost_w == width && cost_h == height && !cost_tiles.empty();
  std::vector<double> cost(work.size());
  std::vector<int> row(work.size()), column(work.size()), previous(work.size(), -1), before(work.size(), -1);
  for (size_t i = 0; i < work.size(); ++i) {
    cost[i] = measured ? CostOf(work[i]) : static_cast<double>(footprints[i].voxels());
    row[i] = 2 * work[i].y + work[i].h, column[i] = 2 * work[i].x + work[i].w;
    if (auto it = last_server.find(Key(work[i])); it != last_server.end()) previous[i] = it->second;
    if (auto it = last_wanted.find(Key(work[i])); it != last_wanted.end()) before[i] = it->second;
  }
  // Servers that each read the whole file hold every block: the bands stand (and the client's
  // picture of their caches, a lookup per block, need not be asked). A cell given to the server
  // that had read more of it before, against the bands' even split, left that server with more
  // than its share frame after frame (bench/reference_bench, 20 frames: later frames 55-62 ms
  // against 47-55 ms with the bands alone); what a band's border moves to such a server costs it
  // only the records of that strip.
  if (blocks.empty() ||
      (mapped && std::all_of(servers.begin(), servers.end(), [](const Server& sv) { return sv.mapped; })))
    return BandOwners(row, column, cost, n, {}, previous, before, wanted);
  std::vector<std::vector<uint64_t>> held(work.size(), std::vector<uint64_t>(n, 0));
  for (size_t i = 0; i < work.size(); ++i) {
    for (size_t s = 0; s < n; ++s) {
      for (size_t b : blocks[i]) {
        if (servers[s].held.Contains(index.hashes[b])) held[i][s] += BlockBytes(b);
      }
    }
  }
  return BandOwners(row, column, cost, n, held, previous, before, wanted);
}

void Coordinator::Impl::NoteCosts(const std::vector<Rect>& work, const std::vector<double>& seconds,
                                  const std::vector<char>& done, int width, int height) {
  cost_w = width, cost_h = height;
  const int tw = (width + kCostTile - 1) / kCostTile, th = (height + kCostTile - 1) / kCostTile;
  cost_tiles.assign(static_cast<size_t>(tw) * static_cast<size_t>(th), 0.0);
  for (size_t i = 0; i < work.size(); ++i) {
    const Rect& r = work[i];
    if (!done[i] || r.w <= 0 || r.h <= 0) continue;
    const double density = seconds[i] / (static_cast<double>(r.w) * r.h);
    ForCostTiles(r, [&](size_t t, int pixels) { cost_tiles[t] += density * pixels; });
  }
}

std::vector<std::vector<float>> Coordinator::Impl::Affinity(const std::vector<std::vector<size_t>>& blocks) const {
  std::vector<std::vector<float>> a(blocks.size(), std::vector<float>(servers.size(), 0.0f));
  for (size_t s = 0; s < servers.size(); ++s) {
    const std::vector<uint8_t>& r = servers[s].rendered;
    if (r.size() != index.hashes.size()) continue;
    for (size_t i = 0; i < blocks.size(); ++i) {
      size_t n = 0;
      for (size_t b : blocks[i]) n += b < r.size() && r[b];
      a[i][s] = blocks[i].empty() ? 0.0f : static_cast<float>(n) / static_cast<float>(blocks[i].size());
    }
  }
  return a;
}

double Coordinator::Impl::CostOf(const Rect& r) const {
  double c = 0;
  ForCostTiles(r, [&](size_t t, int pixels) { c += cost_tiles[t] * pixels / (kCostTile * kCostTile); });
  return c;
}

void Coordinator::Impl::Plan(const Volume& volume, const RenderSettings& settings, const ViewGeometry& geo,
                             std::vector<Rect>* work, std::vector<CellFootprint>* footprints,
                             std::vector<std::vector<size_t>>* blocks) const {
  const int stencil = StencilRadius(settings);
  const bool cached = options.cache && !index.hashes.empty();
  std::vector<Rect> cells;
  std::vector<CellFootprint> all;           // each cell's footprint
  std::vector<std::vector<size_t>> needs;  // and its cache blocks (cache mode)
  if (options.partition == DistributedOptions::Partition::kEqual) {
    cells = PartitionEqual(settings.width, settings.height, options.cell_size);
    all.resize(cells.size());
    if (cached) needs.resize(cells.size());
    // (The blocks on the same threads: one round of threads a frame, not two.)
    ParallelFor(std::min(HardwareThreads(), 8), static_cast<int64_t>(cells.size()), [&](int64_t i) {
      const size_t k = static_cast<size_t>(i);
      all[k] = ComputeFootprint(geo, volume.dims, cells[k], stencil);
      if (cached && all[k].voxels() > 0) needs[k] = FootprintBlocks(all[k], index);
    });
  } else {
    cells = PartitionAdaptive(geo, volume.dims, volume.type, settings.width, settings.height, stencil, options.bounds,
                              &all);
    if (cached) {
      needs.resize(cells.size());
      ParallelFor(std::min(HardwareThreads(), 8), static_cast<int64_t>(cells.size()), [&](int64_t i) {
        const size_t k = static_cast<size_t>(i);
        if (all[k].voxels() > 0) needs[k] = FootprintBlocks(all[k], index);
      });
    }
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
    auto it = last_seconds.find(Key(cells[i]));
    return it != last_seconds.end() ? it->second : 1e-9 * static_cast<double>(all[i].voxels());
  };
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return cost(a) > cost(b); });
  for (size_t i : order) {
    work->push_back(cells[i]);
    footprints->push_back(std::move(all[i]));
    if (cached) blocks->push_back(std::move(needs[i]));
  }
}

void Coordinator::Impl::UseVolume(std::shared_ptr<const Volume> volume_ptr) {
  Impl& im = *this;
  if (im.volume != volume_ptr || im.mapped) {
    im.volume = std::move(volume_ptr);
    im.mapped.reset();
    im.voxels = ViewOf(*im.volume);
    im.index = BlockIndex();
    im.index_cached = false;
    for (auto& sv : im.servers) sv.rendered.clear();
  }
}

Result<RenderedImage> Coordinator::Render(std::shared_ptr<const Volume> volume_ptr, const RenderSettings& settings,
                                          DistributedStats* stats, const Progress& progress) {
  impl_->UseVolume(std::move(volume_ptr));
  auto imgs = impl_->RenderFrame(settings, nullptr, stats, nullptr, progress);
  if (!imgs.ok()) return imgs.status();
  return std::move(imgs.value()[0]);
}

Result<std::vector<RenderedImage>> Coordinator::RenderViews(std::shared_ptr<const Volume> volume, const RenderSettings& settings,
                                                            const ViewCuts& views, DistributedStats* stats,
                                                            SharedSamples* shared, const Progress& progress) {
  impl_->UseVolume(std::move(volume));
  return impl_->RenderFrame(settings, &views, stats, shared, progress);
}

Result<RenderedImage> Coordinator::Render(std::shared_ptr<const MappedVolume> mapped, const RenderSettings& settings,
                                          DistributedStats* stats, const Progress& progress) {
  SHASTRA_RETURN_IF_ERROR(impl_->UseMapped(std::move(mapped)));
  auto imgs = impl_->RenderFrame(settings, nullptr, stats, nullptr, progress);
  if (!imgs.ok()) return imgs.status();
  return std::move(imgs.value()[0]);
}

Result<std::vector<RenderedImage>> Coordinator::RenderViews(std::shared_ptr<const MappedVolume> mapped,
                                                            const RenderSettings& settings, const ViewCuts& views,
                                                            DistributedStats* stats, SharedSamples* shared,
                                                            const Progress& progress) {
  SHASTRA_RETURN_IF_ERROR(impl_->UseMapped(std::move(mapped)));
  return impl_->RenderFrame(settings, &views, stats, shared, progress);
}

Status Coordinator::Impl::UseMapped(std::shared_ptr<const MappedVolume> mapped) {
  Impl& im = *this;
  if (!im.options.cache) return InvalidArgument("a volume named by its file travels as cached blocks: drop --no-cache");
  if (im.mapped != mapped) {
    const Volume& g = mapped->geometry();
    im.volume = std::shared_ptr<const Volume>(mapped, &g);  // shares the mapping's lifetime
    im.voxels = ViewOf(*mapped);
    im.source.path = mapped->layout().path;
    im.source.size = mapped->file().size();  // as mapped: the server's file must have this size
    im.source.offset = mapped->layout().offset;
    im.source.big_endian = mapped->layout().big_endian ? 1 : 0;
    im.mapped = std::move(mapped);
    for (auto& sv : im.servers) sv.rendered.clear();
    // Its blocks' hashes, kept between runs (renderd/index_cache.h).
    const auto t0 = std::chrono::steady_clock::now();
    im.index = MappedBlockIndex(*im.mapped, kBlockSide, HardwareThreads(), &im.index_cached);
    im.index_digest = BlockListDigest(im.index.hashes);
    im.index_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // Hashing read the whole file: its pages go back (blocks a server cannot read are read again).
    if (!im.index_cached) im.mapped->file().Release(0, im.mapped->file().size());
  }
  return Status::Ok();
}

Result<std::vector<RenderedImage>> Coordinator::Impl::RenderFrame(const RenderSettings& framed, const ViewCuts* views,
                                                                  DistributedStats* stats, SharedSamples* shared,
                                                                  const Progress& progress) {
  Impl& im = *this;
  const Volume& volume = *im.volume;
  // A named anatomical view travels as the explicit camera it is (servers know no orientation);
  // the local renderer resolves it the same way, so the images agree to the bit.
  RenderSettings settings = framed;
  settings.camera = ResolveFrame(framed.camera, volume.dims, volume.spacing);
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(settings));
  if (options.servers.empty()) return InvalidArgument("--servers: no render server given");
  if (im.wake_fd < 0) return IoError(std::string("eventfd: ") + std::strerror(errno));
  *stats = DistributedStats();
  if (options.cache && im.index.hashes.empty()) {
    const auto t0 = std::chrono::steady_clock::now();
    im.index = BuildBlockIndex(im.voxels, kBlockSide, HardwareThreads());
    im.index_seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  stats->index_seconds = im.index_seconds, stats->index_cached = im.index_cached;
  im.index_seconds = 0;  // reported once, with the frame that made it
  uint64_t drain;
  while (::read(im.wake_fd, &drain, sizeof drain) > 0) {
  }
  const auto plan_start = std::chrono::steady_clock::now();
  const ViewGeometry geo(volume.dims, volume.spacing, settings.camera, settings.width, settings.height);
  std::vector<Rect> work;
  std::vector<CellFootprint> footprints;
  // Each cell's cache blocks, once for the frame: its owner, its requests, the progress.
  std::vector<std::vector<size_t>> blocks;
  im.Plan(volume, settings, geo, &work, &footprints, &blocks);
  const size_t nservers = im.servers.size();
  stats->cells = work.size();
  stats->cell_rects = work;
  stats->cell_server.assign(work.size(), -1);

  if (views && (views->size() < 2 || views->size() > xdr::kMaxCellViews)) {
    return InvalidArgument("several views at once: 2.." + std::to_string(xdr::kMaxCellViews) + ", not " +
                           std::to_string(views->size()));
  }
  std::mutex mu;  // the byte counters of *stats, the assemblers and `seconds`
  // The assemblers (4-5 MB a view to set out: 0.3 ms of a 512x512 frame) are built once the
  // server threads have started sending: no result can come back before that is done.
  const size_t nviews = views ? views->size() : 1;
  std::vector<ImageAssembler> assemblers;
  assemblers.reserve(nviews);
  std::latch assembled(1);
  std::vector<double> seconds(work.size(), 0);
  std::vector<std::string> names;
  for (const Rect& r : work) names.push_back("cell " + RectText(r));
  std::vector<int> wanted;  // each cell's band in this frame's split
  CellScheduler sched(
      std::move(names), nservers,
      [&im] {
        const uint64_t one = 1;  // wakes server threads blocked on their sockets
        if (::write(im.wake_fd, &one, sizeof one) < 0) {
        }
      },
      im.Owners(work, footprints, blocks, settings.width, settings.height, &wanted), Places(work), im.Affinity(blocks));
  // A costly steal (the thief lacks blocks the owner has) waits until the owner has been silent
  // for four of the last frame's longest cells or gaps between results (StealPatience): making a
  // big volume's records for a cell takes 15-130 ms on a server that never read its blocks, where
  // the owner casts it in one or two.
  double longest = 0;
  for (const auto& [key, s] : im.last_seconds) longest = std::max(longest, s);
  if (const double patience = StealPatience(longest, im.last_gap); patience > 0) sched.SetPatience(patience);
  stats->server_done_seconds.assign(nservers, 0.0);
  Impl::Frame frame{settings, volume, work,  footprints, blocks, sched,   assemblers, assembled,
                    nviews,   views,  shared, stats,     mu,     seconds, std::chrono::steady_clock::now()};
  frame.result_at.assign(nservers, -1.0);
  stats->plan_seconds = std::chrono::duration<double>(frame.sent_from - plan_start).count();

  std::vector<std::thread> threads;
  for (size_t i = 0; i < nservers; ++i) {
    threads.emplace_back([&, i] {
      im.Serve(frame, i);
      sched.ThreadDone();
    });
  }
  // Counted down however the building ends, so that no server thread waits for ever; a build that
  // runs out of memory fails the frame (each server's first answer finds no image to paste into)
  // rather than the process.
  bool image_built = true;
  try {
    for (size_t v = 0; v < nviews; ++v) assemblers.emplace_back(settings, geo, work);
  } catch (const std::bad_alloc&) {
    image_built = false;
  }
  assembled.count_down();
  // This thread reports progress as cells arrive until every server thread is done; progress
  // callbacks therefore run on the caller's thread.
  {
    const auto& report = progress ? progress : options.progress;
    FrameProgress at;
    at.cells = work.size();
    if (report && !blocks.empty()) {
      std::vector<char> seen(im.index.hashes.size(), 0);
      for (const auto& cell : blocks) {
        for (size_t b : cell) at.blocks_in_view += seen[b] ? 0 : (seen[b] = 1);
      }
    }
    size_t reported = 0;
    // (Without a report, the server threads are only joined: no wake-up per cell.)
    while (report && sched.WaitProgress(reported, &reported)) {
      {
        std::lock_guard<std::mutex> lock(mu);
        at.bytes_sent = stats->bytes_sent;
        at.blocks_sent = stats->blocks_sent;
        at.blocks_by_file = stats->blocks_by_file;
      }
      at.cells_done = reported;
      report(at);
    }
  }
  for (auto& t : threads) t.join();
  stats->requeued += sched.requeued();
  stats->server_failures = sched.failures();
  stats->cell_errors = sched.cell_errors();
  const size_t done_count = sched.done_count();
  for (size_t i = 0; i < work.size(); ++i) stats->cell_server[i] = sched.server_of(i);
  stats->cell_seconds = seconds;
  stats->stolen = sched.stolen();
  im.last_seconds.clear();
  im.last_server.clear();
  im.last_wanted.clear();
  for (size_t i = 0; i < work.size() && i < wanted.size(); ++i) im.last_wanted[Impl::Key(work[i])] = wanted[i];
  im.last_gap = frame.longest_gap;
  std::vector<char> done(work.size(), 0);
  for (size_t i = 0; i < work.size(); ++i) {
    if (!sched.done(i)) continue;
    done[i] = 1;
    im.last_seconds[Impl::Key(work[i])] = seconds[i];
    im.last_server[Impl::Key(work[i])] = sched.server_of(i);
  }
  im.NoteCosts(work, seconds, done, settings.width, settings.height);
  if (!image_built) {
    return TooLarge("distributed render failed: no memory for the " + std::to_string(settings.width) + "x" +
                             std::to_string(settings.height) + " image; free memory or render a smaller image");
  }
  if (!sched.abort_reason().empty()) return IoError("distributed render failed: " + sched.abort_reason());
  if (done_count != work.size()) {
    std::string why;
    for (const auto& f : stats->server_failures) why += (why.empty() ? "" : "; ") + f;
    return IoError("distributed render failed: " + std::to_string(work.size() - done_count) + " of " +
                   std::to_string(work.size()) + " cells unrendered, no render server left (" + why + ")");
  }
  std::vector<RenderedImage> out;
  for (auto& a : assemblers) out.push_back(a.Finish());
  return out;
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
