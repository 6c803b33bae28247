// Integration: real `shastra kernel` processes on 127.0.0.1 (different ports standing in for
// hosts), the servers they spawn, the tools that talk to them.
#include <catch2/catch.hpp>

#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>

#include <algorithm>
#include <future>

#include "kernel/kernel.h"
#include "tests/test_util.h"
#include "xdr/conn.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

using test::Process;
using test::TempDir;

std::string StartKernel(Process* p, const TempDir& dir, const std::string& name, std::vector<std::string> extra = {},
                        const std::string& listen = "127.0.0.1:0") {
  std::vector<std::string> args = {"--heartbeat-ms", "200", "--renderd-threads", "1"};
  args.insert(args.end(), extra.begin(), extra.end());
  const std::string address = test::StartDaemon(p, "kernel", args, dir.file(name + ".log"), listen);
  REQUIRE(!address.empty());
  return address;
}

std::vector<xdr::WireService> Services(const std::string& kernel, const std::string& role, const std::string& secret = "") {
  auto dir = kernel::List(kernel, secret, 5000);
  REQUIRE(dir.ok());
  std::vector<xdr::WireService> out;
  for (const auto& e : dir->entries) {
    if (e.service == role) out.push_back(e);
  }
  return out;
}

using test::Eventually;

bool ProcessAlive(int pid) { return ::kill(pid, 0) == 0; }

TEST_CASE("A kernel spawns render servers, lists them, and drops one that is killed", "[kernel][integration]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k");
  auto spawned = test::RunShastra({"spawn", "renderd", "--kernel", ka, "--count", "2"});
  INFO(spawned.err);
  REQUIRE(spawned.exit_code == 0);
  CHECK(std::count(spawned.out.begin(), spawned.out.end(), '\n') == 2);
  CHECK_THAT(spawned.out, Catch::Contains("renderd 127.0.0.1:") && Catch::Contains("on kernel " + ka));
  auto servers = Services(ka, "renderd");
  REQUIRE(servers.size() == 2);
  auto ls = test::RunShastra({"ls", "--kernel", ka});
  REQUIRE(ls.exit_code == 0);
  CHECK_THAT(ls.out, Catch::Contains("SERVICE") && Catch::Contains("kernel") &&
                         Catch::Contains(std::to_string(servers[0].pid)) && Catch::Contains(std::to_string(servers[1].pid)));
  // SIGKILL one: it leaves the directory; the other stays.
  ::kill(static_cast<int>(servers[0].pid), SIGKILL);
  CHECK(Eventually([&] { return Services(ka, "renderd").size() == 1; }));
  CHECK(Services(ka, "renderd")[0].pid == servers[1].pid);
  // The connection drops first (the entry goes), the reaping of the process follows.
  CHECK(Eventually([&] { return test::ReadFileBytes(dir.file("k.log")).find("killed by signal 9") != std::string::npos; }));
  const std::string log = test::ReadFileBytes(dir.file("k.log"));
  CHECK_THAT(log, Catch::Contains("spawned renderd pid") && Catch::Contains("registered") &&
                      Catch::Contains("left the directory"));
  // SIGTERM stops the kernel and takes its children down.
  k.Kill(SIGTERM);
  CHECK(Eventually([&] { return !ProcessAlive(static_cast<int>(servers[1].pid)); }));
}

TEST_CASE("A kernel restarted on its port lists its host's render server and session manager again",
          "[kernel][integration]") {
  TempDir dir;
  auto k = std::make_unique<Process>();
  const std::string ka = StartKernel(k.get(), dir, "k1");
  Process r, m;
  REQUIRE(!test::StartDaemon(&r, "renderd", {"--threads", "1", "--kernel", ka}, dir.file("r.log")).empty());
  REQUIRE(!test::StartDaemon(&m, "session", {"--kernel", ka, "--name", "review"}, dir.file("m.log")).empty());
  auto listed = [&] {
    auto d = kernel::List(ka, "", 5000);
    if (!d.ok()) return false;
    bool renderd = false, session = false;
    for (const auto& e : d->entries) {
      renderd = renderd || (e.service == "renderd" && e.pid == static_cast<uint32_t>(r.pid()));
      session = session || (e.service == "session" && e.user == "review" && e.pid == static_cast<uint32_t>(m.pid()));
    }
    return renderd && session;
  };
  CHECK(Eventually(listed));
  k->Kill(SIGKILL);
  k = std::make_unique<Process>();
  StartKernel(k.get(), dir, "k2", {}, ka);  // the same address: the links come back by themselves
  CHECK(Eventually(listed, 30));
  for (const char* log : {"r.log", "m.log"}) {
    INFO(log);
    // The kernel lists a daemon when its REGISTER arrives; the daemon logs the line when the
    // answer comes back, a moment later.
    std::string text;
    CHECK(Eventually([&] {
      text = test::ReadFileBytes(dir.file(log));
      return text.find("registered with kernel") != text.rfind("registered with kernel");  // twice
    }));
    CHECK_THAT(text, Catch::Contains("link lost"));
  }
}

TEST_CASE("Kernels peer into one environment: spawn through a peer, convergence after join, loss and return",
          "[kernel][integration]") {
  TempDir dir;
  // With a shared secret: only then does a kernel dial the peers its peers list.
  const std::string secret_file = dir.file("secret");
  test::WriteFile(secret_file, "one environment, one secret 0123\n");
  ::chmod(secret_file.c_str(), 0600);
  const std::string secret = xdr::ReadSecretFile(secret_file).value();
  auto Services = [&](const std::string& kernel, const std::string& role) { return shastra::Services(kernel, role, secret); };
  const std::vector<std::string> auth = {"--secret-file", secret_file};
  auto with = [&](std::vector<std::string> args) {
    args.insert(args.end(), auth.begin(), auth.end());
    return args;
  };
  Process a, b, c;
  const std::string ka = StartKernel(&a, dir, "a", auth);
  const std::string kb = StartKernel(&b, dir, "b", with({"--peer", ka}));
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 2 && Services(kb, "kernel").size() == 2; }));
  // C joins through B only; A learns it from B's peer list (full mesh).
  const std::string kc = StartKernel(&c, dir, "c", with({"--peer", kb}));
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 3; }));
  // Spawn on C by asking A: forwarded, and A knows the new server at once.
  auto got = kernel::Spawn(ka, "renderd", 1, kc, secret, 20000);
  REQUIRE(got.ok());
  REQUIRE(got->size() == 1);
  CHECK(got.value()[0].kernel == kc);
  auto on_a = Services(ka, "renderd");
  REQUIRE(on_a.size() == 1);
  CHECK(on_a[0].pid == got.value()[0].pid);
  CHECK(Eventually([&] { return Services(kb, "renderd").size() == 1; }));
  // A spawn for a kernel nobody knows names the known ones.
  auto bad = kernel::Spawn(ka, "renderd", 1, "127.0.0.1:1", secret, 5000);
  REQUIRE_FALSE(bad.ok());
  CHECK_THAT(bad.status().message(), Catch::Contains("no kernel") && Catch::Contains(kb) && Catch::Contains(kc));
  // C dies: its services leave everyone's directory (its renderd dies with it).
  const int c_port = test::PortOf(kc);
  c.Kill(SIGKILL);
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 2 && Services(ka, "renderd").empty(); }));
  CHECK(Eventually([&] { return !ProcessAlive(static_cast<int>(got.value()[0].pid)); }));
  // C comes back on its port and rejoins.
  Process c2;
  StartKernel(&c2, dir, "c2", with({"--peer", kb}), "127.0.0.1:" + std::to_string(c_port));
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 3; }));
  // B stops answering (SIGSTOP): after three missed heartbeats A drops it, and takes it back when it resumes.
  ::kill(b.pid(), SIGSTOP);
  CHECK(Eventually([&] {
    auto k = Services(ka, "kernel");
    return std::none_of(k.begin(), k.end(), [&](const auto& e) { return e.kernel == kb; });
  }));
  ::kill(b.pid(), SIGCONT);
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 3; }));
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("no heartbeat for 600 ms") && Catch::Contains("joined"));
}

TEST_CASE("A brokered render equals the local render, and still works after a spawned server is killed",
          "[kernel][integration]") {
  TempDir dir;
  Process a, b;
  const std::string ka = StartKernel(&a, dir, "a");
  const std::string kb = StartKernel(&b, dir, "b", {"--peer", ka});
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 2; }));
  REQUIRE(test::RunShastra({"phantom", "--size", "48x48x32", "-o", dir.file("p.nrrd")}).exit_code == 0);
  const std::vector<std::string> view = {"--size", "96x80", "--azimuth", "25", "--shading", "zbuffer"};
  auto with = [&](std::vector<std::string> args) {
    args.insert(args.end(), view.begin(), view.end());
    return args;
  };
  REQUIRE(test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("local.png")})).exit_code == 0);
  auto r = test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("b1.png"), "--kernel", ka, "--nservers", "2",
                                  "--partition", "equal:16"}));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("on 2 servers"));
  CHECK(test::ReadFileBytes(dir.file("b1.png")) == test::ReadFileBytes(dir.file("local.png")));
  // The two servers were spread over both hosts (each had no load), and are reused next time.
  auto servers = Services(ka, "renderd");
  REQUIRE(servers.size() == 2);
  CHECK(servers[0].kernel != servers[1].kernel);
  ::kill(static_cast<int>(servers[0].pid), SIGKILL);
  // The survivor was held for the first render until A heard that its client came (a load); it is
  // idle again once that client has gone (its load, clients and cells, back to 0).
  CHECK(Eventually([&] {
    return test::ReadFileBytes(dir.file("a.log")).find("renderd " + kernel::Location(servers[1]) + " reached by its client") !=
           std::string::npos;
  }));
  CHECK(Eventually([&] {
    auto left = Services(ka, "renderd");
    return left.size() == 1 && left[0].load == 0;
  }));
  r = test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("b2.png"), "--kernel", ka, "--nservers", "2"}));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("b2.png")) == test::ReadFileBytes(dir.file("local.png")));
  auto now = Services(ka, "renderd");
  CHECK(now.size() == 2);  // the survivor reused, one new spawned
  CHECK(std::any_of(now.begin(), now.end(), [&](const auto& e) { return e.pid == servers[1].pid; }));
}

TEST_CASE("Simultaneous BROKER requests never get the same idle server: each is held until its client comes",
          "[kernel][integration]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k");
  REQUIRE(test::RunShastra({"spawn", "renderd", "--kernel", ka, "--count", "2"}).exit_code == 0);
  REQUIRE(Services(ka, "renderd").size() == 2);
  // Two jobs at once, one server each: two different idle servers, nothing spawned.
  auto one = std::async(std::launch::async, [&] { return kernel::Broker(ka, "renderd", 1, "", 20000); });
  auto two = std::async(std::launch::async, [&] { return kernel::Broker(ka, "renderd", 1, "", 20000); });
  auto a = one.get(), b = two.get();
  REQUIRE(a.ok());
  REQUIRE(b.ok());
  REQUIRE(a->size() == 1);
  REQUIRE(b->size() == 1);
  CHECK(kernel::Location(a.value()[0]) != kernel::Location(b.value()[0]));
  CHECK(Services(ka, "renderd").size() == 2);
  // Neither client has come yet: a third job gets a new server.
  auto c = kernel::Broker(ka, "renderd", 1, "", 20000);
  REQUIRE(c.ok());
  REQUIRE(c->size() == 1);
  CHECK(kernel::Location(c.value()[0]) != kernel::Location(a.value()[0]));
  CHECK(kernel::Location(c.value()[0]) != kernel::Location(b.value()[0]));
  CHECK(Services(ka, "renderd").size() == 3);
  // a's client comes (a real render on it) and goes: a is idle again and is what the next job gets.
  REQUIRE(test::RunShastra({"phantom", "--size", "24x24x16", "-o", dir.file("p.nrrd")}).exit_code == 0);
  auto r = test::RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("a.png"), "--size", "48x48", "--servers",
                             kernel::Location(a.value()[0])});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(Eventually([&] {
    return test::ReadFileBytes(dir.file("k.log")).find("renderd " + kernel::Location(a.value()[0]) +
                                                        " reached by its client") != std::string::npos;
  }));
  CHECK(Eventually([&] {
    for (const auto& e : Services(ka, "renderd")) {
      if (kernel::Location(e) == kernel::Location(a.value()[0])) return e.load == 0;
    }
    return false;
  }));
  auto d = kernel::Broker(ka, "renderd", 1, "", 20000);
  REQUIRE(d.ok());
  REQUIRE(d->size() == 1);
  CHECK(kernel::Location(d.value()[0]) == kernel::Location(a.value()[0]));
  CHECK(Services(ka, "renderd").size() == 3);
  CHECK_THAT(test::ReadFileBytes(dir.file("k.log")), Catch::Contains("idle ones held for earlier requests"));
}

TEST_CASE("IPv6: kernels on [::1] peer, list, spawn and broker a render equal to the local one", "[kernel][integration]") {
  if (!test::HaveIpv6Loopback()) {
    test::Skip("this host cannot listen on [::1] (IPv6 is off here)");
    return;
  }
  TempDir dir;
  Process a, b;
  const std::string ka = StartKernel(&a, dir, "a", {}, "[::1]:0");
  REQUIRE(ka.rfind("[::1]:", 0) == 0);
  const std::string kb = StartKernel(&b, dir, "b", {"--peer", ka}, "[::1]:0");
  CHECK(Eventually([&] { return Services(ka, "kernel").size() == 2 && Services(kb, "kernel").size() == 2; }));
  REQUIRE(test::RunShastra({"phantom", "--size", "40x40x24", "-o", dir.file("p.nrrd")}).exit_code == 0);
  const std::vector<std::string> view = {"--size", "80x64", "--azimuth", "30"};
  auto with = [&](std::vector<std::string> args) {
    args.insert(args.end(), view.begin(), view.end());
    return args;
  };
  REQUIRE(test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("local.png")})).exit_code == 0);
  auto r = test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("v6.png"), "--kernel", ka, "--nservers", "2",
                                  "--partition", "equal:16"}));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK_THAT(r.out, Catch::Contains("on 2 servers"));
  CHECK(test::ReadFileBytes(dir.file("v6.png")) == test::ReadFileBytes(dir.file("local.png")));
  // Spawned servers listen on the kernel's address too, and every address is listed bracketed.
  auto ls = test::RunShastra({"ls", "--kernel", kb});
  REQUIRE(ls.exit_code == 0);
  CHECK_THAT(ls.out, Catch::Contains(ka) && Catch::Contains(kb) && Catch::Contains("renderd  [::1]:"));
  for (const auto& e : Services(ka, "renderd")) CHECK(kernel::Location(e).rfind("[::1]:", 0) == 0);
  // An IPv6 address without brackets is refused with the form to use, naming the flag.
  auto bad = test::RunShastra({"ls", "--kernel", ka.substr(1, ka.find(']') - 1) + ka.substr(ka.find(']') + 1)});
  CHECK(bad.exit_code != 0);
  CHECK_THAT(bad.err, Catch::Contains("goes in brackets") && Catch::Contains(ka));
  bad = test::RunShastra({"kernel", "--listen", "::1:0"});
  CHECK(bad.exit_code == 2);
  CHECK_THAT(bad.err, Catch::Contains("--listen") && Catch::Contains("[::1]:0"));
}

TEST_CASE("Kernel authentication: the right secret passes; a wrong, missing or replayed one is refused",
          "[kernel][integration]") {
  TempDir dir;
  const std::string secret_file = dir.file("secret");
  test::WriteFile(secret_file, "correct horse battery staple 42\n");
  ::chmod(secret_file.c_str(), 0600);
  const std::string wrong_file = dir.file("wrong");
  test::WriteFile(wrong_file, "an entirely different secret!!\n");
  ::chmod(wrong_file.c_str(), 0600);
  Process k;
  const std::string ka = StartKernel(&k, dir, "k", {"--secret-file", secret_file});
  const std::string secret = xdr::ReadSecretFile(secret_file).value();

  auto ok = test::RunShastra({"spawn", "renderd", "--kernel", ka, "--secret-file", secret_file});
  INFO(ok.err);
  REQUIRE(ok.exit_code == 0);
  auto none = test::RunShastra({"ls", "--kernel", ka});
  CHECK(none.exit_code == 1);
  CHECK_THAT(none.err, Catch::Contains("authentication required") && Catch::Contains("--secret-file"));
  auto wrong = test::RunShastra({"ls", "--kernel", ka, "--secret-file", wrong_file});
  CHECK(wrong.exit_code == 1);
  CHECK_THAT(wrong.err, Catch::Contains("could not prove the shared secret"));
  // The spawned server inherited the secret: without it, it refuses too; with it, it serves.
  auto servers = Services(ka, "renderd", secret);
  REQUIRE(servers.size() == 1);
  {
    xdr::Client c;
    REQUIRE(c.Open(kernel::Location(servers[0]), "client", "", 5000).ok());
    auto reply = c.Call(xdr::EncodeList(1));
    REQUIRE_FALSE(reply.ok());
    CHECK_THAT(reply.status().message(), Catch::Contains("authentication required"));
    xdr::Client d;
    CHECK(d.Open(kernel::Location(servers[0]), "client", secret, 5000).ok());
  }
  // The challenge-response runs only inside TLS (its replay is refused: tests/handshake_test.cc): a
  // plaintext AUTH_BEGIN, even with a correct response ready, is refused.
  xdr::Client plain;
  REQUIRE(plain.Open(ka, "client", "", 5000).ok());  // HELLO only
  REQUIRE(plain.Send(xdr::EncodeAuthBegin({xdr::RandomNonce()}, 0)).ok());
  auto refused = plain.Receive();
  REQUIRE(refused.ok());
  xdr::Decoder d(refused->data(), refused->size());
  xdr::Header h;
  REQUIRE(xdr::DecodeHeader(&d, &h));
  CHECK(h.type == static_cast<uint32_t>(xdr::MsgType::kError));
  CHECK_THAT(xdr::ErrorText(&d), Catch::Contains("authentication required") && Catch::Contains("only TLS"));
  const std::string log = test::ReadFileBytes(dir.file("k.log"));
  CHECK_THAT(log, Catch::Contains("auth ok") && Catch::Contains("auth refused") && Catch::Contains("wrong secret"));
  // Listening beyond loopback without a secret is refused at start-up, with the way out.
  auto open = test::RunShastra({"kernel", "--listen", "0.0.0.0:0"});
  CHECK(open.exit_code == 2);
  CHECK_THAT(open.err, Catch::Contains("--secret-file") && Catch::Contains("--insecure"));
  auto open_renderd = test::RunShastra({"renderd", "--listen", "0.0.0.0:0"});
  CHECK(open_renderd.exit_code == 2);
  CHECK_THAT(open_renderd.err, Catch::Contains("use this server") && Catch::Contains("--insecure"));
  auto loose = test::RunShastra({"kernel", "--listen", "127.0.0.1:0", "--secret-file", dir.file("missing")});
  CHECK(loose.exit_code == 1);
  test::WriteFile(dir.file("open"), "readable by everyone, long enough\n");
  ::chmod(dir.file("open").c_str(), 0644);
  auto readable = test::RunShastra({"ls", "--kernel", "127.0.0.1:1", "--secret-file", dir.file("open")});
  CHECK(readable.exit_code == 2);  // a usage problem: the fix is a chmod
  CHECK_THAT(readable.err, Catch::Contains("chmod 600"));
}

TEST_CASE("A kernel answers bad requests with ERROR and keeps serving", "[kernel][integration]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k", {"--state-dir", dir.path()});
  auto role = test::RunShastra({"spawn", "paint", "--kernel", ka});
  CHECK(role.exit_code == 1);
  CHECK_THAT(role.err, Catch::Contains("unknown role") && Catch::Contains("renderd"));
  auto session = test::RunShastra({"spawn", "session", "--kernel", ka});
  INFO(session.err);
  CHECK(session.exit_code == 0);
  CHECK_THAT(session.out, Catch::StartsWith("session 127.0.0.1:"));
  {
    // Garbage after a valid HELLO: ERROR, this connection closes.
    xdr::Client c;
    REQUIRE(c.Open(ka, "client", "", 5000).ok());
    std::vector<uint8_t> junk = {'S', 'H', 'S', 'T', 0, 0, 0, 2, 0, 0, 0, 99, 0, 0, 0, 1};
    auto reply = c.Call(junk);
    REQUIRE_FALSE(reply.ok());
    CHECK_THAT(reply.status().message(), Catch::Contains("is not served by the kernel"));
    // A LOAD from a connection that never registered is refused, and the connection stays.
    xdr::Client d;
    REQUIRE(d.Open(ka, "client", "", 5000).ok());
    auto load = d.Call(xdr::EncodeLoad({3}, 5));
    REQUIRE_FALSE(load.ok());
    CHECK_THAT(load.status().message(), Catch::Contains("not registered"));
    CHECK(d.Call(xdr::EncodeList(6)).ok());
  }
  // And it still serves everyone.
  auto ls = test::RunShastra({"ls", "--kernel", ka});
  CHECK(ls.exit_code == 0);
  auto nothing = test::RunShastra({"ls", "--kernel", "127.0.0.1:1"});
  CHECK(nothing.exit_code == 1);
  CHECK_THAT(nothing.err, Catch::Contains("kernel 127.0.0.1:1"));
}

// Two network namespaces joined by a veth pair: two hosts with their own addresses. Removed
// (with everything in them) on destruction. ok() is false where namespaces cannot be made.
class TwoHosts {
 public:
  TwoHosts() {
    const std::string id = std::to_string(::getpid() % 100000);
    a_ = "shk-a-" + id, b_ = "shk-b-" + id;
    const std::string va = "shka" + id, vb = "shkb" + id;
    ok_ = Sh("ip netns add " + a_) && Sh("ip netns add " + b_) && Sh("ip link add " + va + " type veth peer name " + vb) &&
          Sh("ip link set " + va + " netns " + a_) && Sh("ip link set " + vb + " netns " + b_) &&
          Sh("ip -n " + a_ + " addr add 10.79.0.1/24 dev " + va) && Sh("ip -n " + b_ + " addr add 10.79.0.2/24 dev " + vb) &&
          Sh("ip -n " + a_ + " link set " + va + " up") && Sh("ip -n " + b_ + " link set " + vb + " up") &&
          Sh("ip -n " + a_ + " link set lo up") && Sh("ip -n " + b_ + " link set lo up");
  }
  ~TwoHosts() {
    Sh("ip netns del " + a_);
    Sh("ip netns del " + b_);
  }
  bool ok() const { return ok_; }
  std::vector<std::string> In(int host) const { return {"/usr/sbin/ip", "netns", "exec", host == 0 ? a_ : b_}; }

 private:
  static bool Sh(const std::string& cmd) { return std::system((cmd + " 2>/dev/null").c_str()) == 0; }
  std::string a_, b_;
  bool ok_ = false;
};

TEST_CASE("Kernels on two hosts (network namespaces) broker a render across both, authenticated",
          "[kernel][integration][netns]") {
  TwoHosts hosts;
  if (!hosts.ok() || ::access("/usr/sbin/ip", X_OK) != 0) {
    test::Skip("network namespaces cannot be made here (needs root and ip); the loopback tests cover the same code");
    return;
  }
  TempDir dir;
  ::chmod(dir.path().c_str(), 0755);
  const std::string secret_file = dir.file("secret");
  test::WriteFile(secret_file, "two hosts share this secret 0123456789\n");
  ::chmod(secret_file.c_str(), 0600);
  Process a, b;
  const std::vector<std::string> common = {"--secret-file", secret_file, "--heartbeat-ms", "200", "--renderd-threads", "1"};
  const std::string ka = test::StartDaemon(&a, "kernel", common, dir.file("a.log"), "10.79.0.1:0", hosts.In(0));
  REQUIRE(!ka.empty());
  std::vector<std::string> peer = common;
  peer.insert(peer.end(), {"--peer", ka});
  const std::string kb = test::StartDaemon(&b, "kernel", peer, dir.file("b.log"), "10.79.0.2:0", hosts.In(1));
  REQUIRE(!kb.empty());
  auto ls = [&] { return test::RunShastra({"ls", "--kernel", ka, "--secret-file", secret_file}, hosts.In(0)); };
  CHECK(Eventually([&] { return ls().out.find(kb) != std::string::npos; }));
  REQUIRE(test::RunShastra({"phantom", "--size", "40x40x30", "-o", dir.file("p.nrrd")}).exit_code == 0);
  const std::vector<std::string> view = {"--size", "80x64", "--azimuth", "30", "--partition", "equal:16"};
  auto with = [&](std::vector<std::string> args) {
    args.insert(args.end(), view.begin(), view.end());
    return args;
  };
  REQUIRE(test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("local.png")})).exit_code == 0);
  auto r = test::RunShastra(with({"render", dir.file("p.nrrd"), "-o", dir.file("two.png"), "--kernel", ka, "--nservers",
                                  "2", "--secret-file", secret_file, "--show-partition", dir.file("cells.png")}),
                            hosts.In(0));
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("two.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK(test::DrawnOver(dir.file("cells.png"), dir.file("local.png")));
  const std::string listing = ls().out;
  CHECK_THAT(listing, Catch::Contains("10.79.0.1:") && Catch::Contains("10.79.0.2:"));
  // One server on each host, each reached at its own address.
  CHECK(std::count(listing.begin(), listing.end(), '\n') == 5);  // header, 2 kernels, 2 renderd
  // Without the secret, the other host's kernel refuses.
  auto refused = test::RunShastra({"ls", "--kernel", kb}, hosts.In(0));
  CHECK(refused.exit_code == 1);
  CHECK_THAT(refused.err, Catch::Contains("authentication required"));
}

}  // namespace
}  // namespace shastra
