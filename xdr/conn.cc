#include "xdr/conn.h"

#include <openssl/err.h>
#include <openssl/kdf.h>
#include <openssl/ssl.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/uio.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <array>
#include <fstream>
#include <map>
#include <mutex>

#include <boost/asio/ssl.hpp>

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

// ---- Limits -------------------------------------------------------------------------------------------

namespace {

long EnvNumber(const char* name, long fallback, long min, long max) {
  const char* text = std::getenv(name);
  if (!text || !*text) return fallback;
  char* end = nullptr;
  const long v = std::strtol(text, &end, 10);
  if (*end != '\0' || v < min || v > max) {
    std::fprintf(stderr, "shastra: warning: %s=%s is not a number in %ld..%ld; using %ld\n", name, text, min, max,
                 fallback);
    return fallback;
  }
  return v;
}

}  // namespace

const NetLimits& Limits() {
  static const NetLimits limits = [] {
    NetLimits l;
    l.max_connections = static_cast<uint32_t>(EnvNumber("SHASTRA_MAX_CONNECTIONS", l.max_connections, 1, 1 << 20));
    l.max_per_peer = static_cast<uint32_t>(EnvNumber("SHASTRA_MAX_CONNECTIONS_PER_PEER", l.max_per_peer, 1, 1 << 20));
    l.message_deadline_ms =
        static_cast<int>(EnvNumber("SHASTRA_MESSAGE_DEADLINE_MS", l.message_deadline_ms, 10, 24 * 3600 * 1000));
    return l;
  }();
  return limits;
}

// ---- TLS 1.3 with a key derived from the secret -----------------------------------------------------------

namespace {

using Psk = std::array<uint8_t, 32>;
constexpr unsigned char kPskIdentity[] = "shastra-psk-1";
constexpr unsigned char kTlsAes128GcmSha256[] = {0x13, 0x01};

std::string OpenSslError() {
  const unsigned long e = ERR_get_error();
  ERR_clear_error();
  if (e == 0) return "no detail from OpenSSL";
  char text[256];
  ERR_error_string_n(e, text, sizeof text);
  return text;
}

// HKDF-SHA256 (RFC 5869) over the secret: the TLS key is not the secret the HMAC handshake uses.
Psk DerivePsk(const std::string& secret) {
  static const char kSalt[] = "shastra tls 1.3 psk";
  static const char kInfo[] = "shastra-protocol(5) external psk, version 1";
  Psk out{};
  size_t len = out.size();
  EVP_PKEY_CTX* ctx = EVP_PKEY_CTX_new_id(EVP_PKEY_HKDF, nullptr);
  const bool ok = ctx && EVP_PKEY_derive_init(ctx) > 0 && EVP_PKEY_CTX_set_hkdf_md(ctx, EVP_sha256()) > 0 &&
                  EVP_PKEY_CTX_set1_hkdf_salt(ctx, reinterpret_cast<const unsigned char*>(kSalt), sizeof kSalt - 1) > 0 &&
                  EVP_PKEY_CTX_set1_hkdf_key(ctx, reinterpret_cast<const unsigned char*>(secret.data()),
                                             static_cast<int>(secret.size())) > 0 &&
                  EVP_PKEY_CTX_add1_hkdf_info(ctx, reinterpret_cast<const unsigned char*>(kInfo), sizeof kInfo - 1) > 0 &&
                  EVP_PKEY_derive(ctx, out.data(), &len) > 0 && len == out.size();
  EVP_PKEY_CTX_free(ctx);
  if (!ok) {
    // Without HKDF there is no key, and a connection without one must not fall back to plaintext.
    std::fprintf(stderr, "shastra: fatal: cannot derive the TLS key (OpenSSL HKDF: %s)\n", OpenSslError().c_str());
    std::abort();
  }
  return out;
}

// The external PSK as a TLS 1.3 session (SSL_CTX app data: the Psk).
SSL_SESSION* PskSession(SSL* ssl) {
  const auto* key = static_cast<const Psk*>(SSL_CTX_get_app_data(SSL_get_SSL_CTX(ssl)));
  const SSL_CIPHER* cipher = SSL_CIPHER_find(ssl, kTlsAes128GcmSha256);
  SSL_SESSION* s = cipher ? SSL_SESSION_new() : nullptr;
  if (s && SSL_SESSION_set1_master_key(s, key->data(), key->size()) == 1 && SSL_SESSION_set_cipher(s, cipher) == 1 &&
      SSL_SESSION_set_protocol_version(s, TLS1_3_VERSION) == 1) {
    return s;
  }
  SSL_SESSION_free(s);
  return nullptr;
}

int UsePsk(SSL* ssl, const EVP_MD* md, const unsigned char** id, size_t* id_len, SSL_SESSION** session) {
  SSL_SESSION* s = PskSession(ssl);
  if (!s) return 0;
  if (md && md != SSL_CIPHER_get_handshake_digest(SSL_SESSION_get0_cipher(s))) {
    SSL_SESSION_free(s);  // another hash was chosen: this PSK does not fit it
    *session = nullptr;
    return 1;
  }
  *id = kPskIdentity;
  *id_len = sizeof kPskIdentity - 1;
  *session = s;
  return 1;
}

int FindPsk(SSL* ssl, const unsigned char* id, size_t id_len, SSL_SESSION** session) {
  *session = nullptr;
  if (id_len != sizeof kPskIdentity - 1 || std::memcmp(id, kPskIdentity, id_len) != 0) return 1;
  *session = PskSession(ssl);
  return *session ? 1 : 0;
}

struct TlsContext {
  explicit TlsContext(const std::string& secret) : psk(DerivePsk(secret)), asio(asio::ssl::context::tls) {
    SSL_CTX* ctx = asio.native_handle();
    SSL_CTX_set_min_proto_version(ctx, TLS1_3_VERSION);
    SSL_CTX_set_ciphersuites(ctx, "TLS_AES_128_GCM_SHA256");
    SSL_CTX_set_num_tickets(ctx, 0);  // nothing to resume: every connection uses the PSK
    SSL_CTX_set_app_data(ctx, &psk);
    SSL_CTX_set_psk_use_session_callback(ctx, UsePsk);
    SSL_CTX_set_psk_find_session_callback(ctx, FindPsk);
  }
  Psk psk;
  asio::ssl::context asio;
};

// One context per secret for the process (daemons, clients and tests share them). Never freed:
// OpenSSL's own atexit clean-up runs before static destructors would, and an SSL_CTX freed after
// it crashes the exit.
std::shared_ptr<TlsContext> TlsContextFor(const std::string& secret) {
  static std::mutex mu;  // guards contexts: Clients open from many threads (the render coordinator)
  static auto* contexts = new std::map<Psk, std::shared_ptr<TlsContext>>;
  const Psk psk = DerivePsk(secret);
  std::lock_guard<std::mutex> lock(mu);
  auto& c = (*contexts)[psk];
  if (!c) c = std::make_shared<TlsContext>(secret);
  return c;
}

std::string TlsFailure(const std::string& peer, const std::string& detail) {
  return "TLS handshake with " + peer + " failed: one side could not prove the shared secret (" + detail +
         "); give both sides the same --secret-file (a peer without one speaks plaintext)";
}

}  // namespace

Result<HostPort> SplitHostPort(const std::string& text, const std::string& what) {
  const std::string example = " (e.g. 127.0.0.1:7207, myhost:7207 or [::1]:7207)";
  HostPort out;
  size_t colon = std::string::npos;
  if (!text.empty() && text[0] == '[') {
    const size_t close = text.find(']');
    if (close == std::string::npos || close + 1 >= text.size() || text[close + 1] != ':') {
      return InvalidArgument(what + " " + Quote(text) + " needs [IPv6]:PORT" + example);
    }
    out.host = text.substr(1, close - 1);
    colon = close + 1;
  } else {
    colon = text.rfind(':');
    if (colon == std::string::npos) return InvalidArgument(what + " " + Quote(text) + " needs HOST:PORT" + example);
    out.host = text.substr(0, colon);
    if (out.host.find(':') != std::string::npos) {
      return InvalidArgument(what + " " + Quote(text) + ": an IPv6 address goes in brackets: [" + out.host +
                             "]:" + text.substr(colon + 1));
    }
  }
  out.port = text.substr(colon + 1);
  if (out.host.empty()) return InvalidArgument(what + " " + Quote(text) + " names no host" + example);
  if (out.port.empty() || out.port.size() > 5 ||
      out.port.find_first_not_of("0123456789") != std::string::npos) {
    return InvalidArgument(what + " " + Quote(text) + ": the port must be a number 0..65535" + example);
  }
  return out;
}

std::string JoinHostPort(const std::string& host, unsigned port) {
  const bool v6 = host.find(':') != std::string::npos;
  return (v6 ? "[" + host + "]" : host) + ":" + std::to_string(port);
}

Result<std::unique_ptr<tcp::acceptor>> Listen(asio::io_context& io, const std::string& listen, bool have_secret,
                                              bool insecure, const std::string& what) {
  auto split = SplitHostPort(listen, "--listen");
  if (!split.ok()) return split.status();
  const long port = std::strtol(split.value().port.c_str(), nullptr, 10);
  if (port > 65535) return InvalidArgument("--listen " + Quote(listen) + ": the port must be 0..65535");
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(split.value().host, ec);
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
constexpr uint8_t kTlsHandshakeRecord = 0x16;  // the first byte a TLS client sends

bool Is(const Header& h, MsgType t) { return h.type == static_cast<uint32_t>(t); }

HandshakeOptions ForHandshake(const ConnOptions& o, const std::string& peer) {
  return {o.role, o.name, o.secret, peer, o.log};
}

// A record-size refusal before the handshake is done says why the limit is so small.
std::string FrameError(const Status& st, bool handshake_done) {
  if (handshake_done || st.code() != Code::kTooLarge) return st.message();
  return st.message() + " before the handshake is done (HELLO and authentication first)";
}

}  // namespace

// ---- Connection ---------------------------------------------------------------------------------------

struct Connection::Tls {
  Tls(tcp::socket& socket, std::shared_ptr<TlsContext> c) : context(std::move(c)), stream(socket, context->asio) {}
  std::shared_ptr<TlsContext> context;
  asio::ssl::stream<tcp::socket&> stream;
  std::vector<uint8_t> gather;  // queued records copied into one buffer: one TLS record, not 64
};

Connection::Connection(tcp::socket socket, ConnOptions options, std::string peer, Handshake::Side side)
    : socket_(std::move(socket)),
      timer_(socket_.get_executor()),
      progress_(socket_.get_executor()),
      options_(std::move(options)),
      peer_(std::move(peer)),
      reader_(kPreAuthMaxRecord),
      buf_(1 << 16),
      handshake_(side, ForHandshake(options_, peer_)) {}

Connection::~Connection() = default;

std::shared_ptr<Connection> Connection::Accepted(tcp::socket socket, ConnOptions options) {
  boost::system::error_code ec;
  auto ep = socket.remote_endpoint(ec);
  std::string peer = ec ? "?" : JoinHostPort(ep.address().to_string(), ep.port());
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
  if (options_.secret.empty()) return Read();
  Sniff();
}

void Connection::Sniff() {
  auto self = shared_from_this();
  socket_.async_receive(asio::buffer(buf_.data(), 1), tcp::socket::message_peek,
                        [this, self](boost::system::error_code ec, size_t n) {
                          if (closed_) return;
                          if (ec == asio::error::eof) return Finish("end of stream");
                          if (ec) return Close(ec.message());
                          if (n == 1 && buf_[0] == kTlsHandshakeRecord) return StartTls(true, [this] { Read(); });
                          // A plaintext SHASTRA peer (an old tool, or no --secret-file): its HELLO is
                          // answered, everything after it refused (Handle), and nothing is trusted.
                          plaintext_refused_ = true;
                          Read();
                        });
}

void Connection::StartTls(bool server, std::function<void()> then) {
  tls_ = std::make_unique<Tls>(socket_, TlsContextFor(options_.secret));
  auto self = shared_from_this();
  tls_->stream.async_handshake(server ? asio::ssl::stream_base::server : asio::ssl::stream_base::client,
                               [this, self, then = std::move(then)](boost::system::error_code ec) {
                                 if (closed_) return;
                                 if (ec) {
                                   Log("auth refused " + peer_ + ": TLS handshake failed (" + ec.message() +
                                       "): a wrong secret, or none");
                                   return Close(TlsFailure(peer_, ec.message()));
                                 }
                                 then();
                               });
}

void Connection::Connect(const std::string& host_port, int timeout_ms) {
  peer_ = host_port;
  handshake_ = Handshake(Handshake::Side::kClient, ForHandshake(options_, peer_));
  auto split = SplitHostPort(host_port, "the address");
  if (!split.ok()) {
    auto self = shared_from_this();
    asio::post(socket_.get_executor(), [this, self, why = split.status().message()] { Close(why); });
    return;
  }
  auto self = shared_from_this();
  timer_.expires_after(std::chrono::milliseconds(timeout_ms));
  timer_.async_wait([this, self, timeout_ms](boost::system::error_code ec) {
    if (!ec && !handshake_.done()) Close("no connection and handshake within " + std::to_string(timeout_ms) + " ms");
  });
  auto resolver = std::make_shared<tcp::resolver>(socket_.get_executor());
  resolver->async_resolve(
      split.value().host, split.value().port,
      [this, self, resolver](boost::system::error_code ec, tcp::resolver::results_type results) {
        if (closed_) return;
        if (ec) return Close("resolve: " + ec.message());
        asio::async_connect(socket_, results, [this, self](boost::system::error_code ec, const tcp::endpoint&) {
          if (closed_) return;
          if (ec) return Close("connect: " + ec.message());
          boost::system::error_code ignored;
          socket_.set_option(tcp::no_delay(true), ignored);
          auto hello = [this] {
            Send(handshake_.Opening());  // no version agreed yet: sent as encoded
            Read();
          };
          if (options_.secret.empty()) return hello();
          StartTls(false, hello);
        });
      });
}

void Connection::ReadSome(IoFn fn) {
  if (tls_) return tls_->stream.async_read_some(asio::buffer(buf_), std::move(fn));
  socket_.async_read_some(asio::buffer(buf_), std::move(fn));
}

void Connection::WriteSome(size_t n, IoFn fn) {
  if (tls_) {
    tls_->gather.clear();
    for (size_t i = 0; i < n; ++i) tls_->gather.insert(tls_->gather.end(), out_[i]->begin(), out_[i]->end());
    return asio::async_write(tls_->stream, asio::buffer(tls_->gather), std::move(fn));
  }
  std::vector<asio::const_buffer> bufs;
  bufs.reserve(n);
  for (size_t i = 0; i < n; ++i) bufs.push_back(asio::buffer(*out_[i]));
  asio::async_write(socket_, bufs, std::move(fn));
}

void Connection::WatchProgress() {
  if (!reader_.in_record()) {
    if (progress_armed_) progress_.cancel();
    progress_armed_ = false;
    return;
  }
  if (progress_armed_) return;  // the deadline runs from the message's first byte, not the last read
  progress_armed_ = true;
  const uint64_t gen = ++progress_gen_;
  const int ms = options_.message_deadline_ms;
  progress_.expires_after(std::chrono::milliseconds(ms));
  auto self = shared_from_this();
  progress_.async_wait([this, self, gen, ms](boost::system::error_code ec) {
    if (ec || gen != progress_gen_ || !progress_armed_ || closed_) return;
    Reject(WireError::kBadFrame, 0,
           "a message was not complete " + std::to_string(ms) +
               " ms after its first byte (--message-deadline-ms); send each message whole");
  });
}

void Connection::Read() {
  auto self = shared_from_this();
  ReadSome([this, self](boost::system::error_code ec, size_t n) {
    if (closed_) return;
    if (ec == asio::error::eof || ec == asio::ssl::error::stream_truncated) {
      // The peer is done sending; what we still write goes out, and the socket closes with the
      // last reference.
      Finish("end of stream");
      return;
    }
    if (ec) return Close(ec.message());
    size_t used = 0;
    while (used < n && !closing_ && !closed_) {
      reader_.set_max_record(handshake_.MaxRecord(options_.max_record));
      used += reader_.Feed(buf_.data() + used, n - used);
      if (!reader_.status().ok()) {
        return Reject(WireError::kBadFrame, 0, FrameError(reader_.status(), handshake_.done()));
      }
      if (reader_.has_record()) Handle(reader_.TakeRecord());
    }
    if (closing_ || closed_) return;
    WatchProgress();
    Read();
  });
}

void Connection::Handle(const std::vector<uint8_t>& record) {
  Decoder d(record.data(), record.size());
  Header h;
  if (!DecodeHeader(&d, &h)) return Reject(WireError::kBadMagic, 0, d.status().message());
  if (plaintext_refused_ && handshake_.version() != 0) {
    return Reject(WireError::kAuth, h.request_id,
                  "authentication required: this " + options_.role +
                      " has a shared secret and speaks only TLS; pass the same --secret-file");
  }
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
  auto self = shared_from_this();
  WriteSome(n, [this, self, n](boost::system::error_code ec, size_t) {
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
  progress_.cancel();
  socket_.shutdown(tcp::socket::shutdown_both, ignored);
  socket_.close(ignored);
  Finish(why);
}

void Connection::Finish(const std::string& why) {
  if (notified_) return;
  notified_ = true;
  slot_.reset();  // no longer counted against the daemon's connection limits
  progress_armed_ = false;
  progress_.cancel();
  timer_.cancel();  // its wait holds a reference: the socket would stay open until it fired
  if (on_close) on_close(this, why);
}

// ---- AcceptLoop -----------------------------------------------------------------------------------------

// The count of one daemon's open connections. A connection holds a slot (a shared_ptr whose
// deleter gives it back) from its acceptance to its close.
struct AcceptState : std::enable_shared_from_this<AcceptState> {
  AcceptState(tcp::acceptor* a, ConnOptions o, ServeFn s, const NetLimits& l)
      : acceptor(a), options(std::move(o)), serve(std::move(s)), limits(l), backoff(a->get_executor()) {}

  void Next() {
    auto self = shared_from_this();
    acceptor->async_accept([this, self](boost::system::error_code ec, tcp::socket socket) {
      if (ec == asio::error::operation_aborted || !acceptor->is_open()) return;
      if (ec) return Backoff(ec);
      failing = false;
      Admit(std::move(socket));
      Next();
    });
  }

  // Out of file descriptors (or another failure): the listening socket stays readable, so trying
  // again at once would spin. One log line when it starts failing; a timer, then the next try.
  void Backoff(const boost::system::error_code& ec) {
    if (!failing && options.log) {
      options.log("accept failed: " + ec.message() + "; retrying every " + std::to_string(limits.accept_backoff_ms) +
                  " ms (raise ulimit -n, or lower --max-connections below it)");
    }
    failing = true;
    auto self = shared_from_this();
    backoff.expires_after(std::chrono::milliseconds(limits.accept_backoff_ms));
    backoff.async_wait([this, self](boost::system::error_code e) {
      if (!e && acceptor->is_open()) Next();
    });
  }

  void Admit(tcp::socket socket) {
    boost::system::error_code ec;
    const auto ep = socket.remote_endpoint(ec);
    const std::string address = ec ? "?" : ep.address().to_string();
    auto c = Connection::Accepted(std::move(socket), options);
    std::string refusal;
    {
      std::lock_guard<std::mutex> lock(mu);
      if (open >= limits.max_connections) {
        refusal = "too many connections: this " + options.role + " has " + std::to_string(open) +
                  " open (--max-connections " + std::to_string(limits.max_connections) + "); try again later";
      } else if (per_peer[address] >= limits.max_per_peer) {
        refusal = "too many connections from " + address + ": " + std::to_string(per_peer[address]) +
                  " open (--max-connections-per-peer " + std::to_string(limits.max_per_peer) +
                  "); close some first";
      } else {
        ++open;
        ++per_peer[address];
      }
    }
    if (!refusal.empty()) return c->Reject(WireError::kRefused, 0, refusal);  // its one log line
    auto self = shared_from_this();
    c->slot_ = std::shared_ptr<void>(static_cast<void*>(this), [self, address](void*) { self->Release(address); });
    serve(c);
  }

  void Release(const std::string& address) {
    std::lock_guard<std::mutex> lock(mu);
    --open;
    if (--per_peer[address] == 0) per_peer.erase(address);
  }

  tcp::acceptor* acceptor;
  ConnOptions options;
  ServeFn serve;
  NetLimits limits;
  asio::steady_timer backoff;
  bool failing = false;
  std::mutex mu;  // guards open and per_peer: a connection's last reference may drop on a worker
  uint32_t open = 0;
  std::map<std::string, uint32_t> per_peer;
};

void AcceptLoop(tcp::acceptor* acceptor, ConnOptions options, ServeFn serve, const NetLimits& limits) {
  std::make_shared<AcceptState>(acceptor, std::move(options), std::move(serve), limits)->Next();
}

// ---- Client -------------------------------------------------------------------------------------------

Client::~Client() {
  if (ssl_) SSL_free(ssl_);
  if (fd_ >= 0) ::close(fd_);
}

// SSL_has_pending: decrypted bytes, or raw ones read ahead that poll() would not see.
bool Client::Buffered() const { return pending_off_ < pending_.size() || (ssl_ && SSL_has_pending(ssl_) == 1); }

Status Client::Connect(const std::string& hostport, int timeout_ms) {
  timeout_ms_ = timeout_ms;
  auto split = SplitHostPort(hostport, "the address");
  if (!split.ok()) return split.status();
  addrinfo hints{}, *res = nullptr;
  hints.ai_socktype = SOCK_STREAM;
  const int rc = getaddrinfo(split.value().host.c_str(), split.value().port.c_str(), &hints, &res);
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

Status Client::Wait(short events, Clock::time_point deadline, int wake_fd, bool* woken) {
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - Clock::now()).count();
    if (left <= 0) return IoError("timeout");
    pollfd p[2] = {{fd_, events, 0}, {wake_fd, POLLIN, 0}};
    const int r = ::poll(p, wake_fd >= 0 ? 2 : 1, static_cast<int>(left));
    if (r == 0) return IoError("timeout");
    if (r < 0) {
      if (errno == EINTR) continue;
      return IoError(std::string("poll: ") + std::strerror(errno));
    }
    if (wake_fd >= 0 && (p[1].revents & POLLIN) && !(p[0].revents & (events | POLLHUP | POLLERR))) {
      *woken = true;
      return IoError("the wait was ended early");
    }
    return Status::Ok();
  }
}

// TLS on the non-blocking fd: each OpenSSL call is retried after poll says the socket is ready.
Status Client::StartTls(const std::string& host_port, const std::string& secret) {
  auto context = TlsContextFor(secret);
  tls_context_ = context;
  ssl_ = SSL_new(context->asio.native_handle());
  if (!ssl_ || SSL_set_fd(ssl_, fd_) != 1) return Internal("SSL_new: " + OpenSslError());
  SSL_set_connect_state(ssl_);
  // Many small records (a session's broadcasts) in one read, not a read for each header and body.
  SSL_set_read_ahead(ssl_, 1);
  const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms_);
  bool woken = false;
  while (true) {
    const int r = SSL_do_handshake(ssl_);
    if (r == 1) return Status::Ok();
    const int err = SSL_get_error(ssl_, r);
    if (err != SSL_ERROR_WANT_READ && err != SSL_ERROR_WANT_WRITE) {
      const std::string detail = err == SSL_ERROR_SYSCALL || err == SSL_ERROR_ZERO_RETURN ? "the peer closed the connection"
                                                                                          : OpenSslError();
      return IoError(TlsFailure(host_port, detail));
    }
    Status st = Wait(err == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, deadline, -1, &woken);
    if (!st.ok()) return IoError(TlsFailure(host_port, "no answer within " + std::to_string(timeout_ms_) + " ms"));
  }
}

Status Client::Open(const std::string& host_port, const std::string& role, const std::string& secret, int timeout_ms,
                    int wake_fd, bool* woken) {
  bool ignored = false;
  if (!woken) woken = &ignored;
  *woken = false;
  SHASTRA_RETURN_IF_ERROR(Connect(host_port, timeout_ms));
  if (secret.empty()) {
    ::fcntl(fd_, F_SETFL, ::fcntl(fd_, F_GETFL) & ~O_NONBLOCK);  // plain sends block; reads poll first
  } else {
    SHASTRA_RETURN_IF_ERROR(StartTls(host_port, secret));
  }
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
    if (step.kind == Handshake::Step::Kind::kDone) max_record_ = kDefaultMaxRecord;
    // A refusal is returned, not answered: the tools report it and close.
    if (step.kind != Handshake::Step::Kind::kContinue) return step.reason;
  }
}

Status Client::Send(std::vector<uint8_t> body) {
  if (fd_ < 0) return IoError("not connected");
  if (version_ != 0) StampVersion(&body, version_);
  if (!ssl_) {
    // The record mark and the body from where they lie (one gathered write): a frame-0 request
    // is megabytes of blocks, not copied again behind a 4-byte mark.
    const std::array<uint8_t, 4> head = RecordMark(body.size());
    const size_t total = head.size() + body.size();
    size_t off = 0;
    while (off < total) {
      iovec iov[2];
      size_t n = 0;
      if (off < head.size()) iov[n++] = {const_cast<uint8_t*>(head.data() + off), head.size() - off};
      const size_t in_body = off < head.size() ? 0 : off - head.size();
      if (in_body < body.size()) iov[n++] = {body.data() + in_body, body.size() - in_body};
      msghdr mh{};
      mh.msg_iov = iov;
      mh.msg_iovlen = n;
      const ssize_t sent = ::sendmsg(fd_, &mh, MSG_NOSIGNAL);
      if (sent <= 0) return IoError(std::string("send: ") + std::strerror(errno));
      off += static_cast<size_t>(sent);
    }
    return Status::Ok();
  }
  const auto rec = FrameRecord(body);  // TLS: one record for SSL_write
  const auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms_);
  bool woken = false;
  size_t off = 0;
  while (off < rec.size()) {
    size_t n = 0;
    const int r = SSL_write_ex(ssl_, rec.data() + off, rec.size() - off, &n);
    if (r == 1) {
      off += n;
      continue;
    }
    const int err = SSL_get_error(ssl_, r);
    if (err != SSL_ERROR_WANT_READ && err != SSL_ERROR_WANT_WRITE) return IoError("send (TLS): " + OpenSslError());
    if (!Wait(err == SSL_ERROR_WANT_READ ? POLLIN : POLLOUT, deadline, -1, &woken).ok()) {
      return IoError("send: the peer took nothing for " + std::to_string(timeout_ms_) + " ms");
    }
  }
  return Status::Ok();
}

Result<size_t> Client::ReadSome(uint8_t* buf, size_t size, Clock::time_point deadline, int wake_fd, bool* woken) {
  while (true) {
    if (!ssl_ || SSL_has_pending(ssl_) != 1) SHASTRA_RETURN_IF_ERROR(Wait(POLLIN, deadline, wake_fd, woken));
    if (!ssl_) {
      const ssize_t n = ::recv(fd_, buf, size, 0);
      if (n < 0) return IoError(std::string("recv: ") + std::strerror(errno));
      return static_cast<size_t>(n);
    }
    size_t n = 0;
    const int r = SSL_read_ex(ssl_, buf, size, &n);
    if (r == 1) return n;
    const int err = SSL_get_error(ssl_, r);
    if (err == SSL_ERROR_ZERO_RETURN) return size_t{0};
    if (err == SSL_ERROR_SYSCALL && ERR_peek_error() == 0) return size_t{0};  // closed without close_notify
    if (err == SSL_ERROR_WANT_READ) continue;
    if (err == SSL_ERROR_WANT_WRITE) {
      SHASTRA_RETURN_IF_ERROR(Wait(POLLOUT, deadline, -1, woken));
      continue;
    }
    return IoError("recv (TLS): " + OpenSslError() + "; the stream was altered or the peer broke it");
  }
}

Result<std::vector<uint8_t>> Client::Receive(int wake_fd, bool* woken) {
  bool ignored = false;
  if (!woken) woken = &ignored;
  *woken = false;
  if (fd_ < 0) return IoError("not connected");
  RecordReader reader(max_record_);
  uint8_t buf[1 << 16];
  // The first byte may take timeout_ms; from it, the whole message must arrive within timeout_ms
  // (the deadline is not renewed by each byte of a trickling peer).
  auto deadline = Clock::now() + std::chrono::milliseconds(timeout_ms_);
  bool begun = false;
  while (true) {
    if (pending_off_ < pending_.size()) {
      pending_off_ += reader.Feed(pending_.data() + pending_off_, pending_.size() - pending_off_);
      if (!reader.status().ok()) return reader.status();
      if (reader.has_record()) return reader.TakeRecord();
      if (!begun && reader.in_record()) {
        begun = true;
        deadline = Clock::now() + std::chrono::milliseconds(timeout_ms_);
      }
      continue;
    }
    auto n = ReadSome(buf, sizeof buf, deadline, wake_fd, woken);
    if (!n.ok()) {
      if (n.status().message() != "timeout") return n.status();
      if (begun) {
        return IoError("a message was not complete " + std::to_string(timeout_ms_) +
                       " ms after its first byte; the peer is stuck or too slow: raise --timeout, or see its log");
      }
      return IoError("no answer for " + std::to_string(timeout_ms_) +
                     " ms; the peer may be busy or stopped: raise --timeout, or see its log");
    }
    if (n.value() == 0) return IoError("connection closed by the peer (its log says why)");
    pending_.assign(buf, buf + n.value());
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
