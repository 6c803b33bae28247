// Isosurfaces: marching cubes and the mesh files (contract in volume/extract.h).
//
// The case table is not typed in: it is derived once from the cube's geometry. For each of the
// 256 inside/outside patterns and each choice on the faces whose corners alternate (joined or
// separated, 6 bits), the contour segments are drawn on each face, oriented so that the inside
// lies to their left seen from outside the cube, and chained into closed loops. The face choice
// is made at run time by the asymptotic decider, a function of the face's four values only, so
// two cubes sharing a face draw the same segments there and the mesh closes.
// Each loop is cut into triangles whose diagonals never join two vertices of one face, so no
// diagonal can coincide with a diagonal of the neighbouring cube (which would give an edge of
// four triangles). Some loops of ambiguous cases (8 to 12 vertices) cannot be cut that way; they
// get a vertex at their centre, owned by the cube alone, and a fan around it.
//
// Vertices are numbered by the cube edge they lie on. The z range of cubes is cut into chunks
// of fixed size (so the output never depends on the thread count); a chunk makes the vertices
// of the edges that start in its own planes and refers to those of the next chunk's first plane
// by position in scan order, which is resolved once all chunks are done.
#include <algorithm>
#include <atomic>
#include <bit>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <system_error>
#include <thread>
#include <unordered_map>

#include "base/parallel.h"
#include "volume/extract.h"
#include "volume/io_internal.h"

namespace shastra {

namespace {

// ---- Cube geometry and the case table ----------------------------------------------------------

// Corner c of a cube is at (c & 1, c >> 1 & 1, c >> 2 & 1). Edge e runs along axis e / 4; bit 0
// of e % 4 is its coordinate along the lower of the two other axes, bit 1 along the higher.
// Face f lies at coordinate f % 2 along axis f / 2.
void OtherAxes(int axis, int* u, int* v) {
  *u = axis == 0 ? 1 : 0;
  *v = axis == 2 ? 1 : 2;
}

int EdgeBetween(int c0, int c1) {
  const int axis = std::countr_zero(static_cast<unsigned>(c0 ^ c1));
  const int lo = std::min(c0, c1);
  int u, v;
  OtherAxes(axis, &u, &v);
  return axis * 4 + (lo >> u & 1) + 2 * (lo >> v & 1);
}

struct CubeGeometry {
  int face_corners[6][4];  // in cyclic order around the face
  int face_edges[6][4];    // face_edges[f][k] joins face_corners[f][k] and face_corners[f][k + 1]
  int edge_faces[12][2];
  int edge_start[12];      // the corner at coordinate 0 along the edge
  double edge_mid[12][3];
};

CubeGeometry MakeGeometry() {
  CubeGeometry g;
  for (int f = 0; f < 6; ++f) {
    const int axis = f / 2, side = f % 2;
    int u, v;
    OtherAxes(axis, &u, &v);
    const int uv[4][2] = {{0, 0}, {1, 0}, {1, 1}, {0, 1}};
    for (int k = 0; k < 4; ++k) g.face_corners[f][k] = side << axis | uv[k][0] << u | uv[k][1] << v;
    for (int k = 0; k < 4; ++k) g.face_edges[f][k] = EdgeBetween(g.face_corners[f][k], g.face_corners[f][(k + 1) % 4]);
  }
  for (int e = 0; e < 12; ++e) {
    const int axis = e / 4;
    int u, v;
    OtherAxes(axis, &u, &v);
    const int bu = e & 1, bv = e >> 1 & 1;
    g.edge_faces[e][0] = u * 2 + bu;
    g.edge_faces[e][1] = v * 2 + bv;
    g.edge_start[e] = bu << u | bv << v;
    g.edge_mid[e][axis] = 0.5;
    g.edge_mid[e][u] = bu;
    g.edge_mid[e][v] = bv;
  }
  return g;
}

const CubeGeometry& Geometry() {
  static const CubeGeometry g = MakeGeometry();
  return g;
}

bool ShareFace(int e1, int e2) {
  const auto& g = Geometry();
  for (int a : g.edge_faces[e1]) {
    for (int b : g.edge_faces[e2]) {
      if (a == b) return true;
    }
  }
  return false;
}

struct CaseTable {
  // Entry (case << 6 | face_bits): bit c of case says corner c is inside; bit f of face_bits
  // says that face f's inside corners are joined across it (only set for ambiguous faces).
  // Triangles are three codes each: 0..11 the vertex on that cube edge, 12 + j the centre vertex
  // of the entry's j-th listed loop.
  std::vector<uint8_t> codes;
  std::vector<uint32_t> first;       // 256 * 64 + 1 offsets into codes
  std::vector<uint8_t> loops;        // per entry: each listed loop as its length, then its edges
  std::vector<uint32_t> first_loop;  // 256 * 64 + 1 offsets into loops
  std::array<uint8_t, 256> ambiguous{};  // faces (bit f) whose corners alternate inside/outside
};

constexpr int kCentreCode = 12;

// Cuts the loop (cube edges in contour order) into triangles whose diagonals never join two
// vertices of one cube face, keeping the loop's orientation: a fan from one apex when one will
// do, else any such triangulation (interval dynamic programming; loops have at most 12 vertices).
// False when there is none.
bool Triangulate(const int* loop, int m, std::vector<uint8_t>* out) {
  auto clean = [&](int i, int j) { return j - i == 1 || (i == 0 && j == m - 1) || !ShareFace(loop[i], loop[j]); };
  auto emit = [&](int a, int b, int c) {
    for (int k : {a, b, c}) out->push_back(static_cast<uint8_t>(loop[k]));
  };
  for (int a = 0; a < m; ++a) {
    bool fan = true;
    for (int i = 2; i <= m - 2; ++i) fan = fan && !ShareFace(loop[a], loop[(a + i) % m]);
    if (!fan) continue;
    for (int i = 1; i + 1 < m; ++i) emit(a, (a + i) % m, (a + i + 1) % m);
    return true;
  }
  // split[i][j]: the apex k of the triangle on chord (i, j) of the sub-polygon i..j, or -1.
  int split[12][12];
  for (int len = 1; len < m; ++len) {
    for (int i = 0; i + len < m; ++i) {
      const int j = i + len;
      split[i][j] = len == 1 ? i : -1;
      for (int k = i + 1; k < j && split[i][j] < 0 && len > 1; ++k) {
        if (clean(i, k) && clean(k, j) && split[i][k] >= 0 && split[k][j] >= 0) split[i][j] = k;
      }
    }
  }
  if (split[0][m - 1] < 0) return false;
  int stack[24][2], top = 0;
  stack[top][0] = 0, stack[top++][1] = m - 1;
  while (top > 0) {
    --top;
    const int i = stack[top][0], j = stack[top][1];
    if (j - i < 2) continue;
    const int k = split[i][j];
    emit(i, k, j);
    stack[top][0] = i, stack[top++][1] = k;
    stack[top][0] = k, stack[top++][1] = j;
  }
  return true;
}

// Appends the triangles of one (case, face choice) to the table.
void AppendCase(int cs, int face_bits, CaseTable* t) {
  const auto& g = Geometry();
  auto inside = [cs](int corner) { return (cs >> corner & 1) != 0; };
  int next[12];
  std::fill(std::begin(next), std::end(next), -1);
  for (int f = 0; f < 6; ++f) {
    const int axis = f / 2;
    double n[3] = {0, 0, 0};
    n[axis] = f % 2 ? 1 : -1;  // outward
    const int* fc = g.face_corners[f];
    const int* fe = g.face_edges[f];
    struct Segment {
      int p, q, ref_corner;
      bool ref_inside;
    };
    Segment segs[2];
    int count = 0;
    int changes = 0;
    for (int k = 0; k < 4; ++k) changes += inside(fc[k]) != inside(fc[(k + 1) % 4]);
    if (changes == 2) {
      int crossing[2], m = 0, ref = -1;
      for (int k = 0; k < 4; ++k) {
        if (inside(fc[k]) != inside(fc[(k + 1) % 4])) crossing[m++] = fe[k];
        if (inside(fc[k])) ref = fc[k];
      }
      segs[count++] = {crossing[0], crossing[1], ref, true};
    } else if (changes == 4) {
      const bool joined = (face_bits >> f & 1) != 0;
      for (int k = 0; k < 4; ++k) {
        // Joined: the segments cut off the outside corners; separated: the inside ones.
        if (inside(fc[k]) == joined) continue;
        segs[count++] = {fe[(k + 3) % 4], fe[k], fc[k], inside(fc[k])};
      }
    }
    for (int i = 0; i < count; ++i) {
      Segment s = segs[i];
      const double* a = g.edge_mid[s.p];
      const double* b = g.edge_mid[s.q];
      const double d[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
      const double side[3] = {d[1] * n[2] - d[2] * n[1], d[2] * n[0] - d[0] * n[2], d[0] * n[1] - d[1] * n[0]};
      double toward = 0;
      for (int j = 0; j < 3; ++j) toward += side[j] * (((s.ref_corner >> j) & 1) - a[j]);
      // d × n must point into the inside part of the face.
      if ((toward > 0) != s.ref_inside) std::swap(s.p, s.q);
      next[s.p] = s.q;
    }
  }
  bool used[12] = {};
  int centres = 0;
  for (int start = 0; start < 12; ++start) {
    if (next[start] < 0 || used[start]) continue;
    int loop[12], m = 0;
    for (int e = start; !used[e]; e = next[e]) {
      used[e] = true;
      loop[m++] = e;
    }
    if (Triangulate(loop, m, &t->codes)) continue;
    // Every cut would join two vertices of one face (the tunnel-like loops of some ambiguous
    // cases): fan around a vertex at the loop's centre, which belongs to this cube alone.
    t->loops.push_back(static_cast<uint8_t>(m));
    t->loops.insert(t->loops.end(), loop, loop + m);
    for (int i = 0; i < m; ++i) {
      t->codes.push_back(static_cast<uint8_t>(kCentreCode + centres));
      t->codes.push_back(static_cast<uint8_t>(loop[i]));
      t->codes.push_back(static_cast<uint8_t>(loop[(i + 1) % m]));
    }
    ++centres;
  }
}

CaseTable BuildTable() {
  const auto& g = Geometry();
  CaseTable t;
  t.first.reserve(256 * 64 + 1);
  t.first_loop.reserve(256 * 64 + 1);
  for (int cs = 0; cs < 256; ++cs) {
    for (int f = 0; f < 6; ++f) {
      int changes = 0;
      for (int k = 0; k < 4; ++k) {
        changes += (cs >> g.face_corners[f][k] & 1) != (cs >> g.face_corners[f][(k + 1) % 4] & 1);
      }
      if (changes == 4) t.ambiguous[cs] |= static_cast<uint8_t>(1 << f);
    }
    for (int bits = 0; bits < 64; ++bits) {
      t.first.push_back(static_cast<uint32_t>(t.codes.size()));
      t.first_loop.push_back(static_cast<uint32_t>(t.loops.size()));
      if ((bits & ~t.ambiguous[cs]) != 0) continue;  // never looked up
      AppendCase(cs, bits, &t);
    }
  }
  t.first.push_back(static_cast<uint32_t>(t.codes.size()));
  t.first_loop.push_back(static_cast<uint32_t>(t.loops.size()));
  return t;
}

const CaseTable& Table() {
  static const CaseTable t = BuildTable();
  return t;
}

// ---- Extraction --------------------------------------------------------------------------------

constexpr int64_t kLayersPerChunk = 2;
// Index of the k-th vertex on the chunk's top plane, which the next chunk makes.
constexpr uint32_t kTopFlag = 0x80000000u;

struct ChunkOutput {
  std::vector<float> positions, normals;
  std::vector<uint32_t> indices;
  uint32_t bottom_count = 0;  // the first vertices: the bottom plane's x and y edges, scan order
  uint32_t top_count = 0;     // top-plane vertices referred to with kTopFlag
  bool overflow = false;
};

// Per-thread scratch: vertex numbers of the edges of two planes and of the layer between them,
// and which voxels of the two planes are inside.
struct Scratch {
  std::vector<uint32_t> x0, y0, x1, y1, z;
  std::vector<uint8_t> in0, in1;
};

template <typename T>
class Extractor {
 public:
  Extractor(const Volume& v, double iso)
      : data_(v.as<T>()), nx_(v.dims[0]), ny_(v.dims[1]), nz_(v.dims[2]), iso_(iso), s_(v.spacing) {}

  void Run(int64_t z0, int64_t z1, Scratch* sc, ChunkOutput* out) const {
    const size_t plane = static_cast<size_t>(nx_ * ny_);
    sc->x0.resize(plane), sc->y0.resize(plane), sc->x1.resize(plane), sc->y1.resize(plane), sc->z.resize(plane);
    uint32_t* bx = sc->x0.data();
    uint32_t* by = sc->y0.data();
    uint32_t* tx = sc->x1.data();
    uint32_t* ty = sc->y1.data();
    uint32_t* iz = sc->z.data();
    sc->in0.resize(plane), sc->in1.resize(plane);
    uint8_t* bin = sc->in0.data();
    uint8_t* tin = sc->in1.data();
    Classify(z0, bin);
    EmitPlane(z0, false, bin, bx, by, out);
    out->bottom_count = static_cast<uint32_t>(out->positions.size() / 3);
    const auto& table = Table();
    const auto& g = Geometry();
    const int64_t sxy = nx_ * ny_;
    int64_t offset[8];
    for (int c = 0; c < 8; ++c) offset[c] = (c & 1) + (c >> 1 & 1) * nx_ + (c >> 2 & 1) * sxy;
    for (int64_t z = z0; z < z1; ++z) {
      Classify(z + 1, tin);
      EmitZ(z, bin, tin, iz, out);
      EmitPlane(z + 1, z + 1 == z1 && z1 != nz_ - 1, tin, tx, ty, out);
      for (int64_t y = 0; y + 1 < ny_; ++y) {
        const T* row = data_ + (z * ny_ + y) * nx_;
        const uint8_t* b0 = bin + y * nx_;
        const uint8_t* b1 = b0 + nx_;
        const uint8_t* t0 = tin + y * nx_;
        const uint8_t* t1 = t0 + nx_;
        for (int64_t x = 0; x + 1 < nx_; ++x) {
          const int cs = b0[x] | b0[x + 1] << 1 | b1[x] << 2 | b1[x + 1] << 3 | t0[x] << 4 | t0[x + 1] << 5 |
                         t1[x] << 6 | t1[x + 1] << 7;
          if (cs == 0 || cs == 255) continue;
          double v[8];
          for (int c = 0; c < 8; ++c) v[c] = static_cast<double>(row[x + offset[c]]);
          int bits = 0;
          for (int amb = table.ambiguous[cs]; amb != 0; amb &= amb - 1) {
            const int f = std::countr_zero(static_cast<unsigned>(amb));
            const int* fc = g.face_corners[f];
            const int p = (cs >> fc[0] & 1) ? 0 : 1;  // the inside pair is fc[p], fc[p + 2]
            const double inside = (v[fc[p]] - iso_) * (v[fc[p + 2]] - iso_);
            const double outside = (v[fc[1 - p]] - iso_) * (v[fc[3 - p]] - iso_);
            if (inside > outside) bits |= 1 << f;  // the bilinear saddle is inside
          }
          const size_t key = static_cast<size_t>(cs) << 6 | static_cast<size_t>(bits);
          uint32_t centre[4];
          int centres = 0;
          for (uint32_t k = table.first_loop[key]; k < table.first_loop[key + 1]; k += 1 + table.loops[k]) {
            centre[centres++] = AddCentre(x, y, z, &table.loops[k + 1], table.loops[k], out);
          }
          for (uint32_t k = table.first[key]; k < table.first[key + 1]; ++k) {
            const int e = table.codes[k];
            const int axis = e / 4, b0 = e & 1, b1 = e >> 1 & 1;
            uint32_t id;
            if (e >= kCentreCode) id = centre[e - kCentreCode];
            else if (axis == 0) id = (b1 ? tx : bx)[(y + b0) * nx_ + x];
            else if (axis == 1) id = (b1 ? ty : by)[y * nx_ + x + b0];
            else id = iz[(y + b1) * nx_ + x + b0];
            out->indices.push_back(id);
          }
        }
      }
      std::swap(bx, tx);
      std::swap(by, ty);
      std::swap(bin, tin);
    }
  }

 private:
  double At(int64_t x, int64_t y, int64_t z) const {
    return static_cast<double>(data_[(z * ny_ + y) * nx_ + x]);
  }

  // Central differences in value per millimetre (one-sided on the volume's faces).
  void Gradient(int64_t x, int64_t y, int64_t z, double g[3]) const {
    const int64_t p[3] = {x, y, z};
    const int64_t n[3] = {nx_, ny_, nz_};
    for (int a = 0; a < 3; ++a) {
      int64_t lo[3] = {x, y, z}, hi[3] = {x, y, z};
      lo[a] = std::max<int64_t>(0, p[a] - 1);
      hi[a] = std::min(n[a] - 1, p[a] + 1);
      const int64_t span = hi[a] - lo[a];
      g[a] = span == 0 ? 0 : (At(hi[0], hi[1], hi[2]) - At(lo[0], lo[1], lo[2])) / (static_cast<double>(span) * s_[a]);
    }
  }

  // The crossing on the edge from voxel (x, y, z) to its neighbour along `axis`: position in
  // millimetres and unit normal.
  void EdgePoint(int64_t x, int64_t y, int64_t z, int axis, double pos[3], double nrm[3]) const {
    int64_t q[3] = {x, y, z};
    q[axis] += 1;
    const double va = At(x, y, z), vb = At(q[0], q[1], q[2]);
    double t = (iso_ - va) / (vb - va);
    if (!std::isfinite(t)) t = 0.5;
    t = std::clamp(t, 0.0, 1.0);
    double ga[3], gb[3];
    Gradient(x, y, z, ga);
    Gradient(q[0], q[1], q[2], gb);
    for (int a = 0; a < 3; ++a) nrm[a] = -(ga[a] + t * (gb[a] - ga[a]));
    if (!Normalize(nrm)) {
      // Flat (or non-finite) gradient: point along the edge, out of the inside end.
      nrm[0] = nrm[1] = nrm[2] = 0;
      nrm[axis] = va >= iso_ ? 1 : -1;
    }
    const double p[3] = {static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)};
    for (int a = 0; a < 3; ++a) pos[a] = (p[a] + (a == axis ? t : 0.0)) * s_[a];
  }

  static bool Normalize(double v[3]) {
    const double len2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (!(len2 > 0) || !std::isfinite(len2)) return false;
    const double inv = 1.0 / std::sqrt(len2);
    for (int a = 0; a < 3; ++a) v[a] *= inv;
    return true;
  }

  static uint32_t Push(const double pos[3], const double nrm[3], ChunkOutput* out) {
    for (int a = 0; a < 3; ++a) {
      out->positions.push_back(static_cast<float>(pos[a]));
      out->normals.push_back(static_cast<float>(nrm[a]));
    }
    const size_t id = out->positions.size() / 3 - 1;
    if (id >= kTopFlag) out->overflow = true;
    return static_cast<uint32_t>(id);
  }

  uint32_t AddVertex(int64_t x, int64_t y, int64_t z, int axis, ChunkOutput* out) const {
    double pos[3], nrm[3];
    EdgePoint(x, y, z, axis, pos, nrm);
    return Push(pos, nrm, out);
  }

  // The vertex at the centre of a loop of cube (x, y, z): the mean of the loop's edge vertices
  // (recomputed here, since some belong to the next chunk) and of their normals.
  uint32_t AddCentre(int64_t x, int64_t y, int64_t z, const uint8_t* edges, int m, ChunkOutput* out) const {
    const auto& g = Geometry();
    double pos[3] = {0, 0, 0}, nrm[3] = {0, 0, 0}, first[3] = {0, 0, 0};
    for (int i = 0; i < m; ++i) {
      const int c = g.edge_start[edges[i]];
      double p[3], n[3];
      EdgePoint(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1), edges[i] / 4, p, n);
      for (int a = 0; a < 3; ++a) pos[a] += p[a] / m, nrm[a] += n[a];
      if (i == 0) std::copy(n, n + 3, first);
    }
    if (!Normalize(nrm)) std::copy(first, first + 3, nrm);
    return Push(pos, nrm, out);
  }

  // in[i] = 1 where voxel i of plane z is inside (value >= iso; NaN is outside).
  void Classify(int64_t z, uint8_t* in) const {
    const T* p = data_ + z * nx_ * ny_;
    for (int64_t i = 0; i < nx_ * ny_; ++i) in[i] = static_cast<double>(p[i]) >= iso_;
  }

  // The x and y edges of plane z in a fixed scan order. A top plane belongs to the next chunk:
  // its vertices are only counted, in the same order as that chunk makes them.
  void EmitPlane(int64_t z, bool top, const uint8_t* in, uint32_t* ix, uint32_t* iy, ChunkOutput* out) const {
    for (int64_t y = 0; y < ny_; ++y) {
      const uint8_t* r = in + y * nx_;
      for (int64_t x = 0; x + 1 < nx_; ++x) {
        if (r[x] == r[x + 1]) continue;
        ix[y * nx_ + x] = top ? kTopFlag | out->top_count++ : AddVertex(x, y, z, 0, out);
      }
      if (y + 1 == ny_) break;
      for (int64_t x = 0; x < nx_; ++x) {
        if (r[x] == r[x + nx_]) continue;
        iy[y * nx_ + x] = top ? kTopFlag | out->top_count++ : AddVertex(x, y, z, 1, out);
      }
    }
    if (out->top_count >= kTopFlag) out->overflow = true;
  }

  void EmitZ(int64_t z, const uint8_t* below, const uint8_t* above, uint32_t* iz, ChunkOutput* out) const {
    for (int64_t i = 0; i < nx_ * ny_; ++i) {
      if (below[i] != above[i]) iz[i] = AddVertex(i % nx_, i / nx_, z, 2, out);
    }
  }

  const T* data_;
  int64_t nx_, ny_, nz_;
  double iso_;
  Vec3d s_;
};


template <typename T>
void ExtractChunks(const Volume& volume, double iso, int threads, std::vector<ChunkOutput>* chunks) {
  const Extractor<T> ex(volume, iso);
  const int64_t layers = volume.dims[2] - 1;
  ParallelFor<Scratch>(threads, static_cast<int64_t>(chunks->size()), [&](int64_t c, Scratch& scratch) {
    const int64_t z0 = c * kLayersPerChunk, z1 = std::min(layers, z0 + kLayersPerChunk);
    ex.Run(z0, z1, &scratch, &(*chunks)[static_cast<size_t>(c)]);
  });
}

// ---- Files -------------------------------------------------------------------------------------

struct FileCloser {
  void operator()(FILE* f) const {
    if (f) std::fclose(f);
  }
};
using File = std::unique_ptr<FILE, FileCloser>;

// Buffered writer that remembers the first failure.
class Writer {
 public:
  explicit Writer(const std::string& path) : path_(path), file_(std::fopen(path.c_str(), "wb")) {
    if (!file_) error_ = path + ": cannot create: " + std::strerror(errno);
    buf_.reserve(kBuffer);
  }
  bool ok() const { return error_.empty(); }
  void Put(const void* p, size_t n) {
    const char* c = static_cast<const char*>(p);
    buf_.insert(buf_.end(), c, c + n);
    if (buf_.size() >= kBuffer) Flush();
  }
  void Put(std::string_view s) { Put(s.data(), s.size()); }
  void PutU32(uint32_t v) {
    if constexpr (std::endian::native == std::endian::big) v = __builtin_bswap32(v);
    Put(&v, 4);
  }
  void PutU16(uint16_t v) {
    if constexpr (std::endian::native == std::endian::big) v = __builtin_bswap16(v);
    Put(&v, 2);
  }
  void PutF32(float f) {
    uint32_t v;
    std::memcpy(&v, &f, 4);
    PutU32(v);
  }
  // "x y z" in the shortest text that reads back to the same floats.
  void PutFloats(const char* prefix, const float* f) {
    char line[96];
    char* p = line;
    for (const char* s = prefix; *s;) *p++ = *s++;
    for (int i = 0; i < 3; ++i) {
      *p++ = ' ';
      p = std::to_chars(p, line + sizeof line, f[i]).ptr;
    }
    *p++ = '\n';
    Put(line, static_cast<size_t>(p - line));
  }
  Status Close() {
    Flush();
    if (file_) {
      FILE* f = file_.release();
      if (std::fclose(f) != 0 && ok()) error_ = path_ + ": write failed: " + std::strerror(errno);
    }
    return ok() ? Status::Ok() : IoError(error_);
  }

 private:
  static constexpr size_t kBuffer = 1 << 20;
  void Flush() {
    if (ok() && !buf_.empty() && std::fwrite(buf_.data(), 1, buf_.size(), file_.get()) != buf_.size()) {
      error_ = path_ + ": write failed: " + std::strerror(errno);
    }
    buf_.clear();
  }
  std::string path_;
  File file_;
  std::vector<char> buf_;
  std::string error_;
};

Status WritePly(const Mesh& m, const std::string& path) {
  Writer w(path);
  std::string header = "ply\nformat binary_little_endian 1.0\ncomment SHASTRA isosurface, millimetres\n";
  header += "element vertex " + std::to_string(m.vertex_count()) + "\n";
  for (const char* p : {"x", "y", "z", "nx", "ny", "nz"}) header += std::string("property float ") + p + "\n";
  header += "element face " + std::to_string(m.triangle_count()) + "\n";
  header += "property list uchar uint vertex_indices\nend_header\n";
  w.Put(header);
  const bool normals = m.normals.size() == m.positions.size();
  for (size_t i = 0; i < m.vertex_count(); ++i) {
    for (int a = 0; a < 3; ++a) w.PutF32(m.positions[3 * i + a]);
    for (int a = 0; a < 3; ++a) w.PutF32(normals ? m.normals[3 * i + a] : 0.0f);
  }
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    const uint8_t three = 3;
    w.Put(&three, 1);
    for (int k = 0; k < 3; ++k) w.PutU32(m.indices[3 * t + k]);
  }
  return w.Close();
}

Status WriteObj(const Mesh& m, const std::string& path) {
  Writer w(path);
  w.Put("# SHASTRA isosurface, millimetres; " + std::to_string(m.vertex_count()) + " vertices, " +
        std::to_string(m.triangle_count()) + " triangles\n");
  const bool normals = m.normals.size() == m.positions.size();
  for (size_t i = 0; i < m.vertex_count(); ++i) w.PutFloats("v", &m.positions[3 * i]);
  if (normals) {
    for (size_t i = 0; i < m.vertex_count(); ++i) w.PutFloats("vn", &m.normals[3 * i]);
  }
  std::string line;
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    line = "f";
    for (int k = 0; k < 3; ++k) {
      char num[24];
      const std::string_view v(num, static_cast<size_t>(
          std::to_chars(num, num + sizeof num, uint64_t{m.indices[3 * t + k]} + 1).ptr - num));
      line += ' ';
      line += v;
      if (normals) line.append("//").append(v);
    }
    line += '\n';
    w.Put(line);
  }
  return w.Close();
}

Status WriteStl(const Mesh& m, const std::string& path) {
  if (m.triangle_count() > UINT32_MAX) {
    return Unsupported(path + ": binary STL holds at most 4294967295 triangles");
  }
  Writer w(path);
  // The 80-byte header must not start with "solid", or readers take the file for ASCII STL.
  char header[80] = {};
  std::snprintf(header, sizeof header, "SHASTRA isosurface, binary STL, millimetres");
  w.Put(header, sizeof header);
  w.PutU32(static_cast<uint32_t>(m.triangle_count()));
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    const float* p[3];
    for (int k = 0; k < 3; ++k) p[k] = &m.positions[3 * static_cast<size_t>(m.indices[3 * t + k])];
    const double a[3] = {p[1][0] - p[0][0], p[1][1] - p[0][1], p[1][2] - p[0][2]};
    const double b[3] = {p[2][0] - p[0][0], p[2][1] - p[0][1], p[2][2] - p[0][2]};
    double n[3] = {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
    const double len = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    for (double& c : n) c = len > 0 ? c / len : 0;
    for (double c : n) w.PutF32(static_cast<float>(c));
    for (int k = 0; k < 3; ++k) {
      for (int a2 = 0; a2 < 3; ++a2) w.PutF32(p[k][a2]);
    }
    w.PutU16(0);
  }
  return w.Close();
}

uint32_t GetU32(const uint8_t* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);
  if constexpr (std::endian::native == std::endian::big) v = __builtin_bswap32(v);
  return v;
}
float GetF32(const uint8_t* p) {
  const uint32_t v = GetU32(p);
  float f;
  std::memcpy(&f, &v, 4);
  return f;
}

Result<Mesh> ReadPly(const std::string& path, const std::vector<uint8_t>& bytes) {
  // Header: lines up to "end_header\n".
  const std::string_view all(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  const size_t end = all.find("end_header\n");
  if (all.rfind("ply\n", 0) != 0 || end == std::string_view::npos) {
    return Corrupt(path + ": not a PLY file (no 'ply' magic or no 'end_header' line)");
  }
  uint64_t vertices = 0, faces = 0;
  std::vector<std::string> vprops;
  std::string element;
  bool face_list_ok = false;
  size_t pos = 0;
  int line_no = 0;
  while (pos < end) {
    const size_t nl = all.find('\n', pos);
    const std::string line = io::Trim(all.substr(pos, nl - pos));
    pos = nl + 1;
    ++line_no;
    const std::string where = path + ":" + std::to_string(line_no) + ": ";
    if (line.rfind("format ", 0) == 0) {
      if (line != "format binary_little_endian 1.0") {
        return Unsupported(where + Quote(line) + "; only binary_little_endian 1.0 PLY is read");
      }
    } else if (line.rfind("element ", 0) == 0) {
      char name[32] = {};
      unsigned long long n = 0;
      if (std::sscanf(line.c_str(), "element %31s %llu", name, &n) != 2) {
        return Corrupt(where + "bad element line " + Quote(line));
      }
      element = name;
      if (element == "vertex") vertices = n;
      else if (element == "face") faces = n;
      else if (n != 0) return Unsupported(where + "element " + Quote(element) + " is not read");
    } else if (line.rfind("property ", 0) == 0) {
      if (element == "vertex") {
        char type[32] = {}, name[32] = {};
        if (std::sscanf(line.c_str(), "property %31s %31s", type, name) != 2 ||
            (std::string(type) != "float" && std::string(type) != "float32")) {
          return Unsupported(where + Quote(line) + "; vertex properties must be float");
        }
        vprops.push_back(name);
      } else if (element == "face") {
        char ct[32] = {}, it[32] = {};
        if (std::sscanf(line.c_str(), "property list %31s %31s", ct, it) != 2 ||
            (std::string(ct) != "uchar" && std::string(ct) != "uint8") ||
            (std::string(it) != "uint" && std::string(it) != "int" && std::string(it) != "uint32" &&
             std::string(it) != "int32")) {
          return Unsupported(where + Quote(line) + "; faces must be 'property list uchar uint'");
        }
        face_list_ok = true;
      }
    }
  }
  if (faces > 0 && !face_list_ok) return Corrupt(path + ": face element has no vertex index list");
  int ix[6] = {-1, -1, -1, -1, -1, -1};
  const char* want[6] = {"x", "y", "z", "nx", "ny", "nz"};
  for (size_t i = 0; i < vprops.size(); ++i) {
    for (int k = 0; k < 6; ++k) {
      if (vprops[i] == want[k]) ix[k] = static_cast<int>(i);
    }
  }
  if (vertices > 0 && (ix[0] < 0 || ix[1] < 0 || ix[2] < 0)) {
    return Corrupt(path + ": vertex element lacks x, y or z");
  }
  const bool has_normals = ix[3] >= 0 && ix[4] >= 0 && ix[5] >= 0;
  const uint64_t stride = 4 * vprops.size();
  const uint64_t body = bytes.size() - (end + 11);
  if (vertices > body / std::max<uint64_t>(stride, 1) || faces > body / 13 ||
      vertices * stride + faces * 13 > body) {
    return Corrupt(path + ": header promises " + std::to_string(vertices) + " vertices and " +
                   std::to_string(faces) + " faces but the file has only " + std::to_string(body) +
                   " data bytes");
  }
  if (vertices > UINT32_MAX) return TooLarge(path + ": more than 2^32 vertices");
  Mesh m;
  const uint8_t* p = bytes.data() + end + 11;
  m.positions.resize(3 * vertices);
  if (has_normals) m.normals.resize(3 * vertices);
  for (uint64_t i = 0; i < vertices; ++i, p += stride) {
    for (int a = 0; a < 3; ++a) m.positions[3 * i + a] = GetF32(p + 4 * ix[a]);
    if (has_normals) {
      for (int a = 0; a < 3; ++a) m.normals[3 * i + a] = GetF32(p + 4 * ix[3 + a]);
    }
  }
  m.indices.resize(3 * faces);
  for (uint64_t t = 0; t < faces; ++t, p += 13) {
    if (p[0] != 3) {
      return Unsupported(path + ": face " + std::to_string(t) + " has " + std::to_string(p[0]) +
                         " vertices; only triangles are read");
    }
    for (int k = 0; k < 3; ++k) {
      const uint32_t v = GetU32(p + 1 + 4 * k);
      if (v >= vertices) {
        return Corrupt(path + ": face " + std::to_string(t) + " refers to vertex " + std::to_string(v) +
                       " of " + std::to_string(vertices));
      }
      m.indices[3 * t + k] = v;
    }
  }
  return m;
}

Result<Mesh> ReadObj(const std::string& path, const std::vector<uint8_t>& bytes) {
  const std::string_view all(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  Mesh m;
  std::vector<float> vn;
  size_t pos = 0;
  int line_no = 0;
  std::vector<int64_t> face;
  while (pos < all.size()) {
    size_t nl = all.find('\n', pos);
    if (nl == std::string_view::npos) nl = all.size();
    const std::string_view line = all.substr(pos, nl - pos);
    pos = nl + 1;
    ++line_no;
    auto where = [&] { return path + ":" + std::to_string(line_no) + ": "; };
    if (line.rfind("v ", 0) == 0 || line.rfind("vn ", 0) == 0) {
      const bool normal = line[1] == 'n';
      float f[3];
      const char* p = line.data() + (normal ? 3 : 2);
      const char* e = line.data() + line.size();
      for (float& c : f) {
        while (p < e && (*p == ' ' || *p == '\t')) ++p;
        auto r = std::from_chars(p, e, c);
        if (r.ec != std::errc()) return Corrupt(where() + "bad number in " + Quote(line));
        p = r.ptr;
      }
      std::vector<float>& dst = normal ? vn : m.positions;
      dst.insert(dst.end(), f, f + 3);
    } else if (line.rfind("f ", 0) == 0) {
      face.clear();
      const char* p = line.data() + 2;
      const char* e = line.data() + line.size();
      while (true) {
        while (p < e && (*p == ' ' || *p == '\t' || *p == '\r')) ++p;
        if (p >= e) break;
        int64_t v = 0;
        auto r = std::from_chars(p, e, v);
        if (r.ec != std::errc() || v == 0) return Corrupt(where() + "bad vertex reference in " + Quote(line));
        const int64_t count = static_cast<int64_t>(m.positions.size() / 3);
        if (v < 0) v += count + 1;  // relative reference
        if (v < 1 || v > count) {
          return Corrupt(where() + "vertex " + std::to_string(v) + " is not defined before this face");
        }
        face.push_back(v - 1);
        p = r.ptr;
        while (p < e && *p != ' ' && *p != '\t') ++p;  // skip /vt/vn
      }
      if (face.size() < 3) return Corrupt(where() + "face with fewer than 3 vertices");
      for (size_t k = 1; k + 1 < face.size(); ++k) {
        for (int64_t v : {face[0], face[k], face[k + 1]}) m.indices.push_back(static_cast<uint32_t>(v));
      }
    }
  }
  if (vn.size() == m.positions.size()) m.normals = std::move(vn);
  return m;
}

Result<Mesh> ReadStl(const std::string& path, const std::vector<uint8_t>& bytes) {
  if (bytes.size() >= 5 && std::memcmp(bytes.data(), "solid", 5) == 0 &&
      (bytes.size() < 84 || 84 + 50 * uint64_t{GetU32(bytes.data() + 80)} != bytes.size())) {
    return Unsupported(path + ": ASCII STL is not read; write binary STL");
  }
  if (bytes.size() < 84) return Corrupt(path + ": too short for binary STL (" + std::to_string(bytes.size()) + " bytes)");
  const uint64_t n = GetU32(bytes.data() + 80);
  if (84 + 50 * n != bytes.size()) {
    return Corrupt(path + ": header says " + std::to_string(n) + " triangles (" + std::to_string(84 + 50 * n) +
                   " bytes) but the file has " + std::to_string(bytes.size()) + " bytes");
  }
  Mesh m;
  m.indices.reserve(3 * n);
  struct Key {
    uint32_t b[3];
    bool operator==(const Key& o) const { return b[0] == o.b[0] && b[1] == o.b[1] && b[2] == o.b[2]; }
  };
  struct Hash {
    size_t operator()(const Key& k) const {
      return (size_t{k.b[0]} * 0x9E3779B97F4A7C15ull) ^ (size_t{k.b[1]} * 0xC2B2AE3D27D4EB4Full) ^ k.b[2];
    }
  };
  std::unordered_map<Key, uint32_t, Hash> ids;
  const uint8_t* p = bytes.data() + 84;
  for (uint64_t t = 0; t < n; ++t, p += 50) {
    for (int k = 0; k < 3; ++k) {
      Key key;
      for (int a = 0; a < 3; ++a) key.b[a] = GetU32(p + 12 + 12 * k + 4 * a);
      auto [it, fresh] = ids.emplace(key, static_cast<uint32_t>(m.positions.size() / 3));
      if (fresh) {
        for (int a = 0; a < 3; ++a) m.positions.push_back(GetF32(p + 12 + 12 * k + 4 * a));
      }
      m.indices.push_back(it->second);
    }
  }
  return m;
}

}  // namespace

Result<Mesh> ExtractIsosurface(const Volume& volume, double iso, const IsoOptions& options) {
  Mesh mesh;
  const Dims& d = volume.dims;
  if (volume.data.size() < volume.voxel_count() * ScalarSize(volume.type)) {
    return InvalidArgument("isosurface: the volume holds " + std::to_string(volume.data.size()) +
                           " bytes, fewer than its dims and type need");
  }
  if (d[0] < 2 || d[1] < 2 || d[2] < 2) return mesh;  // no cubes
  int threads = options.threads > 0 ? options.threads : HardwareThreads();
  threads = std::max(1, threads);
  const int64_t layers = d[2] - 1;
  std::vector<ChunkOutput> chunks(static_cast<size_t>((layers + kLayersPerChunk - 1) / kLayersPerChunk));
  switch (volume.type) {
    case ScalarType::kU8: ExtractChunks<uint8_t>(volume, iso, threads, &chunks); break;
    case ScalarType::kU16: ExtractChunks<uint16_t>(volume, iso, threads, &chunks); break;
    case ScalarType::kI16: ExtractChunks<int16_t>(volume, iso, threads, &chunks); break;
    case ScalarType::kF32: ExtractChunks<float>(volume, iso, threads, &chunks); break;
  }
  // Chunk c's vertices start at base[c]; its top-plane references point into chunk c + 1.
  std::vector<uint64_t> base(chunks.size() + 1, 0), tri_base(chunks.size() + 1, 0);
  for (size_t c = 0; c < chunks.size(); ++c) {
    if (chunks[c].overflow) return TooLarge("isosurface has more than 2^31 vertices in one slab");
    if (c + 1 < chunks.size() && chunks[c].top_count != chunks[c + 1].bottom_count) {
      return Internal("isosurface: chunk " + std::to_string(c) + " sees " + std::to_string(chunks[c].top_count) +
                      " vertices on its top plane, the next chunk makes " +
                      std::to_string(chunks[c + 1].bottom_count));
    }
    base[c + 1] = base[c] + chunks[c].positions.size() / 3;
    tri_base[c + 1] = tri_base[c] + chunks[c].indices.size();
  }
  if (base.back() > kTopFlag) {
    return TooLarge("isosurface has " + std::to_string(base.back()) +
                    " vertices, more than the 2^31 a mesh may index; raise the iso value or crop the volume");
  }
  mesh.positions.resize(3 * base.back());
  mesh.normals.resize(3 * base.back());
  mesh.indices.resize(tri_base.back());
  struct NoState {};
  ParallelFor<NoState>(threads, static_cast<int64_t>(chunks.size()), [&](int64_t ci, NoState&) {
    const size_t c = static_cast<size_t>(ci);
    ChunkOutput& ch = chunks[c];
    std::copy(ch.positions.begin(), ch.positions.end(), mesh.positions.begin() + 3 * base[c]);
    std::copy(ch.normals.begin(), ch.normals.end(), mesh.normals.begin() + 3 * base[c]);
    uint32_t* out = mesh.indices.data() + tri_base[c];
    const uint32_t own = static_cast<uint32_t>(base[c]);
    const uint32_t next = static_cast<uint32_t>(base[c + 1]);
    for (uint32_t id : ch.indices) *out++ = (id & kTopFlag) ? next + (id & ~kTopFlag) : own + id;
    ch = ChunkOutput();  // free as we go
  });
  return mesh;
}

bool MeshFormatForPath(const std::string& path, MeshFormat* format) {
  const std::string lower = io::Lower(path);
  if (io::EndsWith(lower, ".ply")) *format = MeshFormat::kPly;
  else if (io::EndsWith(lower, ".obj")) *format = MeshFormat::kObj;
  else if (io::EndsWith(lower, ".stl")) *format = MeshFormat::kStl;
  else return false;
  return true;
}

const char* MeshFormatName(MeshFormat format) {
  switch (format) {
    case MeshFormat::kPly: return "binary PLY";
    case MeshFormat::kObj: return "OBJ";
    case MeshFormat::kStl: return "binary STL";
  }
  return "?";
}

Status WriteMesh(const Mesh& mesh, const std::string& path) {
  MeshFormat format;
  if (!MeshFormatForPath(path, &format)) {
    return InvalidArgument(Quote(path) + " has no mesh extension; name it .ply, .obj or .stl");
  }
  if (mesh.positions.size() % 3 != 0 || mesh.indices.size() % 3 != 0 ||
      (!mesh.normals.empty() && mesh.normals.size() != mesh.positions.size())) {
    return InvalidArgument("mesh for " + Quote(path) + " has arrays that are not whole triples");
  }
  for (uint32_t id : mesh.indices) {
    if (id >= mesh.vertex_count()) {
      return InvalidArgument("mesh for " + Quote(path) + " refers to vertex " + std::to_string(id) + " of " +
                             std::to_string(mesh.vertex_count()));
    }
  }
  switch (format) {
    case MeshFormat::kPly: return WritePly(mesh, path);
    case MeshFormat::kObj: return WriteObj(mesh, path);
    case MeshFormat::kStl: return WriteStl(mesh, path);
  }
  return Internal("unknown mesh format");
}

Result<Mesh> ReadMesh(const std::string& path) {
  MeshFormat format;
  if (!MeshFormatForPath(path, &format)) {
    return InvalidArgument(Quote(path) + " has no mesh extension; expected .ply, .obj or .stl");
  }
  auto bytes = io::ReadFile(path);
  if (!bytes.ok()) return bytes.status();
  switch (format) {
    case MeshFormat::kPly: return ReadPly(path, bytes.value());
    case MeshFormat::kObj: return ReadObj(path, bytes.value());
    case MeshFormat::kStl: return ReadStl(path, bytes.value());
  }
  return Internal("unknown mesh format");
}

}  // namespace shastra
