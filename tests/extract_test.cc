// Tests for volume/extract.h (cross sections, marching cubes, mesh files) and the `slice` and
// `iso` tools.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <map>
#include <random>
#include <set>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include "tests/test_util.h"
#include "volume/extract.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra {
namespace {

constexpr double kPi = 3.14159265358979323846;

Volume MakeF32(const Dims& dims, const Vec3d& spacing) {
  auto v = MakeVolume(ScalarType::kF32, dims, spacing, "test");
  REQUIRE(v.ok());
  return std::move(v).value();
}

// radius - distance from `centre` (millimetres): positive inside, so the surface at 0 is the sphere.
Volume SphereVolume(const Dims& dims, const Vec3d& spacing, const Vec3d& centre, double radius) {
  Volume v = MakeF32(dims, spacing);
  float* p = v.as<float>();
  for (int64_t z = 0; z < dims[2]; ++z) {
    for (int64_t y = 0; y < dims[1]; ++y) {
      for (int64_t x = 0; x < dims[0]; ++x) {
        const double dx = x * spacing[0] - centre[0], dy = y * spacing[1] - centre[1], dz = z * spacing[2] - centre[2];
        *p++ = static_cast<float>(radius - std::sqrt(dx * dx + dy * dy + dz * dz));
      }
    }
  }
  return v;
}

Mesh Extract(const Volume& v, double iso, int threads = 0) {
  IsoOptions options;
  options.threads = threads;
  auto m = ExtractIsosurface(v, iso, options);
  REQUIRE(m.ok());
  return std::move(m).value();
}

std::array<double, 3> Pos(const Mesh& m, uint32_t i) {
  return {m.positions[3 * i], m.positions[3 * i + 1], m.positions[3 * i + 2]};
}

std::array<double, 3> Cross(const std::array<double, 3>& a, const std::array<double, 3>& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}

double Area(const Mesh& m) {
  double area = 0;
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    const auto a = Pos(m, m.indices[3 * t]), b = Pos(m, m.indices[3 * t + 1]), c = Pos(m, m.indices[3 * t + 2]);
    const auto n = Cross({b[0] - a[0], b[1] - a[1], b[2] - a[2]}, {c[0] - a[0], c[1] - a[1], c[2] - a[2]});
    area += 0.5 * std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
  }
  return area;
}

// Signed volume by the divergence theorem: positive when the triangles wind outwards.
double SignedVolume(const Mesh& m) {
  double vol = 0;
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    const auto a = Pos(m, m.indices[3 * t]), b = Pos(m, m.indices[3 * t + 1]), c = Pos(m, m.indices[3 * t + 2]);
    const auto bc = Cross(b, c);
    vol += (a[0] * bc[0] + a[1] * bc[1] + a[2] * bc[2]) / 6.0;
  }
  return vol;
}

// Every undirected edge with its uses in each direction.
struct EdgeUses {
  int forward = 0;   // used as lo -> hi
  int backward = 0;  // used as hi -> lo
};
struct Topology {
  std::map<std::pair<uint32_t, uint32_t>, EdgeUses> edges;
  int degenerate = 0;  // triangles with a repeated vertex
};

Topology Analyze(const Mesh& m) {
  Topology t;
  for (size_t i = 0; i < m.triangle_count(); ++i) {
    const uint32_t v[3] = {m.indices[3 * i], m.indices[3 * i + 1], m.indices[3 * i + 2]};
    if (v[0] == v[1] || v[1] == v[2] || v[0] == v[2]) ++t.degenerate;
    for (int k = 0; k < 3; ++k) {
      const uint32_t a = v[k], b = v[(k + 1) % 3];
      auto& e = t.edges[{std::min(a, b), std::max(a, b)}];
      (a < b ? e.forward : e.backward) += 1;
    }
  }
  return t;
}

// True when vertex i lies on the volume's outer faces along `axis` (low or high side).
bool OnBoundary(const Mesh& m, uint32_t i, const Volume& v, int axis, int side) {
  const double at = side ? (v.dims[axis] - 1) * v.spacing[axis] : 0.0;
  return std::fabs(m.positions[3 * i + axis] - at) < 1e-4;
}
bool EdgeOnBoundary(const Mesh& m, uint32_t a, uint32_t b, const Volume& v) {
  for (int axis = 0; axis < 3; ++axis) {
    for (int side = 0; side < 2; ++side) {
      if (OnBoundary(m, a, v, axis, side) && OnBoundary(m, b, v, axis, side)) return true;
    }
  }
  return false;
}

// Counts of edges that break closure: interior edges not shared by exactly two triangles with
// opposite directions, and edges used by more than two triangles anywhere.
struct Defects {
  int open_interior = 0;
  int misoriented = 0;
  int overused = 0;
  int boundary_edges = 0;
};
Defects FindDefects(const Mesh& m, const Volume& v) {
  Defects d;
  for (const auto& [key, e] : Analyze(m).edges) {
    const int uses = e.forward + e.backward;
    if (uses > 2) ++d.overused;
    if (EdgeOnBoundary(m, key.first, key.second, v)) {
      if (uses == 1) ++d.boundary_edges;
      if (uses == 2 && e.forward != 1) ++d.misoriented;
      continue;
    }
    if (uses != 2) ++d.open_interior;
    else if (e.forward != 1) ++d.misoriented;
  }
  return d;
}

// The fraction of triangles whose winding agrees with the mean of their vertex normals.
double WindingAgreesWithNormals(const Mesh& m) {
  size_t agree = 0;
  for (size_t t = 0; t < m.triangle_count(); ++t) {
    const uint32_t* v = &m.indices[3 * t];
    const auto a = Pos(m, v[0]), b = Pos(m, v[1]), c = Pos(m, v[2]);
    const auto n = Cross({b[0] - a[0], b[1] - a[1], b[2] - a[2]}, {c[0] - a[0], c[1] - a[1], c[2] - a[2]});
    double dot = 0;
    for (int k = 0; k < 3; ++k) {
      for (int i = 0; i < 3; ++i) dot += n[i] * m.normals[3 * v[k] + i];
    }
    agree += dot > 0;
  }
  return m.triangle_count() ? static_cast<double>(agree) / static_cast<double>(m.triangle_count()) : 1.0;
}

// Deterministic uniform [0, 1) values on every platform (std::uniform_real_distribution is not).
float Uniform(std::mt19937& rng) { return static_cast<float>(rng() >> 8) * (1.0f / 16777216.0f); }

}  // namespace

// ---- Marching cubes ----------------------------------------------------------------------------

TEST_CASE("MarchingCubes sphere mesh is closed and manifold", "[extract]") {
  const double r = 20;
  const Volume v = SphereVolume({50, 50, 50}, {1, 1, 1}, {24.3, 24.6, 24.1}, r);
  const Mesh m = Extract(v, 0.0);
  REQUIRE(m.triangle_count() > 1000);
  REQUIRE(m.normals.size() == m.positions.size());
  const Topology t = Analyze(m);
  CHECK(t.degenerate == 0);
  size_t bad = 0;
  for (const auto& [key, e] : t.edges) bad += !(e.forward == 1 && e.backward == 1);
  CHECK(bad == 0);
  // Closed, oriented, genus 0: V - E + F == 2.
  CHECK(static_cast<long>(m.vertex_count()) - static_cast<long>(t.edges.size()) +
            static_cast<long>(m.triangle_count()) == 2);
  // Every vertex is used.
  std::vector<bool> used(m.vertex_count());
  for (uint32_t i : m.indices) used[i] = true;
  CHECK(std::count(used.begin(), used.end(), false) == 0);
  const double area = Area(m), exact = 4 * kPi * r * r;
  INFO("area " << area << " vs 4 pi r^2 = " << exact << ", error " << 100 * (area - exact) / exact << "%");
  CHECK(std::fabs(area - exact) / exact < 0.02);
}

TEST_CASE("MarchingCubes sphere normals and winding point outward", "[extract]") {
  const Vec3d c{24.3, 24.6, 24.1};
  const double r = 20;
  const Mesh m = Extract(SphereVolume({50, 50, 50}, {1, 1, 1}, c, r), 0.0);
  int inward = 0;
  double worst = 1;
  for (size_t i = 0; i < m.vertex_count(); ++i) {
    double radial[3], len = 0, dot = 0;
    for (int a = 0; a < 3; ++a) radial[a] = m.positions[3 * i + a] - c[a], len += radial[a] * radial[a];
    len = std::sqrt(len);
    for (int a = 0; a < 3; ++a) dot += m.normals[3 * i + a] * radial[a] / len;
    worst = std::min(worst, dot);
    inward += dot <= 0;
  }
  CHECK(inward == 0);
  CHECK(worst > 0.99);
  CHECK(WindingAgreesWithNormals(m) == 1.0);
  const double vol = SignedVolume(m), exact = 4.0 / 3.0 * kPi * r * r * r;
  CHECK(vol > 0);
  CHECK(std::fabs(vol - exact) / exact < 0.02);
}

TEST_CASE("MarchingCubes honours anisotropic spacing", "[extract]") {
  // A sphere of radius 20 mm sampled on 1 x 1 x 2 mm voxels is still a sphere in millimetres.
  const double r = 20;
  const Volume v = SphereVolume({50, 50, 26}, {1, 1, 2}, {24.3, 24.6, 25.1}, r);
  const Mesh m = Extract(v, 0.0);
  const Defects d = FindDefects(m, v);
  CHECK(d.open_interior == 0);
  CHECK(d.misoriented == 0);
  CHECK(d.overused == 0);
  const double area = Area(m), exact = 4 * kPi * r * r;
  INFO("area " << area << " vs " << exact);
  CHECK(std::fabs(area - exact) / exact < 0.02);
  float zmax = 0;
  for (size_t i = 0; i < m.vertex_count(); ++i) zmax = std::max(zmax, m.positions[3 * i + 2]);
  CHECK(zmax == Approx(45.1).margin(0.5));
}

TEST_CASE("MarchingCubes Marschner-Lobb mesh is manifold except on the volume boundary", "[extract]") {
  auto made = MakePhantom(PhantomKind::kMarschnerLobb, {41, 41, 41}, ScalarType::kF32);
  REQUIRE(made.ok());
  const Volume& v = made.value();
  const Mesh m = Extract(v, 0.5);
  REQUIRE(m.triangle_count() > 10000);
  const Defects d = FindDefects(m, v);
  CHECK(d.open_interior == 0);
  CHECK(d.misoriented == 0);
  CHECK(d.overused == 0);
  CHECK(d.boundary_edges > 0);  // the surface is cut open by the volume's faces
  CHECK(Analyze(m).degenerate == 0);
  // At 41^3 the signal's rings are near the Nyquist limit, so gradients are rough (0.95 here,
  // 0.9997 at 200^3); a flipped case table would give about 0.05.
  CHECK(WindingAgreesWithNormals(m) > 0.93);
}

TEST_CASE("MarchingCubes random volume is watertight in the interior", "[extract]") {
  const Dims dims{24, 24, 24};
  Volume v = MakeF32(dims, {1, 1, 1});
  std::mt19937 rng(20240601);
  for (uint64_t i = 0; i < v.voxel_count(); ++i) v.as<float>()[i] = Uniform(rng);
  const double iso = 0.5;

  // The volume really does exercise every case and both ways of resolving an ambiguous face.
  std::set<int> cases;
  long joined = 0, separated = 0;
  for (int64_t z = 0; z + 1 < dims[2]; ++z) {
    for (int64_t y = 0; y + 1 < dims[1]; ++y) {
      for (int64_t x = 0; x + 1 < dims[0]; ++x) {
        int cs = 0;
        for (int c = 0; c < 8; ++c) cs |= (v.value(x + (c & 1), y + (c >> 1 & 1), z + (c >> 2 & 1)) >= iso) << c;
        cases.insert(cs);
        // The z = const face below the cube.
        const double a = v.value(x, y, z) - iso, b = v.value(x + 1, y, z) - iso;
        const double c = v.value(x + 1, y + 1, z) - iso, e = v.value(x, y + 1, z) - iso;
        if ((a >= 0) == (c >= 0) && (b >= 0) == (e >= 0) && (a >= 0) != (b >= 0)) {
          const bool ac_inside = a >= 0;
          ((ac_inside ? a * c > b * e : b * e > a * c) ? joined : separated) += 1;
        }
      }
    }
  }
  CHECK(cases.size() == 256);
  CHECK(joined > 100);
  CHECK(separated > 100);

  const Mesh m = Extract(v, iso);
  const Defects d = FindDefects(m, v);
  CHECK(d.open_interior == 0);
  CHECK(d.misoriented == 0);
  CHECK(d.overused == 0);
  CHECK(Analyze(m).degenerate == 0);
  // Some loops needed a vertex at the cube's centre (off every cube edge); those were made too.
  int off_edge = 0;
  for (size_t i = 0; i < m.vertex_count(); ++i) {
    int whole = 0;
    for (int a = 0; a < 3; ++a) whole += m.positions[3 * i + a] == std::floor(m.positions[3 * i + a]);
    off_edge += whole < 2;
  }
  CHECK(off_edge > 0);
}

TEST_CASE("MarchingCubes output does not depend on the thread count", "[extract]") {
  auto made = MakePhantom(PhantomKind::kMarschnerLobb, {33, 30, 27}, ScalarType::kU16);
  REQUIRE(made.ok());
  const Mesh one = Extract(made.value(), 0.5 * 65535, 1);
  const Mesh many = Extract(made.value(), 0.5 * 65535, 5);
  REQUIRE(one.triangle_count() > 0);
  CHECK(one.positions == many.positions);
  CHECK(one.normals == many.normals);
  CHECK(one.indices == many.indices);
}

TEST_CASE("MarchingCubes works on every scalar type", "[extract]") {
  const Volume sphere = SphereVolume({24, 24, 24}, {1, 1, 1}, {11.5, 11.7, 11.2}, 8);
  for (ScalarType type : {ScalarType::kU8, ScalarType::kU16, ScalarType::kI16, ScalarType::kF32}) {
    auto made = MakeVolume(type, sphere.dims, sphere.spacing, "test");
    REQUIRE(made.ok());
    Volume& v = made.value();
    for (uint64_t i = 0; i < v.voxel_count(); ++i) {
      const double value = std::clamp(100 + 10 * sphere.as<float>()[i], 0.0f, 250.0f);
      switch (type) {
        case ScalarType::kU8: v.data[i] = static_cast<uint8_t>(value); break;
        case ScalarType::kU16: v.as<uint16_t>()[i] = static_cast<uint16_t>(value); break;
        case ScalarType::kI16: v.as<int16_t>()[i] = static_cast<int16_t>(value); break;
        case ScalarType::kF32: v.as<float>()[i] = static_cast<float>(value); break;
      }
    }
    const Mesh m = Extract(v, 100.5);
    INFO(ScalarTypeName(type));
    const Defects d = FindDefects(m, v);
    CHECK(m.triangle_count() > 500);
    CHECK(d.open_interior == 0);
    CHECK(d.misoriented == 0);
    CHECK(SignedVolume(m) == Approx(4.0 / 3.0 * kPi * 512).epsilon(0.05));
  }
}

TEST_CASE("MarchingCubes on a constant or flat volume gives an empty mesh", "[extract]") {
  Volume v = MakeF32({8, 8, 8}, {1, 1, 1});
  CHECK(Extract(v, 0.5).triangle_count() == 0);   // all outside
  CHECK(Extract(v, -0.5).triangle_count() == 0);  // all inside
  Volume flat = MakeF32({8, 8, 1}, {1, 1, 1});
  CHECK(Extract(flat, 0.5).triangle_count() == 0);  // no cubes
}

// ---- Mesh files --------------------------------------------------------------------------------

TEST_CASE("WriteMesh and ReadMesh round-trip PLY, OBJ and STL", "[extract]") {
  test::TempDir dir;
  const Mesh m = Extract(SphereVolume({30, 30, 30}, {1, 1, 1}, {14.3, 14.6, 14.1}, 10), 0.0);
  REQUIRE(m.triangle_count() > 100);

  REQUIRE(WriteMesh(m, dir.file("s.ply")).ok());
  auto ply = ReadMesh(dir.file("s.ply"));
  REQUIRE(ply.ok());
  CHECK(ply->vertex_count() == m.vertex_count());
  CHECK(ply->triangle_count() == m.triangle_count());
  CHECK(ply->positions == m.positions);
  CHECK(ply->normals == m.normals);
  CHECK(ply->indices == m.indices);
  CHECK(test::ReadFileBytes(dir.file("s.ply")).rfind("ply\nformat binary_little_endian 1.0\n", 0) == 0);

  REQUIRE(WriteMesh(m, dir.file("s.obj")).ok());
  auto obj = ReadMesh(dir.file("s.obj"));
  REQUIRE(obj.ok());
  CHECK(obj->vertex_count() == m.vertex_count());
  CHECK(obj->triangle_count() == m.triangle_count());
  CHECK(obj->positions == m.positions);  // shortest round-trip text
  CHECK(obj->normals == m.normals);
  CHECK(obj->indices == m.indices);

  REQUIRE(WriteMesh(m, dir.file("S.STL")).ok());
  CHECK(test::ReadFileBytes(dir.file("S.STL")).size() == 84 + 50 * m.triangle_count());
  auto stl = ReadMesh(dir.file("S.STL"));
  REQUIRE(stl.ok());
  CHECK(stl->triangle_count() == m.triangle_count());
  std::set<std::array<float, 3>> distinct;
  for (size_t i = 0; i < m.vertex_count(); ++i) {
    distinct.insert({m.positions[3 * i], m.positions[3 * i + 1], m.positions[3 * i + 2]});
  }
  CHECK(stl->vertex_count() == distinct.size());
  CHECK(std::fabs(Area(stl.value()) - Area(m)) < 1e-6 * Area(m));
}

TEST_CASE("WriteMesh rejects an unknown extension", "[extract]") {
  test::TempDir dir;
  Status s = WriteMesh(Mesh(), dir.file("mesh.xyz"));
  CHECK(s.code() == Code::kInvalidArgument);
  CHECK(s.message().find(".ply, .obj or .stl") != std::string::npos);
}

TEST_CASE("ReadMesh rejects truncated PLY and STL files naming them", "[extract]") {
  test::TempDir dir;
  const Mesh m = Extract(SphereVolume({16, 16, 16}, {1, 1, 1}, {7.3, 7.6, 7.1}, 5), 0.0);
  for (const char* name : {"t.ply", "t.stl"}) {
    const std::string path = dir.file(name);
    REQUIRE(WriteMesh(m, path).ok());
    std::string bytes = test::ReadFileBytes(path);
    test::WriteFile(path, bytes.substr(0, bytes.size() - 7));
    auto r = ReadMesh(path);
    INFO(name);
    REQUIRE(!r.ok());
    CHECK(r.status().code() == Code::kCorrupt);
    CHECK(r.status().message().find(path) != std::string::npos);
  }
  auto missing = ReadMesh(dir.file("none.obj"));
  CHECK(missing.status().code() == Code::kNotFound);
}

// ---- Slices ------------------------------------------------------------------------------------

namespace {
// u16 voxel (x, y, z) = x + 10 y + 100 z.
Volume CodedVolume(const Dims& dims, const Vec3d& spacing) {
  auto made = MakeVolume(ScalarType::kU16, dims, spacing, "test");
  REQUIRE(made.ok());
  Volume v = std::move(made).value();
  for (int64_t z = 0; z < dims[2]; ++z) {
    for (int64_t y = 0; y < dims[1]; ++y) {
      for (int64_t x = 0; x < dims[0]; ++x) {
        v.as<uint16_t>()[(z * dims[1] + y) * dims[0] + x] = static_cast<uint16_t>(x + 10 * y + 100 * z);
      }
    }
  }
  return v;
}

SliceImage Slice(const Volume& v, const SliceSpec& spec) {
  auto s = ExtractSlice(v, spec);
  INFO(s.status().ToString());
  REQUIRE(s.ok());
  return std::move(s).value();
}

SliceSpec Axis(int axis, int64_t index) {
  SliceSpec s;
  s.axis = axis;
  s.index = index;
  return s;
}
}  // namespace

TEST_CASE("A slice draws NaN voxels in a colour of their own, apart from what lies outside the volume", "[extract]") {
  Volume v;
  v.type = ScalarType::kF32;
  v.dims = {6, 4, 3};
  v.spacing = {1, 1, 1};
  v.data.assign(6 * 4 * 3 * 4, 0);
  for (int i = 0; i < 6 * 4 * 3; ++i) v.as<float>()[i] = static_cast<float>(i);
  v.as<float>()[(1 * 4 + 2) * 6 + 3] = std::numeric_limits<float>::quiet_NaN();  // (3, 2, 1)
  SliceSpec spec = Axis(2, 1);
  spec.width = 12, spec.height = 12;  // 6 x 4 fitted: margins outside the volume above and below
  const SliceImage s = Slice(v, spec);
  REQUIRE_FALSE(s.non_finite.empty());
  const xs::Canvas c = ApplyWindow(s, FullRangeWindow(v), Colormap::kGrey);
  size_t magenta = 0, clear = 0, grey = 0;
  for (int r = 0; r < c.height; ++r) {
    for (int col = 0; col < c.width; ++col) {
      const uint8_t* px = c.pixel(col, r);
      if (px[3] == 0) ++clear;
      else if (px[0] == kNonFiniteColour[0] && px[1] == kNonFiniteColour[1] && px[2] == kNonFiniteColour[2]) ++magenta;
      else if (px[0] == px[1] && px[1] == px[2]) ++grey;
    }
  }
  CHECK(magenta > 0);
  CHECK(clear > 0);  // the margins
  CHECK(grey > magenta);
  CHECK(magenta + clear + grey == static_cast<size_t>(c.width * c.height));
  // The window of the whole range is that of the finite voxels.
  CHECK(FullRangeWindow(v).width == Approx(71));
}

TEST_CASE("ExtractSlice axis slices return the voxel values exactly", "[extract]") {
  const Volume v = CodedVolume({7, 5, 4}, {1, 1, 1});
  const SliceImage z = Slice(v, Axis(2, 2));
  REQUIRE(z.width == 7);
  REQUIRE(z.height == 5);
  CHECK(z.pixel_mm == 1);
  for (int r = 0; r < z.height; ++r) {
    for (int c = 0; c < z.width; ++c) CHECK(z.at(c, r) == c + 10 * r + 200);
  }
  const SliceImage y = Slice(v, Axis(1, 3));
  REQUIRE(y.width == 7);
  REQUIRE(y.height == 4);
  for (int r = 0; r < y.height; ++r) {
    for (int c = 0; c < y.width; ++c) CHECK(y.at(c, r) == c + 30 + 100 * r);
  }
  const SliceImage x = Slice(v, Axis(0, 4));
  REQUIRE(x.width == 5);
  REQUIRE(x.height == 4);
  for (int r = 0; r < x.height; ++r) {
    for (int c = 0; c < x.width; ++c) CHECK(x.at(c, r) == 4 + 10 * c + 100 * r);
  }
  // The same plane given as an oblique one is the same image.
  SliceSpec plane;
  plane.oblique = true;
  plane.normal = {0, 0, 1};
  plane.d = 2;
  CHECK(Slice(v, plane).values == z.values);
}

TEST_CASE("ExtractSlice axis slice of a non-unit isotropic volume is still exact", "[extract]") {
  const Volume v = CodedVolume({6, 5, 4}, {0.9570312, 0.9570312, 0.9570312});
  const SliceImage z = Slice(v, Axis(2, 3));
  REQUIRE(z.width == 6);
  REQUIRE(z.height == 5);
  for (int r = 0; r < z.height; ++r) {
    for (int c = 0; c < z.width; ++c) CHECK(z.at(c, r) == c + 10 * r + 300);
  }
}

TEST_CASE("ExtractSlice defaults to the middle slice", "[extract]") {
  const Volume v = CodedVolume({7, 5, 4}, {1, 1, 1});
  const SliceImage s = Slice(v, Axis(2, -1));
  CHECK(s.at(0, 0) == 200);
  CHECK(s.origin[2] == 2);
}

TEST_CASE("ExtractSlice rejects an out-of-range index naming the range", "[extract]") {
  const Volume v = CodedVolume({7, 5, 4}, {1, 1, 1});
  auto s = ExtractSlice(v, Axis(2, 4));
  REQUIRE(!s.ok());
  CHECK(s.status().code() == Code::kInvalidArgument);
  CHECK(s.status().message().find("0..3") != std::string::npos);
}

TEST_CASE("ExtractSlice y-slice of a 1:1:2 volume has twice as many rows as z slices", "[extract]") {
  const Volume v = CodedVolume({8, 6, 5}, {1, 1, 2});
  const SliceImage s = Slice(v, Axis(1, 2));
  CHECK(s.width == 8);
  CHECK(s.height == 10);
  CHECK(s.pixel_mm == 1);
  // Rows are 1 mm apart, i.e. half a voxel along z.
  CHECK(s.dv[2] == Approx(0.5));
  CHECK(s.du[0] == Approx(1));
  // Row 1 is at z = 0.25 (voxel index), row 2 at z = 0.75 — interpolated between slices 0 and 1.
  CHECK(s.at(3, 1) == Approx(3 + 20 + 100 * 0.25));
  CHECK(s.at(3, 2) == Approx(3 + 20 + 100 * 0.75));
}

TEST_CASE("ExtractSlice oblique plane through a linear ramp returns the ramp", "[extract]") {
  for (const Vec3d& spacing : {Vec3d{1, 1, 1}, Vec3d{0.8, 1.0, 1.6}}) {
    const Dims dims{20, 24, 16};
    Volume v = MakeF32(dims, spacing);
    auto ramp = [](double x, double y, double z) { return 0.5 * x + 0.25 * y + 2 * z + 3; };
    for (int64_t z = 0; z < dims[2]; ++z) {
      for (int64_t y = 0; y < dims[1]; ++y) {
        for (int64_t x = 0; x < dims[0]; ++x) {
          v.as<float>()[(z * dims[1] + y) * dims[0] + x] = static_cast<float>(ramp(x, y, z));
        }
      }
    }
    SliceSpec spec;
    spec.oblique = true;
    spec.normal = {1, 2, 3};
    spec.d = 40;
    const SliceImage s = Slice(v, spec);
    INFO("spacing " << spacing[0] << "," << spacing[1] << "," << spacing[2]);
    CHECK(s.pixel_mm == Approx(std::min({spacing[0], spacing[1], spacing[2]})));
    // Square pixels in millimetres: du and dv orthogonal and pixel_mm long.
    double uu = 0, vv = 0, uv = 0;
    for (int a = 0; a < 3; ++a) {
      uu += s.du[a] * spacing[a] * s.du[a] * spacing[a];
      vv += s.dv[a] * spacing[a] * s.dv[a] * spacing[a];
      uv += s.du[a] * spacing[a] * s.dv[a] * spacing[a];
    }
    CHECK(std::sqrt(uu) == Approx(s.pixel_mm));
    CHECK(std::sqrt(vv) == Approx(s.pixel_mm));
    CHECK(uv == Approx(0).margin(1e-12));
    int checked = 0, worst_off_plane = 0;
    double worst = 0;
    for (int r = 0; r < s.height; ++r) {
      for (int c = 0; c < s.width; ++c) {
        double p[3];
        bool interior = true;
        for (int a = 0; a < 3; ++a) {
          p[a] = s.origin[a] + c * s.du[a] + r * s.dv[a];
          interior = interior && p[a] >= 0 && p[a] <= dims[a] - 1;
        }
        if (std::fabs(p[0] + 2 * p[1] + 3 * p[2] - 40) > 1e-9) ++worst_off_plane;
        if (!interior) continue;
        ++checked;
        worst = std::max(worst, std::fabs(s.at(c, r) - ramp(p[0], p[1], p[2])));
      }
    }
    CHECK(worst_off_plane == 0);
    CHECK(checked > 100);
    CHECK(worst < 1e-4);
    // Pixels beyond the volume are NaN, and there are some in the bounding rectangle of the cut.
    CHECK(std::count_if(s.values.begin(), s.values.end(), [](float f) { return std::isnan(f); }) > 0);
  }
}

TEST_CASE("ExtractSlice rejects a plane that misses the volume", "[extract]") {
  const Volume v = CodedVolume({7, 5, 4}, {1, 1, 1});
  SliceSpec spec;
  spec.oblique = true;
  spec.normal = {0, 0, 1};
  spec.d = 10;
  auto s = ExtractSlice(v, spec);
  REQUIRE(!s.ok());
  CHECK(s.status().code() == Code::kInvalidArgument);
  CHECK(s.status().message().find("does not cut the volume") != std::string::npos);
  CHECK(s.status().message().find("-0.5..3.5") != std::string::npos);
  spec.normal = {0, 0, 0};
  CHECK(ExtractSlice(v, spec).status().code() == Code::kInvalidArgument);
}

TEST_CASE("ExtractSlice fits an output size keeping square pixels", "[extract]") {
  const Volume v = CodedVolume({8, 6, 5}, {1, 1, 2});
  SliceSpec spec = Axis(1, 2);
  spec.width = 100;
  spec.height = 100;
  const SliceImage s = Slice(v, spec);
  CHECK(s.width == 100);
  CHECK(s.height == 100);
  CHECK(s.pixel_mm == Approx(0.1));  // 10 mm of z rows fill the height; 8 mm of x are centred
  CHECK(std::isnan(s.at(5, 50)));
  CHECK(std::isnan(s.at(94, 50)));
  CHECK(!std::isnan(s.at(11, 50)));
  CHECK(!std::isnan(s.at(88, 50)));
}

// ---- Window, level and colour maps -------------------------------------------------------------

TEST_CASE("Window maps level-W/2 to 0 and level+W/2 to 255", "[extract]") {
  const Window w{100, 50};
  CHECK(WindowByte(w, 75) == 0);
  CHECK(WindowByte(w, 125) == 255);
  CHECK(WindowByte(w, 0) == 0);
  CHECK(WindowByte(w, 1000) == 255);
  CHECK(WindowByte(w, 100) == 128);
  CHECK(WindowByte(w, 75 + 50.0 / 255) == 1);
  SliceImage s;
  s.width = 4;
  s.height = 1;
  s.values = {75, 125, 100, std::nanf("")};
  const xs::Canvas c = ApplyWindow(s, w, Colormap::kGrey);
  CHECK(c.pixel(0, 0)[0] == 0);
  CHECK(c.pixel(1, 0)[0] == 255);
  CHECK(c.pixel(2, 0)[1] == 128);
  CHECK(c.pixel(0, 0)[3] == 255);
  CHECK(c.pixel(3, 0)[3] == 0);  // outside the volume: transparent
}

TEST_CASE("FullRangeWindow and PercentileWindow", "[extract]") {
  const Volume v = CodedVolume({7, 5, 4}, {1, 1, 1});
  const Window full = FullRangeWindow(v);
  CHECK(full.level == Approx(0.5 * (0 + 346)));
  CHECK(full.width == Approx(346));
  SliceImage s;
  s.width = 101;
  s.height = 1;
  for (int i = 0; i <= 100; ++i) s.values.push_back(static_cast<float>(i));
  const Window p = PercentileWindow(s);
  CHECK(p.level == Approx(50));
  CHECK(p.width == Approx(98));
}

TEST_CASE("Colormaps run from their dark end to their light end", "[extract]") {
  using C = std::array<uint8_t, 3>;
  CHECK(MapColor(Colormap::kGrey, 0) == C{0, 0, 0});
  CHECK(MapColor(Colormap::kGrey, 1) == C{255, 255, 255});
  CHECK(MapColor(Colormap::kHot, 0) == C{0, 0, 0});
  CHECK(MapColor(Colormap::kHot, 1.0 / 3) == C{255, 0, 0});
  CHECK(MapColor(Colormap::kHot, 1) == C{255, 255, 255});
  CHECK(MapColor(Colormap::kBone, 0) == C{0, 0, 0});
  CHECK(MapColor(Colormap::kBone, 1) == C{255, 255, 255});
  const C bone_dark = MapColor(Colormap::kBone, 0.25);
  CHECK(bone_dark[2] > bone_dark[0]);  // blue-tinted
  CHECK(MapColor(Colormap::kCool, 0) == C{0, 255, 255});
  CHECK(MapColor(Colormap::kCool, 1) == C{255, 0, 255});
  Colormap map;
  CHECK(ParseColormap("gray", &map));
  CHECK(map == Colormap::kGrey);
  CHECK(ParseColormap("bone", &map));
  CHECK(std::string(ColormapName(map)) == "bone");
  CHECK(!ParseColormap("jet", &map));
}

// ---- The tools ---------------------------------------------------------------------------------

namespace {
std::string WriteCodedVolume(const test::TempDir& dir, const Vec3d& spacing) {
  const std::string path = dir.file("vol.nrrd");
  REQUIRE(WriteNrrd(CodedVolume({20, 16, 10}, spacing), path).ok());
  return path;
}
}  // namespace

TEST_CASE("shastra slice writes a PNG that ReadPng reads with the slice size", "[extract]") {
  test::TempDir dir;
  const std::string vol = WriteCodedVolume(dir, {1, 1, 2});
  const std::string out = dir.file("y.png");
  auto r = test::RunShastra({"slice", vol, "--axis", "y", "-o", out});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  CHECK(r.out.find(out) != std::string::npos);
  CHECK(r.out.find("20x20") != std::string::npos);
  CHECK(r.out.find("window") != std::string::npos);
  CHECK(std::count(r.out.begin(), r.out.end(), '\n') == 1);
  auto png = xs::ReadPng(out);
  REQUIRE(png.ok());
  CHECK(png->width == 20);
  CHECK(png->height == 20);

  // Oblique, auto window, colour map and size.
  const std::string out2 = dir.file("o.png");
  r = test::RunShastra({"slice", vol, "--plane", "1,1,1,20", "--auto-window", "--colormap", "hot", "--size",
                        "64x48", "-o", out2});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  png = xs::ReadPng(out2);
  REQUIRE(png.ok());
  CHECK(png->width == 64);
  CHECK(png->height == 48);
}

TEST_CASE("shastra slice writes the z slice's voxel values through an explicit window", "[extract]") {
  test::TempDir dir;
  const std::string vol = WriteCodedVolume(dir, {1, 1, 1});
  const std::string out = dir.file("z.png");
  // Window 0..255 makes each byte the voxel value (slice 1 holds 100..269).
  auto r = test::RunShastra({"slice", vol, "--index", "1", "--window", "255", "--level", "127.5", "-o", out});
  INFO(r.err);
  REQUIRE(r.exit_code == 0);
  auto png = xs::ReadPng(out);
  REQUIRE(png.ok());
  CHECK(png->pixel(0, 0)[0] == 100);
  CHECK(png->pixel(5, 10)[0] == 205);  // 5 + 10 * 10 + 100
}

TEST_CASE("shastra slice rejects a bad --axis with exit status 2", "[extract]") {
  test::TempDir dir;
  const std::string vol = WriteCodedVolume(dir, {1, 1, 1});
  auto r = test::RunShastra({"slice", vol, "--axis", "w", "-o", dir.file("a.png")});
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("shastra slice: error: --axis") != std::string::npos);
  CHECK(r.err.find("'w'") != std::string::npos);
}

TEST_CASE("shastra slice names a missing file with exit status 1", "[extract]") {
  test::TempDir dir;
  const std::string missing = dir.file("no-such-volume.nrrd");
  auto r = test::RunShastra({"slice", missing, "-o", dir.file("a.png")});
  CHECK(r.exit_code == 1);
  CHECK(r.err.find(missing) != std::string::npos);
}

TEST_CASE("shastra slice rejects an out-of-range --index naming the valid range", "[extract]") {
  test::TempDir dir;
  const std::string vol = WriteCodedVolume(dir, {1, 1, 1});
  auto r = test::RunShastra({"slice", vol, "--axis", "y", "--index", "16", "-o", dir.file("a.png")});
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("--index") != std::string::npos);
  CHECK(r.err.find("0..15") != std::string::npos);
  r = test::RunShastra({"slice", vol, "--plane", "0,0,1,50", "-o", dir.file("a.png")});
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("--plane") != std::string::npos);
}

TEST_CASE("shastra iso prints the triangle count", "[extract]") {
  test::TempDir dir;
  const Volume sphere = SphereVolume({24, 24, 24}, {1, 1, 1}, {11.5, 11.7, 11.2}, 8);
  const std::string vol = dir.file("sphere.nrrd");
  REQUIRE(WriteNrrd(sphere, vol).ok());
  const Mesh m = Extract(sphere, 0.0);
  for (const char* name : {"m.ply", "m.obj", "m.stl"}) {
    const std::string out = dir.file(name);
    auto r = test::RunShastra({"iso", vol, "--value", "0", "-o", out});
    INFO(r.err);
    REQUIRE(r.exit_code == 0);
    CHECK(r.out.find(std::to_string(m.triangle_count()) + " triangles") != std::string::npos);
    CHECK_THAT(r.out, Catch::Contains("; marching cubes ") && Catch::Contains(" s, writing "));
    auto back = ReadMesh(out);
    REQUIRE(back.ok());
    CHECK(back->triangle_count() == m.triangle_count());
  }
}

TEST_CASE("shastra iso rejects a missing --value and an unknown mesh extension", "[extract]") {
  test::TempDir dir;
  const std::string vol = WriteCodedVolume(dir, {1, 1, 1});
  auto r = test::RunShastra({"iso", vol, "-o", dir.file("m.ply")});
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("--value") != std::string::npos);
  r = test::RunShastra({"iso", vol, "--value", "100", "-o", dir.file("m.xyz")});
  CHECK(r.exit_code == 2);
  CHECK(r.err.find("-o") != std::string::npos);
  CHECK(r.err.find(".ply, .obj or .stl") != std::string::npos);
}

TEST_CASE("MarchingCubes on CThead at 1200 is manifold in the interior", "[extract][long]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data is absent (a fresh clone): the CThead mesh is not checked");
    return;
  }
  auto v = ReadVolume(data + "/CThead.nhdr");
  REQUIRE(v.ok());
  const Mesh m = Extract(v.value(), 1200);
  CHECK(m.triangle_count() > 100000);
  CHECK(WindingAgreesWithNormals(m) > 0.95);
  const Defects d = FindDefects(m, v.value());
  CHECK(d.open_interior == 0);
  CHECK(d.misoriented == 0);
  CHECK(d.overused == 0);
}

}  // namespace shastra
