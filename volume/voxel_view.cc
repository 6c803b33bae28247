// volume/voxel_view.cc — voxels where they lie (volume/volume.h's VoxelView).
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

#include "base/parallel.h"
#include "base/populate.h"
#include "volume/minmax_inl.h"
#include "volume/volume.h"

namespace shastra {

namespace {

// std::min and std::max (for floats in voxel order) per chunk (swapped into the host's order first), the
// chunks combined in order.
template <typename T>
void ViewRange(const VoxelView& v, double* lo, double* hi, int threads) {
  const uint64_t n = v.voxel_count();
  constexpr uint64_t kChunk = uint64_t{1} << 20;
  const int64_t chunks = static_cast<int64_t>((n + kChunk - 1) / kChunk);
  std::vector<T> mins(static_cast<size_t>(chunks)), maxs(static_cast<size_t>(chunks));
  ParallelFor(threads, chunks, [&](int64_t c) {
    const uint64_t first = static_cast<uint64_t>(c) * kChunk, last = std::min(n, first + kChunk);
    T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
    std::vector<T> host;
    const T* p = reinterpret_cast<const T*>(v.data) + first;
    // A mapped file's pages in one call, not a fault every 64 KiB (base/populate.h).
    PopulateForRead(p, static_cast<size_t>(last - first) * sizeof(T));
    if (v.swapped) {
      host.resize(static_cast<size_t>(last - first));
      std::memcpy(host.data(), p, host.size() * sizeof(T));
      SwapBytes(v.type, reinterpret_cast<uint8_t*>(host.data()), host.size());
      p = host.data();
    }
    if constexpr (std::is_integral_v<T>) {
      minmax::Reduce(p, static_cast<size_t>(last - first), &mn, &mx);
    } else {
      for (uint64_t i = 0; i < last - first; ++i) {
        if (std::isfinite(p[i])) mn = std::min(mn, p[i]), mx = std::max(mx, p[i]);
      }
    }
    mins[static_cast<size_t>(c)] = mn, maxs[static_cast<size_t>(c)] = mx;
  });
  T mn = std::numeric_limits<T>::max(), mx = std::numeric_limits<T>::lowest();
  for (size_t c = 0; c < mins.size(); ++c) mn = std::min(mn, mins[c]), mx = std::max(mx, maxs[c]);
  if (mn > mx) mn = mx = 0;  // (floats: no finite voxel)
  *lo = static_cast<double>(mn);
  *hi = static_cast<double>(mx);
}

}  // namespace

void SwapBytes(ScalarType type, uint8_t* data, uint64_t count) {
  const size_t vs = ScalarSize(type);
  if (vs == 1) return;
  for (uint64_t i = 0; i < count; ++i) std::reverse(data + i * vs, data + (i + 1) * vs);
}

void ComputeRange(const VoxelView& v, double* lo, double* hi, int threads) {
  if (v.voxel_count() == 0) {
    *lo = *hi = 0;
    return;
  }
  switch (v.type) {
    case ScalarType::kU8: ViewRange<uint8_t>(v, lo, hi, threads); break;
    case ScalarType::kU16: ViewRange<uint16_t>(v, lo, hi, threads); break;
    case ScalarType::kI16: ViewRange<int16_t>(v, lo, hi, threads); break;
    case ScalarType::kF32: ViewRange<float>(v, lo, hi, threads); break;
  }
}

}  // namespace shastra
