// volume/block_grid.cc — BlockGrid (volume/render.h): each 4^3 block's value range, what
// empty-space skipping classifies; built whole, left unknown, or refreshed where voxels arrived.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <type_traits>
#include <vector>

#include "base/parallel.h"
#include "volume/minmax_inl.h"
#include "volume/render.h"

namespace shastra {

namespace {

// Min and max that pass over NaN (a float block's range is that of its finite voxels; NaN only
// where every voxel is NaN, which OpacityRanges takes as empty).
template <typename T>
inline T Min(T a, T b) {
  if constexpr (std::is_floating_point_v<T>) return std::fmin(a, b);
  else return std::min(a, b);
}
template <typename T>
inline T Max(T a, T b) {
  if constexpr (std::is_floating_point_v<T>) return std::fmax(a, b);
  else return std::max(a, b);
}

// Min/max of the voxels [bB, bB+B] (one voxel of apron on the high side) of every block, for the
// blocks of one z-slab `bz`. Integers: per row of blocks, the column-wise min/max over its rows
// (y in [by*B, by*B+B], z in the slab's), vectorised along x, then over each block's columns.
// Floats: first per row over x, then over the rows of each block, passing over NaNs.
template <typename T>
void BlockMinMax(const Brick& b, BlockGrid* g, int64_t bz) {
  const T* data = static_cast<const T*>(b.data);
  const int64_t nx = b.dims[0], ny = b.dims[1], nz = b.dims[2];
  const int64_t gx = g->blocks[0], gy = g->blocks[1];
  constexpr int B = BlockGrid::kBlock;
  const int64_t z0 = bz * B, z1 = std::min(nz - 1, bz * B + B);
  if constexpr (std::is_integral_v<T>) {
    std::vector<T> cmin(static_cast<size_t>(nx)), cmax(static_cast<size_t>(nx));
    for (int64_t by = 0; by < gy; ++by) {
      const int64_t y0 = by * B, y_end = std::min(ny - 1, by * B + B);
      const T* first = data + (z0 * ny + y0) * nx;
      std::copy(first, first + nx, cmin.begin());
      std::copy(first, first + nx, cmax.begin());
      for (int64_t z = z0; z <= z1; ++z)
        for (int64_t y = y0; y <= y_end; ++y) {
          if (z != z0 || y != y0) minmax::Columns(data + (z * ny + y) * nx, static_cast<size_t>(nx), cmin.data(), cmax.data());
        }
      for (int64_t bx = 0; bx < gx; ++bx) {
        const int64_t x_end = std::min(nx - 1, bx * B + B);
        T mn = cmin[static_cast<size_t>(bx * B)], mx = cmax[static_cast<size_t>(bx * B)];
        for (int64_t x = bx * B + 1; x <= x_end; ++x) {
          mn = std::min(mn, cmin[static_cast<size_t>(x)]);
          mx = std::max(mx, cmax[static_cast<size_t>(x)]);
        }
        const size_t i = static_cast<size_t>((bz * gy + by) * gx + bx);
        g->min[i] = static_cast<float>(mn);
        g->max[i] = static_cast<float>(mx);
      }
    }
    return;
  }
  // Row pass: per (z, y) row and block column, the min/max over x in [bx*B, bx*B+B].
  const int64_t rows = (z1 - z0 + 1) * ny;
  std::vector<T> rmin(static_cast<size_t>(rows * gx)), rmax(static_cast<size_t>(rows * gx));
  for (int64_t z = z0; z <= z1; ++z) {
    for (int64_t y = 0; y < ny; ++y) {
      const T* row = data + (z * ny + y) * nx;
      const size_t r = static_cast<size_t>(((z - z0) * ny + y) * gx);
      for (int64_t bx = 0; bx < gx; ++bx) {
        const int64_t x_end = std::min(nx - 1, bx * B + B);
        T mn = row[bx * B], mx = row[bx * B];
        for (int64_t x = bx * B + 1; x <= x_end; ++x) {
          mn = Min(mn, row[x]);
          mx = Max(mx, row[x]);
        }
        rmin[r + bx] = mn;
        rmax[r + bx] = mx;
      }
    }
  }
  // Block pass: combine the rows y in [by*B, by*B+B] of every z in the slab.
  for (int64_t by = 0; by < gy; ++by) {
    const int64_t y_end = std::min(ny - 1, by * B + B);
    for (int64_t bx = 0; bx < gx; ++bx) {
      T mn = rmin[static_cast<size_t>(by * B * gx + bx)], mx = rmax[static_cast<size_t>(by * B * gx + bx)];
      for (int64_t z = 0; z <= z1 - z0; ++z) {
        for (int64_t y = by * B; y <= y_end; ++y) {
          const size_t r = static_cast<size_t>((z * ny + y) * gx + bx);
          mn = Min(mn, rmin[r]);
          mx = Max(mx, rmax[r]);
        }
      }
      const size_t i = static_cast<size_t>((bz * gy + by) * gx + bx);
      g->min[i] = static_cast<float>(mn);
      g->max[i] = static_cast<float>(mx);
    }
  }
}

// Min/max of one block over the same voxels BlockMinMax reads: [b*B, b*B+B] clipped, per axis.
template <typename T>
void OneBlockMinMax(const Brick& b, const Dims& first, const Dims& last, float* mn_out, float* mx_out) {
  const T* data = static_cast<const T*>(b.data);
  T mn = data[(first[2] * b.dims[1] + first[1]) * b.dims[0] + first[0]], mx = mn;
  for (int64_t z = first[2]; z <= last[2]; ++z)
    for (int64_t y = first[1]; y <= last[1]; ++y) {
      const T* row = data + (z * b.dims[1] + y) * b.dims[0];
      for (int64_t x = first[0]; x <= last[0]; ++x) mn = Min(mn, row[x]), mx = Max(mx, row[x]);
    }
  *mn_out = static_cast<float>(mn);
  *mx_out = static_cast<float>(mx);
}

void TypeRange(ScalarType type, float* lo, float* hi) {
  switch (type) {
    case ScalarType::kU8: *lo = 0, *hi = 255; return;
    case ScalarType::kU16: *lo = 0, *hi = 65535; return;
    case ScalarType::kI16: *lo = -32768, *hi = 32767; return;
    case ScalarType::kF32: *lo = -std::numeric_limits<float>::max(), *hi = std::numeric_limits<float>::max(); return;
  }
}


}  // namespace

std::shared_ptr<const BlockGrid> BlockGrid::Build(const Brick& b, int threads) {
  auto g = std::make_shared<BlockGrid>();
  for (int a = 0; a < 3; ++a) g->blocks[a] = (b.dims[a] + kBlock - 1) / kBlock;
  const size_t n = static_cast<size_t>(g->blocks[0] * g->blocks[1] * g->blocks[2]);
  g->min.assign(n, 0);
  g->max.assign(n, 0);
  ParallelFor(threads, g->blocks[2], [&](int64_t bz) {
    switch (b.type) {
      case ScalarType::kU8: BlockMinMax<uint8_t>(b, g.get(), bz); break;
      case ScalarType::kU16: BlockMinMax<uint16_t>(b, g.get(), bz); break;
      case ScalarType::kI16: BlockMinMax<int16_t>(b, g.get(), bz); break;
      case ScalarType::kF32: BlockMinMax<float>(b, g.get(), bz); break;
    }
  });
  return g;
}

std::shared_ptr<BlockGrid> BlockGrid::Unknown(const Brick& b) {
  auto g = std::make_shared<BlockGrid>();
  for (int a = 0; a < 3; ++a) g->blocks[a] = (b.dims[a] + kBlock - 1) / kBlock;
  const size_t n = static_cast<size_t>(g->blocks[0] * g->blocks[1] * g->blocks[2]);
  float lo = 0, hi = 0;
  TypeRange(b.type, &lo, &hi);
  g->min.assign(n, lo);
  g->max.assign(n, hi);
  return g;
}

void BlockGrid::Refresh(const Brick& b, const Dims& lo, const Dims& hi, const KnownFn& known) {
  // Block k reads voxels [k*B, k*B+B]: it meets [lo, hi) when k*B < hi and k*B+B >= lo.
  Dims k0, k1;
  for (int a = 0; a < 3; ++a) {
    k0[a] = std::max<int64_t>(0, (lo[a] - 1) / kBlock);
    if (lo[a] == 0) k0[a] = 0;
    k1[a] = std::min<int64_t>(blocks[a] - 1, (hi[a] - 1) / kBlock);
  }
  float tlo = 0, thi = 0;
  TypeRange(b.type, &tlo, &thi);
  for (int64_t bz = k0[2]; bz <= k1[2]; ++bz)
    for (int64_t by = k0[1]; by <= k1[1]; ++by)
      for (int64_t bx = k0[0]; bx <= k1[0]; ++bx) {
        const Dims first = {bx * kBlock, by * kBlock, bz * kBlock};
        const Dims last = {std::min(b.dims[0] - 1, first[0] + kBlock), std::min(b.dims[1] - 1, first[1] + kBlock),
                           std::min(b.dims[2] - 1, first[2] + kBlock)};
        const size_t i = static_cast<size_t>((bz * blocks[1] + by) * blocks[0] + bx);
        if (!known(first, last)) {
          min[i] = tlo, max[i] = thi;
          continue;
        }
        switch (b.type) {
          case ScalarType::kU8: OneBlockMinMax<uint8_t>(b, first, last, &min[i], &max[i]); break;
          case ScalarType::kU16: OneBlockMinMax<uint16_t>(b, first, last, &min[i], &max[i]); break;
          case ScalarType::kI16: OneBlockMinMax<int16_t>(b, first, last, &min[i], &max[i]); break;
          case ScalarType::kF32: OneBlockMinMax<float>(b, first, last, &min[i], &max[i]); break;
        }
      }
}

}  // namespace shastra
