// NRRD (teem's "nearly raw raster data"), attached (.nrrd) and detached (.nhdr) headers.
// Follows http://teem.sourceforge.net/nrrd/format.html for the fields that describe a 3D scalar
// volume; anything we cannot honour exactly is an error, never a guess.
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <map>
#include <sstream>

#include "volume/io_internal.h"
#include "volume/mapped.h"
#include "volume/volume.h"

namespace shastra {

namespace {

bool NrrdElem(const std::string& raw, io::Elem* e) {
  static const std::map<std::string, io::Elem> kTypes = {
      {"signed char", io::Elem::kI8}, {"int8", io::Elem::kI8}, {"int8_t", io::Elem::kI8},
      {"uchar", io::Elem::kU8}, {"unsigned char", io::Elem::kU8}, {"uint8", io::Elem::kU8},
      {"uint8_t", io::Elem::kU8},
      {"short", io::Elem::kI16}, {"short int", io::Elem::kI16}, {"signed short", io::Elem::kI16},
      {"signed short int", io::Elem::kI16}, {"int16", io::Elem::kI16}, {"int16_t", io::Elem::kI16},
      {"ushort", io::Elem::kU16}, {"unsigned short", io::Elem::kU16},
      {"unsigned short int", io::Elem::kU16}, {"uint16", io::Elem::kU16},
      {"uint16_t", io::Elem::kU16},
      {"int", io::Elem::kI32}, {"signed int", io::Elem::kI32}, {"int32", io::Elem::kI32},
      {"int32_t", io::Elem::kI32},
      {"uint", io::Elem::kU32}, {"unsigned int", io::Elem::kU32}, {"uint32", io::Elem::kU32},
      {"uint32_t", io::Elem::kU32},
      {"longlong", io::Elem::kI64}, {"long long", io::Elem::kI64}, {"long long int", io::Elem::kI64},
      {"signed long long", io::Elem::kI64}, {"signed long long int", io::Elem::kI64},
      {"int64", io::Elem::kI64}, {"int64_t", io::Elem::kI64},
      {"ulonglong", io::Elem::kU64}, {"unsigned long long", io::Elem::kU64},
      {"unsigned long long int", io::Elem::kU64}, {"uint64", io::Elem::kU64},
      {"uint64_t", io::Elem::kU64},
      {"float", io::Elem::kF32}, {"double", io::Elem::kF64},
  };
  auto it = kTypes.find(io::Lower(raw));
  if (it == kTypes.end()) return false;
  *e = it->second;
  return true;
}

std::vector<std::string> Words(const std::string& s) {
  std::istringstream in(s);
  std::vector<std::string> out;
  for (std::string w; in >> w;) out.push_back(w);
  return out;
}

// Parses "(a,b,c)" vectors separated by spaces; "none" gives an empty vector.
bool ParseVectors(const std::string& s, std::vector<std::vector<double>>* out) {
  size_t i = 0;
  while (i < s.size()) {
    while (i < s.size() && std::isspace(static_cast<unsigned char>(s[i]))) ++i;
    if (i >= s.size()) break;
    if (s.compare(i, 4, "none") == 0) {
      out->push_back({});
      i += 4;
      continue;
    }
    if (s[i] != '(') return false;
    size_t close = s.find(')', i);
    if (close == std::string::npos) return false;
    std::vector<double> v;
    std::string inner = s.substr(i + 1, close - i - 1);
    std::stringstream ss(inner);
    for (std::string item; std::getline(ss, item, ',');) {
      char* end = nullptr;
      std::string t = io::Trim(item);
      double d = std::strtod(t.c_str(), &end);
      if (t.empty() || *end) return false;
      v.push_back(d);
    }
    out->push_back(v);
    i = close + 1;
  }
  return true;
}

std::string FormatDouble(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// The header's fields (keys lower case, aliases resolved): the lines up to the first empty line
// (or the end of the file for a detached header); *data_start is where attached data begins.
// *ended (when given): the empty line was seen, so that `bytes` may be only the file's first lines.
Status ReadHeaderFields(const std::string& path, const std::vector<uint8_t>& bytes,
                        std::map<std::string, std::string>* out, size_t* out_data_start,
                        bool* ended = nullptr) {
  std::map<std::string, std::string>& fields = *out;
  size_t pos = 0, data_start = bytes.size();
  int line_no = 0;
  bool first = true;
  while (pos < bytes.size()) {
    size_t nl = pos;
    while (nl < bytes.size() && bytes[nl] != '\n') ++nl;
    std::string line(reinterpret_cast<const char*>(&bytes[pos]), nl - pos);
    ++line_no;
    pos = nl + 1;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (first) {
      first = false;
      continue;
    }
    if (line.empty()) {
      data_start = std::min(pos, bytes.size());
      if (ended) *ended = true;
      break;
    }
    if (line[0] == '#') continue;
    if (line.find(":=") != std::string::npos) continue;  // key/value pairs: not needed here
    auto colon = line.find(": ");
    if (colon == std::string::npos) {
      return Corrupt(path + ":" + std::to_string(line_no) + ": header line " + Quote(line) +
                     " is not 'field: value'");
    }
    std::string key = io::Lower(line.substr(0, colon));
    std::string value = io::Trim(line.substr(colon + 2));
    if (key == "datafile") key = "data file";
    if (key == "byteskip") key = "byte skip";
    if (key == "lineskip") key = "line skip";
    if (key == "data file" && value == "LIST") {
      return Unsupported(path + ": 'data file: LIST' (many data files) is not supported; "
                                "join the slices into one file");
    }
    fields[key] = value;
    if (pos >= bytes.size()) data_start = bytes.size();
  }
  *out_data_start = data_start;
  return Status::Ok();
}

// What the fields say about the data: element type, sizes, geometry, encoding, byte order and
// skips, each checked (in this order, so the first problem is the one named).
struct NrrdLayout {
  io::Elem elem;
  Dims dims{1, 1, 1};
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  std::string encoding;  // raw, gzip or ascii
  bool big = false;
  long long byte_skip = 0, line_skip = 0;
  int64_t steps = 1;  // dimension 4: the fourth axis's size, time steps stored one after another
  Axes axes = kLpsAxes;  // from a patient `space` and `space directions`
  bool oriented = false;
  uint64_t step_bytes() const { return static_cast<uint64_t>(dims[0]) * dims[1] * dims[2] * io::ElemSize(elem); }
};

// NRRD axis kinds (format.html, "kinds") that hold components of one value, not positions.
bool IsComponentKind(const std::string& kind) {
  const std::string k = io::Lower(kind);
  return k != "domain" && k != "space" && k != "time" && k != "list" && k != "none" && k != "???";
}
bool IsSpatialKind(const std::string& kind) {
  const std::string k = io::Lower(kind);
  return k == "domain" || k == "space" || k == "none" || k == "???";
}

Result<NrrdLayout> ReadLayout(const std::string& path, const std::map<std::string, std::string>& fields) {
  auto need = [&](const char* key) -> Result<std::string> {
    auto it = fields.find(key);
    if (it == fields.end()) return Corrupt(path + ": the header has no '" + key + ":' field");
    return it->second;
  };

  auto type_text = need("type");
  if (!type_text.ok()) return type_text.status();
  io::Elem elem;
  if (!NrrdElem(type_text.value(), &elem)) {
    return Unsupported(path + ": type " + Quote(type_text.value()) +
                       " is not supported; use an integer or float scalar type");
  }
  auto dim_text = need("dimension");
  if (!dim_text.ok()) return dim_text.status();
  int dimension = 0;
  if (dim_text.value() == "2" || dim_text.value() == "3" || dim_text.value() == "4") {
    dimension = dim_text.value()[0] - '0';
  }
  if (dimension == 0) {
    return Unsupported(path + ": dimension " + Quote(dim_text.value()) +
                       " is not supported; SHASTRA reads 3D scalar volumes, one 2D slice, or 3D volumes in time "
                       "(dimension 4, the time axis last)");
  }
  const int spatial = std::min(dimension, 3);
  auto sizes_text = need("sizes");
  if (!sizes_text.ok()) return sizes_text.status();
  auto sizes = Words(sizes_text.value());
  if (static_cast<int>(sizes.size()) != dimension) {
    return Corrupt(path + ": 'sizes' has " + std::to_string(sizes.size()) + " numbers but dimension is " +
                   std::to_string(dimension));
  }
  Dims dims{1, 1, 1};
  int64_t steps = 1;
  for (int a = 0; a < dimension; ++a) {
    char* end = nullptr;
    long long v = std::strtoll(sizes[a].c_str(), &end, 10);  // (out of range: LLONG_MAX, too large below)
    if (*end || v < 1) {
      return Corrupt(path + ": sizes: " + Quote(sizes[a]) + " is not a positive whole number");
    }
    (a < 3 ? dims[a] : steps) = v;
  }
  if (dimension == 4) {
    // The fourth axis is time (or a list of volumes); an axis of components (a vector, a colour,
    // a tensor) is not a scalar volume, and a non-spatial axis first interleaves the steps.
    if (auto it = fields.find("kinds"); it != fields.end()) {
      auto kinds = Words(it->second);
      if (kinds.size() != 4) {
        return Corrupt(path + ": 'kinds' has " + std::to_string(kinds.size()) + " words but dimension is 4");
      }
      for (int a = 0; a < 3; ++a) {
        if (!IsSpatialKind(kinds[a])) {
          return Unsupported(path + ": axis " + std::to_string(a) + " is " + Quote(kinds[a]) + " (" + sizes[a] +
                             " values per voxel); SHASTRA reads 3D volumes in time with the time axis last: "
                             "permute the axes first (e.g. 'unu permute -p 1 2 3 0')");
        }
      }
      if (IsComponentKind(kinds[3])) {
        return Unsupported(path + ": axis 3 is " + Quote(kinds[3]) + " (" + sizes[3] +
                           " components per voxel); SHASTRA reads one scalar per voxel: take one component "
                           "first (e.g. 'unu slice -a 3 -p 0')");
      }
    }
  }
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  if (auto it = fields.find("spacings"); it != fields.end()) {
    auto w = Words(it->second);
    if (static_cast<int>(w.size()) != dimension) {
      return Corrupt(path + ": 'spacings' has " + std::to_string(w.size()) + " numbers, expected " +
                     std::to_string(dimension));
    }
    for (int a = 0; a < spatial; ++a) {
      double d = std::strtod(w[a].c_str(), nullptr);
      if (std::isfinite(d) && d != 0) spacing[a] = std::fabs(d);
    }
  } else if (auto it2 = fields.find("space directions"); it2 != fields.end()) {
    std::vector<std::vector<double>> dirs;
    if (!ParseVectors(it2->second, &dirs) || static_cast<int>(dirs.size()) != dimension) {
      return Corrupt(path + ": 'space directions' " + Quote(it2->second) + " is not " +
                     std::to_string(dimension) + " vectors like (1,0,0)");
    }
    for (int a = 0; a < dimension; ++a) {
      // A 4D file's time axis has no direction ("none"); its three spatial axes each have one.
      if (dimension == 4 && dirs[a].empty() != (a == 3)) {
        return Unsupported(path + ": 'space directions' " + Quote(it2->second) + ": axis " + std::to_string(a) +
                           (a == 3 ? " has a direction, so the file has four spatial axes"
                                   : " has none (it is not spatial); SHASTRA reads 3D volumes in time with the "
                                     "time axis last: permute the axes first (e.g. 'unu permute -p 1 2 3 0')"));
      }
    }
    for (int a = 0; a < spatial; ++a) {
      double n = 0;
      for (double c : dirs[a]) n += c * c;
      if (n > 0) spacing[a] = std::sqrt(n);
    }
  }
  // A patient space (left-posterior-superior, right-anterior-superior, left-anterior-superior or
  // their short names) makes the axes' directions patient directions, turned to LPS here; any
  // other space (scanner-xyz, 3D-right-handed, ...) says nothing about the patient.
  Axes axes = kLpsAxes;
  bool oriented = false;
  if (auto it = fields.find("space"); it != fields.end()) {
    const std::string space = io::Lower(io::Trim(it->second));
    Vec3d sign{0, 0, 0};
    if (space == "left-posterior-superior" || space == "lps") sign = {1, 1, 1};
    if (space == "right-anterior-superior" || space == "ras") sign = {-1, -1, 1};
    if (space == "left-anterior-superior" || space == "las") sign = {1, -1, 1};
    if (sign[0] != 0 && spatial == 3) {
      oriented = true;
      std::vector<std::vector<double>> dirs;
      if (auto d = fields.find("space directions");
          d != fields.end() && ParseVectors(d->second, &dirs) && static_cast<int>(dirs.size()) == dimension) {
        for (int a = 0; a < 3; ++a) {
          double n = 0;
          for (double c : dirs[a]) n += c * c;
          if (dirs[a].size() != 3 || !(n > 0) || !std::isfinite(n)) {
            oriented = false;
            break;
          }
          for (int i = 0; i < 3; ++i) axes[a][i] = sign[i] * dirs[a][i] / std::sqrt(n);
        }
      } else {
        for (int a = 0; a < 3; ++a) axes[a] = {a == 0 ? sign[0] : 0, a == 1 ? sign[1] : 0, a == 2 ? sign[2] : 0};
      }
      if (!oriented) axes = kLpsAxes;
    }
  }
  if (auto it = fields.find("space origin"); it != fields.end()) {
    std::vector<std::vector<double>> o;
    if (ParseVectors(it->second, &o) && o.size() == 1 && o[0].size() == 3) origin = {o[0][0], o[0][1], o[0][2]};
  }
  // The volume is allocated only once its data are known to be there: a few bytes whose header
  // claims 4000^3 voxels must fail as truncated, not allocate 64 GB (or die of bad_alloc).
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(io::ModelType(elem), dims, path + ": sizes"));
  const uint64_t step_bytes = static_cast<uint64_t>(dims[0]) * dims[1] * dims[2] * io::ElemSize(elem);
  if (static_cast<uint64_t>(steps) > (uint64_t{1} << 52) / step_bytes) {
    return TooLarge(path + ": sizes: " + std::to_string(steps) + " time steps of " + std::to_string(step_bytes) +
                    " bytes is more than any file holds");
  }

  std::string encoding = io::Lower(fields.count("encoding") ? fields.at("encoding") : "");
  if (encoding.empty()) return Corrupt(path + ": the header has no 'encoding:' field");
  if (encoding == "gz") encoding = "gzip";
  if (encoding == "text" || encoding == "txt") encoding = "ascii";
  if (encoding != "raw" && encoding != "gzip" && encoding != "ascii") {
    return Unsupported(path + ": encoding " + Quote(encoding) +
                       " is not supported; use raw, gzip or ascii (e.g. 'unu save -e gzip')");
  }
  bool big = false;
  if (io::ElemSize(elem) > 1 && encoding != "ascii") {
    auto it = fields.find("endian");
    if (it == fields.end()) {
      return Corrupt(path + ": the header has no 'endian:' field, needed for " +
                     std::string(io::ElemName(elem)) + " data");
    }
    std::string e = io::Lower(it->second);
    if (e == "big") big = true;
    else if (e != "little") return Corrupt(path + ": endian " + Quote(it->second) + " is not little or big");
  }
  long long byte_skip = 0, line_skip = 0;
  if (fields.count("byte skip")) byte_skip = std::atoll(fields.at("byte skip").c_str());
  if (fields.count("line skip")) line_skip = std::atoll(fields.at("line skip").c_str());
  if (byte_skip < -1 || line_skip < 0) return Corrupt(path + ": negative byte skip or line skip");
  if (byte_skip == -1 && encoding != "raw") {
    return Corrupt(path + ": 'byte skip: -1' is only allowed with raw encoding");
  }

  NrrdLayout out;
  out.elem = elem;
  out.dims = dims;
  out.spacing = spacing;
  out.origin = origin;
  out.encoding = encoding;
  out.big = big;
  out.byte_skip = byte_skip;
  out.line_skip = line_skip;
  out.steps = steps;
  out.axes = axes, out.oriented = oriented;
  return out;
}

// The payload: the attached data after the header (`bytes` from `data_start`: the whole file when
// `read`, otherwise only its header, of a file of `file_size` bytes) or the detached data file
// (read into out->storage when `read`), after the line and byte skips (a byte skip of -1 is
// applied by FitRawPayload). Located without reading, a line skip reads the data a piece at a time.
Status LocatePayload(const std::string& path, const std::map<std::string, std::string>& fields,
                     const std::vector<uint8_t>& bytes, size_t data_start, uint64_t file_size,
                     const NrrdLayout& layout, bool read, io::Payload* out) {
  out->name = path;
  const long long line_skip = layout.line_skip, byte_skip = layout.byte_skip;
  if (auto it = fields.find("data file"); it != fields.end()) {
    if (it->second.find('%') != std::string::npos || Words(it->second).size() > 1) {
      return Unsupported(path + ": data file " + Quote(it->second) +
                         " names several files; join them into one data file");
    }
    out->name = it->second[0] == '/' ? it->second : io::DirName(path) + it->second;
    auto missing = [&](const Status& st) -> Status {
      if (st.code() != Code::kNotFound) return st;
      // Quote the name as the header gives it: Quote cuts long text, and the joined path would
      // lose the file name under a long directory.
      return NotFound(path + ": its data file " + Quote(it->second) + " does not exist; " +
                      "keep the .nhdr next to its data or fix 'data file:'");
    };
    SHASTRA_RETURN_IF_ERROR(io::LoadDataFile(read, missing, out));
  } else {
    if (io::EndsWith(io::Lower(path), ".nhdr")) {
      return Corrupt(path + ": a detached header (.nhdr) needs a 'data file:' field");
    }
    out->offset = data_start;
    out->size = (read ? bytes.size() : file_size) - data_start;
    if (read) out->data = bytes.data() + data_start;
  }
  for (long long l = 0; l < line_skip; ++l) {
    uint64_t line = 0;  // bytes up to and including the next '\n'
    if (read) {
      const void* nl = out->size > 0 ? std::memchr(out->data, '\n', out->size) : nullptr;
      if (nl) line = static_cast<const uint8_t*>(nl) - out->data + 1;
    } else {
      constexpr uint64_t kPiece = uint64_t{64} << 10;
      for (uint64_t at = 0; at < out->size && line == 0; at += kPiece) {
        auto piece = io::ReadFile(out->name, out->offset + at, std::min(kPiece, out->size - at));
        if (!piece.ok()) return piece.status();
        const void* nl = std::memchr(piece->data(), '\n', piece->size());
        if (nl) line = at + (static_cast<const uint8_t*>(nl) - piece->data()) + 1;
      }
    }
    if (line == 0) return Corrupt(out->name + ": fewer lines than 'line skip' says");
    out->Skip(line);
  }
  if (byte_skip > 0) {
    if (static_cast<uint64_t>(byte_skip) > out->size) return Corrupt(out->name + ": shorter than 'byte skip'");
    out->Skip(static_cast<uint64_t>(byte_skip));
  }
  return Status::Ok();
}

// Raw data: exactly `payload` bytes after the skips, or the last `payload` bytes for a byte skip of -1.
Status FitRawPayload(const NrrdLayout& l, uint64_t payload, io::Payload* in) {
  if (l.byte_skip == -1) {
    if (in->size < payload) {
      return Corrupt(in->name + ": data is truncated: " + std::to_string(in->size) + " bytes, expected " +
                     std::to_string(payload));
    }
    in->Skip(in->size - payload);
  }
  if (in->size < payload) {
    return Corrupt(in->name + ": data is truncated: " + std::to_string(in->size) + " bytes, the sizes and type need " +
                   std::to_string(payload));
  }
  if (in->size > payload) {
    return Corrupt(in->name + ": data has " + std::to_string(in->size) + " bytes, more than the " +
                   std::to_string(payload) + " the sizes and type give; check sizes/type (or use 'byte skip: -1')");
  }
  return Status::Ok();
}

// ascii encoding: `count` numbers separated by white space or commas, saturated to the type.
// A 4D file's step: the `skip` values before it are read and dropped.
Result<Volume> DecodeAscii(const uint8_t* data, size_t data_size, const std::string& data_name, uint64_t skip,
                           uint64_t count, const std::function<Result<Volume>()>& make_volume) {
  std::string text(reinterpret_cast<const char*>(data), data_size);
  const char* p = text.c_str();
  std::vector<double> values;
  values.reserve(std::min<uint64_t>(count, data_size / 2 + 1));  // each value takes >= 2 chars
  uint64_t seen = 0;  // values read, the skipped ones included
  while (values.size() < count) {
    while (*p && (std::isspace(static_cast<unsigned char>(*p)) || *p == ',')) ++p;
    if (!*p) break;
    char* end = nullptr;
    double d = std::strtod(p, &end);
    if (end == p) return Corrupt(data_name + ": ascii data has a non-number after " + std::to_string(seen) + " values");
    if (seen++ >= skip) values.push_back(d);
    p = end;
  }
  if (values.size() < count) {
    return Corrupt(data_name + ": ascii data is truncated: " + std::to_string(seen) + " of " +
                   std::to_string(skip + count) + " values");
  }
  auto vol = make_volume();
  if (!vol.ok()) return vol.status();
  Volume& v = vol.value();
  for (uint64_t i = 0; i < count; ++i) {
    switch (v.type) {
      // Out-of-range text values saturate instead of wrapping (a cast would be undefined).
      case ScalarType::kU8: v.data[i] = static_cast<uint8_t>(std::clamp(values[i], 0.0, 255.0)); break;
      case ScalarType::kU16: v.as<uint16_t>()[i] = static_cast<uint16_t>(std::clamp(values[i], 0.0, 65535.0)); break;
      case ScalarType::kI16: v.as<int16_t>()[i] = static_cast<int16_t>(std::clamp(values[i], -32768.0, 32767.0)); break;
      case ScalarType::kF32: v.as<float>()[i] = static_cast<float>(values[i]); break;
    }
  }
  return vol;
}

// The header of the NRRD file `path`, read only as far as its end: its fields, where attached
// data begin, and the file's size.
Status ParseNrrdHead(const std::string& path, std::map<std::string, std::string>* fields, size_t* data_start,
                     uint64_t* file_size) {
  auto parse = [&](const std::vector<uint8_t>& head, bool whole, bool* ended) -> Status {
    if (head.size() < 8 && !whole) return Status::Ok();  // not yet the magic's 8 bytes
    if (head.size() < 8 || std::memcmp(head.data(), "NRRD000", 7) != 0) {
      return Corrupt(path + ": not a NRRD file (it does not start with 'NRRD000')");
    }
    fields->clear();
    *data_start = head.size();
    return ReadHeaderFields(path, head, fields, data_start, ended);
  };
  return io::ParseHead(path, parse, file_size);
}

}  // namespace

Result<Volume> ReadNrrd(const std::string& path, int64_t time) {
  std::map<std::string, std::string> fields;
  size_t data_start = 0;
  uint64_t file_size = 0;
  SHASTRA_RETURN_IF_ERROR(ParseNrrdHead(path, &fields, &data_start, &file_size));
  auto layout = ReadLayout(path, fields);
  if (!layout.ok()) return layout.status();
  const NrrdLayout& l = layout.value();
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, l.steps, time));
  const io::Elem elem = l.elem;
  const bool big = l.big;
  const std::string& encoding = l.encoding;
  const uint64_t count = static_cast<uint64_t>(l.dims[0]) * l.dims[1] * l.dims[2];
  auto make_volume = [&]() -> Result<Volume> {
    auto v = MakeVolume(io::ModelType(elem), l.dims, l.spacing, path + ": sizes");
    if (v.ok()) {
      v->origin = l.origin;
      v->time_steps = l.steps, v->time_index = time;
      v->axes = l.axes, v->oriented = l.oriented;
    }
    return v;
  };
  const uint64_t step = l.step_bytes(), skip = step * static_cast<uint64_t>(time);
  io::Payload in;
  if (encoding == "raw") {
    // Only the step's bytes are read (a 4D file's other steps stay on disk).
    SHASTRA_RETURN_IF_ERROR(LocatePayload(path, fields, {}, data_start, file_size, l, false, &in));
    SHASTRA_RETURN_IF_ERROR(FitRawPayload(l, step * static_cast<uint64_t>(l.steps), &in));
    auto bytes = io::ReadFile(in.name, in.offset + skip, step);
    if (!bytes.ok()) return bytes.status();
    auto vol = make_volume();
    if (!vol.ok()) return vol.status();
    io::Convert(bytes->data(), elem, big, &vol.value());
    return vol;
  }
  // Compressed or text data are read whole (attached: the file; detached: its data file).
  std::vector<uint8_t> bytes;
  if (!fields.count("data file")) {
    auto file = io::ReadFile(path);
    if (!file.ok()) return file.status();
    bytes = std::move(file.value());
  }
  SHASTRA_RETURN_IF_ERROR(LocatePayload(path, fields, bytes, data_start, bytes.size(), l, true, &in));
  if (encoding == "ascii") return DecodeAscii(in.data, in.size, in.name, count * time, count, make_volume);
  auto raw = io::Inflate(in.data, in.size, step, in.name, skip, time + 1 < l.steps);
  if (!raw.ok()) return raw.status();
  auto vol = make_volume();
  if (!vol.ok()) return vol.status();
  io::Convert(raw->data(), elem, big, &vol.value());
  return vol;
}

Status io::LocateNrrd(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout) {
  std::map<std::string, std::string> fields;
  size_t data_start = 0;
  uint64_t file_size = 0;
  SHASTRA_RETURN_IF_ERROR(ParseNrrdHead(path, &fields, &data_start, &file_size));
  auto layout_or = ReadLayout(path, fields);
  if (!layout_or.ok()) return layout_or.status();
  const NrrdLayout& l = layout_or.value();
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, l.steps, time));
  if (l.encoding != "raw") {
    return NotMappable(path, l.encoding == "gzip" ? "its data is gzip-compressed" : "its data is ascii text");
  }
  if (!io::IsModelElem(l.elem)) {
    return NotMappable(path, std::string("its type ") + io::ElemName(l.elem) + " is converted to " +
                                 ScalarTypeName(io::ModelType(l.elem)) + " on read");
  }
  const uint64_t step = l.step_bytes();
  io::Payload in;
  SHASTRA_RETURN_IF_ERROR(LocatePayload(path, fields, {}, data_start, file_size, l, false, &in));
  SHASTRA_RETURN_IF_ERROR(FitRawPayload(l, step * static_cast<uint64_t>(l.steps), &in));
  const uint64_t data_file_size = in.offset + in.size;
  in.Skip(step * static_cast<uint64_t>(time));
  in.size = step;
  SHASTRA_RETURN_IF_ERROR(io::Located(io::ModelType(l.elem), l.dims, l.spacing, l.origin, l.big, path + ": sizes", in,
                                      geometry, layout));
  geometry->time_steps = l.steps, geometry->time_index = time;
  geometry->axes = l.axes, geometry->oriented = l.oriented;
  layout->file_size = data_file_size;
  return Status::Ok();
}

Status WriteNrrd(const Volume& v, const std::string& path, bool gzip, const WriteProgress& progress) {
  const char* type = v.type == ScalarType::kU8    ? "uint8"
                     : v.type == ScalarType::kU16 ? "uint16"
                     : v.type == ScalarType::kI16 ? "int16"
                                                  : "float";
  const bool detached = io::EndsWith(io::Lower(path), ".nhdr");
  std::string header = "NRRD0004\n# written by shastra\n";
  header += std::string("type: ") + type + "\ndimension: 3\n";
  header += "sizes: " + std::to_string(v.dims[0]) + " " + std::to_string(v.dims[1]) + " " +
            std::to_string(v.dims[2]) + "\n";
  // Spacing and origin as a 3D space (so that the origin round-trips; readers such as teem,
  // ITK and Slicer take the spacing from the direction vectors).
  if (v.oriented) {
    // The patient directions (LPS) of the axes, each scaled by its spacing.
    header += "space: left-posterior-superior\nspace directions:";
    for (int a = 0; a < 3; ++a) {
      header += " (" + FormatDouble(v.axes[a][0] * v.spacing[a]) + "," + FormatDouble(v.axes[a][1] * v.spacing[a]) + "," +
                FormatDouble(v.axes[a][2] * v.spacing[a]) + ")";
    }
    header += "\n";
  } else {
    header += "space dimension: 3\n";
    header += "space directions: (" + FormatDouble(v.spacing[0]) + ",0,0) (0," + FormatDouble(v.spacing[1]) +
              ",0) (0,0," + FormatDouble(v.spacing[2]) + ")\n";
  }
  header += "space origin: (" + FormatDouble(v.origin[0]) + "," + FormatDouble(v.origin[1]) + "," +
            FormatDouble(v.origin[2]) + ")\n";
  header += std::string("encoding: ") + (gzip ? "gzip" : "raw") + "\n";
  header += std::string("endian: ") + (io::HostIsBigEndian() ? "big" : "little") + "\n";
  std::string data_path;
  if (detached) {
    std::string base = path.substr(0, path.size() - 5);
    data_path = base + (gzip ? ".raw.gz" : ".raw");
    auto slash = data_path.rfind('/');
    header += "data file: " + (slash == std::string::npos ? data_path : data_path.substr(slash + 1)) + "\n";
  } else {
    if (!gzip) {
      // Raw voxels start at a multiple of 4096 bytes (a comment line pads the header), so that a
      // reader can map them in place, each value aligned (volume/mapped.h, renderd --data-root).
      constexpr size_t kAlign = 4096;
      const std::string lead = "# the voxels start at a multiple of 4096 bytes";
      const size_t least = header.size() + lead.size() + 2;  // the comment's newline and the blank line
      header += lead + std::string((kAlign - least % kAlign) % kAlign, ' ') + "\n";
    }
    header += "\n";
  }
  std::vector<uint8_t> compressed;
  const uint8_t* payload = v.data.data();
  size_t payload_size = v.data.size();
  if (gzip) {
    auto c = io::GzipCompress(v.data.data(), v.data.size());
    if (!c.ok()) return c.status();
    compressed = std::move(c.value());
    payload = compressed.data();
    payload_size = compressed.size();
  }
  auto write = [&progress](const std::string& p, const std::string& head, const uint8_t* d, size_t n) -> Status {
    const std::string tmp = p + ".tmp" + std::to_string(::getpid());
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) return IoError(p + ": cannot create file: " + std::strerror(errno) + "; check the directory");
    out.write(head.data(), static_cast<std::streamsize>(head.size()));
    // In 16 MiB pieces, so that a big volume shows its progress.
    constexpr size_t kPiece = size_t{16} << 20;
    for (size_t at = 0; d && at < n && out; at += kPiece) {
      const size_t len = std::min(kPiece, n - at);
      out.write(reinterpret_cast<const char*>(d + at), static_cast<std::streamsize>(len));
      if (progress) progress(at + len, n);
    }
    out.close();
    if (!out) {
      std::remove(tmp.c_str());
      return IoError(p + ": write failed (disk full?)");
    }
    if (std::rename(tmp.c_str(), p.c_str()) != 0) {
      const std::string why = std::strerror(errno);
      std::remove(tmp.c_str());
      return IoError(p + ": cannot rename the written file into place: " + why);
    }
    return Status::Ok();
  };
  if (detached) {
    SHASTRA_RETURN_IF_ERROR(write(data_path, "", payload, payload_size));
    return write(path, header, nullptr, 0);
  }
  return write(path, header, payload, payload_size);
}

}  // namespace shastra
