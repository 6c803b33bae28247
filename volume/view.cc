// Camera geometry, cutaways and settings checks.
#include <algorithm>
#include <cmath>

#include "volume/render.h"

namespace shastra {

namespace {

constexpr double kPi = 3.14159265358979323846;

Vec3 Add(const Vec3& a, const Vec3& b, double s) { return {a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]}; }

}  // namespace

const char* SamplerName(Sampler s) { return s == Sampler::kNearest ? "nearest" : "trilinear"; }
const char* ShadingName(Shading s) {
  return s == Shading::kNone ? "none" : s == Shading::kZBuffer ? "zbuffer" : "gradient";
}
bool ParseSampler(std::string_view t, Sampler* s) {
  if (t == "nearest") *s = Sampler::kNearest;
  else if (t == "trilinear") *s = Sampler::kTrilinear;
  else return false;
  return true;
}
bool ParseShading(std::string_view t, Shading* s) {
  if (t == "none") *s = Shading::kNone;
  else if (t == "zbuffer") *s = Shading::kZBuffer;
  else if (t == "gradient") *s = Shading::kGradient;
  else return false;
  return true;
}

Result<Cutaway> ParseCutaway(std::string_view text, const Dims& dims, const Axes& axes, const Vec3d& spacing) {
  Cutaway c;
  int need;
  std::string_view rest;
  if (text.rfind("side:", 0) == 0) {
    // A side of the patient: a plane across the patient's axis, in voxel index coordinates.
    std::string side(text.substr(5));
    double percent = 50;
    if (const size_t colon = side.find(':'); colon != std::string::npos) {
      std::string p = side.substr(colon + 1);
      side.resize(colon);
      if (!p.empty() && p.back() == '%') p.pop_back();
      char* end = nullptr;
      percent = std::strtod(p.c_str(), &end);
      if (p.empty() || *end || !(percent > 0 && percent <= 100)) {
        return InvalidArgument("--cutaway " + Quote(text) + ": the part removed is a percentage in (0, 100], e.g. side:anterior:40%");
      }
    }
    static const std::pair<const char*, Vec3d> kSides[] = {{"anterior", {0, -1, 0}}, {"posterior", {0, 1, 0}},
                                                           {"left", {1, 0, 0}},      {"right", {-1, 0, 0}},
                                                           {"superior", {0, 0, 1}},  {"inferior", {0, 0, -1}}};
    const Vec3d* toward = nullptr;
    for (const auto& [name, dir] : kSides) {
      if (side == name) toward = &dir;
    }
    if (!toward) {
      return InvalidArgument("--cutaway " + Quote(text) + ": the side is anterior, posterior, left, right, superior or inferior");
    }
    c.kind = Cutaway::Kind::kPlane;
    for (int j = 0; j < 3; ++j) c.v[j] = spacing[j] * Dot(axes[j], *toward);
    double lo = 0, hi = 0;
    for (int corner = 0; corner < 8; ++corner) {
      double v = 0;
      for (int j = 0; j < 3; ++j) v += c.v[j] * ((corner >> j & 1) ? static_cast<double>(std::max<int64_t>(dims[j], 1)) - 0.5 : -0.5);
      lo = corner == 0 ? v : std::min(lo, v), hi = corner == 0 ? v : std::max(hi, v);
    }
    c.v[3] = hi - percent / 100.0 * (hi - lo);
    return c;
  }
  if (text.rfind("plane:", 0) == 0) {
    c.kind = Cutaway::Kind::kPlane, need = 4, rest = text.substr(6);
  } else if (text.rfind("box:", 0) == 0) {
    c.kind = Cutaway::Kind::kBox, need = 6, rest = text.substr(4);
  } else {
    return InvalidArgument("--cutaway " + Quote(text) + ": expected plane:nx,ny,nz,d, box:x0,y0,z0,x1,y1,z1 or "
                                                         "side:anterior|posterior|left|right|superior|inferior[:P%]");
  }
  int n = 0;
  size_t start = 0;
  while (true) {
    size_t comma = rest.find(',', start);
    std::string piece(rest.substr(start, comma == std::string_view::npos ? std::string_view::npos : comma - start));
    const bool percent = !piece.empty() && piece.back() == '%';
    if (percent) piece.pop_back();
    char* end = nullptr;
    double d = std::strtod(piece.c_str(), &end);
    if (n >= need || piece.empty() || *end || !std::isfinite(d)) {
      return InvalidArgument("--cutaway " + Quote(text) + ": needs exactly " + std::to_string(need) + " numbers");
    }
    if (percent) {
      if (c.kind != Cutaway::Kind::kBox) return InvalidArgument("--cutaway " + Quote(text) + ": percent is only for boxes");
      const int64_t size = dims[n % 3];
      if (size < 1) return InvalidArgument("--cutaway " + Quote(text) + ": percent needs the volume's size");
      d = -0.5 + size * d / 100.0;
    }
    c.v[n++] = d;
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  if (n != need) return InvalidArgument("--cutaway " + Quote(text) + ": needs exactly " + std::to_string(need) + " numbers");
  if (c.kind == Cutaway::Kind::kPlane && c.v[0] == 0 && c.v[1] == 0 && c.v[2] == 0) {
    return InvalidArgument("--cutaway " + Quote(text) + ": the plane normal is zero");
  }
  if (c.kind == Cutaway::Kind::kBox) {
    for (int a = 0; a < 3; ++a) if (c.v[a] > c.v[a + 3]) std::swap(c.v[a], c.v[a + 3]);
  }
  return c;
}

Status ValidateSettings(const RenderSettings& s) {
  if (s.width < 1 || s.height < 1 || s.width > 16384 || s.height > 16384) {
    return InvalidArgument("--size " + std::to_string(s.width) + "x" + std::to_string(s.height) +
                           ": each side must be 1..16384");
  }
  if (!(s.step >= 0.01 && s.step <= 16)) return InvalidArgument("--step " + std::to_string(s.step) + ": must be 0.01..16 voxels");
  if (!(s.termination >= 0 && s.termination < 1)) {
    return InvalidArgument("--termination " + std::to_string(s.termination) + ": must be in [0, 1)");
  }
  if (!(s.camera.zoom > 0) || !std::isfinite(s.camera.zoom)) return InvalidArgument("--zoom must be positive");
  if (!(s.camera.fov > 0 && s.camera.fov < 170)) return InvalidArgument("--fov must be in (0, 170) degrees");
  if (s.tf.opacity.empty()) return InvalidArgument("the transfer function has no opacity points");
  if (s.camera.explicit_eye) {
    Vec3 f = {s.camera.at[0] - s.camera.eye[0], s.camera.at[1] - s.camera.eye[1], s.camera.at[2] - s.camera.eye[2]};
    if (Dot(f, f) == 0) return InvalidArgument("--eye and --at are the same point");
    Vec3 r = Cross(f, s.camera.up);
    if (Dot(r, r) < 1e-12 * Dot(f, f)) return InvalidArgument("--up is parallel to the view direction (--at minus --eye)");
  }
  return Status::Ok();
}

Camera PanCamera(const Camera& camera, const Dims& dims, const Vec3d& spacing, double pan_x, double pan_y) {
  if (pan_x == 0 && pan_y == 0) return camera;
  const ViewGeometry g(dims, spacing, camera, 1, 1);
  const Vec3 shift = Add(Scale(g.right(), pan_x), g.up(), pan_y);
  Camera out = camera;
  const Vec3 at = camera.explicit_eye ? camera.at : Vec3{0, 0, 0};
  // Orthographic eyes sit on the image plane, perspective ones at the orbit distance: either way
  // the eye keeps its distance to the point looked at, so zoom and depth range stay the same.
  const double distance = camera.explicit_eye ? std::sqrt(Dot(Sub(camera.at, camera.eye), Sub(camera.at, camera.eye)))
                                              : std::sqrt(Dot(g.eye(), g.eye()));
  out.explicit_eye = true;
  out.at = Add(at, shift, 1);
  out.eye = Add(out.at, g.forward(), -distance);
  out.up = g.up();  // the roll is in it already
  out.roll = 0;
  return out;
}

double PanPerPixel(const Camera& camera, const Dims& dims, const Vec3d& spacing, int height) {
  const ViewGeometry g(dims, spacing, camera, height, height);
  if (g.projection() == Projection::kOrthographic) return 2 * g.half_height() / height;
  const Vec3 at = camera.explicit_eye ? camera.at : Vec3{0, 0, 0};
  return 2 * g.half_height() * std::sqrt(Dot(Sub(at, g.eye()), Sub(at, g.eye()))) / height;
}

bool ParseAnatomicalView(std::string_view text, AnatomicalView* view) {
  static const std::pair<const char*, AnatomicalView> kViews[] = {
      {"anterior", AnatomicalView::kAnterior}, {"posterior", AnatomicalView::kPosterior},
      {"left", AnatomicalView::kLeft},         {"right", AnatomicalView::kRight},
      {"superior", AnatomicalView::kSuperior}, {"inferior", AnatomicalView::kInferior}};
  for (const auto& [name, v] : kViews) {
    if (text == name) {
      *view = v;
      return true;
    }
  }
  return false;
}

void AnatomicalFrame(AnatomicalView view, const Axes& axes, Camera* camera) {
  // In patient LPS: where the eye is, seen from the centre, and which way is up.
  Vec3d back{0, -1, 0}, up{0, 0, 1};
  switch (view) {
    case AnatomicalView::kAnterior: break;
    case AnatomicalView::kPosterior: back = {0, 1, 0}; break;
    case AnatomicalView::kLeft: back = {1, 0, 0}; break;
    case AnatomicalView::kRight: back = {-1, 0, 0}; break;
    case AnatomicalView::kSuperior: back = {0, 0, 1}, up = {0, -1, 0}; break;
    case AnatomicalView::kInferior: back = {0, 0, -1}, up = {0, -1, 0}; break;
  }
  // World coordinate j runs along voxel axis j, whose patient direction is axes[j].
  const Vec3 b{Dot(back, axes[0]), Dot(back, axes[1]), Dot(back, axes[2])};
  const Vec3 u{Dot(up, axes[0]), Dot(up, axes[1]), Dot(up, axes[2])};
  const Camera plain;
  camera->mirrored = Dot(Cross(axes[0], axes[1]), axes[2]) < 0;
  camera->framed = !(b == plain.frame_back && u == plain.frame_up);
  camera->frame_back = camera->framed ? Normalize(b) : plain.frame_back;
  camera->frame_up = camera->framed ? Normalize(u) : plain.frame_up;
}

void MirrorImage(RenderedImage* image) {
  const size_t w = static_cast<size_t>(image->width);
  for (size_t y = 0; y < static_cast<size_t>(image->height); ++y) {
    for (size_t x = 0; x < w / 2; ++x) {
      const size_t a = y * w + x, b = y * w + (w - 1 - x);
      for (int c = 0; c < 4; ++c) std::swap(image->rgba[a * 4 + c], image->rgba[b * 4 + c]);
      if (!image->depth.empty()) std::swap(image->depth[a], image->depth[b]);
    }
  }
}

void MirrorRects(std::vector<Rect>* rects, int width) {
  for (Rect& r : *rects) r.x = width - r.x - r.w;
}

Camera ResolveFrame(const Camera& cam, const Dims& dims, const Vec3d& spacing) {
  if (!cam.framed || cam.explicit_eye) return cam;
  const Vec3 extent{dims[0] * spacing[0], dims[1] * spacing[1], dims[2] * spacing[2]};
  const double radius = 0.5 * std::sqrt(Dot(extent, extent));
  const double distance = radius / std::sin(0.5 * cam.fov * kPi / 180.0);
  // The orbit of the unframed camera (ViewGeometry's), in the frame's axes: side (right at
  // azimuth 0), back and up.
  const Vec3 B = cam.frame_back, V = cam.frame_up;
  const Vec3 S = Normalize(Cross({-B[0], -B[1], -B[2]}, V));
  const double az = cam.azimuth * kPi / 180.0, el = cam.elevation * kPi / 180.0;
  Vec3 back{}, right{};
  for (int a = 0; a < 3; ++a) {
    back[a] = std::cos(el) * std::sin(az) * S[a] + std::cos(el) * std::cos(az) * B[a] + std::sin(el) * V[a];
    right[a] = std::cos(az) * S[a] - std::sin(az) * B[a];
  }
  const Vec3 forward{-back[0], -back[1], -back[2]};
  Vec3 up = Cross(right, forward);
  if (cam.roll != 0) {
    const double r = cam.roll * kPi / 180.0, c = std::cos(r), s = std::sin(r);
    up = Add({s * right[0], s * right[1], s * right[2]}, up, c);
  }
  Camera out = cam;
  out.explicit_eye = true;
  out.eye = {distance * back[0], distance * back[1], distance * back[2]};
  out.at = {0, 0, 0};
  out.up = up;
  out.azimuth = out.elevation = out.roll = 0;
  out.framed = false;
  return out;
}

ViewGeometry::ViewGeometry(const Dims& dims, const Vec3d& spacing, const Camera& framed_cam, int width, int height)
    : dims_(dims), spacing_(spacing), projection_(framed_cam.projection), width_(width), height_(height) {
  const Camera cam = ResolveFrame(framed_cam, dims, spacing);
  const Vec3 extent{dims[0] * spacing[0], dims[1] * spacing[1], dims[2] * spacing[2]};
  const double radius = 0.5 * std::sqrt(Dot(extent, extent));
  const double half_fov = 0.5 * cam.fov * kPi / 180.0;
  double distance;
  if (cam.explicit_eye) {
    eye_ = cam.eye;
    forward_ = Normalize(Add(cam.at, cam.eye, -1));
    right_ = Normalize(Cross(forward_, cam.up));
    up_ = Cross(right_, forward_);
    distance = std::sqrt(Dot(Add(cam.at, cam.eye, -1), Add(cam.at, cam.eye, -1)));
  } else {
    const double az = cam.azimuth * kPi / 180.0, el = cam.elevation * kPi / 180.0;
    distance = radius / std::sin(half_fov);
    const Vec3 back{std::cos(el) * std::sin(az), -std::cos(el) * std::cos(az), std::sin(el)};
    eye_ = {distance * back[0], distance * back[1], distance * back[2]};
    forward_ = {-back[0], -back[1], -back[2]};
    // Right stays horizontal while the eye orbits; up follows from it.
    right_ = {std::cos(az), std::sin(az), 0};
    up_ = Cross(right_, forward_);
  }
  if (cam.roll != 0) {
    const double r = cam.roll * kPi / 180.0, c = std::cos(r), s = std::sin(r);
    const Vec3 nr = Add({c * right_[0], c * right_[1], c * right_[2]}, up_, -s);
    const Vec3 nu = Add({s * right_[0], s * right_[1], s * right_[2]}, up_, c);
    right_ = nr, up_ = nu;
  }
  half_height_ = projection_ == Projection::kPerspective ? std::tan(half_fov) / cam.zoom : radius / cam.zoom;
  const double aspect = static_cast<double>(width_) / height_;
  aspect_half_ = aspect * half_height_;
  pixel_x_ = 2.0 * aspect_half_ / width_;
  pixel_y_ = 2.0 * half_height_ / height_;
  for (int a = 0; a < 3; ++a) inv_spacing_[a] = 1.0 / spacing_[a], centre_[a] = 0.5 * (dims_[a] - 1);
  const double centre_distance = cam.explicit_eye ? std::sqrt(Dot(eye_, eye_)) : distance;
  near_ = std::max(0.0, centre_distance - radius);
  far_ = centre_distance + radius;
}

Ray ViewGeometry::ImageRay(double u, double v) const {
  const double sx = u * pixel_x_ - aspect_half_;
  const double sy = half_height_ - v * pixel_y_;
  Vec3 dir_w = forward_, origin_w = eye_;
  if (projection_ == Projection::kOrthographic) {
    for (int a = 0; a < 3; ++a) origin_w[a] = eye_[a] + sx * right_[a] + sy * up_[a];
  } else {
    for (int a = 0; a < 3; ++a) dir_w[a] = forward_[a] + sx * right_[a] + sy * up_[a];
    dir_w = Normalize(dir_w);
  }
  Ray ray;
  ray.world_dir = dir_w;
  for (int a = 0; a < 3; ++a) {
    ray.origin[a] = origin_w[a] * inv_spacing_[a] + centre_[a];
    ray.dir[a] = dir_w[a] * inv_spacing_[a];
  }
  ray.t0 = ray.t1 = 0;
  return ray;
}

bool ViewGeometry::Project(const Vec3& world, double* u, double* v) const {
  const Vec3 d = Sub(world, eye_);
  double sx = Dot(d, right_), sy = Dot(d, up_);
  if (projection_ == Projection::kPerspective) {
    const double z = Dot(d, forward_);
    if (z < 1e-6) return false;  // beside or behind the eye
    sx /= z, sy /= z;
  }
  *u = (sx + aspect_half_) / pixel_x_, *v = (half_height_ - sy) / pixel_y_;
  return true;
}

bool ViewGeometry::BoxMayMeet(const Vec3& lo, const Vec3& hi, int x0, int y0, int x1, int y1) const {
  double lo_x = 1e300, hi_x = -1e300, lo_y = 1e300, hi_y = -1e300;
  for (int c = 0; c < 8; ++c) {
    Vec3 corner;
    for (int a = 0; a < 3; ++a) corner[a] = (((c >> a) & 1 ? hi[a] : lo[a]) - centre_[a]) * spacing_[a];
    double u = 0, v = 0;
    if (!Project(corner, &u, &v)) return true;
    const double px = u - 0.5, py = v - 0.5;  // pixel index whose centre it is
    lo_x = std::min(lo_x, px), hi_x = std::max(hi_x, px), lo_y = std::min(lo_y, py), hi_y = std::max(hi_y, py);
  }
  // A box's projection lies inside its corners' (every corner before the eye).
  return hi_x + 2 >= x0 && lo_x - 2 <= x1 - 1 && hi_y + 2 >= y0 && lo_y - 2 <= y1 - 1;
}

void ViewGeometry::Footprint(int* x0, int* y0, int* x1, int* y1) const {
  *x0 = 0, *y0 = 0, *x1 = width_, *y1 = height_;
  double lo_x = 1e300, hi_x = -1e300, lo_y = 1e300, hi_y = -1e300;
  for (int c = 0; c < 8; ++c) {
    Vec3 corner;
    for (int a = 0; a < 3; ++a) corner[a] = (((c >> a) & 1 ? dims_[a] - 0.5 : -0.5) - centre_[a]) * spacing_[a];
    double u = 0, v = 0;
    if (!Project(corner, &u, &v)) return;  // no safe bound
    const double px = u - 0.5, py = v - 0.5;
    lo_x = std::min(lo_x, px), hi_x = std::max(hi_x, px), lo_y = std::min(lo_y, py), hi_y = std::max(hi_y, py);
  }
  auto clampi = [](double v, int hi) { return static_cast<int>(std::clamp(v, 0.0, static_cast<double>(hi))); };
  *x0 = clampi(std::floor(lo_x) - 2, width_), *x1 = clampi(std::ceil(hi_x) + 3, width_);
  *y0 = clampi(std::floor(lo_y) - 2, height_), *y1 = clampi(std::ceil(hi_y) + 3, height_);
}

Vec3 ViewGeometry::ViewDirection(int px, int py) const { return PixelRay(px, py).world_dir; }

Vec3 ViewGeometry::WorldPoint(int px, int py, double t) const {
  const double sx = (px + 0.5) * pixel_x_ - aspect_half_;
  const double sy = half_height_ - (py + 0.5) * pixel_y_;
  Vec3 origin = eye_;
  if (projection_ == Projection::kOrthographic) origin = Add(Add(eye_, right_, sx), up_, sy);
  return Add(origin, ViewDirection(px, py), t);
}

Ray ViewGeometry::PixelRay(int px, int py) const {
  // Called once per pixel: precomputed scales, one square root, three divisions.
  const double sx = (px + 0.5) * pixel_x_ - aspect_half_;
  const double sy = half_height_ - (py + 0.5) * pixel_y_;
  Ray ray;
  Vec3 dir_w, origin_w;
  if (projection_ == Projection::kOrthographic) {
    dir_w = forward_;
    for (int a = 0; a < 3; ++a) origin_w[a] = eye_[a] + sx * right_[a] + sy * up_[a];
  } else {
    for (int a = 0; a < 3; ++a) dir_w[a] = forward_[a] + sx * right_[a] + sy * up_[a];
    const double inv = 1.0 / std::sqrt(dir_w[0] * dir_w[0] + dir_w[1] * dir_w[1] + dir_w[2] * dir_w[2]);
    for (int a = 0; a < 3; ++a) dir_w[a] *= inv;
    origin_w = eye_;
  }
  ray.world_dir = dir_w;
  double t0 = 0, t1 = 1e300;
  for (int a = 0; a < 3; ++a) {
    ray.origin[a] = origin_w[a] * inv_spacing_[a] + centre_[a];
    ray.dir[a] = dir_w[a] * inv_spacing_[a];
    const double lo = -0.5, hi = dims_[a] - 0.5;
    if (ray.dir[a] == 0) {
      if (ray.origin[a] < lo || ray.origin[a] > hi) t0 = 1, t1 = 0;
      continue;
    }
    const double inv = 1.0 / ray.dir[a];
    double ta = (lo - ray.origin[a]) * inv, tb = (hi - ray.origin[a]) * inv;
    if (ta > tb) std::swap(ta, tb);
    t0 = std::max(t0, ta);
    t1 = std::min(t1, tb);
  }
  ray.t0 = t0;
  ray.t1 = t1;
  return ray;
}

}  // namespace shastra
