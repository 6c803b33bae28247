// The empty-space distances the caster leaps by (volume/block_distance.h), against their
// definitions computed the slow way on random grids.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cstdlib>
#include <random>
#include <vector>

#include "volume/block_distance.h"

namespace shastra {
namespace {

struct Grid {
  Dims nb;
  std::vector<uint8_t> empty;
  uint8_t at(int64_t x, int64_t y, int64_t z) const { return empty[static_cast<size_t>((z * nb[1] + y) * nb[0] + x)]; }
};

std::vector<Grid> RandomGrids() {
  std::mt19937 rng(11);
  std::vector<Grid> grids;
  for (int t = 0; t < 60; ++t) {
    Grid g;
    g.nb = {1 + static_cast<int64_t>(rng() % 9), 1 + static_cast<int64_t>(rng() % 9), 1 + static_cast<int64_t>(rng() % 9)};
    g.empty.resize(static_cast<size_t>(g.nb[0] * g.nb[1] * g.nb[2]));
    const unsigned dense = rng() % 11;  // 0: all empty .. 10: none
    for (auto& e : g.empty) e = (rng() % 10) >= dense ? 1 : 0;
    grids.push_back(std::move(g));
  }
  return grids;
}

TEST_CASE("ChebyshevDistance is each empty block's chessboard distance to the nearest non-empty one", "[render]") {
  for (const Grid& g : RandomGrids()) {
    const std::vector<uint8_t> d = ChebyshevDistance(g.empty, g.nb);
    REQUIRE(d.size() == g.empty.size());
    for (int64_t z = 0; z < g.nb[2]; ++z)
      for (int64_t y = 0; y < g.nb[1]; ++y)
        for (int64_t x = 0; x < g.nb[0]; ++x) {
          int64_t best = 255;
          if (!g.at(x, y, z)) best = 0;
          for (int64_t c = 0; c < g.nb[2] && best; ++c)
            for (int64_t b = 0; b < g.nb[1]; ++b)
              for (int64_t a = 0; a < g.nb[0]; ++a) {
                if (g.at(a, b, c)) continue;
                best = std::min<int64_t>(best, std::max({std::abs(a - x), std::abs(b - y), std::abs(c - z)}));
              }
          CHECK(d[static_cast<size_t>((z * g.nb[1] + y) * g.nb[0] + x)] == best);
        }
  }
}

TEST_CASE("AheadDistance is the largest box of one kind of block from each block towards its octant", "[render]") {
  for (const Grid& g : RandomGrids()) {
    for (int octant = 0; octant < 8; ++octant)
      for (const bool of_empty : {true, false}) {
        const std::vector<uint8_t> d = AheadDistance(g.empty, g.nb, octant, of_empty);
        REQUIRE(d.size() == g.empty.size());
        const int64_t s[3] = {octant & 1 ? 1 : -1, octant & 2 ? 1 : -1, octant & 4 ? 1 : -1};
        for (int64_t z = 0; z < g.nb[2]; ++z)
          for (int64_t y = 0; y < g.nb[1]; ++y)
            for (int64_t x = 0; x < g.nb[0]; ++x) {
              // The r x r x r box from the block towards the octant, its part inside the grid all of
              // the block's kind (blocks beyond count as either); 0 for the other kind; at most 255.
              auto box_of_kind = [&](int64_t r) {
                for (int64_t c = 0; c < r; ++c)
                  for (int64_t b = 0; b < r; ++b)
                    for (int64_t a = 0; a < r; ++a) {
                      const int64_t X = x + s[0] * a, Y = y + s[1] * b, Z = z + s[2] * c;
                      if (X < 0 || Y < 0 || Z < 0 || X >= g.nb[0] || Y >= g.nb[1] || Z >= g.nb[2]) continue;
                      if ((g.at(X, Y, Z) != 0) != of_empty) return false;
                    }
                return true;
              };
              int64_t want = 0;
              if ((g.at(x, y, z) != 0) == of_empty) {
                want = 1;
                // Past the grid's far side every larger box adds only blocks beyond: 255.
                const int64_t reach = std::max({g.nb[0], g.nb[1], g.nb[2]}) + 1;
                while (want < reach && box_of_kind(want + 1)) ++want;
                if (want == reach) want = 255;
              }
              CHECK(d[static_cast<size_t>((z * g.nb[1] + y) * g.nb[0] + x)] == want);
            }
      }
  }
}

}  // namespace
}  // namespace shastra
