// volume/classification_inl.h — Renderer::Classification (volume/renderer.cc's only): what a
// renderer's casts read that depends on the transfer function, the step and the block grid but
// not on the camera, and how a grid refresh derives one from the previous. Included by
// volume/renderer.cc alone.
#ifndef SHASTRA_VOLUME_CLASSIFICATION_INL_H_
#define SHASTRA_VOLUME_CLASSIFICATION_INL_H_

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

#include "volume/block_distance.h"
#include "volume/bricked_records.h"
#include "volume/cast_batch.h"
#include "volume/render.h"

namespace shastra {

// Everything that depends on the transfer function, the step and the block grid but not on the
// camera: shared between the renderers of an animation's frames.
struct Renderer::Classification {
  std::shared_ptr<const BlockGrid> grid;
  TransferFunction tf;
  double step = 0, ref = 0;
  std::vector<cast::TableEntry> table;  // trilinear: opacity corrected for the step
  std::vector<float> sigma;       // nearest: extinction per millimetre
  std::shared_ptr<const OpacityRanges> ranges;  // which blocks the transfer function leaves empty
  std::vector<uint8_t> block_empty;
  // Blocks found empty since this classification's distances were last made exactly: derived
  // from an earlier one (Derive), their distances are the least that is true (1) and others' are
  // the earlier ones, true still but shorter than they could be.
  size_t stale = 0;
  // Chebyshev distance, in blocks, from each empty block to the nearest non-empty one (0 for
  // non-empty blocks): every block within distance-1 of an empty block is empty too, so a ray
  // can leap across that whole cube of blocks at once.
  std::vector<uint8_t> block_dist;
  // Per octant of ray directions (bit a set: moving towards +a): how many blocks ahead, on every
  // axis at once, are empty starting at each block (0 for non-empty ones). A ray leaps across
  // that box, which reaches farther than the cube centred on the block. Made when a ray first
  // needs its octant (a view uses one to four of them).
  const uint8_t* Ahead(int octant) const { return AheadOf(octant, true); }
  // The same for non-empty blocks (0 for empty ones): a ray needs no block lookups across that box.
  const uint8_t* FullAhead(int octant) const { return AheadOf(octant, false); }
  const uint8_t* AheadOf(int octant, bool of_empty) const {
    const int i = octant + (of_empty ? 0 : 8);
    std::call_once(ahead_once[i], [&] {
      ahead[i] = AheadDistance(block_empty, grid->blocks, octant, of_empty);
      ahead_made[i].store(true, std::memory_order_release);
    });
    return ahead[i].data();
  }
  mutable std::array<std::once_flag, 16> ahead_once;
  mutable std::array<std::vector<uint8_t>, 16> ahead;
  mutable std::array<std::atomic<bool>, 16> ahead_made{};  // ahead[i] is made (read by Derive)
  std::vector<int> nonzero_up, nonzero_down;  // nearest index >= i / <= i with opacity > 0
  float lo = 0, scale = 1;                    // table index = (v - lo) * scale + 0.5
  // Records by brick (volume/bricked_records.h): per brick of 8^3 voxels of the brick grid
  // `bricks`, whether a sample that this classification does not leave transparent can have its
  // lower corner in it. Such samples lie in non-empty blocks, or (a run's entry, re-sampled one
  // step back) up to `reach` voxels beside one: a brick is near when a non-empty block lies
  // within that reach on every axis. Made once, when first asked.
  const std::vector<uint8_t>& NearBricks(const Dims& bricks, int reach) const {
    std::call_once(near_once, [&] { near = shastra::NearBricks(block_empty, grid->blocks, bricks, reach); });
    return near;
  }
  mutable std::once_flag near_once;
  mutable std::vector<uint8_t> near;
  // Records by brick, per region of 4^3 bricks (a 32^3 cache block, what a render server's cell
  // names): the store's given_up() + 1 when every near brick in it was found made, so that a
  // cell need not look at them again until the store gives a brick up. Written by any thread.
  uint64_t* RegionsDone(const Dims& bricks) const {
    std::call_once(done_once, [&] {
      size_t n = 1;
      for (int a = 0; a < 3; ++a) n *= static_cast<size_t>((bricks[a] + kRegion - 1) / kRegion);
      regions_done.assign(n, 0);
    });
    return regions_done.data();
  }
  static constexpr int64_t kRegion = 4;
  mutable std::once_flag done_once;
  mutable std::vector<uint64_t> regions_done;
  // The minimum of the first empty block (a value this classification leaves transparent): false
  // when no block is empty. Found once.
  bool ClearValue(float* v) const {
    std::call_once(clear_once, [&] {
      for (size_t b = 0; b < block_empty.size() && !has_clear; ++b) {
        if (block_empty[b]) has_clear = true, clear_value = grid->min[b];
      }
    });
    *v = clear_value;
    return has_clear;
  }
  mutable std::once_flag clear_once;
  mutable bool has_clear = false;
  mutable float clear_value = 0;

  // The classification of the same transfer function, step and grid layout for `g`, a grid that
  // only knows more than p's: no block p found empty is non-empty in g (a render server's grid
  // refresh: blocks whose voxels were unknown, taken as holding every value, now hold what
  // arrived). The tables are p's; a block found empty now gets the least true distances (1 for
  // its empty ones, 0 for its non-empty ones), and every other block keeps p's, which stay true
  // with fewer non-empty blocks (a leap stops sooner; sampling a block that is in fact empty
  // composites nothing, so the pixels are the same). Made fresh instead (null) when g is not such
  // a grid or blocks would stay stale beyond a sixteenth of the empty ones: distances that short
  // would cost casts more than making them (a grid refresh at the edge of a turning view finds a
  // few; the first ones of an arriving volume find most).
  static std::shared_ptr<Classification> Derive(const Classification& p, std::shared_ptr<const BlockGrid> g) {
    if (!p.ranges || !p.grid || !g || p.grid->blocks != g->blocks || p.grid->min.size() != g->min.size()) return nullptr;
    std::vector<size_t> found;  // blocks empty in g, not in p
    size_t empty = 0;
    for (size_t b = 0; b < g->min.size(); ++b) {
      empty += p.block_empty[b];
      if (g->min[b] == p.grid->min[b] && g->max[b] == p.grid->max[b]) continue;
      const bool now = p.ranges->Empty(g->min[b], g->max[b]);
      if (now == (p.block_empty[b] != 0)) continue;
      if (!now) return nullptr;  // a block p skips holds voxels g does not: anew
      found.push_back(b);
    }
    empty += found.size();
    if (16 * (p.stale + found.size()) > empty) return nullptr;
    auto c = std::make_shared<Classification>();
    c->grid = std::move(g);
    c->tf = p.tf;
    c->step = p.step, c->ref = p.ref;
    c->table = p.table, c->sigma = p.sigma;
    c->nonzero_up = p.nonzero_up, c->nonzero_down = p.nonzero_down;
    c->lo = p.lo, c->scale = p.scale;
    c->ranges = p.ranges;
    c->block_empty = p.block_empty;
    c->block_dist = p.block_dist;
    for (size_t b : found) c->block_empty[b] = 1, c->block_dist[b] = 1;
    c->stale = p.stale + found.size();
    for (int i = 0; i < 16; ++i) {
      if (!p.ahead_made[static_cast<size_t>(i)].load(std::memory_order_acquire)) continue;  // made when asked
      const bool of_empty = i < 8;
      std::call_once(c->ahead_once[static_cast<size_t>(i)], [&] {
        std::vector<uint8_t>& a = c->ahead[static_cast<size_t>(i)];
        a = p.ahead[static_cast<size_t>(i)];
        for (size_t b : found) a[b] = of_empty ? 1 : 0;
        c->ahead_made[static_cast<size_t>(i)].store(true, std::memory_order_release);
      });
    }
    return c;
  }
};

}  // namespace shastra

#endif  // SHASTRA_VOLUME_CLASSIFICATION_INL_H_
