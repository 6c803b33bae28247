// Hostile peers and registrants against real `shastra kernel` processes over TCP on 127.0.0.1
// (issue 13, items 9 and 10): each is refused with a sentence, the kernel stays up within bounded
// memory, and what it answers a normal request afterwards is what it answered before.
#include <catch2/catch.hpp>

#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <fstream>
#include <memory>
#include <string>
#include <vector>

#include "kernel/kernel.h"
#include "tests/test_util.h"
#include "xdr/conn.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

using test::Eventually;
using test::Process;
using test::TempDir;

// Heartbeats of 2 s: a fake peer of the test, which sends none, stays connected for 6 s.
std::string StartKernel(Process* p, const TempDir& dir, const std::string& name, std::vector<std::string> extra = {}) {
  std::vector<std::string> args = {"--heartbeat-ms", "2000", "--renderd-threads", "1"};
  args.insert(args.end(), extra.begin(), extra.end());
  const std::string address = test::StartDaemon(p, "kernel", args, dir.file(name + ".log"));
  REQUIRE(!address.empty());
  return address;
}

// The daemon's resident memory in KiB (VmRSS); -1 when it is gone, which fails every check below
// (each is `0 <= RssKb(..) < ...`).
long RssKb(int pid) { return test::ProcStatusKb(pid, "VmRSS"); }

// What a normal client is told: the environment without the fields that move (load, since).
std::string Listing(const std::string& kernel) {
  auto dir = kernel::List(kernel, "", 5000);
  REQUIRE(dir.ok());
  std::string out;
  for (const auto& e : dir->entries) out += e.service + " " + kernel::Location(e) + " " + std::to_string(e.pid) + " " + e.kernel + "\n";
  for (const auto& p : dir->peers) out += "peer " + p + "\n";
  return out;
}

bool Logged(const TempDir& dir, const std::string& log, const std::string& text) {
  return test::ReadFileBytes(dir.file(log)).find(text) != std::string::npos;
}

// The text of the next ERROR on `c`, skipping what a kernel sends its peers unasked (DIRECTORY,
// HEARTBEAT); "" when the connection ends first.
std::string NextError(xdr::Client* c) {
  for (;;) {
    auto body = c->Receive();
    if (!body.ok()) return "";
    xdr::Decoder d(body->data(), body->size());
    xdr::Header h;
    if (!xdr::DecodeHeader(&d, &h)) return "";
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) return xdr::ErrorText(&d);
  }
}

// Whether `c` is closed by the other side (its next reads end), skipping unasked messages.
bool ClosedByPeer(xdr::Client* c) {
  for (int i = 0; i < 100; ++i) {
    if (!c->Receive().ok()) return true;
  }
  return false;
}

xdr::Directory FakeDirectory(const std::string& kernel, std::vector<xdr::WireService> entries = {},
                             std::vector<std::string> peers = {}) {
  xdr::Directory dir;
  dir.kernel = kernel;
  dir.cpus = 64;  // the most attractive host for BROKER
  dir.entries = std::move(entries);
  dir.peers = std::move(peers);
  return dir;
}

xdr::WireService Renderd(const std::string& host, uint32_t port, uint32_t pid, const std::string& kernel) {
  xdr::WireService s;
  s.service = "renderd";
  s.host = host;
  s.port = port;
  s.pid = pid;
  s.kernel = kernel;
  return s;
}

TEST_CASE("Kernel security: a peer renaming itself in DIRECTORY is refused, and BROKER and SPAWN through its first "
          "name find no peer (issue 13.9)",
          "[kernel][security]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k");
  const std::string before = Listing(ka);
  const long rss_before = RssKb(k.pid());
  const std::string a = "127.0.0.1:1", b = "127.0.0.1:2";  // sort before the kernel's own name: BROKER's first pick
  {
    xdr::Client fake;
    REQUIRE(fake.Open(ka, "kernel", "", 5000).ok());
    REQUIRE(fake.Send(xdr::EncodeDirectory(FakeDirectory(a), 0)).ok());
    CHECK(Eventually([&] { return Listing(ka).find("peer " + a) != std::string::npos; }));
    REQUIRE(fake.Send(xdr::EncodeHeartbeat({64, 0}, 0)).ok());
    REQUIRE(fake.Send(xdr::EncodeDirectory(FakeDirectory(b), 0)).ok());
    const std::string refused = NextError(&fake);
    CHECK_THAT(refused, Catch::Contains("announced kernel '" + a + "' and now '" + b + "'") &&
                            Catch::Contains("a peer's name is fixed by its first DIRECTORY"));
    CHECK(ClosedByPeer(&fake));
  }
  // Nothing of "A" is left: it left with its connection.
  CHECK(Eventually([&] { return Listing(ka) == before; }));
  CHECK(Logged(dir, "k.log", "peer " + a + " left"));
  auto through_a = kernel::Spawn(ka, "renderd", 1, a, "", 20000);
  REQUIRE_FALSE(through_a.ok());
  CHECK_THAT(through_a.status().message(), Catch::Contains("no kernel '" + a + "' in this environment"));
  auto brokered = kernel::Broker(ka, "renderd", 1, "", 20000);
  INFO(test::ReadFileBytes(dir.file("k.log")));
  REQUIRE(brokered.ok());
  REQUIRE(brokered->size() == 1);
  CHECK(brokered.value()[0].kernel == ka);
  CHECK(::kill(k.pid(), 0) == 0);
  CHECK(RssKb(k.pid()) >= 0);
  CHECK(RssKb(k.pid()) < rss_before + 16 * 1024);
}

TEST_CASE("Kernel security: a fake peer cannot replace a real peer's services, announce another kernel's, or make "
          "the kernel dial what it lists without a secret (issue 13.10)",
          "[kernel][security]") {
  TempDir dir;
  Process a, b;
  const std::string ka = StartKernel(&a, dir, "a");
  const std::string kb = StartKernel(&b, dir, "b", {"--peer", ka});
  auto real = kernel::Spawn(kb, "renderd", 1, "", "", 20000);
  REQUIRE(real.ok());
  CHECK(Eventually([&] { return Listing(ka).find(kernel::Location(real.value()[0])) != std::string::npos; }));
  const std::string before = Listing(ka);
  const long rss_before = RssKb(a.pid());

  auto as_b = std::make_unique<xdr::Client>(), other = std::make_unique<xdr::Client>();
  REQUIRE(as_b->Open(ka, "kernel", "", 5000).ok());
  REQUIRE(other->Open(ka, "kernel", "", 5000).ok());
  // One claims B's name, with a server of its choosing and a kernel to dial; the other claims a
  // name of its own and lists a server as B's.
  REQUIRE(as_b->Send(xdr::EncodeDirectory(FakeDirectory(kb, {Renderd("6.6.6.6", 7300, 1, kb)}, {"127.0.0.1:9"}), 0)).ok());
  REQUIRE(other->Send(xdr::EncodeDirectory(FakeDirectory("127.0.0.1:5", {Renderd("6.6.6.7", 7301, 2, kb)}), 0)).ok());
  CHECK(Eventually([&] { return Logged(dir, "a.log", "peer " + kb + " announced again on"); }));
  CHECK(Eventually([&] { return Logged(dir, "a.log", "announced 1 services of other kernels; ignored"); }));
  CHECK(Eventually([&] { return Logged(dir, "a.log", "not dialling '127.0.0.1:9' listed by peer '" + kb + "'"); }));
  const std::string during = Listing(ka);
  CHECK(during.find("6.6.6.") == std::string::npos);
  CHECK(during.find(kernel::Location(real.value()[0])) != std::string::npos);
  CHECK_FALSE(Logged(dir, "a.log", "peer link to 127.0.0.1:9"));
  // B's services are still B's after the fakes go, and SPAWN through B still reaches B.
  CHECK_FALSE(Logged(dir, "a.log", "no heartbeat"));  // the fakes were there all along
  as_b.reset();
  other.reset();
  CHECK(Eventually([&] { return Listing(ka) == before; }));
  auto via = kernel::Spawn(ka, "renderd", 1, kb, "", 20000);
  INFO(test::ReadFileBytes(dir.file("a.log")));
  REQUIRE(via.ok());
  CHECK(via.value()[0].kernel == kb);
  CHECK(::kill(a.pid(), 0) == 0);
  CHECK(RssKb(a.pid()) >= 0);
  CHECK(RssKb(a.pid()) < rss_before + 16 * 1024);
}

TEST_CASE("Kernel security: a registration from this host must name its own pid; another uid is refused "
          "(issue 13.10)",
          "[kernel][security]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k");
  auto spawned = kernel::Spawn(ka, "renderd", 1, "", "", 20000);
  REQUIRE(spawned.ok());
  const std::string before = Listing(ka);
  const long rss_before = RssKb(k.pid());
  // Guessed pids: the kernel's child's, and init's.
  for (uint32_t pid : {spawned.value()[0].pid, 1u}) {
    INFO("pid " << pid);
    auto link = kernel::Register(ka, "renderd", Renderd("127.0.0.1", 7300, pid, ""), "", 5000);
    REQUIRE_FALSE(link.ok());
    CHECK_THAT(link.status().message(), Catch::Contains("REGISTER refused: pid " + std::to_string(pid) +
                                                        " is not the process registering from 127.0.0.1:") &&
                                            Catch::Contains("registers with its own pid"));
  }
  CHECK(Listing(ka) == before);
  {
    // Its own pid: listed while it stays connected.
    auto link = kernel::Register(ka, "renderd", Renderd("127.0.0.1", 7300, static_cast<uint32_t>(::getpid()), ""), "", 5000);
    REQUIRE(link.ok());
    CHECK(Listing(ka).find("renderd 127.0.0.1:7300 " + std::to_string(::getpid())) != std::string::npos);
  }
  CHECK(Eventually([&] { return Listing(ka) == before; }));
  if (::geteuid() == 0 && ::access("/usr/bin/setpriv", X_OK) == 0) {
    // A render server of another user on this host is refused, and says so in its log.
    Process other;
    const std::vector<std::string> as_nobody = {"/usr/bin/setpriv", "--reuid=65534", "--regid=65534", "--clear-groups"};
    REQUIRE(!test::StartDaemon(&other, "renderd", {"--threads", "1", "--kernel", ka}, dir.file("r.log"), "127.0.0.1:0",
                               as_nobody)
                 .empty());
    CHECK(Eventually([&] { return Logged(dir, "r.log", "runs as uid 65534, not as this kernel's uid 0"); }));
    CHECK(Listing(ka) == before);
  }
  CHECK(::kill(k.pid(), 0) == 0);
  CHECK(RssKb(k.pid()) >= 0);
  CHECK(RssKb(k.pid()) < rss_before + 16 * 1024);
}

TEST_CASE("Kernel security: SPAWN beyond --max-children-per-connection or --max-children is refused with a sentence "
          "(issue 13.10)",
          "[kernel][security]") {
  TempDir dir;
  Process k;
  const std::string ka = StartKernel(&k, dir, "k", {"--max-children", "3", "--max-children-per-connection", "2"});
  const long rss_before = RssKb(k.pid());
  xdr::Client c;
  REQUIRE(c.Open(ka, "client", "", 20000).ok());
  REQUIRE(c.Call(xdr::EncodeSpawn({"renderd", 2, ""}, 1)).ok());
  auto third = c.Call(xdr::EncodeSpawn({"renderd", 1, ""}, 2));
  REQUIRE_FALSE(third.ok());
  CHECK_THAT(third.status().message(), Catch::Contains("this connection has 2 spawned processes running of the 2") &&
                                           Catch::Contains("--max-children-per-connection"));
  auto too_many = kernel::Spawn(ka, "renderd", 3, "", "", 20000);
  REQUIRE_FALSE(too_many.ok());
  CHECK_THAT(too_many.status().message(), Catch::Contains("runs 2 spawned processes of its --max-children 3; 3 more"));
  REQUIRE(kernel::Spawn(ka, "renderd", 1, "", "", 20000).ok());  // the third of three
  const std::string full = Listing(ka);
  auto over = kernel::Spawn(ka, "renderd", 1, "", "", 20000);
  REQUIRE_FALSE(over.ok());
  CHECK_THAT(over.status().message(), Catch::Contains("runs 3 spawned processes of its --max-children 3") &&
                                          Catch::Contains("raise --max-children"));
  auto broker = kernel::Broker(ka, "renderd", 4, "", 20000);  // the three idle ones; none more
  REQUIRE(broker.ok());
  CHECK(broker->size() == 3);
  CHECK(Listing(ka) == full);
  CHECK(std::count(full.begin(), full.end(), '\n') == 4);  // the kernel and its 3 servers
  CHECK(::kill(k.pid(), 0) == 0);
  CHECK(RssKb(k.pid()) >= 0);
  CHECK(RssKb(k.pid()) < rss_before + 16 * 1024);
}

}  // namespace
}  // namespace shastra
