// The session manager's rules, without sockets: membership, modes, baton, permissions, hot spots,
// the order of actions, snapshots.
#include <catch2/catch.hpp>

#include <algorithm>
#include <sstream>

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

TEST_CASE("SessionManager appends a cutaway to the list it holds (cutaways+), and orders the whole list", "[session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  auto first = m.Handle("bo", "action", "view/head", "cutaways+", "box:0,0,0,1,1,1");
  REQUIRE(first.ok());
  auto second = m.Handle("cy", "action", "view/head", "cutaways+", "plane:0,0,1,3");
  REQUIRE(second.ok());
  // Both land, in the order the manager took them; what everyone is sent is a plain action.
  CHECK(m.shared().Get("view/head", "cutaways") == "box:0,0,0,1,1,1;plane:0,0,1,3");
  CHECK(second->front().kind == "action");
  CHECK(m.shared().objects.at("view/head").count("cutaways+") == 0);
  // One cutaway at a time, a valid one; a list too long for the cap is refused whole.
  CHECK_THAT(m.Handle("bo", "action", "view/head", "cutaways+", "box:0,0,0,1,1,1;box:1,1,1,2,2,2").status().message(),
             Catch::Contains("one cutaway"));
  CHECK_FALSE(m.Handle("bo", "action", "view/head", "cutaways+", "cube:1").ok());
  const uint64_t seq = m.shared().seq;
  bool capped = false;
  for (int i = 0; i < 100000 && !capped; ++i) {
    auto r = m.Handle("bo", "action", "view/head", "cutaways+", "box:1000000,1000000,1000000,2000000,2000000,2000000");
    if (!r.ok()) {
      CHECK_THAT(r.status().message(), Catch::Contains("over the cap"));
      capped = true;
    }
  }
  CHECK(capped);
  CHECK(m.shared().seq > seq);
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

TEST_CASE("SessionManager who: the mode, then a line per member; text a member chose cannot start a line", "[session]") {
  Manager m = Trio();
  // bo's viewing position and hot spot, with newlines of its own: shown escaped on bo's line.
  m.SetViewpos("bo", "view head azimuth 3\ncy leader all");
  REQUIRE(m.Handle("bo", "take", "view/head.tf\nana designee").ok());
  const std::string who = m.Who();
  std::vector<std::string> lines;
  std::stringstream in(who);
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  REQUIRE(lines.size() == 4);  // the mode and ana, bo, cy
  CHECK(lines[0] == "REGULATED");  // a new session's mode
  CHECK(lines[1].rfind("ana leader ", 0) == 0);
  CHECK_THAT(lines[2], Catch::StartsWith("bo participant") && Catch::Contains("holds view/head.tf\\x0aana designee") &&
                           Catch::EndsWith("at view head azimuth 3\\x0acy leader all"));
  CHECK(lines[3].rfind("cy participant ", 0) == 0);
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


TEST_CASE("SessionManager member tokens: issued at create, accept and admit, to the member alone; kept in a snapshot",
          "[security][session]") {
  Manager m;
  const std::string ta = NewToken(), tb = NewToken(), tc = NewToken();
  CHECK(ta.size() == 64);
  CHECK(ta != tb);
  auto created = m.Handle("ana", "create", "", ta);
  REQUIRE(created.ok());
  REQUIRE(created->front().kind == "token");
  CHECK(created->front().to == "ana");
  CHECK(created->front().a == ta);
  REQUIRE(m.Handle("ana", "invite", "bo").ok());
  auto accepted = m.Handle("bo", "accept", "", tb);
  REQUIRE(accepted.ok());
  CHECK(std::count_if(accepted->begin(), accepted->end(), [&](const Event& e) { return e.a == tb; }) == 1);
  for (const auto& e : accepted.value()) {
    if (e.a == tb) CHECK(e.to == "bo");  // never broadcast
  }
  REQUIRE(m.Handle("cy", "request").ok());
  auto admitted = m.Handle("ana", "admit", "cy", tc);
  REQUIRE(admitted.ok());
  CHECK(Has(admitted.value(), "token", "cy"));
  CHECK(m.Authentic("ana", ta));
  CHECK(m.Authentic("cy", tc));
  CHECK_FALSE(m.Authentic("ana", tb));
  CHECK_FALSE(m.Authentic("ana", ""));
  CHECK_FALSE(m.Authentic("ana", ta.substr(0, 63)));
  CHECK_FALSE(m.Authentic("dee", ""));
  // A restart (snapshot) keeps them; Who never shows them.
  auto restored = LoadState(SaveState(m.state()));
  REQUIRE(restored.ok());
  Manager back(std::move(restored.value()));
  CHECK(back.Authentic("bo", tb));
  CHECK_FALSE(back.Authentic("bo", ta));
  CHECK_THAT(back.Who(), !Catch::Contains(ta) && !Catch::Contains(tb));
}

TEST_CASE("SessionManager caps: fields, objects, attributes, state bytes, hot spots, join requests; take needs Modify",
          "[security][session]") {
  Manager m = Trio();
  REQUIRE(m.Handle("ana", "mode", "unregulated").ok());
  CHECK_THAT(m.Handle("ana", "say", std::string(Caps::kSay + 1, 'x')).status().message(),
             Catch::Contains("4097 bytes") && Catch::Contains("(say)"));
  CHECK(m.Handle("ana", "say", std::string(Caps::kSay, 'x')).ok());
  CHECK_THAT(m.Handle("ana", "action", "volume/v", "path", std::string(Caps::kValue + 1, 'p')).status().message(),
             Catch::Contains("(value)"));
  CHECK_THAT(m.Handle("ana", "invite", std::string(65, 'b')).status().message(), Catch::Contains("(name)"));
  CHECK_THAT(m.Handle("ana", "invite", "b\x1bo").status().message(), Catch::Contains("not a user name"));
  CHECK(ValidUserName("ana.b-c_d@host"));
  CHECK_FALSE(ValidUserName("ana bo"));
  CHECK_FALSE(ValidUserName(""));
  CHECK_FALSE(ValidUserName(std::string(65, 'a')));
  // Objects, then the bytes of all values.
  for (size_t i = 0; i < Caps::kObjects; ++i) REQUIRE(m.Handle("bo", "action", "volume/o" + std::to_string(i), "path", "p").ok());
  const uint64_t seq = m.shared().seq;
  CHECK_THAT(m.Handle("bo", "action", "volume/more", "path", "p").status().message(), Catch::Contains("(objects)"));
  const std::string big(Caps::kValue, 'p');
  std::string refused;
  for (size_t i = 0; i < Caps::kObjects && refused.empty(); ++i) {
    auto r = m.Handle("bo", "action", "volume/o" + std::to_string(i), "path", big);
    if (!r.ok()) refused = r.status().message();
  }
  CHECK_THAT(refused, Catch::Contains("(state)"));
  CHECK(m.shared().seq < seq + Caps::kStateBytes / Caps::kValue + 1);
  // Removing makes room again.
  REQUIRE(m.Handle("bo", "action", "volume/o0", "*", "").ok());
  CHECK(m.Handle("bo", "action", "volume/more", "path", "p").ok());
  // Hot spots need Modify, and there are at most kHotspots.
  REQUIRE(m.Handle("ana", "permit", "cy", "access,browse").ok());
  CHECK_THAT(m.Handle("cy", "take", "view/head.tf").status().message(), Catch::Contains("lack Modify"));
  for (size_t i = 0; i < Caps::kHotspots; ++i) REQUIRE(m.Handle("bo", "take", "view/h.x" + std::to_string(i)).ok());
  CHECK_THAT(m.Handle("ana", "take", "view/head.tf").status().message(), Catch::Contains("(hotspots)"));
  for (size_t i = 0; i < Caps::kAsking; ++i) REQUIRE(m.Handle("r" + std::to_string(i), "request").ok());
  CHECK_THAT(m.Handle("late", "request").status().message(), Catch::Contains("(requests)"));
}

}  // namespace
}  // namespace shastra::session
