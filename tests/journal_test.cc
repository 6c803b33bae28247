// The session manager's journal under faults, in process: a session::Daemon built on a FaultEnv
// (tests/fault_env.h) fails or cuts each write, sync, rename and truncate in turn while a real
// client over TCP on 127.0.0.1 makes changes; restarted on the same state file, it has every
// change that was acknowledged.
#include <catch2/catch.hpp>

#include <string>
#include <thread>
#include <vector>

#include "session/daemon.h"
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
  Status Open(const std::string& address, const std::string& user) {
    SHASTRA_RETURN_IF_ERROR(client_.Open(address, "poly", "", 5000));
    auto hello = Ask("hello", user);
    return hello.ok() ? Status::Ok() : hello.status();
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
  std::vector<xdr::SessionEvent> events;

 private:
  xdr::Client client_;
};

// A daemon on its own thread for the length of a scope.
class Running {
 public:
  Running(const session::DaemonConfig& cfg, Env* env) : daemon_(cfg, env) {
    started_ = daemon_.Start();
    if (started_.ok()) thread_ = std::thread([this] { rc_ = daemon_.Run(); });
  }
  ~Running() { Stop(); }
  int Stop() {
    if (thread_.joinable()) {
      daemon_.Stop();
      thread_.join();
    }
    return rc_;
  }
  const Status& started() const { return started_; }
  const std::string& address() const { return daemon_.listening(); }

 private:
  session::Daemon daemon_;
  Status started_;
  std::thread thread_;
  int rc_ = -1;
};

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

// The shared state a rejoining leader is sent.
Result<session::SharedState> Recovered(const std::string& state) {
  FaultEnv quiet;
  Running d(Config(state), &quiet);
  if (!d.started().ok()) return d.started();
  Member ana;
  SHASTRA_RETURN_IF_ERROR(ana.Open(d.address(), "ana"));
  auto back = ana.Ask("rejoin", "", "", "0");
  if (!back.ok()) return back.status();
  for (const auto& e : ana.events) {
    if (e.kind == "snapshot") return session::SharedState::Load(e.a);
  }
  return NotFound("no snapshot in the catch-up");
}

// Phase 1, clean: ana creates the session and makes changes 0..2. Phase 2, under `env`: the manager
// recovers it and ana makes changes 3..8 until one is not acknowledged. Returns what was acknowledged.
std::vector<int> Run(const std::string& state, FaultEnv* env) {
  std::vector<int> acked;
  {
    FaultEnv quiet;
    Running d(Config(state), &quiet);
    REQUIRE(d.started().ok());
    Member ana;
    REQUIRE(ana.Open(d.address(), "ana").ok());
    REQUIRE(ana.Ask("create").ok());
    acked = Change(&ana, 0, 3);
    REQUIRE(acked.size() == 3);
    REQUIRE(d.Stop() == 0);
  }
  Running d(Config(state), env);
  if (!d.started().ok()) return acked;  // the fault hit the recovery: nothing new was acknowledged
  Member ana;
  if (!ana.Open(d.address(), "ana").ok() || !ana.Ask("rejoin", "", "", "0").ok()) return acked;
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
    const auto acked = Run(dir.path() + "/s.state", &clean);
    REQUIRE(acked.size() == 9);
    ops = clean.ops();
    auto state = Recovered(dir.path() + "/s.state");
    REQUIRE(state.ok());
    for (int i = 0; i < 9; ++i) CHECK(state->Get("view/v" + std::to_string(i), "azimuth") == std::to_string(i));
  }
  REQUIRE(ops >= 20);  // six journal commits and two snapshots at least
  int refused = 0;
  for (auto mode : {FaultEnv::Mode::kFail, FaultEnv::Mode::kCut}) {
    for (int k = 1; k <= ops; ++k) {
      test::TempDir dir;
      const std::string state = dir.path() + "/s.state";
      FaultEnv env(k, mode);
      const auto acked = Run(state, &env);
      INFO("fault at file operation " << k << " of " << ops << (mode == FaultEnv::Mode::kCut ? ", cut" : ", failed")
                                      << "; acknowledged " << acked.size());
      REQUIRE(env.faulted());
      if (acked.size() < 9) ++refused;
      auto recovered = Recovered(state);
      REQUIRE(recovered.ok());
      for (int i : acked) CHECK(recovered->Get("view/v" + std::to_string(i), "azimuth") == std::to_string(i));
      // What was never acknowledged may be there (it reached the disk before the fault), but
      // nothing else: the sequence counts the actions applied.
      CHECK(recovered->seq >= acked.size());
      CHECK(recovered->seq <= 9);
    }
  }
  // Most faults stop the manager before the last change (a failed snapshot does not).
  CHECK(refused > ops);
}

}  // namespace
}  // namespace shastra
