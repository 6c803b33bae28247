// volume/view_spec.h — the view attributes: one table of what a view of a volume can be told
// (camera, sampler, shading, transfer function, cutaways, render mode, ...), so that each
// attribute's name, default and value syntax live once.
//
// A row names the attribute as the shared state and POLY's command language spell it, the
// `shastra render` flag that sets the same thing, the value used when none is given, the value's
// syntax and, for a render setting, how a value goes into RenderSettings. Three callers read it:
//   - session/shared_state.cc (CheckViewValue): which values may enter the shared state;
//   - poly/engine.cc (ApplyViewValue): a view's attributes become RenderSettings;
//   - tools/render_tool.cc (ApplyViewFlag): `shastra render`'s flags become the same RenderSettings.
// A value gives the same RenderSettings whichever of the last two sets it (tests/view_spec_test.cc).
//
// Plain functions over a static table: thread-safe, no I/O (but a --tf flag naming a file).
// Errors are kInvalidArgument and keep the framing each caller always had: attributes say
// "zoom: must be in (0, 1000]", flags say "--zoom: 'x' is not a number".
#ifndef SHASTRA_VOLUME_VIEW_SPEC_H_
#define SHASTRA_VOLUME_VIEW_SPEC_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {

enum class ViewSyntax : uint8_t {
  kNumber,    // a finite number (base/flags.h's syntax), maybe within the row's range
  kWord,      // one of a few words: the row's `is_word` and `words`
  kPreset,    // a transfer-function preset (a --tf flag may also name a file)
  kCutaways,  // Cutaway specs joined by ';' (the flag: one per --cutaway)
  kOpacity,   // TfPoints joined by ';' (below)
  kPan,       // "X,Y": millimetres right and up in the image
  kText,      // any text (the session checks that `volume` is a name)
};

// What applying a value needs besides its text: the volume the view shows.
struct ViewContext {
  Dims dims{0, 0, 0};      // cutaway percentages, pan
  Vec3d spacing{1, 1, 1};  // pan
  TfContext tf;            // transfer-function presets
  Axes axes = kLpsAxes;    // the named anatomical view (`from`): the voxel axes' patient directions
};

struct ViewAttribute {
  const char* name;      // in the shared state and the command language; nullptr: a flag only
  const char* flag;      // `shastra render`'s, without "--"; nullptr: an attribute only
  ViewSyntax syntax;
  const char* fallback;  // the value when none is given ("": none); RenderSettings{} agrees
  // kNumber: whether a value is in range, and the error when not (nullptr: any number).
  bool (*in_range)(double v) = nullptr;
  const char* range_error = nullptr;
  // kWord: whether `text` is one of the words, and the words as errors list them.
  bool (*is_word)(std::string_view text) = nullptr;
  const char* words = nullptr;
  size_t quote = 32;  // how much of a bad value an attribute's error quotes
  // Puts a value that CheckViewValue accepts into `s`; nullptr: not a render setting (mode,
  // iso, ...: POLY's engine reads those itself). Rows apply in table order (pan after the
  // camera it moves, opacity after the tf it edits).
  Status (*apply)(const std::string& text, const ViewContext& ctx, RenderSettings* s) = nullptr;
};

// Every row, in the order they apply.
const std::vector<ViewAttribute>& ViewAttributes();
// The row of attribute `name` (flag-only rows have none); nullptr when a view has no such attribute.
const ViewAttribute* FindViewAttribute(std::string_view name);
// The attribute's fallback ("" when there is no such attribute).
const char* ViewDefault(std::string_view name);

// Whether `text` (not empty) may be the attribute's value; errors name the attribute.
Status CheckViewValue(const ViewAttribute& row, const std::string& text);
// A view's value (checked when it entered the state) into `s`: "" changes nothing, and so does a
// number, word or pan that does not parse (a state loaded unchecked renders with the defaults).
// Errors (a cutaway outside the syntax, a transfer function that does not resolve) as they come.
Status ApplyViewValue(const ViewAttribute& row, const std::string& text, const ViewContext& ctx, RenderSettings* s);
// One value of the row's flag into `s`, with errors that name the flag ("--sampler 'x' is not
// nearest or trilinear"); the range of numbers is ValidateSettings' to check. Not for kPan, which
// `shastra render` applies per frame (ParsePan), nor for attribute-only rows.
Status ApplyViewFlag(const ViewAttribute& row, const std::string& text, const ViewContext& ctx, RenderSettings* s);

// The pan syntax, "X,Y"; errors name `what` as ParseList's do ("--pan: '1' needs 2 ...").
Result<std::array<double, 2>> ParsePan(std::string_view what, std::string_view text);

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

}  // namespace shastra

#endif  // SHASTRA_VOLUME_VIEW_SPEC_H_
