// `shastra renderd`: the headless render server. One Boost.Asio event-loop thread owns every
// connection; cell rendering runs on a worker pool and its result is posted back to the loop.
// A connection that sends a bad frame gets an ERROR and is closed; every other connection goes on.
#include <utility>  // before Asio: Boost 1.74's awaitable.hpp needs std::exchange under C++20

#include <boost/asio.hpp>

#include <unistd.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <ctime>
#include <deque>
#include <memory>
#include <string>
#include <thread>

#include "renderd/cell.h"
#include "tools/tools.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {

namespace {

namespace asio = boost::asio;
using asio::ip::tcp;

void Log(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void Log(const char* fmt, ...) {
  char when[32];
  const auto now = std::chrono::system_clock::now();
  const std::time_t t = std::chrono::system_clock::to_time_t(now);
  std::tm tm;
  gmtime_r(&t, &tm);
  std::strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
  char line[1024];
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(line, sizeof line, fmt, ap);
  va_end(ap);
  std::fprintf(stderr, "%s renderd: %s\n", when, line);
}

struct Server {
  asio::io_context io;
  asio::thread_pool* pool = nullptr;
  int threads_per_cell = 1;
  uint32_t max_record = xdr::kDefaultMaxRecord;
  uint64_t max_brick_bytes = 0;  // 0: no limit
  BlockCache* cache = nullptr;   // shared by every connection: equal blocks are stored once
  VolumeStore* volumes = nullptr;  // the volumes assembled from those blocks (loop thread only)
};

xdr::WireError WireErrorFor(Code code) {
  switch (code) {
    case Code::kTooLarge: return xdr::WireError::kTooLarge;
    case Code::kNotFound: return xdr::WireError::kMissingData;
    default: return xdr::WireError::kRenderFailed;
  }
}

class Session : public std::enable_shared_from_this<Session> {
 public:
  Session(Server* server, tcp::socket socket)
      : server_(server), socket_(std::move(socket)), reader_(server->max_record) {
    boost::system::error_code ec;
    auto ep = socket_.remote_endpoint(ec);
    peer_ = ec ? "?" : ep.address().to_string() + ":" + std::to_string(ep.port());
  }

  void Start() {
    Log("connect %s", peer_.c_str());
    Read();
  }

 private:
  void Read() {
    auto self = shared_from_this();
    socket_.async_read_some(asio::buffer(buf_), [this, self](boost::system::error_code ec, size_t n) {
      if (ec == asio::error::eof) {
        // The client is done sending; answers to what it sent are still delivered, and the socket
        // closes when the last of them is written (the session's last reference goes).
        Log("disconnect %s (end of stream)", peer_.c_str());
        return;
      }
      if (ec) {
        if (ec != asio::error::operation_aborted) Log("disconnect %s (%s)", peer_.c_str(), ec.message().c_str());
        closed_ = true;
        return;
      }
      size_t used = 0;
      while (used < n && !closing_) {
        used += reader_.Feed(buf_.data() + used, n - used);
        if (!reader_.status().ok()) {
          Reject(xdr::WireError::kBadFrame, 0, reader_.status().message());
          return;
        }
        if (reader_.has_record()) Handle(reader_.TakeRecord());
      }
      if (!closing_) Read();
    });
  }

  void Handle(const std::vector<uint8_t>& record) {
    xdr::Decoder d(record.data(), record.size());
    xdr::Header h;
    if (!xdr::DecodeHeader(&d, &h)) {
      Reject(xdr::WireError::kBadMagic, 0, d.status().message());
      return;
    }
    if (!hello_) {
      if (h.type != static_cast<uint32_t>(xdr::MsgType::kHello)) {
        Reject(xdr::WireError::kUnexpected, h.request_id,
               std::string("the first message must be HELLO, got ") + xdr::MsgTypeName(h.type));
        return;
      }
      xdr::Hello hello;
      if (!xdr::DecodeHello(&d, &hello)) {
        Reject(xdr::WireError::kMalformed, h.request_id, d.status().message());
        return;
      }
      const uint32_t v = xdr::NegotiateVersion(hello.min_version, hello.max_version, xdr::kMinVersion, xdr::kMaxVersion);
      if (v == 0) {
        Reject(xdr::WireError::kVersion, h.request_id,
               "no common protocol version: you speak " + std::to_string(hello.min_version) + ".." +
                   std::to_string(hello.max_version) + ", this renderd speaks " + std::to_string(xdr::kMinVersion) +
                   ".." + std::to_string(xdr::kMaxVersion) + "; upgrade the older side");
        return;
      }
      hello_ = true;
      version_ = v;
      Log("hello %s role=%s name=%s version=%u", peer_.c_str(), Quote(hello.role, 32).c_str(),
          Quote(hello.name, 64).c_str(), v);
      xdr::Hello reply;
      reply.min_version = reply.max_version = v;
      reply.role = "renderd";
      reply.name = "renderd:" + std::to_string(::getpid());
      Send(xdr::EncodeHello(reply, h.request_id));
      return;
    }
    if (h.version != version_) {
      Reject(xdr::WireError::kVersion, h.request_id,
             "message of version " + std::to_string(h.version) + " on a connection that agreed on " +
                 std::to_string(version_));
      return;
    }
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kCacheQuery) && version_ >= 2) {
      xdr::CacheQuery q;
      if (!xdr::DecodeCacheQuery(&d, &q)) {
        Reject(xdr::WireError::kMalformed, h.request_id, d.status().message());
        return;
      }
      xdr::CacheState state;
      state.capacity = server_->cache->capacity();
      for (const auto& hash : q.hashes) state.held.push_back(server_->cache->Get(hash) ? 1 : 0);
      state.used = server_->cache->used();
      const size_t held = static_cast<size_t>(std::count(state.held.begin(), state.held.end(), 1));
      Log("cache query %s: %zu of %zu blocks held (%.1f of %.1f MiB used)", peer_.c_str(), held, q.hashes.size(),
          state.used / 1048576.0, state.capacity / 1048576.0);
      Send(xdr::EncodeCacheState(state, h.request_id));
      return;
    }
    if (h.type != static_cast<uint32_t>(xdr::MsgType::kCellRequest)) {
      Reject(xdr::WireError::kUnknownType, h.request_id,
             "message type " + std::to_string(h.type) + " (" + xdr::MsgTypeName(h.type) + ") is not served by renderd" +
                 (version_ < 2 ? " at protocol version " + std::to_string(version_) : ""));
      return;
    }
    xdr::CellRequest req;
    if (!xdr::DecodeCellRequest(&d, &req, version_)) {
      Reject(xdr::WireError::kMalformed, h.request_id, d.status().message());
      return;
    }
    const uint32_t id = h.request_id;
    // In message order (on this loop thread), so a block sent with one request is cached before
    // the next request refers to it. A cell-level failure is answered; the connection stays.
    auto prepared = PrepareCell(std::move(req), server_->cache, server_->max_brick_bytes, server_->volumes);
    if (!prepared.ok()) {
      const xdr::WireError code = WireErrorFor(prepared.status().code());
      Log("cell %u from %s refused (%s): %s", id, peer_.c_str(),
          code == xdr::WireError::kMissingData ? "missing data" : "error", prepared.status().message().c_str());
      Send(xdr::EncodeError({static_cast<uint32_t>(code), prepared.status().message()}, id));
      return;
    }
    auto cell = std::make_shared<PreparedCell>(std::move(prepared.value()));
    const size_t in_bytes = record.size();
    auto self = shared_from_this();
    asio::post(*server_->pool, [this, self, cell, id, in_bytes, version = version_] {
      const auto t0 = std::chrono::steady_clock::now();
      auto result = RenderPreparedCell(*cell, server_->threads_per_cell);
      const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::vector<uint8_t> reply;
      if (result.ok()) {
        result.value().codec = cell->request.codec;  // the pixels go back coded as the voxels came
        reply = xdr::EncodeCellResult(result.value(), id, version);
      } else {
        reply = xdr::EncodeError({static_cast<uint32_t>(WireErrorFor(result.status().code())), result.status().message()}, id);
      }
      const xdr::CellRequest& m = cell->request;
      asio::post(server_->io, [this, self, reply = std::move(reply), ok = result.ok(), id, secs, in_bytes,
                               w = m.w, h = m.h, x = m.x, y = m.y, cached = cell->blocks_cached,
                               received = cell->blocks_received, blocks = m.mode == 1,
                               msg = result.ok() ? std::string() : result.status().message()]() mutable {
        if (ok && blocks) {
          Log("cell %u %dx%d+%d+%d from %s: %.1f ms, %zu bytes in (%zu blocks received, %zu cached), %zu bytes out",
              id, w, h, x, y, peer_.c_str(), secs * 1e3, in_bytes, received, cached, reply.size());
        } else if (ok) {
          Log("cell %u %dx%d+%d+%d from %s: %.1f ms, %zu bytes in, %zu bytes out", id, w, h, x, y, peer_.c_str(),
              secs * 1e3, in_bytes, reply.size());
        } else {
          Log("cell %u from %s failed: %s", id, peer_.c_str(), msg.c_str());
        }
        Send(std::move(reply));
      });
    });
  }

  // Replies ERROR, then closes this connection only.
  void Reject(xdr::WireError code, uint32_t request_id, const std::string& text) {
    Log("error %s: %s (closing this connection)", peer_.c_str(), text.c_str());
    closing_ = true;
    Send(xdr::EncodeError({static_cast<uint32_t>(code), text}, request_id));
  }

  void Send(std::vector<uint8_t> body) {
    if (closed_) return;
    if (version_ != 0) xdr::StampVersion(&body, version_);
    out_.push_back(xdr::FrameRecord(body));
    if (out_.size() == 1) Write();
  }

  void Write() {
    auto self = shared_from_this();
    asio::async_write(socket_, asio::buffer(out_.front()), [this, self](boost::system::error_code ec, size_t) {
      if (ec) {
        closed_ = true;
        return;
      }
      out_.pop_front();
      if (!out_.empty()) {
        Write();
      } else if (closing_) {
        boost::system::error_code ignored;
        socket_.shutdown(tcp::socket::shutdown_both, ignored);
        socket_.close(ignored);
        closed_ = true;
      }
    });
  }

  Server* server_;
  tcp::socket socket_;
  std::string peer_;
  xdr::RecordReader reader_;
  std::array<uint8_t, 1 << 16> buf_;
  std::deque<std::vector<uint8_t>> out_;
  bool hello_ = false, closing_ = false, closed_ = false;
  uint32_t version_ = 0;
};

void Accept(Server* server, tcp::acceptor* acceptor) {
  acceptor->async_accept([server, acceptor](boost::system::error_code ec, tcp::socket socket) {
    if (!ec) {
      socket.set_option(tcp::no_delay(true));
      std::make_shared<Session>(server, std::move(socket))->Start();
    }
    if (acceptor->is_open()) Accept(server, acceptor);
  });
}

}  // namespace

int RunRenderd(int argc, char** argv) {
  static const ToolSpec kSpec = {
      "renderd", "[--listen HOST:PORT] [--threads N]",
      "The headless render server: casts the image cells that clients (shastra render --servers)\n"
      "send it. Prints 'renderd listening on HOST:PORT' when ready; logs one line per event to\n"
      "stderr; stops on SIGTERM or SIGINT.",
      {
          {"listen", "HOST:PORT", "address to listen on (default 127.0.0.1:0, an ephemeral port)"},
          {"threads", "N", "cells rendered at once (default: all cores)"},
          {"max-record", "BYTES", "largest message accepted (default 512 MiB)"},
          {"cache-mb", "MB", "memory for cached volume blocks, and as much again for the volumes assembled from them (default 1024; 0 disables)"},
          {"max-cell-mb", "MB", "refuse cells whose brick needs more than MB MiB (default: no limit)"},
      },
      0, 0};
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  const std::string listen = args.get("listen", "127.0.0.1:0");
  const auto colon = listen.rfind(':');
  if (colon == std::string::npos) return UsageError("renderd", "--listen " + Quote(listen) + " needs HOST:PORT");
  auto port = ParseInt("--listen port", listen.substr(colon + 1), 0, 65535);
  if (!port.ok()) return Fail("renderd", port.status());
  const int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  auto threads = ParseInt("--threads", args.get("threads", std::to_string(cores)), 1, 1024);
  if (!threads.ok()) return Fail("renderd", threads.status());
  auto max_record = ParseInt("--max-record", args.get("max-record", std::to_string(xdr::kDefaultMaxRecord)), 1024,
                             0x7fffffff);
  if (!max_record.ok()) return Fail("renderd", max_record.status());

  auto cache_mb = ParseInt("--cache-mb", args.get("cache-mb", "1024"), 0, 1 << 24);
  if (!cache_mb.ok()) return Fail("renderd", cache_mb.status());
  auto max_cell_mb = ParseInt("--max-cell-mb", args.get("max-cell-mb", "0"), 0, 1 << 24);
  if (!max_cell_mb.ok()) return Fail("renderd", max_cell_mb.status());

  Server server;
  server.max_record = static_cast<uint32_t>(max_record.value());
  server.max_brick_bytes = static_cast<uint64_t>(max_cell_mb.value()) << 20;
  BlockCache cache(static_cast<uint64_t>(cache_mb.value()) << 20);
  server.cache = &cache;
  VolumeStore volumes(static_cast<uint64_t>(cache_mb.value()) << 20);
  server.volumes = &volumes;
  asio::thread_pool pool(static_cast<size_t>(threads.value()));
  server.pool = &pool;
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(listen.substr(0, colon), ec);
  if (ec) return UsageError("renderd", "--listen " + Quote(listen) + ": " + ec.message());
  tcp::acceptor acceptor(server.io);
  const tcp::endpoint ep(address, static_cast<unsigned short>(port.value()));
  acceptor.open(ep.protocol(), ec);
  if (!ec) acceptor.set_option(tcp::acceptor::reuse_address(true), ec);
  if (!ec) acceptor.bind(ep, ec);
  if (!ec) acceptor.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return Fail("renderd", "cannot listen on " + listen + ": " + ec.message() + "; pick another --listen");
  const auto bound = acceptor.local_endpoint();
  std::printf("renderd listening on %s:%u\n", bound.address().to_string().c_str(), bound.port());
  std::fflush(stdout);
  Log("listening on %s:%u, %lld worker threads, protocol %u..%u, block cache %lld MiB", bound.address().to_string().c_str(),
      bound.port(), threads.value(), xdr::kMinVersion, xdr::kMaxVersion, cache_mb.value());
  asio::signal_set signals(server.io, SIGINT, SIGTERM);
  signals.async_wait([&](boost::system::error_code, int sig) {
    Log("signal %d: stopping", sig);
    acceptor.close();
    server.io.stop();
  });
  Accept(&server, &acceptor);
  server.io.run();
  pool.stop();
  pool.join();
  return kExitOk;
}

}  // namespace shastra
