// Ray caster against analytic cases (STYLE.md 13: known answers within a tolerance).
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <limits>
#include <random>
#include <set>
#include <tuple>

#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

Volume MakeF32(int n, const std::function<float(int, int, int)>& f) {
  auto v = MakeVolume(ScalarType::kF32, {n, n, n}, {1, 1, 1}, "test");
  REQUIRE(v.ok());
  float* p = v->as<float>();
  for (int z = 0; z < n; ++z)
    for (int y = 0; y < n; ++y)
      for (int x = 0; x < n; ++x) *p++ = f(x, y, z);
  return std::move(v.value());
}

// Opacity `a` for values >= 0.5, transparent below; white.
TransferFunction StepTf(double a) {
  TransferFunction tf;
  tf.opacity = {{0, 0}, {0.4999, 0}, {0.5, a}, {1, a}};
  tf.color = {{0, 1, 1, 1}, {1, 1, 1, 1}};
  return tf;
}

RenderSettings OrthoSettings(int size, const TransferFunction& tf) {
  RenderSettings s;
  s.width = s.height = size;
  s.camera.projection = Projection::kOrthographic;
  s.shading = Shading::kNone;
  s.termination = 0;
  s.tf = tf;
  return s;
}

RenderedImage Render(const Volume& v, const RenderSettings& s, int threads = 2) {
  auto r = RenderImage(v, s, threads);
  REQUIRE(r.ok());
  return std::move(r.value());
}

uint8_t AlphaAt(const RenderedImage& img, int x, int y) { return img.rgba[(static_cast<size_t>(y) * img.width + x) * 4 + 3]; }

TEST_CASE("NaN voxels are fully transparent, whatever the transfer function gives the lowest value", "[render]") {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  // Every value opaque: a sample that took the table's first entry would show.
  TransferFunction all;
  all.opacity = {{0, 0.8}, {1, 0.8}};
  all.color = {{0, 1, 0.5, 0.25}, {1, 1, 0.5, 0.25}};
  for (const Sampler sampler : {Sampler::kTrilinear, Sampler::kNearest}) {
    for (const Shading shading : {Shading::kNone, Shading::kGradient}) {
     for (const bool skip : {true, false}) {
      INFO("sampler " << static_cast<int>(sampler) << " shading " << static_cast<int>(shading) << " skipping " << skip);
      RenderSettings s = OrthoSettings(24, all);
      s.sampler = sampler;
      s.shading = shading;
      s.empty_space_skipping = skip;
      s.background = {0, 0, 0, 0};
      {  // a volume of NaN only: nothing but the background
        const Volume v = MakeF32(32, [&](int, int, int) { return nan; });
        const RenderedImage img = Render(v, s);
        for (size_t i = 3; i < img.rgba.size(); i += 4) CHECK(img.rgba[i] == 0);
      }
      {  // a NaN slab in front of a solid: the solid shows through, every depth finite
        // y is the view direction: NaN for y < 8, then a solid of 1.
        const Volume with = MakeF32(32, [&](int, int y, int) { return y < 8 ? nan : 1.0f; });
        const Volume without = MakeF32(32, [&](int, int, int) { return 1.0f; });
        const RenderedImage a = Render(with, s), b = Render(without, s);
        // The solid behind the slab shows where the solid without it does: nothing of the slab
        // is composited.
        size_t lit_a = 0, lit_b = 0;
        for (size_t i = 3; i < a.rgba.size(); i += 4) lit_a += a.rgba[i] > 0, lit_b += b.rgba[i] > 0;
        CHECK(lit_b > 0);
        CHECK(lit_a == lit_b);
        for (float d : a.depth) CHECK(!std::isnan(d));
      }
     }
    }
  }
  SECTION("ComputeStats counts NaN and infinities apart and leaves them out") {
    const float inf = std::numeric_limits<float>::infinity();
    const Volume v = MakeF32(2, [&](int x, int y, int z) {
      const int i = x + 2 * y + 4 * z;
      return i == 0 ? nan : i == 1 ? inf : i == 2 ? -inf : static_cast<float>(i);  // 3..7 finite
    });
    const ValueStats st = ComputeStats(v, 5);
    CHECK(st.nan == 1);
    CHECK(st.pos_inf == 1);
    CHECK(st.neg_inf == 1);
    CHECK(st.min == 3);
    CHECK(st.max == 7);
    CHECK(st.mean == Approx(5));
    uint64_t counted = 0;
    for (uint64_t h : st.histogram) counted += h;
    CHECK(counted == 5);
    double lo = 0, hi = 0;
    ComputeRange(v, &lo, &hi);
    CHECK(lo == 3);
    CHECK(hi == 7);
  }
}

TEST_CASE("RayCaster slab of known opacity gives the predicted transmittance", "[render]") {
  // A slab 20 voxels thick across y (the default view direction): y in [20, 39].
  const Volume v = MakeF32(64, [](int, int y, int) { return y >= 20 && y <= 39 ? 1.0f : 0.0f; });
  const double a = 0.05;
  RenderSettings s = OrthoSettings(32, StepTf(a));
  s.background = {0, 0, 0, 0};
  SECTION("nearest: DDA segment lengths give exactly 20 voxels") {
    s.sampler = Sampler::kNearest;
    RenderedImage img = Render(v, s);
    const double expected = 1.0 - std::pow(1.0 - a, 20.0);
    CHECK(std::fabs(AlphaAt(img, 16, 16) / 255.0 - expected) <= 1.0 / 255.0);
  }
  SECTION("trilinear: within one sample of the formula, for two step sizes") {
    for (double step : {0.5, 0.25}) {
      s.sampler = Sampler::kTrilinear;
      s.step = step;
      RenderedImage img = Render(v, s);
      const double got = AlphaAt(img, 16, 16) / 255.0;
      const double lo = 1.0 - std::pow(1.0 - a, 20.0 - step), hi = 1.0 - std::pow(1.0 - a, 20.0 + step);
      INFO("step " << step << " opacity " << got << " expected " << lo << ".." << hi);
      CHECK(got >= lo - 1.0 / 255.0);
      CHECK(got <= hi + 1.0 / 255.0);
    }
  }
}

TEST_CASE("RayCaster sphere silhouette lands where the projection says", "[render]") {
  const int n = 64;
  const double r = 20.0, c = (n - 1) / 2.0;
  const Volume v = MakeF32(n, [&](int x, int y, int z) {
    const double d = std::sqrt((x - c) * (x - c) + (y - c) * (y - c) + (z - c) * (z - c));
    return static_cast<float>(std::clamp(0.5 - (d - r), 0.0, 1.0));  // 0.5 exactly at radius r
  });
  RenderSettings s = OrthoSettings(128, StepTf(1.0));
  s.background = {0, 0, 0, 0};
  const double R = 0.5 * std::sqrt(3.0) * n;  // bounding-sphere radius the camera frames
  for (Projection proj : {Projection::kOrthographic, Projection::kPerspective}) {
    s.camera.projection = proj;
    RenderedImage img = Render(v, s);
    double radius_px;
    if (proj == Projection::kOrthographic) {
      radius_px = r / (R / (s.height / 2.0));
    } else {
      const double half = 15.0 * M_PI / 180.0, D = R / std::sin(half);
      radius_px = std::tan(std::asin(r / D)) / std::tan(half) * (s.height / 2.0);
    }
    int wrong = 0;
    for (int y = 0; y < s.height; ++y) {
      for (int x = 0; x < s.width; ++x) {
        const double d = std::hypot(x + 0.5 - s.width / 2.0, y + 0.5 - s.height / 2.0);
        const uint8_t alpha = AlphaAt(img, x, y);
        if (d < radius_px - 1.0 && alpha < 250) ++wrong;
        if (d > radius_px + 1.0 && alpha != 0) ++wrong;
      }
    }
    INFO("projection " << static_cast<int>(proj) << " radius " << radius_px << " px");
    CHECK(wrong == 0);
    CHECK(AlphaAt(img, 64, 64) >= 250);
  }
}

// A ray from a random point around the grid towards a random point inside it, clipped to the
// grid's box [-0.5, n-0.5]^3 (t0 >= t1 when it misses).
Ray RandomRayInto(const Dims& dims, std::mt19937& rng, double reach) {
  std::uniform_real_distribution<double> u(-1, 1);
  Ray ray;
  ray.origin = {u(rng) * reach, u(rng) * reach, u(rng) * reach};
  Vec3 target;
  for (int a = 0; a < 3; ++a) target[a] = (dims[a] - 1) / 2.0 + u(rng) * (dims[a] / 2.0 - 1);
  Vec3 d{target[0] - ray.origin[0], target[1] - ray.origin[1], target[2] - ray.origin[2]};
  const double len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  for (auto& c : d) c /= len;
  ray.dir = d;
  double t0 = 0, t1 = 1e9;
  for (int a = 0; a < 3; ++a) {
    double ta = (-0.5 - ray.origin[a]) / d[a], tb = (dims[a] - 0.5 - ray.origin[a]) / d[a];
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta), t1 = std::min(t1, tb);
  }
  ray.t0 = t0, ray.t1 = t1;
  return ray;
}

TEST_CASE("TraverseVoxels visits exactly the voxels a supersampled line crosses", "[render]") {
  const Dims dims{16, 12, 10};
  std::mt19937 rng(1234);
  for (int trial = 0; trial < 30; ++trial) {
    const Ray ray = RandomRayInto(dims, rng, 30);
    const double t0 = ray.t0, t1 = ray.t1;
    const Vec3& d = ray.dir;
    REQUIRE(t1 > t0);
    std::vector<std::tuple<int64_t, int64_t, int64_t>> dda;
    std::vector<double> seg;
    double last_exit = t0;
    bool contiguous = true;
    TraverseVoxels(ray, dims, [&](int64_t x, int64_t y, int64_t z, double tin, double tout) {
      dda.emplace_back(x, y, z);
      seg.push_back(tout - tin);
      contiguous = contiguous && std::fabs(tin - last_exit) < 1e-9;
      last_exit = tout;
      return true;
    });
    CHECK(contiguous);
    CHECK(std::fabs(last_exit - t1) < 1e-9);
    std::set<std::tuple<int64_t, int64_t, int64_t>> brute;
    const int steps = 200000;
    for (int i = 0; i < steps; ++i) {
      const double t = t0 + (t1 - t0) * (i + 0.5) / steps;
      int64_t p[3];
      for (int a = 0; a < 3; ++a) {
        p[a] = std::clamp<int64_t>(static_cast<int64_t>(std::floor(ray.origin[a] + t * d[a] + 0.5)), 0, dims[a] - 1);
      }
      brute.emplace(p[0], p[1], p[2]);
    }
    std::set<std::tuple<int64_t, int64_t, int64_t>> dda_set(dda.begin(), dda.end());
    CHECK(dda_set.size() == dda.size());  // each voxel once
    for (const auto& b : brute) CHECK(dda_set.count(b) == 1);
    // A voxel the brute force missed must be a corner clip far shorter than its sampling step.
    for (size_t i = 0; i < dda.size(); ++i) {
      if (!brute.count(dda[i])) CHECK(seg[i] < 3 * (t1 - t0) / steps);
    }
  }
}

TEST_CASE("RayCaster early termination stops at the first opaque voxel", "[render]") {
  // Two opaque walls: y = 30 (value 1) and y = 40 (value 0.7, a different colour).
  const Volume v = MakeF32(64, [](int, int y, int) { return y == 30 ? 1.0f : y == 40 ? 0.7f : 0.0f; });
  TransferFunction tf;
  tf.opacity = {{0, 0}, {0.5, 0}, {0.6, 1}, {1, 1}};
  tf.color = {{0, 0, 0, 0}, {0.69, 0, 0, 1}, {0.71, 0, 0, 1}, {0.99, 1, 0, 0}, {1, 1, 0, 0}};
  RenderSettings s = OrthoSettings(16, tf);
  s.sampler = Sampler::kNearest;
  s.termination = 0.02;
  auto renderer = Renderer::Create(WholeBrick(v), s);
  REQUIRE(renderer.ok());
  RenderStats stats;
  CellImage cast = renderer.value()->Cast({0, 0, 16, 16}, 1, &stats);
  const Ray ray = renderer.value()->geometry().PixelRay(8, 8);
  const double expected = (29.5 - ray.origin[1]) / ray.dir[1];  // entry into voxel row y = 30
  CHECK(cast.depth[8 * 16 + 8] == Approx(expected).margin(1e-3));
  CHECK(cast.value[8 * 16 + 8] == 1.0f);
  CHECK(cast.rgba[(8 * 16 + 8) * 4 + 0] == 255);  // red from the first wall
  CHECK(cast.rgba[(8 * 16 + 8) * 4 + 2] == 0);    // nothing of the blue wall behind it
  CHECK(stats.terminated == stats.rays);  // every ray that meets the volume stops at the wall
  CHECK(stats.rays > 64);
}

TEST_CASE("RayCaster cutaway box removes exactly its region", "[render]") {
  const Volume v = MakeF32(32, [](int, int, int) { return 1.0f; });
  RenderSettings s = OrthoSettings(64, StepTf(1.0));
  s.background = {0, 0, 0, 0};
  s.termination = 0.02;
  // The orthographic view looks along +y; x runs left to right, z bottom to top.
  auto box = ParseCutaway("box:-1,-1,-1,15.5,40,40");  // the half with x <= 15.5, all of y and z
  REQUIRE(box.ok());
  s.cutaways = {box.value()};
  RenderedImage img = Render(v, s);
  auto renderer = Renderer::Create(WholeBrick(v), s);
  REQUIRE(renderer.ok());
  const auto& geo = renderer.value()->geometry();
  int checked = 0;
  for (int y = 0; y < 64; ++y) {
    for (int x = 0; x < 64; ++x) {
      const Ray ray = geo.PixelRay(x, y);
      if (!(ray.t1 > ray.t0)) continue;
      const double vx = ray.origin[0];  // constant along an orthographic ray looking along y
      if (vx < 15.0 || vx > 16.0) {
        const bool removed = vx <= 15.5;
        CHECK(AlphaAt(img, x, y) == (removed ? 0 : 255));
        ++checked;
      }
    }
  }
  CHECK(checked > 1000);
}

TEST_CASE("RayCaster plane cutaway moves the surface by the cut depth", "[render]") {
  const Volume v = MakeF32(48, [](int, int, int) { return 1.0f; });
  RenderSettings s = OrthoSettings(8, StepTf(1.0));
  s.termination = 0.02;
  s.sampler = Sampler::kNearest;
  auto plain = Renderer::Create(WholeBrick(v), s);
  auto cut = ParseCutaway("plane:0,-1,0,-20");  // removes y < 20
  REQUIRE(cut.ok());
  s.cutaways = {cut.value()};
  auto cutr = Renderer::Create(WholeBrick(v), s);
  REQUIRE(plain.ok());
  REQUIRE(cutr.ok());
  CellImage a = plain.value()->Cast({0, 0, 8, 8}, 1), b = cutr.value()->Cast({0, 0, 8, 8}, 1);
  CHECK(b.depth[4 * 8 + 4] - a.depth[4 * 8 + 4] == Approx(20.0).margin(1e-3));
}

RenderSettings Scene(Sampler sampler, Shading shading) {
  RenderSettings s;
  s.width = 96;
  s.height = 80;
  s.camera.azimuth = 30;
  s.camera.elevation = 20;
  s.sampler = sampler;
  s.shading = shading;
  TfContext ctx;
  ctx.data_min = 0;
  ctx.data_max = 2500;
  auto tf = ResolveTransferFunction("ct-skin", ctx);
  REQUIRE(tf.ok());
  s.tf = tf.value();
  return s;
}

const Volume& Phantom() {
  static const Volume v = MakePhantom(PhantomKind::kSheppLogan, {48, 48, 40}, ScalarType::kU16).value();
  return v;
}

TEST_CASE("RayCaster image does not depend on the thread count", "[render]") {
  for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
    for (Shading shading : {Shading::kNone, Shading::kZBuffer, Shading::kGradient}) {
      RenderSettings s = Scene(sampler, shading);
      RenderedImage one = Render(Phantom(), s, 1);
      RenderedImage three = Render(Phantom(), s, 3);
      RenderedImage seven = Render(Phantom(), s, 7);
      INFO(SamplerName(sampler) << " " << ShadingName(shading));
      CHECK(one.rgba == three.rgba);
      CHECK(one.rgba == seven.rgba);
      CHECK(one.depth == seven.depth);
      CHECK(one.stats.samples == seven.stats.samples);
    }
  }
}

TEST_CASE("RenderRegion equals the same pixels of the whole render", "[render]") {
  std::mt19937 rng(99);
  for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
    for (Shading shading : {Shading::kNone, Shading::kZBuffer, Shading::kGradient}) {
      RenderSettings s = Scene(sampler, shading);
      RenderedImage whole = Render(Phantom(), s, 2);
      std::vector<Rect> rects = {{0, 0, 1, 1}, {95, 79, 1, 1}, {0, 0, 96, 80}, {10, 20, 33, 17}, {60, 0, 36, 80}};
      for (int i = 0; i < 6; ++i) {
        Rect r;
        r.x = static_cast<int>(rng() % 96), r.y = static_cast<int>(rng() % 80);
        r.w = 1 + static_cast<int>(rng() % (96 - r.x)), r.h = 1 + static_cast<int>(rng() % (80 - r.y));
        rects.push_back(r);
      }
      for (const Rect& r : rects) {
        auto part = RenderRegion(WholeBrick(Phantom()), s, r, 1);
        REQUIRE(part.ok());
        int mismatched = 0;
        for (int y = 0; y < r.h; ++y) {
          for (int x = 0; x < r.w; ++x) {
            for (int k = 0; k < 4; ++k) {
              mismatched += part->rgba[(static_cast<size_t>(y) * r.w + x) * 4 + k] !=
                            whole.rgba[(static_cast<size_t>(y + r.y) * 96 + (x + r.x)) * 4 + k];
            }
          }
        }
        INFO(SamplerName(sampler) << " " << ShadingName(shading) << " rect " << r.x << "," << r.y << " " << r.w << "x" << r.h);
        CHECK(mismatched == 0);
      }
    }
  }
}

TEST_CASE("Empty-space skipping changes no pixel and skips samples", "[render]") {
  for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
    RenderSettings s = Scene(sampler, Shading::kGradient);
    RenderedImage skipping = Render(Phantom(), s);
    s.empty_space_skipping = false;
    RenderedImage plain = Render(Phantom(), s);
    INFO(SamplerName(sampler));
    CHECK(skipping.rgba == plain.rgba);
    CHECK(skipping.depth == plain.depth);
    CHECK(skipping.stats.skipped > 0);
    CHECK(plain.stats.skipped == 0);
    CHECK(skipping.stats.samples < plain.stats.samples);
  }
}

// Scattered opaque and translucent balls in empty space (48^3), and a 72x64 view of them whose
// transfer function leaves the space between them empty.
Volume ScatteredBalls() {
  return MakeF32(48, [](int x, int y, int z) {
    float f = 0;
    for (int i = 0; i < 9; ++i) {
      const float cx = 6.0f + (i * 17) % 37, cy = 6.0f + (i * 23) % 37, cz = 6.0f + (i * 29) % 37;
      const float d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz);
      if (d2 < 16) f = std::max(f, i % 2 ? 1.0f : 0.5f);
    }
    return f;
  });
}
RenderSettings BallsSettings() {
  RenderSettings s;
  s.width = 72, s.height = 64;
  s.tf.opacity = {{0.0, 0.0}, {0.3, 0.0}, {0.4, 0.05}, {0.8, 0.05}, {0.9, 0.6}, {1.0, 0.6}};
  s.tf.color = {{0.0, 1, 1, 1}, {1.0, 1, 0.5, 0.2}};
  return s;
}

TEST_CASE("Trilinear leaps over empty space change no pixel whichever way the rays go", "[render]") {
  // Scattered opaque and translucent balls in empty space: rays leap between them in every
  // octant of directions (each has its own leap distances), and along the axes.
  const Volume v = ScatteredBalls();
  RenderSettings s = BallsSettings();
  int views = 0;
  for (double azimuth : {0.0, 45.0, 135.0, 225.0, 315.0, 90.0}) {
    for (double elevation : {-35.0, 0.0, 35.0}) {
      s.camera.azimuth = azimuth, s.camera.elevation = elevation;
      s.empty_space_skipping = true;
      RenderedImage leaping = Render(v, s);
      s.empty_space_skipping = false;
      RenderedImage plain = Render(v, s);
      INFO("azimuth " << azimuth << ", elevation " << elevation);
      CHECK(leaping.rgba == plain.rgba);
      CHECK(leaping.depth == plain.depth);
      CHECK(leaping.stats.skipped > plain.stats.samples / 4);  // most of the volume is empty
      views += leaping.rgba != std::vector<uint8_t>(leaping.rgba.size(), 0);
    }
  }
  CHECK(views == 18);
}

TEST_CASE("Renderer renders a sub-brick exactly like the whole volume", "[render]") {
  // Rays of an orthographic view along y with x,z inside [8,24) only touch those columns.
  const Volume& v = Phantom();
  RenderSettings s = Scene(Sampler::kTrilinear, Shading::kGradient);
  s.camera = Camera();
  s.camera.projection = Projection::kOrthographic;
  auto whole = Renderer::Create(WholeBrick(v), s);
  REQUIRE(whole.ok());
  // Find a pixel rectangle whose rays stay well inside x,z in [12, 36).
  const auto& geo = whole.value()->geometry();
  Rect r{-1, -1, 0, 0};
  for (int y = 0; y < s.height && r.x < 0; ++y)
    for (int x = 0; x < s.width; ++x) {
      Ray ray = geo.PixelRay(x, y);
      if (ray.origin[0] > 16 && ray.origin[0] < 17 && ray.origin[2] > 16 && ray.origin[2] < 17) {
        r = {x, y - 5, 6, 6};  // rows go down while z goes up: the rect spans z 11..17
        break;
      }
    }
  REQUIRE(r.x >= 0);
  Brick sub = WholeBrick(v);
  sub.offset = {12, 0, 12};
  sub.dims = {24, v.dims[1], 24};
  std::vector<uint16_t> copy(static_cast<size_t>(24 * v.dims[1] * 24));
  for (int z = 0; z < 24; ++z)
    for (int y = 0; y < v.dims[1]; ++y)
      for (int x = 0; x < 24; ++x)
        copy[(static_cast<size_t>(z) * v.dims[1] + y) * 24 + x] =
            v.as<uint16_t>()[(static_cast<size_t>(z + 12) * v.dims[1] + y) * v.dims[0] + x + 12];
  sub.data = copy.data();
  auto part = Renderer::Create(sub, s);
  REQUIRE(part.ok());
  CellImage a = whole.value()->Cast(r, 1), b = part.value()->Cast(r, 1);
  CHECK(a.rgba == b.rgba);
  CHECK(a.depth == b.depth);
  int nonzero = 0;
  for (size_t i = 3; i < a.rgba.size(); i += 4) nonzero += a.rgba[i] > 0;
  CHECK(nonzero > 0);
}

TEST_CASE("Z-buffer shading lights a surface facing the eye more than a slanted one", "[render]") {
  // A wedge: surface y = 20 + (x - 32) on the right half, flat y = 20 on the left; the field
  // is linear across the surface so that trilinear interpolation reproduces the planes exactly.
  const Volume v = MakeF32(64, [](int x, int y, int) {
    const double surf = x < 32 ? 20.0 : 20.0 + (x - 32);
    return static_cast<float>(std::clamp(0.5 + (y - surf) / 8.0, 0.0, 1.0));
  });
  TransferFunction tf = StepTf(1.0);
  RenderSettings s = OrthoSettings(64, tf);
  s.shading = Shading::kZBuffer;
  s.termination = 0.02;
  s.light.specular = 0;
  RenderedImage img = Render(v, s);
  auto renderer = Renderer::Create(WholeBrick(v), s);
  const auto& geo = renderer.value()->geometry();
  int flat_x = -1, slant_x = -1;
  for (int x = 0; x < 64; ++x) {
    const double vx = geo.PixelRay(x, 32).origin[0];
    if (flat_x < 0 && vx > 12 && vx < 20) flat_x = x;
    if (slant_x < 0 && vx > 42 && vx < 50) slant_x = x;
  }
  REQUIRE(flat_x >= 0);
  REQUIRE(slant_x >= 0);
  const int flat = img.rgba[(32 * 64 + flat_x) * 4], slant = img.rgba[(32 * 64 + slant_x) * 4];
  // Facing: ambient + diffuse = 1.0 -> 255; 45 degrees: 0.3 + 0.7 * cos(45) = 0.795 -> ~203.
  CHECK(flat >= 250);
  CHECK(slant == Approx(255 * (0.3 + 0.7 * std::cos(M_PI / 4))).margin(6));
}

TEST_CASE("Transfer functions: presets shift by the HU offset, files parse, errors name the line", "[render]") {
  TfContext unsigned_ct;  // CThead-like: 0..3272
  unsigned_ct.data_min = 0, unsigned_ct.data_max = 3272;
  TfContext hu;  // InVesalius-like: -1024..2986
  hu.data_min = -1024, hu.data_max = 2986;
  auto a = ResolveTransferFunction("ct-bone", unsigned_ct);
  auto b = ResolveTransferFunction("ct-bone", hu);
  REQUIRE(a.ok());
  REQUIRE(b.ok());
  CHECK(a->Alpha(1024 + 500) == Approx(b->Alpha(500)));
  CHECK(b->Alpha(0) == 0);  // water is clear in the bone preset
  CHECK(b->Alpha(1200) > 0.9);
  for (const auto& name : TransferFunctionPresets()) CHECK(ResolveTransferFunction(name, hu).ok());

  auto parsed = ParseTransferFunction("# mine\nunits percent\nopacity 0 0\nopacity 100 0.5\ncolor 50 1 0 0\n", "t.tf", hu);
  REQUIRE(parsed.ok());
  CHECK(parsed->Alpha(hu.data_min + 0.5 * (hu.data_max - hu.data_min)) == Approx(0.25));
  CHECK(parsed->Color(0)[0] == 1.0);

  auto bad = ParseTransferFunction("opacity 0 0\nopacity 10 1.5\n", "t.tf", hu);
  REQUIRE_FALSE(bad.ok());
  CHECK_THAT(bad.status().message(), Catch::Contains("t.tf:2") && Catch::Contains("outside 0..1"));
  auto bad2 = ParseTransferFunction("opacty 0 0\n", "t.tf", hu);
  REQUIRE_FALSE(bad2.ok());
  CHECK_THAT(bad2.status().message(), Catch::Contains("unknown keyword"));
  auto missing = ResolveTransferFunction("no-such-preset", hu);
  REQUIRE_FALSE(missing.ok());
  CHECK_THAT(missing.status().message(), Catch::Contains("ct-bone") && Catch::Contains("no-such-preset"));
}

TEST_CASE("A transfer function's sweep gives Alpha's and Color's doubles at nondecreasing values", "[render]") {
  // Presets, and random functions with repeated values (steps) and one-point functions, swept as
  // a classification table is (4096 steps across and beyond the points) and at the points.
  std::mt19937 rng(7);
  std::vector<TransferFunction> tfs;
  TfContext hu;
  hu.data_min = -1024, hu.data_max = 2986;
  for (const auto& name : TransferFunctionPresets()) tfs.push_back(ResolveTransferFunction(name, hu).value());
  for (int k = 0; k < 200; ++k) {
    TransferFunction tf;
    const int no = 1 + static_cast<int>(rng() % 8), nc = 1 + static_cast<int>(rng() % 6);
    for (int i = 0; i < no; ++i) tf.opacity.push_back({static_cast<double>(rng() % 50) * 3.5 - 60, (rng() % 1000) / 999.0});
    for (int i = 0; i < nc; ++i) tf.color.push_back({static_cast<double>(rng() % 50) * 3.5 - 60, (rng() % 7) / 6.0, (rng() % 5) / 4.0, 0.25});
    std::stable_sort(tf.opacity.begin(), tf.opacity.end(), [](auto& a, auto& b) { return a.value < b.value; });
    std::stable_sort(tf.color.begin(), tf.color.end(), [](auto& a, auto& b) { return a.value < b.value; });
    tfs.push_back(tf);
  }
  size_t compared = 0;
  for (const auto& tf : tfs) {
    const double lo = std::min(tf.opacity.front().value, tf.color.front().value) - 20;
    const double hi = std::max(tf.opacity.back().value, tf.color.back().value) + 20;
    std::vector<double> values;
    for (int i = 0; i < 4096; ++i) values.push_back(lo + (hi - lo) * i / 4095);
    for (const auto& p : tf.opacity) values.push_back(p.value);
    for (const auto& p : tf.color) values.push_back(p.value);
    std::sort(values.begin(), values.end());
    TransferFunction::Sweep sweep(tf);
    for (double v : values) {
      const double a = sweep.Alpha(v);
      const auto c = sweep.Color(v);
      const double want_a = tf.Alpha(v);
      const auto want_c = tf.Color(v);
      if (std::memcmp(&a, &want_a, sizeof a) != 0 || std::memcmp(c.data(), want_c.data(), sizeof c) != 0) {
        FAIL("sweep differs at " << v << ": alpha " << a << " vs " << want_a);
      }
      ++compared;
    }
  }
  CHECK(compared > 200 * 4096);
}

TEST_CASE("ParseCutaway accepts planes and boxes and names what is wrong", "[render]") {
  auto p = ParseCutaway("plane:1,0,0,10");
  REQUIRE(p.ok());
  CHECK(p->Removes(11, 0, 0));
  CHECK_FALSE(p->Removes(9, 0, 0));
  auto b = ParseCutaway("box:10,10,10,0,0,0");  // corners in any order
  REQUIRE(b.ok());
  CHECK(b->Removes(5, 5, 5));
  CHECK_FALSE(b->Removes(11, 5, 5));
  CHECK_FALSE(ParseCutaway("plane:1,0,0").ok());
  CHECK_FALSE(ParseCutaway("plane:0,0,0,1").ok());
  CHECK_FALSE(ParseCutaway("sphere:1,2,3,4").ok());
  CHECK_THAT(ParseCutaway("box:1,2,3").status().message(), Catch::Contains("6 numbers"));
  auto pct = ParseCutaway("box:50%,0%,0,100%,100%,10", {10, 20, 30});
  REQUIRE(pct.ok());
  CHECK(pct->v[0] == 4.5);
  CHECK(pct->v[1] == -0.5);
  CHECK(pct->v[4] == 19.5);
  CHECK(pct->v[5] == 10);
  CHECK_FALSE(ParseCutaway("plane:1,0,0,50%", {10, 10, 10}).ok());
}

TEST_CASE("ValidateSettings names the setting that is wrong", "[render]") {
  RenderSettings s;
  s.tf = StepTf(1);
  CHECK(ValidateSettings(s).ok());
  s.step = 0;
  CHECK_THAT(ValidateSettings(s).message(), Catch::Contains("--step"));
  s.step = 0.5;
  s.termination = 1.5;
  CHECK_THAT(ValidateSettings(s).message(), Catch::Contains("--termination"));
  s.termination = 0.02;
  s.camera.explicit_eye = true;
  s.camera.eye = {0, -100, 0};
  s.camera.up = {0, 1, 0};
  CHECK_THAT(ValidateSettings(s).message(), Catch::Contains("--up"));
}

}  // namespace
}  // namespace shastra

namespace shastra {
namespace {

TEST_CASE("Renderer reuses the previous frame's classification without changing pixels", "[render]") {
  RenderSettings s = Scene(Sampler::kTrilinear, Shading::kGradient);
  const Brick brick = WholeBrick(Phantom());
  auto grid = BlockGrid::Build(brick, 2);
  auto first = Renderer::Create(brick, s, grid);
  REQUIRE(first.ok());
  s.camera.azimuth += 40;
  auto reused = Renderer::Create(brick, s, grid, first.value().get());
  auto fresh = Renderer::Create(brick, s, grid);
  REQUIRE(reused.ok());
  REQUIRE(fresh.ok());
  const Rect all{0, 0, s.width, s.height};
  CHECK(reused.value()->Render(all, 2).rgba == fresh.value()->Render(all, 2).rgba);
  // A changed transfer function must not be served from the previous classification.
  s.tf.opacity.back().alpha = 0.01;
  auto changed = Renderer::Create(brick, s, grid, first.value().get());
  auto changed_fresh = Renderer::Create(brick, s, grid);
  CHECK(changed.value()->Render(all, 1).rgba == changed_fresh.value()->Render(all, 1).rgba);
  CHECK(changed.value()->Render(all, 1).rgba != fresh.value()->Render(all, 1).rgba);
}

TEST_CASE("A grid that knows a few more blocks keeps the previous distances and changes no pixel", "[render]") {
  // A render server's grid refresh: blocks whose voxels were unknown (every value) now known.
  const Volume v = ScatteredBalls();
  const Brick brick = WholeBrick(v);
  const auto built = BlockGrid::Build(brick, 1);
  RenderSettings s = BallsSettings();
  s.camera.azimuth = 35, s.camera.elevation = 25;
  const OpacityRanges ranges(s.tf);
  // Unknown at first: 80 empty blocks beside non-empty ones (a leap from them must stop at the
  // next block), spread over the grid; then ten more known each time.
  const auto& nb = built->blocks;
  auto empty_at = [&](int64_t x, int64_t y, int64_t z) {
    if (x < 0 || y < 0 || z < 0 || x >= nb[0] || y >= nb[1] || z >= nb[2]) return true;
    const size_t b = static_cast<size_t>((z * nb[1] + y) * nb[0] + x);
    return ranges.Empty(built->min[b], built->max[b]);
  };
  std::vector<size_t> unknown;
  size_t beside = 0;
  for (int64_t z = 0; z < nb[2]; ++z)
    for (int64_t y = 0; y < nb[1]; ++y)
      for (int64_t x = 0; x < nb[0]; ++x) {
        if (!empty_at(x, y, z)) continue;
        bool near = false;
        for (int dz = -1; dz <= 1; ++dz)
          for (int dy = -1; dy <= 1; ++dy)
            for (int dx = -1; dx <= 1; ++dx) near = near || !empty_at(x + dx, y + dy, z + dz);
        if (near && beside++ % 3 == 1 && unknown.size() < 80) unknown.push_back(static_cast<size_t>((z * nb[1] + y) * nb[0] + x));
      }
  REQUIRE(unknown.size() == 80);
  auto grid_knowing = [&](size_t known_of_them) {
    auto g = BlockGrid::Unknown(brick);
    g->Refresh(brick, {0, 0, 0}, brick.dims, [&](const Dims& first, const Dims&) {
      const auto& nb = g->blocks;
      const size_t b = static_cast<size_t>(((first[2] / BlockGrid::kBlock) * nb[1] + first[1] / BlockGrid::kBlock) * nb[0] +
                                           first[0] / BlockGrid::kBlock);
      const auto at = std::find(unknown.begin(), unknown.end(), b);
      return at == unknown.end() || static_cast<size_t>(at - unknown.begin()) < known_of_them;
    });
    return std::shared_ptr<const BlockGrid>(std::move(g));
  };
  const Rect all{0, 0, s.width, s.height};
  const auto whole = Renderer::Create(brick, s, built);
  REQUIRE(whole.ok());
  const RenderedImage want = whole.value()->Render(all, 1);
  for (Sampler sampler : {Sampler::kTrilinear, Sampler::kNearest}) {
    s.sampler = sampler;
    INFO(SamplerName(sampler));
    auto previous = Renderer::Create(brick, s, grid_knowing(0));
    REQUIRE(previous.ok());
    CHECK(previous.value()->stale_blocks() == 0);
    size_t derived = 0;
    for (size_t k = 10; k <= unknown.size(); k += 10) {
      const auto grid = grid_knowing(k);
      auto next = Renderer::Create(brick, s, grid, previous.value().get());
      auto fresh = Renderer::Create(brick, s, grid);
      REQUIRE(next.ok());
      REQUIRE(fresh.ok());
      INFO("known " << k << " of " << unknown.size());
      const RenderedImage got = next.value()->Render(all, 1), anew = fresh.value()->Render(all, 1);
      CHECK(got.rgba == anew.rgba);
      CHECK(got.depth == anew.depth);
      if (sampler == Sampler::kTrilinear && k == unknown.size()) CHECK(got.rgba == want.rgba);
      CHECK(fresh.value()->stale_blocks() == 0);
      derived += next.value()->stale_blocks() > 0;
      previous = std::move(next);
    }
    CHECK(derived > 0);  // the previous distances were kept at least once
  }
  // A block found empty before but not now is no refinement: classified anew.
  s.sampler = Sampler::kTrilinear;
  auto known = Renderer::Create(brick, s, grid_knowing(unknown.size()));
  auto back = Renderer::Create(brick, s, grid_knowing(0), known.value().get());
  REQUIRE(back.ok());
  CHECK(back.value()->stale_blocks() == 0);
  CHECK(back.value()->Render(all, 1).rgba == want.rgba);
}

}  // namespace
}  // namespace shastra

namespace shastra {
namespace {

TEST_CASE("ViewGeometry footprint holds every pixel whose ray meets the volume", "[render]") {
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> angle(-180, 180), zoom(0.3, 1.0);
  int tight = 0;
  for (int trial = 0; trial < 40; ++trial) {
    Camera cam;
    cam.azimuth = angle(rng), cam.elevation = angle(rng) / 2, cam.roll = angle(rng), cam.zoom = zoom(rng);
    cam.projection = trial % 2 ? Projection::kOrthographic : Projection::kPerspective;
    const ViewGeometry geo({40, 30, 20}, {1, 1.5, 2}, cam, 64, 48);
    int x0, y0, x1, y1;
    geo.Footprint(&x0, &y0, &x1, &y1);
    int missed = 0;
    for (int y = 0; y < 48; ++y)
      for (int x = 0; x < 64; ++x) {
        const Ray r = geo.PixelRay(x, y);
        if (r.t1 > r.t0 && (x < x0 || x >= x1 || y < y0 || y >= y1)) ++missed;
      }
    CHECK(missed == 0);
    tight += (x1 - x0) * (y1 - y0) < 64 * 48;
  }
  CHECK(tight >= 35);  // at zoom <= 1 the bound excludes pixels in (nearly) every view
}

}  // namespace
}  // namespace shastra

namespace shastra {
namespace {

Vec3 Plus(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }

// Distance in mm from world point p to the ray through image point (u, v) of `geo`.
double MissBy(const ViewGeometry& geo, const Dims& dims, const Vec3d& spacing, double u, double v, const Vec3& p) {
  const Ray r = geo.ImageRay(u, v);
  Vec3 o;
  for (int a = 0; a < 3; ++a) o[a] = (r.origin[a] - 0.5 * (dims[a] - 1)) * spacing[a];
  const Vec3 d = Sub(p, o);
  const double along = Dot(d, r.world_dir);
  const Vec3 off = Sub(d, Scale(r.world_dir, along));
  return std::sqrt(Dot(off, off));
}

TEST_CASE("ViewGeometry::Project puts a point of a pixel's ray back on that pixel", "[render]") {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> angle(-180, 180), image(0, 64), t(1, 80);
  const Dims dims{40, 30, 20};
  const Vec3d spacing{1, 1.5, 2};
  for (int trial = 0; trial < 40; ++trial) {
    Camera cam;
    cam.azimuth = angle(rng), cam.elevation = angle(rng) / 2, cam.roll = angle(rng);
    cam.projection = trial % 2 ? Projection::kOrthographic : Projection::kPerspective;
    const ViewGeometry geo(dims, spacing, cam, 64, 48);
    const double u = image(rng), v = image(rng) * 0.75, along = t(rng);
    const Ray r = geo.ImageRay(u, v);
    Vec3 p;
    for (int a = 0; a < 3; ++a) p[a] = (r.origin[a] - 0.5 * (dims[a] - 1)) * spacing[a] + along * r.world_dir[a];
    double pu = -1, pv = -1;
    REQUIRE(geo.Project(p, &pu, &pv));
    CHECK(pu == Approx(u).margin(1e-7));
    CHECK(pv == Approx(v).margin(1e-7));
    // Behind a perspective eye there is no image point.
    if (cam.projection == Projection::kPerspective) CHECK_FALSE(geo.Project(Sub(geo.eye(), geo.forward()), &pu, &pv));
  }
}

TEST_CASE("PanCamera moves the camera and the point it looks at along the image's right and up", "[render]") {
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> angle(-180, 180), zoom(0.5, 3.0), pan(-30, 30);
  const Dims dims{40, 30, 20};
  const Vec3d spacing{1, 1.5, 2};
  for (int trial = 0; trial < 20; ++trial) {
    Camera cam;
    cam.azimuth = angle(rng), cam.elevation = angle(rng) / 2, cam.roll = angle(rng), cam.zoom = zoom(rng);
    cam.projection = trial % 2 ? Projection::kOrthographic : Projection::kPerspective;
    const double px = pan(rng), py = pan(rng);
    const ViewGeometry before(dims, spacing, cam, 64, 64);
    const Camera moved = PanCamera(cam, dims, spacing, px, py);
    CHECK(moved.explicit_eye);
    const ViewGeometry after(dims, spacing, moved, 64, 64);
    // The panned-to point is at the image centre now, seen in the same direction as before.
    const Vec3 target = Plus(Scale(before.right(), px), Scale(before.up(), py));
    CHECK(MissBy(after, dims, spacing, 32, 32, target) < 1e-9);
    double u = 0, v = 0;
    CHECK(after.Project(target, &u, &v));  // and Project says so
    CHECK(u == Approx(32).margin(1e-9));
    CHECK(v == Approx(32).margin(1e-9));
    for (int a = 0; a < 3; ++a) CHECK(after.forward()[a] == Approx(before.forward()[a]).margin(1e-12));
    CHECK(after.half_height() == Approx(before.half_height()));
    // One pixel of drag is PanPerPixel mm at that point: 5 pixels right of the centre is 5 of them.
    const double mm = PanPerPixel(moved, dims, spacing, 64);
    CHECK(MissBy(after, dims, spacing, 37, 32, Plus(target, Scale(before.right(), 5 * mm))) < 1e-9);
    // Panning back by the same amount is the original view.
    const ViewGeometry back(dims, spacing, PanCamera(moved, dims, spacing, -px, -py), 64, 64);
    CHECK(MissBy(back, dims, spacing, 32, 32, {0, 0, 0}) < 1e-9);
  }
  // No pan is the orbit camera itself (so unpanned renders stay bit-identical).
  Camera cam;
  cam.azimuth = 30;
  CHECK_FALSE(PanCamera(cam, dims, spacing, 0, 0).explicit_eye);
}

TEST_CASE("TraverseVoxelsLeaping resumes on exactly the voxels and distances of the plain walk", "[render]") {
  const Dims dims{20, 16, 12};
  std::mt19937 rng(4321);
  std::uniform_real_distribution<double> f(0, 1);
  int leaps = 0;
  for (int trial = 0; trial < 200; ++trial) {
    const Ray ray = RandomRayInto(dims, rng, 40);
    const double t1 = ray.t1;
    if (!(ray.t1 > ray.t0)) continue;
    struct Visit { int64_t x, y, z; double tin, tout; };
    std::vector<Visit> plain;
    TraverseVoxels(ray, dims, [&](int64_t x, int64_t y, int64_t z, double tin, double tout) {
      plain.push_back({x, y, z, tin, tout});
      return true;
    });
    if (plain.size() < 4) continue;
    // Leap once, from a random voxel to a random later distance.
    const size_t from = rng() % (plain.size() - 2);
    const double leap_to = plain[from].tout + f(rng) * (t1 - plain[from].tout) * 0.9;
    std::vector<Visit> leaping;
    bool leapt = false;
    TraverseVoxelsLeaping(ray, dims, [&](int64_t x, int64_t y, int64_t z, double tin, double tout) -> double {
      leaping.push_back({x, y, z, tin, tout});
      if (!leapt && leaping.size() == from + 1) {
        leapt = true;
        return leap_to;
      }
      return 0.0;
    });
    REQUIRE(leapt);
    ++leaps;
    // Before the leap: identical. After it: the plain voxels whose exit lies beyond the leap.
    std::vector<Visit> expected(plain.begin(), plain.begin() + from + 1);
    for (const auto& v : plain) if (v.tout > leap_to) expected.push_back(v);
    REQUIRE(leaping.size() == expected.size());
    for (size_t i = 0; i < expected.size(); ++i) {
      INFO("trial " << trial << " visit " << i << " of " << expected.size() << ", leap after " << from);
      CHECK(leaping[i].x == expected[i].x);
      CHECK(leaping[i].y == expected[i].y);
      CHECK(leaping[i].z == expected[i].z);
      CHECK(leaping[i].tout == expected[i].tout);
      if (i != from + 1) CHECK(leaping[i].tin == expected[i].tin);
    }
  }
  CHECK(leaps > 100);
}

}  // namespace
}  // namespace shastra
