// VTK legacy files (.vtk) with a STRUCTURED_POINTS data set: the image files ParaView and VTK
// write ("Save Data" as legacy VTK, vtkStructuredPointsWriter), ASCII or BINARY (big-endian, as
// the format says). Keys per VTK's "File Formats" document: a version line, a title line, the
// encoding, DATASET STRUCTURED_POINTS with DIMENSIONS, SPACING (or the old ASPECT_RATIO) and
// ORIGIN, then POINT_DATA n and its attributes; the volume is the first one-component SCALARS
// array of the point data (a note names the others). Every count is checked against what the
// header promises and the file holds before anything is allocated.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <map>
#include <string>
#include <vector>

#include "volume/io_internal.h"
#include "volume/volume.h"

namespace shastra {

namespace {

// The element type of a legacy data type name (lower case), as VTK's reader takes them.
bool VtkElem(const std::string& t, io::Elem* e) {
  static const std::map<std::string, io::Elem> kTypes = {
      {"unsigned_char", io::Elem::kU8},   {"char", io::Elem::kI8},          {"signed_char", io::Elem::kI8},
      {"unsigned_short", io::Elem::kU16}, {"short", io::Elem::kI16},        {"unsigned_int", io::Elem::kU32},
      {"int", io::Elem::kI32},            {"unsigned_long", io::Elem::kU64}, {"long", io::Elem::kI64},
      {"vtktypeint64", io::Elem::kI64},   {"vtktypeuint64", io::Elem::kU64}, {"float", io::Elem::kF32},
      {"double", io::Elem::kF64},
  };
  auto it = kTypes.find(t);
  if (it == kTypes.end()) return false;
  *e = it->second;
  return true;
}

// A cursor over the file's bytes: whitespace-separated words, and lines (the title).
class Words {
 public:
  explicit Words(const std::vector<uint8_t>& b) : b_(b) {}
  struct Mark {
    size_t at;
    int line;
  };
  Mark Here() const { return {at_, line_}; }
  void Back(const Mark& m) { at_ = m.at, line_ = m.line; }
  // The rest of the current line (without its '\n'), moving past it.
  std::string Line() {
    const size_t start = at_;
    while (at_ < b_.size() && b_[at_] != '\n') ++at_;
    std::string line(reinterpret_cast<const char*>(b_.data()) + start, at_ - start);
    if (at_ < b_.size()) ++at_;
    ++line_;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    return line;
  }
  // The next word ("" at the end of the file).
  std::string Word() {
    while (at_ < b_.size() && std::isspace(b_[at_])) line_ += b_[at_++] == '\n';
    const size_t start = at_;
    while (at_ < b_.size() && !std::isspace(b_[at_])) ++at_;
    return std::string(reinterpret_cast<const char*>(b_.data()) + start, at_ - start);
  }
  // After a keyword's numbers: past the rest of its line and the single newline that ends it
  // (binary data begin right after it).
  void EndLine() {
    while (at_ < b_.size() && b_[at_] != '\n') ++at_;
    if (at_ < b_.size()) ++at_, ++line_;
  }
  size_t at() const { return at_; }
  void Skip(size_t n) { at_ = std::min(b_.size(), at_ + n); }
  int line() const { return line_; }

 private:
  const std::vector<uint8_t>& b_;
  size_t at_ = 0;
  int line_ = 1;
};

bool ParseInt(const std::string& s, int64_t* v) {
  if (s.empty()) return false;
  char* end = nullptr;
  errno = 0;
  const long long x = std::strtoll(s.c_str(), &end, 10);
  if (*end || errno) return false;
  *v = x;
  return true;
}

bool ParseNumber(const std::string& s, double* v) {
  if (s.empty()) return false;
  char* end = nullptr;
  *v = std::strtod(s.c_str(), &end);
  return !*end;
}


}  // namespace

Result<Volume> ReadVtk(const std::string& path) {
  auto file = io::ReadFile(path);
  if (!file.ok()) return file.status();
  const std::vector<uint8_t>& bytes = file.value();
  Words w(bytes);
  const auto at_line = [&](const std::string& what) { return path + ": line " + std::to_string(w.line()) + ": " + what; };
  const std::string version = w.Line();
  if (version.rfind("# vtk DataFile Version", 0) != 0) {
    return Corrupt(path + ": not a VTK legacy file (its first line is not \"# vtk DataFile Version ...\")");
  }
  w.Line();  // the title
  const std::string encoding = io::Lower(w.Word());
  if (encoding != "ascii" && encoding != "binary") {
    return Corrupt(at_line("the encoding is \"" + encoding + "\", not ASCII or BINARY"));
  }
  const bool binary = encoding == "binary";
  if (io::Lower(w.Word()) != "dataset") return Corrupt(at_line("expected DATASET after the encoding"));
  const std::string kind = io::Lower(w.Word());
  if (kind != "structured_points") {
    return Unsupported(path + ": its data set is " + kind +
                       "; only STRUCTURED_POINTS (image data) is read as a volume (in ParaView, resample it to an "
                       "image first, e.g. with Resample To Image)");
  }
  Dims dims{0, 0, 0};
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  bool have_dims = false;
  int64_t points = -1;
  // The geometry keys, in any order, up to POINT_DATA (or CELL_DATA).
  while (true) {
    const std::string key = io::Lower(w.Word());
    if (key.empty()) return Corrupt(path + ": the file ends before its POINT_DATA");
    if (key == "dimensions" || key == "spacing" || key == "aspect_ratio" || key == "origin") {
      double v[3];
      for (double& x : v) {
        if (!ParseNumber(w.Word(), &x) || !std::isfinite(x)) return Corrupt(at_line(key + " needs three numbers"));
      }
      if (key == "dimensions") {
        for (int a = 0; a < 3; ++a) {
          if (v[a] < 1 || v[a] != std::floor(v[a]) || v[a] > 1e9) {
            return Corrupt(at_line("DIMENSIONS must be three whole numbers of at least 1"));
          }
          dims[a] = static_cast<int64_t>(v[a]);
        }
        have_dims = true;
      } else if (key == "origin") {
        origin = {v[0], v[1], v[2]};
      } else {
        spacing = {std::fabs(v[0]), std::fabs(v[1]), std::fabs(v[2])};
      }
      continue;
    }
    if (key == "point_data") {
      if (!ParseInt(w.Word(), &points) || points < 0) return Corrupt(at_line("POINT_DATA needs a count"));
      break;
    }
    if (key == "cell_data") {
      return Unsupported(path + ": its values are cell data (one per voxel cell), not point data; ParaView's Cell "
                                "Data to Point Data makes them point data");
    }
    return Corrupt(at_line("unexpected \"" + key + "\" in the STRUCTURED_POINTS header"));
  }
  if (!have_dims) return Corrupt(path + ": STRUCTURED_POINTS without DIMENSIONS");
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(ScalarType::kU8, dims, path + ": DIMENSIONS"));
  const uint64_t n = static_cast<uint64_t>(dims[0]) * static_cast<uint64_t>(dims[1]) * static_cast<uint64_t>(dims[2]);
  if (static_cast<uint64_t>(points) != n) {
    return Corrupt(path + ": POINT_DATA " + std::to_string(points) + " does not match DIMENSIONS " +
                   std::to_string(dims[0]) + " " + std::to_string(dims[1]) + " " + std::to_string(dims[2]) + " (" +
                   std::to_string(n) + " points)");
  }
  // The point data's attributes: the first one-component SCALARS is the volume; the others are
  // skipped (so their sizes are checked too) and named in a note.
  Result<Volume> out = Internal("no scalars");
  std::string chosen;
  std::vector<std::string> others;
  while (true) {
    const std::string key = io::Lower(w.Word());
    if (key.empty()) break;
    int64_t comps = 1;
    std::string name, type;
    if (key == "scalars") {
      name = w.Word();
      type = io::Lower(w.Word());
      // An optional component count, then an optional LOOKUP_TABLE line.
      const Words::Mark before = w.Here();
      const std::string next = w.Word();
      int64_t c = 0;
      if (ParseInt(next, &c)) {
        if (c < 1 || c > 4) return Corrupt(at_line("SCALARS " + name + " has " + next + " components (1..4)"));
        comps = c;
      } else {
        w.Back(before);  // (not a count: put the word back)
      }
      w.EndLine();
      const Words::Mark before_lut = w.Here();
      if (io::Lower(w.Word()) == "lookup_table") {
        w.Word();  // its name
        w.EndLine();
      } else {
        w.Back(before_lut);
      }
    } else if (key == "vectors" || key == "normals") {
      name = w.Word();
      type = io::Lower(w.Word());
      comps = 3;
      w.EndLine();
    } else if (key == "field") {
      return Unsupported(path + ": FIELD data are not read; save the image with its array as SCALARS");
    } else {
      return Corrupt(at_line("unexpected \"" + key + "\" in the POINT_DATA"));
    }
    io::Elem elem;
    if (!VtkElem(type, &elem)) return Unsupported(at_line("data type \"" + type + "\" is not supported"));
    const uint64_t values = n * static_cast<uint64_t>(comps);
    const bool take = key == "scalars" && comps == 1 && chosen.empty();
    // What the file holds after the header, before anything is allocated for the volume: its
    // bytes for binary data, at least a digit and a separator a value for ASCII.
    const uint64_t left = bytes.size() - w.at();
    if (binary ? left < values * io::ElemSize(elem) : left + 1 < 2 * values) {
      return Corrupt(path + ": " + name + " needs " + std::to_string(values) + " values" +
                     (binary ? " (" + std::to_string(values * io::ElemSize(elem)) + " bytes)" : std::string()) +
                     ", the file has " + std::to_string(left) + " bytes after its header; the file is truncated");
    }
    if (take) {
      auto vol = MakeVolume(io::ModelType(elem), dims, spacing, path + ": DIMENSIONS");
      if (!vol.ok()) return vol.status();
      out = std::move(vol);
      out->origin = origin;
      chosen = name;
    } else {
      others.push_back(name + " (" + key + ", " + std::to_string(comps) + " component" + (comps > 1 ? "s" : "") + ")");
    }
    if (binary) {
      const uint64_t need = values * io::ElemSize(elem);
      if (take) io::Convert(bytes.data() + w.at(), elem, /*big_endian=*/true, &out.value());
      w.Skip(need);
      w.EndLine();
    } else {
      std::vector<uint8_t> one(io::ElemSize(elem));
      for (uint64_t i = 0; i < values; ++i) {
        const std::string word = w.Word();
        double v;
        if (!ParseNumber(word, &v)) {
          return Corrupt(at_line(word.empty() ? name + " ends after " + std::to_string(i) + " of its " +
                                                    std::to_string(values) + " values; the file is truncated"
                                              : "value " + std::to_string(i) + " of " + name + " is \"" + word +
                                                    "\", not a number"));
        }
        if (take) {
          // The value in the file's type (an integer type keeps its integer), then the model's.
          if (out->type == ScalarType::kF32) out->as<float>()[i] = static_cast<float>(v);
          else if (out->type == ScalarType::kU8) out->data[i] = static_cast<uint8_t>(std::clamp(v, 0.0, 255.0));
          else if (out->type == ScalarType::kU16) out->as<uint16_t>()[i] = static_cast<uint16_t>(std::clamp(v, 0.0, 65535.0));
          else out->as<int16_t>()[i] = static_cast<int16_t>(std::clamp(v, -32768.0, 32767.0));
        }
      }
    }
  }
  if (chosen.empty()) {
    return Unsupported(path + ": its point data have no one-component SCALARS array" +
                       (others.empty() ? std::string() : " (only " + others[0] + ")") + "; nothing to render");
  }
  if (!others.empty()) {
    std::string list;
    for (const auto& o : others) list += (list.empty() ? "" : ", ") + o;
    out->notes.push_back(path + ": the scalars \"" + chosen + "\" are read; the point data also hold " + list);
  }
  return out;
}

}  // namespace shastra
