// session/session.h — the collaboration session manager (paper §3): membership, modes, the baton,
// permissions, hot spots, and the one order of every modifying action.
//
// Manager is the decision logic, free of sockets and clocks so it can be tested on its own: each
// request from a user yields the events to send (to whom), or an error naming what was missing;
// nothing of a refused request is applied. The daemon (`shastra session`, session.cc) feeds it
// requests from connections in arrival order, sends the events, and keeps the durable part
// (Manager::State) on disk: a snapshot plus a journal of the actions since, fsync'ed before an
// action is acknowledged, so a restart after SIGKILL loses nothing that was acknowledged.
#ifndef SHASTRA_SESSION_SESSION_H_
#define SHASTRA_SESSION_SESSION_H_

#include <cstddef>
#include <cstdint>
#include <deque>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "base/status.h"
#include "session/shared_state.h"

namespace shastra::session {

enum Permission : uint32_t { kAccess = 1, kBrowse = 2, kModify = 4, kCopy = 8, kAll = 15 };
std::string PermissionNames(uint32_t perms);           // "access,browse,modify"
Result<uint32_t> ParsePermissions(const std::string& text);  // "access,browse" or "all" or "none"

// What the manager tells participants. `to` empty: everyone present with Access.
struct Event {
  std::string to;      // one user, or "" for all
  std::string kind;    // "action", "snapshot", "joined", "left", "invited", "asks", "baton", "mode", ...
  std::string user;    // who caused it
  std::string a, b, c; // kind-specific
  uint64_t seq = 0;    // for "action" and "snapshot"
};

struct Member {
  std::string user;
  std::string token;        // the member's secret (NewToken), proven at every hello; never sent to others
  uint32_t perms = 0;       // 0 with has_override false: the session default applies
  bool has_override = false;
  bool present = true;      // false: away (connection lost) or not yet joined
  uint64_t order = 0;       // when they joined (longest present = smallest)
};

// What one participant may put in the session, and how much the session holds: every request
// over a cap is refused with an error naming the cap (its word in parentheses, e.g. "(say)"), and
// nothing of it is applied. The caps keep a snapshot well below what a POLY accepts (the 16 MiB of
// one field, xdr::kMaxSessionField) and the manager's memory bounded.
struct Caps {
  static constexpr size_t kName = 64;             // user names, session request words (name)
  static constexpr size_t kItem = 160;            // a hot spot's item, OBJECT.ATTR (item)
  static constexpr size_t kValue = 64 << 10;      // an attribute's value (value)
  static constexpr size_t kSay = 4 << 10;         // one say message (say)
  static constexpr size_t kPresence = 1 << 10;    // a pointer or viewpos field, never journaled (presence)
  static constexpr size_t kObjects = 1024;        // shared objects (objects)
  static constexpr size_t kAttributes = 64;       // attributes of one object (attributes)
  static constexpr size_t kStateBytes = 8 << 20;  // names, attributes and values of all objects (state)
  static constexpr size_t kHotspots = 256;        // hot spots held in all (hotspots)
  static constexpr size_t kAsking = 64;           // pending join requests (requests)
  static constexpr size_t kInvited = 256;         // pending invitations (invitations)
  static constexpr size_t kMembers = 256;         // members (members)
  static constexpr size_t kTailActions = 100000;  // actions kept for catch-up ...
  static constexpr size_t kTailBytes = 8 << 20;   // ... and their bytes; older: a snapshot
};
// Whether the fields of request `op` fit the caps above (kInvalidArgument naming the cap). Manager
// checks it for every request; the daemon for those it handles itself (pointer, viewpos, hello).
Status CheckFieldCaps(const std::string& op, const std::string& a, const std::string& b, const std::string& c);
// A user name: letters, digits, - _ . @, 1 to 64 of them (no spaces, no control characters).
bool ValidUserName(const std::string& s);
// A fresh member token: 64 hex digits from OpenSSL's RAND_bytes.
std::string NewToken();

class Manager {
 public:
  struct State {
    std::string leader;
    std::set<std::string> designees;
    std::map<std::string, Member> members;
    std::set<std::string> invited, asking;
    // The secrets of those not yet members (drawn by the daemon, journaled with the request): an
    // invitee's invitation code, which accept and decline must present, and an asker's token,
    // which a hello under that name must present while the request is pending. Absent for an
    // invitation or request restored from a file written before they existed (version 0).
    std::map<std::string, std::string> invite_codes, ask_tokens;
    bool regulated = true;
    std::string baton;                          // holder in REGULATED mode
    uint32_t default_perms = kAccess | kBrowse | kModify | kCopy;
    std::map<std::string, std::string> hotspots;  // item -> holder
    SharedState shared;                         // the shared objects
    uint64_t next_order = 1;
  };

  Manager() = default;
  explicit Manager(State restored);  // from a snapshot
  // Requests: op and up to three arguments, from `user` (who is connected). Returns the events to
  // send, or the error for the requester. create, accept and admit make a member: their `b` is
  // that member's token, drawn by the daemon (NewToken) and journaled with the request, so that a
  // replay gives everyone the token they were given; an event of kind "token" (a = the token)
  // goes to the new member alone. invite and request draw one too (b): the invitation code, which
  // accept and decline must give as `a` (the inviter hears it in the note event's b; the invitee
  // in the invited event's b), and the asker's token (a "token" event to the asker).
  Result<std::vector<Event>> Handle(const std::string& user, const std::string& op, const std::string& a = "",
                                    const std::string& b = "", const std::string& c = "");
  // The connection of `user` dropped: away; after the timeout (Expire) the baton and hot spots go.
  std::vector<Event> Away(const std::string& user);
  std::vector<Event> Expire(const std::string& user);
  // The actions after `seq` still in the log tail, or nothing when a snapshot is needed.
  bool ActionsSince(uint64_t seq, std::vector<Action>* out) const;
  uint32_t PermsOf(const std::string& user) const;
  bool IsMember(const std::string& user) const { return state_.members.count(user) != 0; }
  // Whether `token` is the member's (constant time); true for a member restored from a file that
  // had no tokens (version 0), false for anyone else.
  bool Authentic(const std::string& user, const std::string& token) const;
  // Whether a hello under `user`, not a member, may be taken: true unless `user` has asked to join
  // and `token` is not the asker's token the manager gave it.
  bool MayClaim(const std::string& user, const std::string& token) const;
  const State& state() const { return state_; }
  // The repository of shared objects, with the sequence number of the last action.
  const SharedState& shared() const { return state_.shared; }
  std::string Who() const;  // one line per participant
  // The latest viewing position a participant reported ("view head az 30 el 10 zoom 1"): shown
  // by Who, never logged or journaled.
  void SetViewpos(const std::string& user, const std::string& where) { viewpos_[user] = where; }

 private:
  bool CanManage(const std::string& user) const;
  Status RequireMember(const std::string& u) const;
  Status RequireManager(const std::string& user, const std::string& op) const;
  Status AddMember(const std::string& u, const std::string& token, std::vector<Event>* ev);
  // The parts of Handle: joining, managing the session, changing the shared objects.
  Result<std::vector<Event>> Enter(const std::string& user, const std::string& op, const std::string& code,
                                   const std::string& token);
  Result<std::vector<Event>> Manage(const std::string& user, const std::string& op, const std::string& a,
                                    const std::string& b);
  Result<std::vector<Event>> Act(const std::string& user, const std::string& a, const std::string& b,
                                 const std::string& c);
  Result<std::vector<Event>> Hotspot(const std::string& user, const std::string& op, const std::string& item);
  // The growth of the state's bytes if `act` were applied, or the cap it would break.
  Result<long long> Growth(const Action& act) const;
  std::string NextLeader(const std::string& leaving) const;
  std::vector<Event> Depart(const std::string& user, const std::string& why);
  void ReleaseHotspots(const std::string& user, std::vector<Event>* ev);
  State state_;
  std::deque<Action> log_;
  size_t log_bytes_ = 0;    // of the values in log_
  size_t state_bytes_ = 0;  // of state_.shared.objects: names, attributes, values
  std::map<std::string, std::string> viewpos_;
};

// Serializes State (Boost.Serialization, text) for snapshots; Load fails with kCorrupt.
std::string SaveState(const Manager::State& s);
Result<Manager::State> LoadState(const std::string& archive);

}  // namespace shastra::session

#endif  // SHASTRA_SESSION_SESSION_H_
