// The batch kernel of cast_batch.h, included once per target (cast_sse2.cc, cast_avx2.cc): every
// function here has internal linkage, so no target's code can stand in for another's at link time.
// Uses no standard-library templates for the same reason.
#include <cstring>
#include <type_traits>

#if defined(__SSE2__)
#include <immintrin.h>
#endif

#include "volume/cast_batch.h"
#include "volume/record_access_inl.h"

namespace shastra::cast {
namespace {

#define SHASTRA_KINLINE inline __attribute__((always_inline))
#define SHASTRA_KINLINE_LAMBDA __attribute__((always_inline))

using V = float __attribute__((vector_size(32)));
using VI = int32_t __attribute__((vector_size(32)));
using VU = uint32_t __attribute__((vector_size(32)));

SHASTRA_KINLINE V Splat(float x) { return V{x, x, x, x, x, x, x, x}; }
SHASTRA_KINLINE VI SplatI(int32_t x) { return VI{x, x, x, x, x, x, x, x}; }

SHASTRA_KINLINE V Sqrt(V x) {
#if defined(__AVX__)
  return reinterpret_cast<V>(_mm256_sqrt_ps(reinterpret_cast<__m256>(x)));
#elif defined(__SSE2__)
  __m128 h[2];
  std::memcpy(h, &x, sizeof x);
  h[0] = _mm_sqrt_ps(h[0]), h[1] = _mm_sqrt_ps(h[1]);
  std::memcpy(&x, h, sizeof x);
  return x;
#else
  for (int i = 0; i < kLanes; ++i) x[i] = __builtin_sqrtf(x[i]);
  return x;
#endif
}

// Bit i set when lane i of the mask is.
SHASTRA_KINLINE unsigned Bits(VI m) {
#if defined(__AVX__)
  return static_cast<unsigned>(_mm256_movemask_ps(reinterpret_cast<__m256>(m)));
#elif defined(__SSE2__)
  __m128 h[2];
  std::memcpy(h, &m, sizeof m);
  return static_cast<unsigned>(_mm_movemask_ps(h[0]) | (_mm_movemask_ps(h[1]) << 4));
#else
  unsigned b = 0;
  for (int i = 0; i < kLanes; ++i) b |= (m[i] ? 1u : 0u) << i;
  return b;
#endif
}

SHASTRA_KINLINE bool AllSet(VI m) {
#if defined(__AVX__)
  return _mm256_movemask_ps(reinterpret_cast<__m256>(m)) == 0xFF;
#elif defined(__SSE2__)
  __m128 h[2];
  std::memcpy(h, &m, sizeof m);
  return (_mm_movemask_ps(h[0]) & _mm_movemask_ps(h[1])) == 0xF;
#else
  for (int i = 0; i < kLanes; ++i) if (!m[i]) return false;
  return true;
#endif
}

// The 16 bytes at base + o[i] for each lane i, transposed: d[w] lane i = dword w. Plain loads and
// shuffles, not vector gathers: those are microcoded on many CPUs (and far slower since the
// Gather Data Sampling mitigation), and the kernel is mostly these loads.
template <typename O>
SHASTRA_KINLINE void Load4(const char* base, const O* o, VI d[4]) {
#if defined(__AVX2__)
  auto pair = [&](int j) {
    const __m128i lo = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j]));
    const __m128i hi = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j + 4]));
    return _mm256_inserti128_si256(_mm256_castsi128_si256(lo), hi, 1);
  };
  const __m256i y0 = pair(0), y1 = pair(1), y2 = pair(2), y3 = pair(3);
  const __m256i t0 = _mm256_unpacklo_epi32(y0, y1), t1 = _mm256_unpacklo_epi32(y2, y3);
  const __m256i t2 = _mm256_unpackhi_epi32(y0, y1), t3 = _mm256_unpackhi_epi32(y2, y3);
  d[0] = reinterpret_cast<VI>(_mm256_unpacklo_epi64(t0, t1));
  d[1] = reinterpret_cast<VI>(_mm256_unpackhi_epi64(t0, t1));
  d[2] = reinterpret_cast<VI>(_mm256_unpacklo_epi64(t2, t3));
  d[3] = reinterpret_cast<VI>(_mm256_unpackhi_epi64(t2, t3));
#elif defined(__SSE2__)
  __m128i h[4][2];
  for (int half = 0; half < 2; ++half) {
    const int j = 4 * half;
    const __m128i x0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j]));
    const __m128i x1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j + 1]));
    const __m128i x2 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j + 2]));
    const __m128i x3 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(base + o[j + 3]));
    const __m128i t0 = _mm_unpacklo_epi32(x0, x1), t1 = _mm_unpacklo_epi32(x2, x3);
    const __m128i t2 = _mm_unpackhi_epi32(x0, x1), t3 = _mm_unpackhi_epi32(x2, x3);
    h[0][half] = _mm_unpacklo_epi64(t0, t1);
    h[1][half] = _mm_unpackhi_epi64(t0, t1);
    h[2][half] = _mm_unpacklo_epi64(t2, t3);
    h[3][half] = _mm_unpackhi_epi64(t2, t3);
  }
  for (int w = 0; w < 4; ++w) std::memcpy(&d[w], h[w], sizeof d[w]);
#else
  for (int i = 0; i < kLanes; ++i) {
    int32_t w4[4];
    std::memcpy(w4, base + o[i], sizeof w4);
    for (int w = 0; w < 4; ++w) d[w][i] = w4[w];
  }
#endif
}

// The 8 bytes at base + o[i] for each lane, transposed: d[w] lane i = dword w (w < 2).
SHASTRA_KINLINE void Load2(const char* base, const int32_t* o, VI d[2]) {
#if defined(__AVX2__)
  auto pair = [&](int j) {
    const __m128i lo = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(base + o[j]));
    const __m128i hi = _mm_loadl_epi64(reinterpret_cast<const __m128i*>(base + o[j + 4]));
    return _mm256_inserti128_si256(_mm256_castsi128_si256(lo), hi, 1);
  };
  const __m256i t0 = _mm256_unpacklo_epi32(pair(0), pair(1)), t1 = _mm256_unpacklo_epi32(pair(2), pair(3));
  d[0] = reinterpret_cast<VI>(_mm256_unpacklo_epi64(t0, t1));
  d[1] = reinterpret_cast<VI>(_mm256_unpackhi_epi64(t0, t1));
#elif defined(__SSE2__)
  __m128i h[2][2];
  for (int half = 0; half < 2; ++half) {
    const int j = 4 * half;
    auto ld = [&](int i) { return _mm_loadl_epi64(reinterpret_cast<const __m128i*>(base + o[i])); };
    const __m128i t0 = _mm_unpacklo_epi32(ld(j), ld(j + 1)), t1 = _mm_unpacklo_epi32(ld(j + 2), ld(j + 3));
    h[0][half] = _mm_unpacklo_epi64(t0, t1);
    h[1][half] = _mm_unpackhi_epi64(t0, t1);
  }
  for (int w = 0; w < 2; ++w) std::memcpy(&d[w], h[w], sizeof d[w]);
#else
  for (int i = 0; i < kLanes; ++i) {
    int32_t w2[2];
    std::memcpy(w2, base + o[i], sizeof w2);
    d[0][i] = w2[0], d[1][i] = w2[1];
  }
#endif
}

// The four record rows (y0z0, y1z0, y0z1, y1z1) of eight lanes, transposed: for int16 records
// d[w][0..3] are the dwords of corners x0 (0, 1) and x1 (2, 3); for float ones d[w][0..3] are x0's
// channels and d[w][4..7] x1's.
template <typename S, typename O>
SHASTRA_KINLINE void LoadRows(const char* base, const O* o, const int64_t row[4], VI d[4][8]) {
  for (int w = 0; w < 4; ++w) {
    Load4(base + row[w], o, d[w]);
    if constexpr (sizeof(S) == 4) Load4(base + row[w] + 16, o, d[w] + 4);
  }
}

// Channel q of corner x (0: x0, 1: x1) of one row, as floats times the record scale. int16:
// little-endian, the low half of a dword is the first int16; (d << 16) and (d & 0xFFFF0000) are
// 65536 times the halves, exactly, and so are their conversions to float.
template <typename S, int q>
SHASTRA_KINLINE V Corner(const VI d[8], int x) {
  if constexpr (sizeof(S) == 2) {
    const VI dw = d[2 * x + q / 2];
    if constexpr (q % 2 == 0) return __builtin_convertvector(dw << 16, V);
    else return __builtin_convertvector(dw & SplatI(static_cast<int32_t>(0xFFFF0000u)), V);
  } else {
    return reinterpret_cast<V>(d[4 * x + q]);
  }
}

// Channel q interpolated: along x in each row, then y, then z (the scalar order).
template <typename S, int q>
SHASTRA_KINLINE V Lerp(const VI d[4][8], V vx, V vy, V vz) {
  V a[4];
  for (int w = 0; w < 4; ++w) {
    const V c0 = Corner<S, q>(d[w], 0), c1 = Corner<S, q>(d[w], 1);
    a[w] = c0 + vx * (c1 - c0);
  }
  const V y0 = a[0] + vy * (a[1] - a[0]);
  const V y1 = a[2] + vy * (a[3] - a[2]);
  return y0 + vz * (y1 - y0);
}


// Classification and lighting of eight samples of (unscaled) value v: the table's colour and
// opacity, and, with gradient shading where a lane has opacity, Blinn-Phong from the gradient
// channels that grad(&x, &y, &z) gives (unscaled differences; called only then).
template <bool kGradient, typename Grad>
SHASTRA_KINLINE void Finish(const Context& c, const RayConsts& ray, V v, Batch* out, Grad&& grad) {
  // Table index: (v - lo) * scale + 0.5, then max(., 0) and min(., size - 1) as in TableIndex.
  V t = (v - c.lo) * c.scale + 0.5f;
  t = t > 0.0f ? t : Splat(0.0f);
  t = t < static_cast<float>(kTableSize - 1) ? t : Splat(static_cast<float>(kTableSize - 1));
  const VI idx = __builtin_convertvector(t, VI);
  VI te[4];
  {
    int32_t o[kLanes];
    const VI ob = idx * static_cast<int32_t>(sizeof(TableEntry));
    std::memcpy(o, &ob, sizeof o);
    Load4(reinterpret_cast<const char*>(c.table), o, te);
  }
  V er = reinterpret_cast<V>(te[0]), eg = reinterpret_cast<V>(te[1]), eb = reinterpret_cast<V>(te[2]);
  // A NaN sample (non-finite voxels nearby) is fully transparent, whatever the table's first
  // entry (where its index lands) says.
  const V ea = v == v ? reinterpret_cast<V>(te[3]) : Splat(0.0f);
  // Lanes without opacity keep the table's colour: they change nothing when composited.
  const unsigned opaque = Bits(ea > 0.0f);
  out->opaque = opaque;
  if constexpr (kGradient) if (opaque) {
    V gx, gy, gz;
    grad(&gx, &gy, &gz);
    const V nx = gx * c.gscale[0];
    const V ny = gy * c.gscale[1];
    const V nz = gz * c.gscale[2];
    const V len = Sqrt(nx * nx + ny * ny + nz * nz);
    const VI lit = len > 1e-6f;
    V dot = nx * ray.l[0] + ny * ray.l[1] + nz * ray.l[2];
    dot = reinterpret_cast<V>(reinterpret_cast<VI>(dot) & 0x7FFFFFFF);  // fabs
    const V diffuse = lit ? dot / len : Splat(1.0f);
    // Specular(d): f = min(d, 1) * steps, i = min(int(f), steps - 1), lerp between entries.
    const V dm = 1.0f < diffuse ? Splat(1.0f) : diffuse;
    const V sf0 = dm * static_cast<float>(kSpecularTable);
    // A NaN gradient (non-finite voxels) reads the table's first entry, as Specular does.
    const V sf = sf0 > 0.0f ? sf0 : Splat(0.0f);
    VI si = __builtin_convertvector(sf, VI);
    si = kSpecularTable - 1 < si ? SplatI(kSpecularTable - 1) : si;
    const V st = sf - __builtin_convertvector(si, V);
    VI sp[2];
    {
      int32_t o[kLanes];
      const VI ob = si * static_cast<int32_t>(sizeof(float));
      std::memcpy(o, &ob, sizeof o);
      Load2(reinterpret_cast<const char*>(c.spec), o, sp);
    }
    const V s0 = reinterpret_cast<V>(sp[0]), s1 = reinterpret_cast<V>(sp[1]);
    const V spec = lit ? s0 + st * (s1 - s0) : Splat(0.0f);
    const V fk = c.ambient + c.diffuse * diffuse;
    const V add = c.specular * spec;
    V x = er * fk + add;
    er = x < 1.0f ? x : Splat(1.0f);
    x = eg * fk + add;
    eg = x < 1.0f ? x : Splat(1.0f);
    x = eb * fk + add;
    eb = x < 1.0f ? x : Splat(1.0f);
  }
  std::memcpy(out->v, &v, sizeof v);
  std::memcpy(out->a, &ea, sizeof ea);
  std::memcpy(out->r, &er, sizeof er);
  std::memcpy(out->g, &eg, sizeof eg);
  std::memcpy(out->b, &eb, sizeof eb);
}

// Samples k .. k + 7 of the ray, clamped to the volume: positions p, their corners' brick
// coordinates li and fractions f per axis; returns the lanes whose corners lie in [lo, bdim - hi)
// on every axis.
SHASTRA_KINLINE VI Positions(const Context& c, const RayConsts& ray, int32_t k, int lo, int hi, V p[3], VI li[3],
                             V f[3]) {
  const VI lane = {0, 1, 2, 3, 4, 5, 6, 7};
  const V kk = __builtin_convertvector(lane + k, V) + ray.offset;
  VI fast = SplatI(-1);
  for (int a = 0; a < 3; ++a) {
    V q = ray.e[a] + kk * ray.d[a];
    q = q > 0.0f ? q : Splat(0.0f);           // max(q, 0), as maxps
    q = q < c.fmax[a] ? q : Splat(c.fmax[a]);  // min(q, fmax), as minps
    p[a] = q;
    const VI i = __builtin_convertvector(q, VI);  // truncation: q >= 0
    f[a] = q - __builtin_convertvector(i, V);
    li[a] = i - c.off[a];
    fast &= (li[a] >= lo) & (li[a] < c.bdim[a] - hi);
  }
  return fast;
}

template <typename S, bool kGradient>
void BatchKernel(const Context& c, const RayConsts& ray, int32_t k, Batch* out) {
  V p[3];
  VI li[3];
  V f[3];
  // Corners x0 and x0 + 1 inside the brick (last = bdim - 1).
  const VI fast = Positions(c, ray, k, 0, 1, p, li, f);
  // Channels: value, then the x, y, z differences (times kRecordScale<S>). The differences are
  // interpolated only when a lane has opacity (below): in the air around a head four batches in
  // ten have none.
  V ch[4];
  VI d[4][8];
  const bool all_fast = AllSet(fast);
  if (all_fast) {
    const char* data = static_cast<const char*>(c.records);
    const int64_t row[4] = {0, c.sy * static_cast<int64_t>(sizeof(S)), c.sz * static_cast<int64_t>(sizeof(S)),
                            (c.sy + c.sz) * static_cast<int64_t>(sizeof(S))};
    if (c.offsets32) {
      // Byte offsets of the corners (x0, y0, z0) fit 32 bits: computed on the vector unit.
      const VI o = (li[2] * static_cast<int32_t>(row[2]) + li[1] * static_cast<int32_t>(row[1])) +
                   li[0] * static_cast<int32_t>(4 * sizeof(S));
      int32_t o32[kLanes];
      std::memcpy(o32, &o, sizeof o32);
      LoadRows<S>(data, o32, row, d);
    } else {
      int64_t o64[kLanes];
      for (int i = 0; i < kLanes; ++i) {
        o64[i] = static_cast<int64_t>(li[2][i]) * row[2] + static_cast<int64_t>(li[1][i]) * row[1] +
                 static_cast<int64_t>(li[0][i]) * static_cast<int64_t>(4 * sizeof(S));
      }
      LoadRows<S>(data, o64, row, d);
    }
    ch[0] = Lerp<S, 0>(d, f[0], f[1], f[2]);
  } else {
    // A lane's corners leave the brick: each sample with the edge clamps, one at a time (the
    // same arithmetic; RecordAccess returns the channels unscaled, so scale them back).
    const RecordAccess<S> vox = RecordsOf<S>(c);
    for (int i = 0; i < kLanes; ++i) {
      const F4 s = vox.Sample(F4{p[0][i], p[1][i], p[2][i], 0.0f});
      for (int q = 0; q < 4; ++q) ch[q][i] = s[q] * kRecordScale<S>;
    }
  }
  constexpr float inv = 1.0f / kRecordScale<S>;
  const V v = kRecordScale<S> == 1.0f ? ch[0] : ch[0] * inv;
  Finish<kGradient>(c, ray, v, out, [&](V* gx, V* gy, V* gz) SHASTRA_KINLINE_LAMBDA {
    if (all_fast) {
      ch[1] = Lerp<S, 1>(d, f[0], f[1], f[2]);
      ch[2] = Lerp<S, 2>(d, f[0], f[1], f[2]);
      ch[3] = Lerp<S, 3>(d, f[0], f[1], f[2]);
    }
    *gx = kRecordScale<S> == 1.0f ? ch[1] : ch[1] * inv;
    *gy = kRecordScale<S> == 1.0f ? ch[2] : ch[2] * inv;
    *gz = kRecordScale<S> == 1.0f ? ch[3] : ch[3] * inv;
  });
}

// The batch kernel for records kept by brick (BrickedAccess): each lane's lower corner picks its
// brick, whose rows hold both corners of every row, so every lane takes BatchKernel's fast path
// (the same loads of the same records, the same arithmetic).
template <typename S, bool kGradient>
void BrickedKernel(const Context& c, const RayConsts& ray, int32_t k, Batch* out) {
  V p[3];
  VI li[3];
  V f[3];
  Positions(c, ray, k, 0, 0, p, li, f);  // a whole-volume renderer: li is the lower corner
  const VI b = (li[2] >> 3) * c.nbxy + (li[1] >> 3) * c.nbx + (li[0] >> 3);
  const VI local = ((li[2] & 7) * 81 + (li[1] & 7) * 9 + (li[0] & 7)) * static_cast<int32_t>(4 * sizeof(S));
  int32_t bi[kLanes], lo[kLanes], o32[kLanes];
  std::memcpy(bi, &b, sizeof bi);
  std::memcpy(lo, &local, sizeof lo);
  for (int i = 0; i < kLanes; ++i) {
    const int32_t at = __atomic_load_n(c.brick_at + bi[i], __ATOMIC_RELAXED);
    o32[i] = (at < 0 ? c.clear_at : at) + lo[i];
  }
  constexpr int64_t kRow = 4 * 9 * sizeof(S), kSlice = 4 * 81 * sizeof(S);
  const int64_t row[4] = {0, kRow, kSlice, kRow + kSlice};
  VI d[4][8];
  LoadRows<S>(static_cast<const char*>(c.records), o32, row, d);
  constexpr float inv = 1.0f / kRecordScale<S>;
  const V ch0 = Lerp<S, 0>(d, f[0], f[1], f[2]);
  const V v = kRecordScale<S> == 1.0f ? ch0 : ch0 * inv;
  Finish<kGradient>(c, ray, v, out, [&](V* gx, V* gy, V* gz) SHASTRA_KINLINE_LAMBDA {
    const V c1 = Lerp<S, 1>(d, f[0], f[1], f[2]);
    const V c2 = Lerp<S, 2>(d, f[0], f[1], f[2]);
    const V c3 = Lerp<S, 3>(d, f[0], f[1], f[2]);
    *gx = kRecordScale<S> == 1.0f ? c1 : c1 * inv;
    *gy = kRecordScale<S> == 1.0f ? c2 : c2 * inv;
    *gz = kRecordScale<S> == 1.0f ? c3 : c3 * inv;
  });
}

// The batch kernel for a volume without records (GradientVolume::Direct): the eight corners and
// their neighbours are read from the voxels, the differences taken as GradientVolume's records
// take them, so that every lane is bit for bit what BatchKernel gives from those records (the
// int16 records' scale by 65536 commutes exactly with the interpolation). Lanes whose corners or
// neighbours leave the brick, and offsets beyond 32 bits, go through VoxelTrilinear one position
// at a time.
template <typename T>
struct LanesOf;  // kLanes voxels of type T as one vector
template <>
struct LanesOf<uint8_t> { using type = uint8_t __attribute__((vector_size(kLanes))); };
template <>
struct LanesOf<uint16_t> { using type = uint16_t __attribute__((vector_size(2 * kLanes))); };
template <>
struct LanesOf<int16_t> { using type = int16_t __attribute__((vector_size(2 * kLanes))); };
template <>
struct LanesOf<float> { using type = V; };
template <typename T>
using Diff = std::conditional_t<std::is_floating_point_v<T>, V, VI>;

// Lane i of the result: voxel p[i] (of type T), widened to int32 (floats stay floats).
template <typename T>
SHASTRA_KINLINE Diff<T> Widen(const T (&p)[kLanes]) {
  typename LanesOf<T>::type t;
  std::memcpy(&t, p, sizeof t);
  return __builtin_convertvector(t, Diff<T>);
}

template <typename T>
SHASTRA_KINLINE V ToFloat(Diff<T> x) {
  if constexpr (std::is_floating_point_v<T>) return x;
  else return __builtin_convertvector(x, V);
}

template <typename T, bool kGradient>
void DirectKernel(const Context& c, const RayConsts& ray, int32_t k, Batch* out) {
  V p[3];
  VI li[3];
  V f[3];
  // Corners and their neighbours (x0 - 1 .. x0 + 2) inside the brick.
  const VI fast = Positions(c, ray, k, 1, 2, p, li, f);
  if (!c.voxels32 || !AllSet(fast)) {
    SampleEight<VoxelTrilinear<T>, kGradient>(VoxelsOf<T>(c), c, ray, k, out);
    return;
  }
  const T* data = static_cast<const T*>(c.voxels);
  const int32_t sy = static_cast<int32_t>(c.vsy), sz = static_cast<int32_t>(c.vsz);
  const VI ov = li[2] * sz + li[1] * sy + li[0];
  int32_t o[kLanes];
  std::memcpy(o, &ov, sizeof o);
  // Rows w (y0z0, y1z0, y0z1, y1z1), voxels x0 - 1 .. x0 + 2: xs[w][j] is voxel x0 - 1 + j.
  const int32_t row[4] = {0, sy, sz, sy + sz};
  Diff<T> xs[4][4];
  if constexpr (sizeof(T) == 2) {
    // Eight bytes a row and lane, transposed: dword 0 holds x0 - 1 (low half) and x0, dword 1
    // x0 + 1 and x0 + 2 (little-endian).
    int32_t ob[kLanes];
    for (int i = 0; i < kLanes; ++i) ob[i] = 2 * (o[i] - 1);
    for (int w = 0; w < 4; ++w) {
      VI dw[2];
      Load2(reinterpret_cast<const char*>(data) + 2 * row[w], ob, dw);
      for (int h = 0; h < 2; ++h) {
        if constexpr (std::is_signed_v<T>) {
          xs[w][2 * h] = (dw[h] << 16) >> 16, xs[w][2 * h + 1] = dw[h] >> 16;
        } else {
          xs[w][2 * h] = dw[h] & 0xFFFF;
          xs[w][2 * h + 1] = reinterpret_cast<VI>(reinterpret_cast<VU>(dw[h]) >> 16);
        }
      }
    }
  } else {
    T q[4][4][kLanes];
    for (int i = 0; i < kLanes; ++i)
      for (int w = 0; w < 4; ++w) {
        const T* r = data + o[i] + row[w] - 1;
        for (int j = 0; j < 4; ++j) q[w][j][i] = r[j];
      }
    for (int w = 0; w < 4; ++w)
      for (int j = 0; j < 4; ++j) xs[w][j] = Widen<T>(q[w][j]);
  }
  Diff<T> x0[4], x1[4];  // corners x0 and x1 of each row
  for (int w = 0; w < 4; ++w) x0[w] = xs[w][1], x1[w] = xs[w][2];
  auto lerp = [&](const V (&a0)[4], const V (&a1)[4]) SHASTRA_KINLINE_LAMBDA {
    V a[4];
    for (int w = 0; w < 4; ++w) a[w] = a0[w] + f[0] * (a1[w] - a0[w]);
    const V y0 = a[0] + f[1] * (a[1] - a[0]);
    const V y1 = a[2] + f[1] * (a[3] - a[2]);
    return y0 + f[2] * (y1 - y0);
  };
  V v0[4], v1[4];
  for (int w = 0; w < 4; ++w) v0[w] = ToFloat<T>(x0[w]), v1[w] = ToFloat<T>(x1[w]);
  const V v = lerp(v0, v1);
  Finish<kGradient>(c, ray, v, out, [&](V* gx, V* gy, V* gz) SHASTRA_KINLINE_LAMBDA {
    // Along x: the row's own voxels. Along y and z: the rows beyond (y0 - 1, y0 + 2, z0 - 1,
    // z0 + 2), at x0 and x1.
    const int32_t beyond[8] = {-sy, 2 * sy, sz - sy, sz + 2 * sy, -sz, sy - sz, 2 * sz, sy + 2 * sz};
    Diff<T> e[8][2];  // row b's voxels x0 and x1
    if constexpr (sizeof(T) == 2) {
#if defined(__AVX2__)
      const __m256i ob2 = reinterpret_cast<__m256i>(ov + ov);  // byte offsets of the lanes' x0
#endif
      for (int b = 0; b < 8; ++b) {
        const char* r = reinterpret_cast<const char*>(data + beyond[b]);
#if defined(__AVX2__)
        // The same four bytes a lane as the loads below, in one gather.
        const VI dw = reinterpret_cast<VI>(_mm256_i32gather_epi32(reinterpret_cast<const int*>(r), ob2, 1));
#else
        auto at = [&](int i) SHASTRA_KINLINE_LAMBDA {
          int32_t w;
          std::memcpy(&w, r + 2 * o[i], sizeof w);
          return w;
        };
        const VI dw = {at(0), at(1), at(2), at(3), at(4), at(5), at(6), at(7)};
#endif
        if constexpr (std::is_signed_v<T>) {
          e[b][0] = (dw << 16) >> 16, e[b][1] = dw >> 16;
        } else {
          e[b][0] = dw & 0xFFFF, e[b][1] = reinterpret_cast<VI>(reinterpret_cast<VU>(dw) >> 16);
        }
      }
    } else {
      T q[8][2][kLanes];
      for (int i = 0; i < kLanes; ++i)
        for (int b = 0; b < 8; ++b) {
          const T* r = data + o[i] + beyond[b];
          q[b][0][i] = r[0], q[b][1][i] = r[1];
        }
      for (int b = 0; b < 8; ++b) e[b][0] = Widen<T>(q[b][0]), e[b][1] = Widen<T>(q[b][1]);
    }
    V d0[4], d1[4];
    for (int w = 0; w < 4; ++w) {
      d0[w] = ToFloat<T>(xs[w][2] - xs[w][0]);
      d1[w] = ToFloat<T>(xs[w][3] - xs[w][1]);
    }
    *gx = lerp(d0, d1);
    // y: row y0 takes y0 + 1 (row y1) minus y0 - 1; row y1 takes y0 + 2 minus y0 (row y0).
    const Diff<T>(&ym0)[2] = e[0], (&yp0)[2] = e[1], (&ym1)[2] = e[2], (&yp1)[2] = e[3];
    d0[0] = ToFloat<T>(x0[1] - ym0[0]), d1[0] = ToFloat<T>(x1[1] - ym0[1]);
    d0[1] = ToFloat<T>(yp0[0] - x0[0]), d1[1] = ToFloat<T>(yp0[1] - x1[0]);
    d0[2] = ToFloat<T>(x0[3] - ym1[0]), d1[2] = ToFloat<T>(x1[3] - ym1[1]);
    d0[3] = ToFloat<T>(yp1[0] - x0[2]), d1[3] = ToFloat<T>(yp1[1] - x1[2]);
    *gy = lerp(d0, d1);
    // z: rows at z0 take z0 + 1 (the rows at z1) minus z0 - 1; rows at z1 take z0 + 2 minus z0.
    const Diff<T>(&zm0)[2] = e[4], (&zm1)[2] = e[5], (&zp0)[2] = e[6], (&zp1)[2] = e[7];
    d0[0] = ToFloat<T>(x0[2] - zm0[0]), d1[0] = ToFloat<T>(x1[2] - zm0[1]);
    d0[1] = ToFloat<T>(x0[3] - zm1[0]), d1[1] = ToFloat<T>(x1[3] - zm1[1]);
    d0[2] = ToFloat<T>(zp0[0] - x0[0]), d1[2] = ToFloat<T>(zp0[1] - x1[0]);
    d0[3] = ToFloat<T>(zp1[0] - x0[1]), d1[3] = ToFloat<T>(zp1[1] - x1[1]);
    *gz = lerp(d0, d1);
  });
}

constexpr BatchFn kDirectFns[4][2] = {{DirectKernel<uint8_t, false>, DirectKernel<uint8_t, true>},
                                      {DirectKernel<uint16_t, false>, DirectKernel<uint16_t, true>},
                                      {DirectKernel<int16_t, false>, DirectKernel<int16_t, true>},
                                      {DirectKernel<float, false>, DirectKernel<float, true>}};

constexpr BatchFn kBatchFns[2][2] = {{BatchKernel<int16_t, false>, BatchKernel<int16_t, true>},
                                     {BatchKernel<float, false>, BatchKernel<float, true>}};

constexpr BatchFn kBrickedFns[2][2] = {{BrickedKernel<int16_t, false>, BrickedKernel<int16_t, true>},
                                       {BrickedKernel<float, false>, BrickedKernel<float, true>}};

#undef SHASTRA_KINLINE
#undef SHASTRA_KINLINE_LAMBDA

}  // namespace
}  // namespace shastra::cast
