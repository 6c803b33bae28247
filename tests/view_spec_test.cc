// The view attributes' table (volume/view_spec.h): defaults, value syntax per row, and the flag
// and attribute paths agreeing on RenderSettings.
#include <catch2/catch.hpp>

#include <map>
#include <string>

#include "poly/engine.h"
#include "session/shared_state.h"
#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/view_spec.h"

namespace shastra {
namespace {

// A Status that must be Ok, its message shown when it is not.
#define REQUIRE_OK(expr)         \
  do {                           \
    const Status st_ = (expr);   \
    INFO(st_.message());         \
    REQUIRE(st_.ok());           \
  } while (0)
#define CHECK_OK(expr)           \
  do {                           \
    const Status st_ = (expr);   \
    INFO(st_.message());         \
    CHECK(st_.ok());             \
  } while (0)

const ViewAttribute& Row(const char* name) {
  const ViewAttribute* a = FindViewAttribute(name);
  REQUIRE(a != nullptr);
  return *a;
}

// Every field a view attribute or flag can set.
void CheckSame(const RenderSettings& a, const RenderSettings& b) {
  CHECK(a.camera.azimuth == b.camera.azimuth);
  CHECK(a.camera.elevation == b.camera.elevation);
  CHECK(a.camera.roll == b.camera.roll);
  CHECK(a.camera.zoom == b.camera.zoom);
  CHECK(a.camera.fov == b.camera.fov);
  CHECK(a.camera.explicit_eye == b.camera.explicit_eye);
  CHECK(a.camera.eye == b.camera.eye);
  CHECK(a.camera.at == b.camera.at);
  CHECK(a.camera.up == b.camera.up);
  CHECK(a.step == b.step);
  CHECK(a.termination == b.termination);
  CHECK(a.sampler == b.sampler);
  CHECK(a.shading == b.shading);
  REQUIRE(a.cutaways.size() == b.cutaways.size());
  for (size_t i = 0; i < a.cutaways.size(); ++i) {
    CHECK(a.cutaways[i].kind == b.cutaways[i].kind);
    CHECK(a.cutaways[i].v == b.cutaways[i].v);
  }
  CHECK(a.tf.name == b.tf.name);
  REQUIRE(a.tf.opacity.size() == b.tf.opacity.size());
  for (size_t i = 0; i < a.tf.opacity.size(); ++i) {
    CHECK(a.tf.opacity[i].value == b.tf.opacity[i].value);
    CHECK(a.tf.opacity[i].alpha == b.tf.opacity[i].alpha);
  }
  REQUIRE(a.tf.color.size() == b.tf.color.size());
  for (size_t i = 0; i < a.tf.color.size(); ++i) {
    CHECK(a.tf.color[i].value == b.tf.color[i].value);
    CHECK(a.tf.color[i].r == b.tf.color[i].r);
  }
}

ViewContext Context() {
  ViewContext ctx;
  ctx.dims = {40, 36, 30};
  ctx.spacing = {1, 1, 2};
  ctx.tf.data_min = 0, ctx.tf.data_max = 2500;
  return ctx;
}

TEST_CASE("ViewSpec defaults are what RenderSettings{} holds", "[view]") {
  // Start far from every default, then apply each row's fallback: RenderSettings{} again.
  RenderSettings s;
  s.camera.azimuth = 11, s.camera.elevation = 12, s.camera.roll = 13, s.camera.zoom = 14, s.camera.fov = 15;
  s.step = 2, s.termination = 0.5, s.sampler = Sampler::kNearest, s.shading = Shading::kNone;
  const ViewContext ctx = Context();
  for (const ViewAttribute& a : ViewAttributes()) {
    INFO("row " << (a.name ? a.name : a.flag));
    REQUIRE_OK(ApplyViewValue(a, a.fallback, ctx, &s));
    if (a.name && a.fallback[0] != '\0') CHECK_OK(CheckViewValue(a, a.fallback));
  }
  RenderSettings want;
  auto tf = ResolveTransferFunction("ct-bone", ctx.tf);
  REQUIRE(tf.ok());
  want.tf = tf.value();
  CheckSame(s, want);
  CHECK(std::string(ViewDefault("tf")) == "ct-bone");
  CHECK(std::string(ViewDefault("mode")) == "volume");
  CHECK(std::string(ViewDefault("axis")) == "z");
  CHECK(std::string(ViewDefault("no-such-attribute")).empty());
}

TEST_CASE("ViewSpec checks good and bad values of every attribute", "[view]") {
  // {good, bad, the bad value's error}; every named row must be here.
  const std::map<std::string, std::array<std::string, 3>> cases = {
      {"azimuth", {"-45.5", "east", "azimuth: 'east' is not a number"}},
      {"elevation", {"30", "1e999", "elevation: '1e999' is not a number"}},
      {"roll", {"5", "", "roll: '' is not a number"}},
      {"zoom", {"1000", "1001", "zoom: must be in (0, 1000]"}},
      {"fov", {"169", "0", "fov: must be in (0, 170) degrees"}},
      {"from", {"superior", "front", "from: 'front' is not anterior, posterior, left, right, superior or inferior"}},
      {"step", {"0.01", "16.5", "step: must be 0.01..16 voxels"}},
      {"sampler", {"nearest", "cubic", "sampler: 'cubic' is not nearest or trilinear"}},
      {"shading", {"zbuffer", "phong", "shading: 'phong' is not none, zbuffer or gradient"}},
      {"cutaways", {"box:0,0,0,50%,50%,50%;plane:1,0,0,3", "plane:1,0,0,3;;plane:0,1,0,2",
                    "cutaways: 'plane:1,0,0,3;;plane:0,1,0,2' has an empty entry"}},
      {"tf", {"mri-head", "my.tf", "tf: 'my.tf' is not ct-bone, ct-skin, ct-skin-bone, ct-soft, mri-head or grey"}},
      {"opacity", {"100:0;900:0.5:#ff8000", "100:2", "opacity: '100:2' is not VALUE:ALPHA or VALUE:ALPHA:#RRGGBB"}},
      {"pan", {"10,-5", "10,", "pan: '10,' is not X,Y (millimetres right and up, e.g. 10,-5)"}},
      {"mode", {"slice", "surface", "mode: 'surface' is not volume, iso or slice"}},
      {"iso", {"1000", "high", "iso: 'high' is not a number"}},
      {"axis", {"x", "longitudinal", "axis: 'longitud...' is not x, y or z"}},
      {"index", {"12", "twelve", "index: 'twelve' is not a number"}},
      {"window", {"400", "w", "window: 'w' is not a number"}},
      {"level", {"40", "l", "level: 'l' is not a number"}},
      {"volume", {"head", "", ""}},  // any text here; the session checks it is a name
  };
  for (const ViewAttribute& a : ViewAttributes()) {
    if (!a.name) continue;
    INFO("attribute " << a.name);
    REQUIRE(cases.count(a.name) == 1);
    const auto& [good, bad, error] = cases.at(a.name);
    CHECK_OK(CheckViewValue(a, good));
    if (error.empty()) continue;
    const Status st = CheckViewValue(a, bad);
    CHECK(st.code() == Code::kInvalidArgument);
    CHECK_THAT(st.message(), Catch::StartsWith(error));
  }
  CHECK_THAT(CheckViewValue(Row("cutaways"), "box:1,2").message(), Catch::Equals("cutaway: --cutaway 'box:1,2': needs exactly 6 numbers"));
  // Only attributes are found by name: --termination is a flag alone.
  CHECK(FindViewAttribute("termination") == nullptr);
  CHECK(FindViewAttribute("cutaway") == nullptr);
  CHECK(std::string(Row("cutaways").flag) == "cutaway");
  CHECK(Row("mode").flag == nullptr);
}

TEST_CASE("ViewSpec flag errors name the flag as shastra render always has", "[view]") {
  const ViewContext ctx = Context();
  RenderSettings s;
  CHECK(ApplyViewFlag(Row("zoom"), "x", ctx, &s).message() == "--zoom: 'x' is not a number");
  CHECK(ApplyViewFlag(Row("sampler"), "cubic", ctx, &s).message() == "--sampler 'cubic' is not nearest or trilinear");
  CHECK(ApplyViewFlag(Row("shading"), "phong", ctx, &s).message() == "--shading 'phong' is not none, zbuffer or gradient");
  CHECK(ApplyViewFlag(Row("cutaways"), "sphere:1", ctx, &s).message() ==
        "--cutaway 'sphere:1': expected plane:nx,ny,nz,d, box:x0,y0,z0,x1,y1,z1 or "
        "side:anterior|posterior|left|right|superior|inferior[:P%]");
  const Status tf = ApplyViewFlag(Row("tf"), "nope", ctx, &s);
  CHECK(tf.code() == Code::kInvalidArgument);
  CHECK_THAT(tf.message(), Catch::StartsWith("--tf: transfer function 'nope' is neither a preset"));
  // Ranges are ValidateSettings' for a flag (its own words), the schema's for an attribute.
  CHECK_OK(ApplyViewFlag(Row("zoom"), "2000", ctx, &s));
  CHECK(s.camera.zoom == 2000);
  // One cutaway per flag: a ';' is not a list there.
  CHECK_FALSE(ApplyViewFlag(Row("cutaways"), "plane:1,0,0,3;plane:0,1,0,2", ctx, &s).ok());
  // --pan turns with each frame (shastra render's FrameCamera); its syntax is ParsePan's.
  CHECK_FALSE(ApplyViewFlag(Row("pan"), "1,2", ctx, &s).ok());
  CHECK(ParsePan("--pan", "1").status().message() == "--pan: '1' needs 2 comma-separated numbers");
  auto pan = ParsePan("--pan", "3,-4.5");
  REQUIRE(pan.ok());
  CHECK(pan.value() == std::array<double, 2>{3, -4.5});
}

TEST_CASE("ViewSpec flag and attribute paths give the same RenderSettings", "[view]") {
  const std::map<std::string, std::string> values = {
      {"azimuth", "33"},       {"elevation", "-20"}, {"roll", "7"},        {"zoom", "2.5"},
      {"fov", "45"},           {"step", "0.25"},     {"sampler", "nearest"}, {"shading", "zbuffer"},
      {"cutaways", "box:50%,-1,50%,100%,50%,100%"},  {"tf", "ct-skin"},
  };
  const ViewContext ctx = Context();
  RenderSettings by_flag, by_attr;
  for (const ViewAttribute& a : ViewAttributes()) {
    if (!a.name || !values.count(a.name)) continue;
    INFO("attribute " << a.name);
    const std::string& v = values.at(a.name);
    REQUIRE_OK(ApplyViewFlag(a, v, ctx, &by_flag));
    REQUIRE_OK(CheckViewValue(a, v));
    REQUIRE_OK(ApplyViewValue(a, v, ctx, &by_attr));
  }
  CHECK(by_attr.camera.azimuth == 33);
  CHECK(by_attr.sampler == Sampler::kNearest);
  REQUIRE(by_attr.cutaways.size() == 1);
  CHECK(by_attr.cutaways[0].v[0] == 19.5);  // 50% of 40 voxels: from -0.5 to 39.5
  CHECK(by_attr.tf.name == "ct-skin");
  CheckSame(by_flag, by_attr);
}

TEST_CASE("ViewSpec applies a view's unchecked bad number or word as the default", "[view]") {
  // A state loaded without checks renders with the defaults, as POLY's engine always has.
  const ViewContext ctx = Context();
  RenderSettings s;
  CHECK_OK(ApplyViewValue(Row("zoom"), "x", ctx, &s));
  CHECK_OK(ApplyViewValue(Row("sampler"), "cubic", ctx, &s));
  CHECK_OK(ApplyViewValue(Row("pan"), "1", ctx, &s));
  CHECK(s.camera.zoom == 1);
  CHECK(s.sampler == Sampler::kTrilinear);
  CHECK_FALSE(s.camera.explicit_eye);
  // A pan moves the camera to an explicit eye; a cutaway that does not parse is an error.
  CHECK_OK(ApplyViewValue(Row("pan"), "10,0", ctx, &s));
  CHECK(s.camera.explicit_eye);
  CHECK_FALSE(ApplyViewValue(Row("cutaways"), "sphere:1", ctx, &s).ok());
}

TEST_CASE("ViewSpec: POLY's engine renders a view with the table's settings", "[view]") {
  test::TempDir dir;
  const std::string path = test::WritePhantom(dir.file("head.nrrd"), 40, 36, 30);
  poly::Engine engine;
  auto apply = [&](const std::string& object, const std::string& attr, const std::string& value) {
    poly::Action a;
    a.object = object, a.attr = attr, a.value = value;
    REQUIRE_OK(engine.Apply(a));
  };
  engine.Trust(path);  // this user's own file (a path someone else set needs a data root)
  apply("volume/head", "path", path);
  auto plain = engine.ViewSettings("head", 64, 48);
  REQUIRE(plain.ok());
  auto vol = engine.VolumeOf("head");
  REQUIRE(vol.ok());
  ViewContext ctx;
  ctx.dims = vol.value()->dims, ctx.spacing = vol.value()->spacing;
  REQUIRE_OK(engine.RangeOf("head", &ctx.tf.data_min, &ctx.tf.data_max));
  // No attributes: the flags' defaults (no flags given).
  RenderSettings flags;
  for (const ViewAttribute& a : ViewAttributes()) {
    if (a.flag && a.apply && a.syntax != ViewSyntax::kPan && a.fallback[0] != '\0') {
      REQUIRE_OK(ApplyViewFlag(a, a.fallback, ctx, &flags));
    }
  }
  CheckSame(plain.value(), flags);
  CHECK(plain->width == 64);
  // Attributes set: the same as those flags.
  apply("view/head", "zoom", "1.5");
  apply("view/head", "shading", "none");
  apply("view/head", "tf", "grey");
  REQUIRE_OK(ApplyViewFlag(Row("zoom"), "1.5", ctx, &flags));
  REQUIRE_OK(ApplyViewFlag(Row("shading"), "none", ctx, &flags));
  REQUIRE_OK(ApplyViewFlag(Row("tf"), "grey", ctx, &flags));
  auto set = engine.ViewSettings("head", 64, 48);
  REQUIRE(set.ok());
  CHECK(set->shading == Shading::kNone);
  CheckSame(set.value(), flags);
  // The schema refuses what the table refuses, naming the attribute.
  poly::Action bad;
  bad.object = "view/head", bad.attr = "zoom", bad.value = "0";
  CHECK(engine.Apply(bad).message() == "zoom: must be in (0, 1000]");
}

}  // namespace
}  // namespace shastra
