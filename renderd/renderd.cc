// renderd/renderd.cc — the render server's event loop (renderd/renderd.h).
#include "xdr/conn.h"  // first: it includes <utility> before Asio

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <memory>
#include <string>
#include <thread>

#include "base/flags.h"
#include "base/status.h"
#include "base/log.h"
#include "base/parallel.h"
#include "kernel/link.h"
#include "renderd/index_cache.h"
#include "renderd/server.h"
#include "renderd/renderd.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {

namespace {

namespace asio = boost::asio;
using asio::ip::tcp;

void Log(const std::string& text) { LogEvent("renderd", "%s", text.c_str()); }
// Detail (a line per cell, per cache query): --log-level debug.
void LogDebug(const std::string& text) { LogAt(LogLevel::kDebug, "renderd", "%s", text.c_str()); }
void LogError(const std::string& text) { LogAt(LogLevel::kError, "renderd", "%s", text.c_str()); }

std::string RootsText(const std::vector<std::string>& roots) {
  if (roots.empty()) return "";
  std::string out = ", reads named files under";
  for (const auto& r : roots) out += " " + r;
  return out;
}

xdr::WireError WireErrorFor(Code code) {
  switch (code) {
    case Code::kTooLarge: return xdr::WireError::kTooLarge;
    case Code::kNotFound: return xdr::WireError::kMissingData;
    case Code::kUnavailable: return xdr::WireError::kNoSource;
    default: return xdr::WireError::kRenderFailed;
  }
}

struct Server {
  asio::io_context io;
  asio::thread_pool* pool = nullptr;
  int threads_per_cell = 1;
  xdr::ConnOptions conn;
  uint64_t max_brick_bytes = 0;    // 0: no limit
  // Cells queued or rendering: per connection (counted in each connection's own counter), from
  // every connection, and the bytes they hold (request, decoded blocks, brick). Loop thread only.
  uint32_t max_queued = 0, max_queued_total = 0;
  uint64_t max_queued_bytes = 0;
  uint32_t queued_total = 0;
  uint64_t queued_bytes = 0;
  BlockCache* cache = nullptr;     // shared by every connection: equal blocks are stored once
  VolumeStore* volumes = nullptr;  // the volumes assembled from those blocks (loop thread only)
  SourceFiles* sources = nullptr;  // the files clients may name (--data-root; loop thread only)
  std::unique_ptr<kernel::Link> kernel;  // with --kernel: the registration (loop thread only)
  // The load the kernel is told: clients connected plus cells being rendered. A connected client
  // counts even between frames, so a kernel does not broker a server in use as idle.
  uint32_t running = 0;
  uint32_t clients = 0;
  int threads = 1;                       // the workers (a file's blocks are checked on as many)
  static constexpr uint32_t kMaxGridBuilds = 2;  // mapped files' grids being built on workers
  uint32_t grids_building = 0;

  void LoadChanged() {
    if (kernel) kernel->SetLoad(clients + running);
  }
};

// CACHE_STATE for these hashes: held in the block cache or in an assembled volume.
void AnswerCacheState(Server* server, xdr::Connection* c, uint32_t id, const std::vector<xdr::BlockHash>& hashes,
                      const char* what) {
  xdr::CacheState state;
  state.capacity = server->volumes->capacity();  // the budget: assembled volumes and the cache

  // Held in the block cache, or in an assembled volume (which keeps the only copy of its blocks).
  for (const auto& hash : hashes) {
    state.held.push_back(server->cache->Get(hash) || server->volumes->HoldsHash(hash) ? 1 : 0);
  }
  state.used = server->cache->used() + server->volumes->used();
  const size_t held = static_cast<size_t>(std::count(state.held.begin(), state.held.end(), 1));
  char line[200];
  std::snprintf(line, sizeof line, "%s %s: %zu of %zu blocks held (%.1f of %.1f MiB used)", what, c->peer().c_str(),
                held, hashes.size(), state.used / 1048576.0, state.capacity / 1048576.0);
  LogDebug(line);
  c->Send(xdr::EncodeCacheState(state, id));
}

void HandleCacheQuery(Server* server, xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  xdr::CacheQuery q;
  if (!xdr::DecodeCacheQuery(d, &q)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  AnswerCacheState(server, c, h.request_id, q.hashes, "cache query");
}

// Data by reference: map the named file and take the whole volume from it. Its grid (a pass
// over the voxels, seconds for a big scan) is built on a worker, not on this loop thread, so the
// other connections go on meanwhile; the answer follows when it is done.
void HandleSourceQuery(Server* server, xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  auto q = std::make_shared<xdr::SourceQuery>();
  if (!xdr::DecodeSourceQuery(d, q.get())) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  server->volumes->DropChanged();
  auto file = server->sources->Open(q->source);
  if (!file.ok()) {
    LogError("source query " + c->peer() + " refused: " + file.status().message());
    c->Send(xdr::EncodeError({static_cast<uint32_t>(xdr::WireError::kNoSource), file.status().message()}, h.request_id));
    return;
  }
  const uint32_t id = h.request_id;
  const auto answer = [server, q, id](xdr::Connection* conn, VolumeStore::Adoption how, double ms, size_t trusted) {
    char what[4200];
    std::string how_text = "not used in place: not in this host's byte order, or no room";
    if (how == VolumeStore::Adoption::kHeld) {
      how_text = trusted == 0 ? "mapped; each block checked against its hash when first named"
                              : "mapped; " + std::to_string(trusted) + " of " + std::to_string(q->hashes.size()) +
                                    " blocks as this host's block index of the file says, the others checked against "
                                    "their hash when first named";
    }
    std::snprintf(what, sizeof what, "source query %s (%s, %.0f ms)", Quote(q->source.path, 200).c_str(),
                  how_text.c_str(), ms);
    AnswerCacheState(server, conn, id, q->hashes, what);
  };
  const VolumeStore::Adoption how = server->volumes->AdoptFile(*q, file.value());
  // At most kMaxGridBuilds at once (a flood of queries must not fill the workers): beyond, the
  // blocks are read per cell.
  if (how != VolumeStore::Adoption::kNeedsGrid || server->grids_building >= Server::kMaxGridBuilds) {
    return answer(c, how == VolumeStore::Adoption::kNeedsGrid ? VolumeStore::Adoption::kNo : how, 0, 0);
  }
  ++server->grids_building;
  auto conn = c->shared_from_this();
  const auto t0 = std::chrono::steady_clock::now();
  asio::post(*server->pool, [server, conn, q, mapped = file.value(), answer, t0] {
    auto grid = VolumeStore::FileGrid(*q, *mapped, std::max(1, HardwareThreads()));
    // This host's record of the file's block hashes (index_cache.h), when it has one: the
    // blocks it agrees on need no reading to be checked.
    auto known = grid ? CachedBlockHashes(*mapped, q->source.offset, q->source.big_endian != 0,
                                          static_cast<ScalarType>(q->scalar_type), q->dims, q->block_side)
                      : std::nullopt;
    asio::post(server->io, [server, conn, q, mapped, grid = std::move(grid), known = std::move(known), answer, t0]() mutable {
      --server->grids_building;
      const auto how = grid ? server->volumes->AdoptFile(*q, mapped, std::move(grid)) : VolumeStore::Adoption::kNo;
      const size_t trusted = how == VolumeStore::Adoption::kHeld && known ? server->volumes->TrustHashes(*q, *mapped, *known) : 0;
      answer(conn.get(), how, std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count(),
             trusted);
    });
  });
}

// A refusal of the cell (logged, answered as ERROR); the connection stays.
void RefuseCell(xdr::Connection* c, uint32_t id, xdr::WireError code, const std::string& why) {
  Log("cell " + std::to_string(id) + " from " + c->peer() + " refused (" +
      (code == xdr::WireError::kMissingData ? "missing data" : "error") + "): " + why);
  c->Send(xdr::EncodeError({static_cast<uint32_t>(code), why}, id));
}

// Why one more cell from this connection may not wait here ("" when it may).
std::string QueueFull(const Server& server, uint32_t queued, uint64_t bytes) {
  if (queued >= server.max_queued) {
    return "this connection already has " + std::to_string(queued) + " cells queued or rendering here (renderd " +
           "--max-queued " + std::to_string(server.max_queued) + "); wait for their results before sending more";
  }
  if (server.queued_total >= server.max_queued_total) {
    return "this server has " + std::to_string(server.queued_total) + " cells queued or rendering (renderd " +
           "--max-queued-total " + std::to_string(server.max_queued_total) + "); try again later or use another server";
  }
  if (server.queued_total > 0 && server.queued_bytes + bytes > server.max_queued_bytes) {
    return "this server's queued cells hold " + std::to_string(server.queued_bytes >> 20) + " MiB and this one " +
           std::to_string(bytes >> 20) + " MiB more (renderd --max-queued-mb " +
           std::to_string(server.max_queued_bytes >> 20) + "); try again later or use another server";
  }
  return "";
}

void HandleCell(Server* server, xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d, size_t in_bytes,
                const std::shared_ptr<uint32_t>& queued) {
  xdr::CellRequest req;
  if (!xdr::DecodeCellRequest(d, &req, c->version())) {
    return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  }
  const uint32_t id = h.request_id;
  std::string full = QueueFull(*server, *queued, 0);
  if (!full.empty()) return RefuseCell(c, id, xdr::WireError::kRefused, full);
  // In message order (on this loop thread), so a block sent with one request is cached before
  // the next request refers to it. A cell-level failure is answered; the connection stays.
  auto prepared = PrepareCell(std::move(req), server->cache, server->max_brick_bytes, server->volumes, server->sources,
                              server->threads);
  if (!prepared.ok()) return RefuseCell(c, id, WireErrorFor(prepared.status().code()), prepared.status().message());
  auto cell = std::make_shared<PreparedCell>(std::move(prepared.value()));
  uint64_t held = in_bytes + cell->brick_bytes;
  for (const auto& b : cell->blocks) held += b ? b->size() : 0;  // decoded or cached: held until cast
  // The blocks a request names (a mode 3 request's runs expanded: many per byte sent) count too.
  held += cell->request.blocks.size() * sizeof(xdr::WireBlock);
  full = QueueFull(*server, *queued, held);
  if (!full.empty()) return RefuseCell(c, id, xdr::WireError::kRefused, full);
  auto conn = c->shared_from_this();
  ++server->running;
  ++*queued, ++server->queued_total, server->queued_bytes += held;
  server->LoadChanged();
  asio::post(*server->pool, [server, conn, cell, id, in_bytes, held, queued, version = c->version()] {
    const auto t0 = std::chrono::steady_clock::now();
    CastNote note;
    auto result = RenderPreparedCell(*cell, server->threads_per_cell, &note);
    const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    std::vector<uint8_t> reply;
    std::string line;
    bool failed = false;
    const xdr::CellRequest& m = cell->request;
    if (result.ok()) {
      result.value().codec = m.codec;  // the pixels go back coded as the voxels came
      reply = xdr::EncodeCellResult(result.value(), id, version);
      // Whether it was cast from a held volume (the fast path: by brick, or from the voxels when
      // the records had no room) or a brick of its own.
      std::string from = !cell->whole ? "; from a brick of its own" : "; from the held volume";
      if (cell->whole && note.by_brick) {
        from += ", by brick";
        if (note.given_up > 0) from += " (" + std::to_string(note.given_up) + " bricks not used lately given up for room)";
      }
      char blocks[256] = "";
      if (m.mode == 1) {
        std::snprintf(blocks, sizeof blocks, " (%zu blocks received, %zu cached%s)", cell->blocks_received,
                      cell->blocks_cached, from.c_str());
      } else if (m.mode == 2) {
        std::snprintf(blocks, sizeof blocks, " (%zu blocks read from its file, %zu cached%s)", cell->blocks_read,
                      cell->blocks_cached, from.c_str());
      }
      char text[512];
      std::snprintf(text, sizeof text, "cell %u %s from %s: %.1f ms, %zu bytes in%s, %zu bytes out", id,
                    RectText({m.x, m.y, m.w, m.h}).c_str(), conn->peer().c_str(), secs * 1e3, in_bytes, blocks,
                    reply.size());
      line = text;
    } else {
      reply = xdr::EncodeError({static_cast<uint32_t>(WireErrorFor(result.status().code())), result.status().message()}, id);
      line = "cell " + std::to_string(id) + " from " + conn->peer() + " failed: " + result.status().message();
      failed = true;
    }
    asio::post(server->io, [server, conn, held, queued, failed, reply = std::move(reply), line = std::move(line)]() mutable {
      if (failed) LogError(line);
      else LogDebug(line);
      conn->Send(std::move(reply));
      --server->running;
      --*queued, --server->queued_total, server->queued_bytes -= held;
      server->LoadChanged();
    });
  });
}

void Accept(Server* server, tcp::acceptor* acceptor, const xdr::NetLimits& limits) {
  xdr::AcceptLoop(acceptor, server->conn, [server](const std::shared_ptr<xdr::Connection>& c) {
    Log("connect " + c->peer());
    ++server->clients;
    server->LoadChanged();
    auto queued = std::make_shared<uint32_t>(0);  // this connection's cells queued or rendering
    c->on_message = [server, queued](xdr::Connection* conn, const xdr::Header& h, xdr::Decoder* d) {
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kCacheQuery) && conn->version() >= 2) {
        return HandleCacheQuery(server, conn, h, d);
      }
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kSourceQuery) && conn->version() >= 2) {
        return HandleSourceQuery(server, conn, h, d);
      }
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kCellRequest)) {
        return HandleCell(server, conn, h, d, d->remaining() + 16, queued);
      }
      conn->Reject(xdr::WireError::kUnknownType, h.request_id,
                   "message type " + std::to_string(h.type) + " (" + xdr::MsgTypeName(h.type) +
                       ") is not served by renderd" +
                       (conn->version() < 2 ? " at protocol version " + std::to_string(conn->version()) : ""));
    };
    c->on_close = [server](xdr::Connection* conn, const std::string& why) {
      Log("disconnect " + conn->peer() + " (" + why + ")");
      --server->clients;
      server->LoadChanged();
    };
    c->Start();
  }, limits);
}

}  // namespace

int renderd::Serve(const Config& config) {
  Server server;
  server.conn.role = "renderd";
  server.conn.name = "renderd:" + std::to_string(::getpid());
  server.conn.secret = config.secret;
  server.conn.max_record = config.max_record;
  server.conn.log = [](const std::string& text) { Log(text); };
  server.conn.message_deadline_ms = config.limits.message_deadline_ms;
  server.max_brick_bytes = config.max_brick_bytes;
  server.threads = config.threads;
  server.max_queued = config.max_queued;
  server.max_queued_total = config.max_queued_total;
  server.max_queued_bytes = config.max_queued_bytes;
  BlockCache cache(config.cache_bytes);
  server.cache = &cache;
  VolumeStore volumes(config.cache_bytes);
  server.volumes = &volumes;
  SourceFiles sources(config.data_roots);
  server.sources = &sources;
  asio::thread_pool pool(static_cast<size_t>(config.threads));
  server.pool = &pool;
  auto listening = xdr::Listen(server.io, config.listen, !config.secret.empty(), config.insecure, "use this server");
  if (!listening.ok()) return Fail("renderd", listening.status());  // a bad --listen: exit 2
  tcp::acceptor& acceptor = *listening.value();
  const auto bound = acceptor.local_endpoint();
  const std::string host = bound.address().to_string();
  std::printf("renderd listening on %s\n", xdr::JoinHostPort(host, bound.port()).c_str());
  std::fflush(stdout);
  LogEvent("renderd",
           "listening on %s, %lld worker threads, protocol %u..%u, volumes and block cache %lld MiB, cells up to %lld MiB, "
           "%u queued per connection and %u in all (%lld MiB)%s%s",
           xdr::JoinHostPort(host, bound.port()).c_str(), static_cast<long long>(config.threads), xdr::kMinVersion, xdr::kMaxVersion,
           static_cast<long long>(config.cache_bytes >> 20), static_cast<long long>(config.max_brick_bytes >> 20),
           config.max_queued, config.max_queued_total, static_cast<long long>(config.max_queued_bytes >> 20),
           config.secret.empty() ? "" : ", shared secret required", RootsText(config.data_roots).c_str());
  if (!config.kernel.empty()) {
    xdr::WireService entry;
    entry.service = "renderd";
    entry.host = host;
    entry.port = bound.port();
    entry.pid = static_cast<uint32_t>(::getpid());
    entry.cpus = static_cast<uint32_t>(HardwareThreads());
    server.kernel = std::make_unique<kernel::Link>(server.io, server.conn, config.kernel, entry);
    server.kernel->Start();
  }
  asio::signal_set signals(server.io, SIGINT, SIGTERM);
  signals.async_wait([&](boost::system::error_code, int sig) {
    LogEvent("renderd", "signal %d: stopping", sig);
    acceptor.close();
    server.io.stop();
  });
  Accept(&server, &acceptor, config.limits);
  server.io.run();
  pool.stop();
  pool.join();
  return kExitOk;
}

}  // namespace shastra
