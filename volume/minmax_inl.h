// volume/minmax_inl.h — min and max over runs of integer voxels, in loops the compiler turns into
// vector instructions at -O2 (fixed-length inner loops: GCC's cheap vectoriser leaves loops of a
// run-time length scalar). Integers only: their min and max do not depend on the order the
// voxels are taken in, so the results are those of a plain loop, exactly. (Floats keep their
// plain loops: with NaNs, std::min's result depends on the order.)
#ifndef SHASTRA_VOLUME_MINMAX_INL_H_
#define SHASTRA_VOLUME_MINMAX_INL_H_

#include <algorithm>
#include <cstddef>
#include <type_traits>

namespace shastra::minmax {

inline constexpr size_t kRun = 32;

// *mn and *mx widened to take in p[0 .. n).
template <typename T>
inline void Reduce(const T* __restrict p, size_t n, T* mn, T* mx) {
  static_assert(std::is_integral_v<T>);
  size_t i = 0;
  if (n >= kRun) {
    T lo[kRun], hi[kRun];
    for (size_t j = 0; j < kRun; ++j) lo[j] = hi[j] = p[j];
    for (i = kRun; i + kRun <= n; i += kRun) {
      for (size_t j = 0; j < kRun; ++j) lo[j] = std::min(lo[j], p[i + j]), hi[j] = std::max(hi[j], p[i + j]);
    }
    for (size_t j = 0; j < kRun; ++j) *mn = std::min(*mn, lo[j]), *mx = std::max(*mx, hi[j]);
  }
  for (; i < n; ++i) *mn = std::min(*mn, p[i]), *mx = std::max(*mx, p[i]);
}

// Per column: lo[x] = min(lo[x], row[x]), hi[x] = max(hi[x], row[x]) for x in [0, n).
template <typename T>
inline void Columns(const T* __restrict row, size_t n, T* __restrict lo, T* __restrict hi) {
  static_assert(std::is_integral_v<T>);
  size_t x = 0;
  for (; x + kRun <= n; x += kRun) {
    for (size_t j = 0; j < kRun; ++j) {
      lo[x + j] = std::min(lo[x + j], row[x + j]);
      hi[x + j] = std::max(hi[x + j], row[x + j]);
    }
  }
  for (; x < n; ++x) lo[x] = std::min(lo[x], row[x]), hi[x] = std::max(hi[x], row[x]);
}

}  // namespace shastra::minmax

#endif  // SHASTRA_VOLUME_MINMAX_INL_H_
