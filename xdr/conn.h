// xdr/conn.h — connections that carry SHASTRA messages: the handshake (HELLO, then the shared-secret
// challenge-response when a secret is set) and framed records, for daemons and for clients.
//
// Connection is the daemons' side: Boost.Asio, one io_context thread owns it (every callback runs
// there), kept alive by shared_from_this while reads or writes are pending. It drives the
// handshake (xdr/handshake.h) as the server (Accepted) or the client (Connect) within a deadline,
// then hands each message to on_message.
// A bad frame, a wrong version or an unauthenticated message gets ERROR and only this connection
// closes. Writes are queued; a peer that lets more than max_queued_bytes pile up is dropped.
//
// Client is the tools' side (shastra render/ls/spawn, the render coordinator): blocking sockets
// with a deadline on every read, and an optional wake-up fd that ends a wait early. It drives the
// same handshake as a client; a server that breaks it gets no ERROR back: Open returns why.
//
// Hostile peers (shastra-protocol(5), "Threat model"), on both sides: until the handshake is done
// a record may be at most kPreAuthMaxRecord bytes; a message, once its first byte arrived, must be
// complete within the message deadline (a peer trickling bytes is dropped); buffers grow with the
// bytes received, never by a length a peer claims. AcceptLoop caps the connections of a daemon.
//
// TLS: with a secret, every connection is TLS 1.3 (OpenSSL) keyed by a PSK derived from the secret
// (HKDF-SHA256), before HELLO; the HMAC handshake then runs inside it. Without a secret the bytes
// on the wire are plain SHASTRA records, exactly as before. A plaintext peer of a server with a
// secret gets its HELLO answered and then "authentication required" (kAuth) for anything else.
#ifndef SHASTRA_XDR_CONN_H_
#define SHASTRA_XDR_CONN_H_

#include <utility>  // before Asio: Boost 1.74's awaitable.hpp needs std::exchange under C++20

#include <boost/asio.hpp>

#include <chrono>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "xdr/handshake.h"
#include "xdr/limits.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

struct ssl_st;  // OpenSSL's SSL

namespace shastra::xdr {

// ---- The shared secret --------------------------------------------------------------------------------
// The file's first line (trailing whitespace dropped); at least 16 bytes; refused when others may
// read it (mode & 077), with the chmod to run. (The HMAC and the nonces are in xdr/handshake.h.)
Result<std::string> ReadSecretFile(const std::string& path);

// ---- Addresses ----------------------------------------------------------------------------------------
// "HOST:PORT", "IP:PORT" or "[IPv6]:PORT" split at the port's colon. An IPv6 address goes in
// brackets ("[::1]:7207"); without them ("::1:7207") it is refused, naming the bracketed form.
// `what` names the text in errors ("--peer"); the port is 1..5 digits, not checked further here.
struct HostPort {
  std::string host;  // without the brackets
  std::string port;
};
Result<HostPort> SplitHostPort(const std::string& text, const std::string& what);
// The inverse: "HOST:PORT", with an IPv6 address (a host that has a ':') in brackets.
std::string JoinHostPort(const std::string& host, unsigned port);

// A listening socket on "IP:PORT" or "[IPv6]:PORT" (port 0: the system picks). An address that reaches other hosts
// is refused without a secret unless `insecure` (kInvalidArgument saying what to do); `what` names
// what others could do with it ("spawn processes as this user").
Result<std::unique_ptr<boost::asio::ip::tcp::acceptor>> Listen(boost::asio::io_context& io, const std::string& listen,
                                                               bool have_secret, bool insecure, const std::string& what);

struct ConnOptions {
  std::string role;        // this side's HELLO role: "renderd", "kernel", "client", ...
  std::string name;        // this side's HELLO name, for the peer's logs
  std::string secret;      // empty: no authentication
  uint32_t max_record = kDefaultMaxRecord;
  size_t max_queued_bytes = size_t{256} << 20;
  int message_deadline_ms = Limits().message_deadline_ms;  // from a message's first byte to its last
  std::function<void(const std::string&)> log;  // one event per call; may be empty
};

class Connection : public std::enable_shared_from_this<Connection> {
 public:
  using MessageFn = std::function<void(Connection*, const Header&, Decoder*)>;
  using ReadyFn = std::function<void(Connection*)>;
  using CloseFn = std::function<void(Connection*, const std::string& why)>;

  // A socket from an acceptor: Start() serves the peer's HELLO (and authentication).
  static std::shared_ptr<Connection> Accepted(boost::asio::ip::tcp::socket socket, ConnOptions options);
  // An outgoing connection: Connect() resolves, connects, says HELLO (and authenticates).
  static std::shared_ptr<Connection> Outgoing(boost::asio::io_context& io, ConnOptions options);
  ~Connection();

  // Set before Start/Connect. on_ready: the handshake is done. on_close: called once, with why.
  MessageFn on_message;
  ReadyFn on_ready;
  CloseFn on_close;

  void Start();
  void Connect(const std::string& host_port, int timeout_ms);
  void Send(std::vector<uint8_t> body);  // stamped with the agreed version; dropped once closed
  // One framed record shared by many connections (a broadcast): no copy per peer. The record
  // must carry this connection's agreed version already.
  using Record = std::shared_ptr<const std::vector<uint8_t>>;
  void SendRecord(Record record);
  // Replies ERROR, then closes this connection (after the ERROR is written).
  void Reject(WireError code, uint32_t request_id, const std::string& text);
  void Close(const std::string& why);

  const std::string& peer() const { return peer_; }            // "address:port"
  const std::string& peer_role() const { return handshake_.peer_role(); }  // from its HELLO
  const std::string& peer_name() const { return handshake_.peer_name(); }
  uint32_t version() const { return handshake_.version(); }
  bool ready() const { return handshake_.done(); }
  bool closed() const { return closed_; }
  bool tls() const { return tls_ != nullptr; }  // TLS 1.3 under the records (a secret is set)
  boost::asio::ip::tcp::socket& socket() { return socket_; }

 private:
  friend struct AcceptState;
  struct Tls;  // the OpenSSL stream over socket_ (conn.cc)
  using IoFn = std::function<void(boost::system::error_code, size_t)>;
  Connection(boost::asio::ip::tcp::socket socket, ConnOptions options, std::string peer, Handshake::Side side);
  void Log(const std::string& text) const;
  void StartTls(bool server, std::function<void()> then);  // TLS handshake, then `then`
  void Sniff();  // a server with a secret: TLS, or a plaintext peer to refuse politely
  void ReadSome(IoFn fn);
  void WriteSome(size_t n, IoFn fn);  // the first n queued records
  void WatchProgress();  // arms or cancels the message deadline after each read
  void Read();
  void Handle(const std::vector<uint8_t>& record);
  void Advance(const Header& h, Decoder* d);  // a message while the handshake runs
  void Write();
  void Finish(const std::string& why);

  boost::asio::ip::tcp::socket socket_;
  boost::asio::steady_timer timer_, progress_;
  std::unique_ptr<Tls> tls_;
  std::shared_ptr<void> slot_;  // this connection's place in its AcceptLoop's count
  uint64_t progress_gen_ = 0;   // which message the progress_ timer watches
  bool progress_armed_ = false;
  bool plaintext_refused_ = false;  // a plaintext peer of a server with a secret
  ConnOptions options_;
  std::string peer_;
  RecordReader reader_;
  std::vector<uint8_t> buf_;
  std::deque<Record> out_;
  size_t queued_ = 0;
  Handshake handshake_;
  bool closing_ = false, closed_ = false, notified_ = false, writing_ = false;
};

// Accepts on `acceptor` until it is closed: each socket becomes Connection::Accepted(options) and
// goes to `serve` (which sets its callbacks and calls Start). Beyond limits.max_connections open, or
// limits.max_per_peer from one address, the new connection gets ERROR kRefused naming the limit
// and is closed (one log line through options.log). A failed accept (EMFILE, ENFILE) is retried
// after limits.accept_backoff_ms on a timer, not at once. Loop thread only.
using ServeFn = std::function<void(const std::shared_ptr<Connection>&)>;
void AcceptLoop(boost::asio::ip::tcp::acceptor* acceptor, ConnOptions options, ServeFn serve,
                const NetLimits& limits = Limits());

class Client {
 public:
  Client() = default;
  ~Client();
  Client(const Client&) = delete;
  Client& operator=(const Client&) = delete;

  // Connects (within timeout_ms) and performs the handshake as `role`; with a secret,
  // authenticates both ways (inside TLS). Every later wait for a message's first byte lasts at
  // most timeout_ms, and a message, once begun, must be complete within timeout_ms of its first
  // byte (a server trickling bytes does not hold the caller).
  Status Open(const std::string& host_port, const std::string& role, const std::string& secret, int timeout_ms,
              int wake_fd = -1, bool* woken = nullptr);
  Status Send(std::vector<uint8_t> body);  // stamped with the agreed version
  // One message body. When wake_fd (>= 0) becomes readable first, *woken is set and an error
  // returned.
  Result<std::vector<uint8_t>> Receive(int wake_fd = -1, bool* woken = nullptr);
  // Sends a request and returns the reply's body; an ERROR reply becomes a Status with its text.
  Result<std::vector<uint8_t>> Call(std::vector<uint8_t> body);
  uint32_t version() const { return version_; }
  uint32_t NextId() { return next_id_++; }
  int fd() const { return fd_; }
  bool Buffered() const;  // bytes read (or decrypted) but not yet returned
  bool tls() const { return ssl_ != nullptr; }

 private:
  using Clock = std::chrono::steady_clock;
  Status Connect(const std::string& host_port, int timeout_ms);
  Status StartTls(const std::string& host_port, const std::string& secret);
  // Waits for `events` on fd_ (and wake_fd) until `deadline`: kIoError "timeout" when it passes.
  Status Wait(short events, Clock::time_point deadline, int wake_fd, bool* woken);
  // Up to `size` bytes (plain or decrypted) by `deadline`; 0 at the end of the stream.
  Result<size_t> ReadSome(uint8_t* buf, size_t size, Clock::time_point deadline, int wake_fd, bool* woken);
  int fd_ = -1;
  ssl_st* ssl_ = nullptr;                  // with a secret: the TLS session over fd_
  std::shared_ptr<void> tls_context_;      // keeps ssl_'s SSL_CTX alive
  uint32_t max_record_ = kPreAuthMaxRecord;  // kDefaultMaxRecord once Open succeeded
  int timeout_ms_ = 30000;
  uint32_t version_ = 0;
  uint32_t next_id_ = 1;
  std::vector<uint8_t> pending_;
  size_t pending_off_ = 0;
};

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_CONN_H_
