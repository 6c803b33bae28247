#include "xdr/handshake.h"

#include <openssl/crypto.h>
#include <openssl/hmac.h>
#include <openssl/rand.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>

namespace shastra::xdr {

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

namespace {

constexpr const char* kServerLabel = "shastra server";
constexpr const char* kClientLabel = "shastra client";

bool Is(const Header& h, MsgType t) { return h.type == static_cast<uint32_t>(t); }

std::string Expected(MsgType want, const Header& got) {
  return std::string("expected ") + MsgTypeName(static_cast<uint32_t>(want)) + ", got " + MsgTypeName(got.type);
}

}  // namespace

Handshake::Handshake(Side side, HandshakeOptions options) : side_(side), options_(std::move(options)) {}

void Handshake::Log(const std::string& text) const {
  if (options_.log) options_.log(text);
}

std::vector<uint8_t> Handshake::Opening() const {
  Hello hello;
  hello.role = options_.role;
  hello.name = options_.name;
  return EncodeHello(hello, 0);
}

Handshake::Step Handshake::Refuse(WireError error, uint32_t request_id, std::string text) {
  state_ = State::kFinished;
  Step s;
  s.kind = Step::Kind::kRefuse;
  s.error = error;
  s.request_id = request_id;
  s.reason = Corrupt(std::move(text));
  return s;
}

Handshake::Step Handshake::Close(Status why) {
  state_ = State::kFinished;
  Step s;
  s.kind = Step::Kind::kClose;
  s.reason = std::move(why);
  return s;
}

Handshake::Step Handshake::Done(std::vector<uint8_t> last) {
  state_ = State::kDone;
  Step s;
  s.kind = Step::Kind::kDone;
  if (!last.empty()) s.out.push_back(std::move(last));
  return s;
}

Handshake::Step Handshake::Consume(const Header& h, Decoder* d) {
  if (Is(h, MsgType::kError)) return Close(IoError(ErrorText(d)));
  switch (state_) {
    case State::kHello: {
      if (!Is(h, MsgType::kHello)) {
        return Refuse(WireError::kUnexpected, h.request_id,
                      std::string("the first message must be HELLO, got ") + MsgTypeName(h.type));
      }
      Hello hello;
      if (!DecodeHello(d, &hello)) return Refuse(WireError::kMalformed, h.request_id, d->status().message());
      peer_role_ = hello.role;
      peer_name_ = hello.name;
      return side_ == Side::kServer ? ServerHello(h, hello) : ClientHello(hello);
    }
    case State::kAuthBegin:
      return ServerAuthBegin(h, d);
    case State::kAuthResponse:
      return ServerAuthResponse(h, d);
    case State::kChallenge:
      return ClientChallenge(h, d);
    case State::kAuthOk:
      return ClientAuthOk(h, d);
    case State::kDone:
    case State::kFinished:
      break;
  }
  return Close(Internal("a message after the handshake ended"));
}

// ---- The server's side ------------------------------------------------------------------------------

Handshake::Step Handshake::ServerHello(const Header& h, const Hello& hello) {
  const uint32_t v = NegotiateVersion(hello.min_version, hello.max_version, kMinVersion, kMaxVersion);
  if (v == 0) {
    return Refuse(WireError::kVersion, h.request_id,
                  "no common protocol version: you speak " + std::to_string(hello.min_version) + ".." +
                      std::to_string(hello.max_version) + ", this " + options_.role + " speaks " +
                      std::to_string(kMinVersion) + ".." + std::to_string(kMaxVersion) + "; upgrade the older side");
  }
  version_ = v;
  Log("hello " + options_.peer + " role=" + Quote(hello.role, 32) + " name=" + Quote(hello.name, 64) +
      " version=" + std::to_string(v));
  Hello reply;
  reply.min_version = reply.max_version = v;
  reply.role = options_.role;
  reply.name = options_.name;
  auto body = EncodeHello(reply, h.request_id);
  if (options_.secret.empty()) return Done(std::move(body));
  state_ = State::kAuthBegin;
  Step s;
  s.out.push_back(std::move(body));
  return s;
}

Handshake::Step Handshake::ServerAuthBegin(const Header& h, Decoder* d) {
  if (!Is(h, MsgType::kAuthBegin)) {
    Log("auth refused " + options_.peer + ": " + MsgTypeName(h.type) + " before authenticating");
    return Refuse(WireError::kAuth, h.request_id,
                  "authentication required: this " + options_.role + " has a shared secret; pass the same --secret-file");
  }
  AuthBegin begin;
  if (!DecodeAuthBegin(d, &begin)) return Refuse(WireError::kMalformed, h.request_id, d->status().message());
  their_nonce_ = begin.nonce;
  my_nonce_ = RandomNonce();
  state_ = State::kAuthResponse;
  Step s;
  s.out.push_back(
      EncodeAuthChallenge({my_nonce_, Hmac(options_.secret, kServerLabel, their_nonce_, my_nonce_)}, h.request_id));
  return s;
}

Handshake::Step Handshake::ServerAuthResponse(const Header& h, Decoder* d) {
  AuthResponse r;
  if (!Is(h, MsgType::kAuthResponse) || !DecodeAuthResponse(d, &r)) {
    Log("auth refused " + options_.peer + ": " + MsgTypeName(h.type) + " instead of AUTH_RESPONSE");
    return Refuse(WireError::kAuth, h.request_id, std::string("expected AUTH_RESPONSE, got ") + MsgTypeName(h.type));
  }
  if (!SameDigest(r.mac, Hmac(options_.secret, kClientLabel, my_nonce_, their_nonce_))) {
    Log("auth refused " + options_.peer + ": wrong secret");
    return Refuse(WireError::kAuth, h.request_id,
                  "authentication failed: wrong shared secret; use the same --secret-file as this " + options_.role);
  }
  Log("auth ok " + options_.peer);
  return Done(EncodeOk({"authenticated"}, h.request_id, MsgType::kAuthOk));
}

// ---- The client's side ------------------------------------------------------------------------------

Handshake::Step Handshake::ClientHello(const Hello& hello) {
  if (hello.max_version < kMinVersion || hello.max_version > kMaxVersion) return Close(Corrupt("bad HELLO reply"));
  version_ = hello.max_version;
  if (options_.secret.empty()) return Done({});
  if (version_ < 2) {
    return Close(
        Unsupported(options_.peer + " speaks only protocol version 1, which has no authentication; upgrade it"));
  }
  my_nonce_ = RandomNonce();
  state_ = State::kChallenge;
  Step s;
  s.out.push_back(EncodeAuthBegin({my_nonce_}, 0));
  return s;
}

Handshake::Step Handshake::ClientChallenge(const Header& h, Decoder* d) {
  if (!Is(h, MsgType::kAuthChallenge)) return Close(Corrupt(Expected(MsgType::kAuthChallenge, h)));
  AuthChallenge c;
  if (!DecodeAuthChallenge(d, &c)) return Close(d->status());
  if (!SameDigest(c.proof, Hmac(options_.secret, kServerLabel, my_nonce_, c.nonce))) {
    return Close(IoError(options_.peer + " could not prove the shared secret (a different --secret-file?)"));
  }
  state_ = State::kAuthOk;
  Step s;
  s.out.push_back(EncodeAuthResponse({Hmac(options_.secret, kClientLabel, c.nonce, my_nonce_)}, h.request_id));
  return s;
}

Handshake::Step Handshake::ClientAuthOk(const Header& h, Decoder* d) {
  if (!Is(h, MsgType::kAuthOk)) return Close(Corrupt(Expected(MsgType::kAuthOk, h)));
  Ok ok;
  if (!DecodeOk(d, &ok)) return Close(d->status());
  return Done({});
}

}  // namespace shastra::xdr
