// The records of GradientVolume (volume/render.h), one voxel at a time: what GradientVolume::Build
// (volume/gradients.cc) and records by brick (volume/bricked_records.cc) both write, so that the
// two are the same bit for bit. Internal linkage: included by those two files only.
#pragma once

#include <cstdint>
#include <type_traits>

namespace shastra {
namespace {

// Row y of slice z of the volume `d` (nx x ny x nz, x fastest) and its neighbours along y and z,
// clamped into the volume: what PutRecord reads.
template <typename T>
struct NeighbourRows {
  const T *row, *ym, *yp, *zm, *zp;
};
template <typename T>
inline NeighbourRows<T> RowsAt(const T* d, int64_t nx, int64_t ny, int64_t nz, int64_t y, int64_t z) {
  const int64_t ym = y > 0 ? y - 1 : 0, yp = y + 1 < ny ? y + 1 : ny - 1;
  const int64_t zm = z > 0 ? z - 1 : 0, zp = z + 1 < nz ? z + 1 : nz - 1;
  return {d + (z * ny + y) * nx, d + (z * ny + ym) * nx, d + (z * ny + yp) * nx, d + (zm * ny + y) * nx,
          d + (zp * ny + y) * nx};
}

// Voxel x of `row`: its value, then v(x+1) - v(x-1) along x (at xp and xm of the same row), along
// y (rows ym and yp) and along z (rows zm and zp), the neighbours clamped into the volume by the
// caller. Integer differences are exact in both forms (int16 when the volume's range fits).
template <typename T, typename S>
inline void PutRecord(S* q, const T* row, int64_t x, int64_t xm, int64_t xp, const T* ym, const T* yp, const T* zm,
                      const T* zp) {
  using Diff = std::conditional_t<std::is_floating_point_v<T>, float, int32_t>;
  q[0] = static_cast<S>(row[x]);
  q[1] = static_cast<S>(static_cast<Diff>(row[xp]) - static_cast<Diff>(row[xm]));
  q[2] = static_cast<S>(static_cast<Diff>(yp[x]) - static_cast<Diff>(ym[x]));
  q[3] = static_cast<S>(static_cast<Diff>(zp[x]) - static_cast<Diff>(zm[x]));
}

}  // namespace
}  // namespace shastra
