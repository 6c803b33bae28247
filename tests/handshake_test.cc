// The handshake state machine (xdr/handshake.h), both sides driven against each other in memory:
// what each side sends, in which order, and how each refuses.
#include <catch2/catch.hpp>

#include <deque>
#include <string>
#include <vector>

#include "xdr/handshake.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra::xdr {
namespace {

using Kind = Handshake::Step::Kind;

constexpr const char* kSecret = "correct horse battery staple 42";

Handshake Server(const std::string& secret, std::vector<std::string>* log = nullptr) {
  return Handshake(Handshake::Side::kServer, {"kernel", "kernel:1", secret, "10.0.0.2:5000", [log](const std::string& s) {
                                                if (log) log->push_back(s);
                                              }});
}
Handshake Client(const std::string& secret) {
  return Handshake(Handshake::Side::kClient, {"client", "client:2", secret, "10.0.0.1:7000", {}});
}

Header HeaderOf(const std::vector<uint8_t>& body) {
  Decoder d(body.data(), body.size());
  Header h;
  REQUIRE(DecodeHeader(&d, &h));
  return h;
}

// Hands one message body to `to`, as a driver does once it has read the record.
Handshake::Step Deliver(Handshake* to, const std::vector<uint8_t>& body) {
  Decoder d(body.data(), body.size());
  Header h;
  REQUIRE(DecodeHeader(&d, &h));
  return to->Consume(h, &d);
}

// What one side sent and how its handshake ended (kContinue: it is still waiting).
struct End {
  std::vector<uint32_t> sent;  // message types, in order
  Handshake::Step last;
};

// Runs both machines against each other as the Asio Connection drives them: bodies stamped with
// the sender's agreed version; a refusal sends ERROR and nothing after it; a side whose handshake
// is over keeps what reaches it afterwards (the application's business) in `after_*`.
struct Pair {
  Pair(Handshake c, Handshake s) : client(std::move(c)), server(std::move(s)) {}
  Handshake client, server;
  End c, s;
  std::vector<std::vector<uint8_t>> after_client, after_server;

  void Run() {
    std::deque<std::vector<uint8_t>> to_server, to_client;
    auto send = [](Handshake* from, End* end, Handshake::Step* step, std::deque<std::vector<uint8_t>>* q) {
      for (auto& body : step->out) {
        if (from->version() != 0) StampVersion(&body, from->version());
        end->sent.push_back(HeaderOf(body).type);
        q->push_back(std::move(body));
      }
      if (step->kind == Kind::kRefuse) {
        auto error = EncodeError({static_cast<uint32_t>(step->error), step->reason.message()}, step->request_id);
        if (from->version() != 0) StampVersion(&error, from->version());
        end->sent.push_back(static_cast<uint32_t>(MsgType::kError));
        q->push_back(std::move(error));
      }
      end->last = *step;
    };
    auto over = [](const End& e) { return e.last.kind != Kind::kContinue; };
    Handshake::Step opening;
    opening.out.push_back(client.Opening());
    send(&client, &c, &opening, &to_server);
    while (!to_server.empty() || !to_client.empty()) {
      if (!to_server.empty()) {
        auto body = std::move(to_server.front());
        to_server.pop_front();
        if (over(s)) {
          after_server.push_back(std::move(body));
        } else {
          auto step = Deliver(&server, body);
          send(&server, &s, &step, &to_client);
        }
      }
      if (!to_client.empty()) {
        auto body = std::move(to_client.front());
        to_client.pop_front();
        if (over(c)) {
          after_client.push_back(std::move(body));
        } else {
          auto step = Deliver(&client, body);
          send(&client, &c, &step, &to_server);
        }
      }
    }
  }
};

std::vector<uint32_t> Types(std::initializer_list<MsgType> types) {
  std::vector<uint32_t> out;
  for (MsgType t : types) out.push_back(static_cast<uint32_t>(t));
  return out;
}

std::vector<uint8_t> HelloBody(uint32_t min_version, uint32_t max_version, uint32_t request_id = 0) {
  Hello h;
  h.min_version = min_version;
  h.max_version = max_version;
  h.role = "client";
  h.name = "test";
  return EncodeHello(h, request_id);
}

TEST_CASE("Handshake without a secret: HELLO each way, the highest common version, not authenticated",
          "[xdr][handshake]") {
  Pair p(Client(""), Server(""));
  p.Run();
  CHECK(p.c.sent == Types({MsgType::kHello}));
  CHECK(p.s.sent == Types({MsgType::kHello}));
  CHECK(p.c.last.kind == Kind::kDone);
  CHECK(p.s.last.kind == Kind::kDone);
  CHECK(p.client.version() == kMaxVersion);
  CHECK(p.server.version() == kMaxVersion);
  CHECK(p.server.peer_role() == "client");
  CHECK(p.server.peer_name() == "client:2");
  CHECK(p.client.peer_role() == "kernel");
  CHECK_FALSE(p.client.authenticated());
  CHECK_FALSE(p.server.authenticated());
}

TEST_CASE("Handshake with a secret: the challenge both ways in protocol order, then AUTH_OK", "[xdr][handshake]") {
  std::vector<std::string> log;
  Pair p(Client(kSecret), Server(kSecret, &log));
  p.Run();
  CHECK(p.c.sent == Types({MsgType::kHello, MsgType::kAuthBegin, MsgType::kAuthResponse}));
  CHECK(p.s.sent == Types({MsgType::kHello, MsgType::kAuthChallenge, MsgType::kAuthOk}));
  REQUIRE(p.c.last.kind == Kind::kDone);
  REQUIRE(p.s.last.kind == Kind::kDone);
  CHECK(p.client.authenticated());
  CHECK(p.server.authenticated());
  REQUIRE(log.size() == 2);
  CHECK(log[0] == "hello 10.0.0.2:5000 role='client' name='client:2' version=" + std::to_string(kMaxVersion));
  CHECK(log[1] == "auth ok 10.0.0.2:5000");
}

TEST_CASE("Handshake MaxRecord is the pre-authentication cap until the peer has authenticated",
          "[xdr][handshake][security]") {
  Handshake server = Server(kSecret);
  CHECK(server.MaxRecord(kDefaultMaxRecord) == kPreAuthMaxRecord);
  auto hello = Deliver(&server, Client(kSecret).Opening());
  REQUIRE(hello.kind == Kind::kContinue);
  CHECK(server.MaxRecord(kDefaultMaxRecord) == kPreAuthMaxRecord);  // HELLO is not authentication
  Pair p(Client(kSecret), Server(kSecret));
  p.Run();
  REQUIRE(p.s.last.kind == Kind::kDone);
  CHECK(p.server.MaxRecord(kDefaultMaxRecord) == kDefaultMaxRecord);
  CHECK(p.client.MaxRecord(1 << 20) == 1u << 20);
  // Without a secret the cap lifts once HELLO is answered.
  Handshake open = Server("");
  CHECK(open.MaxRecord(kDefaultMaxRecord) == kPreAuthMaxRecord);
  REQUIRE(Deliver(&open, Client("").Opening()).kind == Kind::kDone);
  CHECK(open.MaxRecord(kDefaultMaxRecord) == kDefaultMaxRecord);
}

TEST_CASE("Handshake with different secrets: the client refuses the server's proof; nothing is sent after",
          "[xdr][handshake]") {
  Pair p(Client("an entirely different secret!!"), Server(kSecret));
  p.Run();
  REQUIRE(p.c.last.kind == Kind::kClose);
  CHECK(p.c.last.reason.code() == Code::kIoError);
  CHECK(p.c.last.reason.message() ==
        "10.0.0.1:7000 could not prove the shared secret (a different --secret-file?)");
  CHECK(p.c.sent == Types({MsgType::kHello, MsgType::kAuthBegin}));  // no AUTH_RESPONSE
  CHECK(p.s.last.kind == Kind::kContinue);                            // still waiting; its deadline ends it
  CHECK_FALSE(p.server.done());
}

TEST_CASE("Handshake server refuses a response made with the wrong secret, and a replayed one", "[xdr][handshake]") {
  std::vector<std::string> log;
  Handshake server = Server(kSecret, &log);
  REQUIRE(Deliver(&server, HelloBody(1, 2)).kind == Kind::kContinue);
  const Digest mine = RandomNonce();
  auto challenge = Deliver(&server, EncodeAuthBegin({mine}, 4));
  REQUIRE(challenge.kind == Kind::kContinue);
  REQUIRE(challenge.out.size() == 1);
  Decoder d(challenge.out[0].data(), challenge.out[0].size());
  Header h;
  AuthChallenge c;
  REQUIRE(DecodeHeader(&d, &h));
  REQUIRE(DecodeAuthChallenge(&d, &c));
  CHECK(h.request_id == 4);  // the challenge answers AUTH_BEGIN's request
  // A forger who does not hold the secret cannot make the mac.
  const Digest forged = Hmac("not the secret at all, sorry", "shastra client", c.nonce, mine);
  auto refused = Deliver(&server, EncodeAuthResponse({forged}, 5));
  REQUIRE(refused.kind == Kind::kRefuse);
  CHECK(refused.error == WireError::kAuth);
  CHECK(refused.request_id == 5);
  CHECK(refused.reason.message() ==
        "authentication failed: wrong shared secret; use the same --secret-file as this kernel");
  CHECK_FALSE(server.done());
  CHECK(log.back() == "auth refused 10.0.0.2:5000: wrong secret");

  // The right mac for the first connection's nonce is useless on a second: its nonce is new.
  const Digest right = Hmac(kSecret, "shastra client", c.nonce, mine);
  Handshake again = Server(kSecret);
  Deliver(&again, HelloBody(1, 2));
  Deliver(&again, EncodeAuthBegin({mine}, 0));
  auto replay = Deliver(&again, EncodeAuthResponse({right}, 0));
  CHECK(replay.kind == Kind::kRefuse);
  CHECK(replay.error == WireError::kAuth);
}

TEST_CASE("Handshake: a client without the secret is refused by a server that has one", "[xdr][handshake]") {
  Pair p(Client(""), Server(kSecret));
  p.Run();
  REQUIRE(p.c.last.kind == Kind::kDone);  // it does not know yet
  CHECK_FALSE(p.client.authenticated());
  auto refused = Deliver(&p.server, EncodeList(9));
  REQUIRE(refused.kind == Kind::kRefuse);
  CHECK(refused.error == WireError::kAuth);
  CHECK(refused.request_id == 9);
  CHECK(refused.reason.message() ==
        "authentication required: this kernel has a shared secret; pass the same --secret-file");
}

TEST_CASE("Handshake: a client with a secret meets a server without one; its AUTH_BEGIN goes past the handshake",
          "[xdr][handshake]") {
  Pair p(Client(kSecret), Server(""));
  p.Run();
  CHECK(p.s.last.kind == Kind::kDone);
  CHECK_FALSE(p.server.authenticated());
  CHECK_FALSE(p.client.done());
  // The Connection answers it (ERROR kAuth "runs without a shared secret"), not the machine.
  REQUIRE(p.after_server.size() == 1);
  CHECK(HeaderOf(p.after_server[0]).type == static_cast<uint32_t>(MsgType::kAuthBegin));
}

TEST_CASE("Handshake server negotiates the highest common version or refuses naming both ranges",
          "[xdr][handshake]") {
  struct Case {
    uint32_t min, max, chosen;
  };
  for (const Case& k : {Case{1, 1, 1}, Case{1, 2, 2}, Case{2, 7, kMaxVersion}, Case{0, 1, 1}}) {
    Handshake server = Server("");
    auto step = Deliver(&server, HelloBody(k.min, k.max, 3));
    REQUIRE(step.kind == Kind::kDone);
    CHECK(server.version() == k.chosen);
    REQUIRE(step.out.size() == 1);
    Decoder d(step.out[0].data(), step.out[0].size());
    Header h;
    Hello reply;
    REQUIRE(DecodeHeader(&d, &h));
    REQUIRE(DecodeHello(&d, &reply));
    CHECK(h.request_id == 3);
    CHECK(reply.min_version == k.chosen);
    CHECK(reply.max_version == k.chosen);
    CHECK(reply.role == "kernel");
  }
  Handshake low = Server("");
  auto refused = Deliver(&low, HelloBody(0, 0, 8));
  REQUIRE(refused.kind == Kind::kRefuse);
  CHECK(refused.error == WireError::kVersion);
  CHECK(refused.request_id == 8);
  CHECK(refused.reason.message() ==
        "no common protocol version: you speak 0..0, this kernel speaks 1.." + std::to_string(kMaxVersion) +
            "; upgrade the older side");
  CHECK(low.version() == 0);  // the ERROR goes out as encoded
  Handshake high = Server("");
  CHECK(Deliver(&high, HelloBody(kMaxVersion + 1, kMaxVersion + 3)).error == WireError::kVersion);
}

TEST_CASE("Handshake client refuses a HELLO reply it cannot use", "[xdr][handshake]") {
  Handshake beyond = Client("");
  auto bad = Deliver(&beyond, HelloBody(kMaxVersion + 1, kMaxVersion + 1));
  REQUIRE(bad.kind == Kind::kClose);
  CHECK(bad.reason.message() == "bad HELLO reply");
  // With a secret, version 1 has no authentication: the client stops before sending AUTH_BEGIN.
  Handshake old = Client(kSecret);
  auto v1 = Deliver(&old, HelloBody(1, 1));
  REQUIRE(v1.kind == Kind::kClose);
  CHECK(v1.out.empty());
  CHECK(v1.reason.code() == Code::kUnsupported);
  CHECK_THAT(v1.reason.message(), Catch::StartsWith("10.0.0.1:7000 speaks only protocol version 1"));
  // Something else than HELLO first is refused as the server would refuse it.
  Handshake c = Client("");
  auto odd = Deliver(&c, EncodeList(0));
  REQUIRE(odd.kind == Kind::kRefuse);
  CHECK(odd.error == WireError::kUnexpected);
  // An ERROR ends the handshake with its text.
  Handshake e = Client(kSecret);
  auto error = Deliver(&e, EncodeError({7, "authentication required"}, 0));
  REQUIRE(error.kind == Kind::kClose);
  CHECK(error.reason.message() == "ERROR 7: authentication required");
}

TEST_CASE("Handshake server refuses messages out of order with the daemon's codes", "[xdr][handshake]") {
  SECTION("a non-HELLO first message") {
    Handshake server = Server("");
    auto step = Deliver(&server, EncodeList(2));
    REQUIRE(step.kind == Kind::kRefuse);
    CHECK(step.error == WireError::kUnexpected);
    CHECK(step.request_id == 2);
    CHECK(step.reason.message() == "the first message must be HELLO, got LIST");
  }
  SECTION("a HELLO that does not decode") {
    Handshake server = Server("");
    auto body = HelloBody(1, 2);
    body.resize(body.size() - 4);
    auto step = Deliver(&server, body);
    REQUIRE(step.kind == Kind::kRefuse);
    CHECK(step.error == WireError::kMalformed);
    CHECK_THAT(step.reason.message(), Catch::Contains("hello"));
  }
  SECTION("AUTH_RESPONSE before AUTH_BEGIN") {
    std::vector<std::string> log;
    Handshake server = Server(kSecret, &log);
    Deliver(&server, HelloBody(1, 2));
    auto step = Deliver(&server, EncodeAuthResponse({RandomNonce()}, 6));
    REQUIRE(step.kind == Kind::kRefuse);
    CHECK(step.error == WireError::kAuth);
    CHECK(step.request_id == 6);
    CHECK_THAT(step.reason.message(), Catch::StartsWith("authentication required"));
    CHECK(log.back() == "auth refused 10.0.0.2:5000: AUTH_RESPONSE before authenticating");
  }
  SECTION("a second HELLO before authenticating, and one in place of AUTH_RESPONSE") {
    Handshake server = Server(kSecret);
    Deliver(&server, HelloBody(1, 2));
    auto early = Deliver(&server, HelloBody(1, 2));
    CHECK(early.kind == Kind::kRefuse);
    CHECK(early.error == WireError::kAuth);
    CHECK_THAT(early.reason.message(), Catch::StartsWith("authentication required"));
    Handshake later = Server(kSecret);
    Deliver(&later, HelloBody(1, 2));
    Deliver(&later, EncodeAuthBegin({RandomNonce()}, 0));
    auto late = Deliver(&later, HelloBody(1, 2));
    REQUIRE(late.kind == Kind::kRefuse);
    CHECK(late.error == WireError::kAuth);
    CHECK(late.reason.message() == "expected AUTH_RESPONSE, got HELLO");
  }
}

}  // namespace
}  // namespace shastra::xdr
