// The presets show what they are named, measured on both real scans: ct-skin an opaque skin in
// front of the bone, ct-bone bone, ct-soft the soft tissue; --remove-table drops the head holder;
// a head CT's slice gets the brain window.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "tests/test_util.h"
#include "volume/extract.h"
#include "volume/render.h"
#include "volume/volume.h"

namespace shastra {
namespace {

struct Scan {
  const char* file;
  const char* orient;  // what its README works out (its header does not say)
};
const Scan kScans[] = {{"CThead.nhdr", "LPI"}, {"InVesalius_Cranium.nhdr", "LAS"}};

struct Seen {
  double covered = 0;                 // fraction of pixels with alpha above one half
  std::vector<float> depth;           // per pixel (kNoDepth where nothing)
  std::vector<double> hit_hu;         // the value (HU) where each covered ray stopped
  std::vector<double> under_hu;       // and 2 mm further on: what lies under that surface
  double red = 0, blue = 0;           // mean colour of the covered pixels
};

// A 128x128 render of `v` with preset `tf` from `side`: over black, or with the pixels' own
// opacity (`own_alpha`).
RenderSettings LookSettings(const Volume& v, const std::string& tf, AnatomicalView side, bool own_alpha = false) {
  RenderSettings s;
  s.width = s.height = 128;
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  s.tf = ResolveTransferFunction(tf, ctx).value();
  if (own_alpha) s.background = {0, 0, 0, 0};
  AnatomicalFrame(side, v.axes, &s.camera);
  return s;
}

RenderedImage LookFrom(const Volume& v, const RenderSettings& s) {
  auto img = RenderImage(v, s, 2);
  REQUIRE(img.ok());
  return std::move(img.value());
}

// A real scan read as it lies and with --remove-table.
struct WithAndWithout {
  Volume with, without;
};
WithAndWithout ReadTableless(const std::string& path, const std::string& orient) {
  ReadOptions o;
  o.orient = orient;
  auto with = ReadVolume(path, o);
  o.remove_table = true;
  auto without = ReadVolume(path, o);
  REQUIRE((with.ok() && without.ok()));
  REQUIRE(!without->notes.empty());
  CHECK_THAT(without->notes.back(), Catch::Contains("kept the largest body"));
  return {std::move(with.value()), std::move(without.value())};
}

// Voxels within 40 mm (of 1 mm voxels) across and 20 slices of the middle that differ.
int64_t CentreChanged(const Volume& a, const Volume& b) {
  const Dims& d = a.dims;
  int64_t changed = 0;
  for (int64_t z = d[2] / 2 - 20; z < d[2] / 2 + 20; ++z)
    for (int64_t y = d[1] / 2 - 40; y < d[1] / 2 + 40; ++y)
      for (int64_t x = d[0] / 2 - 40; x < d[0] / 2 + 40; ++x) changed += a.value(x, y, z) != b.value(x, y, z);
  return changed;
}

Seen Look(const Volume& v, const std::string& tf) {
  const RenderSettings s = LookSettings(v, tf, AnatomicalView::kAnterior);
  const RenderedImage rendered = LookFrom(v, s);
  const RenderedImage* img = &rendered;
  TfContext ctx;
  ComputeRange(v, &ctx.data_min, &ctx.data_max);
  const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
  const double offset = HuOffset(ctx);
  Seen out;
  out.depth = img->depth;
  size_t covered = 0;
  for (int y = 0; y < s.height; ++y)
    for (int x = 0; x < s.width; ++x) {
      const size_t i = static_cast<size_t>(y) * s.width + x;
      if (img->rgba[i * 4 + 3] < 128 || img->depth[i] == kNoDepth) continue;
      ++covered;
      out.red += img->rgba[i * 4] / 255.0, out.blue += img->rgba[i * 4 + 2] / 255.0;
      for (const double further : {0.0, 2.0}) {
        const Vec3 w = geo.WorldPoint(x, y, img->depth[i] + further);
        int64_t p[3];
        for (int a = 0; a < 3; ++a) {
          p[a] = std::clamp<int64_t>(std::lround(w[a] / v.spacing[a] + 0.5 * (v.dims[a] - 1)), 0, v.dims[a] - 1);
        }
        (further == 0 ? out.hit_hu : out.under_hu).push_back(v.value(p[0], p[1], p[2]) - offset);
      }
    }
  out.covered = static_cast<double>(covered) / (s.width * s.height);
  if (covered) out.red /= covered, out.blue /= covered;
  return out;
}

double Median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

TEST_CASE("On both real scans ct-skin shows an opaque skin over the bone, ct-bone bone, ct-soft soft tissue",
          "[render][data][presets]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: the presets are measured on the real scans");
    return;
  }
  for (const Scan& scan : kScans) {
    INFO(scan.file);
    ReadOptions o;
    o.orient = scan.orient;
    o.remove_table = true;
    auto v = ReadVolume(data + "/" + scan.file, o);
    REQUIRE(v.ok());
    const Seen skin = Look(v.value(), "ct-skin"), bone = Look(v.value(), "ct-bone"), soft = Look(v.value(), "ct-soft");
    // Skin: the rays stop at the air/skin boundary, in skin colours, in front of the bone.
    CHECK(skin.covered > 0.1);
    const double skin_hu = Median(skin.hit_hu), under_skin = Median(skin.under_hu);
    CHECK(skin_hu > -700);
    CHECK(skin_hu < 150);
    CHECK(under_skin > -300);  // soft tissue under the skin, not bone
    CHECK(under_skin < 250);
    CHECK(skin.red > skin.blue + 0.1);
    std::vector<double> in_front;
    for (size_t i = 0; i < skin.depth.size(); ++i) {
      if (skin.depth[i] != kNoDepth && bone.depth[i] != kNoDepth) in_front.push_back(bone.depth[i] - skin.depth[i]);
    }
    REQUIRE(!in_front.empty());
    CHECK(Median(in_front) > 2);  // millimetres of soft tissue over the bone
    // Bone: where its rays stop is bone.
    CHECK(Median(bone.under_hu) > 300);
    CHECK(bone.covered < skin.covered);
    // Soft tissue: its outline is the body's, not the skull's.
    CHECK(soft.covered > 0.8 * skin.covered);
    CHECK(soft.covered > bone.covered);
  }
}

TEST_CASE("--remove-table drops InVesalius' head holder and keeps the head; the slice of a head CT gets the brain window",
          "[render][data][presets]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: the head holder is in the real scan");
    return;
  }
  const WithAndWithout scan = ReadTableless(data + "/InVesalius_Cranium.nhdr", "LAS");
  const Seen a = Look(scan.with, "ct-skin"), b = Look(scan.without, "ct-skin");
  CHECK(b.covered < 0.9 * a.covered);  // the holder's shell beside the head is gone
  CHECK(b.covered > 0.1);              // the head is not
  // Nothing of the head's centre changed: the voxels within 40 mm of the middle are the same.
  CHECK(CentreChanged(scan.with, scan.without) == 0);
  auto slice = test::RunShastra({"slice", data + "/InVesalius_Cranium.nhdr", "--orient", "LAS", "--section", "axial",
                                 "--index", "60", "-o", test::TempDir().file("x.png")});
  CHECK_THAT(slice.out, Catch::Contains("window 80 level 40 (brain window, a head CT"));
  // CThead stores HU + 1024 (no negative values): the same brain window, moved by the offset.
  auto ct = test::RunShastra({"slice", data + "/CThead.nhdr", "--orient", "LPI", "--section", "axial", "-o",
                              test::TempDir().file("y.png")});
  CHECK_THAT(ct.out, Catch::Contains("window 80 level 1064 (brain window, a head CT"));
}

TEST_CASE("--remove-table drops CThead's thin head rest and the faint cushion behind the head, and keeps the head",
          "[render][data][presets]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: the head rest is in the real scan");
    return;
  }
  const WithAndWithout scan = ReadTableless(data + "/CThead.nhdr", "LPI");
  // Seen from behind with ct-skin: the pixels anything shows in (a tenth opaque or more). The rest
  // and its cushion spread as a translucent sheet beside and under the head.
  auto shown = [](const Volume& v, AnatomicalView side) {
    const RenderedImage img = LookFrom(v, LookSettings(v, "ct-skin", side, true));
    size_t n = 0;
    for (size_t i = 0; i < img.rgba.size(); i += 4) n += img.rgba[i + 3] > 25;
    return n;
  };
  const size_t behind_with = shown(scan.with, AnatomicalView::kPosterior);
  const size_t behind_without = shown(scan.without, AnatomicalView::kPosterior);
  const size_t side_with = shown(scan.with, AnatomicalView::kLeft), side_without = shown(scan.without, AnatomicalView::kLeft);
  INFO("posterior " << behind_with << " -> " << behind_without << ", left " << side_with << " -> " << side_without);
  CHECK(behind_without < 0.85 * static_cast<double>(behind_with));
  CHECK(side_without < 0.97 * static_cast<double>(side_with));
  CHECK(behind_without > 0.1 * 128 * 128);  // the head is there
  // The face and the ears: every pixel where the anterior view's skin is opaque in front of the
  // head's centre is so still, at the same depth (the rest and the cushion lie behind the head).
  auto front = [](const Volume& v) {
    const RenderSettings s = LookSettings(v, "ct-skin", AnatomicalView::kAnterior, true);
    const RenderedImage img = LookFrom(v, s);
    const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
    const double centre = std::sqrt(Dot(geo.eye(), geo.eye()));  // the volume's centre is the origin
    std::vector<float> depth(img.depth.size(), kNoDepth);
    for (size_t i = 0; i < depth.size(); ++i) {
      if (img.rgba[i * 4 + 3] >= 128 && img.depth[i] != kNoDepth && img.depth[i] < centre) depth[i] = img.depth[i];
    }
    return depth;
  };
  const std::vector<float> face_with = front(scan.with), face_without = front(scan.without);
  size_t face = 0, kept = 0;
  for (size_t i = 0; i < face_with.size(); ++i) {
    if (face_with[i] == kNoDepth) continue;
    ++face;
    kept += face_without[i] != kNoDepth && std::abs(face_without[i] - face_with[i]) < 0.5f;
  }
  INFO("face pixels " << face << ", kept " << kept);
  CHECK(face > 1500);
  CHECK(kept >= face - face / 100);
  // Nothing of the head's centre changed.
  CHECK(CentreChanged(scan.with, scan.without) == 0);
}

}  // namespace
}  // namespace shastra
