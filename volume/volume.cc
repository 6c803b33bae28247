#include "volume/volume.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <limits>

#include "base/populate.h"
#include "volume/io_internal.h"
#include "volume/mapped.h"

namespace shastra {

std::string OrientationCode(const Axes& axes) {
  std::string code;
  for (const Vec3d& a : axes) {
    int k = 0;
    for (int i = 1; i < 3; ++i) {
      if (std::fabs(a[i]) > std::fabs(a[k])) k = i;
    }
    static const char kToward[3][2] = {{'L', 'R'}, {'P', 'A'}, {'S', 'I'}};
    code += kToward[k][a[k] >= 0 ? 0 : 1];
  }
  return code;
}

std::string SlicePlane(const Axes& axes) {
  const Vec3d& z = axes[2];
  const double cos20 = std::cos(20.0 * 3.14159265358979323846 / 180.0);
  if (std::fabs(z[2]) >= cos20) return "axial";
  if (std::fabs(z[1]) >= cos20) return "coronal";
  if (std::fabs(z[0]) >= cos20) return "sagittal";
  return "oblique";
}

Result<Axes> ParseOrientation(std::string_view code) {
  auto bad = [&](const std::string& why) {
    return InvalidArgument("--orient " + Quote(std::string(code), 16) + ": " + why +
                           "; give three letters, the patient direction each voxel axis x, y, z points toward, one of "
                           "L/R, A/P and S/I each (e.g. LPS, RAS, LPI)");
  };
  if (code.size() != 3) return bad("not three letters");
  Axes axes{};
  bool used[3] = {false, false, false};
  for (int j = 0; j < 3; ++j) {
    const char c = static_cast<char>(std::toupper(static_cast<unsigned char>(code[j])));
    const char* letters = "LRPASI";
    const char* at = std::strchr(letters, c);
    if (!at || !c) return bad(std::string("'") + code[j] + "' is not L, R, A, P, S or I");
    const int k = static_cast<int>(at - letters) / 2;
    if (used[k]) return bad("two letters name the same direction");
    used[k] = true;
    axes[j] = {0, 0, 0};
    axes[j][k] = (at - letters) % 2 == 0 ? 1 : -1;
  }
  return axes;
}

const char* ScalarTypeName(ScalarType type) {
  switch (type) {
    case ScalarType::kU8: return "u8";
    case ScalarType::kU16: return "u16";
    case ScalarType::kI16: return "i16";
    case ScalarType::kF32: return "f32";
  }
  return "?";
}

size_t ScalarSize(ScalarType type) {
  switch (type) {
    case ScalarType::kU8: return 1;
    case ScalarType::kU16: case ScalarType::kI16: return 2;
    case ScalarType::kF32: return 4;
  }
  return 1;
}

bool ParseScalarType(std::string_view text, ScalarType* type) {
  std::string t = io::Lower(text);
  if (t == "u8" || t == "uint8" || t == "uchar") *type = ScalarType::kU8;
  else if (t == "u16" || t == "uint16" || t == "ushort") *type = ScalarType::kU16;
  else if (t == "i16" || t == "int16" || t == "short") *type = ScalarType::kI16;
  else if (t == "f32" || t == "float" || t == "float32") *type = ScalarType::kF32;
  else return false;
  return true;
}

double Volume::value(uint64_t i) const {
  switch (type) {
    case ScalarType::kU8: return data[i];
    case ScalarType::kU16: return as<uint16_t>()[i];
    case ScalarType::kI16: return as<int16_t>()[i];
    case ScalarType::kF32: return as<float>()[i];
  }
  return 0;
}

double Volume::value(int64_t x, int64_t y, int64_t z) const {
  return value((static_cast<uint64_t>(z) * dims[1] + y) * dims[0] + x);
}

Status CheckVolumeSize(ScalarType type, const Dims& dims, std::string_view what) {
  uint64_t count = 1;
  for (int a = 0; a < 3; ++a) {
    if (dims[a] < 1) {
      return Corrupt(std::string(what) + ": dimension " + std::to_string(a) + " is " +
                     std::to_string(dims[a]) + "; every size must be at least 1");
    }
    if (count > kMaxVolumeBytes / static_cast<uint64_t>(dims[a])) {
      return TooLarge(std::string(what) + ": sizes " + std::to_string(dims[0]) + "x" +
                      std::to_string(dims[1]) + "x" + std::to_string(dims[2]) +
                      " overflow the 64 GiB volume limit");
    }
    count *= static_cast<uint64_t>(dims[a]);
  }
  if (count * ScalarSize(type) > kMaxVolumeBytes) {
    return TooLarge(std::string(what) + ": volume would need more than 64 GiB");
  }
  return Status::Ok();
}

Result<Volume> io::MakeGeometry(ScalarType type, const Dims& dims, const Vec3d& spacing, std::string_view what) {
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(type, dims, what));
  for (int a = 0; a < 3; ++a) {
    if (!(spacing[a] > 0) || !std::isfinite(spacing[a])) {
      return Corrupt(std::string(what) + ": spacing " + std::to_string(a) + " is " +
                     std::to_string(spacing[a]) + "; spacings must be positive");
    }
  }
  Volume v;
  v.type = type;
  v.dims = dims;
  v.spacing = spacing;
  return v;
}

Status io::Located(ScalarType type, const Dims& dims, const Vec3d& spacing, const Vec3d& origin, bool big_endian,
                   std::string_view what, const Payload& in, Volume* geometry, VoxelLayout* layout) {
  auto geo = MakeGeometry(type, dims, spacing, what);
  if (!geo.ok()) return geo.status();
  *geometry = std::move(geo.value());
  geometry->origin = origin;
  layout->path = in.name;
  layout->file_size = in.offset + in.size;
  layout->offset = in.offset;
  layout->big_endian = big_endian;
  return Status::Ok();
}

Result<Volume> MakeVolume(ScalarType type, const Dims& dims, const Vec3d& spacing,
                          std::string_view what) {
  auto v = io::MakeGeometry(type, dims, spacing, what);
  if (v.ok()) {
    v->data = ResidentZeros(v->voxel_count() * ScalarSize(type));  // not a fault per page as it fills
  }
  return v;
}

void ComputeRange(const Volume& v, double* lo, double* hi) { ComputeRange(ViewOf(v), lo, hi, 1); }

ValueStats ComputeStats(const Volume& v, int bins) {
  ValueStats s;
  ComputeRange(v, &s.min, &s.max);
  bins = std::max(1, bins);
  s.histogram.assign(bins, 0);
  const uint64_t n = v.voxel_count();
  if (n == 0) return s;
  const double scale = s.max > s.min ? bins / (s.max - s.min) : 0;
  double sum = 0;
  uint64_t zeros = 0;
  for (uint64_t i = 0; i < n; ++i) {
    double x = v.value(i);
    if (!std::isfinite(x)) {
      (x != x ? s.nan : x > 0 ? s.pos_inf : s.neg_inf) += 1;
      continue;
    }
    sum += x;
    zeros += x == 0;
    int b = static_cast<int>((x - s.min) * scale);
    s.histogram[std::clamp(b, 0, bins - 1)]++;
  }
  const uint64_t finite = n - s.non_finite();
  s.mean = finite ? sum / static_cast<double>(finite) : 0;
  s.zero_fraction = finite ? static_cast<double>(zeros) / static_cast<double>(finite) : 0;
  return s;
}

Result<RawLayout> ParseRawLayout(std::string_view text) {
  RawLayout layout;
  const std::string example = "; expected e.g. 512x512x113:u16:be";
  auto colon = text.find(':');
  if (colon == std::string_view::npos) {
    return InvalidArgument("--raw " + Quote(text) + ": missing ':TYPE'" + example);
  }
  std::string_view size = text.substr(0, colon), rest = text.substr(colon + 1);
  std::string_view type = rest, endian = "le";
  if (auto c2 = rest.find(':'); c2 != std::string_view::npos) {
    type = rest.substr(0, c2);
    endian = rest.substr(c2 + 1);
  }
  int part = 0;
  size_t start = 0;
  bool more = false;  // an 'x' follows the last size read: too many sizes
  while (part < 3) {
    size_t x = size.find('x', start);
    std::string piece(size.substr(start, x == std::string_view::npos ? std::string_view::npos : x - start));
    char* end = nullptr;
    long long v = std::strtoll(piece.c_str(), &end, 10);
    if (piece.empty() || *end || v < 1) {
      return InvalidArgument("--raw " + Quote(text) + ": size " + Quote(piece) +
                             " is not a positive whole number" + example);
    }
    layout.dims[part++] = v;
    more = x != std::string_view::npos;
    if (!more) break;
    start = x + 1;
  }
  if (part != 3 || more) {
    return InvalidArgument("--raw " + Quote(text) + ": needs three sizes WxHxD" + example);
  }
  if (!ParseScalarType(type, &layout.type)) {
    return InvalidArgument("--raw " + Quote(text) + ": type " + Quote(type) +
                           " is not one of u8, u16, i16, f32");
  }
  if (endian == "be") layout.big_endian = true;
  else if (endian == "le") layout.big_endian = false;
  else return InvalidArgument("--raw " + Quote(text) + ": byte order " + Quote(endian) + " is not le or be");
  return layout;
}

Result<Vec3d> ParseSpacing(std::string_view text) {
  Vec3d s{};
  int n = 0;
  size_t start = 0;
  while (true) {
    size_t c = text.find(',', start);
    std::string piece(text.substr(start, c == std::string_view::npos ? std::string_view::npos : c - start));
    char* end = nullptr;
    double v = std::strtod(piece.c_str(), &end);
    if (n == 3 || piece.empty() || *end || !(v > 0) || !std::isfinite(v)) {
      return InvalidArgument("--spacing " + Quote(text) + ": expected three positive numbers like 0.5,0.5,2");
    }
    s[n++] = v;
    if (c == std::string_view::npos) break;
    start = c + 1;
  }
  if (n != 3) return InvalidArgument("--spacing " + Quote(text) + ": expected three positive numbers like 0.5,0.5,2");
  return s;
}

namespace {

// The checks ReadRaw makes before reading: the layout's sizes, and a file of exactly the size
// they give. *geometry: the volume's type, dims and spacing, no data; *file_size: that size.
Status CheckRaw(const std::string& path, const RawLayout& layout, Volume* geometry, uint64_t* file_size) {
  auto vol = io::MakeGeometry(layout.type, layout.dims, {1, 1, 1}, path + ": --raw sizes");
  if (!vol.ok()) return vol.status();
  const uint64_t need = vol->voxel_count() * ScalarSize(layout.type);
  const uint64_t have = io::FileSize(path);
  if (have == UINT64_MAX) {
    auto probe = io::ReadFile(path, 0, 0);
    return probe.ok() ? IoError(path + ": cannot read") : probe.status();
  }
  if (have != need + layout.header_bytes) {
    // A compressed file is the likely reason: say so, with what to do.
    auto head = io::ReadFile(path, 0, std::min<uint64_t>(have, 6));
    if (head.ok() && head->size() >= 3) {
      const auto& b = head.value();
      const char* kind = b[0] == 0x1f && b[1] == 0x8b                                  ? "gzip"
                         : b.size() >= 4 && b[0] == 0x28 && b[1] == 0xb5 && b[2] == 0x2f ? "zstd"
                         : b[0] == 'B' && b[1] == 'Z' && b[2] == 'h'                     ? "bzip2"
                         : b.size() >= 6 && b[0] == 0xfd && b[1] == '7' && b[2] == 'z'   ? "xz"
                                                                                         : nullptr;
      if (kind) {
        return Corrupt(path + ": is " + kind + "-compressed (by its first bytes), and --raw reads the voxels as they "
                       "lie: decompress it first (e.g. " + (std::string(kind) == "gzip" ? "gunzip -k" : std::string(kind) == "zstd" ? "zstd -d" : std::string(kind) == "bzip2" ? "bunzip2 -k" : "unxz -k") +
                       "), or write a .nhdr header naming it with 'encoding: gzip'");
      }
    }
    return Corrupt(path + ": wrong size for --raw " + std::to_string(layout.dims[0]) + "x" +
                   std::to_string(layout.dims[1]) + "x" + std::to_string(layout.dims[2]) + ":" +
                   ScalarTypeName(layout.type) + ": the file has " + std::to_string(have) +
                   " bytes, the layout needs " + std::to_string(need + layout.header_bytes) +
                   "; check the sizes and type");
  }
  *geometry = std::move(vol.value());
  *file_size = have;
  return Status::Ok();
}

}  // namespace

Result<Volume> ReadRaw(const std::string& path, const RawLayout& layout) {
  Volume vol;
  uint64_t file_size = 0;
  SHASTRA_RETURN_IF_ERROR(CheckRaw(path, layout, &vol, &file_size));
  const uint64_t need = vol.voxel_count() * ScalarSize(layout.type);
  auto bytes = io::ReadFile(path, layout.header_bytes, need);
  if (!bytes.ok()) return bytes.status();
  vol.data = ResidentZeros(need);
  io::Convert(bytes->data(), io::ElemOf(layout.type), layout.big_endian, &vol);
  return vol;
}

Status io::LocateRaw(const std::string& path, const RawLayout& raw, Volume* geometry, VoxelLayout* layout) {
  SHASTRA_RETURN_IF_ERROR(CheckRaw(path, raw, geometry, &layout->file_size));
  layout->path = path;
  layout->offset = raw.header_bytes;
  layout->big_endian = raw.big_endian;
  return Status::Ok();
}

Result<io::Format> io::ChooseFormat(const std::string& path, const ReadOptions& options, bool is_dir) {
  if (options.raw) return Format::kRaw;
  if (is_dir) return Format::kDicomDir;
  std::string lower = io::Lower(path);
  if (io::EndsWith(lower, ".nii") || io::EndsWith(lower, ".nii.gz")) return Format::kNifti;
  for (const char* pair : {".hdr", ".hdr.gz", ".img", ".img.gz"}) {  // NIfTI-1/2 or ANALYZE 7.5 pairs
    if (io::EndsWith(lower, pair)) return Format::kNifti;
  }
  if (io::EndsWith(lower, ".nrrd") || io::EndsWith(lower, ".nhdr")) return Format::kNrrd;
  if (io::EndsWith(lower, ".mhd") || io::EndsWith(lower, ".mha")) return Format::kMetaImage;
  if (io::EndsWith(lower, ".dcm")) return Format::kDicomFile;
  if (io::EndsWith(lower, ".vtk")) return Format::kVtk;
  if (io::EndsWith(lower, ".vti")) return Format::kVti;
  return Unsupported(path + ": unknown volume format; use .nii/.nii.gz, .hdr/.img, .nrrd/.nhdr, .mhd/.mha, .vtk, .vti, "
                            "a DICOM directory, or --raw WxHxD:TYPE[:le|be] for a headerless file");
}

Result<Volume> ReadVolume(const std::string& path, const ReadOptions& options) {
  Result<Volume> result = Internal("no reader");
  // Whatever its name says, a FIFO, socket or device is refused here, before any reader opens it.
  bool is_dir = false;
  SHASTRA_RETURN_IF_ERROR(io::CheckVolumePath(path, &is_dir));
  auto format = io::ChooseFormat(path, options, is_dir);
  if (!format.ok()) return format.status();
  switch (format.value()) {
    case io::Format::kRaw: result = ReadRaw(path, options.raw_layout); break;
    case io::Format::kDicomDir: result = ReadDicomSeries(path, options.resample, options.time); break;
    case io::Format::kDicomFile:
      result = ReadDicomSeries(io::DirName(path).empty() ? "." : io::DirName(path), options.resample, options.time);
      break;
    case io::Format::kNifti: result = ReadNifti(path, options.time); break;
    case io::Format::kNrrd: result = ReadNrrd(path, options.time); break;
    case io::Format::kMetaImage: result = ReadMetaImage(path, options.time); break;
    case io::Format::kVtk: result = ReadVtk(path); break;
    case io::Format::kVti: result = ReadVti(path, options.array); break;
  }
  if (result.ok() && options.time != result->time_index) {
    return InvalidArgument(path + ": --time " + std::to_string(options.time) +
                           " is not one of its 1 time step (0): only 4D NIfTI, NRRD and MetaImage files and DICOM time series hold several");
  }
  if (result.ok() && options.has_spacing) result->spacing = options.spacing;
  if (result.ok() && !options.orient.empty()) {
    auto axes = ParseOrientation(options.orient);
    if (!axes.ok()) return axes.status();
    result->axes = axes.value(), result->oriented = true;
  }
  if (result.ok() && options.remove_table) {
    std::string note;
    SHASTRA_RETURN_IF_ERROR(RemoveTable(&result.value(), &note));
    result->notes.push_back(path + ": " + note);
  }
  return result;
}

}  // namespace shastra
