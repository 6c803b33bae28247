// volume/minmax_inl.h — min and max over runs of integer voxels, 16 bytes at a time (GCC/Clang
// vector extensions; GCC's -O2 vectoriser leaves such loops scalar: 0.5 GB/s against 6 here on
// SSE2). Integers only: their min and max do not depend on the order the voxels are taken in,
// so the results are those of a plain loop, exactly. (Floats keep their plain loops: with NaNs,
// std::min's result depends on the order.)
#ifndef SHASTRA_VOLUME_MINMAX_INL_H_
#define SHASTRA_VOLUME_MINMAX_INL_H_

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace shastra::minmax {

template <typename T>
struct VecOf;  // 16 bytes of T
template <>
struct VecOf<uint8_t> { typedef uint8_t type __attribute__((vector_size(16))); };
template <>
struct VecOf<uint16_t> { typedef uint16_t type __attribute__((vector_size(16))); };
template <>
struct VecOf<int16_t> { typedef int16_t type __attribute__((vector_size(16))); };
template <typename T>
using Vec16 = typename VecOf<T>::type;

template <typename T>
inline Vec16<T> Load(const T* p) {
  Vec16<T> v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
template <typename V>
inline V Min(V a, V b) { return a < b ? a : b; }
template <typename V>
inline V Max(V a, V b) { return a > b ? a : b; }

// *mn and *mx widened to take in p[0 .. n).
template <typename T>
inline void Reduce(const T* p, size_t n, T* mn, T* mx) {
  static_assert(std::is_integral_v<T>);
  constexpr size_t L = 16 / sizeof(T);
  size_t i = 0;
  if (n >= 2 * L) {
    Vec16<T> lo0 = Load(p), lo1 = Load(p + L), hi0 = lo0, hi1 = lo1;
    for (i = 2 * L; i + 2 * L <= n; i += 2 * L) {
      const Vec16<T> a = Load(p + i), b = Load(p + i + L);
      lo0 = Min(lo0, a), lo1 = Min(lo1, b), hi0 = Max(hi0, a), hi1 = Max(hi1, b);
    }
    lo0 = Min(lo0, lo1), hi0 = Max(hi0, hi1);
    for (size_t j = 0; j < L; ++j) *mn = std::min<T>(*mn, lo0[j]), *mx = std::max<T>(*mx, hi0[j]);
  }
  for (; i < n; ++i) *mn = std::min(*mn, p[i]), *mx = std::max(*mx, p[i]);
}

// Per column: lo[x] = min(lo[x], row[x]), hi[x] = max(hi[x], row[x]) for x in [0, n).
template <typename T>
inline void Columns(const T* row, size_t n, T* lo, T* hi) {
  static_assert(std::is_integral_v<T>);
  constexpr size_t L = 16 / sizeof(T);
  size_t x = 0;
  for (; x + L <= n; x += L) {
    const Vec16<T> r = Load(row + x), a = Min(Load(lo + x), r), b = Max(Load(hi + x), r);
    std::memcpy(lo + x, &a, sizeof a);
    std::memcpy(hi + x, &b, sizeof b);
  }
  for (; x < n; ++x) lo[x] = std::min(lo[x], row[x]), hi[x] = std::max(hi[x], row[x]);
}

}  // namespace shastra::minmax

#endif  // SHASTRA_VOLUME_MINMAX_INL_H_
