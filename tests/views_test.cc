// Several views that differ only in their cutaways, cast in one pass (Renderer::CastViews /
// RenderViews, the paper's §4): each view's image and stats are byte for byte those of rendering
// it alone, and what the pass shared is counted.
#include <catch2/catch.hpp>

#include <array>
#include <string>
#include <utility>
#include <vector>

#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

RenderSettings ViewScene(Sampler sampler, Shading shading, const char* tf_name) {
  RenderSettings s;
  s.width = 88;
  s.height = 72;
  s.camera.azimuth = 35;
  s.camera.elevation = 25;
  s.sampler = sampler;
  s.shading = shading;
  TfContext ctx;
  ctx.data_min = 0;
  ctx.data_max = 2500;
  auto tf = ResolveTransferFunction(tf_name, ctx);
  REQUIRE(tf.ok());
  s.tf = tf.value();
  return s;
}

const Volume& ViewPhantom() {
  static const Volume v = MakePhantom(PhantomKind::kSheppLogan, {56, 48, 44}, ScalarType::kU16).value();
  return v;
}

Cutaway Box(double x0, double y0, double z0, double x1, double y1, double z1) {
  Cutaway c;
  c.kind = Cutaway::Kind::kBox;
  c.v = {x0, y0, z0, x1, y1, z1};
  return c;
}

Cutaway Plane(double nx, double ny, double nz, double d) {
  Cutaway c;
  c.kind = Cutaway::Kind::kPlane;
  c.v = {nx, ny, nz, d};
  return c;
}

// No cutaway, each octant towards the eye, a plane, and two boxes at once.
ViewCuts SomeViews() {
  return {{},
          {Box(27.5, -1, 21.5, 56, 24, 44)},
          {Box(-1, -1, 21.5, 28, 24, 44)},
          {Plane(0.3, -0.5, 0.8, 12)},
          {Box(10, 10, -1, 30, 30, 20), Box(30, 30, 20, 56, 48, 44)},
          {Box(27.5, 23.5, 21.5, 56, 48, 44)}};
}

void CheckEachViewAlone(const RenderSettings& base, const Brick& brick, std::shared_ptr<const GradientVolume> gradients,
                        const ViewCuts& views, int threads) {
  auto grid = BlockGrid::Build(brick, 2);
  auto shared_renderer = Renderer::Create(brick, base, grid, nullptr, gradients);
  REQUIRE(shared_renderer.ok());
  const Rect all{0, 0, base.width, base.height};
  SharedSamples shared;
  const std::vector<RenderedImage> together = shared_renderer.value()->RenderViews(all, views, threads, &shared);
  REQUIRE(together.size() == views.size());
  for (size_t v = 0; v < views.size(); ++v) {
    INFO("view " << v << " of " << views.size());
    RenderSettings one = base;
    one.cutaways = views[v];
    auto alone = Renderer::Create(brick, one, grid, nullptr, gradients);
    REQUIRE(alone.ok());
    const RenderedImage img = alone.value()->Render(all, threads);
    CHECK(together[v].rgba == img.rgba);
    CHECK(together[v].depth == img.depth);
    CHECK(together[v].stats.rays == img.stats.rays);
    CHECK(together[v].stats.samples == img.stats.samples);
    CHECK(together[v].stats.skipped == img.stats.skipped);
    CHECK(together[v].stats.terminated == img.stats.terminated);
  }
  if (base.sampler == Sampler::kTrilinear) {
    CHECK(shared.evaluated > 0);
    CHECK(shared.evaluated < shared.wanted);
    CHECK(shared.shared <= shared.wanted);
  } else {
    CHECK(shared.wanted == 0);
  }
}

TEST_CASE("A cutaway says when it surely holds or misses every point between two corners", "[render][views]") {
  using P = std::array<double, 3>;
  const Cutaway box{Cutaway::Kind::kBox, {0, 0, 0, 10, 10, 10}};
  CHECK(box.Holds(P{1, 2, 3}, P{9, 8, 7}));
  CHECK(box.Holds(P{0, 0, 0}, P{10, 10, 10}));  // Removes takes the faces
  CHECK_FALSE(box.Holds(P{1, 2, 3}, P{9, 8, 10.5}));
  CHECK_FALSE(box.Misses(P{1, 2, 3}, P{9, 8, 10.5}));
  CHECK(box.Misses(P{11, 2, 3}, P{12, 8, 7}));
  const Cutaway plane{Cutaway::Kind::kPlane, {0, 0, 1, 5, 0, 0}};  // removes z > 5
  CHECK(plane.Holds(P{-3, 4, 6}, P{7, -2, 9}));
  CHECK_FALSE(plane.Holds(P{-3, 4, 5}, P{7, -2, 9}));  // z = 5 is kept
  CHECK_FALSE(plane.Holds(P{0, 0, 4}, P{0, 0, 6}));
  CHECK(plane.Misses(P{0, 0, 1}, P{3, 3, 4}));
  // Whatever it says of a box, every point in it agrees.
  for (const Cutaway& c : {box, plane}) {
    for (const auto& [a, b] : std::vector<std::pair<P, P>>{{{1, 1, 1}, {9, 9, 9}}, {{2, 3, 6}, {4, 4, 8}}, {{5, 5, 2}, {12, 6, 4}}}) {
      const bool holds = c.Holds(a, b), misses = c.Misses(a, b);
      for (double t = 0; t <= 1.0; t += 0.125) {
        const double x = a[0] + t * (b[0] - a[0]), y = a[1] + t * (b[1] - a[1]), z = a[2] + t * (b[2] - a[2]);
        if (holds) CHECK(c.Removes(x, y, z));
        if (misses) CHECK_FALSE(c.Removes(x, y, z));
      }
    }
  }
}

TEST_CASE("Views differing only in cutaways render in one pass as each does alone", "[render][views]") {
  const Brick brick = WholeBrick(ViewPhantom());
  SECTION("records, gradient shading, translucent skin") {
    CheckEachViewAlone(ViewScene(Sampler::kTrilinear, Shading::kGradient, "ct-skin"), brick,
                       GradientVolume::Build(brick, 2), SomeViews(), 2);
  }
  SECTION("records, z-buffer shading, bone") {
    CheckEachViewAlone(ViewScene(Sampler::kTrilinear, Shading::kZBuffer, "ct-bone"), brick,
                       GradientVolume::Build(brick, 2), SomeViews(), 1);
  }
  SECTION("from the voxels (what render servers cast), no shading") {
    CheckEachViewAlone(ViewScene(Sampler::kTrilinear, Shading::kNone, "ct-soft"), brick,
                       GradientVolume::Direct(brick), SomeViews(), 2);
  }
  SECTION("from the voxels, gradient shading, without jitter or skipping") {
    RenderSettings s = ViewScene(Sampler::kTrilinear, Shading::kGradient, "ct-skin");
    s.jitter = false;
    s.empty_space_skipping = false;
    CheckEachViewAlone(s, brick, GradientVolume::Direct(brick), SomeViews(), 2);
  }
  SECTION("nearest sampling: view by view") {
    CheckEachViewAlone(ViewScene(Sampler::kNearest, Shading::kGradient, "ct-skin"), brick, nullptr, SomeViews(), 2);
  }
  SECTION("more views than one pass takes") {
    ViewCuts many;
    for (int i = 0; i < kMaxViews + 3; ++i) many.push_back({Box(-1, -1, -1, 4.0 + 2.5 * i, 60, 60)});
    CheckEachViewAlone(ViewScene(Sampler::kTrilinear, Shading::kGradient, "ct-skin"), brick,
                       GradientVolume::Build(brick, 2), many, 2);
  }
}

TEST_CASE("A pass over identical views computes every sample once for all of them", "[render][views]") {
  const Brick brick = WholeBrick(ViewPhantom());
  const RenderSettings s = ViewScene(Sampler::kTrilinear, Shading::kGradient, "ct-skin");
  auto r = Renderer::Create(brick, s, BlockGrid::Build(brick, 2), nullptr, GradientVolume::Build(brick, 2));
  REQUIRE(r.ok());
  const Rect all{0, 0, s.width, s.height};
  SharedSamples same;
  const auto three = r.value()->RenderViews(all, {{}, {}, {}}, 2, &same);
  CHECK(same.wanted == 3 * same.evaluated);
  CHECK(same.shared == same.wanted);
  CHECK(same.SharedFraction() == 1.0);
  CHECK(three[0].rgba == three[1].rgba);
  CHECK(three[1].rgba == three[2].rgba);
  // One view alone shares nothing; its samples are those of Render.
  SharedSamples alone;
  const auto one = r.value()->RenderViews(all, {{}}, 2, &alone);
  CHECK(alone.shared == 0);
  CHECK(alone.wanted == alone.evaluated);
  CHECK(one[0].rgba == r.value()->Render(all, 2).rgba);
  // A view that cuts the front octant away sees deeper: its rays run on after the uncut view's
  // end, so less than all is shared, and the images differ.
  SharedSamples cut;
  const auto two = r.value()->RenderViews(all, {{}, {Box(27.5, -1, 21.5, 56, 24, 44)}}, 2, &cut);
  CHECK(cut.shared < cut.wanted);
  CHECK(cut.shared > 0);
  CHECK(two[0].rgba != two[1].rgba);
}

}  // namespace
}  // namespace shastra
