// Patient orientation: what each reader takes from its file, --orient, the named views and the
// slices' reading convention, on one phantom patient with a marker stored in several voxel layouts.
#include <catch2/catch.hpp>

#include <nifti1.h>

#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "tests/test_util.h"
#include "volume/extract.h"
#include "volume/mapped.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra {
namespace {

using test::TempDir;

constexpr int kN = 32;

// The patient, in LPS index space (x toward left, y toward posterior, z toward superior): a faint
// head (10) with a bright marker (220) toward the patient's left, anterior and superior.
uint8_t Patient(int x, int y, int z) {
  const double dx = x - 24, dy = y - 8, dz = z - 24;
  if (dx * dx + dy * dy + dz * dz <= 16) return 220;
  const double hx = x - 15.5, hy = y - 15.5, hz = z - 15.5;
  return hx * hx + hy * hy + hz * hz <= 12 * 12 ? 10 : 0;
}

// The patient stored with voxel axis j pointing toward patient direction code[j] (an axis-aligned
// code such as "RAS" or "LPI"): the voxels, x fastest.
std::string Stored(const Axes& axes) {
  std::string out(static_cast<size_t>(kN) * kN * kN, '\0');
  for (int i2 = 0; i2 < kN; ++i2)
    for (int i1 = 0; i1 < kN; ++i1)
      for (int i0 = 0; i0 < kN; ++i0) {
        const int i[3] = {i0, i1, i2};
        int p[3] = {0, 0, 0};
        for (int j = 0; j < 3; ++j)
          for (int k = 0; k < 3; ++k) {
            if (axes[j][k] > 0.5) p[k] = i[j];
            if (axes[j][k] < -0.5) p[k] = kN - 1 - i[j];
          }
        out[(static_cast<size_t>(i2) * kN + i1) * kN + i0] = static_cast<char>(Patient(p[0], p[1], p[2]));
      }
  return out;
}

std::string Vec(const Vec3d& v) {
  char b[96];
  std::snprintf(b, sizeof b, "(%g,%g,%g)", v[0], v[1], v[2]);
  return b;
}

// The stored patient in each reader's own way of saying where the axes point.
std::string WriteNrrdAs(const TempDir& dir, const std::string& code) {
  const Axes a = ParseOrientation(code).value();
  const std::string path = dir.file(code + ".nrrd");
  test::WriteFile(path, "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 32 32 32\nspace: left-posterior-superior\n"
                        "space directions: " + Vec(a[0]) + " " + Vec(a[1]) + " " + Vec(a[2]) + "\nencoding: raw\n\n" +
                            Stored(a));
  return path;
}

std::string WriteNiftiAs(const TempDir& dir, const std::string& code) {
  const Axes a = ParseOrientation(code).value();
  nifti_1_header h;
  std::memset(&h, 0, sizeof h);
  h.sizeof_hdr = 348;
  h.dim[0] = 3, h.dim[1] = h.dim[2] = h.dim[3] = kN;
  for (int i = 4; i < 8; ++i) h.dim[i] = 1;
  h.datatype = DT_UINT8, h.bitpix = 8;
  for (int i = 0; i < 4; ++i) h.pixdim[i] = 1;
  h.vox_offset = 352, h.scl_slope = 1;
  h.sform_code = 1;  // the sform's columns: each axis's direction, in NIfTI's RAS
  for (int j = 0; j < 3; ++j) h.srow_x[j] = static_cast<float>(-a[j][0]), h.srow_y[j] = static_cast<float>(-a[j][1]),
                              h.srow_z[j] = static_cast<float>(a[j][2]);
  std::memcpy(h.magic, "n+1\0", 4);
  const std::string path = dir.file(code + ".nii");
  test::WriteFile(path, std::string(reinterpret_cast<const char*>(&h), sizeof h) + std::string(4, '\0') + Stored(a));
  return path;
}

std::string WriteMetaAs(const TempDir& dir, const std::string& code) {
  const Axes a = ParseOrientation(code).value();
  std::string m;
  for (const auto& v : a) m += " " + std::to_string(v[0]) + " " + std::to_string(v[1]) + " " + std::to_string(v[2]);
  const std::string path = dir.file(code + ".mha");
  test::WriteFile(path, "ObjectType = Image\nNDims = 3\nDimSize = 32 32 32\nTransformMatrix =" + m +
                            "\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + Stored(a));
  return path;
}

// The centre of the bright (marker) pixels of a PNG, in fractions of its width and height.
std::array<double, 2> MarkerAt(const std::string& png) {
  auto c = xs::ReadPng(png);
  REQUIRE(c.ok());
  double sx = 0, sy = 0, n = 0;
  for (int y = 0; y < c->height; ++y)
    for (int x = 0; x < c->width; ++x) {
      if (c->pixel(x, y)[1] > 150) sx += x + 0.5, sy += y + 0.5, n += 1;
    }
  REQUIRE(n > 0);
  return {sx / n / c->width, sy / n / c->height};
}

TEST_CASE("Every reader takes the patient orientation its file gives; info shows it; --orient overrides", "[orient][io]") {
  TempDir dir;
  for (const char* code : {"LPS", "RAS", "LPI", "RAI", "PLS"}) {
    for (const std::string& path : {WriteNrrdAs(dir, code), WriteNiftiAs(dir, code), WriteMetaAs(dir, code)}) {
      INFO(path);
      auto v = ReadVolume(path);
      REQUIRE(v.ok());
      CHECK(v->oriented);
      CHECK(OrientationCode(v->axes) == code);
      auto m = MappedVolume::Open(path);  // data by reference: the same geometry
      REQUIRE(m.ok());
      CHECK(OrientationCode(m.value()->geometry().axes) == code);
    }
  }
  auto info = test::RunShastra({"info", dir.file("LPI.nrrd")});
  CHECK_THAT(info.out, Catch::Contains("orientation: LPI, axial slices (from the file)"));
  info = test::RunShastra({"info", dir.file("PLS.nii")});
  CHECK_THAT(info.out, Catch::Contains("orientation: PLS, axial slices (from the file)"));
  // A file that says nothing: the LPS assumption, said so; --orient sets it.
  test::WriteFile(dir.file("plain.nrrd"), "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 32 32 32\nencoding: raw\n\n" +
                                              Stored(kLpsAxes));
  info = test::RunShastra({"info", dir.file("plain.nrrd")});
  CHECK_THAT(info.out, Catch::Contains("orientation: LPS, axial slices (assumed: the file does not say"));
  info = test::RunShastra({"info", dir.file("plain.nrrd"), "--orient", "lai"});
  CHECK_THAT(info.out, Catch::Contains("orientation: LAI, axial slices (--orient)"));
  auto bad = test::RunShastra({"info", dir.file("plain.nrrd"), "--orient", "LLS"});
  CHECK(bad.exit_code != 0);
  CHECK_THAT(bad.err, Catch::Contains("two letters name the same direction"));
  // ITK's AnatomicalOrientation names where each axis comes from: RAI is the LPS identity.
  test::WriteFile(dir.file("anat.mha"), "NDims = 3\nDimSize = 32 32 32\nAnatomicalOrientation = RAS\n"
                                        "ElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + Stored(kLpsAxes));
  CHECK(OrientationCode(ReadVolume(dir.file("anat.mha"))->axes) == "LPI");
  // A NRRD in a space that is not the patient's says nothing about the patient.
  test::WriteFile(dir.file("scanner.nrrd"), "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 32 32 32\nspace: scanner-xyz\n"
                                            "space directions: (-1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n\n" + Stored(kLpsAxes));
  CHECK_FALSE(ReadVolume(dir.file("scanner.nrrd"))->oriented);
  // Written back as NRRD, an oriented volume keeps its orientation.
  auto lpi = ReadVolume(dir.file("LPI.nii"));
  REQUIRE(lpi.ok());
  REQUIRE(WriteNrrd(lpi.value(), dir.file("copy.nrrd")).ok());
  auto copy = ReadVolume(dir.file("copy.nrrd"));
  REQUIRE(copy.ok());
  CHECK(OrientationCode(copy->axes) == "LPI");
  CHECK(copy->data == lpi->data);
}

TEST_CASE("render --view shows the patient from that side whatever the voxel layout; slices read radiologically",
          "[orient][render][cli]") {
  TempDir dir;
  // Where the marker (patient's left, anterior, superior) must appear: x, y in the image.
  struct Expect {
    const char* view;
    bool right, top;
  };
  const Expect expect[] = {{"anterior", true, true},  // facing the patient: their left on our right
                           {"posterior", false, true},
                           {"left", false, true},      // from their left: anterior on our left
                           {"right", true, true},
                           {"superior", false, true},  // from above, anterior up: their left on our left
                           {"inferior", true, true}};
  std::vector<std::string> files;
  for (const char* code : {"LPS", "RAS", "LPI", "PIR"}) files.push_back(WriteNrrdAs(dir, code));
  files.push_back(WriteNiftiAs(dir, "RAI"));
  files.push_back(WriteMetaAs(dir, "ALS"));
  for (const std::string& file : files) {
    for (const Expect& e : expect) {
      INFO(file << " from " << e.view);
      const std::string out = dir.file("v.png");
      auto r = test::RunShastra({"render", file, "--view", e.view, "--tf", "grey", "--size", "64x64", "-o", out});
      REQUIRE(r.exit_code == 0);
      const auto at = MarkerAt(out);
      CHECK((at[0] > 0.55) == e.right);
      CHECK((at[0] < 0.45) == !e.right);
      CHECK((at[1] < 0.45) == e.top);
    }
    // Radiological slices: coronal through the marker has the patient's left on the right, superior
    // up; axial has anterior up; --neurological mirrors them.
    auto v = ReadVolume(file);
    REQUIRE(v.ok());
    for (const char* section : {"coronal", "axial"}) {
      INFO(file << " " << section);
      const int axis = SectionAxis(v->axes, section);
      const int patient_axis = std::string(section) == "coronal" ? 1 : 2;
      const int at_patient = patient_axis == 1 ? 8 : 24;  // through the marker
      const int index = v->axes[axis][patient_axis] > 0 ? at_patient : kN - 1 - at_patient;
      for (const bool neuro : {false, true}) {
        std::vector<std::string> args = {"slice", file, "--section", section, "--index", std::to_string(index),
                                         "--window", "100", "--level", "150", "-o", dir.file("s.png")};
        if (neuro) args.push_back("--neurological");
        auto s = test::RunShastra(args);
        REQUIRE(s.exit_code == 0);
        CHECK_THAT(s.out, Catch::Contains(std::string(section) + ", " + (neuro ? "neurological" : "radiological")));
        const auto m = MarkerAt(dir.file("s.png"));
        CHECK((m[0] > 0.55) == !neuro);  // the patient's left: right radiologically
        CHECK(m[1] < 0.45);              // superior (coronal) or anterior (axial) up
      }
    }
  }
  // A cutaway of a patient's side removes that side whatever the layout: the left half takes the
  // marker (on the left) away, the right half leaves it.
  for (const std::string& file : files) {
    INFO(file);
    const std::string out = dir.file("cut.png");
    for (const char* side : {"side:left", "side:right:50%", "side:anterior:40%", "side:inferior"}) {
      INFO(side);
      REQUIRE(test::RunShastra({"render", file, "--cutaway", side, "--tf", "grey", "--size", "64x64", "-o", out}).exit_code == 0);
      auto c = xs::ReadPng(out);
      REQUIRE(c.ok());
      int bright = 0;
      for (int y = 0; y < c->height; ++y)
        for (int x = 0; x < c->width; ++x) bright += c->pixel(x, y)[1] > 150;
      const bool gone = std::string(side) == "side:left" || std::string(side) == "side:anterior:40%";
      CHECK((bright == 0) == gone);
    }
  }
  auto bad_side = test::RunShastra({"render", files[0], "--cutaway", "side:front", "-o", dir.file("x.png")});
  CHECK(bad_side.exit_code == 2);
  CHECK_THAT(bad_side.err, Catch::Contains("the side is anterior, posterior"));
  // A volume without orientation looks as before: the default view is the unframed camera.
  const std::string plain = dir.file("plain.nrrd");
  test::WriteFile(plain, "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 32 32 32\nencoding: raw\n\n" + Stored(kLpsAxes));
  REQUIRE(test::RunShastra({"render", plain, "--tf", "grey", "--size", "64x64", "-o", dir.file("a.png")}).exit_code == 0);
  REQUIRE(test::RunShastra({"render", files[0], "--tf", "grey", "--size", "64x64", "-o", dir.file("b.png")}).exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("a.png")) == test::ReadFileBytes(dir.file("b.png")));
  auto bad = test::RunShastra({"render", plain, "--view", "front", "-o", dir.file("x.png")});
  CHECK(bad.exit_code == 2);
  CHECK_THAT(bad.err, Catch::Contains("anterior, posterior, left, right, superior or inferior"));
}

TEST_CASE("A named view renders the same on render servers as here, mirrored grids included", "[orient][renderd]") {
  TempDir dir;
  test::Process server;
  const std::string addr = test::StartDaemon(&server, "renderd", {"--threads", "1"}, dir.file("r.log"));
  REQUIRE(!addr.empty());
  for (const char* code : {"LPI", "PIR"}) {
    const std::string file = WriteNrrdAs(dir, code);
    for (const char* view : {"left", "superior"}) {
      INFO(code << " from " << view);
      const std::vector<std::string> common = {"render", file, "--view", view, "--azimuth", "20", "--elevation", "10",
                                               "--size", "48x48", "--tf", "grey"};
      auto args = common;
      args.insert(args.end(), {"-o", dir.file("here.png")});
      REQUIRE(test::RunShastra(args).exit_code == 0);
      args = common;
      args.insert(args.end(), {"--servers", addr, "-o", dir.file("there.png")});
      REQUIRE(test::RunShastra(args).exit_code == 0);
      CHECK(test::ReadFileBytes(dir.file("here.png")) == test::ReadFileBytes(dir.file("there.png")));
    }
  }
}

}  // namespace
}  // namespace shastra
