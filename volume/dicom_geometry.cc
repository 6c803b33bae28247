#include "volume/dicom_geometry.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstddef>
#include <limits>
#include <type_traits>

namespace shastra::dicom {
namespace {

// Calls f(T{}) with the C++ type of `type`.
template <typename F>
void WithScalar(ScalarType type, F&& f) {
  switch (type) {
    case ScalarType::kU8: return f(uint8_t{});
    case ScalarType::kU16: return f(uint16_t{});
    case ScalarType::kI16: return f(int16_t{});
    case ScalarType::kF32: return f(float{});
  }
}

template <typename T>
T Rounded(double v) {
  if constexpr (std::is_floating_point_v<T>) {
    return static_cast<T>(v);
  } else {
    v = std::nearbyint(v);
    v = std::clamp(v, static_cast<double>(std::numeric_limits<T>::min()), static_cast<double>(std::numeric_limits<T>::max()));
    return static_cast<T>(v);
  }
}

}  // namespace

// At most kMaxInflated bytes and 1000 times the stream: a small file cannot claim gigabytes.
Result<std::vector<uint8_t>> Inflate(const std::string& path, const std::vector<uint8_t>& bytes, uint64_t offset) {
  if (offset > bytes.size()) return Corrupt(path + ": the deflated data set starts past the end of the file");
  const uint64_t limit = std::min<uint64_t>(kMaxInflated, 1000 * std::max<uint64_t>(1, bytes.size() - offset));
  std::vector<uint8_t> out(bytes.begin(), bytes.begin() + static_cast<std::ptrdiff_t>(offset));
  z_stream z{};
  if (inflateInit2(&z, -MAX_WBITS) != Z_OK) return Internal(path + ": zlib could not start");
  z.next_in = const_cast<Bytef*>(bytes.data() + offset);
  z.avail_in = static_cast<uInt>(bytes.size() - offset);
  int rc = Z_OK;
  std::vector<uint8_t> chunk(1 << 16);
  while (rc != Z_STREAM_END) {
    z.next_out = chunk.data();
    z.avail_out = static_cast<uInt>(chunk.size());
    rc = inflate(&z, Z_NO_FLUSH);
    if (rc != Z_OK && rc != Z_STREAM_END) {
      inflateEnd(&z);
      return Corrupt(path + ": the deflated data set is damaged (zlib: " + (z.msg ? z.msg : "no detail") +
                     "); copy or export it again");
    }
    out.insert(out.end(), chunk.data(), chunk.data() + (chunk.size() - z.avail_out));
    if (out.size() - offset > limit) {
      inflateEnd(&z);
      return TooLarge(path + ": the deflated data set inflates past " + std::to_string(limit >> 20) +
                      " MiB; it is not a slice");
    }
    if (rc == Z_OK && z.avail_in == 0 && z.avail_out != 0) {
      inflateEnd(&z);
      return Corrupt(path + ": the deflated data set ends early; the file is truncated");
    }
  }
  inflateEnd(&z);
  return out;
}

std::vector<std::array<double, 2>> InPlaneOffsets(const std::array<double, 6>& iop, const std::vector<Vec3d>& ipp,
                                                  double row_spacing, double col_spacing, double* degrees) {
  const Vec3d row{iop[0], iop[1], iop[2]}, col{iop[3], iop[4], iop[5]};
  const Vec3d n{iop[1] * iop[5] - iop[2] * iop[4], iop[2] * iop[3] - iop[0] * iop[5], iop[0] * iop[4] - iop[1] * iop[3]};
  std::vector<std::array<double, 2>> out;
  double worst = 0, worst_mm = 0, depth = 0;
  for (const Vec3d& p : ipp) {
    const Vec3d d{p[0] - ipp[0][0], p[1] - ipp[0][1], p[2] - ipp[0][2]};
    const double along = d[0] * n[0] + d[1] * n[1] + d[2] * n[2];
    const Vec3d o{d[0] - along * n[0], d[1] - along * n[1], d[2] - along * n[2]};
    const double x = (o[0] * row[0] + o[1] * row[1] + o[2] * row[2]) / col_spacing;
    const double y = (o[0] * col[0] + o[1] * col[1] + o[2] * col[2]) / row_spacing;
    out.push_back({x, y});
    depth = along;
    if (std::hypot(x, y) > worst) {
      worst = std::hypot(x, y);
      worst_mm = std::sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]);
    }
  }
  *degrees = depth > 0 ? std::atan2(worst_mm, depth) * 180 / M_PI : 0;
  if (worst <= 0.05) out.clear();
  return out;
}

// Shifts each slice back onto the stack's normal line by its in-plane offset (bilinear; outside
// the slice: the volume's lowest value, air).
void Unshear(Volume* v, const std::vector<std::array<double, 2>>& offsets) {
  const int64_t nx = v->dims[0], ny = v->dims[1];
  WithScalar(v->type, [&](auto zero) {
    using T = decltype(zero);
    T* data = v->as<T>();
    T lowest = data[0];
    for (uint64_t i = 0; i < v->voxel_count(); ++i) lowest = std::min(lowest, data[i]);
    std::vector<T> slice(static_cast<size_t>(nx * ny));
    for (int64_t z = 0; z < v->dims[2]; ++z) {
      T* plane = data + z * nx * ny;
      std::copy(plane, plane + nx * ny, slice.begin());
      const double sx = offsets[static_cast<size_t>(z)][0], sy = offsets[static_cast<size_t>(z)][1];
      auto at = [&](int64_t x, int64_t y) -> double {
        return x < 0 || y < 0 || x >= nx || y >= ny ? static_cast<double>(lowest) : static_cast<double>(slice[y * nx + x]);
      };
      for (int64_t y = 0; y < ny; ++y) {
        for (int64_t x = 0; x < nx; ++x) {
          // Output (x, y) lies at (x - sx, y - sy) of the tilted slice.
          const double fx = x - sx, fy = y - sy;
          const int64_t x0 = static_cast<int64_t>(std::floor(fx)), y0 = static_cast<int64_t>(std::floor(fy));
          const double tx = fx - x0, ty = fy - y0;
          const double value = (1 - ty) * ((1 - tx) * at(x0, y0) + tx * at(x0 + 1, y0)) +
                               ty * ((1 - tx) * at(x0, y0 + 1) + tx * at(x0 + 1, y0 + 1));
          plane[y * nx + x] = Rounded<T>(value);
        }
      }
    }
  });
}

// The slices (at `keys` mm along the normal, ascending) interpolated linearly onto planes `step`
// apart from the first.
Result<Volume> ResampleEven(const std::string& dir, const Volume& v, const std::vector<double>& keys, double step) {
  const int64_t depth = static_cast<int64_t>(std::floor((keys.back() - keys.front()) / step + 0.5)) + 1;
  Vec3d spacing = v.spacing;
  spacing[2] = step;
  auto out = MakeVolume(v.type, {v.dims[0], v.dims[1], depth}, spacing, dir + ": DICOM series resampled");
  if (!out.ok()) return out.status();
  out->origin = v.origin;
  const uint64_t plane = static_cast<uint64_t>(v.dims[0]) * v.dims[1];
  WithScalar(v.type, [&](auto zero) {
    using T = decltype(zero);
    const T* in = v.as<T>();
    T* o = out->as<T>();
    size_t i = 0;
    for (int64_t j = 0; j < depth; ++j) {
      const double p = std::min(keys.front() + j * step, keys.back());
      while (i + 2 < keys.size() && keys[i + 1] < p) ++i;
      const double gap = keys[i + 1] - keys[i];
      const double t = gap > 0 ? std::clamp((p - keys[i]) / gap, 0.0, 1.0) : 0;
      const T* a = in + i * plane;
      const T* b = in + (i + 1) * plane;
      T* dst = o + j * plane;
      for (uint64_t k = 0; k < plane; ++k) dst[k] = Rounded<T>((1 - t) * a[k] + t * b[k]);
    }
  });
  return out;
}

// MONOCHROME1 stores the lowest value as white: turned around (lo + hi - v) so that, as in
// MONOCHROME2, a higher value is brighter and denser.
void Invert(Volume* v) {
  WithScalar(v->type, [&](auto zero) {
    using T = decltype(zero);
    T* data = v->as<T>();
    const uint64_t n = v->voxel_count();
    if (n == 0) return;
    const auto [lo, hi] = std::minmax_element(data, data + n);
    const double sum = static_cast<double>(*lo) + static_cast<double>(*hi);
    for (uint64_t i = 0; i < n; ++i) data[i] = Rounded<T>(sum - static_cast<double>(data[i]));
  });
}

}  // namespace shastra::dicom
