// Integration: a real `shastra session` manager and several `shastra poly --ascii` processes.
#include <catch2/catch.hpp>

#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>
#include <cstdlib>
#include <filesystem>
#include <memory>
#include <regex>
#include <thread>
#include <vector>

#include "tests/test_util.h"
#include "volume/volume.h"

namespace shastra {
namespace {

using test::Interactive;
using test::Process;
using test::TempDir;

std::string StartManager(Process* p, const TempDir& dir, const std::string& log, std::vector<std::string> extra = {},
                         const std::string& listen = "127.0.0.1:0") {
  std::vector<std::string> args = {"--state", dir.file("s.state")};
  args.insert(args.end(), extra.begin(), extra.end());
  const std::string address = test::StartDaemon(p, "session", args, dir.file(log), listen);
  REQUIRE(!address.empty());
  return address;
}

// Each POLY may open the volumes the others set in the test's directory, its data root.
std::unique_ptr<Interactive> Poly(const TempDir& dir, const std::string& user, const std::string& log = "") {
  auto p = std::make_unique<Interactive>();
  REQUIRE(p->Start({"poly", "--ascii", "--user", user, "--data-root", dir.path()},
                   dir.file((log.empty() ? user : log) + ".log")));
  return p;
}

bool Ok(const std::string& result) { return result.rfind("ok", 0) == 0; }

// `leader` invites `user` to the session at `addr`; "ADDR CODE", what `session join` takes (the
// code from the leader's answer).
std::string Invite(Interactive* leader, const std::string& user, const std::string& addr) {
  const std::string r = leader->Command("session invite " + user);
  CHECK(Ok(r));
  const auto at = r.find("invitation code ");
  if (at == std::string::npos) return addr;
  const size_t from = at + std::strlen("invitation code ");
  return addr + " " + r.substr(from, r.find(' ', from) - from);
}

// ana creates a session at `addr` and bo joins it at her invitation.
std::pair<std::unique_ptr<Interactive>, std::unique_ptr<Interactive>> AnaInvitesBo(const TempDir& dir,
                                                                                  const std::string& addr) {
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  CHECK(Ok(ana->Command("session create " + addr)));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  return {std::move(ana), std::move(bo)};
}

// `p` loads a small phantom as volume `head` (its view is then there to change; a misspelt or
// unknown view is an error).
void LoadHead(Interactive* p, const TempDir& dir) {
  test::WritePhantom(dir.file("tiny-head.nrrd"), 12, 12, 8);
  REQUIRE(Ok(p->Command("load head " + dir.file("tiny-head.nrrd"))));
}

// The sequence number of the last action `p` has seen applied ("ok seq N ...").
long SeqOf(Interactive* p) {
  const std::string r = p->Command("sync");
  REQUIRE(r.rfind("ok seq ", 0) == 0);
  return std::stol(r.substr(7));
}

// "digest D" of the shared state after everything ordered so far.
std::string Digest(Interactive* p) {
  const std::string r = p->Command("sync");
  REQUIRE(Ok(r));
  return r.substr(r.find("digest"), r.find(" order") - r.find("digest"));
}

// "digest D order H": the state and the order of the actions since joining.
std::string DigestAndOrder(Interactive* p) {
  const std::string r = p->Command("sync");
  REQUIRE(Ok(r));
  return r.substr(r.find("digest"));
}

TEST_CASE("Session membership through real processes: invite, accept, decline, admittance, leave, remove",
          "[session][integration]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo"), cy = Poly(dir, "cy"), dee = Poly(dir, "dee");
  CHECK_THAT(ana->Command("session create " + addr), Catch::Contains("you lead it"));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  Invite(ana.get(), "dee", addr);
  // The code is needed: none, or another's, is refused.
  CHECK_THAT(bo->Command("session join " + addr), Catch::Contains("no invitation code for bo"));
  CHECK_THAT(bo->Command("session join " + addr + " 0123456789abcdef"), Catch::Contains("not the invitation code"));
  CHECK_THAT(bo->Command("session join " + bo_at), Catch::StartsWith("ok joined"));
  CHECK(ana->WaitEvent("event joined bo"));
  CHECK_THAT(cy->Command("session join " + addr), Catch::Contains("not been invited"));
  CHECK(Ok(cy->Command("session request " + addr)));
  CHECK(ana->WaitEvent("event asks cy"));
  CHECK(Ok(ana->Command("session admit cy")));
  CHECK(cy->WaitEvent("event joined cy"));
  // dee declines: the leader hears of it.
  CHECK(Ok(dee->Command("session request " + addr)));  // asking is also possible for the invited
  CHECK(ana->WaitEvent("event asks dee"));
  CHECK(Ok(ana->Command("session refuse dee")));
  CHECK(dee->WaitEvent("event refused ana"));
  const std::string who = ana->Command("who");
  CHECK_THAT(who, Catch::Contains("ana leader") && Catch::Contains("bo participant") && Catch::Contains("cy participant"));
  // The mode and the count, then a line per member, indented (in the manager's order).
  CHECK_THAT(who, Catch::StartsWith("ok REGULATED, 3 members\n  ana leader ") && Catch::Contains("\n  bo participant ") &&
                      Catch::Contains("\n  cy participant "));
  CHECK(std::count(who.begin(), who.end(), '\n') == 3);
  CHECK_THAT(bo->Command("session invite dee"), Catch::Contains("only the leader"));
  CHECK(Ok(ana->Command("session remove cy")));
  CHECK(cy->WaitEvent("event left cy removed by ana"));
  CHECK(Ok(bo->Command("session leave")));
  CHECK(ana->WaitEvent("event left bo"));
  CHECK_THAT(ana->Command("who"), !Catch::Contains("bo "));
}

TEST_CASE("load-state in a session changes the shared state for everyone, within the permissions", "[session][integration]") {
  TempDir dir;
  test::WritePhantom(dir.file("head.nrrd"), 24, 24, 16);
  // The state to restore, saved alone.
  {
    auto solo = Poly(dir, "solo");
    CHECK(Ok(solo->Command("load head " + dir.file("head.nrrd"))));
    CHECK(Ok(solo->Command("view head azimuth 60")));
    CHECK(Ok(solo->Command("tf head preset ct-skin")));
    CHECK(Ok(solo->Command("save-state " + dir.file("saved.state"))));
  }
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  CHECK(Ok(ana->Command("load head " + dir.file("head.nrrd"))));
  CHECK(Ok(ana->Command("view head zoom 3")));
  CHECK(Ok(ana->Command("session create " + addr)));
  CHECK(Ok(ana->Command("session mode unregulated")));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  // bo may not modify: his load-state is refused at its first change, and nothing changes.
  CHECK(Ok(ana->Command("session permit bo access,browse")));
  CHECK(bo->WaitEvent("event perms ana bo access,browse"));
  const std::string before = Digest(ana.get());
  CHECK_THAT(bo->Command("load-state " + dir.file("saved.state")), Catch::Contains("lack Modify permission"));
  CHECK(Digest(ana.get()) == before);
  // ana's goes through the manager: both hold the saved state (zoom gone, azimuth and tf set).
  CHECK_THAT(ana->Command("load-state " + dir.file("saved.state")), Catch::StartsWith("ok loaded 2 objects"));
  CHECK(Digest(bo.get()) == Digest(ana.get()));
  CHECK_THAT(bo->Command("show head"), Catch::Contains("azimuth=60") && Catch::Contains("tf=ct-skin") && !Catch::Contains("zoom"));
}

TEST_CASE("IPv6: a session manager on [::1]: create, invite, join and a shared change", "[session][integration]") {
  if (!test::HaveIpv6Loopback()) {
    test::Skip("this host cannot listen on [::1] (IPv6 is off here)");
    return;
  }
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log", {}, "[::1]:0");
  REQUIRE(addr.rfind("[::1]:", 0) == 0);
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  LoadHead(ana.get(), dir);
  CHECK(Ok(ana->Command("session create " + addr)));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK(Ok(ana->Command("view head azimuth 75")));
  CHECK(test::Eventually([&] { return bo->Command("show head").find("azimuth=75") != std::string::npos; }));
  CHECK(Digest(bo.get()) == Digest(ana.get()));
  CHECK_THAT(test::ReadFileBytes(dir.file("m.log")), Catch::Contains("listening on " + addr));
}

TEST_CASE("Regulated mode, permissions, hot spots and shared renders through real processes", "[session][integration]") {
  TempDir dir;
  test::WritePhantom(dir.file("head.nrrd"), 40, 40, 30);
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  CHECK(Ok(ana->Command("load head " + dir.file("head.nrrd"))));  // local, before the session
  CHECK(Ok(ana->Command("session create " + addr)));               // ... becomes the shared start
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK_THAT(bo->Command("show head"), Catch::StartsWith("ok view head"));
  // REGULATED (the default): only the baton holder changes anything.
  CHECK_THAT(bo->Command("view head azimuth 30"), Catch::Contains("only the baton holder (ana)"));
  CHECK(Ok(bo->Command("baton request")));
  CHECK(ana->WaitEvent("event baton-request bo"));
  CHECK(Ok(ana->Command("baton pass bo")));
  CHECK(Ok(bo->Command("view head azimuth 30")));
  CHECK_THAT(ana->Command("view head azimuth 40"), Catch::Contains("only the baton holder (bo)"));
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  CHECK_THAT(ana->Command("show head"), Catch::Contains("azimuth=30"));
  // Permissions: a Browse-only default refuses bo's change, naming what is missing; a grant lets it through.
  CHECK(Ok(ana->Command("session mode unregulated")));
  CHECK(Ok(ana->Command("session default access,browse")));
  CHECK_THAT(bo->Command("view head zoom 2"), Catch::Contains("lack Modify"));
  CHECK_THAT(bo->Command("render head " + dir.file("bo.png") + " 48x48"), Catch::Contains("lack Copy"));
  CHECK(Ok(ana->Command("session permit bo all")));
  CHECK(Ok(bo->Command("view head zoom 1.3")));
  // Hot spots: first come, first served.
  CHECK(Ok(bo->Command("take view/head.tf")));
  CHECK_THAT(ana->Command("take view/head.tf"), Catch::Contains("held by bo"));
  CHECK_THAT(ana->Command("tf head preset ct-skin"), Catch::Contains("hot spot view/head.tf is held by bo"));
  CHECK(Ok(bo->Command("tf head preset ct-skin")));
  CHECK(Ok(bo->Command("release view/head.tf")));
  CHECK(Ok(ana->Command("take view/head.tf")));
  // Two take the same item at the same moment: exactly one wins.
  for (int round = 0; round < 5; ++round) {
    const std::string item = "view/head.zoom" + std::to_string(round);
    std::string ra, rb;
    std::thread ta([&] { ra = ana->Command("take " + item); });
    std::thread tb([&] { rb = bo->Command("take " + item); });
    ta.join();
    tb.join();
    INFO(ra << " | " << rb);
    CHECK(Ok(ra) != Ok(rb));
    CHECK_THAT(Ok(ra) ? rb : ra, Catch::Contains("is held by"));
  }
  // Both render the same shared view to the same bytes.
  CHECK(Ok(ana->Command("render head " + dir.file("ana.png") + " 48x48")));
  CHECK(Ok(bo->Command("render head " + dir.file("bo.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("ana.png")) == test::ReadFileBytes(dir.file("bo.png")));
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  // TALK and telepointers reach the others.
  CHECK(Ok(ana->Command("say look at the left orbit")));
  CHECK(bo->WaitEvent("event say ana look at the left orbit"));
  CHECK(Ok(ana->Command("pointer 120 64")));
  CHECK(bo->WaitEvent("event pointer ana 120 64"));
  // Presence: each participant's viewing position reaches the others and shows in who.
  CHECK(Ok(bo->Command("private head elevation")));
  CHECK(Ok(bo->Command("view head elevation 35")));
  CHECK(ana->WaitEvent("event viewpos bo view head azimuth 30 elevation 35 roll 0 zoom 1.3"));
  CHECK_THAT(ana->Command("who"), Catch::Contains("bo participant access,browse,modify,copy") && Catch::Contains("at view head azimuth 30 elevation 35"));
}

TEST_CASE("Shared and private attributes: a private cutaway stays with its owner while the camera is shared",
          "[session][integration]") {
  TempDir dir;
  test::WritePhantom(dir.file("head.nrrd"), 40, 40, 30);
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  CHECK(Ok(ana->Command("load head " + dir.file("head.nrrd"))));
  CHECK(Ok(ana->Command("session create " + addr)));
  CHECK(Ok(ana->Command("session mode unregulated")));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK_THAT(bo->Command("private head cutaways"), Catch::Contains("private"));
  CHECK(Ok(bo->Command("cutaway head add box:50%,-1,50%,101%,50%,101%")));
  CHECK(Ok(ana->Command("view head azimuth 50")));  // shared: bo's view turns too
  CHECK(Digest(ana.get()) == Digest(bo.get()));    // the shared state is the same
  CHECK_THAT(bo->Command("show head"), Catch::Contains("azimuth=50") && Catch::Contains("cutaways=box:") &&
                                           Catch::Contains("(private)"));
  CHECK_THAT(ana->Command("show head"), Catch::Contains("azimuth=50") && !Catch::Contains("cutaways"));
  CHECK(Ok(ana->Command("render head " + dir.file("ana.png") + " 48x48")));
  CHECK(Ok(bo->Command("render head " + dir.file("bo.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("ana.png")) != test::ReadFileBytes(dir.file("bo.png")));
  CHECK(Ok(bo->Command("share head cutaways")));
  CHECK(Ok(bo->Command("render head " + dir.file("bo2.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("ana.png")) == test::ReadFileBytes(dir.file("bo2.png")));
  // Moving one's own view needs Browse.
  CHECK(Ok(ana->Command("session permit bo access")));
  CHECK(Ok(bo->Command("private head azimuth")));
  CHECK_THAT(bo->Command("view head azimuth 10"), Catch::Contains("lack Browse"));
}

TEST_CASE("A 4D volume's time step is shared: every member sees the step one chooses, unless made private",
          "[session][integration]") {
  TempDir dir;
  test::WriteMovingCube(dir.file("run.nrrd"), 3);
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo");
  CHECK(Ok(ana->Command("load run " + dir.file("run.nrrd"))));
  CHECK(Ok(ana->Command("session create " + addr)));
  CHECK(Ok(ana->Command("session mode unregulated")));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK(Ok(bo->Command("allow volume run")));
  CHECK(ana->Command("time run 2") == "ok volume run at time step 2 of 3");
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  CHECK(bo->Command("time run") == "ok volume run at time step 2 of 3");
  CHECK(Ok(ana->Command("render run " + dir.file("ana.png") + " 48x48")));
  CHECK(Ok(bo->Command("render run " + dir.file("bo.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("ana.png")) == test::ReadFileBytes(dir.file("bo.png")));
  // bo looks at another step alone; ana's stays, and so does the shared state.
  CHECK_THAT(bo->Command("private run time"), Catch::Contains("is private"));
  CHECK(bo->Command("time run 0") == "ok volume run at time step 0 of 3 (private)");
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  CHECK(ana->Command("time run") == "ok volume run at time step 2 of 3");
  CHECK(Ok(bo->Command("render run " + dir.file("bo0.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("ana.png")) != test::ReadFileBytes(dir.file("bo0.png")));
  CHECK(Ok(ana->Command("time run next")));  // 2 -> 0 for everyone sharing it
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  CHECK(bo->Command("time run") == "ok volume run at time step 0 of 3 (private)");
  CHECK(Ok(bo->Command("share run time")));
  CHECK(bo->Command("time run") == "ok volume run at time step 0 of 3");
  CHECK(Ok(ana->Command("time run 1")));
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  CHECK(bo->Command("time run") == "ok volume run at time step 1 of 3");
  // A member's step that is no step: refused by the manager's check, nothing changes.
  CHECK_THAT(bo->Command("time run 99999999"), Catch::StartsWith("error"));
  CHECK(ana->Command("time run") == "ok volume run at time step 1 of 3");
}

TEST_CASE("Eight clients, 200 changes each, unregulated: identical state and order; a late joiner matches",
          "[session][integration]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto lead = Poly(dir, "lead");
  CHECK(Ok(lead->Command("session create " + addr)));
  CHECK(Ok(lead->Command("session mode unregulated")));
  std::vector<std::unique_ptr<Interactive>> clients;
  for (int i = 0; i < 8; ++i) {
    const std::string user = "u" + std::to_string(i);
    const std::string at = Invite(lead.get(), user, addr);
    clients.push_back(Poly(dir, user));
    REQUIRE(Ok(clients.back()->Command("session join " + at)));
  }
  LoadHead(lead.get(), dir);
  for (int k = 0; k < 7; ++k) {
    if (k < 4) REQUIRE(Ok(lead->Command("view v" + std::to_string(k) + " of head")));
    REQUIRE(Ok(lead->Command("view w" + std::to_string(k) + " of head")));
  }
  const long base = SeqOf(lead.get());
  std::vector<std::thread> threads;
  std::vector<int> oks(8, 0);
  for (int i = 0; i < 8; ++i) {
    threads.emplace_back([&, i] {
      for (int k = 0; k < 200; ++k) {
        // Everyone writes the same few attributes: the final values depend on the order.
        const std::string r = clients[static_cast<size_t>(i)]->Command(
            "view v" + std::to_string(k % 4) + " azimuth " + std::to_string(i * 1000 + k));
        if (r == "ok") ++oks[static_cast<size_t>(i)];
      }
    });
  }
  for (auto& t : threads) t.join();
  for (int i = 0; i < 8; ++i) CHECK(oks[static_cast<size_t>(i)] == 200);
  const std::string want = DigestAndOrder(lead.get());
  CHECK_THAT(lead->Command("sync"), Catch::StartsWith("ok seq " + std::to_string(base + 1600) + " "));
  for (auto& c : clients) CHECK(DigestAndOrder(c.get()) == want);  // same state and the same order
  // 1000 more by one client, then a late joiner gets a snapshot and is identical.
  for (int k = 0; k < 1000; ++k) REQUIRE(clients[0]->Command("view w" + std::to_string(k % 7) + " zoom " + std::to_string(1 + k % 9)) == "ok");
  const std::string late_at = Invite(lead.get(), "late", addr);
  auto late = Poly(dir, "late");
  CHECK_THAT(late->Command("session join " + late_at),
             Catch::StartsWith("ok joined " + addr + " at seq " + std::to_string(base + 2600)));
  const std::string now = lead->Command("sync");
  const std::string theirs = late->Command("sync");
  // State equal; the order hash starts at the snapshot for the late joiner, so compare the digest.
  CHECK(now.substr(0, now.find(" order")) == theirs.substr(0, theirs.find(" order")));
  CHECK_THAT(test::ReadFileBytes(dir.file("m.log")),
             Catch::Contains("late caught up with a snapshot at seq " + std::to_string(base + 2600)));
}

TEST_CASE("SIGKILL of the manager loses no acknowledged change; clients reconnect by themselves", "[session][integration]") {
  TempDir dir;
  auto m = std::make_unique<Process>();
  const std::string addr = StartManager(m.get(), dir, "m.log", {"--snapshot-every", "50"});
  const int port = test::PortOf(addr);
  auto ana = Poly(dir, "ana");
  CHECK(Ok(ana->Command("session create " + addr)));
  LoadHead(ana.get(), dir);
  for (int k = 0; k < 100; ++k) REQUIRE(Ok(ana->Command("view v" + std::to_string(k) + " of head")));
  const long base = SeqOf(ana.get());
  std::vector<int> acknowledged;
  auto change = [&](int k) {
    const std::string r = ana->Command("view v" + std::to_string(k) + " azimuth " + std::to_string(k), 90000);
    if (r == "ok") acknowledged.push_back(k);
    return r;
  };
  for (int k = 0; k < 60; ++k) change(k);
  CHECK(acknowledged.size() == 60);
  // Killed mid-stream (a snapshot and a journal on disk), back on the same port with the same file.
  m->Kill(SIGKILL);
  m = std::make_unique<Process>();
  StartManager(m.get(), dir, "m2.log", {"--snapshot-every", "50"}, "127.0.0.1:" + std::to_string(port));
  // The next change meets the dropped connection: POLY reconnects by itself and says so; the
  // change is reported as not done, and is simply done again.
  const std::string first = change(60);
  if (first != "ok") {
    CHECK_THAT(first, Catch::Contains("reconnected"));
    change(60);
  }
  CHECK(ana->WaitEvent("event reconnected", 5000));
  for (int k = 61; k < 100; ++k) change(k);
  CHECK(acknowledged.size() == 100);
  for (int j : acknowledged) {
    CHECK_THAT(ana->Command("show v" + std::to_string(j)), Catch::Contains("azimuth=" + std::to_string(j)));
  }
  CHECK_THAT(ana->Command("sync"), Catch::StartsWith("ok seq " + std::to_string(base + 100) + " "));
  CHECK_THAT(test::ReadFileBytes(dir.file("m2.log")), Catch::Contains("recovered") && Catch::Contains("journal records replayed"));
}

TEST_CASE("With a kernel: session create spawns the manager; invitations reach POLYs through the directory",
          "[session][integration][kernel]") {
  TempDir dir;
  Process k;
  const std::string ka = test::StartDaemon(&k, "kernel", {"--state-dir", dir.path()}, dir.file("k.log"));
  REQUIRE(!ka.empty());
  auto start = [&](const std::string& user) {
    auto p = std::make_unique<Interactive>();
    REQUIRE(p->Start({"poly", "--ascii", "--user", user, "--kernel", ka}, dir.file(user + ".log")));
    CHECK_THAT(p->ReadLine(), Catch::StartsWith("poly registered with kernel"));
    return p;
  };
  auto ana = start("ana"), bo = start("bo"), cy = start("cy");
  const std::string created = ana->Command("session create");
  REQUIRE_THAT(created, Catch::StartsWith("ok session 127.0.0.1:") && Catch::EndsWith("created; you lead it"));
  const std::string addr = created.substr(11, created.find(' ', 11) - 11);
  CHECK_THAT(test::RunShastra({"ls", "--kernel", ka}).out, Catch::Contains("session") && Catch::Contains("poly"));
  // The relayed invitation carries the code; bo's POLY joins with what it was told.
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(bo->WaitEvent("event invited ana " + bo_at));
  CHECK_THAT(bo->Command("session join " + bo_at), Catch::StartsWith("ok joined"));
  const std::string cy_at = Invite(ana.get(), "cy", addr);
  CHECK(cy->WaitEvent("event invited ana " + cy_at));
  CHECK_THAT(cy->Command("session decline " + addr), Catch::Contains("no invitation code for cy"));
  CHECK_THAT(cy->Command("session decline " + cy_at), Catch::StartsWith("ok declined"));
  CHECK(ana->WaitEvent("event declined cy"));
  CHECK_THAT(ana->Command("who"), Catch::Contains("bo participant") && !Catch::Contains("cy"));
  // The manager's files: in the private --state-dir, under a random name, mode 0600.
  int files = 0;
  for (const auto& f : std::filesystem::directory_iterator(dir.path())) {
    const std::string name = f.path().filename().string();
    if (name.rfind("session-", 0) != 0) continue;
    ++files;
    CHECK(std::regex_match(name, std::regex("session-[0-9a-f]{32}\\.state(\\.journal)?")));
    struct stat st {};
    REQUIRE(::lstat(f.path().c_str(), &st) == 0);
    CHECK((st.st_mode & 0777) == 0600);
  }
  CHECK(files >= 1);
  // When the kernel stops, its managers stop and their files go with them.
  k.Kill(SIGTERM);
  int left = 0;
  for (const auto& f : std::filesystem::directory_iterator(dir.path())) left += f.path().filename().string().rfind("session-", 0) == 0;
  CHECK(left == 0);
  CHECK_THAT(test::ReadFileBytes(dir.file("k.log")), Catch::Contains("removed the session files of 1 managers"));
}

TEST_CASE("The kernel keeps session files only in a private directory: an open one or a link is refused",
          "[security][session][kernel]") {
  TempDir dir;
  const std::string open = dir.file("open");
  REQUIRE(::mkdir(open.c_str(), 0700) == 0);
  REQUIRE(::chmod(open.c_str(), 0755) == 0);
  auto r = test::RunShastra({"kernel", "--listen", "127.0.0.1:0", "--state-dir", open});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("mode 0755") && Catch::Contains("chmod 700"));
  REQUIRE(::symlink(dir.path().c_str(), dir.file("link").c_str()) == 0);
  r = test::RunShastra({"kernel", "--listen", "127.0.0.1:0", "--state-dir", dir.file("link")});
  CHECK(r.exit_code != 0);
  CHECK_THAT(r.err, Catch::Contains("not a directory"));
  // A private one is used.
  Process k;
  CHECK(!test::StartDaemon(&k, "kernel", {"--state-dir", dir.path()}, dir.file("k.log")).empty());
}

TEST_CASE("After SIGKILL the manager remembers the baton, expiries and hot spots as they were acknowledged",
          "[session][integration]") {
  TempDir dir;
  auto m = std::make_unique<Process>();
  const std::string addr = StartManager(m.get(), dir, "m.log", {"--away-timeout-ms", "200"});
  const int port = test::PortOf(addr);
  auto ana = Poly(dir, "ana"), bo = Poly(dir, "bo"), cy = Poly(dir, "cy");
  CHECK(Ok(ana->Command("session create " + addr)));
  LoadHead(ana.get(), dir);
  const std::string bo_at = Invite(ana.get(), "bo", addr), cy_at = Invite(ana.get(), "cy", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK(Ok(cy->Command("session join " + cy_at)));
  CHECK(Ok(ana->Command("baton pass bo")));
  CHECK(Ok(bo->Command("view head azimuth 10")));
  CHECK(Ok(bo->Command("view head zoom 2")));
  CHECK(Ok(cy->Command("take view/head.tf")));
  cy->Kill(SIGKILL);  // its hot spot expires after 200 ms ...
  CHECK(ana->WaitEvent("event hotspot cy view/head.tf released"));
  CHECK(Ok(bo->Command("take view/head.tf")));  // ... and bo takes it
  const std::string before = Digest(ana.get());
  m->Kill(SIGKILL);
  m = std::make_unique<Process>();
  // Away timeouts after the restart are long enough for bo's reconnect on a loaded machine.
  StartManager(m.get(), dir, "m2.log", {"--away-timeout-ms", "10000"}, "127.0.0.1:" + std::to_string(port));
  // bo reconnects by itself on its next request; it still holds the baton and the hot spot.
  std::string r = bo->Command("view head azimuth 20", 90000);
  if (!Ok(r)) r = bo->Command("view head azimuth 20", 90000);
  CHECK(Ok(r));
  const std::string who = bo->Command("who");
  CHECK_THAT(who, Catch::Contains("bo participant access,browse,modify,copy baton holds view/head.tf"));
  CHECK(Digest(bo.get()) != before);  // the new change is there ...
  CHECK_THAT(bo->Command("show head"), Catch::Contains("azimuth=20") && Catch::Contains("zoom=2"));  // ... on top of the old
}

TEST_CASE("Two members adding cutaways at once both land: the manager appends each to its list", "[session][integration]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto [ana, bo] = AnaInvitesBo(dir, addr);
  LoadHead(ana.get(), dir);
  REQUIRE(Ok(ana->Command("session mode unregulated")));
  REQUIRE(bo->WaitEvent("event mode ana unregulated"));
  std::vector<std::thread> threads;
  std::vector<int> oks(2, 0);
  for (int who = 0; who < 2; ++who) {
    threads.emplace_back([&, who] {
      Interactive* p = who == 0 ? ana.get() : bo.get();
      for (int k = 0; k < 12; ++k) {
        const int x = 100 * who + k;
        const std::string box = "box:" + std::to_string(x) + ",0,0," + std::to_string(x + 1) + ",1,1";
        if (Ok(p->Command("cutaway head add " + box))) ++oks[static_cast<size_t>(who)];
      }
    });
  }
  for (auto& t : threads) t.join();
  CHECK(oks[0] == 12);
  CHECK(oks[1] == 12);
  REQUIRE(Digest(ana.get()) == Digest(bo.get()));
  const std::string shown = ana->Command("show head");
  for (int who = 0; who < 2; ++who)
    for (int k = 0; k < 12; ++k) {
      const int x = 100 * who + k;
      CHECK_THAT(shown, Catch::Contains("box:" + std::to_string(x) + ",0,0," + std::to_string(x + 1) + ",1,1"));
    }
}

TEST_CASE("A client killed while holding the baton and a hot spot releases both after the away timeout",
          "[session][integration]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log", {"--away-timeout-ms", "300"});
  auto [ana, bo] = AnaInvitesBo(dir, addr);
  LoadHead(ana.get(), dir);
  CHECK(Ok(ana->Command("baton pass bo")));
  CHECK(Ok(bo->Command("take view/head.tf")));
  CHECK_THAT(ana->Command("who"), Catch::Contains("bo participant access,browse,modify,copy baton holds view/head.tf"));
  bo->Kill(SIGKILL);
  CHECK(ana->WaitEvent("event away bo"));
  CHECK(ana->WaitEvent("event baton ana returned"));
  CHECK(ana->WaitEvent("event hotspot bo view/head.tf released"));
  CHECK(Ok(ana->Command("take view/head.tf")));
  CHECK(Ok(ana->Command("view head azimuth 5")));  // ana holds the baton again
}

TEST_CASE("A second POLY claiming a member's name is refused and never evicts her: the real ana stays connected and leader",
          "[security][session]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto [ana, bo] = AnaInvitesBo(dir, addr);
  LoadHead(ana.get(), dir);
  const std::string who = ana->Command("who");
  CHECK_THAT(who, Catch::Contains("REGULATED") && Catch::Contains("ana leader"));
  // The sequence: another `poly --user ana` rejoins and gives leader's orders.
  auto evil = Poly(dir, "ana", "evil");
  CHECK_THAT(evil->Command("session rejoin " + addr),
             Catch::Contains("ana is already connected") && Catch::Contains("refused"));
  CHECK_THAT(evil->Command("session default none"), Catch::Contains("not in a session"));
  CHECK_THAT(evil->Command("session mode unregulated"), Catch::Contains("not in a session"));
  // Nothing changed, and ana's connection was never closed: her next orders work at once.
  CHECK(ana->Command("who") == who);
  CHECK(Ok(ana->Command("session mode unregulated")));
  CHECK(bo->WaitEvent("event mode ana unregulated"));
  CHECK(Ok(bo->Command("view head azimuth 10")));
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  for (const auto& e : ana->events) CHECK_THAT(e, !Catch::Contains("event lost") && !Catch::Contains("reconnected"));
  // An away member's name needs its token: a POLY without it is refused, one given it rejoins.
  const std::string token = bo->Command("session token");
  REQUIRE_THAT(token, Catch::Matches("ok [0-9a-f]{64}"));
  bo->Kill(SIGKILL);
  CHECK(ana->WaitEvent("event away bo"));
  auto evil_bo = Poly(dir, "bo", "evil-bo");
  CHECK_THAT(evil_bo->Command("session rejoin " + addr), Catch::Contains("member token"));
  CHECK_THAT(ana->Command("who"), Catch::Contains("bo participant access,browse,modify,copy away"));
  CHECK(Ok(ana->Command("view head azimuth 20")));
  CHECK_THAT(test::ReadFileBytes(dir.file("m.log")), Catch::Contains("refused hello 'ana'") && Catch::Contains("refused hello 'bo'"));
  auto bo_again = Poly(dir, "bo", "bo-again");
  CHECK_THAT(bo_again->Command("session rejoin " + addr + " " + token.substr(3)), Catch::StartsWith("ok joined"));
  CHECK(Digest(bo_again.get()) == Digest(ana.get()));
  CHECK_THAT(ana->Command("who"), Catch::Contains("bo participant access,browse,modify,copy") && !Catch::Contains("away"));
}

TEST_CASE("Text others chose is printed with control characters escaped; user names are checked; hot spots need Modify",
          "[security][session]") {
  TempDir dir;
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto [ana, bo] = AnaInvitesBo(dir, addr);
  // A say with a terminal escape reaches bo escaped, never raw.
  CHECK(Ok(ana->Command("say look \x1b[2J\x1b]0;owned\x07 here")));
  CHECK(bo->WaitEvent("event say ana look \\x1b[2J\\x1b]0;owned\\x07 here"));
  for (const auto& e : bo->events) CHECK(e.find('\x1b') == std::string::npos);
  // Names: a control character or a space is refused at hello, and in an invitation.
  auto odd = Poly(dir, "e\x1b[31mvil", "odd");
  CHECK_THAT(odd->Command("session request " + addr), Catch::Contains("user name") && Catch::Contains("letters, digits"));
  CHECK_THAT(ana->Command("session invite a\x07" "b"), Catch::Contains("not a user name"));
  // Without Modify no hot spot: the leader is never blocked by one.
  CHECK(Ok(ana->Command("session permit bo access,browse")));
  CHECK(bo->WaitEvent("event perms ana bo access,browse"));
  CHECK_THAT(bo->Command("take view/head.tf"), Catch::Contains("lack Modify"));
  CHECK(Ok(ana->Command("take view/head.tf")));
  CHECK_THAT(ana->Command("who"), Catch::Contains("ana leader access,browse,modify,copy baton holds view/head.tf"));
}

// bo points volume x at `path` through a state file (as a hostile member may: no read on his
// side), keeping ana's own volume `mine` as it is; ana has applied it when this returns.
void PointAt(Interactive* bo, Interactive* ana, const TempDir& dir, const std::string& path) {
  test::WriteFile(dir.file("bo.state"), "volume/mine path " + dir.file("mine.nrrd") + "\nvolume/x path " + path + "\n");
  REQUIRE(Ok(bo->Command("load-state " + dir.file("bo.state"))));
  REQUIRE(Ok(ana->Command("sync")));
}

TEST_CASE("A member's volume path opens in another POLY only under its --data-root or after allow volume",
          "[security][session][integration]") {
  TempDir dir;
  REQUIRE(::mkdir(dir.file("root").c_str(), 0700) == 0);
  REQUIRE(::mkdir(dir.file("root/notes").c_str(), 0700) == 0);
  REQUIRE(::mkdir(dir.file("private").c_str(), 0700) == 0);
  test::WritePhantom(dir.file("mine.nrrd"), 24, 24, 16);
  test::WritePhantom(dir.file("root/head.nrrd"), 20, 20, 12);
  test::WritePhantom(dir.file("private/secret.nrrd"), 16, 16, 8);
  test::WriteFile(dir.file("root/notes/a.txt"), "not a slice\n");
  REQUIRE(::symlink(dir.file("private/secret.nrrd").c_str(), dir.file("root/link.nrrd").c_str()) == 0);
  REQUIRE(::mkfifo(dir.file("root/pipe.nii").c_str(), 0600) == 0);
  REQUIRE(::mkfifo(dir.file("private/pipe.nii").c_str(), 0600) == 0);
  Process m;
  const std::string addr = StartManager(&m, dir, "m.log");
  auto ana = std::make_unique<Interactive>();
  REQUIRE(ana->Start({"poly", "--ascii", "--user", "ana", "--data-root", dir.file("root")}, dir.file("ana.log")));
  auto bo = Poly(dir, "bo");
  // ana's own volume, typed by her, outside her data root: opened as ever; rendered before and after.
  CHECK(Ok(ana->Command("load mine " + dir.file("mine.nrrd"))));
  CHECK(Ok(ana->Command("session create " + addr)));
  CHECK(Ok(ana->Command("session mode unregulated")));
  const std::string bo_at = Invite(ana.get(), "bo", addr);
  CHECK(Ok(bo->Command("session join " + bo_at)));
  CHECK(Ok(ana->Command("render mine " + dir.file("before.png") + " 48x48")));
  // Outside the root, directly, through `..`, through a symlink in the root: refused on arrival
  // (the event names the volume, the path, bo, and what allows it) and at every render.
  for (const std::string& path : {dir.file("private/secret.nrrd"), dir.file("root/../private/secret.nrrd"),
                                  dir.file("root/link.nrrd"), dir.file("private/pipe.nii"), dir.file("private")}) {
    INFO(path);
    PointAt(bo.get(), ana.get(), dir, path);
    CHECK(ana->WaitEvent("event volume-refused bo x '" + path + "' not under a data root of yours; to open it: "
                         "allow volume x (or start poly with --data-root DIR)"));
    CHECK_THAT(ana->Command("render x " + dir.file("x.png") + " 32x32"),
               Catch::Contains("'bo' set its path to '" + path + "'") && Catch::Contains("allow volume x"));
    CHECK_THAT(ana->Command("state"), Catch::StartsWith("ok seq"));  // still answering
  }
  // A FIFO and a directory under the root are refused as what they are, at once.
  PointAt(bo.get(), ana.get(), dir, dir.file("root/pipe.nii"));
  CHECK_THAT(ana->Command("render x " + dir.file("x.png") + " 32x32"), Catch::Contains("is a FIFO"));
  PointAt(bo.get(), ana.get(), dir, dir.file("root/notes"));
  CHECK_THAT(ana->Command("render x " + dir.file("x.png") + " 32x32"), Catch::Contains("no DICOM images found"));
  // Refused FIFO outside the root even when allowed: never blocks.
  PointAt(bo.get(), ana.get(), dir, dir.file("private/pipe.nii"));
  CHECK_THAT(ana->Command("allow volume x"), Catch::Contains("is a FIFO"));
  // A regular file under the root opens without asking.
  PointAt(bo.get(), ana.get(), dir, dir.file("root/head.nrrd"));
  CHECK(Ok(ana->Command("render x " + dir.file("x.png") + " 32x32")));
  // Outside it: only after ana agrees, and only that path.
  PointAt(bo.get(), ana.get(), dir, dir.file("private/secret.nrrd"));
  CHECK(ana->WaitEvent("event volume-refused bo x '" + dir.file("private/secret.nrrd") + "'"));
  // A late joiner gets the state in a snapshot: it too names bo as the one who set the path.
  auto carol = std::make_unique<Interactive>();
  REQUIRE(carol->Start({"poly", "--ascii", "--user", "carol", "--data-root", dir.file("root")}, dir.file("carol.log")));
  CHECK(Ok(carol->Command("session join " + Invite(ana.get(), "carol", addr))));
  CHECK(carol->WaitEvent("event volume-refused bo x '" + dir.file("private/secret.nrrd") + "'"));
  CHECK_THAT(carol->Command("render x " + dir.file("c.png") + " 32x32"),
             Catch::Contains("'bo' set its path to '" + dir.file("private/secret.nrrd") + "'"));
  CHECK_THAT(ana->Command("allow volume x"), Catch::StartsWith("ok x 16x16x8 u16 from '" + dir.file("private/secret.nrrd") + "' (set by bo)"));
  CHECK(Ok(ana->Command("render x " + dir.file("x.png") + " 32x32")));
  CHECK_THAT(ana->Command("allow volume nothing"), Catch::Contains("no volume 'nothing'"));
  CHECK_THAT(ana->Command("allow x"), Catch::Contains("usage: allow volume NAME"));
  // Normal work goes on identically, within bounded memory.
  CHECK(Ok(ana->Command("render mine " + dir.file("after.png") + " 48x48")));
  CHECK(test::ReadFileBytes(dir.file("before.png")) == test::ReadFileBytes(dir.file("after.png")));
  CHECK(Digest(ana.get()) == Digest(bo.get()));
  const long peak = test::ProcStatusKb(ana->pid(), "VmHWM");
  INFO("ana's peak RSS " << peak << " KiB");
  CHECK((peak > 0 && peak < 256 * 1024));
}

}  // namespace
}  // namespace shastra
