// session/shared_state.h — the shared data model of a collaboration (paper §3): what every
// participant's POLY holds and the session manager orders, logs and snapshots.
//
// The state is plain data: objects ("volume/head", "view/head") of string attributes ("path",
// "azimuth", "tf", ...). Every change is an Action (object, attribute, value) applied in order, so
// two copies that apply the same actions in the same order hold identical state (Digest compares
// them). The attribute schema (which objects and attributes exist, what their values must be) is
// here too, so that a session manager can refuse a bad value without knowing what a volume is.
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

// One control point of a view's edited transfer function (its `opacity` attribute, points joined
// by ';'): "VALUE:ALPHA", or "VALUE:ALPHA:#RRGGBB" with a colour of its own. When any point has a
// colour, the colours are the points' (a point without one takes the preset's colour at its
// value); otherwise the preset's colours stay. Values increase; 1 to 256 points.
struct TfPoint {
  double value = 0, alpha = 0;
  bool has_color = false;
  std::array<uint8_t, 3> rgb{};
};
Result<std::vector<TfPoint>> ParseTfPoints(const std::string& text);
std::string FormatTfPoints(const std::vector<TfPoint>& points);

// One modifying action. An empty value removes the attribute; attribute "*" with an empty value
// removes the whole object.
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
  // Checks `a` (CheckAction) and applies it; the state is unchanged on error.
  Status Apply(const Action& a);
  // SHA-256 (hex) of the canonical encoding of `objects`: equal state, equal digest.
  std::string Digest() const;
  // Boost.Serialization text archive of the whole state (snapshots, session files).
  std::string Save() const;
  static Result<SharedState> Load(const std::string& archive);
  std::string Get(const std::string& object, const std::string& attr, const std::string& fallback = "") const;
};

// The value syntax of the schema, for those who read attributes:
// an object's NAME: letters, digits, - _ ., 1 to 64 of them.
bool ValidName(const std::string& s);
// A number: the whole text, finite.
bool IsNumber(const std::string& s, double* out = nullptr);
// `s` cut at `sep` (a trailing empty piece dropped): cutaway lists, TF points.
std::vector<std::string> SplitList(const std::string& s, char sep);
// A view's `pan`: "X,Y" in millimetres.
bool ParsePan(const std::string& text, double* x, double* y);
// Whether a view has attribute `attr`.
bool IsViewAttribute(const std::string& attr);
// SHA-256 as 64 hex digits.
std::string Hex(const std::array<uint8_t, 32>& digest);

}  // namespace shastra::session

#endif  // SHASTRA_SESSION_SHARED_STATE_H_
