// NIfTI-1 and NIfTI-2 (.nii, .nii.gz, and .hdr/.img pairs) through libnifti2 (nifti2_io.h).
// We read the header ourselves first, only to give precise errors (libnifti's own are printed
// to stderr and say little); the decoding itself is the library's.
#include <zlib.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <limits>
#include <mutex>
#include <new>
#include <vector>

#include <nifti2_io.h>

#include "volume/io_internal.h"
#include "volume/mapped.h"
#include "volume/volume.h"

namespace shastra {

namespace {

std::mutex& NiftiMutex() {  // libnifti keeps global options; serialize our calls into it
  static std::mutex m;
  return m;
}

bool NiftiElem(int datatype, io::Elem* e) {
  switch (datatype) {
    case DT_UINT8: *e = io::Elem::kU8; return true;
    case DT_INT8: *e = io::Elem::kI8; return true;
    case DT_INT16: *e = io::Elem::kI16; return true;
    case DT_UINT16: *e = io::Elem::kU16; return true;
    case DT_INT32: *e = io::Elem::kI32; return true;
    case DT_UINT32: *e = io::Elem::kU32; return true;
    case DT_INT64: *e = io::Elem::kI64; return true;
    case DT_UINT64: *e = io::Elem::kU64; return true;
    case DT_FLOAT32: *e = io::Elem::kF32; return true;
    case DT_FLOAT64: *e = io::Elem::kF64; return true;
    default: return false;
  }
}

template <typename T>
T Swap(T v, bool swap) {
  if (!swap) return v;
  uint8_t b[sizeof(T)];
  std::memcpy(b, &v, sizeof(T));
  std::reverse(b, b + sizeof(T));
  std::memcpy(&v, b, sizeof(T));
  return v;
}

// A .hdr/.img pair (NIfTI-1/2 "ni1"/"ni2", or ANALYZE 7.5): both files' names from either one,
// each gzipped or not. The data file is looked for beside the header, as libnifti looks for it.
bool IsPairName(const std::string& path) {
  const std::string l = io::Lower(path);
  for (const char* ext : {".hdr", ".hdr.gz", ".img", ".img.gz"}) {
    if (io::EndsWith(l, ext)) return true;
  }
  return false;
}

// `path` less its .hdr/.img[.gz] ending, and whether that ending named the header.
std::string PairStem(const std::string& path, bool* header) {
  const std::string l = io::Lower(path);
  const size_t cut = io::EndsWith(l, ".gz") ? 7 : 4;
  *header = l.compare(l.size() - cut, 4, ".hdr") == 0;
  return path.substr(0, path.size() - cut);
}

// The first of stem + each ending (as written, then upper case) that exists, or "".
std::string FindBeside(const std::string& stem, const char* ext) {
  std::string upper = ext;
  for (char& c : upper) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  for (const std::string& e : {std::string(ext), std::string(ext) + ".gz", upper, upper + ".GZ"}) {
    if (io::FileSize(stem + e) != UINT64_MAX) return stem + e;
  }
  return "";
}

// For a pair named by either file: *hdr and *img, or an error naming the one that is missing.
Status PairFiles(const std::string& path, std::string* hdr, std::string* img) {
  bool header = false;
  const std::string stem = PairStem(path, &header);
  *hdr = header ? path : FindBeside(stem, ".hdr");
  if (hdr->empty()) {
    return NotFound(path + ": its header " + stem + ".hdr is missing; an .img data file is read with the .hdr "
                           "beside it (NIfTI-1/2 pairs and ANALYZE 7.5)");
  }
  *img = header ? FindBeside(stem, ".img") : path;
  if (img->empty()) {
    return NotFound(*hdr + ": its data file " + stem + ".img is missing; keep the .img (or .img.gz) beside the "
                           ".hdr, with the same name");
  }
  return Status::Ok();
}

struct HeaderFacts {
  int version = 0;          // 1 or 2
  int64_t dim[8] = {};
  int datatype = 0;
  int bitpix = 0;
  int64_t vox_offset = 0;
  bool single_file = true;  // "n+1"/"n+2" vs "ni1"/"ni2" (.hdr + .img)
  bool analyze = false;     // ANALYZE 7.5: a 348-byte header without NIfTI's magic (a pair)
  bool gzipped = false;     // the file is a gzip stream (whatever its name)
};

// Reads the first bytes of the (possibly gzipped) file and checks them; `pair`: the header of a
// .hdr/.img pair, which may be ANALYZE 7.5.
Status ReadHeader(const std::string& path, HeaderFacts* h, bool pair = false) {
  gzFile gz = gzopen(path.c_str(), "rb");
  if (!gz) return NotFound(path + ": cannot open (" + std::strerror(errno) + "); check the path");
  unsigned char buf[540];
  int got = gzread(gz, buf, sizeof buf);
  h->gzipped = gzdirect(gz) == 0;
  gzclose(gz);
  if (got < 348) {
    return Corrupt(path + ": too short for a NIfTI header (" + std::to_string(std::max(got, 0)) +
                   " bytes, need at least 348)");
  }
  int32_t sizeof_hdr;
  std::memcpy(&sizeof_hdr, buf, 4);
  bool swap = false;
  if (sizeof_hdr != 348 && sizeof_hdr != 540) {
    swap = true;
    sizeof_hdr = Swap(sizeof_hdr, true);
  }
  if (sizeof_hdr == 348) {
    nifti_1_header n1;
    std::memcpy(&n1, buf, sizeof n1);
    const bool nifti = std::memcmp(n1.magic, "n+1", 4) == 0 || std::memcmp(n1.magic, "ni1", 4) == 0;
    if (!nifti && !pair) {
      return Corrupt(path + ": NIfTI-1 header has no 'n+1' magic (an ANALYZE 7.5 header is read as a .hdr with "
                            "its .img beside it)");
    }
    h->version = 1;
    h->analyze = !nifti;
    h->single_file = std::memcmp(n1.magic, "n+1", 4) == 0;
    for (int i = 0; i < 8; ++i) h->dim[i] = Swap(n1.dim[i], swap);
    h->datatype = Swap(n1.datatype, swap);
    h->bitpix = Swap(n1.bitpix, swap);
    h->vox_offset = static_cast<int64_t>(Swap(n1.vox_offset, swap));
  } else if (sizeof_hdr == 540) {
    if (got < 540) return Corrupt(path + ": NIfTI-2 header is truncated (" + std::to_string(got) + " of 540 bytes)");
    nifti_2_header n2;
    std::memcpy(&n2, buf, sizeof n2);
    if (std::memcmp(n2.magic, "n+2", 3) != 0 && std::memcmp(n2.magic, "ni2", 3) != 0) {
      return Corrupt(path + ": NIfTI-2 header has no 'n+2' magic");
    }
    h->version = 2;
    h->single_file = std::memcmp(n2.magic, "n+2", 3) == 0;
    for (int i = 0; i < 8; ++i) h->dim[i] = Swap(n2.dim[i], swap);
    h->datatype = Swap(n2.datatype, swap);
    h->bitpix = Swap(n2.bitpix, swap);
    h->vox_offset = Swap(n2.vox_offset, swap);
  } else {
    return Corrupt(path + ": not a NIfTI file (header size field is " + std::to_string(sizeof_hdr) +
                   ", expected 348 or 540)");
  }
  if (h->dim[0] < 1 || h->dim[0] > 7) {
    return Corrupt(path + ": dim[0] is " + std::to_string(h->dim[0]) + ", must be 1..7");
  }
  for (int i = 1; i <= h->dim[0]; ++i) {
    if (h->dim[i] < 1) {
      return Corrupt(path + ": dim[" + std::to_string(i) + "] is " + std::to_string(h->dim[i]) +
                     "; every size must be at least 1");
    }
  }
  return Status::Ok();
}

// The checks ReadNifti makes before libnifti reads the file: a regular file, its header, a
// supported datatype, at most 3 dimensions, sizes within bounds and (uncompressed single files)
// no shorter than the header says.
// `path` may name either file of a pair; *hdr is then its header (what libnifti is given) and
// *img its data file, else both are `path`.
Status CheckNifti(const std::string& path, HeaderFacts* h, io::Elem* elem, Dims* dims, uint64_t* payload,
                  std::string* hdr, std::string* img, int64_t* steps) {
  bool is_dir = false;  // libnifti and zlib open by name: a FIFO must not get that far
  SHASTRA_RETURN_IF_ERROR(io::CheckVolumePath(path, &is_dir));
  if (is_dir) return InvalidArgument(path + ": is a directory, expected a NIfTI file");
  const bool pair = IsPairName(path);
  *hdr = *img = path;
  if (pair) {
    SHASTRA_RETURN_IF_ERROR(PairFiles(path, hdr, img));
    for (const std::string* f : {hdr, img}) {
      SHASTRA_RETURN_IF_ERROR(io::CheckVolumePath(*f, &is_dir));
      if (is_dir) return InvalidArgument(*f + ": is a directory, expected a file of a .hdr/.img pair");
    }
  }
  SHASTRA_RETURN_IF_ERROR(ReadHeader(*hdr, h, pair));
  if (pair && h->single_file && !h->analyze) {
    return Corrupt(*hdr + ": its header says the data follow it in the same file ('n+1'/'n+2' magic), not in " +
                   *img + "; rename it .nii");
  }
  if (!NiftiElem(h->datatype, elem)) {
    return Unsupported(path + ": NIfTI datatype " + std::to_string(h->datatype) +
                       " is not supported; use an integer or float scalar type");
  }
  // dim[4] is time (fMRI runs, diffusion series, time-varying simulations): one step is read.
  // dim[5] and above are components (vectors, tensors) or more: refused.
  for (int i = 5; i <= h->dim[0]; ++i) {
    if (h->dim[i] > 1) {
      return Unsupported(path + ": has " + std::to_string(h->dim[0]) + " dimensions (dim[" + std::to_string(i) +
                         "] = " + std::to_string(h->dim[i]) +
                         ", vector or tensor components); extract one scalar volume first (e.g. fslsplit)");
    }
  }
  *steps = h->dim[0] >= 4 ? h->dim[4] : 1;
  *dims = Dims{h->dim[1], h->dim[0] >= 2 ? h->dim[2] : 1, h->dim[0] >= 3 ? h->dim[3] : 1};
  // Check the sizes without allocating: a short file whose header claims 4000^3 voxels must
  // fail as truncated below, not allocate 64 GB (or die of bad_alloc) here.
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(io::ModelType(*elem), *dims, path + ": dim"));
  *payload = static_cast<uint64_t>((*dims)[0]) * (*dims)[1] * (*dims)[2] * io::ElemSize(*elem);
  if (*steps > (int64_t{1} << 24) || *payload > (uint64_t{1} << 62) / static_cast<uint64_t>(*steps)) {
    return Corrupt(path + ": dim[4] is " + std::to_string(*steps) + " time steps, more than any file holds");
  }
  const uint64_t all = *payload * static_cast<uint64_t>(*steps);  // every time step's voxels
  if (!io::EndsWith(io::Lower(path), ".gz") && h->single_file) {
    uint64_t size = io::FileSize(path);
    if (size != UINT64_MAX && size < static_cast<uint64_t>(h->vox_offset) + all) {
      return Corrupt(path + ": file is truncated: " + std::to_string(size) + " bytes, the header needs " +
                     std::to_string(h->vox_offset + all) + " (vox_offset " + std::to_string(h->vox_offset) +
                     " + data" + (*steps > 1 ? " of " + std::to_string(*steps) + " time steps" : std::string()) + ")");
    }
  }
  if (pair && !io::EndsWith(io::Lower(*img), ".gz")) {
    // The data file's voxels start at vox_offset (0 in most pairs; a negative one, as libnifti
    // reads it, means they end the file).
    const uint64_t size = io::FileSize(*img);
    const uint64_t offset = h->vox_offset > 0 ? static_cast<uint64_t>(h->vox_offset) : 0;
    if (size != UINT64_MAX && size < offset + all) {
      return Corrupt(*img + ": data file is too short: " + std::to_string(size) + " bytes, its header " + *hdr +
                     " needs " + std::to_string(offset + all) + " (" + std::to_string((*dims)[0]) + "x" +
                     std::to_string((*dims)[1]) + "x" + std::to_string((*dims)[2]) + " " + io::ElemName(*elem) +
                     (*steps > 1 ? " x " + std::to_string(*steps) + " time steps" : std::string()) +
                     (offset ? " from byte " + std::to_string(offset) : "") + ")");
    }
  }
  return Status::Ok();
}

// Spacing (|pixdim|, 1 where unusable or for a single slice) and origin (the qform offset) as
// libnifti gives them.
void NiftiGeometry(const nifti_image* nim, const Dims& dims, Vec3d* spacing, Vec3d* origin) {
  *spacing = {std::fabs(nim->dx), std::fabs(nim->dy), std::fabs(nim->dz)};
  for (auto& s : *spacing) if (!(s > 0) || !std::isfinite(s)) s = 1;
  if (dims[2] == 1) (*spacing)[2] = 1;
  *origin = {nim->qoffset_x, nim->qoffset_y, nim->qoffset_z};
}

// The patient directions of the voxel axes: the sform's columns when sform_code says it is set,
// else the qform's, in NIfTI's RAS turned to LPS; false when neither is (ANALYZE, codes 0).
bool NiftiAxes(const nifti_image* nim, Axes* axes) {
  const nifti_dmat44* m = nim->sform_code > 0 ? &nim->sto_xyz : nim->qform_code > 0 ? &nim->qto_xyz : nullptr;
  if (!m) return false;
  Axes out{};
  for (int j = 0; j < 3; ++j) {
    const Vec3d ras{m->m[0][j], m->m[1][j], m->m[2][j]};
    const double n = std::sqrt(Dot(ras, ras));
    if (!(n > 0) || !std::isfinite(n)) return false;
    out[j] = {-ras[0] / n, -ras[1] / n, ras[2] / n};
  }
  *axes = out;
  return true;
}

// Whether scl_slope/scl_inter change the stored values.
bool NiftiScaled(const nifti_image* nim) {
  const double slope = nim->scl_slope, inter = nim->scl_inter;
  return std::isfinite(slope) && slope != 0 && !(slope == 1 && inter == 0);
}

// A nifti_image freed when it goes out of scope.
struct NiftiFree {
  nifti_image* p;
  ~NiftiFree() { nifti_image_free(p); }
};

// Whether the file's data are big-endian (libnifti's byteorder against the host's).
bool FileBigEndian(const nifti_image& nim) {
  return nim.byteorder == nifti_short_order() ? io::HostIsBigEndian() : !io::HostIsBigEndian();
}

// The `payload` bytes of voxels from the data file `img` (gzipped or not) as the header places
// them: from iname_offset, or (negative, uncompressed) ending the file.
Result<std::vector<uint8_t>> ReadNiftiData(const nifti_image& nim, const HeaderFacts& h, const std::string& img,
                                           uint64_t payload, int64_t time, int64_t steps) {
  const std::string what = h.single_file ? img : img + " (the data file of " + std::string(nim.fname ? nim.fname : "its header") + ")";
  int64_t offset = nim.iname_offset;
  const uint64_t all = payload * static_cast<uint64_t>(steps);
  if (offset < 0) {
    const uint64_t size = io::FileSize(img);
    if (size == UINT64_MAX || io::EndsWith(io::Lower(img), ".gz") || size < all) {
      return Corrupt(what + ": its header puts the data at the end of the file, which is shorter than them");
    }
    offset = static_cast<int64_t>(size - all);
  }
  offset += static_cast<int64_t>(payload) * time;  // the time step's volume
  // A gzipped file cannot hold more than about 1032 times its size: a header that claims more
  // is refused before its voxels are allocated (uncompressed files were checked against their size).
  const uint64_t size = io::FileSize(img);
  const bool gzipped = io::EndsWith(io::Lower(img), ".gz") || (h.single_file && h.gzipped);
  if (gzipped && size != UINT64_MAX && size * 1032 < static_cast<uint64_t>(offset) + payload) {
    return Corrupt(what + ": " + std::to_string(size) + " gzipped bytes cannot hold the " +
                   std::to_string(payload) + " bytes of voxels its header gives; the file is truncated or damaged");
  }
  std::vector<uint8_t> out;
  try {
    out.resize(payload);
  } catch (const std::bad_alloc&) {
    return TooLarge(what + ": cannot allocate " + std::to_string(payload >> 20) + " MiB for its voxels");
  }
  gzFile gz = gzopen(img.c_str(), "rb");
  if (!gz) return NotFound(what + ": cannot open (" + std::strerror(errno) + ")");
  gzbuffer(gz, 1 << 18);
  bool ok = gzseek(gz, static_cast<z_off_t>(offset), SEEK_SET) == static_cast<z_off_t>(offset);
  uint64_t got = 0;
  while (ok && got < payload) {
    const unsigned want = static_cast<unsigned>(std::min<uint64_t>(payload - got, 1u << 30));
    const int n = gzread(gz, out.data() + got, want);
    if (n <= 0) break;
    got += static_cast<uint64_t>(n);
  }
  int err = Z_OK;
  const char* msg = gzerror(gz, &err);
  const std::string zmsg = err != Z_OK && err != Z_STREAM_END && msg ? std::string(" (zlib: ") + msg + ")" : "";
  gzclose(gz);
  if (got < payload) {
    return Corrupt(what + ": truncated or damaged: " + std::to_string(got) + " of the " + std::to_string(payload) +
                   " bytes of voxels from byte " + std::to_string(offset) + zmsg);
  }
  return out;
}

}  // namespace

Result<Volume> ReadNifti(const std::string& path, int64_t time) {
  HeaderFacts h;
  io::Elem elem;
  Dims dims;
  uint64_t payload = 0;
  std::string hdr, img;
  int64_t steps = 1;
  SHASTRA_RETURN_IF_ERROR(CheckNifti(path, &h, &elem, &dims, &payload, &hdr, &img, &steps));
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, steps, time));

  std::lock_guard<std::mutex> lock(NiftiMutex());
  nifti_set_debug_level(0);
  // libnifti reads the header (geometry, scaling, byte order, where the data are); the data we
  // read ourselves: its buffer read turns NaN and infinite floats into 0 without a word.
  nifti_image* nim = nifti_image_read(hdr.c_str(), 0);
  if (!nim) return Corrupt(hdr + ": libnifti could not read the header; the file is damaged");
  NiftiFree guard{nim};
  auto bytes = ReadNiftiData(*nim, h, img, payload, time, steps);
  if (!bytes.ok()) return bytes.status();
  Vec3d spacing, origin;
  NiftiGeometry(nim, dims, &spacing, &origin);

  const double slope = nim->scl_slope, inter = nim->scl_inter;
  const bool scaled = NiftiScaled(nim);
  auto raw = MakeVolume(io::ModelType(elem), dims, spacing, path + ": dim");
  if (!raw.ok()) return raw.status();
  io::Convert(bytes->data(), elem, FileBigEndian(*nim), &raw.value());
  raw->origin = origin;
  raw->time_steps = steps, raw->time_index = time;
  raw->oriented = NiftiAxes(nim, &raw->axes);
  if (h.analyze) {
    raw->notes.push_back(hdr + ": an ANALYZE 7.5 header (no NIfTI magic): read as libnifti reads it, with no "
                               "orientation and the voxel sizes of pixdim");
  }
  if (!scaled) return raw;

  // Apply scl_slope/scl_inter. Keep an integer type when the scaled values are whole numbers
  // that fit (CT stored as u16 with inter -1024 becomes i16 HU); otherwise f32.
  double lo, hi;
  ComputeRange(raw.value(), &lo, &hi);
  double a = lo * slope + inter, b = hi * slope + inter;
  double smin = std::min(a, b), smax = std::max(a, b);
  const bool integral = raw->type != ScalarType::kF32 && slope == std::floor(slope) && inter == std::floor(inter);
  ScalarType out_type = ScalarType::kF32;
  if (integral && smin >= 0 && smax <= 65535) out_type = ScalarType::kU16;
  if (integral && smin >= -32768 && smax <= 32767) out_type = ScalarType::kI16;
  if (integral && smin >= 0 && smax <= 255 && raw->type == ScalarType::kU8) out_type = ScalarType::kU8;
  auto out = MakeVolume(out_type, dims, spacing, path + ": dim");
  if (!out.ok()) return out.status();
  out->origin = raw->origin;
  out->notes = raw->notes;
  out->time_steps = raw->time_steps, out->time_index = raw->time_index;
  out->axes = raw->axes, out->oriented = raw->oriented;
  const uint64_t n = out->voxel_count();
  for (uint64_t i = 0; i < n; ++i) {
    double v = raw->value(i) * slope + inter;
    switch (out_type) {
      case ScalarType::kU8: out->data[i] = static_cast<uint8_t>(std::lround(v)); break;
      case ScalarType::kU16: out->as<uint16_t>()[i] = static_cast<uint16_t>(std::lround(v)); break;
      case ScalarType::kI16: out->as<int16_t>()[i] = static_cast<int16_t>(std::lround(v)); break;
      case ScalarType::kF32: out->as<float>()[i] = static_cast<float>(v); break;
    }
  }
  return out;
}

Status io::LocateNifti(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout) {
  HeaderFacts h;
  io::Elem elem;
  Dims dims;
  uint64_t payload = 0;
  std::string hdr, img;
  int64_t steps = 1;
  SHASTRA_RETURN_IF_ERROR(CheckNifti(path, &h, &elem, &dims, &payload, &hdr, &img, &steps));
  SHASTRA_RETURN_IF_ERROR(io::CheckTime(path, steps, time));
  if (io::EndsWith(io::Lower(path), ".gz") || h.gzipped) return NotMappable(path, "its data is gzip-compressed");
  if (io::EndsWith(io::Lower(img), ".gz")) return NotMappable(path, "its data file " + img + " is gzip-compressed");
  if (!io::IsModelElem(elem)) {
    return NotMappable(path, std::string("its datatype ") + io::ElemName(elem) + " is converted to " +
                                 ScalarTypeName(io::ModelType(elem)) + " on read");
  }
  // The header as libnifti reads it for ReadNifti, without the data.
  std::lock_guard<std::mutex> lock(NiftiMutex());
  nifti_set_debug_level(0);
  nifti_image* nim = nifti_image_read(hdr.c_str(), 0);
  if (!nim) return Corrupt(hdr + ": libnifti could not read the header; the file is damaged");
  NiftiFree guard{nim};
  if (NiftiScaled(nim)) {
    char scaling[96];
    std::snprintf(scaling, sizeof scaling, "scl_slope %g, scl_inter %g", nim->scl_slope, nim->scl_inter);
    return NotMappable(path, std::string("its values are scaled on read (") + scaling + ")");
  }
  const uint64_t size = io::FileSize(img);  // (the data file: `path` itself unless a pair)
  if (size == UINT64_MAX) return IoError(img + ": cannot examine the file");
  // As libnifti reads: a negative offset means the data (every time step's) end the file; then
  // the time step's volume.
  const uint64_t all = payload * static_cast<uint64_t>(steps);
  const uint64_t offset = (nim->iname_offset >= 0 ? static_cast<uint64_t>(nim->iname_offset)
                           : size >= all          ? size - all
                                                  : 0) +
                          payload * static_cast<uint64_t>(time);
  if (size < offset + payload) {
    return Corrupt(img + ": file is truncated: " + std::to_string(size) + " bytes, the header needs " +
                   std::to_string(offset + payload) + " (vox_offset " + std::to_string(offset) + " + data)");
  }
  Vec3d spacing, origin;
  NiftiGeometry(nim, dims, &spacing, &origin);
  auto geo = io::MakeGeometry(io::ModelType(elem), dims, spacing, path + ": dim");
  if (!geo.ok()) return geo.status();
  *geometry = std::move(geo.value());
  geometry->origin = origin;
  geometry->time_steps = steps, geometry->time_index = time;
  geometry->oriented = NiftiAxes(nim, &geometry->axes);
  layout->path = img;
  layout->file_size = size;
  layout->offset = offset;
  // byteorder is the file's, in the library's terms for byte orders (nifti_short_order: the host's).
  layout->big_endian = nim->byteorder == nifti_short_order() ? io::HostIsBigEndian() : !io::HostIsBigEndian();
  return Status::Ok();
}

}  // namespace shastra
