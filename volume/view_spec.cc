// volume/view_spec.cc — the view attributes' table (volume/view_spec.h).
#include "volume/view_spec.h"

#include <algorithm>
#include <cctype>
#include <cstdio>

#include "base/flags.h"

namespace shastra {

namespace {

// `s` cut at `sep`, a trailing empty piece dropped (cutaway lists, TF points).
std::vector<std::string> SplitList(const std::string& s, char sep) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s) {
    if (c == sep) {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  if (!cur.empty()) out.push_back(cur);
  return out;
}

Status Number(const std::string& text, double* out) {
  const auto v = ParseDouble("", text);
  if (v.ok()) *out = v.value();
  return Status::Ok();
}

Status Cutaways(const std::string& text, const ViewContext& ctx, RenderSettings* s) {
  for (const auto& c : SplitList(text, ';')) {
    auto cut = ParseCutaway(c, ctx.dims, ctx.axes, ctx.spacing);
    if (!cut.ok()) return cut.status();
    s->cutaways.push_back(cut.value());
  }
  return Status::Ok();
}

Status Tf(const std::string& text, const ViewContext& ctx, RenderSettings* s) {
  auto tf = ResolveTransferFunction(text, ctx.tf);
  if (!tf.ok()) return tf.status();
  s->tf = std::move(tf.value());
  return Status::Ok();
}

// An edited curve (the TF editor) replaces the preset's opacity; the preset's colours stay
// unless a point has a colour of its own (then every point's colour is the ramp).
Status Opacity(const std::string& text, const ViewContext&, RenderSettings* s) {
  auto points = ParseTfPoints(text);
  if (!points.ok()) return points.status();
  const bool coloured = std::any_of(points->begin(), points->end(), [](const TfPoint& p) { return p.has_color; });
  std::vector<TransferFunction::ColorPoint> colors;
  s->tf.opacity.clear();
  for (const auto& p : points.value()) {
    s->tf.opacity.push_back({p.value, p.alpha});
    if (!coloured) continue;
    const auto preset = s->tf.Color(p.value);
    colors.push_back(p.has_color ? TransferFunction::ColorPoint{p.value, p.rgb[0] / 255.0, p.rgb[1] / 255.0, p.rgb[2] / 255.0}
                                 : TransferFunction::ColorPoint{p.value, preset[0], preset[1], preset[2]});
  }
  if (coloured) s->tf.color = std::move(colors);
  return Status::Ok();
}

Status Pan(const std::string& text, const ViewContext& ctx, RenderSettings* s) {
  const auto xy = ParsePan("pan", text);
  if (xy.ok()) s->camera = PanCamera(s->camera, ctx.dims, ctx.spacing, xy.value()[0], xy.value()[1]);
  return Status::Ok();
}

bool IsSampler(std::string_view t) {
  Sampler s;
  return ParseSampler(t, &s);
}

bool IsShading(std::string_view t) {
  Shading s;
  return ParseShading(t, &s);
}

using S = ViewSyntax;
using Apply = Status (*)(const std::string& text, const ViewContext& ctx, RenderSettings* s);

// Rows of each kind, one line each in the table below.
ViewAttribute Row(const char* name, const char* flag, ViewSyntax syntax, const char* fallback, Apply apply) {
  ViewAttribute a{name, flag, syntax, fallback};
  a.apply = apply;
  return a;
}
ViewAttribute Num(const char* name, const char* flag, const char* fallback, Apply apply,
                  bool (*in_range)(double) = nullptr, const char* range_error = nullptr) {
  ViewAttribute a = Row(name, flag, S::kNumber, fallback, apply);
  a.in_range = in_range, a.range_error = range_error;
  return a;
}
ViewAttribute Word(const char* name, const char* flag, const char* fallback, bool (*is_word)(std::string_view),
                   const char* words, Apply apply, size_t quote = 32) {
  ViewAttribute a = Row(name, flag, S::kWord, fallback, apply);
  a.is_word = is_word, a.words = words, a.quote = quote;
  return a;
}

}  // namespace

const std::vector<ViewAttribute>& ViewAttributes() {
  using Ctx = const ViewContext&;
  using T = const std::string&;
  // Numbers the renderer has limits for are checked here too, so that a bad value never enters
  // the shared state; `shastra render` leaves them to ValidateSettings (its own messages).
  static const std::vector<ViewAttribute> k = {
      Num("azimuth", "azimuth", "0", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->camera.azimuth); }),
      Num("elevation", "elevation", "0", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->camera.elevation); }),
      Num("roll", "roll", "0", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->camera.roll); }),
      Num("zoom", "zoom", "1", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->camera.zoom); },
          [](double v) { return v > 0 && v <= 1000; }, "zoom: must be in (0, 1000]"),
      Num("fov", "fov", "30", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->camera.fov); },
          [](double v) { return v > 0 && v < 170; }, "fov: must be in (0, 170) degrees"),
      // Where the patient is seen from, superior up (anterior up from above and below); azimuth,
      // elevation and roll turn the camera from there.
      Word("from", "view", "anterior",
           [](std::string_view t) {
             AnatomicalView v;
             return ParseAnatomicalView(t, &v);
           },
           "anterior, posterior, left, right, superior or inferior",
           [](T t, Ctx ctx, RenderSettings* s) {
             AnatomicalView v;
             if (ParseAnatomicalView(t, &v)) AnatomicalFrame(v, ctx.axes, &s->camera);
             return Status::Ok();
           }),
      Num("step", "step", "0.5", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->step); },
          [](double v) { return v >= 0.01 && v <= 16; }, "step: must be 0.01..16 voxels"),
      Num(nullptr, "termination", "0.02", [](T t, Ctx, RenderSettings* s) { return Number(t, &s->termination); }),
      Word("sampler", "sampler", "trilinear", IsSampler, "nearest or trilinear",
           [](T t, Ctx, RenderSettings* s) { ParseSampler(t, &s->sampler); return Status::Ok(); }),
      Word("shading", "shading", "gradient", IsShading, "none, zbuffer or gradient",
           [](T t, Ctx, RenderSettings* s) { ParseShading(t, &s->shading); return Status::Ok(); }),
      Row("cutaways", "cutaway", S::kCutaways, "", Cutaways),
      Row("tf", "tf", S::kPreset, "ct-bone", Tf),
      Row("opacity", nullptr, S::kOpacity, "", Opacity),
      Row("pan", "pan", S::kPan, "", Pan),
      // Not render settings: POLY's engine reads them itself.
      Word("mode", nullptr, "volume", [](std::string_view t) { return t == "volume" || t == "iso" || t == "slice"; },
           "volume, iso or slice", nullptr),
      Num("iso", nullptr, "", nullptr),  // none: the middle of the data range
      Word("axis", nullptr, "z", [](std::string_view t) { return t == "x" || t == "y" || t == "z"; }, "x, y or z",
           nullptr, 8),
      Num("index", nullptr, "", nullptr),   // none: the middle slice
      Num("window", nullptr, "", nullptr),  // none (or no level): the slice's 1st..99th percentile
      Num("level", nullptr, "", nullptr),
      Row("volume", nullptr, S::kText, "", nullptr),  // none: the volume of the view's own name
  };
  return k;
}

const ViewAttribute* FindViewAttribute(std::string_view name) {
  for (const ViewAttribute& a : ViewAttributes()) {
    if (a.name && name == a.name) return &a;
  }
  return nullptr;
}

const char* ViewDefault(std::string_view name) {
  const ViewAttribute* a = FindViewAttribute(name);
  return a ? a->fallback : "";
}

Status CheckViewValue(const ViewAttribute& row, const std::string& text) {
  const std::string name = row.name ? row.name : row.flag;
  switch (row.syntax) {
    case S::kNumber: {
      const auto v = ParseDouble("", text);
      if (!v.ok()) return InvalidArgument(name + ": " + Quote(text, row.quote) + " is not a number");
      if (row.in_range && !row.in_range(v.value())) return InvalidArgument(row.range_error);
      return Status::Ok();
    }
    case S::kWord:
      if (!row.is_word(text)) return InvalidArgument(name + ": " + Quote(text, row.quote) + " is not " + row.words);
      return Status::Ok();
    case S::kPreset: {
      const std::vector<std::string> presets = TransferFunctionPresets();
      std::string lower = text;
      for (char& c : lower) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
      if (std::find(presets.begin(), presets.end(), lower) != presets.end()) return Status::Ok();
      std::string names;
      for (size_t i = 0; i < presets.size(); ++i) names += (i == 0 ? "" : i + 1 == presets.size() ? " or " : ", ") + presets[i];
      const std::string hint = Closest(lower, presets);
      return InvalidArgument(name + ": " + Quote(text, row.quote) + " is not " + names +
                             (hint.empty() ? "" : "; did you mean " + hint + "?"));
    }
    case S::kCutaways:
      if (text.front() == ';' || text.back() == ';' || text.find(";;") != std::string::npos) {
        return InvalidArgument(name + ": " + Quote(text, 64) + " has an empty entry");
      }
      for (const auto& c : SplitList(text, ';')) {
        // Syntax only: percentages resolve against the volume when rendering.
        auto cut = ParseCutaway(c, {100, 100, 100});
        if (!cut.ok()) return InvalidArgument("cutaway: " + cut.status().message());
      }
      return Status::Ok();
    case S::kOpacity:
      return ParseTfPoints(text).status();
    case S::kPan:
      if (!ParsePan(name, text).ok()) {
        return InvalidArgument(name + ": " + Quote(text, row.quote) + " is not X,Y (millimetres right and up, e.g. 10,-5)");
      }
      return Status::Ok();
    case S::kText:
      return Status::Ok();
  }
  return Status::Ok();
}

Status ApplyViewValue(const ViewAttribute& row, const std::string& text, const ViewContext& ctx, RenderSettings* s) {
  if (text.empty() || !row.apply) return Status::Ok();
  return row.apply(text, ctx, s);
}

Status ApplyViewFlag(const ViewAttribute& row, const std::string& text, const ViewContext& ctx, RenderSettings* s) {
  const std::string flag = std::string("--") + (row.flag ? row.flag : row.name);
  if (!row.flag || !row.apply || row.syntax == S::kPan) return InvalidArgument(flag + " is not a render flag");
  switch (row.syntax) {
    case S::kNumber: {
      auto v = ParseDouble(flag, text);
      if (!v.ok()) return v.status();
      break;
    }
    case S::kWord:
      if (!row.is_word(text)) return InvalidArgument(flag + " " + Quote(text) + " is not " + row.words);
      break;
    case S::kPreset: {
      Status st = row.apply(text, ctx, s);
      return st.code() == Code::kNotFound ? InvalidArgument(flag + ": " + st.message()) : st;
    }
    case S::kCutaways: {
      // One cutaway per flag: the text is not a list.
      auto cut = ParseCutaway(text, ctx.dims, ctx.axes, ctx.spacing);
      if (!cut.ok()) return cut.status();
      s->cutaways.push_back(cut.value());
      return Status::Ok();
    }
    case S::kOpacity:
    case S::kPan:
    case S::kText:
      break;
  }
  return row.apply(text, ctx, s);
}

Result<std::array<double, 2>> ParsePan(std::string_view what, std::string_view text) {
  auto v = ParseList(what, text, 2);
  if (!v.ok()) return v.status();
  return std::array<double, 2>{v.value()[0], v.value()[1]};
}

Result<std::vector<TfPoint>> ParseTfPoints(const std::string& text) {
  std::vector<TfPoint> out;
  const char* usage = " is not VALUE:ALPHA or VALUE:ALPHA:#RRGGBB with ALPHA in 0..1 (e.g. 1000:0.6:#ff8040)";
  for (const auto& p : SplitList(text, ';')) {
    const auto parts = SplitList(p, ':');
    TfPoint t;
    if (parts.size() < 2 || parts.size() > 3 || p.back() == ':' || !ParseDouble("", parts[0]).ok() ||
        !ParseDouble("", parts[1]).ok()) {
      return InvalidArgument("opacity: " + Quote(p, 32) + usage);
    }
    t.value = ParseDouble("", parts[0]).value();
    t.alpha = ParseDouble("", parts[1]).value();
    if (t.alpha < 0 || t.alpha > 1) return InvalidArgument("opacity: " + Quote(p, 32) + usage);
    if (parts.size() == 3) {
      const std::string& c = parts[2];
      if (c.size() != 7 || c[0] != '#' || !std::all_of(c.begin() + 1, c.end(), [](char ch) { return std::isxdigit(static_cast<unsigned char>(ch)); })) {
        return InvalidArgument("opacity: colour " + Quote(c, 16) + " of " + Quote(p, 32) + " is not #RRGGBB (hex, e.g. #ff8040)");
      }
      t.has_color = true;
      for (int i = 0; i < 3; ++i) t.rgb[i] = static_cast<uint8_t>(std::stoi(c.substr(1 + 2 * i, 2), nullptr, 16));
    }
    if (!out.empty() && t.value <= out.back().value) return InvalidArgument("opacity: values must increase (" + Quote(p, 32) + ")");
    out.push_back(t);
  }
  if (out.empty()) return InvalidArgument("opacity: at least one VALUE:ALPHA point");
  if (out.size() > 256) return InvalidArgument("opacity: at most 256 points");
  return out;
}

std::string FormatTfPoints(const std::vector<TfPoint>& points) {
  std::string text;
  for (const auto& p : points) {
    char buf[80];
    std::snprintf(buf, sizeof buf, "%s%.6g:%.4g", text.empty() ? "" : ";", p.value, p.alpha);
    text += buf;
    if (p.has_color) {
      std::snprintf(buf, sizeof buf, ":#%02x%02x%02x", p.rgb[0], p.rgb[1], p.rgb[2]);
      text += buf;
    }
  }
  return text;
}

}  // namespace shastra
