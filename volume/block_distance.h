// volume/block_distance.h — the empty-space distances the ray caster leaps by, over a block grid
// of 0/1 "empty" flags (x fastest): made once per classification (volume/renderer.cc), each in
// place a row at a time. Pure functions; any thread.
#ifndef SHASTRA_VOLUME_BLOCK_DISTANCE_H_
#define SHASTRA_VOLUME_BLOCK_DISTANCE_H_

#include <cstdint>
#include <vector>

#include "volume/volume.h"

namespace shastra {

// Exact chessboard distance from each empty block to the nearest non-empty one (0 for non-empty
// blocks), by two chamfer passes with the 26 neighbours; blocks outside the grid count as empty.
// Saturates at 255.
std::vector<uint8_t> ChebyshevDistance(const std::vector<uint8_t>& empty, const Dims& nb);

// For each block: the largest r such that the r x r x r box of blocks starting at it and going
// towards the octant's directions (bit a of `octant`: +a, else -a) is all empty (of_empty) or all
// non-empty; 0 for blocks of the other kind. Blocks beyond the grid count as either (rays leave the
// brick there). Capped at 255.
std::vector<uint8_t> AheadDistance(const std::vector<uint8_t>& empty, const Dims& nb, int octant, bool of_empty);

}  // namespace shastra

#endif  // SHASTRA_VOLUME_BLOCK_DISTANCE_H_
