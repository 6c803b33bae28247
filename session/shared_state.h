// session/shared_state.h — the shared data model of a collaboration (paper §3): what every
// participant's POLY holds and the session manager orders, logs and snapshots.
//
// The state is plain data: objects ("volume/head", "view/head") of string attributes ("path",
// "azimuth", "tf", ...). Every change is an Action (object, attribute, value) applied in order, so
// two copies that apply the same actions in the same order hold identical state (Digest compares
// them). The schema (which objects exist; a view's attributes and their values are the table of
// volume/view_spec.h) is checked here, so that a session manager can refuse a bad value without
// knowing what a volume is.
// Plain values: no threads, no I/O; errors are kInvalidArgument naming the attribute.
#ifndef SHASTRA_SESSION_SHARED_STATE_H_
#define SHASTRA_SESSION_SHARED_STATE_H_

#include <array>
#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "base/status.h"

namespace shastra::session {

// One modifying action. An empty value removes the attribute; attribute "*" with an empty value
// removes the whole object.
// The attribute POLY sends for `cutaway NAME add` in a session: the manager appends its one
// cutaway to the view's list as it holds it then and orders a plain "cutaways" action with the
// whole list (so that two members adding at once both land). Never in the shared state itself.
inline constexpr const char* kAppendCutaway = "cutaways+";

struct Action {
  uint64_t seq = 0;       // given by whoever orders actions (the session manager); 0 locally
  std::string user;       // who did it
  std::string object, attr, value;
};

// Whether `a` fits the schema (object kind and name, attribute, value), without applying it.
Status CheckAction(const Action& a);

struct SharedState {
  std::map<std::string, std::map<std::string, std::string>> objects;
  uint64_t seq = 0;  // of the last action applied
  // Who last set each volume object's path ("volume/NAME" -> user), so that a member who gets the
  // state from a snapshot can still say whose path it is asked to open. Not part of Digest.
  std::map<std::string, std::string> path_setters;
  // Checks `a` (CheckAction) and applies it; the state is unchanged on error.
  Status Apply(const Action& a);
  // SHA-256 (hex) of the canonical encoding of `objects`: equal state, equal digest.
  std::string Digest() const;
  // Boost.Serialization text archive of the whole state (snapshots, session files): objects, seq,
  // then path_setters (an archive written before path_setters existed loads with none).
  std::string Save() const;
  static Result<SharedState> Load(const std::string& archive);
  std::string Get(const std::string& object, const std::string& attr, const std::string& fallback = "") const;
};

// The value syntax of the schema, for those who read attributes:
// an object's NAME: letters, digits, - _ ., 1 to 64 of them.
bool ValidName(const std::string& s);
// A number: the whole text, finite.
bool IsNumber(const std::string& s, double* out = nullptr);
// SHA-256 as 64 hex digits.
std::string Hex(const std::array<uint8_t, 32>& digest);

}  // namespace shastra::session

#endif  // SHASTRA_SESSION_SHARED_STATE_H_
