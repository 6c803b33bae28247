// Cross sections: plane sampling, window/level and colour maps (contract in volume/extract.h).
#include <algorithm>
#include <cmath>
#include <type_traits>
#include <cstdio>
#include <limits>

#include "volume/extract.h"

namespace shastra {

namespace {

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();
const char* const kAxisNames[3] = {"x", "y", "z"};

// Times the reciprocal (not Normalize's division): the slice planes' axes as they have always been.
Vec3d Normalized(const Vec3d& a) { return Scale(a, 1.0 / std::sqrt(Dot(a, a))); }


// Sample positions that land within rounding error of a voxel centre are put exactly on it, so
// that an axis slice returns the voxel values themselves whatever the spacing.
double Snap(double x) {
  const double r = std::round(x);
  return std::fabs(x - r) < 1e-6 ? r : x;
}

// One axis of a trilinear lookup with the edge value held beyond the outermost centres.
struct AxisWeights {
  int64_t i0, i1;
  double f;
};
AxisWeights Weights(double x, int64_t n) {
  x = std::clamp(x, 0.0, static_cast<double>(n - 1));
  int64_t i0 = std::min<int64_t>(static_cast<int64_t>(std::floor(x)), std::max<int64_t>(0, n - 2));
  double f = x - static_cast<double>(i0);
  return {i0, std::min(i0 + 1, n - 1), f};
}

double Lerp(double a, double b, double t) { return t == 0 ? a : a + t * (b - a); }

template <typename T>
double Trilinear(const T* data, const Dims& dims, const Vec3d& p) {
  const AxisWeights wx = Weights(p[0], dims[0]), wy = Weights(p[1], dims[1]), wz = Weights(p[2], dims[2]);
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    return static_cast<double>(data[(static_cast<uint64_t>(z) * dims[1] + y) * dims[0] + x]);
  };
  auto row = [&](int64_t y, int64_t z) { return Lerp(at(wx.i0, y, z), at(wx.i1, y, z), wx.f); };
  auto plane = [&](int64_t z) { return Lerp(row(wy.i0, z), row(wy.i1, z), wy.f); };
  return Lerp(plane(wz.i0), plane(wz.i1), wz.f);
}

template <typename T>
void SampleAll(const Volume& volume, SliceImage* image) {
  const T* data = volume.as<T>();
  const double tol = 1e-6;
  for (int r = 0; r < image->height; ++r) {
    for (int c = 0; c < image->width; ++c) {
      Vec3d p;
      bool inside = true;
      for (int a = 0; a < 3; ++a) {
        p[a] = Snap(image->origin[a] + c * image->du[a] + r * image->dv[a]);
        if (p[a] < -0.5 - tol || p[a] > static_cast<double>(volume.dims[a]) - 0.5 + tol) inside = false;
      }
      const size_t at = static_cast<size_t>(r) * image->width + c;
      image->values[at] = inside ? static_cast<float>(Trilinear(data, volume.dims, p)) : kNaN;
      if constexpr (std::is_floating_point_v<T>) {
        if (inside && !std::isfinite(image->values[at])) {
          if (image->non_finite.empty()) image->non_finite.assign(image->values.size(), 0);
          image->non_finite[at] = 1;
        }
      }
    }
  }
}

std::string Num(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

}  // namespace

Result<SliceImage> ExtractSlice(const Volume& volume, const SliceSpec& spec) {
  if (volume.voxel_count() == 0 || volume.data.size() < volume.voxel_count() * ScalarSize(volume.type)) {
    return InvalidArgument("slice: the volume is empty");
  }
  const Dims& dims = volume.dims;
  const Vec3d& s = volume.spacing;
  // Every slice is a plane n·p = d in voxel index coordinates; an axis slice is n = e_axis.
  Vec3d n = spec.normal;
  double d = spec.d;
  if (!spec.oblique) {
    if (spec.axis < 0 || spec.axis > 2) {
      return InvalidArgument("slice axis " + std::to_string(spec.axis) + " is not 0 (x), 1 (y) or 2 (z)");
    }
    const int64_t count = dims[spec.axis];
    const int64_t index = spec.index < 0 ? count / 2 : spec.index;
    if (index >= count) {
      return InvalidArgument("slice index " + std::to_string(index) + " is outside 0.." +
                             std::to_string(count - 1) + " along " + kAxisNames[spec.axis]);
    }
    n = {0, 0, 0};
    n[spec.axis] = 1;
    d = static_cast<double>(index);
  }
  if (!(Dot(n, n) > 0) || !std::isfinite(Dot(n, n)) || !std::isfinite(d)) {
    return InvalidArgument("slice plane: the normal " + Num(n[0]) + "," + Num(n[1]) + "," + Num(n[2]) +
                           " must be finite and not zero");
  }
  // The cell box [-0.5, dims - 0.5] in index coordinates; its corners bound n·p.
  std::array<Vec3d, 8> corners;
  double dlo = std::numeric_limits<double>::infinity(), dhi = -dlo;
  for (int c = 0; c < 8; ++c) {
    for (int a = 0; a < 3; ++a) corners[c][a] = (c >> a & 1) ? static_cast<double>(dims[a]) - 0.5 : -0.5;
    const double v = Dot(n, corners[c]);
    dlo = std::min(dlo, v), dhi = std::max(dhi, v);
  }
  if (d < dlo || d > dhi) {
    return InvalidArgument("slice plane " + Num(n[0]) + "," + Num(n[1]) + "," + Num(n[2]) + "," + Num(d) +
                           " does not cut the volume; with this normal d must lie in " + Num(dlo) +
                           ".." + Num(dhi));
  }

  // Work in millimetres (P = p * spacing) so that pixels come out square there.
  // n·p = d with p = P / spacing is (n / spacing)·P = d.
  const Vec3d n_mm{n[0] / s[0], n[1] / s[1], n[2] / s[2]};
  const double n_mm_length = std::sqrt(Dot(n_mm, n_mm));
  const Vec3d normal_mm = Scale(n_mm, 1.0 / n_mm_length);
  const double d_mm = d / n_mm_length;
  int major = 0;
  for (int a = 1; a < 3; ++a) {
    if (std::fabs(normal_mm[a]) > std::fabs(normal_mm[major])) major = a;
  }
  const int ui = major == 0 ? 1 : 0, vi = major == 2 ? 1 : 2;
  Vec3d eu{0, 0, 0}, ev{0, 0, 0};
  eu[ui] = 1, ev[vi] = 1;
  const Vec3d U = Normalized(Sub(eu, Scale(normal_mm, Dot(eu, normal_mm))));
  Vec3d vtmp = Sub(ev, Scale(normal_mm, Dot(ev, normal_mm)));
  const Vec3d V = Normalized(Sub(vtmp, Scale(U, Dot(vtmp, U))));
  const Vec3d P0 = Scale(normal_mm, d_mm);

  // The polygon where the plane cuts the box: crossings of the 12 box edges; its bounding
  // rectangle in (U, V) is the region sampled.
  double umin = std::numeric_limits<double>::infinity(), umax = -umin, vmin = umin, vmax = -umin;
  auto to_mm = [&](const Vec3d& p) { return Vec3d{p[0] * s[0], p[1] * s[1], p[2] * s[2]}; };
  auto add_point = [&](const Vec3d& p_mm) {
    const Vec3d rel = Sub(p_mm, P0);
    const double u = Dot(rel, U), v = Dot(rel, V);
    umin = std::min(umin, u), umax = std::max(umax, u), vmin = std::min(vmin, v), vmax = std::max(vmax, v);
  };
  for (int c0 = 0; c0 < 8; ++c0) {
    for (int a = 0; a < 3; ++a) {
      if (c0 >> a & 1) continue;
      const int c1 = c0 | (1 << a);
      const double f0 = Dot(n, corners[c0]) - d, f1 = Dot(n, corners[c1]) - d;
      if (f0 == 0) add_point(to_mm(corners[c0]));
      if (f1 == 0) add_point(to_mm(corners[c1]));
      if ((f0 < 0 && f1 > 0) || (f0 > 0 && f1 < 0)) {
        const double t = f0 / (f0 - f1);
        Vec3d p = corners[c0];
        p[a] += t * (corners[c1][a] - corners[c0][a]);
        add_point(to_mm(p));
      }
    }
  }

  const double extent_u = umax - umin, extent_v = vmax - vmin;
  double pixel = std::min({s[0], s[1], s[2]});
  int64_t width, height;
  if (spec.width > 0 && spec.height > 0) {
    width = spec.width, height = spec.height;
    const double fit = std::max(extent_u / static_cast<double>(width), extent_v / static_cast<double>(height));
    if (fit > 0) pixel = fit;
  } else {
    width = std::max<int64_t>(1, static_cast<int64_t>(std::ceil(extent_u / pixel - 1e-6)));
    height = std::max<int64_t>(1, static_cast<int64_t>(std::ceil(extent_v / pixel - 1e-6)));
  }
  if (width > kMaxSliceSide || height > kMaxSliceSide) {
    return TooLarge("slice would be " + std::to_string(width) + "x" + std::to_string(height) +
                    " pixels, above the limit of " + std::to_string(kMaxSliceSide) +
                    " per side; give a smaller output size");
  }

  SliceImage image;
  image.width = static_cast<int>(width);
  image.height = static_cast<int>(height);
  image.pixel_mm = pixel;
  image.values.assign(static_cast<size_t>(width) * height, kNaN);
  // Pixel centres are laid out symmetrically about the middle of the region.
  const double u0 = 0.5 * (umin + umax) + (0.5 - 0.5 * static_cast<double>(width)) * pixel;
  const double v0 = 0.5 * (vmin + vmax) + (0.5 - 0.5 * static_cast<double>(height)) * pixel;
  for (int a = 0; a < 3; ++a) {
    image.origin[a] = (P0[a] + u0 * U[a] + v0 * V[a]) / s[a];
    image.du[a] = pixel * U[a] / s[a];
    image.dv[a] = pixel * V[a] / s[a];
  }
  switch (volume.type) {
    case ScalarType::kU8: SampleAll<uint8_t>(volume, &image); break;
    case ScalarType::kU16: SampleAll<uint16_t>(volume, &image); break;
    case ScalarType::kI16: SampleAll<int16_t>(volume, &image); break;
    case ScalarType::kF32: SampleAll<float>(volume, &image); break;
  }
  return image;
}

std::string ToReadingConvention(const Volume& volume, const Axes& axes, bool neurological, SliceImage* image) {
  // The patient directions of one step along the image's columns and rows.
  auto patient = [&](const Vec3d& d) {
    Vec3d p{0, 0, 0};
    for (int j = 0; j < 3; ++j) p = {p[0] + d[j] * volume.spacing[j] * axes[j][0], p[1] + d[j] * volume.spacing[j] * axes[j][1],
                                     p[2] + d[j] * volume.spacing[j] * axes[j][2]};
    return Normalize(p);
  };
  const Vec3d col = patient(image->du), row = patient(image->dv), normal = Cross(col, row);
  int k = 0;
  for (int i = 1; i < 3; ++i) {
    if (std::fabs(normal[i]) > std::fabs(normal[k])) k = i;
  }
  // Where columns and rows should run (LPS): toward the patient's left (radiological) and
  // posterior (axial) or inferior (coronal, sagittal); sagittal columns toward posterior.
  const double lr = neurological ? -1 : 1;
  const char* plane = k == 2 ? "axial" : k == 1 ? "coronal" : "sagittal";
  const Vec3d want_col = k == 0 ? Vec3d{0, 1, 0} : Vec3d{lr, 0, 0};
  const Vec3d want_row = k == 2 ? Vec3d{0, 1, 0} : Vec3d{0, 0, -1};
  const bool transpose = std::fabs(Dot(row, want_col)) > std::fabs(Dot(col, want_col));
  const Vec3d c2 = transpose ? row : col, r2 = transpose ? col : row;
  const bool flip_c = Dot(c2, want_col) < 0, flip_r = Dot(r2, want_row) < 0;
  if (!transpose && !flip_c && !flip_r) return plane;
  const int w = transpose ? image->height : image->width, h = transpose ? image->width : image->height;
  SliceImage out = *image;
  out.width = w, out.height = h;
  Vec3d du = transpose ? image->dv : image->du, dv = transpose ? image->du : image->dv;
  Vec3d origin = image->origin;
  if (flip_c) origin = {origin[0] + (w - 1) * du[0], origin[1] + (w - 1) * du[1], origin[2] + (w - 1) * du[2]}, du = Scale(du, -1);
  if (flip_r) origin = {origin[0] + (h - 1) * dv[0], origin[1] + (h - 1) * dv[1], origin[2] + (h - 1) * dv[2]}, dv = Scale(dv, -1);
  out.origin = origin, out.du = du, out.dv = dv;
  for (int r = 0; r < h; ++r)
    for (int c = 0; c < w; ++c) {
      const int cc = flip_c ? w - 1 - c : c, rr = flip_r ? h - 1 - r : r;  // in the transposed image
      const int sc = transpose ? rr : cc, sr = transpose ? cc : rr;        // in the source
      const size_t from = static_cast<size_t>(sr) * image->width + sc, to = static_cast<size_t>(r) * w + c;
      out.values[to] = image->values[from];
      if (!image->non_finite.empty()) out.non_finite[to] = image->non_finite[from];
    }
  *image = std::move(out);
  return plane;
}

int SectionAxis(const Axes& axes, std::string_view section) {
  const int k = section == "axial" ? 2 : section == "coronal" ? 1 : section == "sagittal" ? 0 : -1;
  if (k < 0) return -1;
  int best = 0;
  for (int j = 1; j < 3; ++j) {
    if (std::fabs(axes[j][k]) > std::fabs(axes[best][k])) best = j;
  }
  return best;
}

bool ParseColormap(std::string_view text, Colormap* map) {
  if (text == "grey" || text == "gray") *map = Colormap::kGrey;
  else if (text == "hot") *map = Colormap::kHot;
  else if (text == "bone") *map = Colormap::kBone;
  else if (text == "cool") *map = Colormap::kCool;
  else return false;
  return true;
}

const char* ColormapName(Colormap map) {
  switch (map) {
    case Colormap::kGrey: return "grey";
    case Colormap::kHot: return "hot";
    case Colormap::kBone: return "bone";
    case Colormap::kCool: return "cool";
  }
  return "?";
}

std::array<uint8_t, 3> MapColor(Colormap map, double t) {
  t = std::isfinite(t) ? std::clamp(t, 0.0, 1.0) : 0.0;
  auto unit = [](double x) { return std::clamp(x, 0.0, 1.0); };
  double rgb[3];
  switch (map) {
    case Colormap::kGrey:
      rgb[0] = rgb[1] = rgb[2] = t;
      break;
    case Colormap::kHot:
      rgb[0] = unit(3 * t), rgb[1] = unit(3 * t - 1), rgb[2] = unit(3 * t - 2);
      break;
    case Colormap::kBone:
      // Mostly grey; the reversed hot ramp adds blue in the darks and a little yellow in the lights.
      rgb[0] = (7 * t + unit(3 * t - 2)) / 8;
      rgb[1] = (7 * t + unit(3 * t - 1)) / 8;
      rgb[2] = (7 * t + unit(3 * t)) / 8;
      break;
    case Colormap::kCool:
      rgb[0] = t, rgb[1] = 1 - t, rgb[2] = 1;
      break;
  }
  std::array<uint8_t, 3> out;
  for (int i = 0; i < 3; ++i) out[i] = static_cast<uint8_t>(std::lround(255.0 * rgb[i]));
  return out;
}

Window FullRangeWindow(const Volume& volume) {
  double lo = 0, hi = 0;
  ComputeRange(volume, &lo, &hi);
  if (!std::isfinite(lo) || !std::isfinite(hi) || !(hi > lo)) return {std::isfinite(lo) ? lo : 0, 1};
  return {0.5 * (lo + hi), hi - lo};
}

Window PercentileWindow(const SliceImage& slice, double lo_percent, double hi_percent) {
  std::vector<float> v;
  v.reserve(slice.values.size());
  for (float x : slice.values) {
    if (std::isfinite(x)) v.push_back(x);
  }
  if (v.empty()) return {0, 1};
  std::sort(v.begin(), v.end());
  auto pct = [&](double p) {
    const double pos = std::clamp(p, 0.0, 100.0) / 100.0 * static_cast<double>(v.size() - 1);
    const size_t i = static_cast<size_t>(std::floor(pos));
    const size_t j = std::min(i + 1, v.size() - 1);
    return v[i] + (pos - static_cast<double>(i)) * (static_cast<double>(v[j]) - v[i]);
  };
  const double lo = pct(lo_percent), hi = pct(hi_percent);
  if (!(hi > lo)) return {lo, 1};
  return {0.5 * (lo + hi), hi - lo};
}

bool WindowPreset(std::string_view name, double hu_offset, Window* window) {
  static const struct {
    const char* name;
    double width, level;
  } kPresets[] = {{"brain", 80, 40},    {"subdural", 200, 75}, {"stroke", 40, 40},
                  {"bone", 2800, 600},  {"soft", 400, 40},     {"lung", 1500, -600}};
  for (const auto& p : kPresets) {
    if (name == p.name) {
      *window = {p.level + hu_offset, p.width};
      return true;
    }
  }
  return false;
}

double CtOffset(const Volume& volume) {
  double lo, hi;
  ComputeRange(volume, &lo, &hi);
  if (lo < -200) return 0;  // in HU
  if (volume.type == ScalarType::kF32 || lo < 0 || hi > 1024 + 4000) return -1;
  // HU + 1024 as stored: air at the bottom (below -824 HU), much of the rest within 100 HU of
  // water (soft tissue, brain), little between (-724..-124 HU: fat and lung are scarce in a head
  // and lie apart from muscle in a body), where an MRI's tissue spreads.
  uint64_t n = 0, air = 0, soft = 0, between = 0;
  const uint64_t count = volume.voxel_count(), step = std::max<uint64_t>(1, count / 2000000);
  for (uint64_t i = 0; i < count; i += step) {
    const double v = volume.value(i);
    ++n;
    air += v < 200;
    soft += v >= 924 && v <= 1124;
    between += v >= 300 && v < 900;
  }
  if (n == 0) return -1;
  const bool ct = air * 10 >= n && soft * 100 >= 8 * n && between * 2 < soft;
  return ct ? 1024 : -1;
}

std::string DefaultCtWindow(const Volume& volume, Window* window) {
  const double offset = CtOffset(volume);
  if (offset < 0) return "";
  int64_t first[3] = {volume.dims[0], volume.dims[1], volume.dims[2]}, last[3] = {-1, -1, -1};
  for (int64_t z = 0; z < volume.dims[2]; ++z)
    for (int64_t y = 0; y < volume.dims[1]; ++y)
      for (int64_t x = 0; x < volume.dims[0]; ++x) {
        if (!(volume.value(x, y, z) - offset > -400)) continue;
        const int64_t p[3] = {x, y, z};
        for (int a = 0; a < 3; ++a) first[a] = std::min(first[a], p[a]), last[a] = std::max(last[a], p[a]);
      }
  bool head = last[0] >= 0;
  for (int a = 0; a < 3 && head; ++a) head = (last[a] - first[a] + 1) * volume.spacing[a] <= 300;
  const std::string name = head ? "brain" : "soft";
  WindowPreset(name, offset, window);
  return name;
}

uint8_t WindowByte(const Window& window, double value) {
  if (!(window.width > 0)) return value >= window.level ? 255 : 0;
  const double t = (value - (window.level - 0.5 * window.width)) / window.width;
  if (!(t > 0)) return 0;  // also NaN
  if (t >= 1) return 255;
  return static_cast<uint8_t>(std::lround(255.0 * t));
}

xs::Canvas ApplyWindow(const SliceImage& slice, const Window& window, Colormap map) {
  xs::Canvas canvas(slice.width, slice.height);
  // 256 colours cover every byte the window can produce.
  std::array<std::array<uint8_t, 3>, 256> lut;
  for (int i = 0; i < 256; ++i) lut[i] = MapColor(map, i / 255.0);
  for (int r = 0; r < slice.height; ++r) {
    for (int c = 0; c < slice.width; ++c) {
      const float v = slice.at(c, r);
      uint8_t* px = canvas.pixel(c, r);
      if (!slice.non_finite.empty() && slice.non_finite[static_cast<size_t>(r) * slice.width + c]) {
        px[0] = kNonFiniteColour[0], px[1] = kNonFiniteColour[1], px[2] = kNonFiniteColour[2], px[3] = 255;
        continue;
      }
      if (std::isnan(v)) {
        px[0] = px[1] = px[2] = px[3] = 0;
        continue;
      }
      const auto& rgb = lut[WindowByte(window, v)];
      px[0] = rgb[0], px[1] = rgb[1], px[2] = rgb[2], px[3] = 255;
    }
  }
  return canvas;
}

}  // namespace shastra
