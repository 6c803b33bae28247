// GradientVolume (volume/render.h): the trilinear caster's voxels with their central
// differences, built whole or near a classification's non-empty blocks; or none (Direct).
#include <algorithm>
#include <array>
#include <cstdint>
#include <type_traits>

#include "base/parallel.h"
#include "base/populate.h"
#include "volume/bricked_records.h"
#include "volume/record_fill_inl.h"
#include "volume/render.h"

namespace shastra {

// ---- GradientVolume ----------------------------------------------------------------------------------

namespace {

// Whether every value and every difference of two values in [lo, hi] fits an int16 exactly.
bool FitsInt16(double lo, double hi) { return lo >= -32768 && hi <= 32767 && hi - lo <= 32767; }

// Min and max of the voxels of the z-slabs [z0, z1) of the box [x0,x1) x [y0,y1).
template <typename T>
void RangeOf(const Brick& b, const Dims& lo, const Dims& hi, double* mn, double* mx) {
  const T* d = static_cast<const T*>(b.data);
  T a = d[(lo[2] * b.dims[1] + lo[1]) * b.dims[0] + lo[0]], z = a;
  for (int64_t k = lo[2]; k < hi[2]; ++k)
    for (int64_t j = lo[1]; j < hi[1]; ++j) {
      const T* row = d + (k * b.dims[1] + j) * b.dims[0];
      for (int64_t i = lo[0]; i < hi[0]; ++i) a = std::min(a, row[i]), z = std::max(z, row[i]);
    }
  *mn = static_cast<double>(a), *mx = static_cast<double>(z);
}

// The records of the voxels in [lo, hi): value, then v(i+1) - v(i-1) per axis with the neighbours
// clamped into the brick. Integer differences are exact in both forms (int16 when it fits).
template <typename T, typename S>
void FillRecords(const Brick& b, S* out, const Dims& lo, const Dims& hi) {
  const T* d = static_cast<const T*>(b.data);
  const int64_t nx = b.dims[0], ny = b.dims[1], nz = b.dims[2];
  for (int64_t z = lo[2]; z < hi[2]; ++z) {
    for (int64_t y = lo[1]; y < hi[1]; ++y) {
      const NeighbourRows<T> n = RowsAt(d, nx, ny, nz, y, z);
      S* const r = out + 4 * ((z * ny + y) * nx);
      auto put = [&](int64_t x, int64_t xm, int64_t xp) { PutRecord(r + 4 * x, n.row, x, xm, xp, n.ym, n.yp, n.zm, n.zp); };
      // The faces clamp their neighbour; the run between them needs no clamps.
      int64_t x = lo[0];
      const int64_t inner_end = std::min(hi[0], nx - 1);
      for (; x < hi[0] && x < 1; ++x) put(x, 0, std::min<int64_t>(x + 1, nx - 1));
      for (; x < inner_end; ++x) put(x, x - 1, x + 1);
      for (; x < hi[0]; ++x) put(x, std::max<int64_t>(x - 1, 0), nx - 1);
    }
  }
}

template <typename S>
void FillAny(const Brick& b, S* out, const Dims& lo, const Dims& hi) {
  switch (b.type) {
    case ScalarType::kU8: FillRecords<uint8_t, S>(b, out, lo, hi); break;
    case ScalarType::kU16: FillRecords<uint16_t, S>(b, out, lo, hi); break;
    case ScalarType::kI16: FillRecords<int16_t, S>(b, out, lo, hi); break;
    case ScalarType::kF32: FillRecords<float, S>(b, out, lo, hi); break;
  }
}

void RangeAny(const Brick& b, const Dims& lo, const Dims& hi, double* mn, double* mx) {
  switch (b.type) {
    case ScalarType::kU8: RangeOf<uint8_t>(b, lo, hi, mn, mx); break;
    case ScalarType::kU16: RangeOf<uint16_t>(b, lo, hi, mn, mx); break;
    case ScalarType::kI16: RangeOf<int16_t>(b, lo, hi, mn, mx); break;
    case ScalarType::kF32: RangeOf<float>(b, lo, hi, mn, mx); break;
  }
}

}  // namespace

std::shared_ptr<GradientVolume> GradientVolume::Build(const Brick& b, int threads) {
  auto g = std::make_shared<GradientVolume>();
  g->dims_ = b.dims;
  const int64_t nz = b.dims[2];
  std::vector<double> mn(static_cast<size_t>(nz)), mx(static_cast<size_t>(nz));
  double vmin = 0, vmax = 0;  // of the voxels: the int16 form's bounds
  if (b.type == ScalarType::kU8) {
    vmin = 0, vmax = 255;
  } else if (b.type == ScalarType::kF32) {
    vmin = -1e300, vmax = 1e300;  // never int16
  } else {
    ParallelFor(threads, nz, [&](int64_t z) {
      RangeAny(b, {0, 0, z}, {b.dims[0], b.dims[1], z + 1}, &mn[static_cast<size_t>(z)], &mx[static_cast<size_t>(z)]);
    });
    vmin = *std::min_element(mn.begin(), mn.end());
    vmax = *std::max_element(mx.begin(), mx.end());
  }
  g->compact_ = FitsInt16(vmin, vmax);
  const size_t n = 4 * static_cast<size_t>(b.dims[0] * b.dims[1] * b.dims[2]);
  if (g->compact_) g->s16_.resize(n);
  else g->f32_.resize(n);
  // Every record is written: the pages resident at once, 64 MiB at a time on every thread.
  char* at = g->compact_ ? reinterpret_cast<char*>(g->s16_.data()) : reinterpret_cast<char*>(g->f32_.data());
  const size_t bytes = n * (g->compact_ ? sizeof(int16_t) : sizeof(float));
  constexpr size_t kChunk = size_t{64} << 20;
  ParallelFor(threads, static_cast<int64_t>((bytes + kChunk - 1) / kChunk), [&](int64_t i) {
    const size_t from = static_cast<size_t>(i) * kChunk;
    PopulateForWrite(at + from, std::min(kChunk, bytes - from));
  });
  ParallelFor(threads, nz, [&](int64_t z) {
    const Dims lo = {0, 0, z}, hi = {b.dims[0], b.dims[1], z + 1};
    if (g->compact_) FillAny(b, g->s16_.data(), lo, hi);
    else FillAny(b, g->f32_.data(), lo, hi);
  });
  return g;
}

std::shared_ptr<GradientVolume> GradientVolume::BuildNearBlocks(const Brick& b, const Dims& blocks,
                                                                const std::vector<uint8_t>& block_empty) {
  auto g = std::make_shared<GradientVolume>();
  g->dims_ = b.dims;
  double vmin = 0, vmax = 0;
  if (b.type == ScalarType::kU8) vmin = 0, vmax = 255;
  else if (b.type == ScalarType::kF32) vmin = -1e300, vmax = 1e300;
  else RangeAny(b, {0, 0, 0}, b.dims, &vmin, &vmax);
  g->compact_ = FitsInt16(vmin, vmax);
  const size_t n = 4 * static_cast<size_t>(b.dims[0] * b.dims[1] * b.dims[2]);
  if (g->compact_) g->s16_.resize(n);  // zeros, untouched where no block is filled
  else g->f32_.resize(n);
  // A sample taken in block k reads corners up to one voxel past it, and the entry re-sample
  // half a step before it: the records of [kB - 1, kB + B + 2) on each axis. Samples beyond the
  // brick's faces (the half voxel before a volume's low face) are taken without a block lookup
  // and read the face voxels: the blocks on the faces are filled whatever they hold.
  constexpr int B = BlockGrid::kBlock;
  for (int64_t bz = 0; bz < blocks[2]; ++bz)
    for (int64_t by = 0; by < blocks[1]; ++by)
      for (int64_t bx = 0; bx < blocks[0]; ++bx) {
        const bool face = bx == 0 || by == 0 || bz == 0 || bx == blocks[0] - 1 || by == blocks[1] - 1 ||
                          bz == blocks[2] - 1;
        if (!face && block_empty[static_cast<size_t>((bz * blocks[1] + by) * blocks[0] + bx)]) continue;
        const int64_t k[3] = {bx, by, bz};
        Dims lo, hi;
        for (int a = 0; a < 3; ++a) {
          lo[a] = std::max<int64_t>(0, k[a] * B - 1);
          hi[a] = std::min<int64_t>(b.dims[a], k[a] * B + B + 2);
        }
        if (g->compact_) FillAny(b, g->s16_.data(), lo, hi);
        else FillAny(b, g->f32_.data(), lo, hi);
      }
  return g;
}

std::shared_ptr<GradientVolume> GradientVolume::Bricked(std::shared_ptr<BrickedRecords> store) {
  auto g = std::make_shared<GradientVolume>();
  g->dims_ = store->dims();
  g->compact_ = store->compact();
  g->bricked_ = std::move(store);
  return g;
}

size_t GradientVolume::bytes() const {
  if (bricked_) return static_cast<size_t>(bricked_->bytes());
  return s16_.size() * sizeof(int16_t) + f32_.size() * sizeof(float);
}

std::shared_ptr<GradientVolume> GradientVolume::BrickedFor(const Brick& b, const BlockGrid& grid, uint64_t max_bytes) {
  if (b.type == ScalarType::kF32 || grid.min.empty()) return nullptr;
  const float lo = *std::min_element(grid.min.begin(), grid.min.end());
  const float hi = *std::max_element(grid.max.begin(), grid.max.end());
  return Bricked(std::make_shared<BrickedRecords>(b.dims, FitsInt16(lo, hi), max_bytes));
}

std::shared_ptr<const GradientVolume> GradientVolume::ForLocal(const Brick& b, std::shared_ptr<const BlockGrid> grid,
                                                               const RenderSettings& settings, int threads) {
  if (settings.sampler != Sampler::kTrilinear) return nullptr;
  if (settings.empty_space_skipping && b.offset == Dims{0, 0, 0} && b.dims == b.full_dims && grid) {
    // At most what the flat records would take (8 or 16 bytes a voxel).
    const uint64_t voxels = static_cast<uint64_t>(b.dims[0] * b.dims[1] * b.dims[2]);
    auto bricked = BrickedFor(b, *grid, voxels * 8);
    if (bricked) {
      auto r = Renderer::Create(b, settings, grid, nullptr, bricked);
      if (r.ok() && r.value()->PrepareRecords({}, {}, threads)) return bricked;
    }
  }
  return Build(b, threads);
}

std::shared_ptr<GradientVolume> GradientVolume::Direct(const Brick& b) {
  auto g = std::make_shared<GradientVolume>();
  g->dims_ = b.dims;
  g->direct_ = true;
  g->compact_ = false;
  return g;
}

}  // namespace shastra
