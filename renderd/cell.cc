#include "renderd/cell.h"

#include <algorithm>
#include <cstring>

namespace shastra {

void SettingsToWire(const RenderSettings& s, xdr::CellRequest* m) {
  m->width = static_cast<uint32_t>(s.width);
  m->height = static_cast<uint32_t>(s.height);
  m->projection = static_cast<uint32_t>(s.camera.projection);
  m->explicit_eye = s.camera.explicit_eye ? 1 : 0;
  m->azimuth = s.camera.azimuth, m->elevation = s.camera.elevation, m->roll = s.camera.roll;
  m->zoom = s.camera.zoom, m->fov = s.camera.fov;
  for (int i = 0; i < 3; ++i) m->eye[i] = s.camera.eye[i], m->at[i] = s.camera.at[i], m->up[i] = s.camera.up[i];
  m->sampler = static_cast<uint32_t>(s.sampler);
  m->shading = static_cast<uint32_t>(s.shading);
  m->jitter = s.jitter ? 1 : 0;
  m->skipping = s.empty_space_skipping ? 1 : 0;
  m->step = s.step, m->termination = s.termination;
  m->light[0] = s.light.ambient, m->light[1] = s.light.diffuse, m->light[2] = s.light.specular;
  m->light[3] = s.light.shininess;
  m->cutaways.clear();
  for (const auto& c : s.cutaways) {
    xdr::WireCutaway w;
    w.kind = static_cast<uint32_t>(c.kind);
    std::copy(c.v.begin(), c.v.end(), w.v);
    m->cutaways.push_back(w);
  }
  m->opacity.clear();
  for (const auto& o : s.tf.opacity) m->opacity.push_back({o.value, o.alpha});
  m->color.clear();
  for (const auto& c : s.tf.color) m->color.push_back({c.value, c.r, c.g, c.b});
}

Result<RenderSettings> SettingsFromWire(const xdr::CellRequest& m) {
  RenderSettings s;
  s.width = static_cast<int>(m.width);
  s.height = static_cast<int>(m.height);
  s.camera.projection = static_cast<Projection>(m.projection);
  s.camera.explicit_eye = m.explicit_eye != 0;
  s.camera.azimuth = m.azimuth, s.camera.elevation = m.elevation, s.camera.roll = m.roll;
  s.camera.zoom = m.zoom, s.camera.fov = m.fov;
  for (int i = 0; i < 3; ++i) s.camera.eye[i] = m.eye[i], s.camera.at[i] = m.at[i], s.camera.up[i] = m.up[i];
  s.sampler = static_cast<Sampler>(m.sampler);
  s.shading = static_cast<Shading>(m.shading);
  s.jitter = m.jitter != 0;
  s.empty_space_skipping = m.skipping != 0;
  s.step = m.step, s.termination = m.termination;
  s.light = {m.light[0], m.light[1], m.light[2], m.light[3]};
  for (const auto& w : m.cutaways) {
    Cutaway c;
    c.kind = static_cast<Cutaway::Kind>(w.kind);
    std::copy(w.v, w.v + 6, c.v.begin());
    s.cutaways.push_back(c);
  }
  for (const auto& o : m.opacity) s.tf.opacity.push_back({o.value, o.alpha});
  for (const auto& c : m.color) s.tf.color.push_back({c.value, c.r, c.g, c.b});
  auto by_value = [](const auto& a, const auto& b) { return a.value < b.value; };
  if (!std::is_sorted(s.tf.opacity.begin(), s.tf.opacity.end(), by_value) ||
      !std::is_sorted(s.tf.color.begin(), s.tf.color.end(), by_value)) {
    return InvalidArgument("cell.opacity/color: control points are not sorted by value");
  }
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(s));
  return s;
}

xdr::CellRequest MakeCellRequest(const Volume& v, const RenderSettings& settings, const Rect& cell,
                                 const CellFootprint& fp, xdr::Codec codec) {
  xdr::CellRequest m;
  SettingsToWire(settings, &m);
  m.scalar_type = static_cast<uint32_t>(v.type);
  for (int a = 0; a < 3; ++a) m.dims[a] = v.dims[a], m.spacing[a] = v.spacing[a];
  m.x = cell.x, m.y = cell.y, m.w = cell.w, m.h = cell.h;
  m.z0 = fp.z0;
  const size_t vs = ScalarSize(v.type);
  std::vector<uint8_t> raw;
  raw.reserve(fp.voxels() * vs);
  for (int64_t k = fp.z0; k < fp.z1; ++k) {
    const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
    m.slices.push_back({r.x0, r.y0, r.x1, r.y1});
    for (int64_t y = r.y0; y < r.y1; ++y) {
      const uint8_t* row = v.data.data() + ((static_cast<size_t>(k) * v.dims[1] + y) * v.dims[0] + r.x0) * vs;
      raw.insert(raw.end(), row, row + static_cast<size_t>(r.x1 - r.x0) * vs);
    }
  }
  m.raw_size = raw.size();
  m.codec = static_cast<uint32_t>(codec);
  m.data = xdr::Encode(codec, raw.data(), raw.size(), static_cast<int>(vs));
  return m;
}

Result<xdr::CellResult> RenderCellRequest(const xdr::CellRequest& m, int threads) {
  auto settings = SettingsFromWire(m);
  if (!settings.ok()) return settings.status();
  const ScalarType type = static_cast<ScalarType>(m.scalar_type);
  const size_t vs = ScalarSize(type);
  auto raw = xdr::Decode(static_cast<xdr::Codec>(m.codec), m.data.data(), m.data.size(), m.raw_size,
                         static_cast<int>(vs));
  if (!raw.ok()) return Corrupt("cell.data: " + raw.status().message());
  // Assemble the slice rectangles into their bounding box; the rest stays zero and is never read.
  CellFootprint fp;
  fp.z0 = m.z0;
  fp.z1 = m.z0 + static_cast<int64_t>(m.slices.size());
  for (const auto& s : m.slices) fp.slices.push_back({s.x0, s.y0, s.x1, s.y1});
  Brick brick;
  brick.type = type;
  brick.full_dims = {m.dims[0], m.dims[1], m.dims[2]};
  brick.spacing = {m.spacing[0], m.spacing[1], m.spacing[2]};
  std::vector<uint8_t> box;
  if (fp.voxels() == 0) {
    // Nothing of the volume is in this cell's frustum: every ray misses. A one-voxel brick keeps
    // the renderer's contract; it is never read.
    brick.offset = {0, 0, 0};
    brick.dims = {1, 1, 1};
    box.assign(vs, 0);
  } else {
    brick.offset = fp.box_offset();
    brick.dims = fp.box_dims();
    box.assign(static_cast<size_t>(brick.dims[0] * brick.dims[1] * brick.dims[2]) * vs, 0);
    size_t at = 0;
    for (int64_t k = fp.z0; k < fp.z1; ++k) {
      const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
      for (int64_t y = r.y0; y < r.y1; ++y) {
        const size_t n = static_cast<size_t>(r.x1 - r.x0) * vs;
        const size_t dst = (((k - brick.offset[2]) * brick.dims[1] + (y - brick.offset[1])) * brick.dims[0] +
                            (r.x0 - brick.offset[0])) * vs;
        std::memcpy(&box[dst], &raw.value()[at], n);
        at += n;
      }
    }
  }
  brick.data = box.data();
  auto renderer = Renderer::Create(brick, settings.value());
  if (!renderer.ok()) return renderer.status();
  RenderStats stats;
  CellImage cast = renderer.value()->Cast({m.x, m.y, m.w, m.h}, threads, &stats);
  xdr::CellResult r;
  r.x = m.x, r.y = m.y, r.w = m.w, r.h = m.h;
  r.rgba = std::move(cast.rgba);
  r.depth = std::move(cast.depth);
  r.rays = stats.rays, r.samples = stats.samples, r.skipped = stats.skipped, r.terminated = stats.terminated;
  r.seconds = stats.seconds;
  return r;
}

RenderedImage AssembleImage(const std::vector<xdr::CellResult>& cells, const RenderSettings& s,
                            const ViewGeometry& geo) {
  CellImage whole;
  whole.rect = {0, 0, s.width, s.height};
  const size_t n = static_cast<size_t>(s.width) * s.height;
  whole.rgba.assign(n * 4, 0);
  whole.depth.assign(n, kNoDepth);
  whole.value.assign(n, 0);
  RenderedImage out;
  out.width = s.width;
  out.height = s.height;
  for (const auto& c : cells) {
    for (int y = 0; y < c.h; ++y) {
      const size_t dst = static_cast<size_t>(c.y + y) * s.width + c.x;
      std::memcpy(&whole.rgba[dst * 4], &c.rgba[static_cast<size_t>(y) * c.w * 4], static_cast<size_t>(c.w) * 4);
      std::memcpy(&whole.depth[dst], &c.depth[static_cast<size_t>(y) * c.w], static_cast<size_t>(c.w) * sizeof(float));
    }
    out.stats.rays += c.rays, out.stats.samples += c.samples, out.stats.skipped += c.skipped;
    out.stats.terminated += c.terminated, out.stats.seconds += c.seconds;
  }
  const std::vector<uint8_t> pre =
      s.shading == Shading::kZBuffer ? ShadeZBuffer(whole, whole.rect, geo, s.light) : whole.rgba;
  out.rgba = Composite(pre, s.background);
  out.depth = std::move(whole.depth);
  return out;
}

}  // namespace shastra
