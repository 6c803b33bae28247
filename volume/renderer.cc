// The ray caster. The inner loops are templates over the voxel type and the shading mode, chosen
// once per Cast; no virtual calls and no allocation per ray.
//
// Determinism: every sample position is computed from the pixel's ray alone (entry point plus k
// steps, never by accumulation across skipped regions), the transfer-function table is built
// identically from the settings, and skipping only ever skips samples whose opacity is exactly
// zero. So a pixel's bytes do not depend on the tile, the thread, the brick or the skip grid.
#include <algorithm>
#include <array>
#include <atomic>
#include <bit>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <cmath>
#include <functional>
#include <limits>
#include <mutex>
#include <thread>
#include <type_traits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "base/parallel.h"
#include "volume/bricked_records.h"
#include "volume/cast_batch.h"
#include "volume/record_access_inl.h"
#include "volume/block_distance.h"
#include "volume/classification_inl.h"
#include "volume/render.h"

namespace shastra {

namespace {

using cast::kSpecularTable;
using cast::kTableSize;
using cast::TableEntry;
constexpr int kTile = 32;

template <typename T>
struct VoxelAccess {
  const T* data;
  int off[3];     // brick offset in the full volume
  int bdim[3];    // brick dims
  int64_t sy, sz; // strides

  float At(int64_t x, int64_t y, int64_t z) const {  // full-volume index, clamped into the brick
    x = std::clamp<int64_t>(x - off[0], 0, bdim[0] - 1);
    y = std::clamp<int64_t>(y - off[1], 0, bdim[1] - 1);
    z = std::clamp<int64_t>(z - off[2], 0, bdim[2] - 1);
    return static_cast<float>(data[z * sz + y * sy + x]);
  }
};

// A per-pixel sample offset in [0, 1) from a hash of the pixel's image coordinates: it breaks the
// "wood grain" rings that a fixed sample lattice draws on smooth surfaces, and it is the same on
// every machine, thread and cell.
float Jitter(int x, int y) {
  uint32_t h = static_cast<uint32_t>(x) * 0x9E3779B1u ^ (static_cast<uint32_t>(y) * 0x85EBCA77u + 0x165667B1u);
  h ^= h >> 15;
  h *= 0x2C1B3C6Du;
  h ^= h >> 12;
  h *= 0x297A2D39u;
  h ^= h >> 15;
  return static_cast<float>(h >> 8) * (1.0f / 16777216.0f);
}

struct PixelResult {
  float r = 0, g = 0, b = 0, transmittance = 1;
  float depth = kNoDepth, value = 0;
};

std::atomic<const cast::Kernels*> g_forced_kernels{nullptr};

const cast::Kernels* DefaultKernels() {
  static const cast::Kernels* const chosen = [] {
    std::vector<const cast::Kernels*> all = {&cast::Sse2Kernels()};
#if defined(__x86_64__)
    if (cast::Avx2Kernels() && __builtin_cpu_supports("avx2")) all.push_back(cast::Avx2Kernels());
#endif
    const cast::Kernels* k = all.back();
    if (const char* env = std::getenv("SHASTRA_SIMD"); env && *env) {
      const auto it = std::find_if(all.begin(), all.end(), [env](const cast::Kernels* x) {
        return std::strcmp(x->name, env) == 0;
      });
      if (it != all.end()) k = *it;
      else std::fprintf(stderr, "SHASTRA_SIMD=%s: not a target of this CPU; using %s\n", env, k->name);
    }
    return k;
  }();
  return chosen;
}

const cast::Kernels* ActiveKernels() {
  const cast::Kernels* k = g_forced_kernels.load();
  return k ? k : DefaultKernels();
}

}  // namespace

std::vector<std::string> SimdTargets() {
  std::vector<std::string> out = {cast::Sse2Kernels().name};
#if defined(__x86_64__)
  if (cast::Avx2Kernels() && __builtin_cpu_supports("avx2")) out.push_back(cast::Avx2Kernels()->name);
#endif
  return out;
}

std::string SimdTarget() { return ActiveKernels()->name; }

bool ForceSimdTarget(const std::string& name) {
  if (name.empty()) {
    g_forced_kernels.store(nullptr);
    return true;
  }
  std::vector<const cast::Kernels*> all = {&cast::Sse2Kernels()};
#if defined(__x86_64__)
  if (cast::Avx2Kernels() && __builtin_cpu_supports("avx2")) all.push_back(cast::Avx2Kernels());
#endif
  for (const cast::Kernels* k : all) {
    if (name == k->name) {
      g_forced_kernels.store(k);
      return true;
    }
  }
  return false;
}

struct Renderer::Impl {
  RenderSettings s;
  Brick brick;
  ViewGeometry geo;
  std::shared_ptr<const Classification> cls;
  std::shared_ptr<const GradientVolume> gradients;  // trilinear sampling
  bool gradients_partial = false;  // made near this classification's non-empty blocks only
  std::vector<float> specular;    // kSpecularTable + 1 entries: (i / kSpecularTable)^shininess
  double dt = 0.5;                // sample distance in mm
  float term = 0.02f;
  Vec3 inv_spacing2{};            // 1 / (2 * spacing): central-difference scale
  // Trilinear: the batch kernels of the SIMD target chosen at Create, and what they read.
  cast::BatchFn batch_fn[2][2] = {};
  cast::BatchFn direct_fn[2] = {};  // without records: the brick's type's, [gradient shading]
  cast::BatchFn bricked_fn[2][2] = {};  // records by brick: [float records][gradient shading]
  bool clear_ok = true;             // records by brick: a transparent brick stands for those not made
  cast::Context batch_ctx;
  int foot_x0 = 0, foot_y0 = 0, foot_x1 = 0, foot_y1 = 0;  // see ViewGeometry::Footprint
  Impl(const Brick& b, const RenderSettings& st)
      : s(st), brick(b), geo(b.full_dims, b.spacing, st.camera, st.width, st.height) {
    geo.Footprint(&foot_x0, &foot_y0, &foot_x1, &foot_y1);
  }

  int Index(float v) const { return TableIndex(v, cls->lo, cls->scale); }

  template <typename S>
  RecordAccess<S> Records() const { return RecordsOf<S>(batch_ctx); }

  template <typename T>
  VoxelAccess<T> Access() const {
    VoxelAccess<T> a;
    a.data = static_cast<const T*>(brick.data);
    for (int k = 0; k < 3; ++k) {
      a.off[k] = static_cast<int>(brick.offset[k]);
      a.bdim[k] = static_cast<int>(brick.dims[k]);
    }
    a.sy = brick.dims[0];
    a.sz = brick.dims[0] * brick.dims[1];
    return a;
  }

  bool Cut(float x, float y, float z) const {
    for (const auto& c : s.cutaways) if (c.Removes(x, y, z)) return true;
    return false;
  }


  // Where, between the transparent sample value `prev` and the opaque one `cur`, the ray enters
  // the material: the fraction (0..1) at which the linearly interpolated value first reaches a
  // table entry with opacity. Gives sub-step surface depths for the z-buffer shader.
  float EntryFraction(float prev, float cur) const {
    if (prev != prev) return 1.0f;  // a NaN sample before: transparent, the run begins here
    const int ip = Index(prev), ic = Index(cur);
    float threshold;
    if (ic > ip) {
      const int j = cls->nonzero_up[ip];
      if (j > ic) return 1.0f;
      threshold = cls->lo + (static_cast<float>(j) - 0.5f) / cls->scale;
    } else if (ic < ip) {
      const int j = cls->nonzero_down[ip];
      if (j < ic) return 1.0f;
      threshold = cls->lo + (static_cast<float>(j) + 0.5f) / cls->scale;
    } else {
      return 1.0f;
    }
    if (cur == prev) return 1.0f;
    return std::clamp((threshold - prev) / (cur - prev), 0.0f, 1.0f);
  }

  Shade ShadeConstants(const float l[3]) const {
    return {{l[0], l[1], l[2]}, s.light.ambient, s.light.diffuse, s.light.specular, specular.data()};
  }

  // Front-to-back compositing of one sample of opacity `a` and colour (r,g,b). Records the
  // surface depth (the entry of the current run) when the ray first reaches 50% opacity and when
  // it terminates; returns true when transmittance has fallen below the threshold.
  bool Accumulate(float a, float r, float g, float b, double run_entry, float v, float* cr, float* cg, float* cb,
                  float* tr, PixelResult* out) const {
    const float w = *tr * a;
    *cr += w * r, *cg += w * g, *cb += w * b;
    *tr *= 1.0f - a;
    if ((out->depth == kNoDepth && *tr <= 0.5f) || *tr < term) {
      out->depth = static_cast<float>(run_entry);
      out->value = v;
    }
    return *tr < term;
  }

  // Fills batch_ctx once records, classification and specular table are in place.
  void PrepareBatch() {
    const cast::Kernels* k = ActiveKernels();
    for (int i = 0; i < 2; ++i) for (int j = 0; j < 2; ++j) batch_fn[i][j] = k->fn[i][j];
    for (int j = 0; j < 2; ++j) direct_fn[j] = k->direct[static_cast<int>(brick.type)][j];
    for (int i = 0; i < 2; ++i) for (int j = 0; j < 2; ++j) bricked_fn[i][j] = k->bricked[i][j];
    cast::Context& c = batch_ctx;
    const bool compact = gradients->compact();
    if (gradients->direct()) c.records = nullptr;
    else if (BrickedRecords* store = gradients->bricked()) PrepareBricked(store);
    else c.records = compact ? static_cast<const void*>(gradients->records16()) : static_cast<const void*>(gradients->records32());
    c.voxels = brick.data;
    c.vsy = brick.dims[0];
    c.vsz = brick.dims[0] * brick.dims[1];
    // The direct kernel's offsets, in bytes for 16-bit voxels, with a row and a slice of reach.
    c.voxels32 = (c.vsz * brick.dims[2] + c.vsy + c.vsz) * static_cast<int64_t>(ScalarSize(brick.type)) <
                 (int64_t{1} << 31);
    for (int a = 0; a < 3; ++a) {
      c.off[a] = static_cast<int>(brick.offset[a]);
      c.last[a] = static_cast<int>(brick.dims[a]) - 1;
      c.bdim[a] = static_cast<int>(brick.dims[a]);
      c.fmax[a] = static_cast<float>(brick.full_dims[a] - 1);
      c.gscale[a] = static_cast<float>(inv_spacing2[a]);
    }
    c.sy = 4 * brick.dims[0];
    c.sz = 4 * brick.dims[0] * brick.dims[1];
    const int64_t elem = compact ? 2 : 4;
    c.offsets32 = (c.sz * brick.dims[2] + c.sy + 8) * elem < (int64_t{1} << 31);
    c.table = cls->table.data();
    c.lo = cls->lo, c.scale = cls->scale;
    c.ambient = s.light.ambient, c.diffuse = s.light.diffuse, c.specular = s.light.specular;
    c.spec = specular.empty() ? nullptr : specular.data();
  }

  // Records by brick: the kernels read the store's pool through its table. A brick nobody made is
  // read as a brick of one value that this classification leaves transparent (the minimum of an
  // empty block): only samples whose block is empty, and which would have had no opacity, read
  // one (see Classification::NearBricks); the others are lanes past a leap, never composited.
  void PrepareBricked(BrickedRecords* store) {
    cast::Context& c = batch_ctx;
    c.records = store->pool();
    c.brick_at = store->table();
    c.nbx = static_cast<int32_t>(store->bricks()[0]);
    c.nbxy = static_cast<int32_t>(store->bricks()[0] * store->bricks()[1]);
    c.clear_at = 0;
    clear_ok = store->capacity() > 0;
    float v = 0;
    if (cls->ClearValue(&v)) {
      const bool exact = !store->compact() || static_cast<float>(static_cast<int16_t>(v)) == v;
      const int32_t at = exact && cls->table[static_cast<size_t>(Index(v))].a == 0.0f ? store->Constant(v) : -1;
      clear_ok = clear_ok && at >= 0;
      c.clear_at = std::max(at, 0);
    }
  }

  // Sample k of a ray lies at t0 + (k + offset) * dt; offset is 0.5, or a per-pixel jitter in
  // [0, 1). Samples are computed eight at a time (cast_batch.h) and composited one by one, front
  // to back; a leap over empty space or the ray's termination drops the rest of a batch.
  // Access: RecordAccess<S> (records) or VoxelTrilinear<T> (GradientVolume::Direct).
  //
  // With `views` (ViewCuts: several views of this camera that differ only in their cutaways), one
  // pass serves them all: each batch of samples is computed once for every view whose ray goes on
  // (where the ray leaps depends on the classification alone, not on cutaways) and composited per
  // view as that view alone composites it, so each view's pixel and stats are those of a
  // renderer with its cutaways. out[v] and st[v] are view v's; without views, out[0] and st[0],
  // with this renderer's cutaways.
  template <bool kGradient, typename Access, bool kViews = false>
  void CastTrilinear(const Access& vox, const Ray& ray, const float l[3], float offset, PixelResult* out,
                     RenderStats* st, const ViewCuts* views = nullptr, SharedSamples* shared = nullptr) const {
    const double span = ray.t1 - ray.t0;
    if (!(span > 0)) return;
    const int nviews = kViews ? static_cast<int>(views->size()) : 1;
    for (int v = 0; v < nviews; ++v) ++st[v].rays;
    const int64_t n = static_cast<int64_t>(std::floor(span / dt - offset)) + 1;
    const float ex = static_cast<float>(ray.origin[0] + ray.t0 * ray.dir[0]);
    const float ey = static_cast<float>(ray.origin[1] + ray.t0 * ray.dir[1]);
    const float ez = static_cast<float>(ray.origin[2] + ray.t0 * ray.dir[2]);
    const float dx = static_cast<float>(ray.dir[0] * dt), dy = static_cast<float>(ray.dir[1] * dt),
                dz = static_cast<float>(ray.dir[2] * dt);
    const bool skip = s.empty_space_skipping;
    // Per-ray constants of the leap computation: sample index k where the ray crosses the
    // plane x_a = c is (c - e_a) * inv_a - offset.
    const double e3[3] = {ex, ey, ez};
    double inv3[3];
    const float d3f[3] = {dx, dy, dz};
    for (int a = 0; a < 3; ++a) inv3[a] = d3f[a] != 0 ? 1.0 / d3f[a] : 0.0;
    // First sample index after the cube [lo, lo + size) of voxels (per axis), minus a safety
    // margin, so that every sample before it surely lies inside the cube.
    auto last_inside = [&](const int64_t lo[3], int64_t size) -> int64_t {
      double k_exit = 1e300;
      for (int a = 0; a < 3; ++a) {
        if (d3f[a] > 0) k_exit = std::min(k_exit, (static_cast<double>(lo[a] + size) - e3[a]) * inv3[a]);
        else if (d3f[a] < 0) k_exit = std::min(k_exit, (static_cast<double>(lo[a]) - e3[a]) * inv3[a]);
      }
      const double last = k_exit - offset - 0.05;
      return last >= 0 ? static_cast<int64_t>(last) : -1;
    };
    constexpr int kShift = std::countr_zero(static_cast<unsigned>(BlockGrid::kBlock));
    static_assert((1 << kShift) == BlockGrid::kBlock, "blocks must be a power of two");
    const F4 e4 = {ex, ey, ez, 0}, d4 = {dx, dy, dz, 0};
    auto position = [&](int64_t k) {
      const float kk = static_cast<float>(k) + offset;
      return e4 + F4{kk, kk, kk, kk} * d4;  // lane for lane ex + kk * dx, ...: the kernel's positions
    };
    int64_t known_full_until = -1;  // samples <= this lie in a block already found non-empty
    const int octant = (d3f[0] >= 0 ? 1 : 0) | (d3f[1] >= 0 ? 2 : 0) | (d3f[2] >= 0 ? 4 : 0);
    const uint8_t* const block_ahead = skip ? cls->Ahead(octant) : nullptr;
    const uint8_t* const full_ahead = skip ? cls->FullAhead(octant) : nullptr;
    // For sample k > known_full_until: true with *to = the last sample of the empty cube of
    // blocks it lies in (leap to *to + 1); false after noting how far its non-empty block goes.
    auto empty_at = [&](int64_t k, int64_t* to) __attribute__((always_inline)) -> bool {
      const F4 pos = position(k);
      // Samples lie in [-0.5, n-0.5), so floor(p) == int(p + 1) - 1 without a libm call.
      const int ix = static_cast<int>(pos[0] + 1.0f) - 1 - static_cast<int>(brick.offset[0]);
      const int iy = static_cast<int>(pos[1] + 1.0f) - 1 - static_cast<int>(brick.offset[1]);
      const int iz = static_cast<int>(pos[2] + 1.0f) - 1 - static_cast<int>(brick.offset[2]);
      if (static_cast<unsigned>(ix) >= static_cast<unsigned>(brick.dims[0]) ||
          static_cast<unsigned>(iy) >= static_cast<unsigned>(brick.dims[1]) ||
          static_cast<unsigned>(iz) >= static_cast<unsigned>(brick.dims[2])) {
        return false;
      }
      const int64_t bi[3] = {ix >> kShift, iy >> kShift, iz >> kShift};
      const auto& nb = cls->grid->blocks;
      const size_t bix = static_cast<size_t>((bi[2] * nb[1] + bi[1]) * nb[0] + bi[0]);
      const int ahead = block_ahead[bix];
      if (ahead > 0) {
        // Empty: the box of `ahead` blocks from this one towards where the ray goes.
        int64_t lo[3];
        for (int a = 0; a < 3; ++a) {
          lo[a] = brick.offset[a] + (d3f[a] >= 0 ? bi[a] : bi[a] - ahead + 1) * BlockGrid::kBlock;
        }
        *to = std::min(std::max(last_inside(lo, ahead * BlockGrid::kBlock), k), n - 1);
        return true;
      }
      // Non-empty: the box of `full` non-empty blocks from this one towards where the ray goes.
      const int full = full_ahead[bix];
      int64_t lo[3];
      for (int a = 0; a < 3; ++a) {
        lo[a] = brick.offset[a] + (d3f[a] >= 0 ? bi[a] : bi[a] - full + 1) * BlockGrid::kBlock;
      }
      known_full_until = last_inside(lo, full * BlockGrid::kBlock);  // no lookups before
      return false;
    };
    cast::RayConsts rc;
    for (int a = 0; a < 3; ++a) rc.e[a] = e3[a], rc.d[a] = d3f[a], rc.l[a] = l[a];
    rc.offset = offset;
    cast::BatchFn kernel = direct_fn[kGradient ? 1 : 0];
    if constexpr (std::is_same_v<Access, RecordAccess<float>>) kernel = batch_fn[1][kGradient ? 1 : 0];
    if constexpr (std::is_same_v<Access, RecordAccess<int16_t>>) kernel = batch_fn[0][kGradient ? 1 : 0];
    if constexpr (std::is_same_v<Access, BrickedAccess<float>>) kernel = bricked_fn[1][kGradient ? 1 : 0];
    if constexpr (std::is_same_v<Access, BrickedAccess<int16_t>>) kernel = bricked_fn[0][kGradient ? 1 : 0];
    const float term_t = term;
    // One view's compositing along the ray.
    // (No member initialisers: only the views in use are set, per ray.)
    struct ViewRay {
      const Cutaway* cuts;
      const Cutaway* cuts_end;
      bool any_cut;
      float cr, cg, cb, tr;
      float depth, depth_value;
      bool in_run;       // inside a run of samples with opacity
      double run_entry;  // where that run began (refined between samples)
      float record_below;
      bool cut_in_run;  // with cutaways: in_run, sample by sample
      bool done;
      uint64_t samples, skipped;  // added to st[v] at the end (no stores to shared lines per sample)
    };
    ViewRay vr[kViews ? kMaxViews : 1];
    // Whether a cutaway can touch this ray's samples (positions of samples 0..n-1) at all: a box
    // the segment passes beside (its slab interval, grown by a hundredth of a voxel, is empty)
    // or a plane it stays clear of at both ends cannot, and the view composites the ray as one
    // without cutaways (the same operations: no sample of it is cut), sharing its state with the
    // other views that do so.
    auto may_touch = [&](const Cutaway& c) {
      const double k0 = offset, k1 = static_cast<double>(n - 1) + offset;  // sample k at e + (k + offset) d
      if (c.kind == Cutaway::Kind::kPlane) {
        const double scale = 1e-6 * (1 + std::abs(c.v[3]) + std::abs(c.v[0]) + std::abs(c.v[1]) + std::abs(c.v[2]));
        for (const double kk : {k0, k1}) {
          double np = 0;
          for (int a = 0; a < 3; ++a) np += c.v[a] * (e3[a] + kk * d3f[a]);
          if (np > c.v[3] - scale - 0.01 * (std::abs(c.v[0]) + std::abs(c.v[1]) + std::abs(c.v[2]))) return true;
        }
        return false;
      }
      double lo = k0, hi = k1;
      for (int a = 0; a < 3; ++a) {
        const double blo = c.v[a] - 0.01, bhi = c.v[a + 3] + 0.01;
        if (d3f[a] == 0) {
          if (e3[a] < blo || e3[a] > bhi) return false;
          continue;
        }
        double ta = (blo - e3[a]) * inv3[a], tb = (bhi - e3[a]) * inv3[a];
        if (ta > tb) std::swap(ta, tb);
        lo = std::max(lo, ta), hi = std::min(hi, tb);
        if (lo > hi) return false;
      }
      return true;
    };
    for (int v = 0; v < nviews; ++v) {
      const std::vector<Cutaway>& c = kViews ? (*views)[static_cast<size_t>(v)] : s.cutaways;
      bool touched = false;
      for (const Cutaway& one : c) touched = touched || may_touch(one);
      // tr <= 0.5 is tr < the float after 0.5.
      vr[v] = {c.data(), c.data() + c.size(), touched, 0, 0, 0, 1, kNoDepth, 0, false, 0,
               std::max(term_t, std::nextafter(0.5f, 1.0f)), false, false, 0, 0};
    }
    int going = nviews;  // views whose ray has not terminated
    int group[kViews ? kMaxViews : 1] = {};  // views: which views share a state (below)
    auto cut = [](const ViewRay& v, float x, float y, float z) __attribute__((always_inline)) {
      for (const Cutaway* c = v.cuts; c != v.cuts_end; ++c) if (c->Removes(x, y, z)) return true;
      return false;
    };
    // A run of samples with opacity begins at sample kj of value v: where it began, refined
    // between the previous sample (re-sampled: it may have been skipped) and this one.
    // Views whose runs begin at the same sample share the refinement (the same value v there).
    int64_t refined_at = -1;
    double refined = 0;
    auto begin_run = [&](ViewRay& w, int64_t kj, float v) __attribute__((always_inline)) {
      w.run_entry = ray.t0 + (static_cast<float>(kj) + offset) * dt;
      if (kj > 0) {
        const float qk = static_cast<float>(kj) + offset - 1.0f;
        const F4 q = e4 + F4{qk, qk, qk, qk} * d4;
        if (!(w.any_cut && cut(w, q[0], q[1], q[2]))) {
          if (!kViews || refined_at != kj) refined = dt * (1.0 - EntryFraction(vox.Sample(q)[0], v)), refined_at = kj;
          w.run_entry -= refined;
        }
      }
    };
    cast::Batch b;
    uint64_t evaluated = 0, wanted = 0, shared_samples = 0;  // views: what this ray shared
    int64_t k = 0;
    while (k < n) {
      int64_t to = 0;
      if (skip && k > known_full_until && empty_at(k, &to)) {
        for (int v = 0; v < nviews; ++v) {
          if (vr[v].done) continue;
          vr[v].skipped += static_cast<uint64_t>(to - k + 1);
          vr[v].in_run = false;
        }
        k = to + 1;
        continue;
      }
      kernel(batch_ctx, rc, static_cast<int32_t>(k), &b);
      int64_t end = std::min<int64_t>(k + cast::kLanes, n);
      // The block lookups of the batch's later samples first (they depend on positions only):
      // the batch ends at the first sample in an empty block, and the ray leaps from there on
      // unless it terminates before.
      int64_t leap_to = -1;
      if (skip) {
        for (int64_t kj = std::max(known_full_until + 1, k + 1); kj < end; kj = std::max(known_full_until + 1, kj + 1)) {
          if (empty_at(kj, &to)) {
            end = kj;
            leap_to = to;
            break;
          }
        }
      }
      const int m = static_cast<int>(end - k);  // samples to composite, 1..8
      if (kViews) {
        evaluated += static_cast<uint64_t>(m);
        wanted += static_cast<uint64_t>(m) * static_cast<uint64_t>(going);
        if (going > 1) shared_samples += static_cast<uint64_t>(m) * static_cast<uint64_t>(going);
      }
      // Lanes where a run of samples with opacity begins.
      const unsigned opaque = b.opaque & ((1u << m) - 1);
      // The batch's first and last sample: every sample between lies in their box (positions are
      // monotonic along each axis), so a cutaway box beside it on one axis cuts none of them.
      // With views, from the sample before the batch (where a run's start is refined), so that
      // two views no cutaway touches here do exactly the same.
      F4 first{}, last{};
      bool have_ends = false;
      // Views: per group, the view that composited this batch for all of it (-1: none yet).
      int rep[kViews ? 2 * kMaxViews : 1];
      if constexpr (kViews) std::fill_n(rep, 2 * nviews, -1);
      for (int vi = 0; vi < nviews; ++vi) {
        ViewRay& w = vr[vi];
        if (w.done) continue;
        // Whether a cutaway of this view may remove a sample of the batch: else the batch is
        // composited as without cutaways (the same operations; only the tests are saved).
        bool cut_here = false, cut_all = false;
        if (w.any_cut) {
          if (!have_ends) first = position(kViews ? std::max<int64_t>(k - 1, 0) : k), last = position(end - 1), have_ends = true;
          for (const Cutaway* c = w.cuts; c != w.cuts_end && !cut_all; ++c) {
            if (c->Misses(first, last)) continue;
            cut_here = true;
            cut_all = c->Holds(first, last);
          }
        }
        if constexpr (kViews) {
          // Views that began together and that no cutaway has touched since are in the same
          // state (group[v]): the first of them here composites, the others take its state.
          if (cut_here) {
            group[vi] = nviews + vi;  // on its own from now on
          } else if (rep[group[vi]] >= 0) {
            const Cutaway* const cuts = w.cuts;
            const Cutaway* const cuts_end = w.cuts_end;
            const bool any_cut = w.any_cut;
            w = vr[rep[group[vi]]];
            w.cuts = cuts, w.cuts_end = cuts_end, w.any_cut = any_cut;
            if (w.done) ++st[vi].terminated, --going;
            continue;
          }
          rep[group[vi]] = vi;
        }
        if (cut_all) {
          // A cutaway removes every sample of the batch: what the per-sample loop below does to
          // each (it ends any run; nothing is composited or counted), without the loop.
          w.in_run = false;
          if (leap_to >= 0) w.skipped += static_cast<uint64_t>(leap_to - end + 1);
          continue;
        }
        const unsigned entries = opaque & ~((opaque << 1) | (w.in_run ? 1u : 0u));
        w.cut_in_run = w.in_run;
        w.in_run = (opaque >> (m - 1)) & 1u;  // after the batch, unless it is left early
        bool composited = false;
        if (!cut_here) {
          // The common batch: no cutaway. When the transmittance after its samples stays at or
          // above record_below (it never grows), no depth is recorded and the ray goes on: the
          // same operations as below without a test per sample.
          auto fast = [&](auto count) __attribute__((always_inline)) {
            const int c = count;
            float trs[cast::kLanes];
            float t = w.tr;
            for (int j = 0; j < c; ++j) {
              trs[j] = t;
              t *= 1.0f - b.a[j];
            }
            if (t < w.record_below) return false;
            if (entries) begin_run(w, k + (31 - std::countl_zero(entries)), b.v[31 - std::countl_zero(entries)]);
            for (int j = 0; j < c; ++j) {
              const float wt = trs[j] * b.a[j];
              w.cr += wt * b.r[j], w.cg += wt * b.g[j], w.cb += wt * b.b[j];
            }
            w.tr = t;
            return true;
          };
          composited = m == cast::kLanes ? fast(std::integral_constant<int, cast::kLanes>()) : fast(m);
          if (composited) w.samples += static_cast<uint64_t>(m);
        }
        if (!composited) {
          for (int64_t kj = k; kj < end; ++kj) {
            const int j = static_cast<int>(kj - k);
            if (cut_here) {
              // Cut samples end a run like samples without opacity (the slow path).
              const F4 pos = position(kj);
              const bool is_cut = cut(w, pos[0], pos[1], pos[2]);
              const bool lit = !is_cut && b.a[j] > 0.0f;
              if (lit && !w.cut_in_run) begin_run(w, kj, b.v[j]);
              w.cut_in_run = lit;
              if (is_cut) continue;
            } else if ((entries >> j) & 1u) {
              begin_run(w, kj, b.v[j]);
            }
            ++w.samples;
            const float a = b.a[j];
            // Front to back. A sample without opacity changes nothing (w = 0, tr * 1): no branch.
            const float wt = w.tr * a;
            w.cr += wt * b.r[j], w.cg += wt * b.g[j], w.cb += wt * b.b[j];
            w.tr *= 1.0f - a;
            // The surface depth (the entry of the current run) when the ray first reaches 50%
            // opacity (tr <= 0.5, i.e. tr < record_below while no depth is set) and when it ends.
            if (w.tr < w.record_below) {
              w.depth = static_cast<float>(w.run_entry);
              w.depth_value = b.v[j];
              w.record_below = term_t;
              if (w.tr < term_t) {
                ++st[vi].terminated;
                w.done = true;
                --going;
                break;
              }
            }
          }
        }
        if (w.done) continue;
        if (cut_here) w.in_run = w.cut_in_run;
        if (leap_to >= 0) {
          w.skipped += static_cast<uint64_t>(leap_to - end + 1);
          w.in_run = false;
        }
      }
      if (going == 0) break;
      k = leap_to >= 0 ? leap_to + 1 : end;
    }
    if (kViews && shared) {
      shared->evaluated += evaluated, shared->wanted += wanted, shared->shared += shared_samples;
    }
    for (int v = 0; v < nviews; ++v) {
      const ViewRay& w = vr[v];
      out[v].depth = w.depth, out[v].value = w.depth_value;
      st[v].samples += w.samples, st[v].skipped += w.skipped;
      out[v].r = w.cr, out[v].g = w.cg, out[v].b = w.cb, out[v].transmittance = w.tr;
    }
  }

  template <bool kGradient, typename T>
  void CastNearest(const VoxelAccess<T>& vox, const Ray& ray, const float l[3], PixelResult* out,
                   RenderStats* st) const {
    if (!(ray.t1 > ray.t0)) return;
    ++st->rays;
    const bool skip = s.empty_space_skipping;
    const bool any_cut = !s.cutaways.empty();
    float cr = 0, cg = 0, cb = 0, tr = 1;
    bool in_run = false;
    double run_entry = 0;
    constexpr int kShift = std::countr_zero(static_cast<unsigned>(BlockGrid::kBlock));
    const double margin = 1e-3 * std::min({brick.spacing[0], brick.spacing[1], brick.spacing[2]});
    TraverseVoxelsLeaping(ray, brick.full_dims, [&](int64_t x, int64_t y, int64_t z, double tin, double tout) -> double {
      if (skip) {
        const int64_t lx = x - brick.offset[0], ly = y - brick.offset[1], lz = z - brick.offset[2];
        if (lx >= 0 && ly >= 0 && lz >= 0 && lx < brick.dims[0] && ly < brick.dims[1] && lz < brick.dims[2]) {
          const int64_t bi[3] = {lx >> kShift, ly >> kShift, lz >> kShift};
          const auto& nb = cls->grid->blocks;
          const int dist = cls->block_dist[static_cast<size_t>((bi[2] * nb[1] + bi[1]) * nb[0] + bi[0])];
          if (dist > 0) {
            // Leap to just before the ray leaves the empty cube of blocks around this voxel
            // (voxel i spans [i - 0.5, i + 0.5)).
            in_run = false;
            ++st->skipped;
            double t_exit = ray.t1;
            for (int a = 0; a < 3; ++a) {
              const double lo = static_cast<double>(brick.offset[a] + (bi[a] - (dist - 1)) * BlockGrid::kBlock) - 0.5;
              const double hi = lo + static_cast<double>((2 * dist - 1) * BlockGrid::kBlock);
              if (ray.dir[a] > 0) t_exit = std::min(t_exit, (hi - ray.origin[a]) / ray.dir[a]);
              else if (ray.dir[a] < 0) t_exit = std::min(t_exit, (lo - ray.origin[a]) / ray.dir[a]);
            }
            return t_exit - margin;
          }
        }
      }
      if (any_cut && Cut(static_cast<float>(x), static_cast<float>(y), static_cast<float>(z))) {
        in_run = false;
        return 0.0;
      }
      ++st->samples;
      const float v = vox.At(x, y, z);
      const int idx = Index(v);
      const float sg = v == v ? cls->sigma[idx] : 0.0f;  // a NaN voxel is fully transparent
      if (sg <= 0.0f) {
        in_run = false;
        return 0.0;
      }
      if (!in_run) in_run = true, run_entry = tin;
      const float a = 1.0f - std::exp(-sg * static_cast<float>(tout - tin));
      float r = cls->table[idx].r, g = cls->table[idx].g, b = cls->table[idx].b;
      if constexpr (kGradient) {
        const float gx = (vox.At(x + 1, y, z) - vox.At(x - 1, y, z)) * static_cast<float>(inv_spacing2[0]);
        const float gy = (vox.At(x, y + 1, z) - vox.At(x, y - 1, z)) * static_cast<float>(inv_spacing2[1]);
        const float gz = (vox.At(x, y, z + 1) - vox.At(x, y, z - 1)) * static_cast<float>(inv_spacing2[2]);
        Light(ShadeConstants(l), gx, gy, gz, &r, &g, &b);
      }
      if (Accumulate(a, r, g, b, run_entry, v, &cr, &cg, &cb, &tr, out)) {
        ++st->terminated;
        return -1.0;
      }
      return 0.0;
    });
    out->r = cr, out->g = cg, out->b = cb, out->transmittance = tr;
  }

  // Access is VoxelAccess<T> (nearest), RecordAccess<S> or VoxelTrilinear<T> (trilinear).
  // With views (trilinear only): img[v] and st[v] per view.
  template <typename Access, bool kGradient, bool kNearest, bool kViews = false>
  void CastTile(const Access& vox, const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st,
                const ViewCuts* views = nullptr, SharedSamples* shared = nullptr) const {
    const int nviews = kViews ? static_cast<int>(views->size()) : 1;
    SharedSamples tile_shared;  // on this thread's stack: tiles' counters side by side share cache lines
    PixelResult many[kViews ? kMaxViews : 1];  // views: made once a tile, not once a pixel
    // Pixels outside the volume's footprint keep the "nothing hit" the image starts with.
    const int y_begin = std::max(tile.y, foot_y0), y_end = std::min(tile.y + tile.h, foot_y1);
    const int x_begin = std::max(tile.x, foot_x0), x_end = std::min(tile.x + tile.w, foot_x1);
    for (int y = y_begin; y < y_end; ++y) {
      for (int x = x_begin; x < x_end; ++x) {
        const Ray ray = geo.PixelRay(x, y);
        const Vec3& d = ray.world_dir;
        const float l[3] = {static_cast<float>(-d[0]), static_cast<float>(-d[1]), static_cast<float>(-d[2])};
        PixelResult one;  // a view's pixel; with views, those in use of `many` (set per pixel)
        PixelResult* const px = kViews ? many : &one;
        if constexpr (kViews) std::fill_n(many, nviews, PixelResult());
        if constexpr (kNearest) CastNearest<kGradient>(vox, ray, l, &px[0], st);
        else CastTrilinear<kGradient, Access, kViews>(vox, ray, l, s.jitter ? Jitter(x, y) : 0.5f, px, st, views, &tile_shared);
        const size_t i = static_cast<size_t>(y - rect.y) * rect.w + (x - rect.x);
        auto q = [](float c) { return static_cast<uint8_t>(std::clamp(c, 0.0f, 1.0f) * 255.0f + 0.5f); };
        for (int v = 0; v < nviews; ++v) {
          const PixelResult& p = px[v];
          CellImage& im = img[v];
          im.rgba[i * 4 + 0] = q(p.r);
          im.rgba[i * 4 + 1] = q(p.g);
          im.rgba[i * 4 + 2] = q(p.b);
          im.rgba[i * 4 + 3] = q(1.0f - p.transmittance);
          im.depth[i] = p.depth;
          im.value[i] = p.value;
        }
      }
    }
    if (shared) shared->Add(tile_shared);
  }

  template <typename T>
  void CastNearestTile(const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st) const {
    const VoxelAccess<T> vox = Access<T>();
    if (s.shading == Shading::kGradient) CastTile<VoxelAccess<T>, true, true>(vox, tile, rect, img, st);
    else CastTile<VoxelAccess<T>, false, true>(vox, tile, rect, img, st);
  }

  // Trilinear tiles, of one view or (views) of several.
  template <typename Access>
  void CastTrilinearAny(const Access& vox, const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st,
                        const ViewCuts* views, SharedSamples* shared) const {
    const bool g = s.shading == Shading::kGradient;
    if (views) {
      if (g) CastTile<Access, true, false, true>(vox, tile, rect, img, st, views, shared);
      else CastTile<Access, false, false, true>(vox, tile, rect, img, st, views, shared);
    } else {
      if (g) CastTile<Access, true, false>(vox, tile, rect, img, st);
      else CastTile<Access, false, false>(vox, tile, rect, img, st);
    }
  }

  template <typename S>
  void CastTrilinearTile(const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st, const ViewCuts* views,
                         SharedSamples* shared) const {
    CastTrilinearAny(Records<S>(), tile, rect, img, st, views, shared);
  }

  template <typename T>
  void CastDirectTile(const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st, const ViewCuts* views,
                      SharedSamples* shared) const {
    CastTrilinearAny(VoxelsOf<T>(batch_ctx), tile, rect, img, st, views, shared);
  }

  // views: trilinear only.
  void CastAnyTile(const Rect& tile, const Rect& rect, CellImage* img, RenderStats* st, const ViewCuts* views = nullptr,
                   SharedSamples* shared = nullptr) const {
    if (s.sampler == Sampler::kTrilinear && gradients->direct()) {
      switch (brick.type) {
        case ScalarType::kU8: CastDirectTile<uint8_t>(tile, rect, img, st, views, shared); break;
        case ScalarType::kU16: CastDirectTile<uint16_t>(tile, rect, img, st, views, shared); break;
        case ScalarType::kI16: CastDirectTile<int16_t>(tile, rect, img, st, views, shared); break;
        case ScalarType::kF32: CastDirectTile<float>(tile, rect, img, st, views, shared); break;
      }
      return;
    }
    if (s.sampler == Sampler::kTrilinear && gradients->bricked()) {
      if (gradients->compact()) CastTrilinearAny(BrickedOf<int16_t>(batch_ctx), tile, rect, img, st, views, shared);
      else CastTrilinearAny(BrickedOf<float>(batch_ctx), tile, rect, img, st, views, shared);
      return;
    }
    if (s.sampler == Sampler::kTrilinear) {
      if (gradients->compact()) CastTrilinearTile<int16_t>(tile, rect, img, st, views, shared);
      else CastTrilinearTile<float>(tile, rect, img, st, views, shared);
      return;
    }
    switch (brick.type) {
      case ScalarType::kU8: CastNearestTile<uint8_t>(tile, rect, img, st); break;
      case ScalarType::kU16: CastNearestTile<uint16_t>(tile, rect, img, st); break;
      case ScalarType::kI16: CastNearestTile<int16_t>(tile, rect, img, st); break;
      case ScalarType::kF32: CastNearestTile<float>(tile, rect, img, st); break;
    }
  }
};


// ---- Renderer ---------------------------------------------------------------------------------------

Brick WholeBrick(const Volume& v) {
  Brick b;
  b.type = v.type;
  b.full_dims = v.dims;
  b.spacing = v.spacing;
  b.dims = v.dims;
  b.data = v.data.data();
  return b;
}

namespace {

// The values the classification table spans: the transfer function's control points (values
// beyond take the end entries).
void TableSpan(const TransferFunction& tf, double* lo, double* hi) {
  *lo = tf.opacity.front().value, *hi = tf.opacity.back().value;
  if (!tf.color.empty()) {
    *lo = std::min(*lo, tf.color.front().value);
    *hi = std::max(*hi, tf.color.back().value);
  }
  if (!(*hi > *lo)) *hi = *lo + 1;
}

}  // namespace

OpacityRanges::OpacityRanges(const TransferFunction& tf) {
  double lo = 0, hi = 0;
  TableSpan(tf, &lo, &hi);
  lo_ = static_cast<float>(lo);
  scale_ = static_cast<float>((kTableSize - 1) / (hi - lo));
  nonzero_.assign(kTableSize + 1, 0);
  TransferFunction::Sweep sweep(tf);
  for (int i = 0; i < kTableSize; ++i) {
    const double v = lo + (hi - lo) * i / (kTableSize - 1);
    const double a = std::clamp(sweep.Alpha(v), 0.0, 1.0);
    nonzero_[i + 1] = nonzero_[i] + (a > 0 ? 1 : 0);
  }
}

bool OpacityRanges::Empty(float lo, float hi) const {
  if (lo != lo || hi != hi) return true;  // a block of NaN voxels only: transparent
  const int i0 = TableIndex(lo, lo_, scale_), i1 = TableIndex(hi, lo_, scale_);
  return nonzero_[static_cast<size_t>(i1) + 1] == nonzero_[static_cast<size_t>(i0)];
}

Renderer::Renderer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Renderer::~Renderer() = default;
const ViewGeometry& Renderer::geometry() const { return impl_->geo; }
size_t Renderer::stale_blocks() const { return impl_->cls->stale; }

bool Renderer::PrepareRecords(const std::vector<VoxelBox>& boxes, const std::function<void()>& every,
                              int threads, const Rect* rays, uint64_t ticket) const {
  const Impl& m = *impl_;
  BrickedRecords* store = m.gradients ? m.gradients->bricked() : nullptr;
  if (!store) return true;
  if (!m.clear_ok) return false;
  // A run's entry is re-sampled one step back: at most `step` voxels on any axis (the step is
  // in units of the smallest spacing), so the lower corner moves by at most floor(step) + 1.
  const int reach = static_cast<int>(std::floor(m.s.step)) + 1;
  const std::vector<uint8_t>& near = m.cls->NearBricks(store->bricks(), reach);
  const Dims& nk = store->bricks();
  const int32_t* table = store->table();
  // With a ticket, once the store stamps (BrickedRecords::MustStamp), the made bricks a cell reads
  // are stamped: those of each box its rays can reach (one test a box: a cell's boxes are its
  // footprint's blocks), or with no boxes those its rays can reach (one test a brick).
  const auto attempt = [&](bool stamp) {
    std::vector<size_t> wanted, keep;  // to make; made (stamped, with a ticket)
    // Unstamped, a box that is one region whose near bricks were all made is passed over.
    uint64_t* done = stamp || boxes.empty() ? nullptr : m.cls->RegionsDone(nk);
    const uint64_t generation = done ? store->given_up() + 1 : 0;
    const int64_t R = Classification::kRegion;
    const int64_t rx = (nk[0] + R - 1) / R, ry = (nk[1] + R - 1) / R;
    auto add = [&](const Dims& lo, const Dims& hi) {
      bool box_meets = true;
      if (stamp && rays && !boxes.empty()) {
        const Vec3 blo = {lo[0] - 1.0, lo[1] - 1.0, lo[2] - 1.0}, bhi = {hi[0] + 1.0, hi[1] + 1.0, hi[2] + 1.0};
        box_meets = m.geo.BoxMayMeet(blo, bhi, rays->x, rays->y, rays->x + rays->w, rays->y + rays->h);
      }
      int64_t k0[3], k1[3];
      for (int a = 0; a < 3; ++a) {
        k0[a] = std::clamp<int64_t>(lo[a], 0, m.brick.dims[a]) / BrickedRecords::kSide;
        k1[a] = std::min<int64_t>(nk[a], (std::clamp<int64_t>(hi[a], 0, m.brick.dims[a]) + BrickedRecords::kSide - 1) /
                                             BrickedRecords::kSide);
      }
      size_t region = SIZE_MAX;
      if (done && k0[0] % R == 0 && k0[1] % R == 0 && k0[2] % R == 0 && k1[0] - k0[0] <= R && k1[1] - k0[1] <= R &&
          k1[2] - k0[2] <= R) {
        region = static_cast<size_t>((k0[2] / R * ry + k0[1] / R) * rx + k0[0] / R);
        if (__atomic_load_n(done + region, __ATOMIC_RELAXED) == generation) return;
      }
      bool all_made = true;
      for (int64_t z = k0[2]; z < k1[2]; ++z)
        for (int64_t y = k0[1]; y < k1[1]; ++y)
          for (int64_t x = k0[0]; x < k1[0]; ++x) {
            const size_t b = static_cast<size_t>((z * nk[1] + y) * nk[0] + x);
            if (!near[b]) continue;
            const bool made = __atomic_load_n(table + b, __ATOMIC_ACQUIRE) != BrickedRecords::kNone;
            all_made = all_made && made;
            if (made && (!stamp || !box_meets)) continue;
            if (made && !boxes.empty()) {
              keep.push_back(b);
              continue;
            }
            // A sample whose lower corner is in the brick lies in [8k - 0.5, 8k + 8] (the clamp to
            // the volume moves it by up to half a voxel), on a ray of one of the cell's pixels.
            if (rays) {
              constexpr double kS = BrickedRecords::kSide;
              const Vec3 blo = {kS * x - 1, kS * y - 1, kS * z - 1}, bhi = {kS * x + kS + 1, kS * y + kS + 1, kS * z + kS + 1};
              if (!m.geo.BoxMayMeet(blo, bhi, rays->x, rays->y, rays->x + rays->w, rays->y + rays->h)) continue;
            }
            (made ? keep : wanted).push_back(b);
          }
      if (region != SIZE_MAX && all_made) __atomic_store_n(done + region, generation, __ATOMIC_RELAXED);
    };
    if (boxes.empty()) add({0, 0, 0}, m.brick.dims);
    for (const VoxelBox& box : boxes) add(box.lo, box.hi);
    if (wanted.empty() && keep.empty()) return true;
    // (Boxes may overlap, so a brick may be listed twice: made once, stamped twice. `keep` is
    // left as it is: a cell names ten thousand made bricks and more, and sorting them for each
    // cell cost a server a fifth of its frame.)
    std::sort(wanted.begin(), wanted.end());
    wanted.erase(std::unique(wanted.begin(), wanted.end()), wanted.end());
    return store->Make(m.brick, wanted, every, threads, ticket, keep, stamp);
  };
  const bool stamp = ticket != 0 && store->MustStamp();
  if (attempt(stamp)) return true;
  // The store was full for the first time (nothing is given up while a ticket that has not
  // stamped is held): again, with this cell's reads stamped.
  return !stamp && ticket != 0 && store->MustStamp() && attempt(true);
}

Result<std::unique_ptr<Renderer>> Renderer::Create(const Brick& brick, const RenderSettings& settings,
                                                   std::shared_ptr<const BlockGrid> grid, const Renderer* previous,
                                                   std::shared_ptr<const GradientVolume> gradients) {
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(settings));
  for (int a = 0; a < 3; ++a) {
    if (brick.dims[a] < 1 || brick.full_dims[a] < 1 || brick.offset[a] < 0 ||
        brick.offset[a] + brick.dims[a] > brick.full_dims[a]) {
      return InvalidArgument("brick does not lie inside the volume on axis " + std::to_string(a));
    }
  }
  if (!brick.data) return InvalidArgument("brick has no data");
  auto impl = std::make_unique<Impl>(brick, settings);
  Impl& m = *impl;
  const double ref = std::min({brick.spacing[0], brick.spacing[1], brick.spacing[2]});
  m.dt = settings.step * ref;
  m.term = static_cast<float>(settings.termination);
  for (int a = 0; a < 3; ++a) m.inv_spacing2[a] = 0.5 / brick.spacing[a];
  if (!grid) grid = previous ? previous->impl_->cls->grid : BlockGrid::Build(brick, 1);
  const bool trilinear = settings.sampler == Sampler::kTrilinear;
  if (trilinear) {
    if (!gradients && previous && previous->impl_->gradients && !previous->impl_->gradients_partial &&
        previous->impl_->cls->grid == grid) {
      gradients = previous->impl_->gradients;
    }
    if (gradients && gradients->dims() != brick.dims) return InvalidArgument("the gradient volume is not of this brick");
    if (gradients && gradients->bricked() &&
        (brick.offset != Dims{0, 0, 0} || brick.dims != brick.full_dims || !settings.empty_space_skipping ||
         brick.type == ScalarType::kF32)) {
      return InvalidArgument("records by brick are for a whole integer volume rendered with empty-space skipping");
    }
    m.gradients = std::move(gradients);
  }
  // Without records given or shared, only those this frame's rays can read are made: near the
  // blocks its classification leaves non-empty (a render server's cell brick holds many voxels
  // its rays leap over). They serve this renderer only: its classification chose them.
  auto make_records = [&m, &brick]() {
    if (!m.gradients) {
      m.gradients_partial = m.s.empty_space_skipping;
      m.gradients = m.s.empty_space_skipping ? GradientVolume::BuildNearBlocks(brick, m.cls->grid->blocks,
                                                                               m.cls->block_empty)
                                             : GradientVolume::Build(brick, 1);
    }
  };
  if (settings.shading == Shading::kGradient && previous && previous->impl_->specular.size() == kSpecularTable + 1 &&
      previous->impl_->s.light.shininess == settings.light.shininess) {
    m.specular = previous->impl_->specular;  // the same table (a render server makes a renderer per cell)
  } else if (settings.shading == Shading::kGradient) {
    m.specular.resize(kSpecularTable + 1);
    for (int i = 0; i <= kSpecularTable; ++i) {
      m.specular[i] = static_cast<float>(std::pow(static_cast<double>(i) / kSpecularTable, settings.light.shininess));
    }
  }
  if (previous) {
    const Classification& p = *previous->impl_->cls;
    auto same_o = [](const auto& a, const auto& b) {
      return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](const auto& x, const auto& y) {
               return std::memcmp(&x, &y, sizeof x) == 0;
             });
    };
    if (p.step == settings.step && p.ref == ref && same_o(p.tf.opacity, settings.tf.opacity) &&
        same_o(p.tf.color, settings.tf.color)) {
      std::shared_ptr<const Classification> same = p.grid == grid ? previous->impl_->cls : Classification::Derive(p, grid);
      if (same) {
        m.cls = std::move(same);
        if (trilinear) make_records(), m.PrepareBatch();
        return std::unique_ptr<Renderer>(new Renderer(std::move(impl)));
      }
    }
  }
  auto cls = std::make_shared<Classification>();
  Classification& c = *cls;
  c.grid = std::move(grid);
  c.tf = settings.tf;
  c.step = settings.step;
  c.ref = ref;
  double lo = 0, hi = 0;
  TableSpan(settings.tf, &lo, &hi);
  c.ranges = std::make_shared<const OpacityRanges>(settings.tf);
  const OpacityRanges& ranges = *c.ranges;
  c.lo = ranges.lo();
  c.scale = ranges.scale();
  c.table.resize(kTableSize);
  c.sigma.resize(kTableSize);
  TransferFunction::Sweep sweep(settings.tf);
  for (int i = 0; i < kTableSize; ++i) {
    const double v = lo + (hi - lo) * i / (kTableSize - 1);
    const double a = std::clamp(sweep.Alpha(v), 0.0, 1.0);
    const auto col = sweep.Color(v);
    // pow(1, step) is 1 for every step: transparent entries (most of a CT preset's) skip it.
    const double corrected = a >= 1.0 ? 1.0 : a <= 0.0 ? 0.0 : 1.0 - std::pow(1.0 - a, settings.step);
    c.table[i] = {static_cast<float>(col[0]), static_cast<float>(col[1]), static_cast<float>(col[2]),
                  static_cast<float>(corrected)};
    c.sigma[i] = a <= 0 ? 0.0f : a >= 1.0 ? 1e30f : static_cast<float>(-std::log1p(-a) / ref);
  }
  c.nonzero_up.assign(kTableSize, kTableSize);
  c.nonzero_down.assign(kTableSize, -1);
  for (int i = kTableSize - 1, next = kTableSize; i >= 0; --i) {
    if (c.table[i].a > 0) next = i;
    c.nonzero_up[i] = next;
  }
  for (int i = 0, prev = -1; i < kTableSize; ++i) {
    if (c.table[i].a > 0) prev = i;
    c.nonzero_down[i] = prev;
  }
  m.cls = cls;  // Index() reads the table range through cls
  const size_t nb = c.grid->min.size();
  c.block_empty.assign(nb, 0);
  for (size_t b = 0; b < nb; ++b) c.block_empty[b] = ranges.Empty(c.grid->min[b], c.grid->max[b]);
  c.block_dist = ChebyshevDistance(c.block_empty, c.grid->blocks);
  if (trilinear) make_records(), m.PrepareBatch();
  return std::unique_ptr<Renderer>(new Renderer(std::move(impl)));
}

// Tile t of `rect`, `tx` tiles a row (the last ones in a row and column cut at its edges).
static Rect TileOf(const Rect& rect, int tx, int64_t t) {
  Rect tile;
  tile.x = rect.x + static_cast<int>(t % tx) * kTile;
  tile.y = rect.y + static_cast<int>(t / tx) * kTile;
  tile.w = std::min(kTile, rect.x + rect.w - tile.x);
  tile.h = std::min(kTile, rect.y + rect.h - tile.y);
  return tile;
}

// "Nothing hit" everywhere in `rect`.
static CellImage BlankCell(const Rect& rect) {
  CellImage img;
  img.rect = rect;
  const size_t n = static_cast<size_t>(rect.w) * rect.h;
  img.rgba.assign(n * 4, 0);
  img.depth.assign(n, kNoDepth);
  img.value.assign(n, 0);
  return img;
}

CellImage Renderer::Cast(const Rect& rect, int threads, RenderStats* stats, const Progress& progress) const {
  const auto start = std::chrono::steady_clock::now();
  CellImage img = BlankCell(rect);
  const int tx = (rect.w + kTile - 1) / kTile, ty = (rect.h + kTile - 1) / kTile;
  const int64_t tiles = static_cast<int64_t>(tx) * ty;
  std::vector<RenderStats> per_tile(static_cast<size_t>(tiles));
  ParallelFor(threads, tiles, [&](int64_t t) {
    impl_->CastAnyTile(TileOf(rect, tx, t), rect, &img, &per_tile[static_cast<size_t>(t)]);
  }, progress);
  if (stats) {
    for (const auto& s : per_tile) stats->Add(s);  // per tile: no shared counters while casting
    stats->seconds += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }
  return img;
}

std::vector<CellImage> Renderer::CastViews(const Rect& rect, const ViewCuts& views, int threads,
                                           std::vector<RenderStats>* stats, SharedSamples* shared,
                                           const Progress& progress) const {
  const auto start = std::chrono::steady_clock::now();
  const size_t nv = views.size();
  std::vector<CellImage> imgs;
  std::vector<RenderStats> st(nv);
  if (impl_->s.sampler != Sampler::kTrilinear) {
    // The nearest caster walks voxels, not batches of samples: view by view, each with this
    // renderer's classification.
    for (size_t v = 0; v < nv; ++v) {
      RenderSettings one = impl_->s;
      one.cutaways = views[v];
      auto r = Create(impl_->brick, one, impl_->cls->grid, this, impl_->gradients);
      imgs.push_back(r.ok() ? r.value()->Cast(rect, threads, &st[v], progress) : BlankCell(rect));
    }
  } else {
    for (size_t v = 0; v < nv; ++v) imgs.push_back(BlankCell(rect));
    const int tx = (rect.w + kTile - 1) / kTile, ty = (rect.h + kTile - 1) / kTile;
    const int64_t tiles = static_cast<int64_t>(tx) * ty;
    const int64_t groups = static_cast<int64_t>((nv + kMaxViews - 1) / kMaxViews);
    for (int64_t g = 0; g < groups; ++g) {
      const size_t first = static_cast<size_t>(g) * kMaxViews, count = std::min<size_t>(kMaxViews, nv - first);
      const ViewCuts group(views.begin() + static_cast<std::ptrdiff_t>(first),
                           views.begin() + static_cast<std::ptrdiff_t>(first + count));
      std::vector<RenderStats> per_tile(static_cast<size_t>(tiles) * count);
      std::vector<SharedSamples> per_tile_shared(static_cast<size_t>(tiles));
      Progress pass_progress;
      if (progress) pass_progress = [&](int64_t done, int64_t) { progress(g * tiles + done, groups * tiles); };
      ParallelFor(threads, tiles, [&](int64_t t) {
        const size_t ti = static_cast<size_t>(t);
        impl_->CastAnyTile(TileOf(rect, tx, t), rect, &imgs[first], &per_tile[ti * count], &group, &per_tile_shared[ti]);
      }, pass_progress);
      for (int64_t t = 0; t < tiles; ++t) {
        for (size_t v = 0; v < count; ++v) st[first + v].Add(per_tile[static_cast<size_t>(t) * count + v]);
        if (shared) shared->Add(per_tile_shared[static_cast<size_t>(t)]);
      }
    }
    // One pass served every view: each took all of it.
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    for (auto& x : st) x.seconds = seconds;
  }
  if (stats) {
    stats->resize(nv);
    for (size_t v = 0; v < nv; ++v) (*stats)[v].Add(st[v]);
  }
  return imgs;
}

// The z-buffer shader needs the depth of the pixels around the region: cast one more each side.
static Rect CastRect(const RenderSettings& settings, const Rect& rect) {
  Rect cast_rect = rect;
  if (settings.shading == Shading::kZBuffer) {
    cast_rect.x = std::max(0, rect.x - 1);
    cast_rect.y = std::max(0, rect.y - 1);
    cast_rect.w = std::min(settings.width, rect.x + rect.w + 1) - cast_rect.x;
    cast_rect.h = std::min(settings.height, rect.y + rect.h + 1) - cast_rect.y;
  }
  return cast_rect;
}

// Render's pixels from its cast (of CastRect's rectangle): z-buffer shading (when chosen) and
// compositing, in bands of rows on `threads` threads (per pixel, so the bytes do not depend on
// the banding). `out` holds the cast's stats.
static void ShadeAndComposite(const RenderSettings& settings, const ViewGeometry& geo, const CellImage& cast,
                              const Rect& rect, int threads, RenderedImage* out) {
  const Rect& cast_rect = cast.rect;
  const bool zbuffer = settings.shading == Shading::kZBuffer;
  out->width = rect.w;
  out->height = rect.h;
  out->rgba.resize(static_cast<size_t>(rect.w) * rect.h * 4);
  out->depth.resize(static_cast<size_t>(rect.w) * rect.h);
  constexpr int kBand = 16;
  const int bands = (rect.h + kBand - 1) / kBand;
  // What shading and compositing each took, summed over the bands, splits the pass's wall time.
  std::vector<double> shade_s(static_cast<size_t>(bands)), composite_s(static_cast<size_t>(bands));
  const auto pass_start = std::chrono::steady_clock::now();
  ParallelFor(threads, bands, [&](int64_t band) {
    Rect r = rect;
    r.y = rect.y + static_cast<int>(band) * kBand;
    r.h = std::min(kBand, rect.y + rect.h - r.y);
    std::vector<uint8_t> pre;
    const auto t0 = std::chrono::steady_clock::now();
    if (zbuffer) {
      pre = ShadeZBuffer(cast, r, geo, settings.light);
    } else {
      pre.resize(static_cast<size_t>(r.w) * r.h * 4);
      for (int y = 0; y < r.h; ++y) {
        const size_t from = (static_cast<size_t>(r.y + y - cast_rect.y) * cast_rect.w + (r.x - cast_rect.x)) * 4;
        std::copy_n(&cast.rgba[from], static_cast<size_t>(r.w) * 4, &pre[static_cast<size_t>(y) * r.w * 4]);
      }
    }
    const auto t1 = std::chrono::steady_clock::now();
    const std::vector<uint8_t> final_rgba = Composite(pre, settings.background);
    for (int y = 0; y < r.h; ++y) {
      const size_t row = static_cast<size_t>(r.y - rect.y + y) * rect.w;
      std::copy_n(&final_rgba[static_cast<size_t>(y) * r.w * 4], static_cast<size_t>(r.w) * 4, &out->rgba[row * 4]);
      const size_t from = static_cast<size_t>(r.y + y - cast_rect.y) * cast_rect.w + (r.x - cast_rect.x);
      std::copy_n(&cast.depth[from], static_cast<size_t>(r.w), &out->depth[row]);
    }
    const auto t2 = std::chrono::steady_clock::now();
    if (zbuffer) shade_s[static_cast<size_t>(band)] = std::chrono::duration<double>(t1 - t0).count();
    composite_s[static_cast<size_t>(band)] = std::chrono::duration<double>(t2 - t1).count();
  });
  const double pass = std::chrono::duration<double>(std::chrono::steady_clock::now() - pass_start).count();
  double shade = 0, composite = 0;
  for (int b = 0; b < bands; ++b) shade += shade_s[static_cast<size_t>(b)], composite += composite_s[static_cast<size_t>(b)];
  const double share = shade + composite > 0 ? shade / (shade + composite) : 0;
  out->stats.shade_seconds = pass * share;
  out->stats.composite_seconds = pass * (1 - share);
}

RenderedImage Renderer::Render(const Rect& rect, int threads, const Progress& progress) const {
  RenderedImage out;
  const CellImage cast = Cast(CastRect(impl_->s, rect), threads, &out.stats, progress);
  ShadeAndComposite(impl_->s, impl_->geo, cast, rect, threads, &out);
  return out;
}

std::vector<RenderedImage> Renderer::RenderViews(const Rect& rect, const ViewCuts& views, int threads,
                                                 SharedSamples* shared, const Progress& progress) const {
  std::vector<RenderStats> stats;
  const std::vector<CellImage> casts = CastViews(CastRect(impl_->s, rect), views, threads, &stats, shared, progress);
  std::vector<RenderedImage> out(views.size());
  for (size_t v = 0; v < views.size(); ++v) {
    out[v].stats = stats[v];
    ShadeAndComposite(impl_->s, impl_->geo, casts[v], rect, threads, &out[v]);
  }
  return out;
}

bool SameButCutaways(const RenderSettings& a, const RenderSettings& b) {
  RenderSettings c = a;
  c.cutaways = b.cutaways;
  return c == b;
}

std::string RectText(const Rect& r) {
  return std::to_string(r.w) + "x" + std::to_string(r.h) + "+" + std::to_string(r.x) + "+" + std::to_string(r.y);
}

Result<RenderedImage> RenderRegion(const Brick& brick, const RenderSettings& settings, const Rect& rect,
                                   int threads) {
  if (rect.w < 1 || rect.h < 1 || rect.x < 0 || rect.y < 0 || rect.x + rect.w > settings.width ||
      rect.y + rect.h > settings.height) {
    return InvalidArgument("region " + RectText(rect) + " is not inside the " + std::to_string(settings.width) + "x" +
                           std::to_string(settings.height) + " image");
  }
  auto renderer = Renderer::Create(brick, settings, BlockGrid::Build(brick, threads), nullptr,
                                   settings.sampler == Sampler::kTrilinear ? GradientVolume::Build(brick, threads) : nullptr);
  if (!renderer.ok()) return renderer.status();
  return renderer.value()->Render(rect, threads);
}

Result<RenderedImage> RenderImage(const Volume& volume, const RenderSettings& settings, int threads) {
  return RenderRegion(WholeBrick(volume), settings, Rect{0, 0, settings.width, settings.height}, threads);
}

}  // namespace shastra
