// `shastra renderd`: the headless render server. One Boost.Asio event-loop thread owns every
// connection; cell rendering runs on a worker pool and its result is posted back to the loop.
// A connection that sends a bad frame gets an ERROR and is closed; every other connection goes on.
#include <utility>  // before Asio: Boost 1.74's awaitable.hpp needs std::exchange under C++20

#include <boost/asio.hpp>

#include <unistd.h>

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
};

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
    if (h.type != static_cast<uint32_t>(xdr::MsgType::kCellRequest)) {
      Reject(xdr::WireError::kUnknownType, h.request_id,
             "message type " + std::to_string(h.type) + " (" + xdr::MsgTypeName(h.type) + ") is not served by renderd");
      return;
    }
    auto req = std::make_shared<xdr::CellRequest>();
    if (!xdr::DecodeCellRequest(&d, req.get())) {
      Reject(xdr::WireError::kMalformed, h.request_id, d.status().message());
      return;
    }
    const size_t in_bytes = record.size();
    auto self = shared_from_this();
    const uint32_t id = h.request_id;
    asio::post(*server_->pool, [this, self, req, id, in_bytes] {
      const auto t0 = std::chrono::steady_clock::now();
      auto result = RenderCellRequest(*req, server_->threads_per_cell);
      const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::vector<uint8_t> reply;
      if (result.ok()) {
        reply = xdr::EncodeCellResult(result.value(), id);
      } else {
        reply = xdr::EncodeError({static_cast<uint32_t>(xdr::WireError::kRenderFailed), result.status().message()}, id);
      }
      asio::post(server_->io, [this, self, reply = std::move(reply), ok = result.ok(), id, secs, in_bytes,
                               w = req->w, h = req->h, x = req->x, y = req->y,
                               msg = result.ok() ? std::string() : result.status().message()]() mutable {
        if (ok) {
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

  Server server;
  server.max_record = static_cast<uint32_t>(max_record.value());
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
  Log("listening on %s:%u, %lld worker threads", bound.address().to_string().c_str(), bound.port(), threads.value());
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
