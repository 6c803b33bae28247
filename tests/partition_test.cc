// Image and volume partitioning (paper §2.3-2.4): what is sent for a cell is all its rays read.
#include <catch2/catch.hpp>

#include <random>
#include <set>

#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

Volume TestVolume() {
  auto v = MakePhantom(PhantomKind::kSheppLogan, {40, 36, 30}, ScalarType::kU16);
  REQUIRE(v.ok());
  v->spacing = {1.0, 1.3, 2.0};
  return std::move(v.value());
}

RenderSettings Settings(std::mt19937& rng, Sampler sampler, Shading shading) {
  std::uniform_real_distribution<double> angle(-180, 180), zoom(0.8, 2.5);
  RenderSettings s;
  s.width = 64;
  s.height = 48;
  s.camera.azimuth = angle(rng);
  s.camera.elevation = angle(rng) / 2;
  s.camera.roll = angle(rng);
  s.camera.zoom = zoom(rng);
  s.camera.projection = rng() % 2 ? Projection::kOrthographic : Projection::kPerspective;
  s.sampler = sampler;
  s.shading = shading;
  s.termination = 0;  // every ray runs to the end: all its samples count
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 2500;
  s.tf = ResolveTransferFunction("ct-soft", ctx).value();
  return s;
}

// The server's brick: the footprint's bounding box, its slice rectangles copied in, the rest
// filled with `fill` (0 as a server does, or a poison value to catch any read outside).
std::vector<uint16_t> BrickOf(const Volume& v, const CellFootprint& fp, uint16_t fill, Brick* brick) {
  const Dims off = fp.box_offset(), bd = fp.box_dims();
  std::vector<uint16_t> data(static_cast<size_t>(bd[0] * bd[1] * bd[2]), fill);
  for (int64_t k = fp.z0; k < fp.z1; ++k) {
    const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
    for (int64_t y = r.y0; y < r.y1; ++y)
      for (int64_t x = r.x0; x < r.x1; ++x)
        data[static_cast<size_t>(((k - off[2]) * bd[1] + (y - off[1])) * bd[0] + (x - off[0]))] =
            v.as<uint16_t>()[static_cast<size_t>((k * v.dims[1] + y) * v.dims[0] + x)];
  }
  *brick = WholeBrick(v);
  brick->offset = off;
  brick->dims = bd;
  brick->data = data.data();
  return data;
}

TEST_CASE("Cell footprint holds every voxel the cell's rays read", "[partition]") {
  const Volume v = TestVolume();
  std::mt19937 rng(2024);
  int cells_checked = 0;
  for (int trial = 0; trial < 8; ++trial) {
    for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
      for (Shading shading : {Shading::kNone, Shading::kGradient}) {
        RenderSettings s = Settings(rng, sampler, shading);
        s.empty_space_skipping = trial % 2 == 0;
        auto whole = Renderer::Create(WholeBrick(v), s);
        REQUIRE(whole.ok());
        for (const Rect& cell : PartitionEqual(s.width, s.height, 16)) {
          const CellFootprint fp = ComputeFootprint(whole.value()->geometry(), v.dims, cell, StencilRadius(s));
          const CellImage want = whole.value()->Cast(cell, 1);
          bool any_hit = false;
          for (size_t i = 3; i < want.rgba.size(); i += 4) any_hit = any_hit || want.rgba[i] > 0;
          if (fp.voxels() == 0) {
            CHECK_FALSE(any_hit);  // an empty footprint means no ray meets the volume
            continue;
          }
          // Poison everything outside the footprint with dense bone: any read of it would show.
          Brick poisoned;
          auto keep = BrickOf(v, fp, 3000, &poisoned);
          auto part = Renderer::Create(poisoned, s);
          REQUIRE(part.ok());
          const CellImage got = part.value()->Cast(cell, 1);
          INFO("trial " << trial << " " << SamplerName(sampler) << " " << ShadingName(shading) << " cell "
                        << cell.x << "," << cell.y);
          CHECK(got.rgba == want.rgba);
          CHECK(got.depth == want.depth);
          ++cells_checked;
        }
      }
    }
  }
  CHECK(cells_checked > 100);
}

TEST_CASE("Cell footprint is not much larger than the voxels the rays need", "[partition]") {
  const Volume v = TestVolume();
  std::mt19937 rng(77);
  uint64_t sent = 0, needed = 0;
  for (int trial = 0; trial < 4; ++trial) {
    RenderSettings s = Settings(rng, Sampler::kTrilinear, Shading::kNone);
    const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
    const double dt = s.step * 1.0;
    for (const Rect& cell : PartitionEqual(s.width, s.height, 16)) {
      const CellFootprint fp = ComputeFootprint(geo, v.dims, cell, 1);
      std::set<std::tuple<int64_t, int64_t, int64_t>> touched;
      for (int py = cell.y; py < cell.y + cell.h; ++py)
        for (int px = cell.x; px < cell.x + cell.w; ++px) {
          const Ray ray = geo.PixelRay(px, py);
          for (double t = ray.t0; t < ray.t1; t += dt * 0.25) {
            int64_t b[3];
            for (int a = 0; a < 3; ++a) {
              const double p = std::clamp(ray.origin[a] + t * ray.dir[a], 0.0, v.dims[a] - 1.0);
              b[a] = static_cast<int64_t>(p);
            }
            for (int dz = 0; dz < 2; ++dz)
              for (int dy = 0; dy < 2; ++dy)
                for (int dx = 0; dx < 2; ++dx)
                  touched.emplace(std::min(b[0] + dx, v.dims[0] - 1), std::min(b[1] + dy, v.dims[1] - 1),
                                  std::min(b[2] + dz, v.dims[2] - 1));
          }
        }
      sent += fp.voxels();
      needed += touched.size();
    }
  }
  const double overhead = static_cast<double>(sent) / static_cast<double>(needed);
  WARN("footprint overhead: " << sent << " voxels sent for " << needed << " read (" << overhead << "x)");
  CHECK(needed > 0);
  CHECK(overhead >= 1.0);
  CHECK(overhead < 2.5);
}

TEST_CASE("PartitionEqual tiles the image exactly once", "[partition]") {
  for (int cell : {1, 7, 16, 64, 100}) {
    std::vector<int> count(70 * 50, 0);
    for (const Rect& r : PartitionEqual(70, 50, cell)) {
      CHECK(r.w <= cell);
      CHECK(r.h <= cell);
      for (int y = r.y; y < r.y + r.h; ++y)
        for (int x = r.x; x < r.x + r.w; ++x) count[y * 70 + x]++;
    }
    for (int c : count) CHECK(c == 1);
  }
}

TEST_CASE("PartitionAdaptive splits heavy cells, keeps light ones, and covers every hit pixel", "[partition]") {
  const Volume v = TestVolume();
  RenderSettings s;
  s.width = 96;
  s.height = 80;
  s.camera.azimuth = 25;
  s.camera.elevation = 15;
  const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
  AdaptiveBounds bounds;
  bounds.max_bytes = 8 << 10;
  bounds.min_bytes = 1 << 10;
  bounds.min_side = 4;
  std::vector<CellFootprint> footprints;
  const auto cells = PartitionAdaptive(geo, v.dims, v.type, s.width, s.height, 1, bounds, &footprints);
  REQUIRE(cells.size() > 4);
  // The footprints it hands back are those of its cells.
  REQUIRE(footprints.size() == cells.size());
  for (size_t i = 0; i < cells.size(); ++i) CHECK(footprints[i] == ComputeFootprint(geo, v.dims, cells[i], 1));
  std::vector<int> count(static_cast<size_t>(s.width * s.height), 0);
  int sizes = 0, kept_whole = 0;
  std::set<int> widths;
  for (const Rect& r : cells) {
    const uint64_t bytes = ComputeFootprint(geo, v.dims, r, 1).voxels() * 2;
    if (r.w >= 2 * bounds.min_side && r.h >= 2 * bounds.min_side && bytes > bounds.max_bytes) {
      // Left whole only because a child would have been lighter than the lower bound.
      const int hw = r.w / 2, hh = r.h / 2;
      const Rect kids[4] = {{r.x, r.y, hw, hh}, {r.x + hw, r.y, r.w - hw, hh}, {r.x, r.y + hh, hw, r.h - hh},
                            {r.x + hw, r.y + hh, r.w - hw, r.h - hh}};
      uint64_t lightest = UINT64_MAX;
      for (const Rect& k : kids) {
        const uint64_t kb = ComputeFootprint(geo, v.dims, k, 1).voxels() * 2;
        if (kb > 0) lightest = std::min(lightest, kb);
      }
      CHECK(lightest < bounds.min_bytes);
      ++kept_whole;
    }
    widths.insert(r.w);
    ++sizes;
    for (int y = r.y; y < r.y + r.h; ++y)
      for (int x = r.x; x < r.x + r.w; ++x) count[static_cast<size_t>(y * s.width + x)]++;
  }
  CHECK(widths.size() > 1);  // adaptive: cells of different sizes
  CHECK(kept_whole > 0);     // the lower bound did stop some splits (the check above ran)
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      const Ray ray = geo.PixelRay(x, y);
      const int c = count[static_cast<size_t>(y * s.width + x)];
      CHECK(c <= 1);
      if (ray.t1 > ray.t0) CHECK(c == 1);
    }
}

}  // namespace
}  // namespace shastra
