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

}  // namespace shastra

#endif  // SHASTRA_VOLUME_DDA_INL_H_
