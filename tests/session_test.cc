// The session manager's rules, without sockets: membership, modes, baton, permissions, hot spots,
// the order of actions, snapshots.
#include <catch2/catch.hpp>

#include <algorithm>

#include "poly/engine.h"
#include "session/session.h"

namespace shastra::session {
namespace {

bool Has(const std::vector<Event>& ev, const std::string& kind, const std::string& user = "") {
  return std::any_of(ev.begin(), ev.end(), [&](const Event& e) { return e.kind == kind && (user.empty() || e.user == user); });
}

// ana leads; bo and cy are invited and accept.
Manager Trio() {
  Manager m;
  REQUIRE(m.Handle("ana", "create").ok());
  REQUIRE(m.Handle("ana", "invite", "bo").ok());
  REQUIRE(m.Handle("ana", "invite", "cy").ok());
  REQUIRE(m.Handle("bo", "accept").ok());
  REQUIRE(m.Handle("cy", "accept").ok());
  return m;
}

TEST_CASE("SessionManager membership: invite, accept, decline, admittance, leave, remove", "[session]") {
  Manager m;
  REQUIRE(m.Handle("ana", "create").ok());
  CHECK_FALSE(m.Handle("bo", "create").ok());
  auto uninvited = m.Handle("bo", "accept");
  REQUIRE_FALSE(uninvited.ok());
  CHECK_THAT(uninvited.status().message(), Catch::Contains("not been invited"));
  auto inv = m.Handle("ana", "invite", "bo");
  REQUIRE(inv.ok());
  CHECK(inv->front().to == "bo");
  CHECK(inv->front().kind == "invited");
  REQUIRE(m.Handle("ana", "invite", "dee").ok());
  auto declined = m.Handle("dee", "decline");
  REQUIRE(declined.ok());
  CHECK(declined->front().to == "ana");
  CHECK_FALSE(m.IsMember("dee"));
  REQUIRE(m.Handle("bo", "accept").ok());
  CHECK(m.IsMember("bo"));
  // bo is not leader: cannot invite; cy asks and ana admits.
  CHECK_THAT(m.Handle("bo", "invite", "cy").status().message(), Catch::Contains("only the leader"));
  auto asks = m.Handle("cy", "request");
  REQUIRE(asks.ok());
  CHECK(Has(asks.value(), "asks", "cy"));
  REQUIRE(m.Handle("ana", "admit", "cy").ok());
  CHECK(m.IsMember("cy"));
  REQUIRE(m.Handle("dee", "request").ok());
  REQUIRE(m.Handle("ana", "refuse", "dee").ok());
  CHECK_FALSE(m.IsMember("dee"));
  // Remove and leave.
  CHECK_FALSE(m.Handle("ana", "remove", "ana").ok());
  auto removed = m.Handle("ana", "remove", "cy");
  REQUIRE(removed.ok());
  CHECK(Has(removed.value(), "left", "cy"));
  CHECK_FALSE(m.IsMember("cy"));
  CHECK_FALSE(m.Handle("cy", "say", "still here?").ok());
  REQUIRE(m.Handle("bo", "leave").ok());
  CHECK_FALSE(m.IsMember("bo"));
}

TEST_CASE("SessionManager: when the leader leaves, a designee leads, else the longest present", "[session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "designee", "cy").ok());
  auto left = m.Handle("ana", "leave");
  REQUIRE(left.ok());
  CHECK(m.state().leader == "cy");
  CHECK(Has(left.value(), "leader", "cy"));
  CHECK(m.state().baton == "cy");  // the baton followed the leadership
  Manager n = Trio();
  REQUIRE(n.Handle("ana", "leave").ok());
  CHECK(n.state().leader == "bo");  // joined before cy
}

TEST_CASE("SessionManager REGULATED mode: only the baton holder changes shared state", "[session]") {
  Manager m = Trio();
  CHECK(m.state().regulated);
  auto refused = m.Handle("bo", "action", "view/head", "azimuth", "30");
  REQUIRE_FALSE(refused.ok());
  CHECK_THAT(refused.status().message(), Catch::Contains("only the baton holder (ana)") && Catch::Contains("baton request"));
  CHECK(m.shared().seq == 0);
  auto req = m.Handle("bo", "baton", "request");
  REQUIRE(req.ok());
  CHECK(req->front().to == "ana");
  CHECK_FALSE(m.Handle("cy", "baton", "pass", "cy").ok());  // not the holder
  REQUIRE(m.Handle("ana", "baton", "pass", "bo").ok());
  auto ok = m.Handle("bo", "action", "view/head", "azimuth", "30");
  REQUIRE(ok.ok());
  CHECK(ok->front().kind == "action");
  CHECK(ok->front().seq == 1);
  CHECK(m.shared().Get("view/head", "azimuth") == "30");
  CHECK_FALSE(m.Handle("ana", "action", "view/head", "azimuth", "40").ok());  // ana passed it
  // UNREGULATED: everyone with Modify.
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  REQUIRE(m.Handle("cy", "action", "view/head", "zoom", "2").ok());
  REQUIRE(m.Handle("ana", "action", "view/head", "zoom", "3").ok());
  CHECK(m.shared().seq == 3);
  // An invalid action is refused whole.
  auto bad = m.Handle("cy", "action", "view/head", "azimuth", "east");
  REQUIRE_FALSE(bad.ok());
  CHECK(m.shared().seq == 3);
}

TEST_CASE("SessionManager permissions: refused actions name the missing permission; overrides beat the default",
          "[session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  REQUIRE(m.Handle("ana", "default", "access,browse").ok());
  auto browse_only = m.Handle("bo", "action", "view/head", "azimuth", "10");
  REQUIRE_FALSE(browse_only.ok());
  CHECK_THAT(browse_only.status().message(), Catch::Contains("lack Modify") && Catch::Contains("access,browse"));
  CHECK_THAT(m.Handle("bo", "copy").status().message(), Catch::Contains("lack Copy"));
  REQUIRE(m.Handle("ana", "permit", "bo", "access,browse,modify").ok());
  CHECK(m.Handle("bo", "action", "view/head", "azimuth", "10").ok());
  CHECK_FALSE(m.Handle("cy", "action", "view/head", "azimuth", "11").ok());
  CHECK(m.Handle("ana", "copy").ok());  // the leader has everything
  CHECK_FALSE(m.Handle("bo", "permit", "cy", "all").ok());
  CHECK_FALSE(m.Handle("ana", "permit", "bo", "fly").ok());
  CHECK_THAT(m.Who(), Catch::Contains("ana leader access,browse,modify,copy") && Catch::Contains("bo participant access,browse,modify"));
}

TEST_CASE("SessionManager hot spots: first come first served; released on release, leave or expiry", "[session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  REQUIRE(m.Handle("bo", "take", "view/head.tf").ok());
  auto second = m.Handle("cy", "take", "view/head.tf");
  REQUIRE_FALSE(second.ok());
  CHECK_THAT(second.status().message(), Catch::Contains("held by bo"));
  CHECK_THAT(m.Handle("cy", "action", "view/head", "tf", "ct-skin").status().message(), Catch::Contains("hot spot view/head.tf is held by bo"));
  CHECK(m.Handle("cy", "action", "view/head", "azimuth", "5").ok());  // other attributes are free
  CHECK(m.Handle("bo", "action", "view/head", "tf", "ct-skin").ok());
  CHECK_FALSE(m.Handle("cy", "release", "view/head.tf").ok());
  REQUIRE(m.Handle("bo", "release", "view/head.tf").ok());
  REQUIRE(m.Handle("cy", "take", "view/head.tf").ok());
  // cy's connection drops: away; after the timeout its hot spot and baton are released.
  REQUIRE(m.Handle("ana", "mode", "regulated").ok());
  REQUIRE(m.Handle("ana", "baton", "pass", "cy").ok());
  auto away = m.Away("cy");
  CHECK(Has(away, "away", "cy"));
  CHECK(m.state().baton == "cy");  // not yet
  auto expired = m.Expire("cy");
  CHECK(Has(expired, "baton", "ana"));
  CHECK(Has(expired, "hotspot", "cy"));
  CHECK(m.state().baton == "ana");
  CHECK(m.state().hotspots.empty());
  REQUIRE(m.Handle("cy", "rejoin").ok());
  CHECK(m.state().members.at("cy").present);
}

TEST_CASE("SessionManager snapshots and the action log let a late joiner catch up exactly", "[session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  for (int i = 0; i < 300; ++i) {
    REQUIRE(m.Handle(i % 2 ? "bo" : "cy", "action", "view/v" + std::to_string(i % 5), "azimuth", std::to_string(i)).ok());
  }
  std::vector<session::Action> tail;
  REQUIRE(m.ActionsSince(250, &tail));
  CHECK(tail.size() == 50);
  CHECK(tail.front().seq == 251);
  // A snapshot taken now, restored, continues the same sequence with the same state.
  auto restored = LoadState(SaveState(m.state()));
  REQUIRE(restored.ok());
  Manager r(std::move(restored.value()));
  CHECK(r.shared().Digest() == m.shared().Digest());
  CHECK(r.shared().seq == 300);
  CHECK(r.state().leader == "ana");
  auto next = r.Handle("bo", "action", "view/v0", "zoom", "2");
  REQUIRE(next.ok());
  CHECK(next->front().seq == 301);
  std::vector<session::Action> none;
  CHECK_FALSE(r.ActionsSince(10, &none));  // the restored log does not reach back: a snapshot is needed
  CHECK_FALSE(LoadState("not an archive").ok());
  // A replica applying the broadcast actions in order matches the manager.
  poly::Engine replica;
  std::vector<session::Action> all;
  REQUIRE(m.ActionsSince(0, &all));
  for (const auto& a : all) REQUIRE(replica.Apply(a).ok());
  CHECK(replica.state().Digest() == m.shared().Digest());
}

}  // namespace
}  // namespace shastra::session
