// The session manager's decision logic (session/session.h).
#include <boost/archive/text_iarchive.hpp>
#include <boost/archive/text_oarchive.hpp>
#include <boost/serialization/map.hpp>
#include <boost/serialization/set.hpp>
#include <boost/serialization/string.hpp>
#include <boost/serialization/version.hpp>
#include <openssl/crypto.h>

#include <algorithm>
#include <cctype>
#include <sstream>

#include "session/session.h"
#include "xdr/handshake.h"

// Version 1 added the member's token; a version 0 file (no tokens) still loads.
BOOST_CLASS_VERSION(shastra::session::Member, 1)
BOOST_CLASS_VERSION(shastra::session::Manager::State, 1)
BOOST_CLASS_VERSION(shastra::session::SharedState, 1)

namespace boost::serialization {

template <class Ar>
void serialize(Ar& ar, shastra::session::Member& m, unsigned version) {
  ar & m.user & m.perms & m.has_override & m.present & m.order;
  if (version >= 1) ar & m.token;
}

template <class Ar>
void serialize(Ar& ar, shastra::session::SharedState& s, unsigned version) {
  ar & s.objects & s.seq;
  if (version >= 1) ar & s.path_setters;
}

template <class Ar>
void serialize(Ar& ar, shastra::session::Manager::State& s, unsigned version) {
  ar & s.leader & s.designees & s.members & s.invited & s.asking & s.regulated & s.baton & s.default_perms & s.hotspots &
      s.shared & s.next_order;
  if (version >= 1) ar & s.invite_codes & s.ask_tokens;
}

}  // namespace boost::serialization

namespace shastra::session {

namespace {

size_t ObjectBytes(const std::string& name, const std::map<std::string, std::string>& attrs) {
  size_t n = name.size();
  for (const auto& [k, v] : attrs) n += k.size() + v.size();
  return n;
}

size_t ActionBytes(const Action& a) { return a.user.size() + a.object.size() + a.attr.size() + a.value.size(); }

// "OP: WHAT is N bytes, over the cap of M (WORD)".
Status OverCap(const std::string& op, const std::string& what, size_t n, size_t cap, const char* word) {
  return InvalidArgument(op + ": " + what + " is " + std::to_string(n) + " bytes, over the cap of " + std::to_string(cap) +
                         " (" + word + "); nothing was done; send less");
}

Status Fits(const std::string& op, const std::string& what, const std::string& field, size_t cap, const char* word) {
  return field.size() > cap ? OverCap(op, what, field.size(), cap, word) : Status::Ok();
}

}  // namespace

Status CheckFieldCaps(const std::string& op, const std::string& a, const std::string& b, const std::string& c) {
  const std::string shown = Quote(op, 16);
  if (op.size() > Caps::kName) return OverCap(shown, "the request's name", op.size(), Caps::kName, "name");
  if (op == "say") {
    SHASTRA_RETURN_IF_ERROR(Fits(op, "the message", a, Caps::kSay, "say"));
  } else if (op == "action") {
    SHASTRA_RETURN_IF_ERROR(Fits(op, "the object", a, Caps::kName + 8, "name"));
    SHASTRA_RETURN_IF_ERROR(Fits(op, "the attribute", b, Caps::kName, "name"));
    return Fits(op, "the value", c, Caps::kValue, "value");
  } else if (op == "take" || op == "release") {
    SHASTRA_RETURN_IF_ERROR(Fits(op, "the item", a, Caps::kItem, "item"));
  } else if (op == "pointer" || op == "viewpos") {
    for (const std::string* f : {&a, &b, &c}) SHASTRA_RETURN_IF_ERROR(Fits(op, "a field", *f, Caps::kPresence, "presence"));
    return Status::Ok();
  } else {
    SHASTRA_RETURN_IF_ERROR(Fits(shown, "the first word", a, Caps::kName, "name"));
  }
  SHASTRA_RETURN_IF_ERROR(Fits(shown, "the second word", b, Caps::kName, "name"));
  return Fits(shown, "the third word", c, Caps::kName, "name");
}

bool ValidUserName(const std::string& s) {
  if (s.empty() || s.size() > Caps::kName) return false;
  return std::all_of(s.begin(), s.end(), [](char ch) {
    const auto u = static_cast<unsigned char>(ch);
    return u < 0x80 && (std::isalnum(u) || ch == '-' || ch == '_' || ch == '.' || ch == '@');
  });
}

std::string NewToken() { return Hex(xdr::RandomNonce()); }

std::string PermissionNames(uint32_t p) {
  std::string out;
  for (auto [bit, name] : {std::pair{kAccess, "access"}, {kBrowse, "browse"}, {kModify, "modify"}, {kCopy, "copy"}}) {
    if (p & bit) out += (out.empty() ? "" : ",") + std::string(name);
  }
  return out.empty() ? "none" : out;
}

Result<uint32_t> ParsePermissions(const std::string& text) {
  if (text == "all") return static_cast<uint32_t>(kAll);
  if (text == "none") return 0u;
  uint32_t p = 0;
  std::stringstream in(text);
  for (std::string w; std::getline(in, w, ',');) {
    if (w == "access") p |= kAccess;
    else if (w == "browse") p |= kBrowse;
    else if (w == "modify") p |= kModify;
    else if (w == "copy") p |= kCopy;
    else return InvalidArgument("permission " + Quote(w, 32) + " is not access, browse, modify or copy (or all, none)");
  }
  return p;
}

std::string SaveState(const Manager::State& s) {
  std::ostringstream out;
  {
    boost::archive::text_oarchive ar(out);
    ar << s;
  }
  return out.str();
}

Result<Manager::State> LoadState(const std::string& archive) {
  Manager::State s;
  try {
    std::istringstream in(archive);
    boost::archive::text_iarchive ar(in);
    ar >> s;
  } catch (const std::exception& e) {
    return Corrupt(std::string("session state: ") + e.what());
  }
  return s;
}

Manager::Manager(State restored) : state_(std::move(restored)) {
  for (const auto& [name, attrs] : state_.shared.objects) state_bytes_ += ObjectBytes(name, attrs);
}

namespace {

// Constant time; an empty `want` (restored from a file written before there were tokens) takes any.
bool SameSecret(const std::string& want, const std::string& got) {
  if (want.empty()) return true;
  return got.size() == want.size() && CRYPTO_memcmp(got.data(), want.data(), want.size()) == 0;
}

}  // namespace

bool Manager::Authentic(const std::string& user, const std::string& token) const {
  auto m = state_.members.find(user);
  return m != state_.members.end() && SameSecret(m->second.token, token);
}

bool Manager::MayClaim(const std::string& user, const std::string& token) const {
  auto t = state_.ask_tokens.find(user);
  return t == state_.ask_tokens.end() || SameSecret(t->second, token);
}

uint32_t Manager::PermsOf(const std::string& user) const {
  auto m = state_.members.find(user);
  if (m == state_.members.end()) return 0;
  if (user == state_.leader) return kAll;
  return m->second.has_override ? m->second.perms : state_.default_perms;
}

bool Manager::CanManage(const std::string& user) const {
  return user == state_.leader || state_.designees.count(user) != 0;
}

std::string Manager::NextLeader(const std::string& leaving) const {
  for (const auto& d : state_.designees) {
    auto m = state_.members.find(d);
    if (d != leaving && m != state_.members.end() && m->second.present) return d;
  }
  std::string best;
  uint64_t order = UINT64_MAX;
  for (const auto& [u, m] : state_.members) {
    if (u != leaving && m.present && m.order < order) best = u, order = m.order;
  }
  return best;
}

void Manager::ReleaseHotspots(const std::string& user, std::vector<Event>* ev) {
  for (auto it = state_.hotspots.begin(); it != state_.hotspots.end();) {
    if (it->second == user) {
      ev->push_back({"", "hotspot", user, it->first, "released", "", 0});
      it = state_.hotspots.erase(it);
    } else {
      ++it;
    }
  }
}

std::vector<Event> Manager::Depart(const std::string& user, const std::string& why) {
  std::vector<Event> ev;
  ev.push_back({user, "left", user, why, "", "", 0});  // to the one leaving (no longer a member when sent)
  ev.push_back({"", "left", user, why, "", "", 0});    // to everyone who stays
  ReleaseHotspots(user, &ev);
  const bool was_leader = user == state_.leader;
  const std::string next = was_leader ? NextLeader(user) : state_.leader;
  state_.members.erase(user);
  state_.designees.erase(user);
  if (was_leader) {
    state_.leader = next;
    ev.push_back({"", "leader", next, "", "", "", 0});
  }
  if (state_.baton == user) {
    state_.baton = state_.leader;
    ev.push_back({"", "baton", state_.leader, "returned", "", "", 0});
  }
  return ev;
}

std::vector<Event> Manager::Away(const std::string& user) {
  auto m = state_.members.find(user);
  if (m == state_.members.end() || !m->second.present) return {};
  m->second.present = false;
  return {{"", "away", user, "", "", "", 0}};
}

std::vector<Event> Manager::Expire(const std::string& user) {
  auto m = state_.members.find(user);
  if (m == state_.members.end() || m->second.present) return {};
  std::vector<Event> ev;
  if (state_.baton == user && !state_.leader.empty() && state_.leader != user) {
    state_.baton = state_.leader;
    ev.push_back({"", "baton", state_.leader, "returned", "", "", 0});
  }
  ReleaseHotspots(user, &ev);
  ev.push_back({"", "expired", user, "", "", "", 0});
  return ev;
}

bool Manager::ActionsSince(uint64_t seq, std::vector<session::Action>* out) const {
  out->clear();
  if (seq == shared().seq) return true;
  if (seq > shared().seq) return false;
  if (log_.empty() || log_.front().seq > seq + 1) return false;  // the tail does not reach back that far
  for (const auto& a : log_) {
    if (a.seq > seq) out->push_back(a);
  }
  return true;
}

// Text a member chose, kept on its line: control characters as \xHH (a newline would start a
// forged member's line in who).
static std::string OneLine(const std::string& text) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  for (const char ch : text) {
    const auto u = static_cast<unsigned char>(ch);
    if (u < 0x20 || u == 0x7f) {
      out += "\\x";
      out += kHex[u >> 4];
      out += kHex[u & 15];
    } else {
      out += ch;
    }
  }
  return out;
}

std::string Manager::Who() const {
  std::string out;
  for (const auto& [u, m] : state_.members) {
    std::string role = u == state_.leader ? "leader" : state_.designees.count(u) ? "designee" : "participant";
    std::string holds;
    for (const auto& [item, who] : state_.hotspots) {
      if (who == u) holds += (holds.empty() ? "" : ",") + item;
    }
    auto at = viewpos_.find(u);
    out += "\n" + u + " " + role + " " + PermissionNames(PermsOf(u)) + (m.present ? "" : " away") +
           (state_.regulated && state_.baton == u ? " baton" : "") + (holds.empty() ? "" : " holds " + OneLine(holds)) +
           (at == viewpos_.end() ? "" : " at " + OneLine(at->second));
  }
  // The mode, then a line per member (POLY prints each on its own line).
  return (state_.regulated ? "REGULATED" : "UNREGULATED") + out;
}

Status Manager::RequireMember(const std::string& u) const {
  if (!state_.members.count(u)) return InvalidArgument(Quote(u, 64) + " is not in this session");
  return Status::Ok();
}

Status Manager::RequireManager(const std::string& user, const std::string& op) const {
  if (!CanManage(user)) return InvalidArgument(op + ": only the leader (" + state_.leader + ") or a designee may do that");
  return Status::Ok();
}

Status Manager::AddMember(const std::string& u, const std::string& token, std::vector<Event>* ev) {
  if (state_.members.size() >= Caps::kMembers) {
    return InvalidArgument("the session has " + std::to_string(state_.members.size()) +
                           " members, its cap (members); nobody more can join until someone leaves");
  }
  Member m;
  m.user = u;
  m.token = token;
  m.order = state_.next_order++;
  state_.members[u] = m;
  if (!token.empty()) ev->push_back({u, "token", u, token, "", "", 0});  // to the new member alone
  return Status::Ok();
}

// create, accept, decline, request, rejoin: the requests of someone not (or no longer) present.
Result<std::vector<Event>> Manager::Enter(const std::string& user, const std::string& op, const std::string& code,
                                          const std::string& token) {
  State& s = state_;
  std::vector<Event> ev;
  if (op == "create") {
    if (!s.leader.empty()) return InvalidArgument("the session already has a leader, " + s.leader + "; join it instead");
    SHASTRA_RETURN_IF_ERROR(AddMember(user, token, &ev));
    s.leader = user;
    s.baton = user;
    ev.push_back({"", "joined", user, "leader", "", "", 0});
    return ev;
  }
  if (op == "accept" || op == "decline") {
    if (!s.invited.count(user)) return InvalidArgument("you (" + user + ") have not been invited to this session; ask to join with: session request HOST:PORT");
    if (auto want = s.invite_codes.find(user); want != s.invite_codes.end() && !SameSecret(want->second, code)) {
      return InvalidArgument(op + ": " + (code.empty() ? "no" : "not the") + " invitation code for " + user +
                             "; give the code that came with the invitation: session " +
                             (op == "accept" ? "join" : "decline") + " HOST:PORT CODE (the leader's POLY showed it)");
    }
    if (op == "decline") {
      s.invited.erase(user);
      s.invite_codes.erase(user);
      ev.push_back({s.leader, "declined", user, "", "", "", 0});
      return ev;
    }
    SHASTRA_RETURN_IF_ERROR(AddMember(user, token, &ev));
    s.invited.erase(user);
    s.invite_codes.erase(user);
    ev.push_back({"", "joined", user, "invited", "", "", 0});
    return ev;
  }
  if (op == "request") {
    if (s.members.count(user)) return InvalidArgument("you are already in this session");
    if (s.leader.empty()) return InvalidArgument("this session has no leader yet (nobody has created it); ask again later");
    if (!s.asking.count(user) && s.asking.size() >= Caps::kAsking) {
      return InvalidArgument("the session has " + std::to_string(s.asking.size()) +
                             " pending join requests, its cap (requests); ask again after the leader has answered some");
    }
    s.asking.insert(user);
    // The asker's proof while it waits: the first request's token stays (a hello under this name
    // needed it to ask again).
    const std::string& mine = s.ask_tokens.emplace(user, token).first->second;
    if (!mine.empty()) ev.push_back({user, "token", user, mine, "", "", 0});
    ev.push_back({s.leader, "asks", user, "", "", "", 0});
    for (const auto& d : s.designees) ev.push_back({d, "asks", user, "", "", "", 0});
    return ev;
  }
  if (op == "rejoin") {
    auto m = s.members.find(user);
    if (m == s.members.end()) return InvalidArgument("you (" + user + ") are not a member of this session; ask with: session request");
    m->second.present = true;
    ev.push_back({"", "back", user, "", "", "", 0});
    return ev;
  }
  return InvalidArgument("unknown session request " + Quote(op, 32));
}

// invite, admit, refuse, leave, remove, designee, mode, baton, permit, default: a member's
// requests about the session itself.
Result<std::vector<Event>> Manager::Manage(const std::string& user, const std::string& op, const std::string& a,
                                           const std::string& b) {
  State& s = state_;
  std::vector<Event> ev;
  if (op == "invite") {
    SHASTRA_RETURN_IF_ERROR(RequireManager(user, op));
    if (s.members.count(a)) return InvalidArgument(Quote(a, 64) + " is already in the session");
    if (a.empty()) return InvalidArgument("invite: whom?");
    if (!ValidUserName(a)) return InvalidArgument("invite: " + Quote(a, 64) + " is not a user name (letters, digits, - _ . @; 1 to 64)");
    if (!s.invited.count(a) && s.invited.size() >= Caps::kInvited) {
      return InvalidArgument("the session has " + std::to_string(s.invited.size()) +
                             " pending invitations, its cap (invitations); wait until some are answered");
    }
    s.invited.insert(a);
    const std::string& code = s.invite_codes.emplace(a, b).first->second;  // an invitation again keeps its code
    ev.push_back({a, "invited", user, "", code, "", 0});
    ev.push_back({user, "note", user, "invited " + a, code, "", 0});
    return ev;
  }
  if (op == "admit" || op == "refuse") {
    SHASTRA_RETURN_IF_ERROR(RequireManager(user, op));
    if (!s.asking.count(a)) return InvalidArgument(Quote(a, 64) + " has not asked to join");
    if (op == "refuse") {
      s.asking.erase(a);
      s.ask_tokens.erase(a);
      ev.push_back({a, "refused", user, "", "", "", 0});
      return ev;
    }
    SHASTRA_RETURN_IF_ERROR(AddMember(a, b, &ev));
    s.asking.erase(a);
    s.ask_tokens.erase(a);
    ev.push_back({"", "joined", a, "admitted by " + user, "", "", 0});
    return ev;
  }
  if (op == "leave") return Depart(user, "left");
  if (op == "remove") {
    SHASTRA_RETURN_IF_ERROR(RequireManager(user, op));
    SHASTRA_RETURN_IF_ERROR(RequireMember(a));
    if (a == s.leader) return InvalidArgument("the leader cannot be removed; the leader may leave");
    return Depart(a, "removed by " + user);
  }
  if (op == "designee") {
    if (user != s.leader) return InvalidArgument("designee: only the leader (" + s.leader + ") names designees");
    SHASTRA_RETURN_IF_ERROR(RequireMember(a));
    s.designees.insert(a);
    ev.push_back({"", "designee", a, "", "", "", 0});
    return ev;
  }
  if (op == "mode") {
    SHASTRA_RETURN_IF_ERROR(RequireManager(user, op));
    if (a != "regulated" && a != "unregulated") return InvalidArgument("mode: " + Quote(a, 32) + " is not regulated or unregulated");
    s.regulated = a == "regulated";
    if (s.regulated && (s.baton.empty() || !s.members.count(s.baton))) s.baton = s.leader;
    ev.push_back({"", "mode", user, a, s.regulated ? s.baton : "", "", 0});
    return ev;
  }
  if (op == "baton") {
    if (a == "pass") {
      if (user != s.baton && user != s.leader) {
        return InvalidArgument("baton: " + s.baton + " holds it; only the holder or the leader passes it (ask for it with: baton request)");
      }
      SHASTRA_RETURN_IF_ERROR(RequireMember(b));
      s.baton = b;
      ev.push_back({"", "baton", b, "passed by " + user, "", "", 0});
      return ev;
    }
    if (a == "request") {
      if (user == s.baton) return InvalidArgument("you already hold the baton");
      ev.push_back({s.baton, "baton-request", user, "", "", "", 0});
      return ev;
    }
    return InvalidArgument("baton: " + Quote(a, 32) + " is not pass USER or request");
  }
  if (op == "permit" || op == "default") {
    SHASTRA_RETURN_IF_ERROR(RequireManager(user, op));
    auto p = ParsePermissions(op == "permit" ? b : a);
    if (!p.ok()) return p.status();
    if (op == "default") {
      s.default_perms = p.value();
      ev.push_back({"", "perms", user, "default", PermissionNames(p.value()), "", 0});
      return ev;
    }
    SHASTRA_RETURN_IF_ERROR(RequireMember(a));
    s.members[a].perms = p.value();
    s.members[a].has_override = true;
    ev.push_back({"", "perms", user, a, PermissionNames(p.value()), "", 0});
    return ev;
  }
  return InvalidArgument("unknown session request " + Quote(op, 32));
}

// A change to the shared objects: Modify, the baton in REGULATED mode and the hot spots decide.
Result<std::vector<Event>> Manager::Act(const std::string& user, const std::string& a, const std::string& b_in,
                                        const std::string& c_in) {
  State& s = state_;
  std::vector<Event> ev;
  // "cutaways+" (POLY's `cutaway NAME add`) appends one cutaway to the list as this manager holds
  // it now, so that two members adding at once both land; everyone is sent the whole list.
  std::string b = b_in, c = c_in;
  if (b == kAppendCutaway) {
    if (c.empty() || c.find(';') != std::string::npos) {
      return InvalidArgument("cutaways+: one cutaway (box:... or plane:...) to add, not " + Quote(c, 64));
    }
    SHASTRA_RETURN_IF_ERROR(CheckAction({0, user, a, "cutaways", c}));
    const auto o = s.shared.objects.find(a);
    const std::string now = o == s.shared.objects.end() || !o->second.count("cutaways") ? "" : o->second.at("cutaways");
    b = "cutaways";
    c = now.empty() ? c : now + ";" + c;
    SHASTRA_RETURN_IF_ERROR(Fits("action", "the cutaways with the one added", c, Caps::kValue, "value"));
  }
  const uint32_t perms = PermsOf(user);
  if (!(perms & kModify)) {
    return InvalidArgument("you lack Modify permission (you have " + PermissionNames(perms) +
                           "); nothing was changed; ask the leader for: session permit " + user + " all");
  }
  if (s.regulated && s.baton != user) {
    return InvalidArgument("REGULATED mode: only the baton holder (" + s.baton +
                           ") may change shared state; ask for it with: baton request");
  }
  for (const std::string& item : {a, a + "." + b}) {
    auto held = s.hotspots.find(item);
    if (held != s.hotspots.end() && held->second != user) {
      return InvalidArgument("hot spot " + item + " is held by " + held->second +
                             "; nothing was changed; wait until it is released (who shows hot spots)");
    }
  }
  session::Action act;
  act.seq = shared().seq + 1;
  act.user = user;
  act.object = a;
  act.attr = b;
  act.value = c;
  SHASTRA_RETURN_IF_ERROR(CheckAction(act));
  auto growth = Growth(act);
  if (!growth.ok()) return growth.status();
  SHASTRA_RETURN_IF_ERROR(state_.shared.Apply(act));
  state_bytes_ = static_cast<size_t>(static_cast<long long>(state_bytes_) + growth.value());
  log_.push_back(act);
  log_bytes_ += ActionBytes(act);
  while (log_.size() > Caps::kTailActions || log_bytes_ > Caps::kTailBytes) {
    log_bytes_ -= ActionBytes(log_.front());
    log_.pop_front();
  }
  ev.push_back({"", "action", user, a, b, c, act.seq});
  return ev;
}

Result<long long> Manager::Growth(const Action& act) const {
  const auto& objects = state_.shared.objects;
  const auto o = objects.find(act.object);
  if (act.attr == "*" && act.value.empty()) {
    return o == objects.end() ? 0LL : -static_cast<long long>(ObjectBytes(o->first, o->second));
  }
  const bool have_attr = o != objects.end() && o->second.count(act.attr);
  if (act.value.empty()) {
    return have_attr ? -static_cast<long long>(act.attr.size() + o->second.at(act.attr).size()) : 0LL;
  }
  long long grow = 0;
  if (o == objects.end()) {
    if (objects.size() >= Caps::kObjects) {
      return InvalidArgument("the session holds " + std::to_string(objects.size()) +
                             " objects, its cap (objects); nothing was changed; remove one before adding " +
                             Quote(act.object, 80));
    }
    grow += static_cast<long long>(act.object.size());
  }
  if (!have_attr) {
    if (o != objects.end() && o->second.size() >= Caps::kAttributes) {
      return InvalidArgument(act.object + " has " + std::to_string(o->second.size()) +
                             " attributes, its cap (attributes); nothing was changed");
    }
    grow += static_cast<long long>(act.attr.size() + act.value.size());
  } else {
    grow += static_cast<long long>(act.value.size()) - static_cast<long long>(o->second.at(act.attr).size());
  }
  if (grow > 0 && state_bytes_ + static_cast<size_t>(grow) > Caps::kStateBytes) {
    return InvalidArgument("the shared objects would hold " + std::to_string(state_bytes_ + static_cast<size_t>(grow)) +
                           " bytes, over their cap of " + std::to_string(Caps::kStateBytes) +
                           " (state); nothing was changed; remove or shorten values first");
  }
  return grow;
}

// take and release: a hot spot is taken to change it, so taking needs Modify.
Result<std::vector<Event>> Manager::Hotspot(const std::string& user, const std::string& op, const std::string& item) {
  State& s = state_;
  std::vector<Event> ev;
  auto held = s.hotspots.find(item);
  if (op == "release") {
    if (held == s.hotspots.end() || held->second != user) return InvalidArgument("you do not hold hot spot " + Quote(item, 64));
    s.hotspots.erase(held);
    ev.push_back({"", "hotspot", user, item, "released", "", 0});
    return ev;
  }
  if (item.empty()) return InvalidArgument("take: which item? (e.g. view/head.tf)");
  const uint32_t perms = PermsOf(user);
  if (!(perms & kModify)) {
    return InvalidArgument("take: you lack Modify permission (you have " + PermissionNames(perms) +
                           "); a hot spot is taken to change it; ask the leader for: session permit " + user + " all");
  }
  if (held != s.hotspots.end() && held->second != user) {
    return InvalidArgument("hot spot " + item + " is held by " + held->second + "; wait until it is released (who shows hot spots)");
  }
  if (held == s.hotspots.end() && s.hotspots.size() >= Caps::kHotspots) {
    return InvalidArgument("the session has " + std::to_string(s.hotspots.size()) +
                           " hot spots taken, its cap (hotspots); release one first");
  }
  s.hotspots[item] = user;
  ev.push_back({"", "hotspot", user, item, "taken", "", 0});
  return ev;
}

Result<std::vector<Event>> Manager::Handle(const std::string& user, const std::string& op, const std::string& a,
                                           const std::string& b, const std::string& c) {
  static const std::set<std::string> entering = {"create", "accept", "decline", "request", "rejoin"};
  static const std::set<std::string> managing = {"invite", "admit",    "refuse", "leave", "remove",
                                                 "designee", "mode", "baton", "permit", "default"};
  SHASTRA_RETURN_IF_ERROR(CheckFieldCaps(op, a, b, c));
  if (entering.count(op)) return Enter(user, op, a, b);
  // Everything else needs membership.
  SHASTRA_RETURN_IF_ERROR(RequireMember(user));
  if (managing.count(op)) return Manage(user, op, a, b);
  if (op == "action") return Act(user, a, b, c);
  if (op == "take" || op == "release") return Hotspot(user, op, a);
  std::vector<Event> ev;
  if (op == "browse") {
    if (!(PermsOf(user) & kBrowse)) return InvalidArgument("you lack Browse permission: you may not move your own view (ask the leader for: session permit " + user + " access,browse)");
    return ev;
  }
  if (op == "copy") {
    if (!(PermsOf(user) & kCopy)) {
      return InvalidArgument("you lack Copy permission (ask the leader for: session permit " + user + " ...,copy)");
    }
    return ev;
  }
  if (op == "say") {
    ev.push_back({"", "say", user, a, "", "", 0});
    return ev;
  }
  if (op == "who") return ev;  // answered with Who() in the OK, nothing to tell anyone
  return InvalidArgument("unknown session request " + Quote(op, 32));
}

}  // namespace shastra::session
