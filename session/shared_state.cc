#include "session/shared_state.h"

#include <openssl/evp.h>

#include <boost/archive/text_iarchive.hpp>
#include <boost/archive/text_oarchive.hpp>
#include <boost/serialization/map.hpp>
#include <boost/serialization/string.hpp>

#include <algorithm>
#include <cctype>
#include <set>
#include <sstream>

#include "base/flags.h"
#include "volume/view_spec.h"

namespace shastra::session {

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

std::string Hex(const std::array<uint8_t, 32>& digest) {
  return HexBytes(digest.data(), digest.size());
}

// ---- SharedState ----------------------------------------------------------------------------------------

Status SharedState::Apply(const Action& a) {
  SHASTRA_RETURN_IF_ERROR(CheckAction(a));
  if (a.attr == "*" && a.value.empty()) {
    objects.erase(a.object);
    path_setters.erase(a.object);
  } else if (a.value.empty()) {
    auto o = objects.find(a.object);
    if (o != objects.end()) o->second.erase(a.attr);
    if (a.attr == "path") path_setters.erase(a.object);
  } else {
    objects[a.object][a.attr] = a.value;
    if (a.attr == "path" && a.object.rfind("volume/", 0) == 0) path_setters[a.object] = a.user;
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
    ar << objects << seq << path_setters;
  }
  return out.str();
}

Result<SharedState> SharedState::Load(const std::string& archive) {
  SharedState s;
  try {
    std::istringstream in(archive);
    boost::archive::text_iarchive ar(in);
    ar >> s.objects >> s.seq;
    in >> std::ws;
    if (!in.eof()) ar >> s.path_setters;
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
    if (a.attr == "time") {
      // The time step everyone sees of a 4D volume: a whole number (the steps are checked where
      // the volume is read, which knows how many there are).
      const bool digits = !a.value.empty() && a.value.size() <= 8 &&
                          std::all_of(a.value.begin(), a.value.end(), [](char c) { return c >= '0' && c <= '9'; });
      if (!a.value.empty() && (!digits || std::stol(a.value) >= (1L << 24))) {
        return InvalidArgument("time: " + Quote(a.value, 32) + " is not a time step (a whole number, 0 the first)");
      }
    } else if (a.attr == "remove-table") {
      if (!a.value.empty() && a.value != "on" && a.value != "off") {
        return InvalidArgument("remove-table: " + Quote(a.value, 16) + " is not on or off");
      }
    } else if (a.attr == "orient") {
      if (!a.value.empty()) {
        auto axes = ParseOrientation(a.value);
        if (!axes.ok()) return InvalidArgument("orient: " + Quote(a.value, 16) + " is not an orientation (e.g. LPS, RAS, LPI)");
      }
    } else if (a.attr != "path") {
      return InvalidArgument("a volume has a path, a time step, an orientation and remove-table, not " + Quote(a.attr, 32));
    }
  } else {
    const ViewAttribute* k = FindViewAttribute(a.attr);
    if (!k) {
      std::set<std::string> sorted;
      for (const ViewAttribute& v : ViewAttributes()) {
        if (v.name) sorted.insert(v.name);
      }
      std::string names;
      for (const auto& n : sorted) names += (names.empty() ? "" : ", ") + n;
      return InvalidArgument("a view has no attribute " + Quote(a.attr, 32) + "; it has " + names);
    }
    if (!a.value.empty()) {
      SHASTRA_RETURN_IF_ERROR(CheckViewValue(*k, a.value));
      if (a.attr == "volume" && !ValidName(a.value)) return InvalidArgument("volume: " + Quote(a.value, 64) + " is not a name");
    }
  }
  return Status::Ok();
}

}  // namespace shastra::session
