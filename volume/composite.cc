// volume/composite.cc — after the cast (volume/render.h): the paper's z-buffer shading,
// compositing over the background, and the 16-bit depth image. Moved out of renderer.cc as it
// was; compiled with the same flags (Makefile).
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "volume/render.h"

namespace shastra {

// ---- Z-buffer shading and compositing --------------------------------------------------------------

std::vector<uint8_t> ShadeZBuffer(const CellImage& cast, const Rect& region, const ViewGeometry& geo,
                                  const Lighting& light) {
  std::vector<uint8_t> out(static_cast<size_t>(region.w) * region.h * 4);
  const Rect& c = cast.rect;
  auto depth_at = [&](int x, int y) -> float {
    if (x < c.x || y < c.y || x >= c.x + c.w || y >= c.y + c.h) return kNoDepth;
    return cast.depth[static_cast<size_t>(y - c.y) * c.w + (x - c.x)];
  };
  for (int y = region.y; y < region.y + region.h; ++y) {
    for (int x = region.x; x < region.x + region.w; ++x) {
      const size_t ci = static_cast<size_t>(y - c.y) * c.w + (x - c.x);
      const size_t oi = static_cast<size_t>(y - region.y) * region.w + (x - region.x);
      const uint8_t* src = &cast.rgba[ci * 4];
      uint8_t* dst = &out[oi * 4];
      const float d = cast.depth[ci];
      if (d == kNoDepth) {
        std::copy(src, src + 4, dst);
        continue;
      }
      const Vec3 p = geo.WorldPoint(x, y, d);
      // On each axis take the neighbour whose depth is closest (one-sided difference), so that a
      // silhouette does not bend the normal of the surface in front of it.
      auto tangent = [&](int dx, int dy, Vec3* t) -> bool {
        const float da = depth_at(x - dx, y - dy), db = depth_at(x + dx, y + dy);
        const bool ha = da != kNoDepth, hb = db != kNoDepth;
        if (!ha && !hb) return false;
        const bool use_b = hb && (!ha || std::fabs(db - d) <= std::fabs(da - d));
        if (use_b) {
          const Vec3 q = geo.WorldPoint(x + dx, y + dy, db);
          *t = {q[0] - p[0], q[1] - p[1], q[2] - p[2]};
        } else {
          const Vec3 q = geo.WorldPoint(x - dx, y - dy, da);
          *t = {p[0] - q[0], p[1] - q[1], p[2] - q[2]};
        }
        return true;
      };
      Vec3 tx, ty;
      const Vec3 view = geo.ViewDirection(x, y);
      float diffuse = 1.0f;
      if (tangent(1, 0, &tx) && tangent(0, 1, &ty)) {
        const Vec3 n = {tx[1] * ty[2] - tx[2] * ty[1], tx[2] * ty[0] - tx[0] * ty[2], tx[0] * ty[1] - tx[1] * ty[0]};
        const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
        if (len > 0) diffuse = static_cast<float>(std::fabs(n[0] * view[0] + n[1] * view[1] + n[2] * view[2]) / len);
      }
      const float spec = std::pow(diffuse, light.shininess);
      const float f = light.ambient + light.diffuse * diffuse;
      const float alpha = src[3] / 255.0f;
      for (int k = 0; k < 3; ++k) {
        const float v = src[k] / 255.0f * f + light.specular * spec * alpha;
        dst[k] = static_cast<uint8_t>(std::clamp(v, 0.0f, alpha) * 255.0f + 0.5f);
      }
      dst[3] = src[3];
    }
  }
  return out;
}

std::vector<uint8_t> Composite(const std::vector<uint8_t>& pre, const std::array<float, 4>& bg) {
  std::vector<uint8_t> out(pre.size());
  CompositeInto(pre.data(), pre.size() / 4, bg, out.data());
  return out;
}

void CompositeInto(const uint8_t* pre, size_t pixels, const std::array<float, 4>& bg, uint8_t* out) {
  if (bg[3] >= 1.0f) {
    // An opaque background (the usual one): the same arithmetic, in a loop the compiler can
    // vectorize.
    const float b0 = bg[0], b1 = bg[1], b2 = bg[2];
    for (size_t i = 0; i < 4 * pixels; i += 4) {
      const float a = 1.0f - pre[i + 3] / 255.0f;
      out[i + 0] = static_cast<uint8_t>(std::clamp(pre[i + 0] / 255.0f + a * b0, 0.0f, 1.0f) * 255.0f + 0.5f);
      out[i + 1] = static_cast<uint8_t>(std::clamp(pre[i + 1] / 255.0f + a * b1, 0.0f, 1.0f) * 255.0f + 0.5f);
      out[i + 2] = static_cast<uint8_t>(std::clamp(pre[i + 2] / 255.0f + a * b2, 0.0f, 1.0f) * 255.0f + 0.5f);
      out[i + 3] = 255;
    }
    return;
  }
  for (size_t i = 0; i < 4 * pixels; i += 4) {
    const float a = pre[i + 3] / 255.0f;
    const float ba = bg[3] * (1.0f - a);
    const float oa = a + ba;
    for (int k = 0; k < 3; ++k) {
      const float v = oa > 0 ? (pre[i + k] / 255.0f + ba * bg[k]) / oa : 0.0f;
      out[i + k] = static_cast<uint8_t>(std::clamp(v, 0.0f, 1.0f) * 255.0f + 0.5f);
    }
    out[i + 3] = static_cast<uint8_t>(std::clamp(oa, 0.0f, 1.0f) * 255.0f + 0.5f);
  }
}

std::vector<uint16_t> DepthTo16(const std::vector<float>& depth, const ViewGeometry& geo) {
  std::vector<uint16_t> out(depth.size());
  const double lo = geo.near_distance(), range = std::max(1e-9, geo.far_distance() - lo);
  for (size_t i = 0; i < depth.size(); ++i) {
    if (depth[i] == kNoDepth) {
      out[i] = 65535;
    } else {
      out[i] = static_cast<uint16_t>(std::clamp((depth[i] - lo) / range, 0.0, 1.0) * 65534.0 + 0.5);
    }
  }
  return out;
}

}  // namespace shastra
