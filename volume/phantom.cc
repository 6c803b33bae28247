// Generated test volumes. Everything is computed in double precision from the voxel index alone,
// so a phantom is the same on every machine and for every thread count.
#include <algorithm>
#include <cmath>
#include <functional>

#include "volume/volume.h"

namespace shastra {

namespace {

constexpr double kPi = 3.14159265358979323846;

// One ellipsoid of the 3D Shepp-Logan head in Kak & Slaney's form (centre, semi-axes, rotation
// about z in degrees), with an additive value chosen so that the regions get CT-like numbers:
// skull 2500, brain 1000, ventricles 900, small lesions 1080, air 0.
struct Ellipsoid {
  double x0, y0, z0, a, b, c, phi_deg, add;
};
constexpr Ellipsoid kShepp[] = {
    {0, 0, 0, 0.69, 0.92, 0.81, 0, 2500},
    {0, -0.0184, 0, 0.6624, 0.874, 0.78, 0, -1500},
    {0.22, 0, 0, 0.11, 0.31, 0.22, -18, -100},
    {-0.22, 0, 0, 0.16, 0.41, 0.28, 18, -100},
    {0, 0.35, -0.15, 0.21, 0.25, 0.41, 0, 80},
    {0, 0.1, 0.25, 0.046, 0.046, 0.05, 0, 80},
    {0, -0.1, 0.25, 0.046, 0.046, 0.05, 0, 80},
    {-0.08, -0.605, 0, 0.046, 0.023, 0.05, 0, 80},
    {0, -0.606, 0, 0.023, 0.023, 0.02, 0, 80},
    {0.06, -0.605, 0, 0.023, 0.046, 0.02, 0, 80},
};

// Fraction of a voxel of size h (normalized units) inside the ellipsoid, from an approximate
// signed distance: smooth edges give the renderer clean gradients.
double Coverage(const Ellipsoid& e, double x, double y, double z, double h) {
  const double phi = e.phi_deg * kPi / 180.0;
  const double cx = x - e.x0, cy = y - e.y0, cz = z - e.z0;
  const double rx = cx * std::cos(phi) + cy * std::sin(phi);
  const double ry = -cx * std::sin(phi) + cy * std::cos(phi);
  const double r = std::sqrt((rx / e.a) * (rx / e.a) + (ry / e.b) * (ry / e.b) + (cz / e.c) * (cz / e.c));
  const double sd = (r - 1.0) * std::min({e.a, e.b, e.c});
  return std::clamp(0.5 - sd / h, 0.0, 1.0);
}

struct Sphere {
  double x0, y0, z0, r, add;
};
constexpr Sphere kSpheres[] = {
    {0, 0, 0, 0.70, 1000},   {0, 0, 0, 0.30, 1000},    {0.1, 0.1, 0.1, 0.1, 1000},
    {0.8, 0.8, 0.8, 0.12, 3000}, {-0.8, 0.8, -0.8, 0.12, 2000}, {0.8, -0.8, -0.8, 0.12, 2500},
};

double MarschnerLobb(double x, double y, double z) {
  const double fm = 6.0, alpha = 0.25;
  const double r = std::sqrt(x * x + y * y);
  const double pr = std::cos(2 * kPi * fm * std::cos(kPi * r / 2));
  return (1 - std::sin(kPi * z / 2) + alpha * (1 + pr)) / (2 * (1 + alpha));
}

}  // namespace

bool ParsePhantomKind(std::string_view text, PhantomKind* kind) {
  if (text == "shepp-logan") *kind = PhantomKind::kSheppLogan;
  else if (text == "marschner-lobb") *kind = PhantomKind::kMarschnerLobb;
  else if (text == "spheres") *kind = PhantomKind::kSpheres;
  else return false;
  return true;
}

Result<Volume> MakePhantom(PhantomKind kind, const Dims& dims, ScalarType type) {
  auto made = MakeVolume(type, dims, {1, 1, 1}, "phantom --size");
  if (!made.ok()) return made.status();
  Volume& v = made.value();
  const double h = 2.0 / static_cast<double>(std::max({dims[0], dims[1], dims[2]}));
  // Natural units: shepp-logan and spheres 0..3000, marschner-lobb 0..1.
  const double natural_max = kind == PhantomKind::kMarschnerLobb ? 1.0 : 3000.0;
  double scale = 1.0;
  if (type == ScalarType::kU8) scale = 255.0 / natural_max;
  if (type == ScalarType::kU16 && kind == PhantomKind::kMarschnerLobb) scale = 65535.0;
  if (type == ScalarType::kI16 && kind == PhantomKind::kMarschnerLobb) scale = 32767.0;
  uint64_t i = 0;
  for (int64_t k = 0; k < dims[2]; ++k) {
    const double z = (2.0 * k + 1.0) / dims[2] - 1.0;
    for (int64_t j = 0; j < dims[1]; ++j) {
      // Rows run from anterior (top of the 2D phantom, +y) down.
      const double y = 1.0 - (2.0 * j + 1.0) / dims[1];
      for (int64_t ii = 0; ii < dims[0]; ++ii, ++i) {
        const double x = (2.0 * ii + 1.0) / dims[0] - 1.0;
        double value = 0;
        switch (kind) {
          case PhantomKind::kSheppLogan:
            for (const auto& e : kShepp) {
              // Cheap bounding test before the exact coverage.
              if (std::fabs(x - e.x0) > std::max(e.a, e.b) + h || std::fabs(y - e.y0) > std::max(e.a, e.b) + h ||
                  std::fabs(z - e.z0) > e.c + h) continue;
              value += e.add * Coverage(e, x, y, z, h);
            }
            break;
          case PhantomKind::kSpheres:
            for (const auto& s : kSpheres) {
              const double d = std::sqrt((x - s.x0) * (x - s.x0) + (y - s.y0) * (y - s.y0) + (z - s.z0) * (z - s.z0));
              value += s.add * std::clamp(0.5 - (d - s.r) / h, 0.0, 1.0);
            }
            break;
          case PhantomKind::kMarschnerLobb:
            value = MarschnerLobb(x, y, z);
            break;
        }
        value = std::max(0.0, value) * scale;
        switch (type) {
          case ScalarType::kU8: v.data[i] = static_cast<uint8_t>(std::min(255.0, std::round(value))); break;
          case ScalarType::kU16: v.as<uint16_t>()[i] = static_cast<uint16_t>(std::min(65535.0, std::round(value))); break;
          case ScalarType::kI16: v.as<int16_t>()[i] = static_cast<int16_t>(std::min(32767.0, std::round(value))); break;
          case ScalarType::kF32: v.as<float>()[i] = static_cast<float>(value); break;
        }
      }
    }
  }
  return made;
}

}  // namespace shastra
