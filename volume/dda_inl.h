// Inline definition of TraverseVoxels (declared in volume/render.h). Included only from there.
#ifndef SHASTRA_VOLUME_DDA_INL_H_
#define SHASTRA_VOLUME_DDA_INL_H_

#include <algorithm>
#include <cmath>
#include <limits>

namespace shastra {

template <typename Visit>
void TraverseVoxels(const Ray& ray, const Dims& dims, Visit&& visit) {
  if (!(ray.t1 > ray.t0)) return;
  int64_t idx[3];
  int step[3];
  double inv[3], tmax[3];
  const double t_start = ray.t0;
  for (int a = 0; a < 3; ++a) {
    const double p = ray.origin[a] + t_start * ray.dir[a];
    idx[a] = std::clamp<int64_t>(static_cast<int64_t>(std::floor(p + 0.5)), 0, dims[a] - 1);
    if (ray.dir[a] > 0) {
      step[a] = 1;
      inv[a] = 1.0 / ray.dir[a];
    } else if (ray.dir[a] < 0) {
      step[a] = -1;
      inv[a] = 1.0 / ray.dir[a];
    } else {
      step[a] = 0;
      inv[a] = 0;
    }
    // Boundaries are recomputed from the origin at every step, so no error accumulates.
    tmax[a] = step[a] == 0 ? std::numeric_limits<double>::infinity()
                           : ((static_cast<double>(idx[a]) + 0.5 * step[a]) - ray.origin[a]) * inv[a];
  }
  double t = t_start;
  while (true) {
    int a = tmax[0] < tmax[1] ? (tmax[0] < tmax[2] ? 0 : 2) : (tmax[1] < tmax[2] ? 1 : 2);
    const double t_exit = std::min(tmax[a], ray.t1);
    if (t_exit > t && !visit(idx[0], idx[1], idx[2], t, t_exit)) return;
    if (tmax[a] >= ray.t1) return;
    idx[a] += step[a];
    if (idx[a] < 0 || idx[a] >= dims[a]) return;
    t = std::max(t, tmax[a]);
    tmax[a] = ((static_cast<double>(idx[a]) + 0.5 * step[a]) - ray.origin[a]) * inv[a];
  }
}

// The DDA of TraverseVoxels, where visit(x, y, z, t_enter, t_exit) returns what to do next:
// a negative value stops; a value <= t_exit goes on to the next voxel; a larger value t leaps:
// the walk resumes at the voxel holding the ray's point at t (the caller promises that nothing
// before t matters). The voxels after a leap, and their entry and exit distances, are exactly
// those of the walk without it, because the walk's state is a function of the voxel alone.
template <typename Visit>
void TraverseVoxelsLeaping(const Ray& ray, const Dims& dims, Visit&& visit) {
  if (!(ray.t1 > ray.t0)) return;
  int64_t idx[3];
  int step[3];
  double inv[3], tmax[3];
  for (int a = 0; a < 3; ++a) {
    step[a] = ray.dir[a] > 0 ? 1 : ray.dir[a] < 0 ? -1 : 0;
    inv[a] = step[a] != 0 ? 1.0 / ray.dir[a] : 0;
  }
  auto seed = [&](double t) {
    for (int a = 0; a < 3; ++a) {
      const double p = ray.origin[a] + t * ray.dir[a];
      idx[a] = std::clamp<int64_t>(static_cast<int64_t>(std::floor(p + 0.5)), 0, dims[a] - 1);
      tmax[a] = step[a] == 0 ? std::numeric_limits<double>::infinity()
                             : ((static_cast<double>(idx[a]) + 0.5 * step[a]) - ray.origin[a]) * inv[a];
    }
  };
  // Where the walk enters voxel idx: the last of its entry planes the ray crosses.
  auto entry = [&]() {
    double t = ray.t0;
    for (int a = 0; a < 3; ++a) {
      if (step[a] != 0) t = std::max(t, ((static_cast<double>(idx[a]) - 0.5 * step[a]) - ray.origin[a]) * inv[a]);
    }
    return t;
  };
  seed(ray.t0);
  double t = ray.t0;
  while (true) {
    int a = tmax[0] < tmax[1] ? (tmax[0] < tmax[2] ? 0 : 2) : (tmax[1] < tmax[2] ? 1 : 2);
    const double t_exit = std::min(tmax[a], ray.t1);
    if (t_exit > t) {
      const double next = visit(idx[0], idx[1], idx[2], t, t_exit);
      if (next < 0) return;
      if (next > t_exit) {
        if (next >= ray.t1) return;
        seed(next);
        t = std::max(t_exit, entry());
        continue;
      }
    }
    if (tmax[a] >= ray.t1) return;
    idx[a] += step[a];
    if (idx[a] < 0 || idx[a] >= dims[a]) return;
    t = std::max(t, tmax[a]);
    tmax[a] = ((static_cast<double>(idx[a]) + 0.5 * step[a]) - ray.origin[a]) * inv[a];
  }
}

}  // namespace shastra

#endif  // SHASTRA_VOLUME_DDA_INL_H_
