// volume/volume.h — the application engine's core: the volume model and its files.
//
// Open this header first for anything about voxels. It offers:
//   * Volume: a dense 3D grid of u8/u16/i16/f32 scalars with anisotropic spacing and an origin;
//   * ReadVolume / WriteNrrd: every supported file format, with errors that name the file and
//     the field that was wrong (never a crash, never a silently wrong volume);
//   * MakePhantom: deterministic generated test volumes (Shepp–Logan head, Marschner–Lobb, spheres);
//   * Histogram and value statistics for `shastra info`.
// The transfer function, camera and ray caster are in volume/render.h; cross sections and
// isosurfaces in volume/extract.h.
//
// Thread safety: a const Volume may be read from any number of threads. Nothing here keeps global
// state except libnifti's own, which is called under an internal lock. GDCM (DICOM pixel
// decoding) runs in a helper process of the same binary, started per read, because Debian's GDCM
// aborts the process on damaged files; a crash there becomes a kCorrupt error here.
#ifndef SHASTRA_VOLUME_VOLUME_H_
#define SHASTRA_VOLUME_VOLUME_H_

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"

namespace shastra {

enum class ScalarType : uint8_t { kU8 = 0, kU16 = 1, kI16 = 2, kF32 = 3 };

const char* ScalarTypeName(ScalarType type);  // "u8", "u16", "i16", "f32"
size_t ScalarSize(ScalarType type);
// Accepts "u8", "u16", "i16", "f32" (and the synonyms uint8, uint16, int16, float).
bool ParseScalarType(std::string_view text, ScalarType* type);

// Largest volume we agree to allocate (bytes); readers check this before allocating.
constexpr uint64_t kMaxVolumeBytes = uint64_t{1} << 36;  // 64 GiB

using Dims = std::array<int64_t, 3>;
using Vec3d = std::array<double, 3>;

inline double Dot(const Vec3d& a, const Vec3d& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
inline Vec3d Cross(const Vec3d& a, const Vec3d& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
inline Vec3d Scale(const Vec3d& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
inline Vec3d Sub(const Vec3d& a, const Vec3d& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
// Unit length; a zero vector stays zero.
inline Vec3d Normalize(const Vec3d& a) {
  const double n = std::sqrt(Dot(a, a));
  return n > 0 ? Vec3d{a[0] / n, a[1] / n, a[2] / n} : a;
}

// ---- Patient orientation ------------------------------------------------------------------------
//
// Patient space is LPS, as DICOM, ITK and NRRD's left-posterior-superior have it: +x toward the
// patient's left, +y toward posterior, +z toward superior (head). A volume's `axes` are the unit
// directions, in that space, of its voxel axes x, y, z. A file that gives none (raw bricks, VTK,
// ANALYZE, NRRD without a patient `space`, the phantoms) is assumed to lie as DICOM's natural
// layout does: the identity, "LPS" (x toward left, y toward posterior, z toward superior);
// --orient CODE says otherwise.
using Axes = std::array<Vec3d, 3>;
inline constexpr Axes kLpsAxes{{{1, 0, 0}, {0, 1, 0}, {0, 0, 1}}};
// Three letters, the patient direction each voxel axis points toward (its largest component):
// L/R, P/A, S/I. "LPS" for kLpsAxes; "LPI" for CThead (z runs from the vertex down).
std::string OrientationCode(const Axes& axes);
// The plane of the slices across z: "axial", "coronal" or "sagittal" (z within 20 degrees of
// superior/inferior, anterior/posterior or left/right), else "oblique".
std::string SlicePlane(const Axes& axes);
// "LPS", "ras", "LAI", ...: one letter of each pair L/R, A/P, S/I in any order, any case.
// Errors name the code and what a code is.
Result<Axes> ParseOrientation(std::string_view code);

struct Volume {
  ScalarType type = ScalarType::kU8;
  Dims dims{0, 0, 0};         // x, y, z; voxel (x,y,z) is data[(z*dims[1] + y)*dims[0] + x]
  Vec3d spacing{1, 1, 1};     // millimetres (or the file's unit) between voxel centres
  Vec3d origin{0, 0, 0};      // position of voxel (0,0,0); kept for writers, not used to render
  std::vector<uint8_t> data;  // native byte order, ScalarSize(type) bytes per voxel
  // What the reader changed to make the file a volume (DICOM: slices resampled to even spacing,
  // a gantry tilt corrected, MONOCHROME1 inverted), one sentence each; tools print them.
  std::vector<std::string> notes;
  // The patient directions of the voxel axes (above), and whether the file (or --orient) gave
  // them; false: the LPS assumption.
  Axes axes = kLpsAxes;
  bool oriented = false;
  // A file of several volumes in time (NIfTI dim[4], NRRD dimension 4, MetaImage NDims 4, a DICOM
  // time series): how
  // many, and which one this is.
  int64_t time_steps = 1, time_index = 0;

  uint64_t voxel_count() const {
    return static_cast<uint64_t>(dims[0]) * static_cast<uint64_t>(dims[1]) *
           static_cast<uint64_t>(dims[2]);
  }
  template <typename T>
  const T* as() const { return reinterpret_cast<const T*>(data.data()); }
  template <typename T>
  T* as() { return reinterpret_cast<T*>(data.data()); }
  // Slow, bounds-unchecked accessor for tools and tests; the renderer uses typed loops.
  double value(int64_t x, int64_t y, int64_t z) const;
  double value(uint64_t index) const;
};

// A volume's voxels where they lie (a Volume's own, or a mapped file's, volume/mapped.h): its
// type, size and spacing and a pointer to voxel_count() * ScalarSize(type) bytes, x fastest, in
// the host's byte order unless `swapped`.
struct VoxelView {
  ScalarType type = ScalarType::kU8;
  Dims dims{0, 0, 0};
  Vec3d spacing{1, 1, 1};
  const uint8_t* data = nullptr;
  bool swapped = false;
  uint64_t voxel_count() const {
    return static_cast<uint64_t>(dims[0]) * static_cast<uint64_t>(dims[1]) * static_cast<uint64_t>(dims[2]);
  }
};
inline VoxelView ViewOf(const Volume& v) { return {v.type, v.dims, v.spacing, v.data.data(), false}; }
// Swaps the bytes of each of the `count` values of `type` at `data` in place.
void SwapBytes(ScalarType type, uint8_t* data, uint64_t count);

// Checks dims (each >= 1, product and byte size within kMaxVolumeBytes) without allocating:
// readers call it before they trust a header's sizes. `what` names the source in the error.
Status CheckVolumeSize(ScalarType type, const Dims& dims, std::string_view what);
// Checks dims (each >= 1, product and byte size within kMaxVolumeBytes) and allocates a zeroed
// volume. `what` names the source in the error, e.g. "head.nrrd: sizes".
Result<Volume> MakeVolume(ScalarType type, const Dims& dims, const Vec3d& spacing,
                          std::string_view what);

// Over the finite voxels: NaN and infinite ones (float volumes) are counted apart and left out of
// the range, mean, zero fraction and histogram.
struct ValueStats {
  double min = 0, max = 0;
  double mean = 0;
  double zero_fraction = 0;       // voxels exactly 0, of the finite ones
  std::vector<uint64_t> histogram;  // `bins` equal bins over [min, max]
  uint64_t nan = 0, pos_inf = 0, neg_inf = 0;
  uint64_t non_finite() const { return nan + pos_inf + neg_inf; }
};
ValueStats ComputeStats(const Volume& volume, int bins);
// Min and max only (one pass); cheaper than ComputeStats. Of the finite voxels (0, 0 when none is).
void ComputeRange(const Volume& volume, double* min, double* max);
// The same over voxels where they lie, on up to `threads` threads (the same result).
void ComputeRange(const VoxelView& voxels, double* min, double* max, int threads = 1);

// ---- Files -------------------------------------------------------------------------------------

// A headerless brick described on the command line: "512x512x113:u16:be".
struct RawLayout {
  Dims dims{0, 0, 0};
  ScalarType type = ScalarType::kU16;
  bool big_endian = false;
  uint64_t header_bytes = 0;  // bytes to skip at the start of the file
};
// Parses "WxHxD:TYPE[:le|:be]" (endian defaults to le). Error names the part that is wrong.
Result<RawLayout> ParseRawLayout(std::string_view text);
// Parses "sx,sy,sz" (all > 0).
Result<Vec3d> ParseSpacing(std::string_view text);

struct ReadOptions {
  bool raw = false;        // treat the file as a raw brick with `raw_layout`
  RawLayout raw_layout;
  bool has_spacing = false;  // override the file's spacing
  Vec3d spacing{1, 1, 1};
  // DICOM: unevenly spaced or tilted slices are resampled to a regular grid (a note says so);
  // false refuses them instead (--no-resample).
  bool resample = true;
  // VTK XML image data (.vti): the point data array of this name (--array), else the one its
  // Scalars attribute names, else the first with one component.
  std::string array;
  // --orient: the voxel axes' patient directions, whatever the file says ("" keeps the file's).
  std::string orient;
  // --remove-table: RemoveTable after reading (the voxels change: never mapped).
  bool remove_table = false;
  // A file of several time steps (4D NIfTI, NRRD, MetaImage): the one to read (--time; 0 is the
  // first). Only that step's voxels are read (or mapped).
  int64_t time = 0;
};

// A CT's largest connected body alone: tissue above -400 HU (stored values taken as HU + 1024
// when the data has no negative values), eroded 3 mm to cut thin contacts (a head resting on its
// holder), its largest 6-connected part grown back within that tissue; every other voxel above
// -400 HU (the table, the head holder, cables) becomes the volume's lowest value. *note says what
// was kept and removed.
Status RemoveTable(Volume* volume, std::string* note);

// Reads a volume, choosing the format by name: *.nii, *.nii.gz, *.hdr/*.img (NIfTI-1/2, ANALYZE),
// *.nrrd, *.nhdr (NRRD), *.mhd, *.mha (MetaImage), *.vtk, *.vti (VTK), a directory (DICOM series),
// or a raw brick when options.raw.
// Errors are kNotFound (missing file / data file), kCorrupt (truncated, inconsistent sizes,
// malformed header), kUnsupported (type, encoding, dimension), kTooLarge (dims overflow).
Result<Volume> ReadVolume(const std::string& path, const ReadOptions& options = {});

// The individual readers, for tests and for callers that know the format.
Result<Volume> ReadNrrd(const std::string& path, int64_t time = 0);
Result<Volume> ReadNifti(const std::string& path, int64_t time = 0);
Result<Volume> ReadMetaImage(const std::string& path, int64_t time = 0);
// VTK legacy (.vtk): STRUCTURED_POINTS, ASCII or BINARY; the first one-component point SCALARS.
Result<Volume> ReadVtk(const std::string& path);
// VTK XML ImageData (.vti): ascii, base64 or appended (raw or base64) arrays, zlib-compressed or
// not; `array` as ReadOptions::array.
Result<Volume> ReadVti(const std::string& path, const std::string& array = "");
Result<Volume> ReadRaw(const std::string& path, const RawLayout& layout);
// A time series (the same number of images at every position, told apart by a temporal tag):
// the images of step `time` alone.
Result<Volume> ReadDicomSeries(const std::string& directory, bool resample = true, int64_t time = 0);
// The helper process ReadDicomSeries decodes pixels in (GDCM never runs in the caller's process):
// the same binary started as `BINARY dicom-worker` with its socket on fd 3. Every main() of a
// binary that reads DICOM dispatches that first argument here (shastra's tool table hides the
// row; tests/main.cc does the same). Refuses to run (exit 2) when not started so.
int RunDicomWorker(int argc, char** argv);

// Writes NRRD with an attached header (".nrrd") or a detached one (".nhdr" + "<base>.raw[.gz]").
// gzip selects the gzip encoding; raw data (uncompressed, in the host's byte order) can be mapped
// as it lies. The file round-trips through ReadNrrd exactly. Each file is written beside itself
// and renamed into place, so a failed write leaves any old file as it was. `progress`, when
// given, is called as the data is written: bytes done, bytes in all.
using WriteProgress = std::function<void(uint64_t done, uint64_t total)>;
Status WriteNrrd(const Volume& volume, const std::string& path, bool gzip = true, const WriteProgress& progress = {});

// ---- Generated volumes -------------------------------------------------------------------------

enum class PhantomKind { kSheppLogan, kMarschnerLobb, kSpheres };
bool ParsePhantomKind(std::string_view text, PhantomKind* kind);
// Deterministic for given arguments on every machine. Values:
//   shepp-logan: CT-like, air/background 0, soft tissue ~1000, bone 2000-3000 (u8: scaled to 0..255);
//   marschner-lobb: the standard test signal in [0,1], scaled to the type's range for integers;
//   spheres: a few nested and separate spheres of distinct values on a zero background.
// f32 keeps the natural units (shepp-logan 0..3000, marschner-lobb 0..1).
Result<Volume> MakePhantom(PhantomKind kind, const Dims& dims, ScalarType type);

}  // namespace shastra

#endif  // SHASTRA_VOLUME_VOLUME_H_
