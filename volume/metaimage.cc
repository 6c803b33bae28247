// MetaImage (ITK's .mhd header + data file, or .mha with the data attached after
// "ElementDataFile = LOCAL"). Keys per https://itk.org/Wiki/ITK/MetaIO/Documentation.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <map>
#include <sstream>

#include "volume/io_internal.h"
#include "volume/mapped.h"
#include "volume/volume.h"

namespace shastra {

namespace {

bool MetElem(const std::string& t, io::Elem* e) {
  static const std::map<std::string, io::Elem> kTypes = {
      {"MET_CHAR", io::Elem::kI8},    {"MET_UCHAR", io::Elem::kU8},  {"MET_SHORT", io::Elem::kI16},
      {"MET_USHORT", io::Elem::kU16}, {"MET_INT", io::Elem::kI32},   {"MET_UINT", io::Elem::kU32},
      {"MET_LONG", io::Elem::kI32},   {"MET_ULONG", io::Elem::kU32}, {"MET_LONG_LONG", io::Elem::kI64},
      {"MET_ULONG_LONG", io::Elem::kU64}, {"MET_FLOAT", io::Elem::kF32}, {"MET_DOUBLE", io::Elem::kF64},
  };
  auto it = kTypes.find(t);
  if (it == kTypes.end()) return false;
  *e = it->second;
  return true;
}

bool IsTrue(const std::string& v) {
  std::string l = io::Lower(v);
  return l == "true" || l == "1" || l == "yes";
}

std::vector<double> Numbers(const std::string& s) {
  std::istringstream in(s);
  std::vector<double> out;
  for (double d; in >> d;) out.push_back(d);
  return out;
}

// The header's keys, up to and including ElementDataFile (the last header line); *data_start is
// where LOCAL data begin. *ended: the header's end was seen (ElementDataFile, or the 200 lines a
// header may have), so that `bytes` may be only the file's first lines.
Status ReadMetaFields(const std::string& path, const std::vector<uint8_t>& bytes,
                      std::map<std::string, std::string>* out, size_t* out_data_start, bool* ended) {
  std::map<std::string, std::string>& f = *out;
  size_t pos = 0, data_start = bytes.size();
  int line_no = 0;
  while (pos < bytes.size()) {
    size_t nl = pos;
    while (nl < bytes.size() && bytes[nl] != '\n') ++nl;
    std::string line(reinterpret_cast<const char*>(&bytes[pos]), nl - pos);
    pos = std::min(nl + 1, bytes.size());
    ++line_no;
    if (line_no > 200) {
      *ended = true;
      break;
    }
    std::string t = io::Trim(line);
    if (t.empty()) continue;
    auto eq = t.find('=');
    if (eq == std::string::npos) {
      return Corrupt(path + ":" + std::to_string(line_no) + ": header line " + Quote(t) +
                     " is not 'Key = Value'");
    }
    std::string key = io::Trim(t.substr(0, eq)), value = io::Trim(t.substr(eq + 1));
    f[key] = value;
    if (key == "ElementDataFile") {
      *ended = true;
      data_start = pos;
      break;
    }
  }
  *out_data_start = data_start;
  return Status::Ok();
}

// What the keys say about the data, each checked (in this order, so the first problem is the
// one named).
struct MetaLayout {
  io::Elem elem;
  Dims dims{1, 1, 1};
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  bool big = false;
  bool compressed = false;
  long long header_size = 0;
  std::string data_file;  // ElementDataFile as written: LOCAL or a file name
  int64_t steps = 1;      // NDims 4: the fourth DimSize, time steps stored one after another
  Axes axes = kLpsAxes;   // TransformMatrix (ITK's directions, LPS) or AnatomicalOrientation
  bool oriented = false;
};

// ITK's AnatomicalOrientation letters name where each axis comes from ("RAI": x from right to
// left, y from anterior to posterior, z from inferior to superior, the LPS identity).
bool AxesFromAnatomical(const std::string& text, Axes* axes) {
  std::string toward;
  for (char c : io::Trim(text)) {
    switch (std::toupper(static_cast<unsigned char>(c))) {
      case 'R': toward += 'L'; break;
      case 'L': toward += 'R'; break;
      case 'A': toward += 'P'; break;
      case 'P': toward += 'A'; break;
      case 'I': toward += 'S'; break;
      case 'S': toward += 'I'; break;
      default: return false;
    }
  }
  auto parsed = ParseOrientation(toward);
  if (!parsed.ok()) return false;
  *axes = parsed.value();
  return true;
}

Result<MetaLayout> ReadMetaLayout(const std::string& path, std::map<std::string, std::string>& f) {
  if (!f.count("ElementDataFile")) {
    return Corrupt(path + ": no 'ElementDataFile =' line; a MetaImage header must end with it");
  }
  int ndims = f.count("NDims") ? std::atoi(f["NDims"].c_str()) : 0;
  if (ndims < 2 || ndims > 4) {
    return Unsupported(path + ": NDims " + Quote(f["NDims"]) +
                       " is not supported; SHASTRA reads 3D volumes, one 2D slice, or 3D volumes in time (NDims 4)");
  }
  auto ds = Numbers(f["DimSize"]);
  if (static_cast<int>(ds.size()) != ndims) {
    return Corrupt(path + ": DimSize " + Quote(f["DimSize"]) + " does not have NDims=" + std::to_string(ndims) + " numbers");
  }
  Dims dims{1, 1, 1};
  int64_t steps = 1;
  for (int a = 0; a < ndims; ++a) {
    if (!(ds[a] >= 1 && ds[a] <= 9e15) || ds[a] != std::floor(ds[a])) {
      return Corrupt(path + ": DimSize " + Quote(f["DimSize"]) + " is not positive whole numbers");
    }
    (a < 3 ? dims[a] : steps) = static_cast<int64_t>(ds[a]);
  }
  io::Elem elem;
  if (!MetElem(f["ElementType"], &elem)) {
    return Unsupported(path + ": ElementType " + Quote(f["ElementType"]) + " is not supported");
  }
  if (f.count("ElementNumberOfChannels") && std::atoi(f["ElementNumberOfChannels"].c_str()) != 1) {
    return Unsupported(path + ": ElementNumberOfChannels " + f["ElementNumberOfChannels"] +
                       "; SHASTRA reads scalar volumes (1 channel)");
  }
  if (f.count("BinaryData") && !IsTrue(f["BinaryData"])) {
    return Unsupported(path + ": BinaryData = False (ASCII MetaImage) is not supported");
  }
  MetaLayout l;
  l.elem = elem;
  l.dims = dims;
  auto sp = Numbers(f.count("ElementSpacing") ? f["ElementSpacing"] : f["ElementSize"]);
  for (int a = 0; a < std::min(ndims, 3) && a < static_cast<int>(sp.size()); ++a) if (sp[a] > 0) l.spacing[a] = sp[a];
  auto off = Numbers(f.count("Offset") ? f["Offset"] : (f.count("Position") ? f["Position"] : f["Origin"]));
  for (int a = 0; a < 3 && a < static_cast<int>(off.size()); ++a) l.origin[a] = off[a];
  l.big = IsTrue(f.count("BinaryDataByteOrderMSB") ? f["BinaryDataByteOrderMSB"] : f["ElementByteOrderMSB"]);
  l.compressed = f.count("CompressedData") && IsTrue(f["CompressedData"]);
  // The axes' directions: TransformMatrix (or its older names), three numbers an axis, as ITK
  // writes them in its LPS space; else AnatomicalOrientation.
  const char* matrix = f.count("TransformMatrix") ? "TransformMatrix" : f.count("Rotation") ? "Rotation"
                                                                      : f.count("Orientation") ? "Orientation" : nullptr;
  if (ndims >= 3 && matrix) {
    const auto m = Numbers(f[matrix]);
    if (m.size() == static_cast<size_t>(ndims * ndims)) {
      l.oriented = true;
      for (int a = 0; a < 3 && l.oriented; ++a) {
        const Vec3d d{m[a * ndims], m[a * ndims + 1], m[a * ndims + 2]};
        const double n = std::sqrt(Dot(d, d));
        if (!(n > 0) || !std::isfinite(n)) l.oriented = false;
        else l.axes[a] = Scale(d, 1 / n);
      }
      if (!l.oriented) l.axes = kLpsAxes;
    }
  }
  if (ndims >= 3 && !l.oriented && f.count("AnatomicalOrientation")) {
    l.oriented = AxesFromAnatomical(f["AnatomicalOrientation"].substr(0, 3), &l.axes);
  }

  // The volume is allocated only once its data are known to be there: a few bytes whose header
  // claims 4000^3 voxels must fail as truncated, not allocate 64 GB (or die of bad_alloc).
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(io::ModelType(elem), dims, path + ": DimSize"));
  const uint64_t step_bytes = static_cast<uint64_t>(dims[0]) * dims[1] * dims[2] * io::ElemSize(elem);
  if (static_cast<uint64_t>(steps) > (uint64_t{1} << 52) / step_bytes) {
    return TooLarge(path + ": DimSize: " + std::to_string(steps) + " time steps of " + std::to_string(step_bytes) +
                    " bytes is more than any file holds");
  }
  l.steps = steps;
  l.data_file = f["ElementDataFile"];
  l.header_size = f.count("HeaderSize") ? std::atoll(f["HeaderSize"].c_str()) : 0;
  return l;
}

// The payload: LOCAL data after the header (`bytes` from `data_start`: the whole file when
// `read`, otherwise only its header, of a file of `file_size` bytes) or the ElementDataFile (read
// into out->storage when `read`), after HeaderSize (-1: the last `payload` bytes, unless
// compressed).
Status LocateMetaData(const std::string& path, const MetaLayout& l, const std::vector<uint8_t>& bytes,
                      size_t data_start, uint64_t file_size, uint64_t payload, bool read, io::Payload* out) {
  const std::string& df = l.data_file;
  out->name = path;
  if (df == "LOCAL") {
    out->offset = data_start;
    out->size = (read ? bytes.size() : file_size) - data_start;
    if (read) out->data = bytes.data() + data_start;
  } else {
    if (df == "LIST" || df.find('%') != std::string::npos || df.find(' ') != std::string::npos) {
      return Unsupported(path + ": ElementDataFile " + Quote(df) + " names several files; join them into one");
    }
    out->name = df[0] == '/' ? df : io::DirName(path) + df;
    auto missing = [&](const Status& st) -> Status {
      if (st.code() != Code::kNotFound) return st;
      // The name as the header gives it: Quote cuts the joined path under a long directory.
      return NotFound(path + ": its data file " + Quote(df) + " does not exist; fix ElementDataFile");
    };
    SHASTRA_RETURN_IF_ERROR(io::LoadDataFile(read, missing, out));
  }
  if (l.header_size == -1 && !l.compressed) {
    if (out->size < payload) return Corrupt(out->name + ": data is truncated");
    out->Skip(out->size - payload);
  } else if (l.header_size > 0) {
    if (static_cast<uint64_t>(l.header_size) > out->size) return Corrupt(out->name + ": shorter than HeaderSize");
    out->Skip(static_cast<uint64_t>(l.header_size));
  }
  return Status::Ok();
}

// Uncompressed data: exactly `payload` bytes.
Status CheckMetaSize(const io::Payload& in, uint64_t payload) {
  if (in.size != payload) {
    return Corrupt(in.name + ": " + (in.size < payload ? "data is truncated: " : "data is too long: ") +
                   std::to_string(in.size) + " bytes, DimSize and ElementType need " + std::to_string(payload));
  }
  return Status::Ok();
}

uint64_t PayloadBytes(const MetaLayout& l) {  // one time step's
  return static_cast<uint64_t>(l.dims[0]) * l.dims[1] * l.dims[2] * io::ElemSize(l.elem);
}

// The header, read only as far as its end (ElementDataFile): its keys, where LOCAL data begin and
// the file's size.
Status ParseMetaHead(const std::string& path, std::map<std::string, std::string>* f, size_t* data_start,
                     uint64_t* file_size) {
  auto parse = [&](const std::vector<uint8_t>& head, bool, bool* ended) -> Status {
    f->clear();
    return ReadMetaFields(path, head, f, data_start, ended);
  };
  return io::ParseHead(path, parse, file_size);
}

}  // namespace

Result<Volume> ReadMetaImage(const std::string& path, int64_t time) {
  std::map<std::string, std::string> f;
  size_t data_start = 0;
  uint64_t file_size = 0;
  SHASTRA_RETURN_IF_ERROR(ParseMetaHead(path, &f, &data_start, &file_size));
  auto layout = ReadMetaLayout(path, f);
  if (!layout.ok()) return layout.status();
  const MetaLayout& l = layout.value();
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, l.steps, time));
  auto make_volume = [&]() -> Result<Volume> {
    auto v = MakeVolume(io::ModelType(l.elem), l.dims, l.spacing, path + ": DimSize");
    if (v.ok()) {
      v->origin = l.origin;
      v->time_steps = l.steps, v->time_index = time;
      v->axes = l.axes, v->oriented = l.oriented;
    }
    return v;
  };
  const uint64_t step = PayloadBytes(l), skip = step * static_cast<uint64_t>(time);
  const uint64_t all = step * static_cast<uint64_t>(l.steps);
  io::Payload in;
  if (!l.compressed) {
    // Only the step's bytes are read (a 4D file's other steps stay on disk).
    SHASTRA_RETURN_IF_ERROR(LocateMetaData(path, l, {}, data_start, file_size, all, false, &in));
    SHASTRA_RETURN_IF_ERROR(CheckMetaSize(in, all));
    auto bytes = io::ReadFile(in.name, in.offset + skip, step);
    if (!bytes.ok()) return bytes.status();
    auto vol = make_volume();
    if (!vol.ok()) return vol.status();
    io::Convert(bytes->data(), l.elem, l.big, &vol.value());
    return vol;
  }
  std::vector<uint8_t> bytes;
  if (l.data_file == "LOCAL") {
    auto file = io::ReadFile(path);
    if (!file.ok()) return file.status();
    bytes = std::move(file.value());
  }
  SHASTRA_RETURN_IF_ERROR(LocateMetaData(path, l, bytes, data_start, bytes.size(), all, true, &in));
  auto raw = io::Inflate(in.data, in.size, step, in.name, skip, time + 1 < l.steps);
  if (!raw.ok()) return raw.status();
  auto vol = make_volume();
  if (!vol.ok()) return vol.status();
  io::Convert(raw->data(), l.elem, l.big, &vol.value());
  return vol;
}

Status io::LocateMetaImage(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout) {
  std::map<std::string, std::string> f;
  size_t data_start = 0;
  uint64_t file_size = 0;
  SHASTRA_RETURN_IF_ERROR(ParseMetaHead(path, &f, &data_start, &file_size));
  auto layout_or = ReadMetaLayout(path, f);
  if (!layout_or.ok()) return layout_or.status();
  const MetaLayout& l = layout_or.value();
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, l.steps, time));
  if (l.compressed) return NotMappable(path, "its data is compressed (CompressedData = True)");
  if (!io::IsModelElem(l.elem)) {
    return NotMappable(path, "its ElementType " + f["ElementType"] + " is converted to " +
                                 ScalarTypeName(io::ModelType(l.elem)) + " on read");
  }
  const uint64_t step = PayloadBytes(l), all = step * static_cast<uint64_t>(l.steps);
  io::Payload in;
  SHASTRA_RETURN_IF_ERROR(LocateMetaData(path, l, {}, data_start, file_size, all, false, &in));
  SHASTRA_RETURN_IF_ERROR(CheckMetaSize(in, all));
  const uint64_t data_file_size = in.offset + in.size;
  in.Skip(step * static_cast<uint64_t>(time));
  in.size = step;
  SHASTRA_RETURN_IF_ERROR(io::Located(io::ModelType(l.elem), l.dims, l.spacing, l.origin, l.big, path + ": DimSize",
                                      in, geometry, layout));
  geometry->time_steps = l.steps, geometry->time_index = time;
  geometry->axes = l.axes, geometry->oriented = l.oriented;
  layout->file_size = data_file_size;
  return Status::Ok();
}

}  // namespace shastra
