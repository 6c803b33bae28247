// The kernel's distribution and brokering logic in process: kernel::Daemon on FakeProcesses
// (tests/fault_env.h) spawns no real process, so a test decides when each "child" registers (over
// TCP on 127.0.0.1, as a render server does) or exits. The real-process tests are in kernel_test.cc.
#include <catch2/catch.hpp>

#include <sys/wait.h>

#include <algorithm>
#include <csignal>
#include <future>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "kernel/kernel.h"
#include "tests/fault_env.h"
#include "tests/test_util.h"
#include "xdr/conn.h"

namespace shastra {
namespace {

using test::FakeProcesses;

using Running = test::Running<kernel::Daemon>;

kernel::Config Config(std::vector<std::string> peers = {}) {
  kernel::Config cfg;
  cfg.listen = "127.0.0.1:0";
  cfg.peers = std::move(peers);
  cfg.heartbeat_ms = 200;
  cfg.self_exe = "/nonexistent/shastra";  // never exec'ed: FakeProcesses
  return cfg;
}

// Registers spawned child `i` of `env` with `kernel`, as the render server it pretends to be (each
// on a port of its own).
std::unique_ptr<xdr::Client> RegisterChild(FakeProcesses* env, size_t i, const std::string& kernel,
                                           uint32_t* port = nullptr) {
  xdr::WireService s;
  s.service = "renderd";
  s.host = "127.0.0.1";
  static uint32_t next_port = 41000;  // a location of its own: fake pids repeat across environments
  s.port = next_port++;
  if (port) *port = s.port;
  s.pid = static_cast<uint32_t>(env->PidOf(i));
  auto link = kernel::Register(kernel, "renderd", s, "", 5000);
  REQUIRE(link.ok());
  return std::move(link.value());
}

bool Has(const std::vector<std::string>& argv, const std::string& a, const std::string& b) {
  for (size_t i = 0; i + 1 < argv.size(); ++i) {
    if (argv[i] == a && argv[i + 1] == b) return true;
  }
  return false;
}

TEST_CASE("In process: BROKER spawns on the least loaded host per CPU across peers, then reuses idle servers",
          "[kernel][inprocess]") {
  FakeProcesses env_a(1), env_b(8);
  Running a(Config(), &env_a);
  REQUIRE(a.started().ok());
  Running b(Config({a.address()}), &env_b);
  REQUIRE(b.started().ok());
  REQUIRE(env_a.WaitForLog("peer " + b.daemon().name() + " joined"));
  REQUIRE(env_b.WaitForLog("peer " + a.daemon().name() + " joined"));

  // 4 servers: the 1-CPU host takes one, the 8-CPU host three (whichever is picked first on the tie).
  auto brokered = std::async(std::launch::async, [&] { return kernel::Broker(a.address(), "renderd", 4, "", 20000); });
  const auto first = env_a.Spawned(0);
  REQUIRE(!first.empty());
  CHECK(first[0] == "/nonexistent/shastra");
  CHECK(first[1] == "renderd");
  CHECK(Has(first, "--kernel", a.address()));
  CHECK(Has(first, "--listen", "127.0.0.1:0"));
  CHECK(std::count(first.begin(), first.end(), "--exit-with-parent") == 1);
  std::vector<std::unique_ptr<xdr::Client>> links;
  links.push_back(RegisterChild(&env_a, 0, a.address()));
  for (size_t i = 0; i < 3; ++i) {
    REQUIRE(!env_b.Spawned(i).empty());
    CHECK(Has(env_b.Spawned(i), "--kernel", b.address()));
    links.push_back(RegisterChild(&env_b, i, b.address()));
  }
  auto got = brokered.get();
  REQUIRE(got.ok());
  REQUIRE(got->size() == 4);
  CHECK(std::count_if(got->begin(), got->end(), [&](const auto& s) { return s.kernel == a.daemon().name(); }) == 1);
  CHECK(std::count_if(got->begin(), got->end(), [&](const auto& s) { return s.kernel == b.daemon().name(); }) == 3);
  CHECK(env_a.SpawnCount() == 1);
  CHECK(env_b.SpawnCount() == 3);

  // Handed out, they are held for that requester: a BROKER before its client reaches them gets a
  // new server, not one of these (two jobs brokered at once never share one).
  auto where = [](const std::vector<xdr::WireService>& v) {
    std::vector<std::string> at;
    for (const auto& e : v) at.push_back(kernel::Location(e));
    return at;
  };
  const auto given = where(got.value());
  auto is_first = [&](const std::string& at) { return std::count(given.begin(), given.end(), at) == 1; };
  auto renderd_in_a = [&](uint32_t load) {  // whether A lists the first four with this load
    auto d = kernel::List(a.address(), "", 5000);
    if (!d.ok()) return false;
    size_t n = 0;
    for (const auto& e : d->entries) n += e.service == "renderd" && e.load == load && is_first(kernel::Location(e));
    return n == 4;
  };
  REQUIRE(test::Eventually([&] { return renderd_in_a(0); }));  // B's three have reached A's directory
  auto third = std::async(std::launch::async, [&] { return kernel::Broker(a.address(), "renderd", 1, "", 20000); });
  REQUIRE(test::Eventually([&] { return env_a.SpawnCount() + env_b.SpawnCount() == 5; }));
  if (env_a.SpawnCount() == 2) links.push_back(RegisterChild(&env_a, 1, a.address()));
  else links.push_back(RegisterChild(&env_b, 3, b.address()));
  auto held = third.get();
  REQUIRE(held.ok());
  REQUIRE(held->size() == 1);
  CHECK_FALSE(is_first(kernel::Location(held.value()[0])));
  CHECK(env_a.WaitForLog("4 idle ones held for earlier requests"));

  // The first job's clients come (each server reports a load) and go: idle again, and handed out
  // before anything is spawned.
  for (size_t i = 0; i < 4; ++i) REQUIRE(links[i]->Send(xdr::EncodeLoad({1}, 0)).ok());
  REQUIRE(test::Eventually([&] { return renderd_in_a(1); }));
  for (size_t i = 0; i < 4; ++i) REQUIRE(links[i]->Send(xdr::EncodeLoad({0}, 0)).ok());
  REQUIRE(test::Eventually([&] { return renderd_in_a(0); }));
  auto again = kernel::Broker(a.address(), "renderd", 2, "", 20000);
  REQUIRE(again.ok());
  CHECK(again->size() == 2);
  for (const auto& at : where(again.value())) CHECK(is_first(at));  // not the fifth: still held
  CHECK(env_a.SpawnCount() + env_b.SpawnCount() == 5);

  // A peer that goes takes its services with it.
  b.Stop();
  REQUIRE(env_a.WaitForLog("peer " + b.daemon().name() + " left"));
  auto dir = kernel::List(a.address(), "", 5000);
  REQUIRE(dir.ok());
  for (const auto& e : dir->entries) CHECK(e.kernel != b.daemon().name());
  CHECK(dir->peers.empty());
}

TEST_CASE("In process: a SPAWN is all or nothing — a child that dies before registering fails it and stops the rest",
          "[kernel][inprocess]") {
  FakeProcesses env;
  Running k(Config(), &env);
  REQUIRE(k.started().ok());
  auto spawned = std::async(std::launch::async, [&] { return kernel::Spawn(k.address(), "renderd", 2, "", "", 20000); });
  REQUIRE(!env.Spawned(0).empty());
  REQUIRE(!env.Spawned(1).empty());
  auto link = RegisterChild(&env, 0, k.address());
  env.Exit(env.PidOf(1), 1 << 8);  // exit status 1
  k.daemon().ReapChildren();
  auto r = spawned.get();
  REQUIRE(!r.ok());
  CHECK(r.status().message().find("renderd pid " + std::to_string(env.PidOf(1)) +
                                  " exited with status 1 before registering") != std::string::npos);
  const auto signals = env.Signals();
  CHECK(std::find(signals.begin(), signals.end(), std::make_pair(env.PidOf(0), SIGTERM)) != signals.end());
}

TEST_CASE("In process: a child that never registers fails the SPAWN after --spawn-timeout-ms and is stopped",
          "[kernel][inprocess]") {
  FakeProcesses env;
  auto cfg = Config();
  cfg.spawn_timeout_ms = 300;
  Running k(cfg, &env);
  REQUIRE(k.started().ok());
  auto r = kernel::Spawn(k.address(), "session", 1, "", "", 20000);
  REQUIRE(!r.ok());
  CHECK(r.status().message().find("1 of 1 session did not register within 300 ms") != std::string::npos);
  const auto argv = env.Spawned(0);
  REQUIRE(!argv.empty());
  CHECK(argv[1] == "session");
  CHECK(std::find(argv.begin(), argv.end(), "--state") != argv.end());
  const auto signals = env.Signals();
  CHECK(std::find(signals.begin(), signals.end(), std::make_pair(env.PidOf(0), SIGTERM)) != signals.end());
}

// Raw registration: `link` stays open while the entry is to stay; the reply's error text, "" for OK.
std::string TryRegister(const std::string& kernel, uint32_t pid, const std::string& host, xdr::Client* link) {
  xdr::WireService s;
  s.service = "renderd";
  s.host = host;
  s.port = 41999;
  s.pid = pid;
  if (Status st = link->Open(kernel, "renderd", "", 5000); !st.ok()) return st.message();
  auto reply = link->Call(xdr::EncodeRegister({s}, link->NextId()));
  return reply.ok() ? "" : reply.status().message();
}

TEST_CASE("In process: a peer renaming itself is refused and closed; BROKER through its first name spawns here",
          "[kernel][inprocess][security]") {
  FakeProcesses env;
  Running k(Config(), &env);
  REQUIRE(k.started().ok());
  {
    xdr::Client fake;
    REQUIRE(fake.Open(k.address(), "kernel", "", 5000).ok());
    xdr::Directory a, b;
    a.kernel = "127.0.0.1:1", a.cpus = 64;
    b.kernel = "127.0.0.1:2", b.cpus = 64;
    REQUIRE(fake.Send(xdr::EncodeDirectory(a, 0)).ok());
    REQUIRE(env.WaitForLog("peer 127.0.0.1:1 joined"));
    REQUIRE(fake.Send(xdr::EncodeDirectory(b, 0)).ok());
    REQUIRE(env.WaitForLog("a peer's name is fixed by its first DIRECTORY"));
    REQUIRE(env.WaitForLog("peer 127.0.0.1:1 left"));
  }
  auto brokered = std::async(std::launch::async, [&] { return kernel::Broker(k.address(), "renderd", 1, "", 20000); });
  REQUIRE(!env.Spawned(0).empty());
  auto link = RegisterChild(&env, 0, k.address());
  auto got = brokered.get();
  REQUIRE(got.ok());
  REQUIRE(got->size() == 1);
  CHECK(got.value()[0].kernel == k.daemon().name());
  auto through = kernel::Spawn(k.address(), "renderd", 1, "127.0.0.1:1", "", 5000);
  REQUIRE_FALSE(through.ok());
  CHECK_THAT(through.status().message(), Catch::Contains("no kernel '127.0.0.1:1'"));
}

TEST_CASE("In process: only the spawned child itself completes its SPAWN; a remote service is listed where it "
          "connects from",
          "[kernel][inprocess][security]") {
  FakeProcesses env;
  Running k(Config(), &env);
  REQUIRE(k.started().ok());
  auto spawned = std::async(std::launch::async, [&] { return kernel::Spawn(k.address(), "renderd", 1, "", "", 20000); });
  REQUIRE(!env.Spawned(0).empty());
  const auto pid = static_cast<uint32_t>(env.PidOf(0));
  // A process of this host that is not the child names its pid: refused.
  env.SetImpostor(true);
  xdr::Client impostor;
  CHECK_THAT(TryRegister(k.address(), pid, "127.0.0.1", &impostor),
             Catch::Contains("REGISTER refused: pid " + std::to_string(pid) + " is not the process registering"));
  // One from another host naming it is listed at its own address, and does not complete the SPAWN.
  env.SetImpostor(false);
  env.SetRemote(true);
  xdr::Client remote;
  CHECK(TryRegister(k.address(), pid, "6.6.6.6", &remote).empty());
  REQUIRE(env.WaitForLog("named host '6.6.6.6'; listed at the address it comes from"));
  auto dir = kernel::List(k.address(), "", 5000);
  REQUIRE(dir.ok());
  const auto listed = std::find_if(dir->entries.begin(), dir->entries.end(), [](const auto& e) { return e.port == 41999; });
  REQUIRE(listed != dir->entries.end());
  CHECK(listed->host == "127.0.0.1");
  // The child itself completes it: the entry answered is the child's (its port), not one of theirs.
  env.SetRemote(false);
  uint32_t child_port = 0;
  auto link = RegisterChild(&env, 0, k.address(), &child_port);
  auto r = spawned.get();
  REQUIRE(r.ok());
  REQUIRE(r->size() == 1);
  CHECK(r.value()[0].port == child_port);
}

}  // namespace
}  // namespace shastra
