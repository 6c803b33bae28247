// MetaImage (ITK's .mhd header + data file, or .mha with the data attached after
// "ElementDataFile = LOCAL"). Keys per https://itk.org/Wiki/ITK/MetaIO/Documentation.
#include <cmath>
#include <cstring>
#include <map>
#include <sstream>

#include "volume/io_internal.h"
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

}  // namespace

Result<Volume> ReadMetaImage(const std::string& path) {
  auto file = io::ReadFile(path);
  if (!file.ok()) return file.status();
  const auto& bytes = file.value();
  std::map<std::string, std::string> f;
  size_t pos = 0, data_start = bytes.size();
  int line_no = 0;
  bool saw_data_file = false;
  while (pos < bytes.size()) {
    size_t nl = pos;
    while (nl < bytes.size() && bytes[nl] != '\n') ++nl;
    std::string line(reinterpret_cast<const char*>(&bytes[pos]), nl - pos);
    pos = std::min(nl + 1, bytes.size());
    ++line_no;
    if (line_no > 200) break;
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
      saw_data_file = true;
      data_start = pos;
      break;
    }
  }
  if (!saw_data_file) {
    return Corrupt(path + ": no 'ElementDataFile =' line; a MetaImage header must end with it");
  }
  int ndims = f.count("NDims") ? std::atoi(f["NDims"].c_str()) : 0;
  if (ndims != 3 && ndims != 2) {
    return Unsupported(path + ": NDims " + Quote(f["NDims"]) + " is not supported; SHASTRA reads 3D volumes");
  }
  auto ds = Numbers(f["DimSize"]);
  if (static_cast<int>(ds.size()) != ndims) {
    return Corrupt(path + ": DimSize " + Quote(f["DimSize"]) + " does not have NDims=" + std::to_string(ndims) + " numbers");
  }
  Dims dims{1, 1, 1};
  for (int a = 0; a < ndims; ++a) {
    if (!(ds[a] >= 1) || ds[a] != std::floor(ds[a])) return Corrupt(path + ": DimSize " + Quote(f["DimSize"]) + " is not positive whole numbers");
    dims[a] = static_cast<int64_t>(ds[a]);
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
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  auto sp = Numbers(f.count("ElementSpacing") ? f["ElementSpacing"] : f["ElementSize"]);
  for (int a = 0; a < ndims && a < static_cast<int>(sp.size()); ++a) if (sp[a] > 0) spacing[a] = sp[a];
  auto off = Numbers(f.count("Offset") ? f["Offset"] : (f.count("Position") ? f["Position"] : f["Origin"]));
  for (int a = 0; a < 3 && a < static_cast<int>(off.size()); ++a) origin[a] = off[a];
  bool big = IsTrue(f.count("BinaryDataByteOrderMSB") ? f["BinaryDataByteOrderMSB"] : f["ElementByteOrderMSB"]);
  bool compressed = f.count("CompressedData") && IsTrue(f["CompressedData"]);

  // The volume is allocated only once its data are known to be there: a few bytes whose header
  // claims 4000^3 voxels must fail as truncated, not allocate 64 GB (or die of bad_alloc).
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(io::ModelType(elem), dims, path + ": DimSize"));
  const uint64_t count = static_cast<uint64_t>(dims[0]) * dims[1] * dims[2];
  auto make_volume = [&]() -> Result<Volume> {
    auto v = MakeVolume(io::ModelType(elem), dims, spacing, path + ": DimSize");
    if (v.ok()) v->origin = origin;
    return v;
  };
  const uint64_t payload = count * io::ElemSize(elem);

  std::string df = f["ElementDataFile"];
  std::vector<uint8_t> storage;
  const uint8_t* data;
  size_t size;
  std::string data_name = path;
  if (df == "LOCAL") {
    data = bytes.data() + data_start;
    size = bytes.size() - data_start;
  } else {
    if (df == "LIST" || df.find('%') != std::string::npos || df.find(' ') != std::string::npos) {
      return Unsupported(path + ": ElementDataFile " + Quote(df) + " names several files; join them into one");
    }
    data_name = df[0] == '/' ? df : io::DirName(path) + df;
    auto d = io::ReadFile(data_name);
    if (!d.ok()) {
      if (d.status().code() == Code::kNotFound) {
        // The name as the header gives it: Quote cuts the joined path under a long directory.
        return NotFound(path + ": its data file " + Quote(df) + " does not exist; fix ElementDataFile");
      }
      return d.status();
    }
    storage = std::move(d.value());
    data = storage.data();
    size = storage.size();
  }
  long long header_size = f.count("HeaderSize") ? std::atoll(f["HeaderSize"].c_str()) : 0;
  if (header_size == -1 && !compressed) {
    if (size < payload) return Corrupt(data_name + ": data is truncated");
    data += size - payload;
    size = payload;
  } else if (header_size > 0) {
    if (static_cast<uint64_t>(header_size) > size) return Corrupt(data_name + ": shorter than HeaderSize");
    data += header_size, size -= header_size;
  }
  if (compressed) {
    auto raw = io::Inflate(data, size, payload, data_name);
    if (!raw.ok()) return raw.status();
    auto vol = make_volume();
    if (!vol.ok()) return vol.status();
    io::Convert(raw->data(), elem, big, &vol.value());
    return vol;
  }
  if (size != payload) {
    return Corrupt(data_name + ": " + (size < payload ? "data is truncated: " : "data is too long: ") +
                   std::to_string(size) + " bytes, DimSize and ElementType need " + std::to_string(payload));
  }
  auto vol = make_volume();
  if (!vol.ok()) return vol.status();
  io::Convert(data, elem, big, &vol.value());
  return vol;
}

}  // namespace shastra
