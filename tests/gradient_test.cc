// GradientVolume: the trilinear caster's voxels with their central differences (issue 11), and
// the guarantees the faster caster keeps: the same bytes from int16 and float records, for any
// thread count and any sub-rectangle, on a real scan with a translucent transfer function.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstring>
#include <random>

#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

template <typename T>
T* Voxels(Volume& v) {
  return reinterpret_cast<T*>(v.data.data());
}

// A volume of `type` with uniform random values in [lo, hi].
Volume RandomVolume(ScalarType type, const Dims& dims, double lo, double hi, uint32_t seed) {
  auto v = MakeVolume(type, dims, {1, 1, 1}, "random");
  REQUIRE(v.ok());
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(lo, hi);
  const int64_t n = dims[0] * dims[1] * dims[2];
  for (int64_t i = 0; i < n; ++i) {
    const double x = std::round(u(rng));
    switch (type) {
      case ScalarType::kU8: Voxels<uint8_t>(v.value())[i] = static_cast<uint8_t>(x); break;
      case ScalarType::kU16: Voxels<uint16_t>(v.value())[i] = static_cast<uint16_t>(x); break;
      case ScalarType::kI16: Voxels<int16_t>(v.value())[i] = static_cast<int16_t>(x); break;
      case ScalarType::kF32: Voxels<float>(v.value())[i] = static_cast<float>(u(rng)); break;
    }
  }
  return std::move(v.value());
}

double VoxelAt(const Volume& v, int64_t x, int64_t y, int64_t z) {
  x = std::clamp<int64_t>(x, 0, v.dims[0] - 1);
  y = std::clamp<int64_t>(y, 0, v.dims[1] - 1);
  z = std::clamp<int64_t>(z, 0, v.dims[2] - 1);
  const size_t i = static_cast<size_t>((z * v.dims[1] + y) * v.dims[0] + x);
  switch (v.type) {
    case ScalarType::kU8: return v.data[i];
    case ScalarType::kU16: return reinterpret_cast<const uint16_t*>(v.data.data())[i];
    case ScalarType::kI16: return reinterpret_cast<const int16_t*>(v.data.data())[i];
    case ScalarType::kF32: return reinterpret_cast<const float*>(v.data.data())[i];
  }
  return 0;
}

// Record channel c of voxel (x, y, z), whichever form the records have.
double RecordAt(const GradientVolume& g, int64_t x, int64_t y, int64_t z, int c) {
  const size_t i = 4 * static_cast<size_t>((z * g.dims()[1] + y) * g.dims()[0] + x) + c;
  return g.compact() ? g.records16()[i] : g.records32()[i];
}

// Trilinear interpolation (clamp to edge, as the caster) of f(x, y, z) at p, in double.
template <typename F>
double Trilinear(const Dims& dims, const F& f, double px, double py, double pz) {
  px = std::clamp(px, 0.0, dims[0] - 1.0), py = std::clamp(py, 0.0, dims[1] - 1.0), pz = std::clamp(pz, 0.0, dims[2] - 1.0);
  const int64_t x = static_cast<int64_t>(px), y = static_cast<int64_t>(py), z = static_cast<int64_t>(pz);
  const double fx = px - x, fy = py - y, fz = pz - z;
  auto at = [&](int64_t i, int64_t j, int64_t k) {
    return f(std::min(i, dims[0] - 1), std::min(j, dims[1] - 1), std::min(k, dims[2] - 1));
  };
  const double c00 = at(x, y, z) + fx * (at(x + 1, y, z) - at(x, y, z));
  const double c01 = at(x, y + 1, z) + fx * (at(x + 1, y + 1, z) - at(x, y + 1, z));
  const double c10 = at(x, y, z + 1) + fx * (at(x + 1, y, z + 1) - at(x, y, z + 1));
  const double c11 = at(x, y + 1, z + 1) + fx * (at(x + 1, y + 1, z + 1) - at(x, y + 1, z + 1));
  const double c0 = c00 + fy * (c01 - c00), c1 = c10 + fy * (c11 - c10);
  return c0 + fz * (c1 - c0);
}

TEST_CASE("GradientVolume differences interpolate to the difference of the interpolated volume one voxel either side",
          "[render]") {
  const Volume v = RandomVolume(ScalarType::kU16, {23, 19, 17}, 0, 4000, 11);
  auto g = GradientVolume::Build(WholeBrick(v), 2);
  REQUIRE(g->compact());
  CHECK(g->bytes() == 8u * 23 * 19 * 17);
  // Every record: the value, then the neighbours' difference with the neighbour beyond a face
  // taken as the face voxel.
  int wrong = 0;
  for (int64_t z = 0; z < 17; ++z)
    for (int64_t y = 0; y < 19; ++y)
      for (int64_t x = 0; x < 23; ++x) {
        wrong += RecordAt(*g, x, y, z, 0) != VoxelAt(v, x, y, z);
        wrong += RecordAt(*g, x, y, z, 1) != VoxelAt(v, x + 1, y, z) - VoxelAt(v, x - 1, y, z);
        wrong += RecordAt(*g, x, y, z, 2) != VoxelAt(v, x, y + 1, z) - VoxelAt(v, x, y - 1, z);
        wrong += RecordAt(*g, x, y, z, 3) != VoxelAt(v, x, y, z + 1) - VoxelAt(v, x, y, z - 1);
      }
  CHECK(wrong == 0);
  // Interpolated, they are the difference of the interpolated volume at p + 1 and p - 1 on each
  // axis, everywhere in the volume, faces included (the shading the caster did before).
  auto value = [&](int64_t x, int64_t y, int64_t z) { return VoxelAt(v, x, y, z); };
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> ux(0, 22), uy(0, 18), uz(0, 16);
  double worst = 0;
  for (int i = 0; i < 2000; ++i) {
    const double x = ux(rng), y = uy(rng), z = uz(rng);
    const double expect[3] = {Trilinear(v.dims, value, x + 1, y, z) - Trilinear(v.dims, value, x - 1, y, z),
                              Trilinear(v.dims, value, x, y + 1, z) - Trilinear(v.dims, value, x, y - 1, z),
                              Trilinear(v.dims, value, x, y, z + 1) - Trilinear(v.dims, value, x, y, z - 1)};
    for (int c = 1; c <= 3; ++c) {
      auto channel = [&](int64_t i, int64_t j, int64_t k) { return RecordAt(*g, i, j, k, c); };
      worst = std::max(worst, std::fabs(Trilinear(v.dims, channel, x, y, z) - expect[c - 1]));
    }
  }
  CHECK(worst < 1e-9);
}

TEST_CASE("GradientVolume keeps int16 records only when every value and difference fits exactly", "[render]") {
  CHECK(GradientVolume::Build(WholeBrick(RandomVolume(ScalarType::kU8, {9, 8, 7}, 0, 255, 1)), 1)->compact());
  CHECK(GradientVolume::Build(WholeBrick(RandomVolume(ScalarType::kI16, {9, 8, 7}, -1024, 3071, 2)), 1)->compact());
  // A range wider than 32767 has differences beyond int16: float records, still exact.
  const Volume wide = RandomVolume(ScalarType::kU16, {9, 8, 7}, 0, 60000, 3);
  auto g = GradientVolume::Build(WholeBrick(wide), 1);
  CHECK_FALSE(g->compact());
  CHECK(g->bytes() == 16u * 9 * 8 * 7);
  CHECK(RecordAt(*g, 4, 4, 4, 0) == VoxelAt(wide, 4, 4, 4));
  CHECK(RecordAt(*g, 4, 4, 4, 1) == VoxelAt(wide, 5, 4, 4) - VoxelAt(wide, 3, 4, 4));
  CHECK_FALSE(GradientVolume::Build(WholeBrick(RandomVolume(ScalarType::kF32, {9, 8, 7}, -1, 1, 4)), 1)->compact());
}

TEST_CASE("Renderer without records makes them near the non-empty blocks only, with the same pixels", "[render]") {
  // What Renderer::Create makes when given no records: only where the rays can read them.
  auto v = MakePhantom(PhantomKind::kSheppLogan, {40, 36, 32}, ScalarType::kU16);
  REQUIRE(v.ok());
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 3000;
  auto tf = ResolveTransferFunction("ct-bone", ctx);
  REQUIRE(tf.ok());
  RenderSettings s;
  s.width = s.height = 96;
  s.camera.azimuth = 30, s.camera.elevation = 20;
  s.tf = tf.value();
  const Brick brick = WholeBrick(v.value());
  auto full = Renderer::Create(brick, s, nullptr, nullptr, GradientVolume::Build(brick, 1));
  auto partial = Renderer::Create(brick, s);
  REQUIRE(full.ok());
  REQUIRE(partial.ok());
  const Rect all{0, 0, s.width, s.height};
  const RenderedImage a = full.value()->Render(all, 2), b = partial.value()->Render(all, 2);
  CHECK(a.rgba == b.rgba);
  CHECK(a.depth == b.depth);
  // A later frame that shows soft tissue (blocks that were empty under ct-bone) must not take
  // the partial records.
  auto soft = ResolveTransferFunction("ct-soft", ctx);
  REQUIRE(soft.ok());
  s.tf = soft.value();
  auto next = Renderer::Create(brick, s, nullptr, partial.value().get());
  auto next_full = Renderer::Create(brick, s, nullptr, nullptr, GradientVolume::Build(brick, 1));
  REQUIRE(next.ok());
  REQUIRE(next_full.ok());
  CHECK(next.value()->Render(all, 2).rgba == next_full.value()->Render(all, 2).rgba);
}

TEST_CASE("Renderer's own records hold the volume's faces, where rays sample without a block lookup", "[render]") {
  // Samples in the half voxel before a volume's low face are taken without a block lookup and
  // read the face voxels: their records must be there even in blocks the transfer function leaves
  // empty. Here the empty value (1000) is transparent but a zero record would read as opaque.
  auto v = MakeVolume(ScalarType::kU16, {36, 36, 36}, {1, 1, 1}, "faces");
  REQUIRE(v.ok());
  for (int64_t z = 0; z < 36; ++z)
    for (int64_t y = 0; y < 36; ++y)
      for (int64_t x = 0; x < 36; ++x) {
        const double r = std::hypot(x - 17.5, y - 17.5, z - 17.5);
        Voxels<uint16_t>(v.value())[(z * 36 + y) * 36 + x] = r < 8 ? 2500 : 1000;
      }
  TransferFunction tf;
  tf.opacity = {{0, 0.5}, {500, 0.5}, {600, 0}, {2000, 0}, {2400, 0.9}, {3000, 0.9}};
  tf.color = {{0, 1, 0, 0}, {3000, 1, 1, 1}};
  for (double azimuth : {0.0, 37.0, 90.0, 200.0}) {
    RenderSettings s;
    s.width = s.height = 80;
    s.camera.azimuth = azimuth, s.camera.elevation = 25;
    s.tf = tf;
    const Brick brick = WholeBrick(v.value());
    auto full = Renderer::Create(brick, s, nullptr, nullptr, GradientVolume::Build(brick, 1));
    auto own = Renderer::Create(brick, s);
    REQUIRE(full.ok());
    REQUIRE(own.ok());
    const Rect all{0, 0, s.width, s.height};
    CHECK(full.value()->Render(all, 1).rgba == own.value()->Render(all, 1).rgba);
  }
}

RenderSettings GradientScene(const TransferFunction& tf) {
  RenderSettings s;
  s.width = s.height = 96;
  s.camera.azimuth = 30, s.camera.elevation = 20;
  s.tf = tf;
  return s;
}

TEST_CASE("Trilinear renders from int16 and from float records are byte-identical", "[render]") {
  auto u16 = MakePhantom(PhantomKind::kSheppLogan, {40, 36, 32}, ScalarType::kU16);
  REQUIRE(u16.ok());
  auto f32 = MakeVolume(ScalarType::kF32, u16->dims, u16->spacing, "phantom as f32");
  REQUIRE(f32.ok());
  const int64_t n = u16->dims[0] * u16->dims[1] * u16->dims[2];
  for (int64_t i = 0; i < n; ++i) Voxels<float>(f32.value())[i] = Voxels<uint16_t>(u16.value())[i];
  REQUIRE(GradientVolume::Build(WholeBrick(u16.value()), 1)->compact());
  REQUIRE_FALSE(GradientVolume::Build(WholeBrick(f32.value()), 1)->compact());
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 3000;
  for (const char* preset : {"ct-bone", "ct-soft"}) {
    auto tf = ResolveTransferFunction(preset, ctx);
    REQUIRE(tf.ok());
    for (Shading shading : {Shading::kGradient, Shading::kNone, Shading::kZBuffer}) {
      RenderSettings s = GradientScene(tf.value());
      s.shading = shading;
      auto a = RenderImage(u16.value(), s, 2);
      auto b = RenderImage(f32.value(), s, 2);
      REQUIRE(a.ok());
      REQUIRE(b.ok());
      CHECK(a->rgba == b->rgba);
      CHECK(a->depth == b->depth);
    }
  }
}

TEST_CASE("The real-scan translucent scene renders the same for any thread count and sub-rectangle",
          "[render][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found (a fresh clone): the CThead scene is not checked");
    return;
  }
  auto v = ReadVolume(data + "/CThead.nhdr");
  REQUIRE(v.ok());
  const RenderSettings s = test::SkinOverBoneScene(160, 21);
  auto one = RenderImage(v.value(), s, 1);
  auto two = RenderImage(v.value(), s, 2);
  REQUIRE(one.ok());
  REQUIRE(two.ok());
  CHECK(one->rgba == two->rgba);
  CHECK(one->depth == two->depth);
  size_t covered = 0;
  for (size_t i = 3; i < one->rgba.size(); i += 4) covered += one->rgba[i - 3] > 0;
  CHECK(covered > one->rgba.size() / 4 / 10);  // the head is there
  const Rect rect{37, 51, 61, 43};
  auto part = RenderRegion(WholeBrick(v.value()), s, rect, 2);
  REQUIRE(part.ok());
  int differ = 0;
  for (int y = 0; y < rect.h; ++y)
    for (int x = 0; x < rect.w * 4; ++x) {
      differ += part->rgba[static_cast<size_t>(y) * rect.w * 4 + x] !=
                one->rgba[(static_cast<size_t>(rect.y + y) * s.width + rect.x) * 4 + x];
    }
  CHECK(differ == 0);
}

}  // namespace
}  // namespace shastra
