#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include "base/flags.h"
#include "volume/io_internal.h"
#include "volume/render.h"

namespace shastra {

namespace {

// Presets. Units: kHu (Hounsfield, shifted per TfContext) or kPercent (of the data range).
enum class Units { kData, kHu, kPercent };
struct Preset {
  const char* name;
  Units units;
  std::vector<TransferFunction::OpacityPoint> opacity;
  std::vector<TransferFunction::ColorPoint> color;
};

const std::vector<Preset>& Presets() {
  static const std::vector<Preset> kPresets = {
      // Bone opaque and ivory; everything below ~150 HU transparent.
      {"ct-bone", Units::kHu,
       {{-1024, 0}, {150, 0}, {300, 0.25}, {500, 0.75}, {1000, 0.95}, {3000, 1.0}},
       {{-1024, 0.6, 0.35, 0.25}, {150, 0.75, 0.45, 0.3}, {300, 0.9, 0.8, 0.65}, {700, 1.0, 0.96, 0.88},
        {3000, 1.0, 1.0, 1.0}}},
      // The skin as an opaque surface: opacity rises across the air/skin boundary, so that rays
      // stop at the skin and the bone under it is hidden.
      {"ct-skin", Units::kHu,
       {{-1024, 0}, {-500, 0}, {-300, 0.5}, {-150, 0.92}, {3000, 1.0}},
       {{-1024, 0.93, 0.74, 0.62}, {-300, 0.95, 0.78, 0.66}, {200, 0.96, 0.82, 0.72}, {3000, 0.98, 0.9, 0.84}}},
      // Skin as a thin translucent shell (the air/skin boundary), soft tissue nearly clear,
      // bone opaque: the paper's Figure 4.
      {"ct-skin-bone", Units::kHu,
       {{-1024, 0}, {-700, 0}, {-450, 0.12}, {-250, 0.06}, {-100, 0.004}, {200, 0.004}, {300, 0.3},
        {550, 0.9}, {3000, 1.0}},
       {{-1024, 0.85, 0.55, 0.45}, {-400, 0.95, 0.7, 0.55}, {100, 0.85, 0.45, 0.35}, {300, 0.95, 0.9, 0.8},
        {3000, 1.0, 1.0, 1.0}}},
      // Soft tissue (muscle, fat) visible, bone opaque.
      {"ct-soft", Units::kHu,
       {{-1024, 0}, {-200, 0}, {-50, 0.03}, {60, 0.08}, {200, 0.1}, {400, 0.8}, {3000, 1.0}},
       {{-1024, 0.7, 0.4, 0.3}, {-100, 0.9, 0.6, 0.4}, {60, 0.8, 0.3, 0.25}, {300, 0.95, 0.9, 0.8},
        {3000, 1.0, 1.0, 1.0}}},
      // MRI T1 of a head: values are arbitrary, so the preset is in percent of the range.
      {"mri-head", Units::kPercent,
       {{0, 0}, {8, 0}, {20, 0.03}, {40, 0.12}, {70, 0.5}, {100, 0.8}},
       {{0, 0.3, 0.2, 0.2}, {20, 0.8, 0.55, 0.45}, {50, 0.95, 0.85, 0.75}, {100, 1.0, 1.0, 1.0}}},
      // A plain ramp: brighter and more opaque with value.
      {"grey", Units::kPercent, {{0, 0}, {5, 0}, {100, 0.6}}, {{0, 0, 0, 0}, {100, 1, 1, 1}}},
  };
  return kPresets;
}

double ToData(Units u, double v, const TfContext& ctx) {
  switch (u) {
    case Units::kData: return v;
    case Units::kHu: return v + HuOffset(ctx);
    case Units::kPercent: return ctx.data_min + (ctx.data_max - ctx.data_min) * v / 100.0;
  }
  return v;
}

template <typename P>
void SortPoints(std::vector<P>* pts) {
  std::stable_sort(pts->begin(), pts->end(), [](const P& a, const P& b) { return a.value < b.value; });
}

}  // namespace

double HuOffset(const TfContext& ctx) {
  if (ctx.has_hu_offset) return ctx.hu_offset;
  return ctx.data_min < -200 ? 0.0 : 1024.0;
}

double TransferFunction::Alpha(double v) const {
  if (opacity.empty()) return 0;
  if (v <= opacity.front().value) return opacity.front().alpha;
  if (v >= opacity.back().value) return opacity.back().alpha;
  auto it = std::upper_bound(opacity.begin(), opacity.end(), v,
                             [](double x, const OpacityPoint& p) { return x < p.value; });
  const auto& b = *it;
  const auto& a = *(it - 1);
  const double f = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1.0;
  return a.alpha + f * (b.alpha - a.alpha);
}

std::array<double, 3> TransferFunction::Color(double v) const {
  if (color.empty()) return {1, 1, 1};
  auto rgb = [](const ColorPoint& p) { return std::array<double, 3>{p.r, p.g, p.b}; };
  if (v <= color.front().value) return rgb(color.front());
  if (v >= color.back().value) return rgb(color.back());
  auto it = std::upper_bound(color.begin(), color.end(), v,
                             [](double x, const ColorPoint& p) { return x < p.value; });
  const auto& b = *it;
  const auto& a = *(it - 1);
  const double f = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1.0;
  return {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b)};
}

// As Alpha and Color, with the upper_bound found by walking on from the last value's.
double TransferFunction::Sweep::Alpha(double v) {
  const auto& pts = tf_.opacity;
  if (pts.empty()) return 0;
  if (v <= pts.front().value) return pts.front().alpha;
  if (v >= pts.back().value) return pts.back().alpha;
  while (o_ + 1 < pts.size() && !(v < pts[o_].value)) ++o_;
  const auto& b = pts[o_];
  const auto& a = pts[o_ - 1];
  const double f = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1.0;
  return a.alpha + f * (b.alpha - a.alpha);
}

std::array<double, 3> TransferFunction::Sweep::Color(double v) {
  const auto& pts = tf_.color;
  if (pts.empty()) return {1, 1, 1};
  if (v <= pts.front().value) return {pts.front().r, pts.front().g, pts.front().b};
  if (v >= pts.back().value) return {pts.back().r, pts.back().g, pts.back().b};
  while (c_ + 1 < pts.size() && !(v < pts[c_].value)) ++c_;
  const auto& b = pts[c_];
  const auto& a = pts[c_ - 1];
  const double f = b.value > a.value ? (v - a.value) / (b.value - a.value) : 1.0;
  return {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b)};
}

std::vector<std::string> TransferFunctionPresets() {
  std::vector<std::string> out;
  for (const auto& p : Presets()) out.push_back(p.name);
  return out;
}

Result<TransferFunction> ParseTransferFunction(const std::string& text, const std::string& what,
                                               const TfContext& ctx) {
  TransferFunction tf;
  tf.name = what;
  Units units = Units::kData;
  std::istringstream in(text);
  std::string line;
  int line_no = 0;
  struct RawO { double v, a; };
  struct RawC { double v, r, g, b; };
  std::vector<RawO> ops;
  std::vector<RawC> cols;
  while (std::getline(in, line)) {
    ++line_no;
    if (auto hash = line.find('#'); hash != std::string::npos) line.resize(hash);
    std::istringstream ls(line);
    std::string word;
    if (!(ls >> word)) continue;
    const std::string where = what + ":" + std::to_string(line_no) + ": ";
    if (word == "units") {
      std::string u;
      ls >> u;
      if (u == "data") units = Units::kData;
      else if (u == "percent") units = Units::kPercent;
      else if (u == "hu") units = Units::kHu;
      else return InvalidArgument(where + "units " + Quote(u) + " is not data, percent or hu");
    } else if (word == "opacity") {
      RawO o;
      std::string extra;
      if (!(ls >> o.v >> o.a) || (ls >> extra)) {
        return InvalidArgument(where + "expected 'opacity VALUE ALPHA'");
      }
      if (!(o.a >= 0 && o.a <= 1)) return InvalidArgument(where + "opacity " + std::to_string(o.a) + " is outside 0..1");
      ops.push_back(o);
    } else if (word == "color" || word == "colour") {
      RawC c;
      std::string extra;
      if (!(ls >> c.v >> c.r >> c.g >> c.b) || (ls >> extra)) {
        return InvalidArgument(where + "expected 'color VALUE R G B'");
      }
      for (double ch : {c.r, c.g, c.b}) {
        if (!(ch >= 0 && ch <= 1)) return InvalidArgument(where + "colour components must be in 0..1");
      }
      cols.push_back(c);
    } else {
      return InvalidArgument(where + "unknown keyword " + Quote(word) + "; expected units, opacity or color");
    }
  }
  if (ops.empty()) return InvalidArgument(what + ": no 'opacity VALUE ALPHA' line; a transfer function needs at least one");
  if (cols.empty()) cols.push_back({0, 1, 1, 1});
  for (const auto& o : ops) tf.opacity.push_back({ToData(units, o.v, ctx), o.a});
  for (const auto& c : cols) tf.color.push_back({ToData(units, c.v, ctx), c.r, c.g, c.b});
  SortPoints(&tf.opacity);
  SortPoints(&tf.color);
  return tf;
}

Result<TransferFunction> ResolveTransferFunction(const std::string& name, const TfContext& ctx) {
  const std::string lower = io::Lower(name);  // preset names in any case: CT-Bone is ct-bone
  for (const auto& p : Presets()) {
    if (lower != p.name) continue;
    TransferFunction tf;
    tf.name = p.name;
    for (const auto& o : p.opacity) tf.opacity.push_back({ToData(p.units, o.value, ctx), o.alpha});
    for (const auto& c : p.color) tf.color.push_back({ToData(p.units, c.value, ctx), c.r, c.g, c.b});
    return tf;
  }
  std::ifstream in(name);
  if (!in) {
    std::string list;
    std::vector<std::string> names;
    for (const auto& p : Presets()) list += (list.empty() ? "" : ", ") + std::string(p.name), names.push_back(p.name);
    const std::string hint = Closest(lower, names);
    return NotFound("transfer function " + Quote(name) + " is neither a preset (" + list + ") nor a readable file" +
                    (hint.empty() ? "" : "; did you mean " + hint + "?"));
  }
  std::stringstream ss;
  ss << in.rdbuf();
  return ParseTransferFunction(ss.str(), name, ctx);
}

}  // namespace shastra
