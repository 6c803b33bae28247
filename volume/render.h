// volume/render.h — transfer functions, cameras and the ray caster (paper §2.1).
//
// The pipeline for one image:
//   1. ResolveTransferFunction(): a preset name or a file becomes absolute control points.
//   2. Renderer::Create(brick, settings): builds the opacity/colour table (corrected for the
//      sample distance), the min/max block grid for empty-space skipping and, for trilinear
//      sampling, the gradient records (GradientVolume). Cheap for the next frame of the same
//      brick: pass the grid, the records and the previous frame's renderer.
//   3. Renderer::Cast(rect): casts the rays of any rectangle of the image — front to back, early
//      termination, depth and value of the termination point per pixel. The result for a pixel
//      depends only on the pixel, the view and the voxels it samples: never on the rectangle, on
//      the thread count, or on which server cast it. This is what the distributed renderer
//      relies on (image cells rendered elsewhere are byte-identical to the local render).
//   4. ShadeZBuffer() (the paper's method: normals from the depth image of neighbouring pixels)
//      and Composite() over the background give the final RGBA8 pixels.
// RenderImage() and RenderRegion() run the whole pipeline.
//
// Thread safety: a Renderer is immutable after Create and may Cast from many threads; Cast with
// threads > 1 runs its own pool for the duration of the call.
#ifndef SHASTRA_VOLUME_RENDER_H_
#define SHASTRA_VOLUME_RENDER_H_

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "base/zeroed.h"
#include "volume/volume.h"

namespace shastra {
class BrickedRecords;  // volume/bricked_records.h
}  // namespace shastra

namespace shastra {

// ---- Transfer functions --------------------------------------------------------------------------

// Piecewise-linear opacity and colour over the scalar value. Opacity is "per voxel length": the
// opacity a sample contributes when samples are one (smallest) voxel spacing apart; the renderer
// corrects it for the actual step: a' = 1 - (1 - a)^(step / spacing).
struct TransferFunction {
  struct OpacityPoint {
    double value;
    double alpha;
    bool operator==(const OpacityPoint&) const = default;
  };
  struct ColorPoint {
    double value;
    double r, g, b;
    bool operator==(const ColorPoint&) const = default;
  };
  std::vector<OpacityPoint> opacity;  // sorted by value, at least one point
  std::vector<ColorPoint> color;      // sorted by value, at least one point
  std::string name;                   // preset name or file, for messages
  bool operator==(const TransferFunction&) const = default;

  double Alpha(double v) const;
  std::array<double, 3> Color(double v) const;

  // Alpha and Color at nondecreasing values, each in amortised constant time (a table's entries):
  // the same doubles as Alpha(v) and Color(v), bit for bit. Holds a reference to the function.
  class Sweep {
   public:
    explicit Sweep(const TransferFunction& tf) : tf_(tf) {}
    double Alpha(double v);
    std::array<double, 3> Color(double v);

   private:
    const TransferFunction& tf_;
    size_t o_ = 0, c_ = 0;  // the first opacity / colour point above the last value asked
  };
};

// The named presets: "ct-bone", "ct-skin", "ct-soft", "mri-head", "grey".
std::vector<std::string> TransferFunctionPresets();

// Resolves a preset name or a transfer-function file (see man shastra-render: lines
// "opacity VALUE ALPHA", "color VALUE R G B", '#' comments; values in data units, or in percent
// of the data range when the file says "units percent") against a volume's value range.
// CT presets are defined in Hounsfield units: a volume whose minimum is below -200 is taken as
// HU; otherwise as HU + 1024 (the unsigned CT convention; CThead, the Shepp-Logan phantom), unless
// hu_offset is given explicitly (then value = HU + hu_offset).
struct TfContext {
  double data_min = 0, data_max = 1;
  bool has_hu_offset = false;
  double hu_offset = 0;
};
Result<TransferFunction> ResolveTransferFunction(const std::string& name_or_file, const TfContext& ctx);
// The HU offset the CT presets use for ctx (the rule above).
double HuOffset(const TfContext& ctx);
Result<TransferFunction> ParseTransferFunction(const std::string& text, const std::string& what,
                                               const TfContext& ctx);

// ---- View ------------------------------------------------------------------------------------------

enum class Projection : uint8_t { kPerspective = 0, kOrthographic = 1 };
enum class Sampler : uint8_t { kNearest = 0, kTrilinear = 1 };
enum class Shading : uint8_t { kNone = 0, kZBuffer = 1, kGradient = 2 };

const char* SamplerName(Sampler s);
const char* ShadingName(Shading s);
bool ParseSampler(std::string_view text, Sampler* s);
bool ParseShading(std::string_view text, Shading* s);

using Vec3 = std::array<double, 3>;

// The orbit camera looks at the volume's centre. With azimuth = elevation = roll = 0 the eye is
// on the -y side of the volume looking towards +y, with +z up on the screen and +x to the right.
// Azimuth turns about z, elevation lifts the eye towards +z, roll turns the image about the view
// direction, zoom > 1 magnifies. With explicit eye/at/up (world millimetres, volume centre at 0)
// the orbit angles are ignored.
struct Camera {
  Projection projection = Projection::kPerspective;
  double azimuth = 0, elevation = 0, roll = 0;  // degrees
  double zoom = 1;
  double fov = 30;  // vertical field of view in degrees (perspective)
  bool explicit_eye = false;
  Vec3 eye{0, 0, 0}, at{0, 0, 0}, up{0, 0, 1};
  // The orbit's frame, for a named anatomical view of an oriented volume (AnatomicalFrame):
  // the direction from the centre to the eye at azimuth 0 and elevation 0, and the axis that
  // azimuth turns about and elevation rises toward, in world space. Unframed: -y and +z. Not on
  // the wire: ResolveFrame makes a framed camera an explicit one, on client and server alike.
  bool framed = false;
  Vec3 frame_back{0, -1, 0}, frame_up{0, 0, 1};
  // The voxel grid is the patient's mirror image (its axes' patient directions are left-handed,
  // e.g. LPI or LAS): the image as rendered must be flipped left to right (MirrorImage) to show
  // the patient as seen. Not on the wire; the renderer ignores it; its callers flip.
  bool mirrored = false;
  bool operator==(const Camera&) const = default;
};

// A cutaway removes part of the volume from rendering: a box removes its inside; a plane
// removes the points p with n·p > d (its positive side). Coordinates are voxel indices.
struct Cutaway {
  enum class Kind : uint8_t { kPlane = 0, kBox = 1 } kind = Kind::kPlane;
  std::array<double, 6> v{};  // plane: nx ny nz d; box: x0 y0 z0 x1 y1 z1
  // Inline: the caster asks for every sample of a ray that a cutaway may touch.
  bool Removes(double x, double y, double z) const {
    if (kind == Kind::kPlane) return v[0] * x + v[1] * y + v[2] * z > v[3];
    return x >= v[0] && x <= v[3] && y >= v[1] && y <= v[4] && z >= v[2] && z <= v[5];
  }
  // True when Removes is false for every point of the box between `a` and `b` (x, y, z: lanes
  // 0..2) as the caster computes its samples' positions; false when it may be true for one. A box
  // beside it on one axis misses it; a plane misses it when both corners are clearly on its kept
  // side (a margin covers the rounding of n·p).
  template <typename P>
  bool Misses(const P& a, const P& b) const {
    if (kind == Kind::kBox) {
      for (int k = 0; k < 3; ++k) {
        const double lo = std::min<double>(a[k], b[k]), hi = std::max<double>(a[k], b[k]);
        if (hi < v[k] || lo > v[k + 3]) return true;
      }
      return false;
    }
    // n·p over the box is largest at the corner that picks, per axis, the end n points to.
    double most = 0, scale = std::abs(v[3]);
    for (int k = 0; k < 3; ++k) {
      const double lo = std::min<double>(a[k], b[k]), hi = std::max<double>(a[k], b[k]);
      most += v[k] * (v[k] >= 0 ? hi : lo);
      scale += std::abs(v[k]) * std::max(std::abs(lo), std::abs(hi));
    }
    return most < v[3] - 1e-9 * (scale + 1);
  }
  // True when Removes is true for every point of the box between `a` and `b` (as Misses): a
  // box holding it on every axis, or a plane it lies clearly beyond.
  template <typename P>
  bool Holds(const P& a, const P& b) const {
    if (kind == Kind::kBox) {
      for (int k = 0; k < 3; ++k) {
        const double lo = std::min<double>(a[k], b[k]), hi = std::max<double>(a[k], b[k]);
        if (lo < v[k] || hi > v[k + 3]) return false;
      }
      return true;
    }
    // n·p over the box is smallest at the corner that picks, per axis, the end n points away from.
    double least = 0, scale = std::abs(v[3]);
    for (int k = 0; k < 3; ++k) {
      const double lo = std::min<double>(a[k], b[k]), hi = std::max<double>(a[k], b[k]);
      least += v[k] * (v[k] >= 0 ? lo : hi);
      scale += std::abs(v[k]) * std::max(std::abs(lo), std::abs(hi));
    }
    return least > v[3] + 1e-9 * (scale + 1);
  }
  bool operator==(const Cutaway&) const = default;
};
// Parses "plane:nx,ny,nz,d" or "box:x0,y0,z0,x1,y1,z1". Box coordinates may be given in percent
// of the volume ("box:50%,-1,50%,100%,50%,100%" removes the front-right-top octant): they are
// converted with `dims` (voxel i is at i; 0% is -0.5, 100% is n-0.5). "side:SIDE[:P%]" removes
// the part of the patient on that side (anterior, posterior, left, right, superior, inferior):
// the P% (default 50%) of the volume's extent farthest that way, by `axes` (the voxel axes'
// patient directions) and `spacing`, as a plane.
Result<Cutaway> ParseCutaway(std::string_view text, const Dims& dims = {0, 0, 0}, const Axes& axes = kLpsAxes,
                             const Vec3d& spacing = {1, 1, 1});

struct Lighting {
  float ambient = 0.3f, diffuse = 0.7f, specular = 0.25f, shininess = 32.0f;
  bool operator==(const Lighting&) const = default;
};

struct RenderSettings {
  int width = 512, height = 512;
  Camera camera;
  Sampler sampler = Sampler::kTrilinear;
  Shading shading = Shading::kGradient;
  double step = 0.5;          // trilinear sample distance in voxels (of the smallest spacing)
  double termination = 0.02;  // stop a ray when its transmittance falls below this
  std::vector<Cutaway> cutaways;
  TransferFunction tf;
  Lighting light;
  std::array<float, 4> background{0, 0, 0, 1};  // RGBA in 0..1; alpha 0 gives a transparent PNG
  bool empty_space_skipping = true;             // off only to measure what it saves
  bool jitter = true;  // trilinear: offset each pixel's samples by a hash of the pixel (no rings)
  bool operator==(const RenderSettings&) const = default;
};

// Whether two views differ in their cutaways at most (what Renderer::CastViews shares).
bool SameButCutaways(const RenderSettings& a, const RenderSettings& b);

// Checks sizes, step, termination, the transfer function; names the setting that is wrong.
Status ValidateSettings(const RenderSettings& s);

// Geometry of one view of a volume: rays in voxel-index space, with t in world millimetres
// from the eye (orthographic: from the image plane). Shared by the caster, the z-buffer shader
// and the image/volume partitioner.
struct Ray {
  Vec3 origin;     // voxel index space
  Vec3 dir;        // voxel index space; |dir * spacing| == 1
  double t0, t1;   // entry and exit of the volume box [-0.5, n-0.5]^3; t0 >= t1 when missed
  Vec3 world_dir;  // unit direction in world space (the headlight shines back along it)
};
class ViewGeometry {
 public:
  ViewGeometry(const Dims& dims, const Vec3d& spacing, const Camera& camera, int width, int height);
  Ray PixelRay(int px, int py) const;
  // The ray through continuous image coordinates (u, v): pixel (px, py) has its centre at
  // (px + 0.5, py + 0.5). Origin and direction in voxel index space, not clipped (t0 = t1 = 0).
  Ray ImageRay(double u, double v) const;
  // Pixels outside [x0, x1) x [y0, y1) surely miss the volume box (the projected box corners,
  // grown by two pixels); the whole image when the eye is too close to tell.
  void Footprint(int* x0, int* y0, int* x1, int* y1) const;
  // Whether the box [lo, hi] of continuous voxel-index space may hold a point of the ray of a
  // pixel in [x0, x1) x [y0, y1): false only when its projection lies two pixels or more beside
  // them (true when the eye is too close to tell).
  bool BoxMayMeet(const Vec3& lo, const Vec3& hi, int x0, int y0, int x1, int y1) const;
  // Where world point `world` (mm, volume centre at 0) is in the image, in ImageRay's continuous
  // coordinates; false when it is beside or behind a perspective eye.
  bool Project(const Vec3& world, double* u, double* v) const;
  // World position (mm, volume centre at 0) of the point at distance t along pixel's ray.
  Vec3 WorldPoint(int px, int py, double t) const;
  Vec3 ViewDirection(int px, int py) const;  // unit, world space
  const Vec3& eye() const { return eye_; }
  // The camera frame and image plane (for drawing meshes with the same camera, xs::MeshCamera).
  const Vec3& forward() const { return forward_; }
  const Vec3& right() const { return right_; }
  const Vec3& up() const { return up_; }
  double half_height() const { return half_height_; }  // at distance 1 (perspective) or in mm
  double half_width() const { return aspect_half_; }
  Projection projection() const { return projection_; }
  // Distance range that covers the volume's bounding sphere (used to scale the depth image).
  double near_distance() const { return near_; }
  double far_distance() const { return far_; }

 private:
  Dims dims_;
  Vec3d spacing_;
  Projection projection_;
  int width_, height_;
  Vec3 eye_, forward_, right_, up_;
  double half_height_;  // tan(fov/2)/zoom (perspective) or half extent in mm (orthographic)
  double aspect_half_, pixel_x_, pixel_y_;  // image-plane half width and pixel pitch
  Vec3 inv_spacing_, centre_;               // world mm -> voxel index
  double near_, far_;
};

// The camera moved sideways by (pan_x, pan_y) mm along its own right and up directions, with
// the point it looks at: what dragging with shift (ParaView's and VisIt's pan) does. The result
// is an explicit-eye camera (so render servers need nothing new); no pan gives `camera` back.
Camera PanCamera(const Camera& camera, const Dims& dims, const Vec3d& spacing, double pan_x, double pan_y);
// A framed orbit camera as the explicit one (eye, at the centre, up with the roll in it) that
// ViewGeometry would make of it; any other camera as it is.
Camera ResolveFrame(const Camera& camera, const Dims& dims, const Vec3d& spacing);
// The named anatomical views of `AnatomicalFrame`, as `shastra render --view` spells them.
enum class AnatomicalView : uint8_t { kAnterior, kPosterior, kLeft, kRight, kSuperior, kInferior };
bool ParseAnatomicalView(std::string_view text, AnatomicalView* view);
// Frames `camera` (framed, frame_back, frame_up) so that azimuth 0, elevation 0 looks at the
// patient from `view` with the patient's superior up (anterior up for the superior and inferior
// views), for a volume whose voxel axes point along `axes` (patient LPS, volume/volume.h).
// The anterior view of an LPS volume is the unframed camera, left as it is.
void AnatomicalFrame(AnatomicalView view, const Axes& axes, Camera* camera);
struct RenderedImage;
struct Rect;
// Flips an image left to right (pixels and depth), for a camera.mirrored render.
void MirrorImage(RenderedImage* image);
// The same for rectangles of a `width`-pixel image (a mirrored render's cells, as shown).
void MirrorRects(std::vector<Rect>* rects, int width);
// Millimetres that one pixel of a `height`-pixel image spans at the point the camera looks at
// (what a pan drag of one pixel moves).
double PanPerPixel(const Camera& camera, const Dims& dims, const Vec3d& spacing, int height);

// ---- Rendering -----------------------------------------------------------------------------------

struct Rect {
  int x = 0, y = 0, w = 0, h = 0;
  bool operator==(const Rect&) const = default;
};
std::string RectText(const Rect& r);  // "WxH+X+Y", as X11 geometry and the logs write it

// What the ray caster produces for a rectangle of the image, before z-buffer shading.
// rgba is premultiplied (colour already multiplied by accumulated opacity), 8 bits per channel.
// depth is the distance of the termination point (or, for rays that never terminate, where
// their accumulated opacity first reached 0.5); kNoDepth when there is none.
struct CellImage {
  Rect rect;
  std::vector<uint8_t> rgba;  // 4 * w * h
  std::vector<float> depth;   // w * h
  std::vector<float> value;   // w * h: the scalar at the depth point (0 where none)
};
constexpr float kNoDepth = 3.0e38f;

struct RenderStats {
  uint64_t rays = 0;             // rays that hit the volume box
  uint64_t samples = 0;          // samples classified (trilinear) or voxels visited (nearest)
  uint64_t skipped = 0;          // trilinear: samples skipped as empty space; nearest: leaps over empty blocks
  uint64_t terminated = 0;       // rays stopped early by the termination threshold
  double seconds = 0;            // casting (gradient shading is done per sample, within it)
  double shade_seconds = 0;      // Render: z-buffer shading of the cast image
  double composite_seconds = 0;  // Render: compositing over the background (and copying out)
  void Add(const RenderStats& o) {
    rays += o.rays, samples += o.samples, skipped += o.skipped, terminated += o.terminated;
    seconds += o.seconds, shade_seconds += o.shade_seconds, composite_seconds += o.composite_seconds;
  }
};

// A region of voxels of a volume held in memory: the whole volume, or on a render server only
// the part a cell needs. `full_dims` is the whole volume's size (it defines the geometry);
// the voxels held are [offset, offset + dims) of it. Voxels outside are never read by a
// correctly partitioned cell; reads outside are clamped into the brick, never out of bounds.
struct Brick {
  ScalarType type = ScalarType::kU8;
  Dims full_dims{0, 0, 0};
  Vec3d spacing{1, 1, 1};
  Dims offset{0, 0, 0};
  Dims dims{0, 0, 0};
  const void* data = nullptr;  // dims voxels, x fastest; must outlive the Renderer
};
Brick WholeBrick(const Volume& v);

struct RenderedImage {
  int width = 0, height = 0;
  std::vector<uint8_t> rgba;  // final, straight alpha
  std::vector<float> depth;   // per pixel, kNoDepth where nothing was hit
  RenderStats stats;
};

// Min/max of every 4x4x4 block of a brick (with a one-voxel apron on the high side, the
// trilinear footprint), for empty-space skipping. Depends only on the voxels, so one grid serves
// every frame and transfer function of the same brick. Immutable; share it freely.
class BlockGrid {
 public:
  static constexpr int kBlock = 4;
  static std::shared_ptr<const BlockGrid> Build(const Brick& brick, int threads);
  // For a brick whose voxels arrive over time (a render server's assembled volume): every block
  // starts with the whole range of the scalar type, so it is never skipped.
  static std::shared_ptr<BlockGrid> Unknown(const Brick& brick);
  // Recomputes the blocks whose voxels (apron included) meet the voxel box [lo, hi): from the
  // brick's data when known(first, last) says every voxel of the inclusive range is there, else
  // the whole range again. The same values Build gives for blocks whose voxels are all known.
  using KnownFn = std::function<bool(const Dims& first, const Dims& last)>;
  void Refresh(const Brick& brick, const Dims& lo, const Dims& hi, const KnownFn& known);
  Dims blocks{0, 0, 0};
  std::vector<float> min, max;  // per block, x fastest
};

// Which value ranges a transfer function leaves fully transparent, as a renderer's classification
// decides for the blocks of its grid (by its table of the transfer function, whose entries span
// the opacity and colour points).
class OpacityRanges {
 public:
  explicit OpacityRanges(const TransferFunction& tf);
  // Every table entry from lo's to hi's has opacity 0: a block with this min and max is empty.
  bool Empty(float lo, float hi) const;
  float lo() const { return lo_; }        // the table's first value
  float scale() const { return scale_; }  // table entries per unit of value

 private:
  float lo_ = 0, scale_ = 1;
  std::vector<uint32_t> nonzero_;  // nonzero_[i]: entries below i with opacity > 0
};

// The voxels of a brick with their central differences, for the trilinear caster: per voxel four
// numbers, the value and v(i+1) - v(i-1) along x, y and z (a neighbour beyond the brick's face is
// the face voxel), so that one sample reads its eight corners' values and gradients in four
// 16-byte rows. Interpolated trilinearly, these differences are exactly the difference of the
// interpolated volume one voxel either side of the sample (the weights at p - 1 and p + 1 are the
// same), the gradient the renderer shades with. Kept as int16 when every value and difference fits
// exactly (u8; i16 and u16 with a range up to 32767, as CT and MRI have), else as float; a
// renderer's pixels are the same either way. Depends only on the voxels, so one serves every frame
// and transfer function of the brick (8 or 16 bytes per voxel). Immutable; share it.
class GradientVolume {
 public:
  static std::shared_ptr<GradientVolume> Build(const Brick& brick, int threads);
  // Only the records near the blocks of a BlockGrid layout (`blocks` per axis) that are not
  // empty (zeros elsewhere): what rays that leap over the empty blocks can read. Renderer::Create
  // makes these when it is given no records.
  static std::shared_ptr<GradientVolume> BuildNearBlocks(const Brick& brick, const Dims& blocks,
                                                         const std::vector<uint8_t>& block_empty);
  // No records at all: the caster samples the brick's voxels and takes their differences as it
  // goes (the same bytes as Build's records give), holding nothing beside the voxels: what a
  // render server's assembled volumes and cell bricks use.
  static std::shared_ptr<GradientVolume> Direct(const Brick& brick);
  // Records kept by brick in `store` (volume/bricked_records.h), made as renderers need them
  // (Renderer::PrepareRecords): only for a renderer of the whole volume with empty-space
  // skipping, which reads only the bricks near its non-empty blocks.
  static std::shared_ptr<GradientVolume> Bricked(std::shared_ptr<BrickedRecords> store);
  // Records by brick for the whole volume `brick` of integer voxels (int16 when the grid's
  // extremes let Build's be), in a store of up to `max_bytes`; null for float voxels.
  static std::shared_ptr<GradientVolume> BrickedFor(const Brick& brick, const BlockGrid& grid, uint64_t max_bytes);
  // What a local render of the whole volume `brick` casts from: records by brick, made for
  // `settings` now on `threads` threads, when its voxels are integers, empty-space skipping is on
  // and they cost less than the flat records; else the flat records (Build). Renderers of later
  // frames with other settings must still call Renderer::PrepareRecords.
  static std::shared_ptr<const GradientVolume> ForLocal(const Brick& brick, std::shared_ptr<const BlockGrid> grid,
                                                        const RenderSettings& settings, int threads);
  const Dims& dims() const { return dims_; }
  bool direct() const { return direct_; }
  BrickedRecords* bricked() const { return bricked_.get(); }
  bool compact() const { return compact_; }
  const int16_t* records16() const { return s16_.data(); }  // 4 per voxel, x fastest, when compact()
  const float* records32() const { return f32_.data(); }    // 4 per voxel otherwise
  size_t bytes() const;  // the records' (by brick: those made so far)

 private:
  // Zeros without a pass over them (hundreds of MB): pages are resident only where written.
  Dims dims_{0, 0, 0};
  bool direct_ = false;
  bool compact_ = true;
  std::shared_ptr<BrickedRecords> bricked_;
  ZeroedVector<int16_t> s16_;
  ZeroedVector<float> f32_;
};

// Views of one camera that differ only in their cutaways: one list of cutaways per view (the
// paper's §4: collaborators who share camera and data but cut the volume differently).
using ViewCuts = std::vector<std::vector<Cutaway>>;
constexpr int kMaxViews = 16;  // views cast in one pass; Renderer::CastViews takes more in groups
// What one pass over several views shared: the samples it computed, the samples the views alone
// would have computed (summed over views), and of those the ones it computed once for two or more
// views.
struct SharedSamples {
  uint64_t evaluated = 0, wanted = 0, shared = 0;
  void Add(const SharedSamples& o) { evaluated += o.evaluated, wanted += o.wanted, shared += o.shared; }
  double SharedFraction() const { return wanted ? static_cast<double>(shared) / static_cast<double>(wanted) : 0.0; }
};

class Renderer {
 public:
  // `grid` may be null (it is then built, or taken from `previous`). Pass the previous frame's
  // renderer as `previous`: when the brick's grid, transfer function and step are unchanged its
  // classification (tables, empty-block distances) is shared instead of rebuilt. `gradients`
  // (trilinear sampling only) may be null: it is then the previous renderer's when that had the
  // same grid, else built. Grid and gradients must be of this brick's voxels as they are now.
  static Result<std::unique_ptr<Renderer>> Create(const Brick& brick, const RenderSettings& settings,
                                                  std::shared_ptr<const BlockGrid> grid = nullptr,
                                                  const Renderer* previous = nullptr,
                                                  std::shared_ptr<const GradientVolume> gradients = nullptr);
  ~Renderer();

  // Casts the rays of `rect` (inside the image) with `threads` worker threads (>= 1).
  // progress(tiles done, tiles total) is called on the calling thread as tiles finish.
  using Progress = std::function<void(int64_t done, int64_t total)>;
  CellImage Cast(const Rect& rect, int threads, RenderStats* stats = nullptr, const Progress& progress = nullptr) const;
  // Cast + z-buffer shading (when chosen) + compositing: final pixels of `rect`.
  RenderedImage Render(const Rect& rect, int threads, const Progress& progress = nullptr) const;
  // Casts `rect` for several views that differ from this renderer's settings only in their
  // cutaways (its own are ignored), in one pass: each ray's samples are computed once for every
  // view whose ray goes on and composited per view. Image and stats v are byte for byte those
  // of Cast by a renderer whose cutaways are views[v]. Nearest sampling casts view by view
  // (nothing shared). `shared` (may be null) adds what was shared; progress counts the tiles of
  // every pass.
  std::vector<CellImage> CastViews(const Rect& rect, const ViewCuts& views, int threads,
                                   std::vector<RenderStats>* stats = nullptr, SharedSamples* shared = nullptr,
                                   const Progress& progress = nullptr) const;
  // CastViews + shading + compositing: image v is Render's for views[v].
  std::vector<RenderedImage> RenderViews(const Rect& rect, const ViewCuts& views, int threads,
                                         SharedSamples* shared = nullptr, const Progress& progress = nullptr) const;

  const ViewGeometry& geometry() const;
  // Blocks of this renderer's grid found empty since its empty-space distances were last made
  // from the whole grid: when `previous` had the same transfer function and step and this grid
  // only knows more blocks than its grid did (a render server's grid refresh), the previous
  // distances are kept and only such blocks get theirs (the least that is true), until they pass
  // a sixteenth of the empty blocks. The pixels are the same either way.
  size_t stale_blocks() const;

  // A box [lo, hi) of voxels (a cell's footprint block).
  struct VoxelBox {
    Dims lo, hi;
  };
  // With records kept by brick (GradientVolume::Bricked): makes, from the brick's voxels, the
  // bricks that this renderer's samples can read inside `boxes` (the whole volume when empty);
  // `every` as BrickedRecords::Make. False when the store has no room for them: this renderer
  // must then not cast (cast with one made with GradientVolume::Direct instead). True at once
  // for other records. Thread-safe.
  // With `rays` (the cell's pixels), only the bricks whose voxels those rays can reach. With a
  // `ticket` of the store's (BrickedRecords::Begin, held until the cast is done), a full store
  // gives up bricks no held ticket needs to make room (the bricks this one reads are stamped).
  bool PrepareRecords(const std::vector<VoxelBox>& boxes, const std::function<void()>& every = {},
                      int threads = 1, const Rect* rays = nullptr, uint64_t ticket = 0) const;

 private:
  struct Impl;
  struct Classification;
  explicit Renderer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Shades `region` of a cast image with the paper's z-buffer method: each pixel's normal comes
// from the world positions of its neighbours' depth points (the nearer of the two neighbours on
// each axis, so silhouettes do not smear), then ambient + diffuse + specular with a headlight.
// `cast` must cover `region` grown by one pixel on every side (clipped to the image).
// Pixels without depth are left unshaded. Returns premultiplied RGBA8 for `region`.
std::vector<uint8_t> ShadeZBuffer(const CellImage& cast, const Rect& region, const ViewGeometry& geometry,
                                  const Lighting& light);

// Composites premultiplied RGBA8 over the background: opaque RGB when background alpha is 1,
// else straight-alpha RGBA (transparent where nothing was hit).
std::vector<uint8_t> Composite(const std::vector<uint8_t>& premultiplied, const std::array<float, 4>& background);
// The same for `pixels` pixels from `premultiplied` into `out` (a part of an image at a time).
void CompositeInto(const uint8_t* premultiplied, size_t pixels, const std::array<float, 4>& background, uint8_t* out);


// The instruction sets the trilinear ray caster has kernels for on this CPU, in order: "sse2"
// everywhere, then "avx2" where the CPU has it. Every target gives the same bytes.
std::vector<std::string> SimdTargets();
// The target that renderers created from now on use: the last of SimdTargets(), unless the
// environment's SHASTRA_SIMD names another (an unknown name is reported once on stderr and
// ignored) or ForceSimdTarget chose one.
std::string SimdTarget();
// Uses `name` (one of SimdTargets(); "" restores the default) for the renderers created
// afterwards. False, changing nothing, when this CPU has no such target.
bool ForceSimdTarget(const std::string& name);

// The whole pipeline for the whole image (threads >= 1).
Result<RenderedImage> RenderImage(const Volume& volume, const RenderSettings& settings, int threads);
// The same pixels for one rectangle only: byte-identical to those pixels of RenderImage.
Result<RenderedImage> RenderRegion(const Brick& brick, const RenderSettings& settings, const Rect& rect,
                                   int threads);

// Converts depth to a 16-bit image over the view's near..far range (65535 = nothing hit).
std::vector<uint16_t> DepthTo16(const std::vector<float>& depth, const ViewGeometry& geometry);

// 3D DDA (Amanatides & Woo) through the voxels of `dims` that the segment [t0, t1] of the ray
// crosses, in order; voxel i covers [i-0.5, i+0.5). Calls visit(x, y, z, t_enter, t_exit) for
// each and stops early when visit returns false. Exposed for tests: the reference walk that
// TraverseVoxelsLeaping is checked against.
template <typename Visit>
void TraverseVoxels(const Ray& ray, const Dims& dims, Visit&& visit);

}  // namespace shastra

#include "volume/dda_inl.h"

#endif  // SHASTRA_VOLUME_RENDER_H_
