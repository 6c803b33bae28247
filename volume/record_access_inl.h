// The trilinear sample of one position from a GradientVolume's records, four channels (value, then
// the x, y, z differences) in one SSE2 register, and the transfer-function table index: the
// per-sample arithmetic that the batch kernels (cast_batch.h) do eight lanes at a time. Used by
// renderer.cc (a run's entry is placed by re-sampling the previous position) and by the SSE2
// kernel, which samples one position at a time. Internal linkage: included by baseline-ISA files.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>

#if defined(__SSE2__)
#include <emmintrin.h>
#endif

#include "volume/cast_batch.h"

namespace shastra {
namespace {

#ifndef SHASTRA_INLINE
#define SHASTRA_INLINE inline __attribute__((always_inline))
#endif

// Four floats: a voxel record of GradientVolume (value, then the x, y, z differences) or a sample
// of them. The operations on it are the scalar ones lane by lane (SSE2, no fused multiply-add:
// -ffp-contract=off), so lane 0 is bit for bit the scalar trilinear interpolation of the values.
using F4 = float __attribute__((vector_size(16)));
using S4 = int16_t __attribute__((vector_size(8)));


// Records are loaded as floats times kRecordScale<S>: int16 ones as 65536 v, which a 16-bit
// unpack below a zero half gives without a shift. Scaling by a power of two commutes exactly with
// the interpolation's +, - and * (no overflow: |v| <= 32768; no subnormals), so the sample times
// 1 / 65536 is bit for bit the interpolation of v itself.
template <typename S>
constexpr float kRecordScale = std::is_same_v<S, int16_t> ? 65536.0f : 1.0f;

// Two neighbouring records along x (the corners x0 and x0 + 1 of one row).
template <typename S>
SHASTRA_INLINE void LoadPair(const S* p, F4* lo, F4* hi) {
  if constexpr (std::is_same_v<S, int16_t>) {
#if defined(__SSE2__)
    const __m128i v = _mm_loadu_si128(reinterpret_cast<const __m128i*>(p));
    *lo = reinterpret_cast<F4>(_mm_cvtepi32_ps(_mm_unpacklo_epi16(_mm_setzero_si128(), v)));
    *hi = reinterpret_cast<F4>(_mm_cvtepi32_ps(_mm_unpackhi_epi16(_mm_setzero_si128(), v)));
#else
    S4 a, b;
    std::memcpy(&a, p, sizeof a);
    std::memcpy(&b, p + 4, sizeof b);
    *lo = __builtin_convertvector(a, F4) * kRecordScale<S>, *hi = __builtin_convertvector(b, F4) * kRecordScale<S>;
#endif
  } else {
    std::memcpy(lo, p, sizeof *lo);
    std::memcpy(hi, p + 4, sizeof *hi);
  }
}

template <typename S>
SHASTRA_INLINE F4 LoadRecord(const S* p) {
  if constexpr (std::is_same_v<S, int16_t>) {
#if defined(__SSE2__)
    const __m128i w = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(p));
    return reinterpret_cast<F4>(_mm_cvtepi32_ps(_mm_unpacklo_epi16(_mm_setzero_si128(), w)));
#else
    S4 v;
    std::memcpy(&v, p, sizeof v);
    return __builtin_convertvector(v, F4) * kRecordScale<S>;
#endif
  } else {
    F4 v;
    std::memcpy(&v, p, sizeof v);
    return v;
  }
}

using I4 = int32_t __attribute__((vector_size(16)));

// Lane-wise max(p, 0) and min(p, m) with std::max / std::min's results for finite positions.
SHASTRA_INLINE F4 ClampLanes(F4 p, F4 m) {
#if defined(__SSE2__)
  return reinterpret_cast<F4>(_mm_min_ps(_mm_max_ps(reinterpret_cast<__m128>(p), _mm_setzero_ps()),
                                         reinterpret_cast<__m128>(m)));
#else
  const F4 zero = {0, 0, 0, 0};
  p = p < zero ? zero : p;
  return m < p ? m : p;
#endif
}

// True when lanes 0..2 of the mask are all set.
SHASTRA_INLINE bool All3(I4 mask) {
#if defined(__SSE2__)
  return (_mm_movemask_ps(reinterpret_cast<__m128>(mask)) & 7) == 7;
#else
  return mask[0] && mask[1] && mask[2];
#endif
}

// The trilinear interpolation of eight corners (cXYZ: the corner at x0 + X, y0 + Y, z0 + Z) at
// the fractions in lanes 0..2 of f, channel by channel: along x, then y, then z (the scalar order).
SHASTRA_INLINE F4 Interpolate(F4 f, F4 c000, F4 c100, F4 c010, F4 c110, F4 c001, F4 c101, F4 c011, F4 c111) {
  // Lane a of f in every lane (clang, which builds the fuzzers, spells GCC's shuffle otherwise).
#if defined(__clang__)
  const F4 vx = __builtin_shufflevector(f, f, 0, 0, 0, 0);
  const F4 vy = __builtin_shufflevector(f, f, 1, 1, 1, 1);
  const F4 vz = __builtin_shufflevector(f, f, 2, 2, 2, 2);
#else
  const F4 vx = __builtin_shuffle(f, I4{0, 0, 0, 0});
  const F4 vy = __builtin_shuffle(f, I4{1, 1, 1, 1});
  const F4 vz = __builtin_shuffle(f, I4{2, 2, 2, 2});
#endif
  const F4 c00 = c000 + vx * (c100 - c000);
  const F4 c01 = c010 + vx * (c110 - c010);
  const F4 c10 = c001 + vx * (c101 - c001);
  const F4 c11 = c011 + vx * (c111 - c011);
  const F4 c0 = c00 + vy * (c01 - c00);
  const F4 c1 = c10 + vy * (c11 - c10);
  return c0 + vz * (c1 - c0);
}

// The trilinear sample of the records whose corner (x0, y0, z0) is at q, rows sy and slices sz
// (elements) apart, at the fractions f: the two corners of each of four rows, interpolated, and
// the int16 records' scale taken back out.
template <typename S>
SHASTRA_INLINE F4 SampleRows(const S* q, int64_t sy, int64_t sz, F4 f) {
  F4 c000, c100, c010, c110, c001, c101, c011, c111;
  LoadPair(q, &c000, &c100);
  LoadPair(q + sy, &c010, &c110);
  q += sz;
  LoadPair(q, &c001, &c101);
  LoadPair(q + sy, &c011, &c111);
  const F4 c = Interpolate(f, c000, c100, c010, c110, c001, c101, c011, c111);
  if constexpr (std::is_same_v<S, int16_t>) return c * (1.0f / kRecordScale<S>);
  else return c;
}

// Trilinear samples of a GradientVolume at full-volume positions (x, y, z, 0) (clamp to edge),
// four lanes at once. The common case, all eight corners inside the brick, takes one branch and
// no clamps. Lane for lane the scalar arithmetic: x, then y, then z.
template <typename S>
struct RecordAccess {
  const S* data;  // 4 per voxel
  I4 off;         // brick offset in the full volume (lane 3: 0)
  I4 last;        // brick dims - 1 (lane 3: 1), the fast path's bound
  F4 fmax;        // full dims - 1: the clamp-to-edge limits (lane 3: 0)
  int bdim[3];
  int64_t sy, sz;  // strides in elements (4 per voxel)

  SHASTRA_INLINE F4 Sample(F4 p) const {
    p = ClampLanes(p, fmax);
    const I4 i = __builtin_convertvector(p, I4);  // truncation: p >= 0
    const F4 f = p - __builtin_convertvector(i, F4);
    const I4 local = i - off;
    const int x0 = local[0], y0 = local[1], z0 = local[2];
    const I4 zero = {0, 0, 0, 0};
    if (All3((local >= zero) & (local < last))) return SampleRows(data + z0 * sz + y0 * sy + 4 * x0, sy, sz, f);
    const int64_t cx = std::clamp(x0, 0, bdim[0] - 1), cy = std::clamp(y0, 0, bdim[1] - 1),
                  cz = std::clamp(z0, 0, bdim[2] - 1);
    const int64_t x1 = std::min<int64_t>(cx + 1, bdim[0] - 1), y1 = std::min<int64_t>(cy + 1, bdim[1] - 1),
                  z1 = std::min<int64_t>(cz + 1, bdim[2] - 1);
    const S* p0 = data + cz * sz;
    const S* p1 = data + z1 * sz;
    const F4 c000 = LoadRecord(p0 + cy * sy + 4 * cx), c100 = LoadRecord(p0 + cy * sy + 4 * x1);
    const F4 c010 = LoadRecord(p0 + y1 * sy + 4 * cx), c110 = LoadRecord(p0 + y1 * sy + 4 * x1);
    const F4 c001 = LoadRecord(p1 + cy * sy + 4 * cx), c101 = LoadRecord(p1 + cy * sy + 4 * x1);
    const F4 c011 = LoadRecord(p1 + y1 * sy + 4 * cx), c111 = LoadRecord(p1 + y1 * sy + 4 * x1);
    const F4 c = Interpolate(f, c000, c100, c010, c110, c001, c101, c011, c111);
    if constexpr (std::is_same_v<S, int16_t>) return c * (1.0f / kRecordScale<S>);
    else return c;
  }
};

// The records a batch kernel's context describes, for one position at a time.
template <typename S>
RecordAccess<S> RecordsOf(const cast::Context& c) {
  RecordAccess<S> a;
  a.data = static_cast<const S*>(c.records);
  for (int k = 0; k < 3; ++k) {
    a.off[k] = c.off[k];
    a.last[k] = c.last[k];
    a.fmax[k] = c.fmax[k];
    a.bdim[k] = c.bdim[k];
  }
  a.off[3] = 0, a.last[3] = 1, a.fmax[3] = 0;
  a.sy = c.sy, a.sz = c.sz;
  return a;
}

// Trilinear samples of records kept by brick (volume/bricked_records.h) at full-volume positions
// (clamp to edge), for a renderer of the whole volume: the sample's lower corner picks the brick,
// whose 9^3 records hold all eight corners (the far faces' clamp included), so there is no edge
// case; the same corners, in the same rows, as RecordAccess<S> reads from the flat records.
template <typename S>
struct BrickedAccess {
  const char* pool;
  const int32_t* at;  // per brick: byte offset in pool, < 0: not made (read `clear` instead)
  int32_t clear;
  int32_t nbx, nbxy;
  F4 fmax;  // full dims - 1 (lane 3: 0)

  static constexpr int64_t kSy = 4 * 9, kSz = 4 * 81;  // record strides in elements

  SHASTRA_INLINE F4 Sample(F4 p) const {
    p = ClampLanes(p, fmax);
    const I4 i = __builtin_convertvector(p, I4);  // truncation: p >= 0
    const F4 f = p - __builtin_convertvector(i, F4);
    const int x0 = i[0], y0 = i[1], z0 = i[2];
    const int32_t b = (z0 >> 3) * nbxy + (y0 >> 3) * nbx + (x0 >> 3);
    const int32_t o = __atomic_load_n(at + b, __ATOMIC_RELAXED);
    const S* q = reinterpret_cast<const S*>(pool + (o < 0 ? clear : o)) +
                 (((z0 & 7) * 81 + (y0 & 7) * 9 + (x0 & 7)) * 4);
    return SampleRows(q, kSy, kSz, f);
  }
};

template <typename S>
BrickedAccess<S> BrickedOf(const cast::Context& c) {
  BrickedAccess<S> a;
  a.pool = static_cast<const char*>(c.records);
  a.at = c.brick_at;
  a.clear = c.clear_at;
  a.nbx = c.nbx, a.nbxy = c.nbxy;
  for (int k = 0; k < 3; ++k) a.fmax[k] = c.fmax[k];
  a.fmax[3] = 0;
  return a;
}

// Trilinear samples straight from a brick's voxels, for a volume without records
// (GradientVolume::Direct): the channels RecordAccess<S> returns from the records that
// GradientVolume::Build makes of the same voxels, bit for bit (value, then v(i+1) - v(i-1) per
// axis with the neighbours clamped into the brick; integer differences are exact in float, and
// the int16 records' scale by 65536 commutes exactly with the interpolation), with no memory but
// the voxels'. Each corner's differences are taken from its neighbours at every sample.
template <typename T>
struct VoxelTrilinear {
  const T* data;   // the brick's voxels, x fastest
  I4 off;          // brick offset in the full volume (lane 3: 0)
  I4 inner;        // brick dims - 2 (lane 3: 2): corners and their neighbours inside, no clamps
  F4 fmax;         // full dims - 1: the clamp-to-edge limits (lane 3: 0)
  int bdim[3];
  int64_t sy, sz;  // strides in voxels

  using Diff = std::conditional_t<std::is_floating_point_v<T>, float, int32_t>;
  // The record of the voxel at c, its neighbours at the given offsets (0 where clamped).
  static SHASTRA_INLINE F4 Record(const T* c, int64_t xm, int64_t xp, int64_t ym, int64_t yp, int64_t zm,
                                  int64_t zp) {
    return F4{static_cast<float>(c[0]), static_cast<float>(static_cast<Diff>(c[xp]) - static_cast<Diff>(c[xm])),
              static_cast<float>(static_cast<Diff>(c[yp]) - static_cast<Diff>(c[ym])),
              static_cast<float>(static_cast<Diff>(c[zp]) - static_cast<Diff>(c[zm]))};
  }
  // The record of brick voxel (x, y, z), which lies inside the brick.
  SHASTRA_INLINE F4 ClampedRecord(int64_t x, int64_t y, int64_t z) const {
    return Record(data + z * sz + y * sy + x, x > 0 ? -1 : 0, x < bdim[0] - 1 ? 1 : 0, y > 0 ? -sy : 0,
                  y < bdim[1] - 1 ? sy : 0, z > 0 ? -sz : 0, z < bdim[2] - 1 ? sz : 0);
  }

  SHASTRA_INLINE F4 Sample(F4 p) const {
    p = ClampLanes(p, fmax);
    const I4 i = __builtin_convertvector(p, I4);  // truncation: p >= 0
    const F4 f = p - __builtin_convertvector(i, F4);
    const I4 local = i - off;
    const int x0 = local[0], y0 = local[1], z0 = local[2];
    F4 c000, c100, c010, c110, c001, c101, c011, c111;
    const I4 one = {1, 1, 1, 1};
    if (All3((local >= one) & (local < inner))) {
      const T* q = data + z0 * sz + y0 * sy + x0;
      const int64_t ys = sy, zs = sz;
      c000 = Record(q, -1, 1, -ys, ys, -zs, zs), c100 = Record(q + 1, -1, 1, -ys, ys, -zs, zs);
      c010 = Record(q + ys, -1, 1, -ys, ys, -zs, zs), c110 = Record(q + ys + 1, -1, 1, -ys, ys, -zs, zs);
      q += zs;
      c001 = Record(q, -1, 1, -ys, ys, -zs, zs), c101 = Record(q + 1, -1, 1, -ys, ys, -zs, zs);
      c011 = Record(q + ys, -1, 1, -ys, ys, -zs, zs), c111 = Record(q + ys + 1, -1, 1, -ys, ys, -zs, zs);
    } else {
      // RecordAccess's corners: clamped into the brick.
      const int64_t cx = std::clamp(x0, 0, bdim[0] - 1), cy = std::clamp(y0, 0, bdim[1] - 1),
                    cz = std::clamp(z0, 0, bdim[2] - 1);
      const int64_t x1 = std::min<int64_t>(cx + 1, bdim[0] - 1), y1 = std::min<int64_t>(cy + 1, bdim[1] - 1),
                    z1 = std::min<int64_t>(cz + 1, bdim[2] - 1);
      c000 = ClampedRecord(cx, cy, cz), c100 = ClampedRecord(x1, cy, cz);
      c010 = ClampedRecord(cx, y1, cz), c110 = ClampedRecord(x1, y1, cz);
      c001 = ClampedRecord(cx, cy, z1), c101 = ClampedRecord(x1, cy, z1);
      c011 = ClampedRecord(cx, y1, z1), c111 = ClampedRecord(x1, y1, z1);
    }
    return Interpolate(f, c000, c100, c010, c110, c001, c101, c011, c111);
  }
};

// The voxels a batch kernel's context describes, for one position at a time.
template <typename T>
VoxelTrilinear<T> VoxelsOf(const cast::Context& c) {
  VoxelTrilinear<T> a;
  a.data = static_cast<const T*>(c.voxels);
  for (int k = 0; k < 3; ++k) {
    a.off[k] = c.off[k];
    a.inner[k] = c.bdim[k] - 2;
    a.fmax[k] = c.fmax[k];
    a.bdim[k] = c.bdim[k];
  }
  a.off[3] = 0, a.inner[3] = 2, a.fmax[3] = 0;
  a.sy = c.vsy, a.sz = c.vsz;
  return a;
}

// The table entry of value v: clamped as a float first, so that every float (the whole range a
// grid of BlockGrid::Unknown spans, NaN) gives an index inside the table. One max and one min
// (x > 0 ? x : 0 gives 0 for NaN, as maxss does).
SHASTRA_INLINE int TableIndex(float v, float lo, float scale) {
  float f = (v - lo) * scale + 0.5f;
  f = f > 0.0f ? f : 0.0f;
  f = f < static_cast<float>(cast::kTableSize - 1) ? f : static_cast<float>(cast::kTableSize - 1);
  return static_cast<int>(f);
}

// What Light reads, gathered once per ray so that it stays in registers.
struct Shade {
  float l[3];                          // light direction, towards the eye
  float ambient, diffuse, specular;
  const float* table;                  // cast::kSpecularTable + 1 entries: (i / steps)^shininess
};

// Specular highlight d^shininess through the table over d in [0, 1], linearly interpolated: a
// powf per shaded sample was a sixth of a frame. The error is below 1e-4 for shininess up to 128.
SHASTRA_INLINE float Specular(const float* table, float d) {
  float f = std::min(d, 1.0f) * static_cast<float>(cast::kSpecularTable);
  // A NaN gradient (non-finite voxels) reads the table's first entry: a NaN must not reach the
  // conversion to int (undefined; the fuzzer found it).
  f = f > 0.0f ? f : 0.0f;
  const int i = std::min(static_cast<int>(f), cast::kSpecularTable - 1);
  const float t = f - static_cast<float>(i);
  return table[i] + t * (table[i + 1] - table[i]);
}

// Blinn-Phong with a headlight (light and eye along -dir): two-sided, so h == l. Lane for lane
// the arithmetic of the batch kernels' lighting.
SHASTRA_INLINE void Light(const Shade& c, float nx, float ny, float nz, float* r, float* g, float* b) {
  const float len = std::sqrt(nx * nx + ny * ny + nz * nz);
  float diffuse = 1.0f, spec = 0.0f;
  if (len > 1e-6f) {
    diffuse = std::fabs(nx * c.l[0] + ny * c.l[1] + nz * c.l[2]) / len;
    spec = Specular(c.table, diffuse);
  }
  const float f = c.ambient + c.diffuse * diffuse;
  const float add = c.specular * spec;
  *r = std::min(1.0f, *r * f + add);
  *g = std::min(1.0f, *g * f + add);
  *b = std::min(1.0f, *b * f + add);
}

// Eight samples of one ray, one position at a time (Access: RecordAccess<S> or
// VoxelTrilinear<T>): the SSE2 kernels, and every target's kernels for volumes without records.
template <typename Access, bool kGradient>
SHASTRA_INLINE void SampleEight(const Access& vox, const cast::Context& c, const cast::RayConsts& ray, int32_t k,
                                cast::Batch* out) {
  const F4 e4 = {ray.e[0], ray.e[1], ray.e[2], 0}, d4 = {ray.d[0], ray.d[1], ray.d[2], 0};
  const F4 gscale = {1.0f, c.gscale[0], c.gscale[1], c.gscale[2]};
  const Shade shade = {{ray.l[0], ray.l[1], ray.l[2]}, c.ambient, c.diffuse, c.specular, c.spec};
  unsigned opaque = 0;
  for (int j = 0; j < cast::kLanes; ++j) {
    const float kk = static_cast<float>(k + j) + ray.offset;
    const F4 sample = vox.Sample(e4 + F4{kk, kk, kk, kk} * d4);
    const float v = sample[0];
    const cast::TableEntry& e = c.table[TableIndex(v, c.lo, c.scale)];
    const float a = v == v ? e.a : 0.0f;  // a NaN sample is fully transparent (as Finish)
    float r = e.r, g = e.g, b = e.b;
    if (kGradient && a > 0.0f) {
      const F4 n = sample * gscale;
      Light(shade, n[1], n[2], n[3], &r, &g, &b);
    }
    out->v[j] = v, out->a[j] = a, out->r[j] = r, out->g[j] = g, out->b[j] = b;
    opaque |= (a > 0.0f ? 1u : 0u) << j;
  }
  out->opaque = opaque;
}

template <typename T, bool kGradient>
void DirectBatch(const cast::Context& c, const cast::RayConsts& ray, int32_t k, cast::Batch* out) {
  SampleEight<VoxelTrilinear<T>, kGradient>(VoxelsOf<T>(c), c, ray, k, out);
}

template <typename S, bool kGradient>
void BrickedBatch(const cast::Context& c, const cast::RayConsts& ray, int32_t k, cast::Batch* out) {
  SampleEight<BrickedAccess<S>, kGradient>(BrickedOf<S>(c), c, ray, k, out);
}

// Indexed by float records, then gradient shading.
constexpr cast::BatchFn kBrickedBatchFns[2][2] = {{BrickedBatch<int16_t, false>, BrickedBatch<int16_t, true>},
                                                  {BrickedBatch<float, false>, BrickedBatch<float, true>}};

// Indexed by ScalarType (u8, u16, i16, f32), then gradient shading.
constexpr cast::BatchFn kDirectBatchFns[4][2] = {{DirectBatch<uint8_t, false>, DirectBatch<uint8_t, true>},
                                                 {DirectBatch<uint16_t, false>, DirectBatch<uint16_t, true>},
                                                 {DirectBatch<int16_t, false>, DirectBatch<int16_t, true>},
                                                 {DirectBatch<float, false>, DirectBatch<float, true>}};

}  // namespace
}  // namespace shastra
