// volume/partition.h — the distributed algorithm's geometry (paper §2.3, §2.4): which image cells
// to render, and which voxels each cell's rays can read.
//
// Volume partitioning: a cell's pixel rays fill a frustum bounded by the four planes through its
// corner rays. For each z slice the frustum's cross-section (clipped to the volume, widened by the
// sampler's stencil) is bounded by a rectangle; those per-slice rectangles are what a render
// server needs. Every voxel any sample of the cell reads — the trilinear footprint, plus the
// central-difference stencil with gradient shading — lies inside them.
//
// Image partitioning: equal squares, or a quadtree that splits a cell while its weight (the bytes
// of its sub-volume) is above an upper bound and stops before a child would fall below a lower
// bound.
//
// Everything here is a pure function of its arguments; thread-safe.
#ifndef SHASTRA_VOLUME_PARTITION_H_
#define SHASTRA_VOLUME_PARTITION_H_

#include <cstdint>
#include <vector>

#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {

// Voxels [x0, x1) x [y0, y1) of one z slice; empty when x0 >= x1.
struct SliceRect {
  int64_t x0 = 0, y0 = 0, x1 = 0, y1 = 0;
  bool empty() const { return x0 >= x1 || y0 >= y1; }
  uint64_t voxels() const { return empty() ? 0 : static_cast<uint64_t>(x1 - x0) * static_cast<uint64_t>(y1 - y0); }
  bool operator==(const SliceRect&) const = default;
};

struct CellFootprint {
  int64_t z0 = 0, z1 = 0;          // slices [z0, z1) that are not empty; z0 == z1 when none
  std::vector<SliceRect> slices;   // slices[k - z0] for k in [z0, z1)
  uint64_t voxels() const;
  // The bounding box of all slice rectangles (the brick a server assembles them into).
  Dims box_offset() const;
  Dims box_dims() const;
  bool operator==(const CellFootprint&) const = default;
};

// Stencil radius: 1 for trilinear/nearest sampling, 2 when the gradient is taken at samples.
int StencilRadius(const RenderSettings& settings);

CellFootprint ComputeFootprint(const ViewGeometry& geometry, const Dims& dims, const Rect& cell, int stencil);

std::vector<Rect> PartitionEqual(int width, int height, int cell_size);

struct AdaptiveBounds {
  uint64_t min_bytes = 64 << 10;  // do not split a cell into children lighter than this
  uint64_t max_bytes = 4 << 20;   // split cells heavier than this (while they are >= 2*min_side)
  int min_side = 8;               // pixels
};
// Quadtree subdivision by weight = bytes of the cell's footprint (voxels * voxel size). The
// cells come sorted by row, then column; `footprints`, when given, receives each cell's footprint
// (computed on the way: a caller that needs them need not compute them again).
std::vector<Rect> PartitionAdaptive(const ViewGeometry& geometry, const Dims& dims, ScalarType type,
                                    int width, int height, int stencil, const AdaptiveBounds& bounds,
                                    std::vector<CellFootprint>* footprints = nullptr);

}  // namespace shastra

#endif  // SHASTRA_VOLUME_PARTITION_H_
