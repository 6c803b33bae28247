// The trilinear caster's batch kernels (volume/cast_batch.h) are compiled once per instruction set
// and chosen at run time. Every target must give the same bytes: render servers on different
// CPUs assemble one image. Each test forces every target this CPU has and compares the images.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <string>
#include <vector>

#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

// Restores the default target when a test ends, whatever happened.
struct ForcedTarget {
  explicit ForcedTarget(const std::string& name) { REQUIRE(ForceSimdTarget(name)); }
  ~ForcedTarget() { ForceSimdTarget(""); }
};

struct Scene {
  std::string name;
  RenderSettings settings;
  Rect rect;  // the region rendered (the whole image when w == 0)
};

RenderedImage RenderScene(const Brick& brick, const Scene& sc) {
  const RenderSettings& s = sc.settings;
  const Rect whole{0, 0, s.width, s.height};
  auto img = RenderRegion(brick, s, sc.rect.w ? sc.rect : whole, 2);
  REQUIRE(img.ok());
  return std::move(img.value());
}

// Every target's image of every scene equals the first target's.
void CheckTargetsAgree(const Brick& brick, const std::vector<Scene>& scenes) {
  const std::vector<std::string> targets = SimdTargets();
  REQUIRE(!targets.empty());
  CHECK(targets.front() == "sse2");
  std::vector<RenderedImage> first;
  for (const std::string& t : targets) {
    ForcedTarget forced(t);
    CHECK(SimdTarget() == t);
    for (size_t i = 0; i < scenes.size(); ++i) {
      RenderedImage img = RenderScene(brick, scenes[i]);
      if (t == targets.front()) {
        first.push_back(std::move(img));
        continue;
      }
      INFO("target " << t << ", scene " << scenes[i].name);
      CHECK(img.rgba == first[i].rgba);
      CHECK(img.depth == first[i].depth);
    }
  }
  // Something was drawn: the comparison means something.
  for (size_t i = 0; i < first.size(); ++i) {
    size_t lit = 0;
    for (size_t p = 0; p + 3 < first[i].rgba.size(); p += 4) lit += first[i].rgba[p] + first[i].rgba[p + 1] > 0;
    INFO("scene " << scenes[i].name);
    CHECK(lit > first[i].rgba.size() / 4 / 20);
  }
}

std::vector<Scene> Scenes(const TransferFunction& soft, const TransferFunction& bone) {
  std::vector<Scene> out;
  auto add = [&](const std::string& name, auto&& edit) {
    Scene sc;
    sc.name = name;
    sc.settings.width = 120, sc.settings.height = 100;
    sc.settings.camera.azimuth = 33, sc.settings.camera.elevation = 21;
    sc.settings.tf = soft;
    edit(sc);
    out.push_back(std::move(sc));
  };
  add("soft gradient", [](Scene&) {});
  add("soft none", [](Scene& sc) { sc.settings.shading = Shading::kNone; });
  add("bone zbuffer", [&](Scene& sc) { sc.settings.tf = bone, sc.settings.shading = Shading::kZBuffer; });
  add("no jitter, no skipping", [](Scene& sc) { sc.settings.jitter = false, sc.settings.empty_space_skipping = false; });
  add("cutaway", [](Scene& sc) {
    auto c = ParseCutaway("box:0,0,0,50%,60%,100%", Dims{48, 44, 40});
    REQUIRE(c.ok());
    sc.settings.cutaways.push_back(c.value());
  });
  add("large step, early termination", [](Scene& sc) { sc.settings.step = 3.7, sc.settings.termination = 0.3; });
  add("zoomed in past the volume's faces", [](Scene& sc) { sc.settings.camera.zoom = 3.0; });
  add("sub-rectangle", [](Scene& sc) { sc.rect = Rect{17, 23, 41, 37}; });
  return out;
}

TEST_CASE("Every SIMD target renders the same bytes (int16 and float records)", "[render]") {
  auto u16 = MakePhantom(PhantomKind::kSheppLogan, {48, 44, 40}, ScalarType::kU16);
  REQUIRE(u16.ok());
  // A float volume with values that are not integers: float records.
  auto f32 = MakeVolume(ScalarType::kF32, u16->dims, u16->spacing, "phantom with noise");
  REQUIRE(f32.ok());
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> noise(-0.37f, 0.37f);
  const int64_t n = u16->dims[0] * u16->dims[1] * u16->dims[2];
  for (int64_t i = 0; i < n; ++i) {
    reinterpret_cast<float*>(f32->data.data())[i] = reinterpret_cast<const uint16_t*>(u16->data.data())[i] + noise(rng);
  }
  REQUIRE(GradientVolume::Build(WholeBrick(u16.value()), 1)->compact());
  REQUIRE_FALSE(GradientVolume::Build(WholeBrick(f32.value()), 1)->compact());
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 3000;
  auto soft = ResolveTransferFunction("ct-soft", ctx);
  auto bone = ResolveTransferFunction("ct-bone", ctx);
  REQUIRE(soft.ok());
  REQUIRE(bone.ok());
  const auto scenes = Scenes(soft.value(), bone.value());
  SECTION("int16 records") { CheckTargetsAgree(WholeBrick(u16.value()), scenes); }
  SECTION("float records") { CheckTargetsAgree(WholeBrick(f32.value()), scenes); }
  SECTION("float voxels whose differences overflow: NaN gradients read the specular table's first entry") {
    // (A NaN converted to an index was undefined behaviour; renderd_fuzz found it.)
    float* v = reinterpret_cast<float*>(f32->data.data());
    for (int64_t i = 0; i < n; i += 3) v[i] = (i / 3) % 2 ? 3e38f : -3e38f;
    CheckTargetsAgree(WholeBrick(f32.value()), scenes);
  }
  SECTION("a sub-brick (a render server's cell): lanes clamp at the brick's faces") {
    Brick b = WholeBrick(u16.value());
    const Dims lo{9, 5, 7}, hi{41, 40, 33};
    std::vector<uint8_t> sub;
    const size_t bpv = 2;
    for (int64_t z = lo[2]; z < hi[2]; ++z)
      for (int64_t y = lo[1]; y < hi[1]; ++y) {
        const uint8_t* row = u16->data.data() + ((z * u16->dims[1] + y) * u16->dims[0] + lo[0]) * bpv;
        sub.insert(sub.end(), row, row + (hi[0] - lo[0]) * bpv);
      }
    b.offset = lo;
    b.dims = Dims{hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
    b.data = sub.data();
    CheckTargetsAgree(b, scenes);
  }
}

TEST_CASE("Every SIMD target renders the real-scan translucent scene the same", "[render][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found (a fresh clone): the CThead scene is not checked");
    return;
  }
  auto v = ReadVolume(data + "/CThead.nhdr");
  REQUIRE(v.ok());
  Scene sc;
  sc.name = "CThead, skin over bone";
  sc.settings = test::SkinOverBoneScene(192, 9);
  CheckTargetsAgree(WholeBrick(v.value()), {sc});
}

RenderedImage RenderWith(const Brick& brick, const Scene& sc, std::shared_ptr<const GradientVolume> g) {
  auto r = Renderer::Create(brick, sc.settings, nullptr, nullptr, std::move(g));
  REQUIRE(r.ok());
  const Rect whole{0, 0, sc.settings.width, sc.settings.height};
  return r.value()->Render(sc.rect.w ? sc.rect : whole, 2);
}

Brick SubBrick(const Volume& v, const Dims& lo, const Dims& hi, std::vector<uint8_t>* storage) {
  Brick b = WholeBrick(v);
  const size_t bpv = ScalarSize(v.type);
  storage->clear();
  for (int64_t z = lo[2]; z < hi[2]; ++z)
    for (int64_t y = lo[1]; y < hi[1]; ++y) {
      const uint8_t* row = v.data.data() + ((z * v.dims[1] + y) * v.dims[0] + lo[0]) * bpv;
      storage->insert(storage->end(), row, row + (hi[0] - lo[0]) * bpv);
    }
  b.offset = lo;
  b.dims = Dims{hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]};
  b.data = storage->data();
  return b;
}

TEST_CASE("A volume without records (GradientVolume::Direct) renders the bytes its records give, on every SIMD "
          "target, for every voxel type, whole and as a render server's sub-brick", "[render]") {
  auto u16 = MakePhantom(PhantomKind::kSheppLogan, {37, 44, 40}, ScalarType::kU16);
  REQUIRE(u16.ok());
  const int64_t n = u16->dims[0] * u16->dims[1] * u16->dims[2];
  const uint16_t* src = reinterpret_cast<const uint16_t*>(u16->data.data());
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> noise(-0.37f, 0.37f);
  std::vector<Volume> volumes;
  volumes.push_back(u16.value());
  for (ScalarType t : {ScalarType::kU8, ScalarType::kI16, ScalarType::kF32, ScalarType::kU16}) {
    auto v = MakeVolume(t, u16->dims, u16->spacing, "phantom");
    REQUIRE(v.ok());
    const bool wide = t == ScalarType::kU16;  // values up to 60 000: float records
    for (int64_t i = 0; i < n; ++i) {
      switch (t) {
        case ScalarType::kU8: reinterpret_cast<uint8_t*>(v->data.data())[i] = static_cast<uint8_t>(src[i] / 8); break;
        case ScalarType::kI16: reinterpret_cast<int16_t*>(v->data.data())[i] = static_cast<int16_t>(src[i] - 1024); break;
        case ScalarType::kF32: reinterpret_cast<float*>(v->data.data())[i] = src[i] + noise(rng); break;
        case ScalarType::kU16: reinterpret_cast<uint16_t*>(v->data.data())[i] = static_cast<uint16_t>(wide ? src[i] * 20 : src[i]); break;
      }
    }
    volumes.push_back(std::move(v.value()));
  }
  REQUIRE_FALSE(GradientVolume::Build(WholeBrick(volumes.back()), 1)->compact());
  const std::vector<std::string> targets = SimdTargets();
  for (const Volume& v : volumes) {
    double lo = 0, hi = 0;
    ComputeRange(v, &lo, &hi);
    TfContext ctx;
    ctx.data_min = lo, ctx.data_max = hi;
    auto tf = ParseTransferFunction("units percent\nopacity 0 0\nopacity 20 0\nopacity 35 0.08\nopacity 100 0.9\n"
                                    "color 0 1 0.5 0.3\ncolor 100 1 1 0.9\n",
                                    "test", ctx);
    REQUIRE(tf.ok());
    std::vector<uint8_t> storage;
    const Brick whole = WholeBrick(v), sub = SubBrick(v, {9, 5, 7}, {33, 40, 33}, &storage);
    for (const std::string& t : targets) {
      ForcedTarget forced(t);
      for (const Brick* b : {&whole, &sub}) {
        for (const Scene& sc : Scenes(tf.value(), tf.value())) {
          INFO("target " << t << ", " << ScalarTypeName(v.type) << (b == &sub ? " sub-brick" : "") << ", scene "
                         << sc.name);
          const RenderedImage a = RenderWith(*b, sc, GradientVolume::Build(*b, 1));
          const RenderedImage d = RenderWith(*b, sc, GradientVolume::Direct(*b));
          CHECK(d.rgba == a.rgba);
          CHECK(d.depth == a.depth);
          size_t lit = 0;
          for (size_t p = 0; p + 3 < a.rgba.size(); p += 4) lit += a.rgba[p + 3] > 0;
          CHECK(lit > a.rgba.size() / 4 / 20);
        }
      }
    }
  }
}

TEST_CASE("ForceSimdTarget refuses a target this CPU does not have", "[render]") {
  const std::string before = SimdTarget();
  CHECK_FALSE(ForceSimdTarget("avx9000"));
  CHECK(SimdTarget() == before);
  CHECK(ForceSimdTarget(""));
}

}  // namespace
}  // namespace shastra
