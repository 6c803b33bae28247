#include "session/shared_state.h"

#include <openssl/evp.h>

#include <boost/archive/text_iarchive.hpp>
#include <boost/archive/text_oarchive.hpp>
#include <boost/serialization/map.hpp>
#include <boost/serialization/string.hpp>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <sstream>

#include "base/flags.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra::session {

namespace {

// Attributes a view may have, with what their values must be.
enum class Kind { kNumber, kPreset, kMode, kCutaways, kSampler, kShading, kAxis, kOpacity, kText, kPan };
const std::map<std::string, Kind>& ViewAttributes() {
  static const std::map<std::string, Kind> k = {
      {"azimuth", Kind::kNumber}, {"elevation", Kind::kNumber}, {"roll", Kind::kNumber},   {"zoom", Kind::kNumber},
      {"fov", Kind::kNumber},     {"step", Kind::kNumber},      {"tf", Kind::kPreset},      {"mode", Kind::kMode},
      {"cutaways", Kind::kCutaways}, {"sampler", Kind::kSampler}, {"shading", Kind::kShading}, {"iso", Kind::kNumber},
      {"axis", Kind::kAxis},      {"index", Kind::kNumber},    {"opacity", Kind::kOpacity},
      {"volume", Kind::kText},    {"window", Kind::kNumber},   {"level", Kind::kNumber},
      {"pan", Kind::kPan},
  };
  return k;
}




}  // namespace

bool ValidName(const std::string& s) {
  if (s.empty() || s.size() > 64) return false;
  for (char c : s) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_' || c == '.')) return false;
  }
  return true;
}

bool IsNumber(const std::string& s, double* out) {
  const auto v = ParseDouble("", s);  // the flags' number syntax (base/flags.h)
  if (!v.ok()) return false;
  if (out) *out = v.value();
  return true;
}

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

std::string Hex(const std::array<uint8_t, 32>& digest) {
  char hex[65];
  for (size_t i = 0; i < digest.size(); ++i) std::snprintf(hex + 2 * i, 3, "%02x", digest[i]);
  return std::string(hex, 64);
}

// "X,Y" — a pan in millimetres (the view's `pan` attribute).
bool ParsePan(const std::string& text, double* x, double* y) {
  const auto xy = SplitList(text, ',');
  return xy.size() == 2 && text.back() != ',' && IsNumber(xy[0], x) && IsNumber(xy[1], y);
}

bool IsViewAttribute(const std::string& attr) { return ViewAttributes().count(attr) != 0; }

Result<std::vector<TfPoint>> ParseTfPoints(const std::string& text) {
  std::vector<TfPoint> out;
  const char* usage = " is not VALUE:ALPHA or VALUE:ALPHA:#RRGGBB with ALPHA in 0..1 (e.g. 1000:0.6:#ff8040)";
  for (const auto& p : SplitList(text, ';')) {
    const auto parts = SplitList(p, ':');
    TfPoint t;
    if (parts.size() < 2 || parts.size() > 3 || p.back() == ':' || !IsNumber(parts[0], &t.value) ||
        !IsNumber(parts[1], &t.alpha) || t.alpha < 0 || t.alpha > 1) {
      return InvalidArgument("opacity: " + Quote(p, 32) + usage);
    }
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

// ---- SharedState ----------------------------------------------------------------------------------------

Status SharedState::Apply(const Action& a) {
  SHASTRA_RETURN_IF_ERROR(CheckAction(a));
  if (a.attr == "*" && a.value.empty()) {
    objects.erase(a.object);
  } else if (a.value.empty()) {
    auto o = objects.find(a.object);
    if (o != objects.end()) o->second.erase(a.attr);
  } else {
    objects[a.object][a.attr] = a.value;
  }
  if (a.seq != 0) seq = a.seq;
  return Status::Ok();
}

std::string SharedState::Digest() const {
  // Canonical: objects and attributes in map order, each string length-prefixed.
  std::string canon;
  auto put = [&](const std::string& s) {
    canon += std::to_string(s.size());
    canon += ':';
    canon += s;
  };
  for (const auto& [name, attrs] : objects) {
    put(name);
    for (const auto& [k, v] : attrs) put(k), put(v);
    canon += ';';
  }
  std::array<uint8_t, 32> md{};
  unsigned int len = 0;
  EVP_Digest(canon.data(), canon.size(), md.data(), &len, EVP_sha256(), nullptr);
  return Hex(md);
}

std::string SharedState::Save() const {
  std::ostringstream out;
  {
    boost::archive::text_oarchive ar(out);
    ar << objects << seq;
  }
  return out.str();
}

Result<SharedState> SharedState::Load(const std::string& archive) {
  SharedState s;
  try {
    std::istringstream in(archive);
    boost::archive::text_iarchive ar(in);
    ar >> s.objects >> s.seq;
  } catch (const std::exception& e) {
    return Corrupt(std::string("session state: ") + e.what());
  }
  return s;
}

std::string SharedState::Get(const std::string& object, const std::string& attr, const std::string& fallback) const {
  auto o = objects.find(object);
  if (o == objects.end()) return fallback;
  auto a = o->second.find(attr);
  return a == o->second.end() ? fallback : a->second;
}

Status CheckAction(const Action& a) {
  const auto slash = a.object.find('/');
  const std::string kind = slash == std::string::npos ? "" : a.object.substr(0, slash);
  const std::string name = slash == std::string::npos ? "" : a.object.substr(slash + 1);
  if ((kind != "volume" && kind != "view") || !ValidName(name)) {
    return InvalidArgument("object " + Quote(a.object, 80) + " is not volume/NAME or view/NAME (NAME: letters, digits, - _ .)");
  }
  if (a.attr == "*" && a.value.empty()) {
    return Status::Ok();
  } else if (kind == "volume") {
    if (a.attr != "path") return InvalidArgument("a volume has only a path, not " + Quote(a.attr, 32));
  } else {
    auto k = ViewAttributes().find(a.attr);
    if (k == ViewAttributes().end()) {
      std::string names;
      for (const auto& [n, kk] : ViewAttributes()) names += (names.empty() ? "" : ", ") + n;
      return InvalidArgument("a view has no attribute " + Quote(a.attr, 32) + "; it has " + names);
    }
    if (!a.value.empty()) {
      switch (k->second) {
        case Kind::kNumber: {
          double v = 0;
          if (!IsNumber(a.value, &v)) return InvalidArgument(a.attr + ": " + Quote(a.value, 32) + " is not a number");
          // The renderer's own limits, checked here so that a bad value never enters the state.
          if (a.attr == "zoom" && !(v > 0 && v <= 1000)) return InvalidArgument("zoom: must be in (0, 1000]");
          if (a.attr == "fov" && !(v > 0 && v < 170)) return InvalidArgument("fov: must be in (0, 170) degrees");
          if (a.attr == "step" && !(v >= 0.01 && v <= 16)) return InvalidArgument("step: must be 0.01..16 voxels");
          break;
        }
        case Kind::kPreset: {
          const std::vector<std::string> presets = TransferFunctionPresets();
          if (std::find(presets.begin(), presets.end(), a.value) == presets.end()) {
            std::string names;
            for (size_t i = 0; i < presets.size(); ++i) names += (i == 0 ? "" : i + 1 == presets.size() ? " or " : ", ") + presets[i];
            return InvalidArgument("tf: " + Quote(a.value, 32) + " is not " + names);
          }
          break;
        }
        case Kind::kMode:
          if (a.value != "volume" && a.value != "iso" && a.value != "slice") {
            return InvalidArgument("mode: " + Quote(a.value, 32) + " is not volume, iso or slice");
          }
          break;
        case Kind::kCutaways:
          if (a.value.front() == ';' || a.value.back() == ';' || a.value.find(";;") != std::string::npos) {
            return InvalidArgument("cutaways: " + Quote(a.value, 64) + " has an empty entry");
          }
          for (const auto& c : SplitList(a.value, ';')) {
            // Syntax only: percentages resolve against the volume when rendering.
            auto cut = ParseCutaway(c, {100, 100, 100});
            if (!cut.ok()) return InvalidArgument("cutaway: " + cut.status().message());
          }
          break;
        case Kind::kSampler: {
          Sampler s;
          if (!ParseSampler(a.value, &s)) return InvalidArgument("sampler: " + Quote(a.value, 32) + " is not nearest or trilinear");
          break;
        }
        case Kind::kShading: {
          Shading s;
          if (!ParseShading(a.value, &s)) return InvalidArgument("shading: " + Quote(a.value, 32) + " is not none, zbuffer or gradient");
          break;
        }
        case Kind::kOpacity: {
          auto points = ParseTfPoints(a.value);
          if (!points.ok()) return points.status();
          break;
        }
        case Kind::kAxis:
          if (a.value != "x" && a.value != "y" && a.value != "z") return InvalidArgument("axis: " + Quote(a.value, 8) + " is not x, y or z");
          break;
        case Kind::kPan: {
          double x = 0, y = 0;
          if (!ParsePan(a.value, &x, &y)) return InvalidArgument("pan: " + Quote(a.value, 32) + " is not X,Y (millimetres right and up, e.g. 10,-5)");
          break;
        }
        case Kind::kText:
          if (a.attr == "volume" && !ValidName(a.value)) return InvalidArgument("volume: " + Quote(a.value, 64) + " is not a name");
          break;
      }
    }
  }
  return Status::Ok();
}

}  // namespace shastra::session
