// ReadDicomSeries against series written here with GDCM's own writer: known voxels, known
// geometry, and the damaged or ambiguous directories a user really has.
#include <catch2/catch.hpp>

#include <array>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <functional>
#include <string>
#include <vector>

#include <gdcmDataElement.h>
#include <gdcmImage.h>
#include <gdcmImageChangeTransferSyntax.h>
#include <gdcmImageWriter.h>
#include <gdcmReader.h>
#include <gdcmSequenceOfItems.h>
#include <gdcmTag.h>
#include <gdcmWriter.h>

#include "tests/test_util.h"
#include "volume/extract.h"
#include "volume/volume.h"

namespace shastra {
namespace {

constexpr const char* kSeriesA = "1.2.826.0.1.3680043.2.1125.7.1";
constexpr const char* kSeriesB = "1.2.826.0.1.3680043.2.1125.7.2";
constexpr const char* kCtImageStorage = "1.2.840.10008.5.1.4.1.1.2";

struct SliceSpec {
  int cols = 4, rows = 3;
  bool is_signed = false;  // 16-bit pixels, signed or not
  std::vector<int32_t> values;                    // rows*cols, row by row
  Vec3d ipp{0, 0, 0};
  std::array<double, 6> iop{1, 0, 0, 0, 1, 0};
  double row_spacing = 0.7, col_spacing = 0.5;    // PixelSpacing = row\col
  int instance = 1;
  std::string series = kSeriesA;
  double slope = 1, intercept = 0;
  gdcm::TransferSyntax::TSType syntax = gdcm::TransferSyntax::ExplicitVRLittleEndian;
  bool monochrome1 = false;  // PhotometricInterpretation MONOCHROME1 instead of MONOCHROME2
};

// The value this suite stores at (x, y) of the slice that belongs at z.
int32_t Pattern(int x, int y, int z, int cols) { return 100 * z + y * cols + x; }

SliceSpec PatternSlice(int z, double z_mm, int cols = 4, int rows = 3) {
  SliceSpec s;
  s.cols = cols;
  s.rows = rows;
  s.ipp = {-10, 20, z_mm};
  for (int y = 0; y < s.rows; ++y)
    for (int x = 0; x < s.cols; ++x) s.values.push_back(Pattern(x, y, z, s.cols));
  return s;
}

void InsertText(gdcm::DataSet& ds, uint16_t group, uint16_t element, gdcm::VR vr, const std::string& text) {
  gdcm::DataElement de(gdcm::Tag(group, element));
  de.SetVR(vr);
  std::string padded = text.size() % 2 ? text + (vr == gdcm::VR::UI ? '\0' : ' ') : text;
  de.SetByteValue(padded.data(), static_cast<uint32_t>(padded.size()));
  ds.Replace(de);
}

void WriteSlice(const std::string& path, const SliceSpec& s) {
  REQUIRE(s.values.size() == static_cast<size_t>(s.rows * s.cols));
  gdcm::ImageWriter writer;
  gdcm::Image& image = writer.GetImage();
  image.SetNumberOfDimensions(2);
  image.SetDimension(0, s.cols);
  image.SetDimension(1, s.rows);
  image.SetPixelFormat(s.is_signed ? gdcm::PixelFormat::INT16 : gdcm::PixelFormat::UINT16);
  image.SetPhotometricInterpretation(s.monochrome1 ? gdcm::PhotometricInterpretation::MONOCHROME1
                                                   : gdcm::PhotometricInterpretation::MONOCHROME2);
  image.SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
  std::vector<uint8_t> bytes(s.values.size() * 2);
  for (size_t i = 0; i < s.values.size(); ++i) {
    if (s.is_signed) {
      int16_t v = static_cast<int16_t>(s.values[i]);
      std::memcpy(&bytes[2 * i], &v, 2);
    } else {
      uint16_t v = static_cast<uint16_t>(s.values[i]);
      std::memcpy(&bytes[2 * i], &v, 2);
    }
  }
  gdcm::DataElement pixels(gdcm::Tag(0x7FE0, 0x0010));
  pixels.SetByteValue(reinterpret_cast<const char*>(bytes.data()), static_cast<uint32_t>(bytes.size()));
  image.SetDataElement(pixels);
  for (unsigned i = 0; i < 3; ++i) image.SetOrigin(i, s.ipp[i]);
  image.SetDirectionCosines(s.iop.data());
  image.SetSpacing(0, s.col_spacing);
  image.SetSpacing(1, s.row_spacing);
  image.SetSpacing(2, 1);
  image.SetSlope(s.slope);
  image.SetIntercept(s.intercept);

  gdcm::DataSet& ds = writer.GetFile().GetDataSet();
  InsertText(ds, 0x0008, 0x0016, gdcm::VR::UI, kCtImageStorage);
  InsertText(ds, 0x0008, 0x0060, gdcm::VR::CS, "CT");
  InsertText(ds, 0x0028, 0x0004, gdcm::VR::CS, s.monochrome1 ? "MONOCHROME1" : "MONOCHROME2");
  InsertText(ds, 0x0020, 0x000E, gdcm::VR::UI, s.series);
  InsertText(ds, 0x0020, 0x0013, gdcm::VR::IS, std::to_string(s.instance));

  if (s.syntax != gdcm::TransferSyntax::ExplicitVRLittleEndian) {
    gdcm::ImageChangeTransferSyntax change;
    change.SetTransferSyntax(s.syntax);
    change.SetInput(image);
    REQUIRE(change.Change());
    writer.SetImage(change.GetOutput());
  }
  writer.SetFileName(path.c_str());
  REQUIRE(writer.Write());
}

struct TextElement {
  uint16_t group, element;
  gdcm::VR vr;
  std::string text;
};

// Rewrites a file without some top-level elements (what some exporters leave out) and with others
// added or replaced.
void EditElements(const std::string& path, const std::vector<gdcm::Tag>& remove,
                  const std::vector<TextElement>& set = {}) {
  gdcm::Reader reader;
  reader.SetFileName(path.c_str());
  REQUIRE(reader.Read());
  for (const gdcm::Tag& t : remove) reader.GetFile().GetDataSet().Remove(t);
  for (const TextElement& e : set) InsertText(reader.GetFile().GetDataSet(), e.group, e.element, e.vr, e.text);
  gdcm::Writer writer;
  writer.SetFile(reader.GetFile());
  writer.SetFileName(path.c_str());
  REQUIRE(writer.Write());
}

bool Contains(const std::string& text, const std::string& part) { return text.find(part) != std::string::npos; }

void CheckPattern(const Volume& v, int depth, int cols = 4, int rows = 3) {
  REQUIRE(v.dims == Dims{cols, rows, depth});
  for (int z = 0; z < depth; ++z)
    for (int y = 0; y < rows; ++y)
      for (int x = 0; x < cols; ++x) REQUIRE(v.value(x, y, z) == Pattern(x, y, z, cols));
}

TEST_CASE("DicomSeries orders slices by position", "[dicom]") {
  test::TempDir dir;
  // Slice z belongs at 5 + 2.5*z mm; the file names and InstanceNumbers both lie about the order.
  const int kNameOf[5] = {3, 0, 4, 1, 2};
  const int kInstanceOf[5] = {2, 5, 1, 4, 3};
  for (int z = 0; z < 5; ++z) {
    SliceSpec s = PatternSlice(z, 5 + 2.5 * z);
    s.instance = kInstanceOf[z];
    WriteSlice(dir.file("IM" + std::to_string(kNameOf[z]) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kU16);
  CheckPattern(v.value(), 5);
  CHECK(v->spacing[0] == Approx(0.5));  // column spacing: PixelSpacing[1]
  CHECK(v->spacing[1] == Approx(0.7));  // row spacing: PixelSpacing[0]
  CHECK(v->spacing[2] == Approx(2.5));  // from the IPP gaps, not SliceThickness
  CHECK(v->origin[0] == Approx(-10));
  CHECK(v->origin[1] == Approx(20));
  CHECK(v->origin[2] == Approx(5));
  // The patient orientation: rows toward the left, columns toward posterior, slices upward.
  CHECK(v->oriented);
  CHECK(OrientationCode(v->axes) == "LPS");
  CHECK(SlicePlane(v->axes) == "axial");
}

TEST_CASE("DicomSeries sorts along the normal of a coronal orientation", "[dicom]") {
  test::TempDir dir;
  // Rows run along +x, columns along -z: the normal is +y. z is constant, y carries the order.
  for (int z = 0; z < 4; ++z) {
    SliceSpec s = PatternSlice(z, 0);
    s.iop = {1, 0, 0, 0, 0, -1};
    s.ipp = {0, -30.0 + 1.25 * z, 40};
    s.instance = 4 - z;
    WriteSlice(dir.file("s" + std::to_string(3 - z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 4);
  CHECK(v->spacing[2] == Approx(1.25));
  CHECK(v->origin[1] == Approx(-30));
  // x toward the left, y (the columns) toward inferior, z (the slices) toward posterior.
  CHECK(v->oriented);
  CHECK(OrientationCode(v->axes) == "LIP");
  CHECK(SlicePlane(v->axes) == "coronal");
  CHECK(SectionAxis(v->axes, "coronal") == 2);
  CHECK(SectionAxis(v->axes, "axial") == 1);
}

TEST_CASE("DicomSeries orders by InstanceNumber without ImagePositionPatient", "[dicom]") {
  test::TempDir dir;
  const int kNameOf[3] = {2, 0, 1};
  for (int z = 0; z < 3; ++z) {
    SliceSpec s = PatternSlice(z, 0);  // same IPP everywhere, but it is removed below
    s.instance = 10 + z;
    const std::string path = dir.file("n" + std::to_string(kNameOf[z]));
    WriteSlice(path, s);
    EditElements(path, {gdcm::Tag(0x0020, 0x0032)}, {{0x0018, 0x0088, gdcm::VR::DS, "3.5"}});
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 3);
  CHECK(v->spacing[2] == Approx(3.5));  // SpacingBetweenSlices, as there are no positions
  CHECK(v->origin == Vec3d{0, 0, 0});
  CHECK_FALSE(v->oriented);  // no positions: which way the slices run is not known
}

TEST_CASE("DicomSeries applies rescale slope and intercept as i16 Hounsfield units", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 3; ++z) {
    SliceSpec s = PatternSlice(z, 1.0 * z);
    s.intercept = -1024;
    s.slope = z == 2 ? 2 : 1;  // slopes may differ per slice
    WriteSlice(dir.file("ct" + std::to_string(z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->value(0, 0, 0) == -1024);
  CHECK(v->value(3, 2, 1) == Pattern(3, 2, 1, 4) - 1024);
  CHECK(v->value(1, 1, 2) == 2 * Pattern(1, 1, 2, 4) - 1024);
  CHECK(v->spacing[2] == Approx(1));
}

TEST_CASE("DicomSeries gives f32 for a fractional rescale slope", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 2; ++z) {
    SliceSpec s = PatternSlice(z, 3.0 * z);
    s.slope = 0.25;
    s.intercept = -1.5;
    WriteSlice(dir.file("pet" + std::to_string(z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kF32);
  CHECK(v->value(2, 1, 1) == Approx(0.25 * Pattern(2, 1, 1, 4) - 1.5));
  CHECK(v->spacing[2] == Approx(3));
}

TEST_CASE("DicomSeries keeps signed pixels as i16", "[dicom]") {
  test::TempDir dir;
  SliceSpec s = PatternSlice(0, 0);
  s.is_signed = true;
  s.values[5] = -2000;
  WriteSlice(dir.file("one.dcm"), s);
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->dims == Dims{4, 3, 1});
  CHECK(v->value(1, 1, 0) == -2000);
  CHECK(v->value(2, 1, 0) == Pattern(2, 1, 0, 4));
}

TEST_CASE("DicomSeries decodes the common transfer syntaxes", "[dicom]") {
  const auto syntax = GENERATE(gdcm::TransferSyntax::ImplicitVRLittleEndian, gdcm::TransferSyntax::ExplicitVRBigEndian,
                               gdcm::TransferSyntax::RLELossless, gdcm::TransferSyntax::JPEGLosslessProcess14_1,
                               gdcm::TransferSyntax::JPEGLSLossless, gdcm::TransferSyntax::JPEG2000Lossless,
                               gdcm::TransferSyntax::DeflatedExplicitVRLittleEndian);
  INFO("transfer syntax " << gdcm::TransferSyntax::GetTSString(syntax));
  test::TempDir dir;
  for (int z = 0; z < 3; ++z) {
    SliceSpec s = PatternSlice(z, 2.0 * z, 32, 24);  // OpenJPEG needs more than a few pixels
    s.syntax = syntax;
    WriteSlice(dir.file("c" + std::to_string(z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  INFO((v.ok() ? "" : v.status().message()));
  REQUIRE(v.ok());
  CheckPattern(v.value(), 3, 32, 24);
}

TEST_CASE("DicomSeries reads files without the DICM preamble", "[dicom]") {
  // Old exports hold a bare implicit-VR data set: no 128-byte preamble, no meta header.
  test::TempDir dir;
  for (int z = 0; z < 2; ++z) {
    SliceSpec s = PatternSlice(z, 2.0 * z);
    s.syntax = gdcm::TransferSyntax::ImplicitVRLittleEndian;
    const std::string path = dir.file("bare" + std::to_string(z));
    WriteSlice(path, s);
    const std::string whole = test::ReadFileBytes(path);
    size_t at = 132;  // skip the group 0002 elements (explicit VR little endian)
    while (at + 8 <= whole.size() && whole[at] == 2 && whole[at + 1] == 0) {
      const std::string vr = whole.substr(at + 4, 2);
      auto u = [&](size_t i) { return static_cast<uint32_t>(static_cast<uint8_t>(whole[i])); };
      if (vr == "OB" || vr == "UN" || vr == "SQ" || vr == "UT") {
        at += 12 + (u(at + 8) | u(at + 9) << 8 | u(at + 10) << 16 | u(at + 11) << 24);
      } else {
        at += 8 + (u(at + 6) | u(at + 7) << 8);
      }
    }
    REQUIRE(whole.substr(at, 2) == std::string("\x08\x00", 2));
    test::WriteFile(path, whole.substr(at));
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 2);
  CHECK(v->spacing[2] == Approx(2));
}

TEST_CASE("DicomSeries ignores files that are not DICOM", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 3; ++z) WriteSlice(dir.file("slice" + std::to_string(z) + ".dcm"), PatternSlice(z, 1.5 * z));
  test::WriteFile(dir.file("README.txt"), "exported by the scanner console\n");
  test::WriteFile(dir.file("thumbs.db"), std::string(300, '\x7f'));
  test::WriteFile(dir.file("empty"), "");
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 3);
  CHECK(v->spacing[2] == Approx(1.5));
}

TEST_CASE("DicomSeries picks the series with the most slices", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 3; ++z) WriteSlice(dir.file("a" + std::to_string(z)), PatternSlice(z, z));
  for (int z = 0; z < 2; ++z) {
    SliceSpec s = PatternSlice(z + 7, z);
    s.series = kSeriesB;
    WriteSlice(dir.file("b" + std::to_string(z)), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 3);
}

TEST_CASE("DicomSeries rejects two series of equal size", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 2; ++z) {
    WriteSlice(dir.file("a" + std::to_string(z)), PatternSlice(z, z));
    SliceSpec s = PatternSlice(z, z);
    s.series = kSeriesB;
    WriteSlice(dir.file("b" + std::to_string(z)), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kUnsupported);
  const std::string& m = v.status().message();
  CHECK(Contains(m, std::string(kSeriesA) + " (2 slices)"));
  CHECK(Contains(m, std::string(kSeriesB) + " (2 slices)"));
  CHECK(Contains(m, "put one series per directory"));
}

TEST_CASE("DicomSeries reads through ReadVolume given a directory", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 2; ++z) WriteSlice(dir.file(std::to_string(z) + ".dcm"), PatternSlice(z, 4.0 * z));
  auto v = ReadVolume(dir.path());
  REQUIRE(v.ok());
  CheckPattern(v.value(), 2);
  CHECK(v->spacing[2] == Approx(4));
  // A single .dcm file stands for its directory.
  auto w = ReadVolume(dir.file("1.dcm"));
  REQUIRE(w.ok());
  CHECK(w->dims == Dims{4, 3, 2});
}

TEST_CASE("DicomSeries rejects an empty directory", "[dicom]") {
  test::TempDir dir;
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kNotFound);
  CHECK(v.status().message() == dir.path() + ": no DICOM images found (0 files looked at)");
}

TEST_CASE("DicomSeries rejects a directory of non-DICOM files", "[dicom]") {
  test::TempDir dir;
  test::WriteFile(dir.file("notes.txt"), "hello\n");
  test::WriteFile(dir.file("blob.bin"), std::string(4096, '\0'));
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kNotFound);
  CHECK(Contains(v.status().message(), dir.path() + ": no DICOM images found (2 files looked at)"));
}

TEST_CASE("DicomSeries rejects a missing directory", "[dicom]") {
  test::TempDir dir;
  auto v = ReadDicomSeries(dir.file("nope"));
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kNotFound);
  CHECK(Contains(v.status().message(), "no such directory"));
}

TEST_CASE("DicomSeries rejects slices of different sizes", "[dicom]") {
  test::TempDir dir;
  WriteSlice(dir.file("a.dcm"), PatternSlice(0, 0));
  SliceSpec big;
  big.cols = 5;
  big.rows = 3;
  big.values.assign(15, 7);
  big.ipp = {-10, 20, 1};
  WriteSlice(dir.file("b.dcm"), big);
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kUnsupported);
  const std::string& m = v.status().message();
  CHECK(Contains(m, dir.file("b.dcm") + ": is 5x3 (Columns x Rows) but a.dcm is 4x3"));
  CHECK(Contains(m, "remove the odd file"));
}

TEST_CASE("DicomSeries rejects duplicate slice positions", "[dicom]") {
  test::TempDir dir;
  WriteSlice(dir.file("a.dcm"), PatternSlice(0, 0));
  WriteSlice(dir.file("b.dcm"), PatternSlice(1, 2));
  WriteSlice(dir.file("c.dcm"), PatternSlice(2, 2));
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kCorrupt);
  const std::string& m = v.status().message();
  CHECK(Contains(m, "b.dcm and c.dcm are at the same position (2 mm"));
  CHECK(Contains(m, "own directory"));
}

// A time series: 3 positions x 3 steps, step t's values 1000 t above the pattern; the files are
// named so that their order is neither the positions' nor the steps'. `tag` sets each image's
// time: (group, element, VR, text of step t).
void WriteTimeSeries(const test::TempDir& dir, uint16_t group, uint16_t element, gdcm::VR vr,
                     const std::function<std::string(int)>& text) {
  int instance = 1;
  for (int t : {2, 0, 1}) {
    for (int z : {1, 0, 2}) {
      SliceSpec s = PatternSlice(z, 2.0 * z);
      for (auto& v : s.values) v += 1000 * t;
      s.instance = instance++;
      const std::string path = dir.file("im" + std::to_string(s.instance) + ".dcm");
      WriteSlice(path, s);
      EditElements(path, {}, {{group, element, vr, text(t)}});
    }
  }
}

void CheckTimeSeries(const std::string& dir, const std::string& tag) {
  for (int t = 0; t < 3; ++t) {
    INFO("step " << t);
    auto v = ReadDicomSeries(dir, true, t);
    REQUIRE(v.ok());
    CHECK(v->time_steps == 3);
    CHECK(v->time_index == t);
    REQUIRE(v->dims == Dims{4, 3, 3});
    for (int z = 0; z < 3; ++z)
      for (int y = 0; y < 3; ++y)
        for (int x = 0; x < 4; ++x) REQUIRE(v->value(x, y, z) == Pattern(x, y, z, 4) + 1000 * t);
    REQUIRE(v->notes.size() == 1);
    CHECK(Contains(v->notes[0], "a time series of 3 steps (3 images each, ordered by " + tag + "): step " +
                                    std::to_string(t) + " read"));
  }
  auto past = ReadDicomSeries(dir, true, 3);
  REQUIRE_FALSE(past.ok());
  CHECK(past.status().code() == Code::kInvalidArgument);
  CHECK(Contains(past.status().message(), "--time 3 is not one of its 3 time steps (0..2)"));
}

TEST_CASE("DicomSeries reads a time series (several images a position) one step at a time", "[dicom]") {
  {
    test::TempDir dir;
    WriteTimeSeries(dir, 0x0020, 0x0100, gdcm::VR::IS, [](int t) { return std::to_string(t + 1); });
    CheckTimeSeries(dir.path(), "TemporalPositionIdentifier (0020,0100)");
    auto info = test::RunShastra({"info", dir.path(), "--time", "2"});
    CHECK(info.exit_code == 0);
    CHECK(Contains(info.out, "time:      step 2 of 3"));
    CHECK(Contains(info.out, "range:     2000 .. 2211"));
  }
  {
    test::TempDir dir;  // only acquisition times, one past midnight's hour in the old colon form
    WriteTimeSeries(dir, 0x0008, 0x0032, gdcm::VR::TM,
                    [](int t) { return t == 2 ? std::string("10:00:01.5") : "0959" + std::to_string(50 + t) + ".25"; });
    CheckTimeSeries(dir.path(), "AcquisitionTime (0008,0032)");
  }
  {
    test::TempDir dir;  // echoes are no time steps: refused as before
    WriteTimeSeries(dir, 0x0018, 0x0086, gdcm::VR::IS, [](int t) { return std::to_string(t + 1); });
    for (int i = 1; i <= 9; ++i) {
      EditElements(dir.file("im" + std::to_string(i) + ".dcm"), {}, {{0x0020, 0x0012, gdcm::VR::IS, std::to_string(i)}});
    }
    auto v = ReadDicomSeries(dir.path());
    REQUIRE_FALSE(v.ok());
    CHECK(Contains(v.status().message(), "at the same position"));
    CHECK(Contains(v.status().message(), "not a time series"));
  }
  {
    test::TempDir dir;  // a position short of an image: refused, saying what a time series needs
    WriteTimeSeries(dir, 0x0020, 0x0100, gdcm::VR::IS, [](int t) { return std::to_string(t + 1); });
    std::remove(dir.file("im4.dcm").c_str());
    auto v = ReadDicomSeries(dir.path());
    REQUIRE_FALSE(v.ok());
    CHECK(Contains(v.status().message(), "the same number of images at every position"));
  }
}

TEST_CASE("DicomSeries with --no-resample rejects non-uniform slice gaps", "[dicom]") {
  test::TempDir dir;
  const double kZ[5] = {0, 2, 4, 8, 10};  // the slice at 6 mm is missing
  for (int z = 0; z < 5; ++z) WriteSlice(dir.file("g" + std::to_string(z) + ".dcm"), PatternSlice(z, kZ[z]));
  auto v = ReadDicomSeries(dir.path(), /*resample=*/false);
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kUnsupported);
  const std::string& m = v.status().message();
  CHECK(Contains(m, "not uniform (median gap 2 mm)"));
  CHECK(Contains(m, "slices 2 and 3 (g2.dcm, g3.dcm) are 4 mm apart"));
  CHECK_FALSE(Contains(m, "slices 1 and 2"));
}

TEST_CASE("DicomSeries resamples unevenly spaced slices to even spacing, with a note", "[dicom]") {
  test::TempDir dir;
  const double kZ[5] = {0, 2, 4, 8, 10};  // a missing slice at 6 mm, or a scanner's uneven gaps
  for (int z = 0; z < 5; ++z) WriteSlice(dir.file("g" + std::to_string(z) + ".dcm"), PatternSlice(z, kZ[z]));
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  REQUIRE(v->dims == Dims{4, 3, 6});  // 0, 2, ..., 10 mm: the smallest gap
  CHECK(v->spacing[2] == Approx(2));
  for (int y = 0; y < 3; ++y) {
    for (int x = 0; x < 4; ++x) {
      CHECK(v->value(x, y, 2) == Pattern(x, y, 2, 4));  // 4 mm: a slice
      CHECK(v->value(x, y, 3) == Approx((Pattern(x, y, 2, 4) + Pattern(x, y, 3, 4)) / 2.0).margin(0.5));  // 6 mm
      CHECK(v->value(x, y, 4) == Pattern(x, y, 3, 4));  // 8 mm
      CHECK(v->value(x, y, 5) == Pattern(x, y, 4, 4));
    }
  }
  REQUIRE(v->notes.size() == 1);
  CHECK(Contains(v->notes[0], "slice gaps run from 2 to 4 mm: the 5 slices resampled to 6 evenly spaced 2 mm apart"));
  // The tools say it: info in its report, every tool on stderr.
  auto info = test::RunShastra({"info", dir.path()});
  CHECK(info.exit_code == 0);
  CHECK(Contains(info.out, "note:      " + dir.path() + ": slice gaps run from 2 to 4 mm"));
  CHECK(Contains(info.err, "note: " + dir.path() + ": slice gaps"));
  CHECK(Contains(info.out, "dims:      4 x 3 x 6"));
  auto refused = test::RunShastra({"info", dir.path(), "--no-resample"});
  CHECK(refused.exit_code != 0);
  CHECK(Contains(refused.err, "slice spacing is not uniform"));
}

TEST_CASE("DicomSeries bounds the resampled depth: the median gap when the smallest would quadruple it", "[dicom]") {
  test::TempDir dir;
  // Two slices 0.1 mm apart among 10 mm gaps: the smallest gap would make 300-odd planes of 5.
  const double kZ[5] = {0, 10, 20, 20.1, 30};
  for (int z = 0; z < 5; ++z) WriteSlice(dir.file("m" + std::to_string(z) + ".dcm"), PatternSlice(z, kZ[z]));
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  CHECK(v->spacing[2] == Approx(9.95));  // the median of 10, 10, 0.1 and 9.9
  CHECK(v->dims[2] == 4);
  REQUIRE(v->notes.size() == 1);
  CHECK(Contains(v->notes[0], "the median gap"));
}

TEST_CASE("DicomSeries corrects a gantry tilt by shifting each slice back, with a note", "[dicom]") {
  test::TempDir dir;
  const int cols = 6, rows = 8;
  // Axial slices 2 mm apart whose positions move 1 mm (one row) along y per slice: a tilted gantry.
  for (int z = 0; z < 4; ++z) {
    SliceSpec s = PatternSlice(z, 2.0 * z, cols, rows);
    s.row_spacing = 1;
    s.ipp[1] += z;
    WriteSlice(dir.file("t" + std::to_string(z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  REQUIRE(v->dims == Dims{cols, rows, 4});
  CHECK(v->spacing[2] == Approx(2));
  // Row y of slice z holds what lies at row y + z of slice 0's grid: shifted down by z rows, the
  // rows it leaves are air (the lowest value).
  for (int z = 0; z < 4; ++z) {
    for (int y = 0; y < rows; ++y) {
      for (int x = 0; x < cols; ++x) {
        INFO("x " << x << " y " << y << " z " << z);
        CHECK(v->value(x, y, z) == (y >= z ? Pattern(x, y - z, z, cols) : 0));
      }
    }
  }
  REQUIRE(v->notes.size() == 1);
  CHECK(Contains(v->notes[0], "gantry tilt of 26.6 degrees corrected"));
  // --no-resample keeps the slices as stored and says the anatomy is sheared.
  auto kept = ReadDicomSeries(dir.path(), false);
  REQUIRE(kept.ok());
  CheckPattern(kept.value(), 4, cols, rows);
  REQUIRE(kept->notes.size() == 1);
  CHECK(Contains(kept->notes[0], "not corrected (--no-resample): the anatomy is sheared"));
}

TEST_CASE("DicomSeries inverts MONOCHROME1 so that brighter is denser, with a note", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 3; ++z) {
    SliceSpec s = PatternSlice(z, 2.0 * z);
    s.monochrome1 = true;
    WriteSlice(dir.file("w" + std::to_string(z) + ".dcm"), s);
  }
  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  const int hi = Pattern(3, 2, 2, 4);  // the largest stored value; the smallest is 0
  for (int z = 0; z < 3; ++z)
    for (int y = 0; y < 3; ++y)
      for (int x = 0; x < 4; ++x) CHECK(v->value(x, y, z) == hi - Pattern(x, y, z, 4));
  REQUIRE(v->notes.size() == 1);
  CHECK(Contains(v->notes[0], "MONOCHROME1"));
}

TEST_CASE("DicomSeries refuses a damaged or cut deflated file, naming it", "[dicom]") {
  test::TempDir dir;
  for (int z = 0; z < 2; ++z) {
    SliceSpec s = PatternSlice(z, 2.0 * z, 32, 24);
    s.syntax = gdcm::TransferSyntax::DeflatedExplicitVRLittleEndian;
    WriteSlice(dir.file("d" + std::to_string(z) + ".dcm"), s);
  }
  REQUIRE(ReadDicomSeries(dir.path()).ok());
  const std::string path = dir.file("d1.dcm");
  const std::string whole = test::ReadFileBytes(path);
  test::WriteFile(path, whole.substr(0, whole.size() * 2 / 3));  // cut short
  auto cut = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(cut.ok());
  CHECK(Contains(cut.status().message(), "d1.dcm"));
  CHECK(Contains(cut.status().message(), "deflated data set"));
  std::string garbled = whole;
  for (size_t i = garbled.size() - 40; i < garbled.size(); ++i) garbled[i] = static_cast<char>(0xFF);
  test::WriteFile(path, garbled);
  auto bad = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(bad.ok());
  CHECK(Contains(bad.status().message(), "d1.dcm"));
}

TEST_CASE("DicomSeries rejects a truncated DICOM file without crashing", "[dicom]") {
  test::TempDir source;
  SliceSpec s = PatternSlice(0, 0);
  WriteSlice(source.file("whole.dcm"), s);
  const std::string whole = test::ReadFileBytes(source.file("whole.dcm"));
  REQUIRE(whole.size() > 200);

  test::TempDir dir;
  SECTION("cut inside the pixel data") {
    test::WriteFile(dir.file("cut.dcm"), whole.substr(0, whole.size() - 5));
    auto v = ReadDicomSeries(dir.path());
    REQUIRE_FALSE(v.ok());
    CHECK(v.status().code() == Code::kCorrupt);
    CHECK(Contains(v.status().message(), dir.file("cut.dcm") + ": DICOM file is truncated or damaged"));
    CHECK(Contains(v.status().message(), "(7FE0,0010)"));
  }
  SECTION("cut at every length") {
    // GDCM aborts on many of these when handed them directly.
    for (size_t n = 0; n < whole.size(); ++n) {
      test::WriteFile(dir.file("cut.dcm"), whole.substr(0, n));
      auto v = ReadDicomSeries(dir.path());
      INFO("length " << n);
      REQUIRE_FALSE(v.ok());
      if (n >= 132) {  // has the DICM magic: reported, not skipped
        // Cut between two elements, the file is sound DICOM that holds no image.
        CHECK((v.status().code() == Code::kCorrupt || v.status().code() == Code::kNotFound));
        CHECK(Contains(v.status().message(), "cut.dcm"));
      } else {
        CHECK(v.status().code() == Code::kNotFound);
      }
    }
  }
}

TEST_CASE("DicomSeries reports a file that breaks GDCM's decoder as an error", "[dicom]") {
  // An RLE header claiming 0xAB02 segments: Debian's GDCM asserts (or worse) on it, which the
  // helper process must turn into an error naming the file.
  test::TempDir source;
  SliceSpec s = PatternSlice(0, 0);
  s.syntax = gdcm::TransferSyntax::RLELossless;
  WriteSlice(source.file("rle.dcm"), s);
  std::string bytes = test::ReadFileBytes(source.file("rle.dcm"));
  const size_t pixel_tag = bytes.rfind(std::string("\xE0\x7F\x10\x00OB", 6));
  REQUIRE(pixel_tag != std::string::npos);
  const size_t rle_header = pixel_tag + 12 + 8 + 8;  // element header, offset table item, fragment item
  REQUIRE(bytes.size() > rle_header + 64);
  REQUIRE(bytes[rle_header] == 2);  // two segments for 16-bit pixels
  bytes[rle_header + 1] = static_cast<char>(0xAB);
  test::TempDir dir;
  WriteSlice(dir.file("good.dcm"), PatternSlice(1, 1));
  test::WriteFile(dir.file("rle.dcm"), bytes);
  auto v = ReadDicomSeries(dir.path());
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kCorrupt);
  CHECK(Contains(v.status().message(), dir.file("rle.dcm") + ": "));
  CHECK(Contains(v.status().message(), "remove it from the directory"));
  // The reader still works afterwards.
  test::WriteFile(dir.file("rle.dcm"), test::ReadFileBytes(source.file("rle.dcm")));
  auto w = ReadDicomSeries(dir.path());
  REQUIRE(w.ok());
  CHECK(w->value(3, 2, 1) == Pattern(3, 2, 1, 4));
}

TEST_CASE("DicomSeries reads a multi-frame file as the z stack", "[dicom]") {
  // Enhanced CT: spacing, origin and rescale live in functional groups, which GDCM interprets.
  test::TempDir dir;
  gdcm::ImageWriter writer;
  gdcm::Image& image = writer.GetImage();
  image.SetNumberOfDimensions(3);
  image.SetDimension(0, 4);
  image.SetDimension(1, 3);
  image.SetDimension(2, 5);
  image.SetPixelFormat(gdcm::PixelFormat::UINT16);
  image.SetPhotometricInterpretation(gdcm::PhotometricInterpretation::MONOCHROME2);
  image.SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
  std::vector<uint16_t> values;
  for (int z = 0; z < 5; ++z)
    for (int y = 0; y < 3; ++y)
      for (int x = 0; x < 4; ++x) values.push_back(static_cast<uint16_t>(Pattern(x, y, z, 4)));
  gdcm::DataElement pixels(gdcm::Tag(0x7FE0, 0x0010));
  pixels.SetByteValue(reinterpret_cast<const char*>(values.data()), static_cast<uint32_t>(values.size() * 2));
  image.SetDataElement(pixels);
  const double origin[3] = {-5, 6, 7}, spacing[3] = {0.5, 0.7, 2.5};
  for (unsigned i = 0; i < 3; ++i) {
    image.SetOrigin(i, origin[i]);
    image.SetSpacing(i, spacing[i]);
  }
  image.SetIntercept(-1024);
  image.SetSlope(1);
  InsertText(writer.GetFile().GetDataSet(), 0x0008, 0x0016, gdcm::VR::UI, "1.2.840.10008.5.1.4.1.1.2.1");
  InsertText(writer.GetFile().GetDataSet(), 0x0028, 0x0004, gdcm::VR::CS, "MONOCHROME2");
  writer.SetFileName(dir.file("enhanced.dcm").c_str());
  REQUIRE(writer.Write());

  auto v = ReadDicomSeries(dir.path());
  REQUIRE(v.ok());
  REQUIRE(v->dims == Dims{4, 3, 5});
  CHECK(v->type == ScalarType::kI16);
  for (int z = 0; z < 5; ++z) CHECK(v->value(1, 2, z) == Pattern(1, 2, z, 4) - 1024);
  CHECK(v->spacing[0] == Approx(0.5));
  CHECK(v->spacing[1] == Approx(0.7));
  CHECK(v->spacing[2] == Approx(2.5));
  CHECK(v->origin[0] == Approx(-5));
  CHECK(v->origin[2] == Approx(7));
}

// An enhanced CT multi-frame file of 4x3 pixels and one frame per z in `z` (the pattern of
// frame i is Pattern(x, y, i, 4)), whose per-frame functional groups give frame i the position
// (-5, 6, z[i]) (GDCM writes the file; the positions are then set in its Per-frame Functional
// Groups (5200,9230) > Plane Position (0020,9113) > ImagePositionPatient, as scanners write them).
void WriteEnhanced(const std::string& path, const std::vector<double>& z) {
  const unsigned n = static_cast<unsigned>(z.size());
  {
    gdcm::ImageWriter writer;
    gdcm::Image& image = writer.GetImage();
    image.SetNumberOfDimensions(3);
    image.SetDimension(0, 4);
    image.SetDimension(1, 3);
    image.SetDimension(2, n);
    image.SetPixelFormat(gdcm::PixelFormat::UINT16);
    image.SetPhotometricInterpretation(gdcm::PhotometricInterpretation::MONOCHROME2);
    image.SetTransferSyntax(gdcm::TransferSyntax::ExplicitVRLittleEndian);
    std::vector<uint16_t> values;
    for (unsigned i = 0; i < n; ++i)
      for (int y = 0; y < 3; ++y)
        for (int x = 0; x < 4; ++x) values.push_back(static_cast<uint16_t>(Pattern(x, y, static_cast<int>(i), 4)));
    gdcm::DataElement pixels(gdcm::Tag(0x7FE0, 0x0010));
    pixels.SetByteValue(reinterpret_cast<const char*>(values.data()), static_cast<uint32_t>(values.size() * 2));
    image.SetDataElement(pixels);
    const double spacing[3] = {0.5, 0.7, 2.5};
    for (unsigned i = 0; i < 3; ++i) image.SetSpacing(i, spacing[i]);
    image.SetOrigin(0, -5);
    image.SetOrigin(1, 6);
    image.SetOrigin(2, z[0]);
    InsertText(writer.GetFile().GetDataSet(), 0x0008, 0x0016, gdcm::VR::UI, "1.2.840.10008.5.1.4.1.1.2.1");
    InsertText(writer.GetFile().GetDataSet(), 0x0028, 0x0004, gdcm::VR::CS, "MONOCHROME2");
    writer.SetFileName(path.c_str());
    REQUIRE(writer.Write());
  }
  gdcm::Reader reader;
  reader.SetFileName(path.c_str());
  REQUIRE(reader.Read());
  gdcm::DataSet& ds = reader.GetFile().GetDataSet();
  gdcm::SmartPointer<gdcm::SequenceOfItems> frames = new gdcm::SequenceOfItems;
  frames->SetLengthToUndefined();
  for (unsigned i = 0; i < n; ++i) {
    gdcm::Item position;
    position.SetVLToUndefined();
    char text[64];
    std::snprintf(text, sizeof text, "-5\\6\\%g", z[i]);
    InsertText(position.GetNestedDataSet(), 0x0020, 0x0032, gdcm::VR::DS, text);
    gdcm::SmartPointer<gdcm::SequenceOfItems> plane = new gdcm::SequenceOfItems;
    plane->SetLengthToUndefined();
    plane->AddItem(position);
    gdcm::DataElement plane_de(gdcm::Tag(0x0020, 0x9113));
    plane_de.SetVR(gdcm::VR::SQ);
    plane_de.SetValue(*plane);
    plane_de.SetVLToUndefined();
    gdcm::Item frame;
    frame.SetVLToUndefined();
    frame.GetNestedDataSet().Replace(plane_de);
    frames->AddItem(frame);
  }
  gdcm::DataElement frames_de(gdcm::Tag(0x5200, 0x9230));
  frames_de.SetVR(gdcm::VR::SQ);
  frames_de.SetValue(*frames);
  frames_de.SetVLToUndefined();
  ds.Replace(frames_de);
  gdcm::Writer writer;
  writer.SetFile(reader.GetFile());
  writer.SetFileName(path.c_str());
  REQUIRE(writer.Write());
}

TEST_CASE("DicomSeries orders a multi-frame file's frames by their positions and checks their gaps", "[dicom]") {
  test::TempDir dir;
  const std::string path = dir.file("enhanced.dcm");
  SECTION("evenly spaced, stored from the top down: the planes reversed, no note") {
    WriteEnhanced(path, {12.5, 10, 7.5, 5, 2.5});
    auto v = ReadDicomSeries(dir.path());
    REQUIRE(v.ok());
    REQUIRE(v->dims == Dims{4, 3, 5});
    for (int z = 0; z < 5; ++z) CHECK(v->value(1, 2, z) == Pattern(1, 2, 4 - z, 4));
    CHECK(v->spacing[2] == Approx(2.5));
    CHECK(v->origin[2] == Approx(2.5));
    CHECK(v->notes.empty());
  }
  SECTION("out of order: sorted, with a note") {
    WriteEnhanced(path, {0, 5, 2.5, 7.5, 10});
    auto v = ReadDicomSeries(dir.path());
    REQUIRE(v.ok());
    const int stored[5] = {0, 2, 1, 3, 4};  // the frame at each position, ascending
    for (int z = 0; z < 5; ++z) CHECK(v->value(3, 1, z) == Pattern(3, 1, stored[z], 4));
    CHECK(v->spacing[2] == Approx(2.5));
    REQUIRE(v->notes.size() == 1);
    CHECK(Contains(v->notes[0], "enhanced.dcm: its frames are stored out of order along the slice normal"));
  }
  SECTION("uneven gaps: resampled to even spacing, with a note; --no-resample refuses, naming the frames") {
    WriteEnhanced(path, {0, 2.5, 5, 10, 12.5});  // the frame at 7.5 mm is missing
    auto v = ReadDicomSeries(dir.path());
    REQUIRE(v.ok());
    REQUIRE(v->dims == Dims{4, 3, 6});
    CHECK(v->spacing[2] == Approx(2.5));
    for (int x = 0; x < 4; ++x) {
      CHECK(v->value(x, 1, 2) == Pattern(x, 1, 2, 4));  // 5 mm: a frame
      CHECK(v->value(x, 1, 3) == Approx((Pattern(x, 1, 2, 4) + Pattern(x, 1, 3, 4)) / 2.0).margin(0.5));  // 7.5 mm
      CHECK(v->value(x, 1, 4) == Pattern(x, 1, 3, 4));  // 10 mm
    }
    REQUIRE(v->notes.size() == 1);
    CHECK(Contains(v->notes[0], "frame gaps run from 2.5 to 5 mm: the 5 frames resampled to 6 evenly spaced 2.5 mm apart"));
    auto refused = ReadDicomSeries(dir.path(), /*resample=*/false);
    REQUIRE_FALSE(refused.ok());
    CHECK(Contains(refused.status().message(), "not uniform (median gap 2.5 mm)"));
    CHECK(Contains(refused.status().message(), "(frame 3, frame 4) are 5 mm apart"));
  }
  SECTION("two frames at one position (phases or echoes in one file): refused, naming them") {
    WriteEnhanced(path, {0, 2.5, 2.5, 5});
    auto v = ReadDicomSeries(dir.path());
    REQUIRE_FALSE(v.ok());
    CHECK(Contains(v.status().message(), "frame 2 and frame 3 are at the same position (2.5 mm along the slice normal)"));
  }
}

// Overwrites bytes of a sound file one at a time (every `stride`-th byte) and reads it.
void DamageEachByte(size_t stride) {
  test::TempDir source;
  WriteSlice(source.file("whole.dcm"), PatternSlice(0, 0));
  const std::string whole = test::ReadFileBytes(source.file("whole.dcm"));
  test::TempDir dir;
  const unsigned char kJunk[] = {0xFF, 0x00, 0x7F, 0x80};
  for (size_t at = 128; at < whole.size(); at += stride) {
    for (unsigned char junk : kJunk) {
      std::string bad = whole;
      bad[at] = static_cast<char>(junk);
      test::WriteFile(dir.file("bad.dcm"), bad);
      // Any answer but a crash. An error names the damaged file, or (when the damage hides that it
      // is DICOM at all) says that the directory holds no DICOM image.
      auto v = ReadDicomSeries(dir.path());
      INFO("byte " << at << " = " << int{junk} << ": " << v.status().message());
      if (!v.ok()) {
        CHECK((Contains(v.status().message(), dir.file("bad.dcm")) || v.status().code() == Code::kNotFound));
      } else {
        CHECK(v->voxel_count() >= 1);  // read is read: never an empty volume
      }
    }
  }
}

TEST_CASE("DicomSeries survives damaged bytes in a file", "[dicom]") { DamageEachByte(29); }

TEST_CASE("DicomSeries survives damaged bytes anywhere in a file", "[dicom][long]") { DamageEachByte(1); }

}  // namespace
}  // namespace shastra
