// Records kept by brick (volume/bricked_records.h, GradientVolume::Bricked): a renderer that
// reads them gives the pixels, depths and stats of one reading the flat records of the same
// voxels, on every SIMD target; only the bricks near non-empty blocks are made; a full store says
// so instead of rendering wrong.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

#include "volume/bricked_records.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

RenderSettings Scene(const Volume& v, const char* tf_name, double azimuth, double elevation) {
  RenderSettings s;
  s.width = 72;
  s.height = 64;
  s.camera.azimuth = azimuth;
  s.camera.elevation = elevation;
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  auto tf = ResolveTransferFunction(tf_name, ctx);
  REQUIRE(tf.ok());
  s.tf = tf.value();
  return s;
}

std::shared_ptr<BrickedRecords> StoreFor(const Volume& v, bool compact, uint64_t bytes = uint64_t{1} << 30) {
  return std::make_shared<BrickedRecords>(v.dims, compact, bytes);
}

// Renders `s` from the flat records and from records by brick (all made that the renderer asks
// for), on every SIMD target, and compares everything. Returns the store's bricks made.
uint64_t CheckSame(const Volume& v, const RenderSettings& s, const ViewCuts* views = nullptr) {
  const Brick brick = WholeBrick(v);
  auto grid = BlockGrid::Build(brick, 2);
  auto flat = GradientVolume::Build(brick, 2);
  auto store = StoreFor(v, flat->compact());
  uint64_t made = 0;
  for (const std::string& target : SimdTargets()) {
    INFO("SIMD target " << target);
    REQUIRE(ForceSimdTarget(target));
    auto a = Renderer::Create(brick, s, grid, nullptr, flat);
    auto b = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(store));
    REQUIRE(a.ok());
    REQUIRE(b.ok());
    REQUIRE(b.value()->PrepareRecords({}));
    const Rect all{0, 0, s.width, s.height};
    if (views) {
      const auto x = a.value()->RenderViews(all, *views, 2);
      const auto y = b.value()->RenderViews(all, *views, 2);
      REQUIRE(x.size() == y.size());
      for (size_t i = 0; i < x.size(); ++i) {
        CHECK(x[i].rgba == y[i].rgba);
        CHECK(x[i].depth == y[i].depth);
        CHECK(x[i].stats.samples == y[i].stats.samples);
      }
    } else {
      const RenderedImage x = a.value()->Render(all, 2);
      const RenderedImage y = b.value()->Render(all, 2);
      CHECK(x.rgba == y.rgba);
      CHECK(x.depth == y.depth);
      CHECK(x.stats.samples == y.stats.samples);
      CHECK(x.stats.skipped == y.stats.skipped);
      // Something was drawn: an empty image would compare equal whatever the records.
      size_t lit = 0;
      for (size_t i = 3; i < x.rgba.size(); i += 4) lit += x.rgba[i] > 0;
      CHECK(lit > 0);
    }
    made = store->made();
  }
  ForceSimdTarget("");
  return made;
}

const Volume& Phantom() {
  static const Volume v = MakePhantom(PhantomKind::kSheppLogan, {61, 52, 43}, ScalarType::kU16).value();
  return v;
}

TEST_CASE("Records by brick: the same pixels as the flat records, on every target", "[render][bricked]") {
  const Volume& v = Phantom();
  const uint64_t total = static_cast<uint64_t>(((61 + 7) / 8) * ((52 + 7) / 8) * ((43 + 7) / 8));
  for (const char* tf : {"ct-bone", "ct-skin-bone"}) {
    for (const auto& [az, el] : std::vector<std::pair<double, double>>{{30, 20}, {200, -70}, {95, 85}, {0, 0}}) {
      INFO(tf << " azimuth " << az << " elevation " << el);
      RenderSettings s = Scene(v, tf, az, el);
      const uint64_t made = CheckSame(v, s);
      CHECK(made > 0);
      if (std::string(tf) == "ct-bone") CHECK(made < total);  // only near the skull
    }
  }
}

TEST_CASE("Records by brick: steps, jitter, shading, projection and cutaways", "[render][bricked]") {
  const Volume& v = Phantom();
  RenderSettings s = Scene(v, "ct-skin-bone", 40, 30);
  SECTION("coarse steps re-sample a run's entry farther back") {
    for (double step : {1.0, 2.5, 4.0}) {
      INFO("step " << step);
      s.step = step;
      CheckSame(v, s);
    }
  }
  SECTION("no jitter, z-buffer shading, no shading") {
    s.jitter = false;
    CheckSame(v, s);
    s.shading = Shading::kZBuffer;
    CheckSame(v, s);
    s.shading = Shading::kNone;
    CheckSame(v, s);
  }
  SECTION("orthographic, and an eye inside the volume") {
    s.camera.projection = Projection::kOrthographic;
    CheckSame(v, s);
    s.camera.projection = Projection::kPerspective;
    s.camera.zoom = 1;
    s.camera.explicit_eye = true;
    s.camera.eye = {5, -3, 2};
    s.camera.at = {20, 30, 10};
    CheckSame(v, s);
  }
  SECTION("views that differ in cutaways, in one pass") {
    Cutaway box;
    box.kind = Cutaway::Kind::kBox;
    box.v = {30, -1, 20, 62, 26, 44};
    Cutaway plane;
    plane.kind = Cutaway::Kind::kPlane;
    plane.v = {0.3, -0.5, 0.8, 10};
    const ViewCuts views = {{}, {box}, {plane}};
    CheckSame(v, s, &views);
  }
}

// A CT-like signed volume: air at -1000 all round (opacity 0), a ball of bone, and a transfer
// function opaque at 0: a brick nobody made must not read as 0.
TEST_CASE("Records by brick: a brick not made reads as a transparent value, not zero", "[render][bricked]") {
  Volume v;
  v.dims = {40, 37, 45};
  v.type = ScalarType::kI16;
  v.data.resize(static_cast<size_t>(40 * 37 * 45) * 2);
  int16_t* d = reinterpret_cast<int16_t*>(v.data.data());
  for (int64_t z = 0; z < 45; ++z)
    for (int64_t y = 0; y < 37; ++y)
      for (int64_t x = 0; x < 40; ++x) {
        const double r = std::sqrt((x - 22.0) * (x - 22.0) + (y - 17.0) * (y - 17.0) + (z - 20.0) * (z - 20.0));
        d[(z * 37 + y) * 40 + x] = static_cast<int16_t>(r < 9 ? 1200 - 40 * r : -1000);
      }
  RenderSettings s = Scene(v, "ct-bone", 60, 35);
  s.tf.opacity = {{-1000, 0}, {-990, 0}, {-200, 0.3}, {300, 0.1}, {600, 0.6}};
  s.tf.color = {{-1000, 0.2, 0.3, 0.9}, {1200, 1, 1, 0.8}};
  const uint64_t made = CheckSame(v, s);
  CHECK(made > 0);
  CHECK(made < 5 * 5 * 6);
}

TEST_CASE("Records by brick: u8, float records (u16 beyond int16) and data on every face", "[render][bricked]") {
  SECTION("u8, odd sizes") {
    const Volume v = MakePhantom(PhantomKind::kSheppLogan, {13, 9, 17}, ScalarType::kU8).value();
    RenderSettings s = Scene(v, "grey", 20, 10);
    CheckSame(v, s);
  }
  SECTION("u16 values up to 60000: float records") {
    Volume v = MakePhantom(PhantomKind::kSheppLogan, {33, 30, 27}, ScalarType::kU16).value();
    uint16_t* d = reinterpret_cast<uint16_t*>(v.data.data());
    for (size_t i = 0; i < v.data.size() / 2; ++i) d[i] = static_cast<uint16_t>(std::min(60000, d[i] * 20));
    REQUIRE_FALSE(GradientVolume::Build(WholeBrick(v), 1)->compact());
    RenderSettings s = Scene(v, "grey", 120, 40);
    CheckSame(v, s);
  }
  SECTION("noise to the faces: every brick is near something") {
    Volume v;
    v.dims = {19, 23, 21};
    v.type = ScalarType::kU8;
    v.data.resize(19 * 23 * 21);
    uint32_t h = 12345;
    for (auto& b : v.data) h = h * 1664525u + 1013904223u, b = static_cast<uint8_t>(h >> 24);
    RenderSettings s = Scene(v, "grey", 250, -30);
    CheckSame(v, s);
  }
}

TEST_CASE("Records near non-empty blocks (a renderer given none) at coarse steps: the flat records' pixels",
          "[render][bricked]") {
  const Volume& v = Phantom();
  const Brick brick = WholeBrick(v);
  auto grid = BlockGrid::Build(brick, 1);
  auto flat = GradientVolume::Build(brick, 1);
  for (double step : {0.5, 1.5, 3.0}) {
    INFO("step " << step);
    RenderSettings s = Scene(v, "ct-skin-bone", 40, 30);
    s.step = step;
    auto a = Renderer::Create(brick, s, grid, nullptr, flat);
    auto b = Renderer::Create(brick, s, grid, nullptr, nullptr);  // BuildNearBlocks
    REQUIRE(a.ok());
    REQUIRE(b.ok());
    const Rect all{0, 0, s.width, s.height};
    const RenderedImage x = a.value()->Render(all, 1), y = b.value()->Render(all, 1);
    CHECK(x.rgba == y.rgba);
    CHECK(x.depth == y.depth);
  }
}

TEST_CASE("Records by brick: a cell makes only the bricks its rays reach, and casts the same pixels", "[render][bricked]") {
  const Volume& v = Phantom();
  const Brick brick = WholeBrick(v);
  auto grid = BlockGrid::Build(brick, 1);
  auto flat = GradientVolume::Build(brick, 1);
  for (const auto& [az, el] : std::vector<std::pair<double, double>>{{30, 20}, {150, -40}}) {
    RenderSettings s = Scene(v, "ct-skin-bone", az, el);
    s.camera.projection = el < 0 ? Projection::kOrthographic : Projection::kPerspective;
    auto whole_store = StoreFor(v, flat->compact());
    auto whole = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(whole_store));
    REQUIRE(whole.ok());
    REQUIRE(whole.value()->PrepareRecords({}));
    auto a = Renderer::Create(brick, s, grid, nullptr, flat);
    REQUIRE(a.ok());
    for (const Rect& cell : {Rect{0, 0, 36, 32}, Rect{36, 0, 36, 32}, Rect{0, 32, 36, 32}, Rect{36, 32, 36, 32}}) {
      INFO("azimuth " << az << " cell " << RectText(cell));
      auto store = StoreFor(v, flat->compact());
      auto b = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(store));
      REQUIRE(b.ok());
      REQUIRE(b.value()->PrepareRecords({}, {}, 1, &cell));
      CHECK(store->made() < whole_store->made());
      const CellImage x = a.value()->Cast(cell, 1), y = b.value()->Cast(cell, 1);
      CHECK(x.rgba == y.rgba);
      CHECK(x.depth == y.depth);
    }
  }
}

TEST_CASE("Records by brick: a full store gives up bricks no held ticket reads, never one a cast in flight needs",
          "[render][bricked]") {
  const Volume& v = Phantom();
  const Brick brick = WholeBrick(v);
  auto grid = BlockGrid::Build(brick, 1);
  auto flat = GradientVolume::Build(brick, 1);
  RenderSettings s = Scene(v, "ct-skin-bone", 30, 20);
  auto a = Renderer::Create(brick, s, grid, nullptr, flat);
  REQUIRE(a.ok());
  const std::vector<Rect> cells = {Rect{0, 0, 36, 32}, Rect{36, 0, 36, 32}, Rect{0, 32, 36, 32}, Rect{36, 32, 36, 32}};
  // How many bricks each cell needs, each in a store of its own; the small store holds the
  // largest of them and one brick more (the transparent one), less than all four together.
  uint64_t largest = 0, sum = 0;
  for (const Rect& cell : cells) {
    auto own = StoreFor(v, flat->compact());
    auto b = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(own));
    REQUIRE(b.ok());
    REQUIRE(b.value()->PrepareRecords({}, {}, 1, &cell));
    largest = std::max(largest, own->made()), sum += own->made();
  }
  REQUIRE(largest + 1 < sum);
  const uint64_t brick_bytes = static_cast<uint64_t>(StoreFor(v, flat->compact(), 0)->brick_bytes());
  auto store = StoreFor(v, flat->compact(), (largest + 1) * brick_bytes);
  auto b = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(store));
  REQUIRE(b.ok());
  SECTION("cells one after another, each with its ticket: every one casts the flat records' pixels") {
    // Until the store is first full no cell stamps what it reads; the cell that finds it full
    // first is asked again with its reads stamped, and every later one stamps.
    bool full = false;
    for (int round = 0; round < 2; ++round) {
      for (const Rect& cell : cells) {
        INFO("round " << round << " cell " << RectText(cell));
        const uint64_t t = store->Begin();
        CHECK(store->MustStamp() == full);
        REQUIRE(b.value()->PrepareRecords({}, {}, 1, &cell, t));
        full = full || store->given_up() > 0;
        const CellImage x = a.value()->Cast(cell, 1), y = b.value()->Cast(cell, 1);
        store->End(t);
        CHECK(x.rgba == y.rgba);
        CHECK(x.depth == y.depth);
        CHECK(store->bytes() <= store->capacity());
      }
    }
    CHECK(full);
    CHECK(store->given_up() > 0);
  }
  SECTION("a ticket still held keeps its bricks: another cell finds no room, and the first still casts right") {
    const uint64_t t1 = store->Begin();
    REQUIRE(b.value()->PrepareRecords({}, {}, 1, &cells[0], t1));
    const uint64_t made = store->made();
    bool fits_all = true;
    for (size_t k = 1; k < cells.size(); ++k) {
      const uint64_t t = store->Begin();
      fits_all = b.value()->PrepareRecords({}, {}, 1, &cells[k], t) && fits_all;
      store->End(t);
    }
    CHECK_FALSE(fits_all);
    CHECK(store->made() >= made);
    const CellImage x = a.value()->Cast(cells[0], 1), y = b.value()->Cast(cells[0], 1);
    CHECK(x.rgba == y.rgba);
    store->End(t1);
    // Released: the next cell gets its room.
    const uint64_t t2 = store->Begin();
    CHECK(b.value()->PrepareRecords({}, {}, 1, &cells[3], t2));
    const CellImage x3 = a.value()->Cast(cells[3], 1), y3 = b.value()->Cast(cells[3], 1);
    store->End(t2);
    CHECK(x3.rgba == y3.rgba);
  }
  SECTION("without a ticket a full store makes nothing more") {
    REQUIRE(b.value()->PrepareRecords({}, {}, 1, &cells[0]));
    bool fits_all = true;
    for (size_t k = 1; k < cells.size(); ++k) fits_all = b.value()->PrepareRecords({}, {}, 1, &cells[k]) && fits_all;
    CHECK_FALSE(fits_all);
    CHECK(store->given_up() == 0);
  }
}

TEST_CASE("Records by brick: what is made, a full store, and where they may not be used", "[render][bricked]") {
  const Volume& v = Phantom();
  const Brick brick = WholeBrick(v);
  RenderSettings s = Scene(v, "ct-bone", 30, 20);
  auto grid = BlockGrid::Build(brick, 1);
  SECTION("a box of the volume makes only its own bricks; the whole makes the rest") {
    auto store = StoreFor(v, true);
    auto r = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(store));
    REQUIRE(r.ok());
    REQUIRE(r.value()->PrepareRecords({{{0, 0, 0}, {16, 16, 16}}}));
    const uint64_t part = store->made();
    CHECK(part <= 8);
    REQUIRE(r.value()->PrepareRecords({}));
    CHECK(store->made() > part);
    CHECK(store->bytes() == store->made() * static_cast<uint64_t>(store->brick_bytes()) +
                                static_cast<uint64_t>(store->brick_bytes()));  // and one transparent brick
    const uint64_t before = store->made();
    REQUIRE(r.value()->PrepareRecords({}));
    CHECK(store->made() == before);  // nothing twice
  }
  SECTION("a scan-sized volume: the bricks near the skull cost a fraction of the flat records") {
    const Volume big = MakePhantom(PhantomKind::kSheppLogan, {160, 160, 128}, ScalarType::kU16).value();
    const Brick b = WholeBrick(big);
    auto store = StoreFor(big, true);
    auto r = Renderer::Create(b, Scene(big, "ct-bone", 30, 20), nullptr, nullptr, GradientVolume::Bricked(store));
    REQUIRE(r.ok());
    REQUIRE(r.value()->PrepareRecords({}));
    const uint64_t flat = static_cast<uint64_t>(160 * 160 * 128) * 8;
    INFO(store->bytes() << " bytes by brick against " << flat << " flat");
    CHECK(store->bytes() * 3 < flat * 2);
  }
  SECTION("a store too small says so") {
    auto store = StoreFor(v, true, 4 * 5832);
    auto r = Renderer::Create(brick, s, grid, nullptr, GradientVolume::Bricked(store));
    REQUIRE(r.ok());
    CHECK_FALSE(r.value()->PrepareRecords({}));
    CHECK(store->made() <= 3);
  }
  SECTION("not for a part of the volume, float voxels, or without skipping") {
    auto store = StoreFor(v, true);
    Brick part = brick;
    part.dims = {30, 52, 43};
    CHECK_FALSE(Renderer::Create(part, s, nullptr, nullptr, GradientVolume::Bricked(store)).ok());
    RenderSettings no_skip = s;
    no_skip.empty_space_skipping = false;
    CHECK_FALSE(Renderer::Create(brick, no_skip, grid, nullptr, GradientVolume::Bricked(store)).ok());
    Volume f;
    f.dims = v.dims;
    f.type = ScalarType::kF32;
    f.data.assign(static_cast<size_t>(61 * 52 * 43) * 4, 0);
    CHECK_FALSE(Renderer::Create(WholeBrick(f), s, nullptr, nullptr,
                                 GradientVolume::Bricked(std::make_shared<BrickedRecords>(f.dims, false, 1 << 20)))
                    .ok());
  }
}

}  // namespace
}  // namespace shastra
