// volume/block_distance.cc — the empty-space distances over a block grid (volume/block_distance.h).
#include "volume/block_distance.h"

#include <algorithm>
#include <array>
#include <cstdint>
#include <vector>

#include "base/populate.h"

namespace shastra {

namespace {

// Rows of a block grid held in place, read with a border of 255 all round: Row(y, z) is row y
// of plane z with one 255 before and after it (all 255 outside the grid). Each call copies into
// its own slot (0..3); a pointer stays good until that slot is asked again.
class BorderedRows {
 public:
  BorderedRows(const uint8_t* grid, const Dims& nb) : grid_(grid), nb_(nb) {
    for (auto& r : rows_) r.assign(static_cast<size_t>(nb[0] + 2), 255);
  }
  const uint8_t* Row(int slot, int64_t y, int64_t z) {
    std::vector<uint8_t>& r = rows_[static_cast<size_t>(slot)];
    if (y < 0 || y >= nb_[1] || z < 0 || z >= nb_[2]) {
      std::fill(r.begin(), r.end(), 255);
    } else {
      std::copy_n(grid_ + (z * nb_[1] + y) * nb_[0], nb_[0], r.begin() + 1);
      r.front() = r.back() = 255;
    }
    return r.data() + 1;
  }

 private:
  const uint8_t* grid_;
  Dims nb_;
  std::array<std::vector<uint8_t>, 4> rows_;
};

}  // namespace

// Exact chessboard distance transform over the block grid (two chamfer passes with the 26
// neighbours); blocks outside the grid count as empty. Saturates at 255. Made in place in the
// result, a row at a time (a fresh grid-sized buffer costs more in page faults than the passes).
std::vector<uint8_t> ChebyshevDistance(const std::vector<uint8_t>& empty, const Dims& nb) {
  const int64_t nx = nb[0], ny = nb[1], nz = nb[2];
  constexpr uint8_t kFar = 255;
  std::vector<uint8_t> d = ResidentZeros(empty.size());
  for (size_t i = 0; i < d.size(); ++i) d[i] = empty[i] ? kFar : 0;
  // Two passes, in raster order (z, then y, then x) and back: each block takes the least of the
  // 13 neighbours that precede it in the pass's order, plus one. A row at a time: the least of
  // the 12 in rows done already (three rows of the plane behind, one of this plane) first for the
  // whole row, then along the row the one just before.
  std::vector<uint8_t> pre(static_cast<size_t>(nx));
  BorderedRows rows(d.data(), nb);
  auto pass = [&](int sg) {
    for (int64_t iz = 0; iz < nz; ++iz) {
      const int64_t z = sg > 0 ? iz : nz - 1 - iz;
      for (int64_t iy = 0; iy < ny; ++iy) {
        const int64_t y = sg > 0 ? iy : ny - 1 - iy;
        const uint8_t* r0 = rows.Row(0, y - 1, z - sg);
        const uint8_t* r1 = rows.Row(1, y, z - sg);
        const uint8_t* r2 = rows.Row(2, y + 1, z - sg);
        const uint8_t* r3 = rows.Row(3, y - sg, z);
        for (int64_t x = 0; x < nx; ++x) {
          const uint8_t a = std::min(std::min(r0[x - 1], r0[x]), r0[x + 1]);
          const uint8_t b = std::min(std::min(r1[x - 1], r1[x]), r1[x + 1]);
          const uint8_t c = std::min(std::min(r2[x - 1], r2[x]), r2[x + 1]);
          const uint8_t e = std::min(std::min(r3[x - 1], r3[x]), r3[x + 1]);
          pre[static_cast<size_t>(x)] = std::min(std::min(a, b), std::min(c, e));
        }
        uint8_t* row_d = &d[static_cast<size_t>((z * ny + y) * nx)];
        int prev = kFar;  // the border before the row
        for (int64_t ix = 0; ix < nx; ++ix) {
          const int64_t x = sg > 0 ? ix : nx - 1 - ix;
          const int v = row_d[x];
          const int relaxed = std::min(v, std::min<int>(pre[static_cast<size_t>(x)], prev) + 1);
          prev = v == 0 ? 0 : relaxed;
          row_d[x] = static_cast<uint8_t>(prev);
        }
      }
    }
  };
  pass(1);
  pass(-1);
  return d;
}

// For each block: the largest r such that the r x r x r box of blocks starting at it and going
// towards the octant's directions (bit a of `octant`: +a, else -a) is all empty (of_empty) or all
// non-empty; 0 for blocks of the other kind. Blocks beyond the grid count as either (rays leave the
// brick there: they neither leap nor look blocks up outside it). Capped at 255.
std::vector<uint8_t> AheadDistance(const std::vector<uint8_t>& empty, const Dims& nb, int octant,
                                          bool of_empty) {
  const int64_t nx = nb[0], ny = nb[1], nz = nb[2];
  const int s[3] = {octant & 1 ? 1 : -1, octant & 2 ? 1 : -1, octant & 4 ? 1 : -1};
  std::vector<uint8_t> d = ResidentZeros(empty.size());
  // Visit blocks so that those ahead come first, a row at a time: the six neighbours ahead in
  // other rows (done already) first for the whole row, then along the row the one ahead in it.
  std::vector<uint8_t> pre(static_cast<size_t>(nx));
  BorderedRows rows(d.data(), nb);
  for (int64_t iz = 0; iz < nz; ++iz) {
    const int64_t z = s[2] > 0 ? nz - 1 - iz : iz;
    for (int64_t iy = 0; iy < ny; ++iy) {
      const int64_t y = s[1] > 0 ? ny - 1 - iy : iy;
      const uint8_t* ra = rows.Row(0, y + s[1], z);
      const uint8_t* rb = rows.Row(1, y, z + s[2]);
      const uint8_t* rc = rows.Row(2, y + s[1], z + s[2]);
      for (int64_t x = 0; x < nx; ++x) {
        const int64_t xa = x + s[0];
        pre[static_cast<size_t>(x)] = std::min(std::min(std::min(ra[x], ra[xa]), std::min(rb[x], rb[xa])),
                                               std::min(rc[x], rc[xa]));
      }
      uint8_t* row_d = &d[static_cast<size_t>((z * ny + y) * nx)];
      const uint8_t* row_e = &empty[static_cast<size_t>((z * ny + y) * nx)];
      // (Without branches: a grid's kinds of block alternate unpredictably.)
      const uint8_t want = of_empty ? 1 : 0;
      uint8_t prev = 255;  // the border beyond the row's far end
      for (int64_t ix = 0; ix < nx; ++ix) {
        const int64_t x = s[0] > 0 ? nx - 1 - ix : ix;
        const uint8_t m = std::min(pre[static_cast<size_t>(x)], prev);
        const uint8_t v = static_cast<uint8_t>(m + (m != 255));
        prev = (row_e[x] != 0) == want ? v : 0;
        row_d[x] = prev;
      }
    }
  }
  return d;
}

}  // namespace shastra
