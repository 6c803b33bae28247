// The records of GradientVolume (volume/render.h), one voxel at a time: what GradientVolume::Build
// (volume/gradients.cc) and records by brick (volume/bricked_records.cc) both write, so that the
// two are the same bit for bit. Internal linkage: included by those two files only.
#pragma once

#include <cstdint>
#include <type_traits>

namespace shastra {
namespace {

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
