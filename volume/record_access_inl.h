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
    F4 c000, c100, c010, c110, c001, c101, c011, c111;
    const I4 zero = {0, 0, 0, 0};
    if (All3((local >= zero) & (local < last))) {
      const S* q = data + z0 * sz + y0 * sy + 4 * x0;
      LoadPair(q, &c000, &c100);
      LoadPair(q + sy, &c010, &c110);
      q += sz;
      LoadPair(q, &c001, &c101);
      LoadPair(q + sy, &c011, &c111);
    } else {
      const int64_t cx = std::clamp(x0, 0, bdim[0] - 1), cy = std::clamp(y0, 0, bdim[1] - 1),
                    cz = std::clamp(z0, 0, bdim[2] - 1);
      const int64_t x1 = std::min<int64_t>(cx + 1, bdim[0] - 1), y1 = std::min<int64_t>(cy + 1, bdim[1] - 1),
                    z1 = std::min<int64_t>(cz + 1, bdim[2] - 1);
      const S* p0 = data + cz * sz;
      const S* p1 = data + z1 * sz;
      c000 = LoadRecord(p0 + cy * sy + 4 * cx), c100 = LoadRecord(p0 + cy * sy + 4 * x1);
      c010 = LoadRecord(p0 + y1 * sy + 4 * cx), c110 = LoadRecord(p0 + y1 * sy + 4 * x1);
      c001 = LoadRecord(p1 + cy * sy + 4 * cx), c101 = LoadRecord(p1 + cy * sy + 4 * x1);
      c011 = LoadRecord(p1 + y1 * sy + 4 * cx), c111 = LoadRecord(p1 + y1 * sy + 4 * x1);
    }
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
    const F4 c = c0 + vz * (c1 - c0);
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
  const float f = std::min(d, 1.0f) * static_cast<float>(cast::kSpecularTable);
  int i = std::min(static_cast<int>(f), cast::kSpecularTable - 1);
  i = i < 0 ? 0 : i;  // a NaN gradient (non-finite voxels): stay inside the table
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

}  // namespace
}  // namespace shastra
