// volume/extract.h — the two ways of viewing a volume besides ray casting (paper §1): cross
// sections and isosurfaces.
//
//   * ExtractSlice cuts a plane (axis-aligned or oblique) out of a Volume and resamples it onto
//     square pixels in millimetres, so anisotropic voxels look right; ApplyWindow turns the float
//     values into an RGBA8 xs::Canvas with a window/level and a colour map.
//   * ExtractIsosurface runs marching cubes and returns an indexed, closed (away from the volume's
//     faces), consistently oriented 2-manifold Mesh; WriteMesh / ReadMesh store it as PLY, OBJ or STL.
//
// Coordinates. "Voxel index coordinates" put voxel (i,j,k)'s centre at (i,j,k). Millimetres are
// index × spacing, per axis; Volume::origin is not added (the ray caster ignores it too).
//
// Ownership and thread safety: every function takes a const Volume& that must stay alive and
// unchanged for the duration of the call, returns plain values that own their memory, and keeps
// no global state apart from the marching-cubes case table, which is built once on first use
// (thread-safe static initialisation) and never changes. Any number of threads may call any of
// these functions at once. ExtractIsosurface starts worker threads of its own and joins them all
// before it returns; nothing outlives the call.
#ifndef SHASTRA_VOLUME_EXTRACT_H_
#define SHASTRA_VOLUME_EXTRACT_H_

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra {

// ---- Cross sections ----------------------------------------------------------------------------

struct SliceSpec {
  // Axis-aligned (oblique == false): the plane index[axis] == index.
  //   axis 2 (z): columns run along +x, rows along +y;
  //   axis 1 (y): columns +x, rows +z;   axis 0 (x): columns +y, rows +z.
  // Oblique: the plane normal · p == d, p in voxel index coordinates. Its columns and rows follow
  // the same two axes as the axis-aligned slice whose axis is nearest the normal, projected into
  // the plane, so a plane 0,0,1,k gives exactly the z slice k.
  bool oblique = false;
  int axis = 2;          // 0 = x, 1 = y, 2 = z
  int64_t index = -1;    // -1: the middle slice, dims[axis] / 2
  Vec3d normal{0, 0, 1}; // need not be unit length; must not be zero
  double d = 0;
  // 0 x 0: the natural size (one pixel per smallest spacing). Otherwise the slice is scaled to
  // fit inside width x height with square pixels kept, centred; the margin is outside (NaN).
  int width = 0, height = 0;
};

// Largest slice image ExtractSlice makes (pixels per side); bigger requests are kTooLarge.
constexpr int kMaxSliceSide = 16384;

struct SliceImage {
  int width = 0, height = 0;
  // width * height samples, row 0 at the top; NaN where the pixel lies outside the volume.
  std::vector<float> values;
  // Per pixel, 1 where it lies inside the volume but its value is not finite (NaN or infinite
  // voxels there); empty when there is none. ApplyWindow draws those in kNonFiniteColour.
  std::vector<uint8_t> non_finite;
  double pixel_mm = 1;  // edge of one (square) pixel in millimetres
  // Where pixel (c, r)'s centre is, in voxel index coordinates: origin + c * du + r * dv.
  Vec3d origin{0, 0, 0}, du{1, 0, 0}, dv{0, 1, 0};

  float at(int c, int r) const { return values[static_cast<size_t>(r) * width + c]; }
};

// Samples the plane with trilinear interpolation over the volume's cells (voxel i covers
// [i - 0.5, i + 0.5]; beyond the outermost voxel centres the edge value is held). The region
// sampled is the bounding rectangle, in the plane, of the polygon where the plane cuts the
// volume; the natural size is that rectangle divided into pixels of the smallest spacing.
// An axis slice of an isotropic volume returns the voxel values exactly.
// Errors: kInvalidArgument (axis not 0..2, index out of range, zero normal, a plane that misses
// the volume: the message gives the valid range of d), kTooLarge (a side above kMaxSliceSide).
Result<SliceImage> ExtractSlice(const Volume& volume, const SliceSpec& spec);

// How a reader of scans expects a cross section, by the plane it is nearest in the patient
// (`axes`: the voxel axes' patient directions, volume/volume.h): radiological (the default) puts
// the patient's right on the image's left; axial slices have anterior up, coronal and sagittal
// slices superior up, sagittal ones anterior on the left. Neurological puts the patient's right
// on the right (axial and coronal). The image is transposed and flipped into that layout (its
// origin, du and dv with it, so pixel centres stay where they are). Returns the plane's name:
// "axial", "coronal" or "sagittal" (nearest, for an oblique plane).
std::string ToReadingConvention(const Volume& volume, const Axes& axes, bool neurological, SliceImage* image);
// The voxel axis (0..2) whose slices are nearest the plane `section` ("axial", "coronal" or
// "sagittal"), by `axes`; -1 for another word.
int SectionAxis(const Axes& axes, std::string_view section);

enum class Colormap { kGrey, kHot, kBone, kCool };
// "grey" (also "gray"), "hot", "bone", "cool".
bool ParseColormap(std::string_view text, Colormap* map);
const char* ColormapName(Colormap map);
// t in [0, 1] (clamped) to RGB: grey black→white; hot black→red→yellow→white; bone a blue-tinted
// grey (7/8 grey + 1/8 reversed hot); cool cyan→magenta.
std::array<uint8_t, 3> MapColor(Colormap map, double t);

// A window of `width` values centred on `level`: level - width/2 maps to 0, level + width/2 to 1.
struct Window {
  double level = 0;
  double width = 1;  // > 0
};
// The volume's whole value range (width 1 when the volume is constant).
Window FullRangeWindow(const Volume& volume);
// From the lo..hi percentiles of the slice's finite values (default 1st..99th).
Window PercentileWindow(const SliceImage& slice, double lo_percent = 1, double hi_percent = 99);
// The radiologists' windows, in Hounsfield units (width/level): brain 80/40, subdural 200/75,
// stroke 40/40, bone 2800/600, soft (tissue) 400/40, lung 1500/-600; moved by `hu_offset` into
// the stored values (1024 for a CT stored as HU + 1024). The names, "brain, subdural, ...", for
// errors: kWindowPresets.
inline constexpr const char* kWindowPresets = "brain, subdural, stroke, bone, soft or lung";
bool WindowPreset(std::string_view name, double hu_offset, Window* window);
// Whether the volume is a CT and how its values are stored: 0 when in Hounsfield units (values
// below -200), 1024 when as HU + 1024 (no negative values, air at the bottom, much of the rest
// within 100 HU of water and little between, as CThead), -1 for other data (an MRI's tissue
// spreads over the range).
double CtOffset(const Volume& volume);
// A CT (CtOffset) gets the brain window when its body (voxels above -400 HU) fits in 30 cm every
// way, as a head does, else soft tissue; returns which ("" and nothing set for other data, whose
// window stays the caller's).
std::string DefaultCtWindow(const Volume& volume, Window* window);
// t = (v - (level - width/2)) / width clamped to [0, 1]; byte = round(255 t). Returns 0..255.
uint8_t WindowByte(const Window& window, double value);
// The slice as an RGBA8 canvas (no depth plane): pixels outside the volume black and transparent,
// those whose value is not finite kNonFiniteColour, the others opaque.
// Pixels whose value is not finite (NaN or infinite voxels): magenta, opaque, a colour no window
// or colour map gives a value (pixels outside the volume are transparent).
inline constexpr uint8_t kNonFiniteColour[3] = {255, 0, 255};
xs::Canvas ApplyWindow(const SliceImage& slice, const Window& window, Colormap map);

// ---- Isosurfaces -------------------------------------------------------------------------------

// An indexed triangle mesh, kept simple so the GUI can hand it to GL as it is.
struct Mesh {
  std::vector<float> positions;   // x, y, z per vertex, millimetres
  std::vector<float> normals;     // unit nx, ny, nz per vertex (empty only for a mesh read from STL)
  std::vector<uint32_t> indices;  // three per triangle

  size_t vertex_count() const { return positions.size() / 3; }
  size_t triangle_count() const { return indices.size() / 3; }
};

struct IsoOptions {
  int threads = 0;  // worker threads; 0 = one per hardware thread
};

// Marching cubes at `iso`. The surface bounds the region where value >= iso (bone in a CT);
// normals (the negated central-difference gradient, interpolated along the cube edge) and the
// triangle winding (counter-clockwise seen from outside) both point towards lower values.
// Each vertex lies on one cube edge and is shared by every triangle that uses that edge (except
// for a few at the centre of a cube, where an ambiguous case's contour loop needs one). A face
// whose corners alternate inside/outside is resolved by the asymptotic decider, which depends
// only on that face's four values, so the two cubes sharing it agree: the mesh has no holes, and
// every mesh edge is shared by exactly two triangles, except edges on the volume's outer faces.
// The result depends only on the volume and iso (not on the thread count).
// Errors: kTooLarge when the mesh would need more than 2^31 vertices; kInvalidArgument when
// volume.data is smaller than dims and type need.
Result<Mesh> ExtractIsosurface(const Volume& volume, double iso, const IsoOptions& options = {});

enum class MeshFormat {
  kPly,  // binary_little_endian PLY 1.0: float x y z nx ny nz; faces as list uchar uint
  kObj,  // ASCII Wavefront OBJ: v, vn (same numbering as v), f a//a b//b c//c
  kStl,  // binary STL: facet normals from the triangle, no shared vertices
};
// By extension, case-insensitive: .ply, .obj, .stl. False for anything else.
bool MeshFormatForPath(const std::string& path, MeshFormat* format);
const char* MeshFormatName(MeshFormat format);  // "binary PLY", "OBJ", "binary STL"

// Writes the mesh in the format its extension names. Errors: kInvalidArgument (unknown
// extension), kIoError (cannot create or write the file).
Status WriteMesh(const Mesh& mesh, const std::string& path);
// Reads what WriteMesh writes (and other files of the same kinds: binary little-endian PLY with
// float vertex properties and triangle faces, OBJ with v/vn/f, binary STL). STL positions are
// welded where they are bit-identical, and STL gives no normals. Every count is checked against
// the file's size before anything is allocated. Errors: kNotFound, kCorrupt (names the file and
// the line or field), kUnsupported (ASCII PLY or STL, polygons that are not triangles in PLY).
Result<Mesh> ReadMesh(const std::string& path);

}  // namespace shastra

#endif  // SHASTRA_VOLUME_EXTRACT_H_
