#include "xdr/conn.h"

#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <openssl/crypto.h>
#include <openssl/hmac.h>
#include <openssl/rand.h>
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
#include <optional>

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

Digest RandomNonce() {
  Digest d{};
  if (RAND_bytes(d.data(), static_cast<int>(d.size())) != 1) {
    // RAND_bytes fails only without an entropy source; /dev/urandom is the fallback. A predictable
    // nonce would make every handshake replayable, so without either there is no going on.
    std::ifstream u("/dev/urandom", std::ios::binary);
    if (!u.read(reinterpret_cast<char*>(d.data()), static_cast<std::streamsize>(d.size()))) {
      std::fprintf(stderr, "shastra: fatal: no source of random numbers (OpenSSL RAND_bytes and /dev/urandom failed)\n");
      std::abort();
    }
  }
  return d;
}

Digest Hmac(const std::string& secret, const char* label, const Digest& a, const Digest& b) {
  std::vector<uint8_t> msg(label, label + std::strlen(label));
  msg.insert(msg.end(), a.begin(), a.end());
  msg.insert(msg.end(), b.begin(), b.end());
  Digest out{};
  unsigned int len = 0;
  HMAC(EVP_sha256(), secret.data(), static_cast<int>(secret.size()), msg.data(), msg.size(), out.data(), &len);
  return out;
}

bool SameDigest(const Digest& a, const Digest& b) { return CRYPTO_memcmp(a.data(), b.data(), a.size()) == 0; }

std::string ErrorText(Decoder* d) {
  Error e;
  if (!DecodeError(d, &e)) return "malformed ERROR message";
  return "ERROR " + std::to_string(e.code) + ": " + e.text;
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

constexpr const char* kServerLabel = "shastra server";
constexpr const char* kClientLabel = "shastra client";
constexpr int kHandshakeMs = 10000;

bool Is(const Header& h, MsgType t) { return h.type == static_cast<uint32_t>(t); }

}  // namespace

// ---- Connection ---------------------------------------------------------------------------------------

Connection::Connection(tcp::socket socket, ConnOptions options, bool outgoing)
    : socket_(std::move(socket)),
      timer_(socket_.get_executor()),
      options_(std::move(options)),
      outgoing_(outgoing),
      reader_(options_.max_record),
      buf_(1 << 16) {}

std::shared_ptr<Connection> Connection::Accepted(tcp::socket socket, ConnOptions options) {
  auto c = std::shared_ptr<Connection>(new Connection(std::move(socket), std::move(options), false));
  boost::system::error_code ec;
  auto ep = c->socket_.remote_endpoint(ec);
  c->peer_ = ec ? "?" : ep.address().to_string() + ":" + std::to_string(ep.port());
  c->socket_.set_option(tcp::no_delay(true), ec);
  return c;
}

std::shared_ptr<Connection> Connection::Outgoing(asio::io_context& io, ConnOptions options) {
  return std::shared_ptr<Connection>(new Connection(tcp::socket(io), std::move(options), true));
}

void Connection::Log(const std::string& text) const {
  if (options_.log) options_.log(text);
}

void Connection::Start() {
  auto self = shared_from_this();
  timer_.expires_after(std::chrono::milliseconds(kHandshakeMs));
  timer_.async_wait([this, self](boost::system::error_code ec) {
    if (!ec && state_ != State::kReady) Close("no handshake within " + std::to_string(kHandshakeMs) + " ms");
  });
  Read();
}

void Connection::Connect(const std::string& host_port, int timeout_ms) {
  peer_ = host_port;
  const auto colon = host_port.rfind(':');
  if (colon == std::string::npos) {
    auto self = shared_from_this();
    asio::post(socket_.get_executor(), [this, self] { Close(Quote(peer_) + " is not HOST:PORT"); });
    return;
  }
  auto self = shared_from_this();
  timer_.expires_after(std::chrono::milliseconds(timeout_ms));
  timer_.async_wait([this, self, timeout_ms](boost::system::error_code ec) {
    if (!ec && state_ != State::kReady) Close("no connection and handshake within " + std::to_string(timeout_ms) + " ms");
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
          Hello hello;
          hello.role = options_.role;
          hello.name = options_.name;
          Send(EncodeHello(hello, 0));  // no version agreed yet: sent as encoded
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
  if (state_ != State::kReady) return Handshake(h, &d);
  if (h.version != version_) {
    return Reject(WireError::kVersion, h.request_id,
                  "message of version " + std::to_string(h.version) + " on a connection that agreed on " +
                      std::to_string(version_));
  }
  if (version_ < 2 && h.type >= static_cast<uint32_t>(MsgType::kCacheQuery)) {
    return Reject(WireError::kUnknownType, h.request_id,
                  std::string(MsgTypeName(h.type)) + " needs protocol version 2; this connection agreed on protocol version " +
                      std::to_string(version_));
  }
  if (Is(h, MsgType::kAuthBegin)) {
    return Reject(WireError::kAuth, h.request_id,
                  options_.secret.empty()
                      ? "this " + options_.role + " runs without a shared secret; drop --secret-file, or restart it with one"
                      : "already authenticated");
  }
  if (on_message) on_message(this, h, &d);
}

void Connection::Handshake(const Header& h, Decoder* d) {
  if (Is(h, MsgType::kError)) return Close(ErrorText(d));
  switch (state_) {
    case State::kHello: {
      if (!Is(h, MsgType::kHello)) {
        return Reject(WireError::kUnexpected, h.request_id,
                      std::string("the first message must be HELLO, got ") + MsgTypeName(h.type));
      }
      Hello hello;
      if (!DecodeHello(d, &hello)) return Reject(WireError::kMalformed, h.request_id, d->status().message());
      peer_role_ = hello.role;
      peer_name_ = hello.name;
      if (outgoing_) {
        if (hello.max_version < kMinVersion || hello.max_version > kMaxVersion) return Close("bad HELLO reply");
        version_ = hello.max_version;
        if (options_.secret.empty()) return BecomeReady();
        my_nonce_ = RandomNonce();
        state_ = State::kChallenge;
        return Send(EncodeAuthBegin({my_nonce_}, 0));
      }
      const uint32_t v = NegotiateVersion(hello.min_version, hello.max_version, kMinVersion, kMaxVersion);
      if (v == 0) {
        return Reject(WireError::kVersion, h.request_id,
                      "no common protocol version: you speak " + std::to_string(hello.min_version) + ".." +
                          std::to_string(hello.max_version) + ", this " + options_.role + " speaks " +
                          std::to_string(kMinVersion) + ".." + std::to_string(kMaxVersion) + "; upgrade the older side");
      }
      version_ = v;
      Log("hello " + peer_ + " role=" + Quote(hello.role, 32) + " name=" + Quote(hello.name, 64) +
          " version=" + std::to_string(v));
      Hello reply;
      reply.min_version = reply.max_version = v;
      reply.role = options_.role;
      reply.name = options_.name;
      Send(EncodeHello(reply, h.request_id));
      if (options_.secret.empty()) return BecomeReady();
      state_ = State::kAuthBegin;
      return;
    }
    case State::kAuthBegin: {
      if (!Is(h, MsgType::kAuthBegin)) {
        Log("auth refused " + peer_ + ": " + MsgTypeName(h.type) + " before authenticating");
        return Reject(WireError::kAuth, h.request_id,
                      "authentication required: this " + options_.role +
                          " has a shared secret; pass the same --secret-file");
      }
      AuthBegin begin;
      if (!DecodeAuthBegin(d, &begin)) return Reject(WireError::kMalformed, h.request_id, d->status().message());
      their_nonce_ = begin.nonce;
      my_nonce_ = RandomNonce();
      state_ = State::kAuthResponse;
      return Send(EncodeAuthChallenge({my_nonce_, Hmac(options_.secret, kServerLabel, their_nonce_, my_nonce_)},
                                      h.request_id));
    }
    case State::kAuthResponse: {
      AuthResponse r;
      if (!Is(h, MsgType::kAuthResponse) || !DecodeAuthResponse(d, &r)) {
        Log("auth refused " + peer_ + ": " + MsgTypeName(h.type) + " instead of AUTH_RESPONSE");
        return Reject(WireError::kAuth, h.request_id, std::string("expected AUTH_RESPONSE, got ") + MsgTypeName(h.type));
      }
      if (!SameDigest(r.mac, Hmac(options_.secret, kClientLabel, my_nonce_, their_nonce_))) {
        Log("auth refused " + peer_ + ": wrong secret");
        return Reject(WireError::kAuth, h.request_id, "authentication failed: wrong shared secret; use the same --secret-file as this " + options_.role);
      }
      Log("auth ok " + peer_);
      Send(EncodeOk({"authenticated"}, h.request_id, MsgType::kAuthOk));
      return BecomeReady();
    }
    case State::kChallenge: {
      AuthChallenge c;
      if (!Is(h, MsgType::kAuthChallenge) || !DecodeAuthChallenge(d, &c)) return Close("expected AUTH_CHALLENGE");
      if (!SameDigest(c.proof, Hmac(options_.secret, kServerLabel, my_nonce_, c.nonce))) {
        return Close("the server could not prove the shared secret (wrong --secret-file on one side)");
      }
      state_ = State::kAuthOk;
      return Send(EncodeAuthResponse({Hmac(options_.secret, kClientLabel, c.nonce, my_nonce_)}, h.request_id));
    }
    case State::kAuthOk: {
      Ok ok;
      if (!Is(h, MsgType::kAuthOk) || !DecodeOk(d, &ok)) return Close("expected AUTH_OK");
      return BecomeReady();
    }
    case State::kReady:
      return;
  }
}

void Connection::BecomeReady() {
  state_ = State::kReady;
  timer_.cancel();
  if (on_ready) on_ready(this);
}

void Connection::Send(std::vector<uint8_t> body) {
  if (closed_ || closing_) return;
  if (version_ != 0) StampVersion(&body, version_);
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
  Hello hello;
  hello.role = role;
  hello.name = role + ":" + std::to_string(::getpid());
  SHASTRA_RETURN_IF_ERROR(Send(EncodeHello(hello, 0)));
  // Reads the next message, which must be of type `want`, into `body`; `d` is left after its
  // header. ERROR becomes its text.
  std::vector<uint8_t> body;
  std::optional<Decoder> d;
  auto expect = [&](MsgType want) -> Status {
    auto reply = Receive(wake_fd, woken);
    if (!reply.ok()) return reply.status();
    body = std::move(reply.value());
    d.emplace(body.data(), body.size());
    Header h;
    if (!DecodeHeader(&*d, &h)) return d->status();
    if (Is(h, MsgType::kError)) return IoError(ErrorText(&*d));
    if (!Is(h, want)) return Corrupt(std::string("expected ") + MsgTypeName(static_cast<uint32_t>(want)) + ", got " +
                                     MsgTypeName(h.type));
    return Status::Ok();
  };
  SHASTRA_RETURN_IF_ERROR(expect(MsgType::kHello));
  Hello back;
  if (!DecodeHello(&*d, &back) || back.max_version < kMinVersion || back.max_version > kMaxVersion) {
    return Corrupt("bad HELLO reply");
  }
  version_ = back.max_version;
  if (secret.empty()) return Status::Ok();
  if (version_ < 2) {
    return Unsupported(host_port + " speaks only protocol version 1, which has no authentication; upgrade it");
  }
  const Digest mine = RandomNonce();
  SHASTRA_RETURN_IF_ERROR(Send(EncodeAuthBegin({mine}, 0)));
  SHASTRA_RETURN_IF_ERROR(expect(MsgType::kAuthChallenge));
  AuthChallenge c;
  if (!DecodeAuthChallenge(&*d, &c)) return d->status();
  if (!SameDigest(c.proof, Hmac(secret, kServerLabel, mine, c.nonce))) {
    return IoError(host_port + " could not prove the shared secret (a different --secret-file?)");
  }
  SHASTRA_RETURN_IF_ERROR(Send(EncodeAuthResponse({Hmac(secret, kClientLabel, c.nonce, mine)}, 0)));
  return expect(MsgType::kAuthOk);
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
