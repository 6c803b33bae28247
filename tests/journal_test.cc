// The session manager's journal under faults, in process: a session::Daemon built on a FaultEnv
// (tests/fault_env.h) fails or cuts each write, sync, rename and truncate in turn while a real
// client over TCP on 127.0.0.1 makes changes; restarted on the same state file, it has every
// change that was acknowledged.
#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <fstream>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "session/daemon.h"
#include "session/session.h"
#include "session/shared_state.h"
#include "tests/fault_env.h"
#include "tests/test_util.h"
#include "xdr/conn.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

using test::FaultEnv;

// One participant over a real connection: requests answered in order, events kept.
class Member {
 public:
  // Says hello as `user`, with the member token `token` (what a member rejoining presents).
  Status Open(const std::string& address, const std::string& user, const std::string& token = "") {
    SHASTRA_RETURN_IF_ERROR(client_.Open(address, "poly", "", 5000));
    auto hello = Ask("hello", user, token);
    return hello.ok() ? Status::Ok() : hello.status();
  }
  // The token the manager gave this member (its "token" event), or "".
  std::string Token() const {
    for (const auto& e : events) {
      if (e.kind == "token") return e.a;
    }
    return "";
  }
  // The OK's text, or the refusal (or the connection's end) as an error.
  Result<std::string> Ask(const std::string& op, const std::string& a = "", const std::string& b = "",
                          const std::string& c = "") {
    const uint32_t id = client_.NextId();
    SHASTRA_RETURN_IF_ERROR(client_.Send(xdr::EncodeSessionRequest({op, a, b, c}, id)));
    while (true) {
      auto body = client_.Receive();
      if (!body.ok()) return body.status();
      xdr::Decoder d(body->data(), body->size());
      xdr::Header h;
      if (!xdr::DecodeHeader(&d, &h)) return d.status();
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kSessionEvent)) {
        xdr::SessionEvent e;
        if (xdr::DecodeSessionEvent(&d, &e)) events.push_back(e);
        continue;
      }
      if (h.request_id != id) continue;
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) return IoError(xdr::ErrorText(&d));
      xdr::Ok ok;
      if (!xdr::DecodeOk(&d, &ok)) return d.status();
      return ok.text;
    }
  }
  // Reads until an event of `kind` has come (the client's deadline: 5 s); whether one did.
  bool Await(const std::string& kind) {
    while (true) {
      for (const auto& e : events) {
        if (e.kind == kind) return true;
      }
      auto body = client_.Receive();
      if (!body.ok()) return false;
      xdr::Decoder d(body->data(), body->size());
      xdr::Header h;
      xdr::SessionEvent e;
      if (xdr::DecodeHeader(&d, &h) && h.type == static_cast<uint32_t>(xdr::MsgType::kSessionEvent) &&
          xdr::DecodeSessionEvent(&d, &e)) {
        events.push_back(e);
      }
    }
  }
  std::vector<xdr::SessionEvent> events;

 private:
  xdr::Client client_;
};

using Running = test::Running<session::Daemon>;

session::DaemonConfig Config(const std::string& state) {
  session::DaemonConfig cfg;
  cfg.listen = "127.0.0.1:0";
  cfg.state_path = state;
  cfg.snapshot_every = 3;  // snapshots (write, sync, rename, directory sync, journal truncate) among the records
  cfg.away_timeout_ms = 600000;
  return cfg;
}

// Sets view/vI azimuth to I for each I in [from, to) while acknowledged; returns those that were.
std::vector<int> Change(Member* m, int from, int to) {
  std::vector<int> acked;
  for (int i = from; i < to; ++i) {
    if (!m->Ask("action", "view/v" + std::to_string(i), "azimuth", std::to_string(i)).ok()) break;
    acked.push_back(i);
  }
  return acked;
}

// The shared state a rejoining leader (with her token) is sent.
Result<session::SharedState> Recovered(const std::string& state, const std::string& token) {
  FaultEnv quiet;
  Running d(Config(state), &quiet);
  if (!d.started().ok()) return d.started();
  Member ana;
  SHASTRA_RETURN_IF_ERROR(ana.Open(d.address(), "ana", token));
  auto back = ana.Ask("rejoin", "", "", "0");
  if (!back.ok()) return back.status();
  for (const auto& e : ana.events) {
    if (e.kind == "snapshot") return session::SharedState::Load(e.a);
  }
  return NotFound("no snapshot in the catch-up");
}

// Phase 1, clean: ana creates the session and makes changes 0..2. Phase 2, under `env`: the manager
// recovers it and ana makes changes 3..8 until one is not acknowledged. Returns what was acknowledged;
// *token is ana's member token.
std::vector<int> Run(const std::string& state, FaultEnv* env, std::string* token) {
  std::vector<int> acked;
  {
    FaultEnv quiet;
    Running d(Config(state), &quiet);
    REQUIRE(d.started().ok());
    Member ana;
    REQUIRE(ana.Open(d.address(), "ana").ok());
    REQUIRE(ana.Ask("create").ok());
    *token = ana.Token();
    REQUIRE(token->size() == 64);
    // Seq 1: a volume's path, so that the snapshots carry who set it.
    REQUIRE(ana.Ask("action", "volume/x", "path", "/data/x.nrrd").ok());
    acked = Change(&ana, 0, 3);
    REQUIRE(acked.size() == 3);
    REQUIRE(d.Stop() == 0);
  }
  Running d(Config(state), env);
  if (!d.started().ok()) return acked;  // the fault hit the recovery: nothing new was acknowledged
  Member ana;
  if (!ana.Open(d.address(), "ana", *token).ok() || !ana.Ask("rejoin", "", "", "0").ok()) return acked;
  for (int i : Change(&ana, 3, 9)) acked.push_back(i);
  d.Stop();
  return acked;
}

TEST_CASE("The session journal loses no acknowledged change when any write, sync, rename or truncate fails or is cut",
          "[session][journal]") {
  // A clean run says how many file operations there are to fault.
  int ops = 0;
  {
    test::TempDir dir;
    FaultEnv clean;
    std::string token;
    const auto acked = Run(dir.path() + "/s.state", &clean, &token);
    REQUIRE(acked.size() == 9);
    ops = clean.ops();
    auto state = Recovered(dir.path() + "/s.state", token);
    REQUIRE(state.ok());
    for (int i = 0; i < 9; ++i) CHECK(state->Get("view/v" + std::to_string(i), "azimuth") == std::to_string(i));
    CHECK(state->path_setters == std::map<std::string, std::string>{{"volume/x", "ana"}});
  }
  REQUIRE(ops >= 20);  // six journal commits and two snapshots at least
  int refused = 0;
  for (auto mode : {FaultEnv::Mode::kFail, FaultEnv::Mode::kCut}) {
    for (int k = 1; k <= ops; ++k) {
      test::TempDir dir;
      const std::string state = dir.path() + "/s.state";
      FaultEnv env(k, mode);
      std::string token;
      const auto acked = Run(state, &env, &token);
      INFO("fault at file operation " << k << " of " << ops << (mode == FaultEnv::Mode::kCut ? ", cut" : ", failed")
                                      << "; acknowledged " << acked.size());
      REQUIRE(env.faulted());
      if (acked.size() < 9) ++refused;
      auto recovered = Recovered(state, token);
      REQUIRE(recovered.ok());
      for (int i : acked) CHECK(recovered->Get("view/v" + std::to_string(i), "azimuth") == std::to_string(i));
      CHECK(recovered->path_setters.at("volume/x") == "ana");
      // What was never acknowledged may be there (it reached the disk before the fault), but
      // nothing else: the sequence counts the actions applied (the path's, then the azimuths).
      CHECK(recovered->seq >= acked.size() + 1);
      CHECK(recovered->seq <= 10);
    }
  }
  // Most faults stop the manager before the last change (a failed snapshot does not).
  CHECK(refused > ops);
}


TEST_CASE("Session caps through a real manager: oversized fields, a say flood, too many objects, too much state, "
          "hot spots and join requests are refused naming the cap; the manager stays small and goes on",
          "[security][session]") {
  test::TempDir dir;
  test::Process m;
  const std::string addr = test::StartDaemon(
      &m, "session", {"--state", dir.file("s.state"), "--max-says-per-s", "1", "--snapshot-bytes", "1048576"},
      dir.file("m.log"));
  REQUIRE(!addr.empty());
  Member ana;
  REQUIRE(ana.Open(addr, "ana").ok());
  REQUIRE(ana.Ask("create").ok());
  REQUIRE(ana.Ask("mode", "unregulated").ok());
  REQUIRE(ana.Ask("action", "view/v", "azimuth", "10").ok());
  const auto who = ana.Ask("who");
  REQUIRE(who.ok());
  // Fields: each over its cap, refused with the cap's name; nothing changed.
  auto refused = [&](Result<std::string> r, const std::string& cap) {
    REQUIRE_FALSE(r.ok());
    CHECK_THAT(r.status().message(), Catch::Contains("(" + cap + ")") && Catch::Contains("cap"));
  };
  refused(ana.Ask("say", std::string(5000, 'x')), "say");
  refused(ana.Ask("action", "volume/big", "path", std::string(70000, 'p')), "value");
  refused(ana.Ask("invite", std::string(100, 'b')), "name");
  // A record over the request cap closes that connection only.
  {
    Member evil;
    REQUIRE(evil.Open(addr, "evil").ok());
    CHECK_FALSE(evil.Ask("say", std::string(1 << 20, 'x')).ok());
  }
  // say at most 1 a second (bursts of 4): 30 in a row cannot all pass.
  int said = 0;
  std::string rate;
  for (int i = 0; i < 30; ++i) {
    auto r = ana.Ask("say", "hello " + std::to_string(i));
    if (r.ok()) {
      ++said;
    } else {
      rate = r.status().message();
    }
  }
  CHECK(said >= 4);
  CHECK(said < 30);
  CHECK_THAT(rate, Catch::Contains("--max-says-per-s"));
  CHECK(ana.Ask("who").value() == who.value());  // none of it changed anything
  // Objects: 1024 at most (one is view/v) ...
  for (size_t i = 1; i < session::Caps::kObjects; ++i) {
    REQUIRE(ana.Ask("action", "volume/o" + std::to_string(i), "path", "p").ok());
  }
  refused(ana.Ask("action", "volume/one-more", "path", "p"), "objects");
  // ... and 8 MiB of values in all (the journal snapshotted by size on the way).
  const std::string big(60000, 'p');
  std::string state_cap;
  for (size_t i = 1; i < session::Caps::kObjects && state_cap.empty(); ++i) {
    auto r = ana.Ask("action", "volume/o" + std::to_string(i), "path", big);
    if (!r.ok()) state_cap = r.status().message();
  }
  CHECK_THAT(state_cap, Catch::Contains("(state)"));
  // Hot spots and join requests.
  for (size_t i = 0; i < session::Caps::kHotspots; ++i) REQUIRE(ana.Ask("take", "view/h.x" + std::to_string(i)).ok());
  const auto holding = ana.Ask("who");
  REQUIRE(holding.ok());
  refused(ana.Ask("take", "view/h.tf"), "hotspots");
  std::vector<std::unique_ptr<Member>> asking;
  for (size_t i = 0; i < session::Caps::kAsking; ++i) {
    asking.push_back(std::make_unique<Member>());
    REQUIRE(asking.back()->Open(addr, "r" + std::to_string(i)).ok());
    REQUIRE(asking.back()->Ask("request").ok());
  }
  Member late;
  REQUIRE(late.Open(addr, "late").ok());
  refused(late.Ask("request"), "requests");
  // Still up, small, and the same: who answers as before, a normal change is acknowledged.
  CHECK(ana.Ask("who").value() == holding.value());
  CHECK(ana.Ask("action", "view/v", "azimuth", "20").ok());
  const long peak_kb = test::ProcStatusKb(m.pid(), "VmHWM");
  CHECK(peak_kb > 0);
  CHECK(peak_kb < 256 * 1024);
  const std::string log = test::ReadFileBytes(dir.file("m.log"));
  CHECK_THAT(log, Catch::Contains("the journal had grown by"));
  struct stat st {};
  REQUIRE(::stat(dir.file("s.state.journal").c_str(), &st) == 0);
  CHECK(st.st_size < 4 << 20);  // snapshots by size keep the journal short
}

// The text of what a hello as `user` with `token` got once the manager has seen the name's last
// connection close (while it is still open the answer is "already connected").
std::string Claim(const std::string& address, const std::string& user, const std::string& token) {
  std::string said;
  test::Eventually([&] {
    Member m;
    const Status st = m.Open(address, user, token);
    said = st.ok() ? "ok" : st.message();
    return said.find("already connected") == std::string::npos;
  });
  return said;
}

TEST_CASE("Who asked to join or was invited proves it: the asker's token, the invitation code; both survive a restart",
          "[security][session]") {
  test::TempDir dir;
  FaultEnv quiet;
  const std::string state = dir.file("s.state");
  std::string ask_token, code;
  {
    Running d(Config(state), &quiet);
    REQUIRE(d.started().ok());
    Member ana;
    REQUIRE(ana.Open(d.address(), "ana").ok());
    REQUIRE(ana.Ask("create").ok());
    {
      Member cy;  // asks to join, then its connection drops
      REQUIRE(cy.Open(d.address(), "cy").ok());
      REQUIRE(cy.Ask("request").ok());
      ask_token = cy.Token();
      REQUIRE(ask_token.size() == 64);
    }
    // Someone else saying hello as cy, with no token or a wrong one, is refused; so is asking again.
    CHECK_THAT(Claim(d.address(), "cy", ""), Catch::Contains("cy has asked to join this session"));
    CHECK_THAT(Claim(d.address(), "cy", std::string(64, '0')), Catch::Contains("cy has asked to join this session"));
    // Invited while proven (connected with its token): cy hears the code directly.
    Member cy;
    REQUIRE(Claim(d.address(), "cy", ask_token) == "ok");
    REQUIRE(cy.Open(d.address(), "cy", ask_token).ok());
    const auto invited = ana.Ask("invite", "cy");
    REQUIRE(invited.ok());
    CHECK_THAT(invited.value(), Catch::Matches("invited cy; invitation code [0-9a-f]{16} .*"));
    REQUIRE(cy.Await("invited"));
    for (const auto& e : cy.events) {
      if (e.kind != "invited") continue;
      code = e.b;
      CHECK(e.a == d.address());
    }
    CHECK(code.size() == 16);
    CHECK_THAT(invited.value(), Catch::Contains(code));
    // A visitor who only said hello as eve hears of eve's invitation without its code, and cannot
    // accept it without the code.
    Member eve;
    REQUIRE(eve.Open(d.address(), "eve").ok());
    const auto eve_invited = ana.Ask("invite", "eve");
    REQUIRE(eve_invited.ok());
    REQUIRE(eve.Await("invited"));
    bool heard = false;
    for (const auto& e : eve.events) {
      if (e.kind != "invited") continue;
      heard = true;
      CHECK(e.b.empty());
    }
    CHECK(heard);
    CHECK_THAT(eve.Ask("accept", "").status().message(), Catch::Contains("no invitation code for eve"));
    CHECK_THAT(eve.Ask("decline", code).status().message(), Catch::Contains("not the invitation code for eve"));
    CHECK(d.Stop() == 0);
  }
  // After a restart (snapshots every 3 records, then the journal): the same proofs are asked.
  Running d(Config(state), &quiet);
  REQUIRE(d.started().ok());
  CHECK_THAT(Claim(d.address(), "cy", ""), Catch::Contains("cy has asked to join this session"));
  Member cy;
  REQUIRE(cy.Open(d.address(), "cy", ask_token).ok());
  CHECK_THAT(cy.Ask("accept", "0123456789abcdef").status().message(), Catch::Contains("not the invitation code"));
  REQUIRE(cy.Ask("accept", code).ok());
  std::string member_token;
  for (const auto& e : cy.events) {
    if (e.kind == "token") member_token = e.a;
  }
  CHECK(member_token.size() == 64);
  CHECK(member_token != ask_token);  // a member's token is drawn afresh
  // The code was used up; the log never shows a token or a code.
  for (const auto& line : quiet.log()) {
    CHECK(line.find(ask_token) == std::string::npos);
    CHECK(line.find(code) == std::string::npos);
  }
}

TEST_CASE("Session files: a symbolic link or an oversized journal is refused unread; --new-state never adopts a file",
          "[security][session]") {
  test::TempDir dir;
  // A journal larger than a recovery reads (sparse: nothing is written) is refused, not read.
  const std::string big = dir.file("big.state");
  {
    std::ofstream(big + ".journal").close();
    REQUIRE(::truncate((big + ".journal").c_str(), static_cast<off_t>(session::kMaxRecoveryBytes) + 1) == 0);
  }
  auto r = test::RunShastra({"session", "--state", big});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("(recovery)") && Catch::Contains("was not read"));
  // Links are not followed, for the session file or its journal.
  test::WriteFile(dir.file("elsewhere"), "shastra-session 1 0\n");
  REQUIRE(::symlink(dir.file("elsewhere").c_str(), dir.file("link.state").c_str()) == 0);
  r = test::RunShastra({"session", "--state", dir.file("link.state")});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("symbolic link"));
  REQUIRE(::symlink(dir.file("elsewhere").c_str(), dir.file("j.state.journal").c_str()) == 0);
  r = test::RunShastra({"session", "--state", dir.file("j.state")});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("symbolic link"));
  CHECK(test::ReadFileBytes(dir.file("elsewhere")) == "shastra-session 1 0\n");
  // --new-state: an existing file at the name is refused; a new one is created private.
  test::WriteFile(dir.file("planted.state"), "shastra-session 1 0\n");
  r = test::RunShastra({"session", "--state", dir.file("planted.state"), "--new-state"});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("never adopts an existing file"));
  test::Process m;
  const std::string addr = test::StartDaemon(&m, "session", {"--state", dir.file("new.state"), "--new-state"}, dir.file("m.log"));
  REQUIRE(!addr.empty());
  Member ana;
  REQUIRE(ana.Open(addr, "ana").ok());
  CHECK(ana.Ask("create").ok());
  struct stat st {};
  REQUIRE(::lstat(dir.file("new.state.journal").c_str(), &st) == 0);
  CHECK((st.st_mode & 0777) == 0600);
}

}  // namespace
}  // namespace shastra
