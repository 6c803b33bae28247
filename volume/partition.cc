#include "volume/partition.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "base/parallel.h"

namespace shastra {

namespace {

struct HalfSpace {
  Vec3 a;    // a . p <= b
  double b;
};


// The four half-spaces bounding the rays of `cell` (a hair wider than its pixel centres).
std::array<HalfSpace, 4> Frustum(const ViewGeometry& geo, const Rect& cell) {
  const double m = 1e-3;
  const double u0 = cell.x + 0.5 - m, u1 = cell.x + cell.w - 0.5 + m;
  const double v0 = cell.y + 0.5 - m, v1 = cell.y + cell.h - 0.5 + m;
  const Ray c[4] = {geo.ImageRay(u0, v0), geo.ImageRay(u1, v0), geo.ImageRay(u1, v1), geo.ImageRay(u0, v1)};
  const Ray centre = geo.ImageRay(0.5 * (u0 + u1), 0.5 * (v0 + v1));
  std::array<HalfSpace, 4> out;
  for (int i = 0; i < 4; ++i) {
    const Ray& p = c[i];
    const Ray& q = c[(i + 1) % 4];
    Vec3 edge{q.origin[0] - p.origin[0], q.origin[1] - p.origin[1], q.origin[2] - p.origin[2]};
    // Perspective: the plane through the eye spanned by the two corner directions; orthographic
    // (shared direction): the plane spanned by the direction and the edge between the origins.
    Vec3 n = Dot(edge, edge) < 1e-18 ? Cross(p.dir, q.dir) : Cross(p.dir, edge);
    const double len = std::sqrt(Dot(n, n));
    for (auto& x : n) x /= len > 0 ? len : 1;
    // Orient the normal towards the cell's centre ray.
    Vec3 probe{centre.origin[0] + 10 * centre.dir[0] - p.origin[0], centre.origin[1] + 10 * centre.dir[1] - p.origin[1],
               centre.origin[2] + 10 * centre.dir[2] - p.origin[2]};
    if (Dot(n, probe) < 0) for (auto& x : n) x = -x;
    // n . (x - p.origin) >= 0  <=>  -n . x <= -n . p.origin
    out[i].a = {-n[0], -n[1], -n[2]};
    out[i].b = -Dot(n, p.origin);
  }
  return out;
}


// The x/y bounding box of { p : every constraint holds } for the frustum and box constraints
// `fixed` and a slab zlo <= z <= zhi, slab after slab, by enumerating the vertices of the
// polytope (intersections of three constraint planes that satisfy all constraints). What does
// not depend on the slab is computed once: the vertices of three fixed planes and whether they
// satisfy the fixed constraints, and the cross products with the z planes.
class SlabBounds {
 public:
  explicit SlabBounds(const std::vector<HalfSpace>& fixed) : fixed_(fixed) {
    const size_t n = fixed_.size();
    for (size_t i = 0; i < n; ++i)
      for (size_t j = i + 1; j < n; ++j) {
        for (size_t k = j + 1; k < n; ++k) {
          Vertex v;
          if (!Solve(fixed_[i], fixed_[j], fixed_[k], &v.p)) continue;
          if (Inside(v.p, fixed_.data(), n)) fixed_vertices_.push_back(v.p);
        }
        // The two z planes come after the fixed ones: (i, j, z-) and (i, j, z+).
        for (int side = 0; side < 2; ++side) {
          const Vec3 c = {0, 0, side == 0 ? -1.0 : 1.0};
          Pair q;
          q.i = i, q.j = j, q.side = side;
          const Vec3 &a = fixed_[i].a, &b = fixed_[j].a;
          q.bc = Cross(b, c);
          q.det = Dot(a, q.bc);
          if (std::fabs(q.det) < 1e-12) continue;
          q.ca = Cross(c, a), q.ab = Cross(a, b);
          Reach(&q);
          pairs_.push_back(q);
        }
      }
  }

  bool Bound(double zlo, double zhi, double* xmin, double* xmax, double* ymin, double* ymax) const {
    bool any = false;
    Visit(zlo, zhi, [&](const Vec3& p) {
      if (!any) {
        *xmin = *xmax = p[0], *ymin = *ymax = p[1];
        any = true;
      } else {
        *xmin = std::min(*xmin, p[0]), *xmax = std::max(*xmax, p[0]);
        *ymin = std::min(*ymin, p[1]), *ymax = std::max(*ymax, p[1]);
      }
    });
    return any;
  }

  // The z extent of the vertices within the slab zlo <= z <= zhi (false: none).
  bool ZRange(double zlo, double zhi, double* zmin, double* zmax) const {
    bool any = false;
    Visit(zlo, zhi, [&](const Vec3& p) {
      *zmin = any ? std::min(*zmin, p[2]) : p[2];
      *zmax = any ? std::max(*zmax, p[2]) : p[2];
      any = true;
    });
    return any;
  }

 private:
  // Calls fn(p) for every vertex of the polytope within the slab zlo <= z <= zhi.
  template <typename Fn>
  void Visit(double zlo, double zhi, Fn&& fn) const {
    const HalfSpace z[2] = {{{0, 0, -1}, -zlo}, {{0, 0, 1}, zhi}};
    for (const Vec3& p : fixed_vertices_) {
      if (Inside(p, z, 2)) fn(p);
    }
    for (const Pair& q : pairs_) {
      const double bk = z[q.side].b;
      if (bk < q.bk_lo || bk > q.bk_hi) continue;  // the edge meets this z plane outside the fixed constraints
      Vec3 p;
      for (int t = 0; t < 3; ++t) p[t] = (fixed_[q.i].b * q.bc[t] + fixed_[q.j].b * q.ca[t] + bk * q.ab[t]) / q.det;
      if (Inside(p, fixed_.data(), fixed_.size()) && Inside(p, z, 2)) fn(p);
    }
  }
  struct Vertex {
    Vec3 p;
  };
  struct Pair {
    size_t i, j;
    int side;
    Vec3 bc, ca, ab;
    double det;
    // The z plane's b for which the vertex can satisfy the fixed constraints: outside, Bound
    // skips the pair without solving (widened so that rounding never skips a vertex it keeps).
    double bk_lo = -std::numeric_limits<double>::infinity(), bk_hi = std::numeric_limits<double>::infinity();
  };
  // The vertex moves along the edge of planes i and j as the z plane's b does: p = p0 + b d.
  // Each fixed constraint that is not (nearly) parallel to the edge bounds b on one side.
  void Reach(Pair* q) const {
    Vec3 p0, d;
    for (int t = 0; t < 3; ++t) {
      p0[t] = (fixed_[q->i].b * q->bc[t] + fixed_[q->j].b * q->ca[t]) / q->det;
      d[t] = q->ab[t] / q->det;
    }
    const double dlen = std::sqrt(Dot(d, d));
    for (const HalfSpace& h : fixed_) {
      const double sl = Dot(h.a, d);
      if (std::fabs(sl) <= 1e-6 * std::sqrt(Dot(h.a, h.a)) * dlen) continue;  // parallel: no bound taken
      const double c = Dot(h.a, p0) - h.b - 1e-7 * (1 + std::fabs(h.b));
      const double at = -c / sl, margin = 0.5 + 1e-6 * std::fabs(at);
      if (sl > 0) q->bk_hi = std::min(q->bk_hi, at + margin);
      else q->bk_lo = std::max(q->bk_lo, at - margin);
    }
  }
  // The vertex of three planes by Cramer's rule (false when they do not meet in one point):
  // p = (bi (b x c) + bj (c x a) + bk (a x b)) / det.
  static bool Solve(const HalfSpace& hi, const HalfSpace& hj, const HalfSpace& hk, Vec3* p) {
    const Vec3 &a = hi.a, &b = hj.a, &c = hk.a;
    const Vec3 bc = Cross(b, c);
    const double det = Dot(a, bc);
    if (std::fabs(det) < 1e-12) return false;
    const Vec3 ca = Cross(c, a), ab = Cross(a, b);
    for (int t = 0; t < 3; ++t) (*p)[t] = (hi.b * bc[t] + hj.b * ca[t] + hk.b * ab[t]) / det;
    return true;
  }
  static bool Inside(const Vec3& p, const HalfSpace* cs, size_t n) {
    for (size_t i = 0; i < n; ++i) {
      if (Dot(cs[i].a, p) > cs[i].b + 1e-7 * (1 + std::fabs(cs[i].b))) return false;
    }
    return true;
  }
  std::vector<HalfSpace> fixed_;
  std::vector<Vec3> fixed_vertices_;
  std::vector<Pair> pairs_;
};

}  // namespace


uint64_t CellFootprint::voxels() const {
  uint64_t n = 0;
  for (const auto& s : slices) n += s.voxels();
  return n;
}

Dims CellFootprint::box_offset() const {
  Dims o{0, 0, z0};
  bool first = true;
  for (const auto& s : slices) {
    if (s.empty()) continue;
    if (first) o[0] = s.x0, o[1] = s.y0, first = false;
    o[0] = std::min(o[0], s.x0), o[1] = std::min(o[1], s.y0);
  }
  return o;
}

Dims CellFootprint::box_dims() const {
  const Dims o = box_offset();
  Dims hi{o[0], o[1], z1};
  for (const auto& s : slices) {
    if (s.empty()) continue;
    hi[0] = std::max(hi[0], s.x1), hi[1] = std::max(hi[1], s.y1);
  }
  return {hi[0] - o[0], hi[1] - o[1], z1 - z0};
}

int StencilRadius(const RenderSettings& settings) { return settings.shading == Shading::kGradient ? 2 : 1; }

CellFootprint ComputeFootprint(const ViewGeometry& geo, const Dims& dims, const Rect& cell, int stencil) {
  const auto frustum = Frustum(geo, cell);
  std::vector<HalfSpace> fixed(frustum.begin(), frustum.end());
  fixed.push_back({{-1, 0, 0}, 0.5});
  fixed.push_back({{1, 0, 0}, dims[0] - 0.5});
  fixed.push_back({{0, -1, 0}, 0.5});
  fixed.push_back({{0, 1, 0}, dims[1] - 0.5});
  const SlabBounds bounds(fixed);
  CellFootprint fp;
  std::vector<SliceRect> all(static_cast<size_t>(dims[2]));
  int64_t first = -1, last = -1;
  // The cell's rays meet the volume's z extent between zmin and zmax: slices whose slab lies
  // more than half a voxel beyond need no vertex search (a tall volume seen from the side: most
  // of them), those within get it as before.
  double zmin = 0, zmax = 0;
  if (!bounds.ZRange(-0.5, dims[2] - 0.5, &zmin, &zmax)) return fp;
  for (int64_t k = 0; k < dims[2]; ++k) {
    // Sample positions whose (clamped) stencil reads slice k: z within `stencil` of k, and any z
    // beyond the volume's edge when k is within reach of that edge.
    const double zlo = k - stencil <= 0 ? -0.5 : static_cast<double>(k - stencil);
    const double zhi = k + stencil >= dims[2] - 1 ? dims[2] - 0.5 : static_cast<double>(k + stencil);
    if (zhi < zmin - 0.5 || zlo > zmax + 0.5) continue;
    double xmin, xmax, ymin, ymax;
    if (!bounds.Bound(zlo, zhi, &xmin, &xmax, &ymin, &ymax)) continue;
    SliceRect r;
    r.x0 = std::clamp<int64_t>(static_cast<int64_t>(std::floor(xmin)) - (stencil - 1), 0, dims[0]);
    r.x1 = std::clamp<int64_t>(static_cast<int64_t>(std::floor(xmax)) + stencil + 1, 0, dims[0]);
    r.y0 = std::clamp<int64_t>(static_cast<int64_t>(std::floor(ymin)) - (stencil - 1), 0, dims[1]);
    r.y1 = std::clamp<int64_t>(static_cast<int64_t>(std::floor(ymax)) + stencil + 1, 0, dims[1]);
    if (r.empty()) continue;
    all[static_cast<size_t>(k)] = r;
    if (first < 0) first = k;
    last = k;
  }
  if (first < 0) return fp;
  fp.z0 = first;
  fp.z1 = last + 1;
  fp.slices.assign(all.begin() + first, all.begin() + last + 1);
  return fp;
}

std::vector<Rect> PartitionEqual(int width, int height, int cell) {
  std::vector<Rect> out;
  cell = std::max(1, cell);
  for (int y = 0; y < height; y += cell)
    for (int x = 0; x < width; x += cell) out.push_back({x, y, std::min(cell, width - x), std::min(cell, height - y)});
  return out;
}

std::vector<Rect> PartitionAdaptive(const ViewGeometry& geo, const Dims& dims, ScalarType type, int width, int height,
                                    int stencil, const AdaptiveBounds& bounds, std::vector<CellFootprint>* footprints) {
  struct Cell {
    Rect rect;
    CellFootprint footprint;
    uint64_t weight = 0;
  };
  const uint64_t vsize = ScalarSize(type);
  auto cell = [&](const Rect& r) {
    Cell c{r, ComputeFootprint(geo, dims, r, stencil), 0};
    c.weight = c.footprint.voxels() * vsize;
    return c;
  };
  // Level by level: the cells still to decide, each with its footprint (a child's is known from
  // its parent's decision); the children of every cell that may split are found together, their
  // footprints on every core (a client's plan holds up every render server while it runs).
  const int threads = std::min(HardwareThreads(), 8);
  std::vector<Cell> level, out;
  level.push_back(cell({0, 0, width, height}));
  while (!level.empty()) {
    std::vector<size_t> parents;  // cells of `level` that may split, in order
    std::vector<Cell> kids;       // their children, four each
    for (size_t i = 0; i < level.size(); ++i) {
      const Cell& c = level[i];
      if (c.weight == 0) continue;  // no ray of this cell meets the volume: nothing to render
      const Rect& r = c.rect;
      const bool can_split = r.w >= 2 * bounds.min_side && r.h >= 2 * bounds.min_side;
      if (c.weight <= bounds.max_bytes || !can_split) continue;
      parents.push_back(i);
      const int hw = r.w / 2, hh = r.h / 2;
      for (const Rect& k : {Rect{r.x, r.y, hw, hh}, Rect{r.x + hw, r.y, r.w - hw, hh}, Rect{r.x, r.y + hh, hw, r.h - hh},
                            Rect{r.x + hw, r.y + hh, r.w - hw, r.h - hh}}) {
        kids.push_back({k, {}, 0});
      }
    }
    ParallelFor(threads, static_cast<int64_t>(kids.size()), [&](int64_t k) {
      Cell& c = kids[static_cast<size_t>(k)];
      c = cell(c.rect);
    });
    std::vector<Cell> next;
    size_t p = 0;
    for (size_t i = 0; i < level.size(); ++i) {
      Cell& c = level[i];
      if (c.weight == 0) continue;
      if (p < parents.size() && parents[p] == i) {
        // The lower bound: do not split into children that would each carry too little to be
        // worth a round trip.
        Cell* four = &kids[4 * p++];
        uint64_t lightest = UINT64_MAX;
        for (int k = 0; k < 4; ++k) {
          if (four[k].weight > 0) lightest = std::min(lightest, four[k].weight);
        }
        if (lightest != UINT64_MAX && lightest >= bounds.min_bytes) {
          for (int k = 0; k < 4; ++k) next.push_back(std::move(four[k]));
          continue;
        }
      }
      out.push_back(std::move(c));
    }
    level = std::move(next);
  }
  std::sort(out.begin(), out.end(),
            [](const Cell& a, const Cell& b) { return a.rect.y != b.rect.y ? a.rect.y < b.rect.y : a.rect.x < b.rect.x; });
  std::vector<Rect> rects;
  if (footprints) footprints->clear();
  for (Cell& c : out) {
    rects.push_back(c.rect);
    if (footprints) footprints->push_back(std::move(c.footprint));
  }
  return rects;
}

}  // namespace shastra
