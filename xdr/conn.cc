#include "xdr/conn.h"

#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>

namespace shastra::xdr {

namespace asio = boost::asio;
using asio::ip::tcp;

// ---- The shared secret --------------------------------------------------------------------------------

Result<std::string> ReadSecretFile(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) {
    return NotFound("--secret-file " + Quote(path) + ": " + std::strerror(errno) +
                    "; make one with: head -c 32 /dev/urandom | base64 > " + path + "; chmod 600 " + path);
  }
  if (st.st_mode & 077) {
    char mode[8];
    std::snprintf(mode, sizeof mode, "%03o", static_cast<unsigned>(st.st_mode & 0777));
    return InvalidArgument("--secret-file " + Quote(path) + " is readable by others (mode " + mode +
                           "); run: chmod 600 " + path);
  }
  std::ifstream in(path);
  std::string line;
  if (!in || !std::getline(in, line)) return IoError("--secret-file " + Quote(path) + ": cannot read it");
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ' || line.back() == '\t')) line.pop_back();
  if (line.size() < 16) {
    return InvalidArgument("--secret-file " + Quote(path) + ": the secret is " + std::to_string(line.size()) +
                           " bytes; use at least 16 (e.g. head -c 32 /dev/urandom | base64 > " + path + ")");
  }
  return line;
}

Result<std::unique_ptr<tcp::acceptor>> Listen(asio::io_context& io, const std::string& listen, bool have_secret,
                                              bool insecure, const std::string& what) {
  const auto colon = listen.rfind(':');
  if (colon == std::string::npos) return InvalidArgument("--listen " + Quote(listen) + " needs IP:PORT");
  char* end = nullptr;
  const long port = std::strtol(listen.c_str() + colon + 1, &end, 10);
  if (colon + 1 == listen.size() || *end != '\0' || port < 0 || port > 65535) {
    return InvalidArgument("--listen " + Quote(listen) + ": the port must be 0..65535");
  }
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(listen.substr(0, colon), ec);
  if (ec) return InvalidArgument("--listen " + Quote(listen) + ": " + ec.message() + " (give an IP address)");
  if (!address.is_loopback() && !have_secret && !insecure) {
    return InvalidArgument("--listen " + listen + " reaches other hosts, and without --secret-file anyone there could " +
                           what + "; give --secret-file F (the same file on every host), or --insecure on a trusted network");
  }
  auto acceptor = std::make_unique<tcp::acceptor>(io);
  const tcp::endpoint ep(address, static_cast<unsigned short>(port));
  acceptor->open(ep.protocol(), ec);
  if (!ec) acceptor->set_option(tcp::acceptor::reuse_address(true), ec);
  if (!ec) acceptor->bind(ep, ec);
  if (!ec) acceptor->listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return IoError("cannot listen on " + listen + ": " + ec.message() + "; pick another --listen");
  return acceptor;
}

namespace {

constexpr int kHandshakeMs = 10000;

bool Is(const Header& h, MsgType t) { return h.type == static_cast<uint32_t>(t); }

HandshakeOptions ForHandshake(const ConnOptions& o, const std::string& peer) {
  return {o.role, o.name, o.secret, peer, o.log};
}

}  // namespace

// ---- Connection ---------------------------------------------------------------------------------------

Connection::Connection(tcp::socket socket, ConnOptions options, std::string peer, Handshake::Side side)
    : socket_(std::move(socket)),
      timer_(socket_.get_executor()),
      options_(std::move(options)),
      peer_(std::move(peer)),
      reader_(options_.max_record),
      buf_(1 << 16),
      handshake_(side, ForHandshake(options_, peer_)) {}

std::shared_ptr<Connection> Connection::Accepted(tcp::socket socket, ConnOptions options) {
  boost::system::error_code ec;
  auto ep = socket.remote_endpoint(ec);
  std::string peer = ec ? "?" : ep.address().to_string() + ":" + std::to_string(ep.port());
  socket.set_option(tcp::no_delay(true), ec);
  return std::shared_ptr<Connection>(
      new Connection(std::move(socket), std::move(options), std::move(peer), Handshake::Side::kServer));
}

std::shared_ptr<Connection> Connection::Outgoing(asio::io_context& io, ConnOptions options) {
  return std::shared_ptr<Connection>(new Connection(tcp::socket(io), std::move(options), "", Handshake::Side::kClient));
}

void Connection::Log(const std::string& text) const {
  if (options_.log) options_.log(text);
}

void Connection::Start() {
  auto self = shared_from_this();
  timer_.expires_after(std::chrono::milliseconds(kHandshakeMs));
  timer_.async_wait([this, self](boost::system::error_code ec) {
    if (!ec && !handshake_.done()) Close("no handshake within " + std::to_string(kHandshakeMs) + " ms");
  });
  Read();
}

void Connection::Connect(const std::string& host_port, int timeout_ms) {
  peer_ = host_port;
  handshake_ = Handshake(Handshake::Side::kClient, ForHandshake(options_, peer_));
  const auto colon = host_port.rfind(':');
  if (colon == std::string::npos) {
    auto self = shared_from_this();
    asio::post(socket_.get_executor(), [this, self] { Close(Quote(peer_) + " is not HOST:PORT"); });
    return;
  }
  auto self = shared_from_this();
  timer_.expires_after(std::chrono::milliseconds(timeout_ms));
  timer_.async_wait([this, self, timeout_ms](boost::system::error_code ec) {
    if (!ec && !handshake_.done()) Close("no connection and handshake within " + std::to_string(timeout_ms) + " ms");
  });
  auto resolver = std::make_shared<tcp::resolver>(socket_.get_executor());
  resolver->async_resolve(
      host_port.substr(0, colon), host_port.substr(colon + 1),
      [this, self, resolver](boost::system::error_code ec, tcp::resolver::results_type results) {
        if (closed_) return;
        if (ec) return Close("resolve: " + ec.message());
        asio::async_connect(socket_, results, [this, self](boost::system::error_code ec, const tcp::endpoint&) {
          if (closed_) return;
          if (ec) return Close("connect: " + ec.message());
          boost::system::error_code ignored;
          socket_.set_option(tcp::no_delay(true), ignored);
          Send(handshake_.Opening());  // no version agreed yet: sent as encoded
          Read();
        });
      });
}

void Connection::Read() {
  auto self = shared_from_this();
  socket_.async_read_some(asio::buffer(buf_), [this, self](boost::system::error_code ec, size_t n) {
    if (closed_) return;
    if (ec == asio::error::eof) {
      // The peer is done sending; what we still write goes out, and the socket closes with the
      // last reference.
      Finish("end of stream");
      return;
    }
    if (ec) return Close(ec.message());
    size_t used = 0;
    while (used < n && !closing_ && !closed_) {
      used += reader_.Feed(buf_.data() + used, n - used);
      if (!reader_.status().ok()) return Reject(WireError::kBadFrame, 0, reader_.status().message());
      if (reader_.has_record()) Handle(reader_.TakeRecord());
    }
    if (!closing_ && !closed_) Read();
  });
}

void Connection::Handle(const std::vector<uint8_t>& record) {
  Decoder d(record.data(), record.size());
  Header h;
  if (!DecodeHeader(&d, &h)) return Reject(WireError::kBadMagic, 0, d.status().message());
  if (!handshake_.done()) return Advance(h, &d);
  const uint32_t version = handshake_.version();
  if (h.version != version) {
    return Reject(WireError::kVersion, h.request_id,
                  "message of version " + std::to_string(h.version) + " on a connection that agreed on " +
                      std::to_string(version));
  }
  if (version < 2 && h.type >= static_cast<uint32_t>(MsgType::kCacheQuery)) {
    return Reject(WireError::kUnknownType, h.request_id,
                  std::string(MsgTypeName(h.type)) + " needs protocol version 2; this connection agreed on protocol version " +
                      std::to_string(version));
  }
  if (Is(h, MsgType::kAuthBegin)) {
    return Reject(WireError::kAuth, h.request_id,
                  !handshake_.authenticated()
                      ? "this " + options_.role + " runs without a shared secret; drop --secret-file, or restart it with one"
                      : "already authenticated");
  }
  if (on_message) on_message(this, h, &d);
}

void Connection::Advance(const Header& h, Decoder* d) {
  Handshake::Step step = handshake_.Consume(h, d);
  for (auto& body : step.out) Send(std::move(body));
  switch (step.kind) {
    case Handshake::Step::Kind::kContinue:
      return;
    case Handshake::Step::Kind::kDone:
      timer_.cancel();
      if (on_ready) on_ready(this);
      return;
    case Handshake::Step::Kind::kRefuse:
      return Reject(step.error, step.request_id, step.reason.message());
    case Handshake::Step::Kind::kClose:
      return Close(step.reason.message());
  }
}

void Connection::Send(std::vector<uint8_t> body) {
  if (closed_ || closing_) return;
  if (handshake_.version() != 0) StampVersion(&body, handshake_.version());
  SendRecord(std::make_shared<const std::vector<uint8_t>>(FrameRecord(body)));
}

void Connection::SendRecord(Record record) {
  if (closed_ || closing_) return;
  queued_ += record->size();
  if (queued_ > options_.max_queued_bytes) {
    Close("the peer does not read: more than " + std::to_string(options_.max_queued_bytes >> 20) + " MiB queued");
    return;
  }
  out_.push_back(std::move(record));
  Write();
}

void Connection::Write() {
  if (out_.empty() || !socket_.is_open() || writing_) return;
  // Everything queued goes out in one gathered write (a broadcast to many peers queues many
  // small records; one system call each would dominate).
  writing_ = true;
  const size_t n = std::min<size_t>(out_.size(), 64);
  std::vector<asio::const_buffer> bufs;
  bufs.reserve(n);
  for (size_t i = 0; i < n; ++i) bufs.push_back(asio::buffer(*out_[i]));
  auto self = shared_from_this();
  asio::async_write(socket_, bufs, [this, self, n](boost::system::error_code ec, size_t) {
    writing_ = false;
    if (closed_) return;
    if (ec) return Close("write: " + ec.message());
    for (size_t i = 0; i < n; ++i) {
      queued_ -= out_.front()->size();
      out_.pop_front();
    }
    if (!out_.empty()) {
      Write();
    } else if (closing_) {
      Close("closed after ERROR");
    }
  });
}

void Connection::Reject(WireError code, uint32_t request_id, const std::string& text) {
  if (closing_ || closed_) return;
  Log("error " + peer_ + ": " + text + " (closing this connection)");
  Send(EncodeError({static_cast<uint32_t>(code), text}, request_id));
  closing_ = true;
  if (out_.empty()) Close("closed after ERROR");
}

void Connection::Close(const std::string& why) {
  if (closed_) return;
  closed_ = true;
  boost::system::error_code ignored;
  timer_.cancel();
  socket_.shutdown(tcp::socket::shutdown_both, ignored);
  socket_.close(ignored);
  Finish(why);
}

void Connection::Finish(const std::string& why) {
  if (notified_) return;
  notified_ = true;
  if (on_close) on_close(this, why);
}

// ---- Client -------------------------------------------------------------------------------------------

Client::~Client() {
  if (fd_ >= 0) ::close(fd_);
}

Status Client::Connect(const std::string& hostport, int timeout_ms) {
  timeout_ms_ = timeout_ms;
  const auto colon = hostport.rfind(':');
  if (colon == std::string::npos) return InvalidArgument(Quote(hostport) + " is not HOST:PORT");
  addrinfo hints{}, *res = nullptr;
  hints.ai_socktype = SOCK_STREAM;
  const int rc = getaddrinfo(hostport.substr(0, colon).c_str(), hostport.substr(colon + 1).c_str(), &hints, &res);
  if (rc != 0) return NotFound(hostport + ": " + gai_strerror(rc));
  Status st = IoError(hostport + ": no address");
  for (addrinfo* a = res; a; a = a->ai_next) {
    fd_ = ::socket(a->ai_family, a->ai_socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, a->ai_protocol);
    if (fd_ < 0) continue;
    int err = 0;
    if (::connect(fd_, a->ai_addr, a->ai_addrlen) != 0) {
      err = errno;
      if (err == EINPROGRESS) {
        pollfd p{fd_, POLLOUT, 0};
        const int r = ::poll(&p, 1, timeout_ms);
        socklen_t len = sizeof err;
        if (r == 0) err = ETIMEDOUT;
        else if (r < 0 || getsockopt(fd_, SOL_SOCKET, SO_ERROR, &err, &len) != 0) err = errno;
      }
    }
    if (err == 0) {
      ::fcntl(fd_, F_SETFL, ::fcntl(fd_, F_GETFL) & ~O_NONBLOCK);
      st = Status::Ok();
      break;
    }
    st = IoError(hostport + ": connect: " + std::strerror(err));
    ::close(fd_);
    fd_ = -1;
  }
  freeaddrinfo(res);
  if (st.ok()) {
    int one = 1;
    setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
  }
  return st;
}

Status Client::Open(const std::string& host_port, const std::string& role, const std::string& secret, int timeout_ms,
                    int wake_fd, bool* woken) {
  bool ignored = false;
  if (!woken) woken = &ignored;
  *woken = false;
  SHASTRA_RETURN_IF_ERROR(Connect(host_port, timeout_ms));
  Handshake handshake(Handshake::Side::kClient, {role, role + ":" + std::to_string(::getpid()), secret, host_port, {}});
  SHASTRA_RETURN_IF_ERROR(Send(handshake.Opening()));
  while (true) {
    auto reply = Receive(wake_fd, woken);
    if (!reply.ok()) return reply.status();
    Decoder d(reply->data(), reply->size());
    Header h;
    if (!DecodeHeader(&d, &h)) return d.status();
    Handshake::Step step = handshake.Consume(h, &d);
    version_ = handshake.version();
    for (auto& body : step.out) SHASTRA_RETURN_IF_ERROR(Send(std::move(body)));
    // A refusal is returned, not answered: the tools report it and close.
    if (step.kind != Handshake::Step::Kind::kContinue) return step.reason;
  }
}

Status Client::Send(std::vector<uint8_t> body) {
  if (fd_ < 0) return IoError("not connected");
  if (version_ != 0) StampVersion(&body, version_);
  const auto rec = FrameRecord(body);
  size_t off = 0;
  while (off < rec.size()) {
    const ssize_t n = ::send(fd_, rec.data() + off, rec.size() - off, MSG_NOSIGNAL);
    if (n <= 0) return IoError(std::string("send: ") + std::strerror(errno));
    off += static_cast<size_t>(n);
  }
  return Status::Ok();
}

Result<std::vector<uint8_t>> Client::Receive(int wake_fd, bool* woken) {
  bool ignored = false;
  if (!woken) woken = &ignored;
  *woken = false;
  if (fd_ < 0) return IoError("not connected");
  RecordReader reader;
  uint8_t buf[1 << 16];
  while (true) {
    if (pending_off_ < pending_.size()) {
      pending_off_ += reader.Feed(pending_.data() + pending_off_, pending_.size() - pending_off_);
      if (!reader.status().ok()) return reader.status();
      if (reader.has_record()) return reader.TakeRecord();
      continue;
    }
    pollfd p[2] = {{fd_, POLLIN, 0}, {wake_fd, POLLIN, 0}};
    const int r = ::poll(p, wake_fd >= 0 ? 2 : 1, timeout_ms_);
    if (r == 0) {
      return IoError("no answer for " + std::to_string(timeout_ms_) +
                     " ms; the peer may be busy or stopped: raise --timeout, or see its log");
    }
    if (r < 0) return IoError(std::string("poll: ") + std::strerror(errno));
    if (wake_fd >= 0 && (p[1].revents & POLLIN) && !(p[0].revents & POLLIN)) {
      *woken = true;
      return IoError("the wait was ended early");
    }
    const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
    if (n == 0) return IoError("connection closed by the peer (its log says why)");
    if (n < 0) return IoError(std::string("recv: ") + std::strerror(errno));
    pending_.assign(buf, buf + n);
    pending_off_ = 0;
  }
}

Result<std::vector<uint8_t>> Client::Call(std::vector<uint8_t> body) {
  SHASTRA_RETURN_IF_ERROR(Send(std::move(body)));
  auto reply = Receive();
  if (!reply.ok()) return reply.status();
  Decoder d(reply->data(), reply->size());
  Header h;
  if (!DecodeHeader(&d, &h)) return d.status();
  if (Is(h, MsgType::kError)) return IoError(ErrorText(&d));
  return reply;
}

}  // namespace shastra::xdr
