// xdr/handshake.h — the opening of every SHASTRA connection, both sides, without I/O: HELLO with
// version negotiation, then (when a secret is set) the HMAC-SHA256 challenge-response of
// shastra-protocol(5) (messages.h, "Authentication").
//
// A Handshake is a state machine: the caller decodes each incoming record's header and hands the
// message to Consume, sends what the returned Step says (in order), and acts on its outcome. It
// does no I/O, reads no clock and owns no socket, so the Asio Connection, the blocking Client and
// the tests in tests/handshake_test.cc drive the same code; the deadline for the whole handshake is
// the driver's. Its one outside input is RandomNonce (OpenSSL). One thread at a time; a plain value.
//
// Errors: a peer that breaks the protocol gets a kRefuse step (the WireError and sentence of the
// ERROR to reply before closing; the daemons send it, the blocking client returns it); an ERROR
// from the peer, a server that cannot prove the secret or a reply that cannot be used gets kClose
// (a Status saying why; nothing to send). After a refusal or a close the machine is finished and
// must not be fed again.
#ifndef SHASTRA_XDR_HANDSHAKE_H_
#define SHASTRA_XDR_HANDSHAKE_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "base/status.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra::xdr {

Digest RandomNonce();  // from OpenSSL's RAND_bytes (/dev/urandom if that fails)
Digest Hmac(const std::string& secret, const char* label, const Digest& a, const Digest& b);
bool SameDigest(const Digest& a, const Digest& b);  // constant time

// "ERROR code: text" from an ERROR body positioned after its header.
std::string ErrorText(Decoder* d);

struct HandshakeOptions {
  std::string role;    // this side's HELLO role: "renderd", "kernel", "client", ...
  std::string name;    // this side's HELLO name, for the peer's logs
  std::string secret;  // empty: no authentication
  std::string peer;    // "address:port" of the other side, for texts and logs
  std::function<void(const std::string&)> log;  // the server's events ("hello", "auth ok", ...); may be empty
};

class Handshake {
 public:
  enum class Side { kServer, kClient };
  Handshake(Side side, HandshakeOptions options);

  struct Step {
    enum class Kind {
      kContinue,  // send `out`, wait for the next message
      kDone,      // send `out`; the connection is ready (version(), peer_role(), authenticated())
      kRefuse,    // reply ERROR {error, reason.message()} to request_id, then close
      kClose,     // close without a reply, because of `reason`
    };
    Kind kind = Kind::kContinue;
    std::vector<std::vector<uint8_t>> out;  // message bodies, as encoded: stamp them with version()
    WireError error = WireError::kUnexpected;
    uint32_t request_id = 0;
    Status reason;
  };

  // The client's first message (HELLO offering kMinVersion..kMaxVersion); the server sends none.
  std::vector<uint8_t> Opening() const;
  // One incoming message: `h` decoded, `d` positioned after it.
  Step Consume(const Header& h, Decoder* d);

  bool done() const { return state_ == State::kDone; }
  // True once the shared secret was proven both ways; always false without a secret.
  bool authenticated() const { return done() && !options_.secret.empty(); }
  uint32_t version() const { return version_; }  // 0 until HELLO agreed on one
  // The largest record to accept now: kPreAuthMaxRecord until the handshake is done (with a
  // secret: until the peer proved it), then `configured`. Drivers ask before each record.
  uint32_t MaxRecord(uint32_t configured) const { return done() ? configured : kPreAuthMaxRecord; }
  const std::string& peer_role() const { return peer_role_; }  // from the peer's HELLO
  const std::string& peer_name() const { return peer_name_; }

 private:
  enum class State { kHello, kAuthBegin, kAuthResponse, kChallenge, kAuthOk, kDone, kFinished };
  Step ServerHello(const Header& h, const Hello& hello);
  Step ClientHello(const Hello& hello);
  Step ServerAuthBegin(const Header& h, Decoder* d);
  Step ServerAuthResponse(const Header& h, Decoder* d);
  Step ClientChallenge(const Header& h, Decoder* d);
  Step ClientAuthOk(const Header& h, Decoder* d);
  Step Refuse(WireError error, uint32_t request_id, std::string text);
  Step Close(Status why);
  Step Done(std::vector<uint8_t> last);
  void Log(const std::string& text) const;

  Side side_;
  HandshakeOptions options_;
  State state_ = State::kHello;
  Digest my_nonce_{}, their_nonce_{};
  uint32_t version_ = 0;
  std::string peer_role_, peer_name_;
};

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_HANDSHAKE_H_
