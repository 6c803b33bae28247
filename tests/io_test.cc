// Tests for the volume readers and the NRRD writer (volume/volume.h): round trips, hand-written
// headers of every format with known answers, and the errors a person sees for broken files.
// Every file is written by the test itself into a TempDir, except the real scans in ../shared/data.
#include <nifti1.h>
#include <nifti2.h>
#include <lz4.h>
#include <zlib.h>

#include <algorithm>
#include <limits>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <initializer_list>
#include <string>
#include <vector>

#include <catch2/catch.hpp>

#include "base/status.h"
#include "tests/test_util.h"
#include "volume/mapped.h"
#include "volume/volume.h"

namespace Catch {
template <>
struct StringMaker<shastra::Code> {
  static std::string convert(shastra::Code c) { return shastra::CodeName(c); }
};
template <>
struct StringMaker<shastra::ScalarType> {
  static std::string convert(shastra::ScalarType t) { return shastra::ScalarTypeName(t); }
};
}  // namespace Catch

namespace shastra {
namespace {

using test::TempDir;
using test::WriteFile;


std::string Bytes(std::initializer_list<int> bytes) {
  std::string s;
  for (int b : bytes) s.push_back(static_cast<char>(b));
  return s;
}

template <typename T>
std::string AsBytes(const std::vector<T>& v, bool big_endian = false) {
  std::string s;
  for (const T& x : v) {
    char b[sizeof(T)];
    std::memcpy(b, &x, sizeof(T));
    if (big_endian) std::reverse(b, b + sizeof(T));  // the tests run on little-endian hosts
    s.append(b, sizeof(T));
  }
  return s;
}

std::string Gzip(const std::string& raw) {
  uLongf bound = compressBound(static_cast<uLong>(raw.size())) + 64;
  std::string out(bound, '\0');
  z_stream zs{};
  REQUIRE(deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) == Z_OK);
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(raw.data()));
  zs.avail_in = static_cast<uInt>(raw.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = static_cast<uInt>(out.size());
  REQUIRE(deflate(&zs, Z_FINISH) == Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

std::string Zlib(const std::string& raw) {
  uLongf size = compressBound(static_cast<uLong>(raw.size()));
  std::string out(size, '\0');
  REQUIRE(compress2(reinterpret_cast<Bytef*>(out.data()), &size,
                    reinterpret_cast<const Bytef*>(raw.data()), static_cast<uLong>(raw.size()),
                    6) == Z_OK);
  out.resize(size);
  return out;
}

// A volume with a pattern that uses each type's range: negatives for i16 and f32, high bytes.
Volume Pattern(ScalarType type, const Dims& dims, const Vec3d& spacing) {
  auto made = MakeVolume(type, dims, spacing, "test");
  REQUIRE(made.ok());
  Volume v = std::move(made.value());
  for (uint64_t i = 0; i < v.voxel_count(); ++i) {
    const uint32_t h = static_cast<uint32_t>(i * 2654435761u);
    switch (type) {
      case ScalarType::kU8: v.data[i] = static_cast<uint8_t>(h >> 24); break;
      case ScalarType::kU16: v.as<uint16_t>()[i] = static_cast<uint16_t>(h >> 16); break;
      case ScalarType::kI16: v.as<int16_t>()[i] = static_cast<int16_t>(h >> 16); break;
      case ScalarType::kF32:
        v.as<float>()[i] = static_cast<float>(std::sin(static_cast<double>(i)) * 1234.5678);
        break;
    }
  }
  return v;
}

void RequireSameVolume(const Volume& got, const Volume& want) {
  REQUIRE(got.type == want.type);
  REQUIRE(got.dims == want.dims);
  CHECK(got.spacing == want.spacing);
  REQUIRE(got.data.size() == want.data.size());
  uint64_t first_diff = UINT64_MAX;
  for (uint64_t i = 0; i < want.voxel_count(); ++i) {
    if (std::memcmp(&got.data[i * ScalarSize(got.type)], &want.data[i * ScalarSize(want.type)],
                    ScalarSize(want.type)) != 0) {
      first_diff = i;
      break;
    }
  }
  INFO("first differing voxel " << first_diff);
  CHECK(first_diff == UINT64_MAX);
}

std::string Nrrd(const std::string& fields, const std::string& data) {
  return "NRRD0004\n" + fields + "\n" + data;
}

std::string MetaHeader(const std::string& type, const std::string& extra, const std::string& data_file) {
  return "ObjectType = Image\nNDims = 3\nDimSize = 3 2 2\nElementType = " + type + "\n" + extra +
         "ElementDataFile = " + data_file + "\n";
}

// ---- NRRD ----------------------------------------------------------------------------------------

TEST_CASE("WriteNrrd then ReadNrrd round-trips every type, attached and detached, raw and gzip",
          "[io]") {
  TempDir dir;
  const Dims dims{7, 5, 3};
  const Vec3d spacing{0.1, 0.7, 2.3};  // not exact in binary: the header must keep every digit
  for (ScalarType type : {ScalarType::kU8, ScalarType::kU16, ScalarType::kI16, ScalarType::kF32}) {
    const Volume want = Pattern(type, dims, spacing);
    for (const char* ext : {".nrrd", ".nhdr"}) {
      for (bool gzip : {false, true}) {
        const std::string name = std::string("v_") + ScalarTypeName(type) + (gzip ? "_gz" : "_raw") + ext;
        INFO(name);
        const std::string path = dir.file(name);
        Status st = WriteNrrd(want, path, gzip);
        REQUIRE(st.ok());
        if (std::string(ext) == ".nhdr") {
          // The data lies next to the header as <base>.raw or <base>.raw.gz.
          const std::string base = path.substr(0, path.size() - 5);
          CHECK_FALSE(test::ReadFileBytes(base + (gzip ? ".raw.gz" : ".raw")).empty());
        }
        auto got = ReadNrrd(path);
        INFO(got.status().message());
        REQUIRE(got.ok());
        RequireSameVolume(got.value(), want);
      }
    }
  }
}

TEST_CASE("ReadNrrd decodes big-endian int16 (0x0102 is 258)", "[io]") {
  TempDir dir;
  const std::string fields = "type: int16\ndimension: 3\nsizes: 3 1 1\nencoding: raw\n";
  const std::string data = Bytes({0x01, 0x02, 0xff, 0xfe, 0x80, 0x00});
  WriteFile(dir.file("be.nrrd"), Nrrd(fields + "endian: big\n", data));
  WriteFile(dir.file("le.nrrd"), Nrrd(fields + "endian: little\n", data));
  auto be = ReadNrrd(dir.file("be.nrrd"));
  REQUIRE(be.ok());
  CHECK(be->type == ScalarType::kI16);
  CHECK(be->value(0) == 258);
  CHECK(be->value(1) == -2);
  CHECK(be->value(2) == -32768);
  auto le = ReadNrrd(dir.file("le.nrrd"));
  REQUIRE(le.ok());
  CHECK(le->value(0) == 0x0201);
  CHECK(le->value(1) == static_cast<int16_t>(0xfeff));
  CHECK(le->value(2) == 128);
}

TEST_CASE("ReadNrrd takes the spacing from 'space directions'", "[io]") {
  TempDir dir;
  WriteFile(dir.file("sd.nrrd"),
            Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nspace dimension: 3\n"
                 "space directions: (0.3,0.4,0) (0,0.25,0) (0,0,-3)\n"
                 "space origin: (10,-20,30.5)\nencoding: raw\n",
                 std::string(8, '\x07')));
  auto v = ReadNrrd(dir.file("sd.nrrd"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->spacing[0] == Approx(0.5));
  CHECK(v->spacing[1] == Approx(0.25));
  CHECK(v->spacing[2] == Approx(3.0));
  CHECK(v->origin == Vec3d{10, -20, 30.5});
  CHECK(v->value(7) == 7);
}

TEST_CASE("ReadNrrd honours 'byte skip', including -1 for raw data", "[io]") {
  TempDir dir;
  const std::string fields = "type: uint16\ndimension: 3\nsizes: 2 1 1\nencoding: raw\nendian: little\n";
  const std::string payload = AsBytes(std::vector<uint16_t>{1000, 65535});
  WriteFile(dir.file("skip.nrrd"), Nrrd(fields + "byte skip: 5\n", "JUNK!" + payload));
  auto v = ReadNrrd(dir.file("skip.nrrd"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->value(0) == 1000);
  CHECK(v->value(1) == 65535);

  // -1: the data are the last bytes of the file, whatever precedes them.
  WriteFile(dir.file("tail.raw"), "some header of unknown length" + payload);
  WriteFile(dir.file("tail.nhdr"), Nrrd(fields + "byte skip: -1\ndata file: tail.raw\n", ""));
  auto t = ReadNrrd(dir.file("tail.nhdr"));
  INFO(t.status().message());
  REQUIRE(t.ok());
  CHECK(t->value(0) == 1000);
  CHECK(t->value(1) == 65535);
}

TEST_CASE("ReadNrrd honours 'line skip' in a detached data file", "[io]") {
  TempDir dir;
  const std::string payload = Bytes({9, 8, 7, 6});
  WriteFile(dir.file("lines.dat"), "P5\n# comment line\n" + payload);
  WriteFile(dir.file("lines.nhdr"),
            Nrrd("type: uchar\ndimension: 2\nsizes: 2 2\nencoding: raw\nline skip: 2\n"
                 "data file: ./lines.dat\n",
                 ""));
  auto v = ReadNrrd(dir.file("lines.nhdr"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->dims == Dims{2, 2, 1});
  CHECK(v->type == ScalarType::kU8);
  CHECK(v->value(0) == 9);
  CHECK(v->value(3) == 6);
}

TEST_CASE("ReadNrrd reads ascii encoding", "[io]") {
  TempDir dir;
  WriteFile(dir.file("a.nrrd"),
            Nrrd("type: float\ndimension: 3\nsizes: 2 2 1\nencoding: ascii\n", "1.5 -2\n3\t4e2\n"));
  auto v = ReadNrrd(dir.file("a.nrrd"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kF32);
  CHECK(v->value(0) == 1.5);
  CHECK(v->value(1) == -2);
  CHECK(v->value(2) == 3);
  CHECK(v->value(3) == 400);

  WriteFile(dir.file("s.nrrd"),
            Nrrd("type: short\ndimension: 3\nsizes: 3 1 1\nencoding: text\n", "-1024, 0, 3071\n"));
  auto s = ReadNrrd(dir.file("s.nrrd"));
  INFO(s.status().message());
  REQUIRE(s.ok());
  CHECK(s->type == ScalarType::kI16);
  CHECK(s->value(0) == -1024);
  CHECK(s->value(2) == 3071);

  WriteFile(dir.file("short.nrrd"),
            Nrrd("type: short\ndimension: 3\nsizes: 3 1 1\nencoding: ascii\n", "1 2\n"));
  CHECK_FAILS_WITH(ReadNrrd(dir.file("short.nrrd")), Code::kCorrupt, "truncated", "2 of 3",
                   dir.file("short.nrrd"));
}

TEST_CASE("ReadNrrd widens int8 to i16", "[io]") {
  TempDir dir;
  WriteFile(dir.file("i8.nrrd"),
            Nrrd("type: signed char\ndimension: 3\nsizes: 3 1 1\nencoding: raw\n",
                 Bytes({0xff, 0x80, 0x7f})));
  auto v = ReadNrrd(dir.file("i8.nrrd"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->value(0) == -1);
  CHECK(v->value(1) == -128);
  CHECK(v->value(2) == 127);
}

TEST_CASE("ReadNrrd converts uint32 and double to f32", "[io]") {
  TempDir dir;
  WriteFile(dir.file("u32.nrrd"),
            Nrrd("type: uint32\ndimension: 3\nsizes: 3 1 1\nencoding: raw\nendian: big\n",
                 AsBytes(std::vector<uint32_t>{0, 4000000000u, 7}, /*big_endian=*/true)));
  auto u = ReadNrrd(dir.file("u32.nrrd"));
  INFO(u.status().message());
  REQUIRE(u.ok());
  CHECK(u->type == ScalarType::kF32);
  CHECK(u->value(0) == 0);
  CHECK(u->value(1) == Approx(4e9));
  CHECK(u->value(2) == 7);

  WriteFile(dir.file("f64.nrrd"),
            Nrrd("type: double\ndimension: 3\nsizes: 1 1 3\nencoding: gzip\nendian: little\n",
                 Gzip(AsBytes(std::vector<double>{-1.5, 1e10, 0.25}))));
  auto d = ReadNrrd(dir.file("f64.nrrd"));
  INFO(d.status().message());
  REQUIRE(d.ok());
  CHECK(d->type == ScalarType::kF32);
  CHECK(d->dims == Dims{1, 1, 3});
  CHECK(d->value(0) == -1.5);
  CHECK(d->value(1) == Approx(1e10));
  CHECK(d->value(2) == 0.25);
}

TEST_CASE("ReadNrrd rejects headers that are not NRRD or lack a required field", "[io]") {
  TempDir dir;
  const std::string path = dir.file("bad.nrrd");
  const std::string data = std::string(8, '\0');
  SECTION("not NRRD magic") {
    WriteFile(path, "P5\n2 2\n255\n" + data);
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "not a NRRD file", "NRRD000", path);
  }
  SECTION("missing type") {
    WriteFile(path, Nrrd("dimension: 3\nsizes: 2 2 2\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "no 'type:' field", path);
  }
  SECTION("missing sizes") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "no 'sizes:' field", path);
  }
  SECTION("missing encoding") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "no 'encoding:' field", path);
  }
  SECTION("missing endian for a 2-byte type") {
    WriteFile(path, Nrrd("type: int16\ndimension: 3\nsizes: 2 2 1\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "no 'endian:' field", "int16", path);
  }
  SECTION("a header line without ': '") {
    WriteFile(path, Nrrd("type uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, path + ":2:", "'type uint8'", "field: value");
  }
  SECTION("a size that is not a positive number") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 0 2\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "sizes", "'0'", "positive", path);
  }
}

TEST_CASE("ReadNrrd rejects unsupported types, encodings and dimensions", "[io]") {
  TempDir dir;
  const std::string path = dir.file("u.nrrd");
  const std::string data = std::string(8, '\0');
  SECTION("type block") {
    WriteFile(path, Nrrd("type: block\nblock size: 4\ndimension: 3\nsizes: 2 1 1\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kUnsupported, "type 'block'", "not supported", path);
  }
  SECTION("bzip2 encoding") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kUnsupported, "encoding 'bzip2'", "gzip", path);
  }
  SECTION("dimension 5") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 5\nsizes: 2 2 1 1 2\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kUnsupported, "dimension '5'", "3D", "time axis last", path);
  }
  SECTION("sizes count differs from dimension") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 4 2\nencoding: raw\n", data));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "'sizes' has 2 numbers", "dimension is 3", path);
  }
  SECTION("data file: LIST") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: LIST\n",
                         "a.raw\nb.raw\n"));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kUnsupported, "LIST", "one file", path);
  }
  SECTION("data file with a %d pattern") {
    WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                         "data file: slice%03d.raw 1 2 1\n", ""));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kUnsupported, "several files", path);
  }
}

TEST_CASE("ReadNrrd reports a missing detached data file as not found, naming it", "[io]") {
  TempDir dir;
  const std::string path = dir.file("head.nhdr");
  WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                       "data file: head_data.raw\n", ""));
  CHECK_FAILS_WITH(ReadNrrd(path), Code::kNotFound, path, "'head_data.raw'", "does not exist");

  // A .nhdr without a 'data file:' cannot be read either.
  WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n", ""));
  CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "data file:", path);
}

// Bug: the message quoted the joined path "<header dir>/<data file>", and Quote cuts text at 60
// characters, so under a long directory the name of the missing file was cut off.
TEST_CASE("ReadNrrd and ReadMetaImage name a missing data file under a long directory (Quote cut it off)",
          "[io]") {
  TempDir tmp;
  const std::string dir = tmp.file("patient_0042_series_0003_axial_bone_kernel_thin_slices_for_surgery");
  std::filesystem::create_directory(dir);
  WriteFile(dir + "/head.nhdr", Nrrd("type: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                                     "data file: head_data.raw\n", ""));
  CHECK_FAILS_WITH(ReadNrrd(dir + "/head.nhdr"), Code::kNotFound, dir + "/head.nhdr", "'head_data.raw'");
  WriteFile(dir + "/head.mhd", MetaHeader("MET_UCHAR", "", "head_data.raw"));
  CHECK_FAILS_WITH(ReadMetaImage(dir + "/head.mhd"), Code::kNotFound, dir + "/head.mhd", "'head_data.raw'");
}

TEST_CASE("ReadNrrd rejects raw data that is truncated or too long", "[io]") {
  TempDir dir;
  const std::string fields = "type: uint16\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nendian: little\n";
  SECTION("attached, truncated") {
    const std::string path = dir.file("t.nrrd");
    WriteFile(path, Nrrd(fields, std::string(15, '\1')));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "truncated", "15 bytes", "16", path);
  }
  SECTION("attached, too long") {
    const std::string path = dir.file("l.nrrd");
    WriteFile(path, Nrrd(fields, std::string(17, '\1')));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "17 bytes", "more than", "16", path);
  }
  SECTION("detached, truncated: the message names the data file") {
    WriteFile(dir.file("d.raw"), std::string(10, '\1'));
    WriteFile(dir.file("d.nhdr"), Nrrd(fields + "data file: d.raw\n", ""));
    CHECK_FAILS_WITH(ReadNrrd(dir.file("d.nhdr")), Code::kCorrupt, dir.file("d.raw"), "truncated",
                     "10 bytes");
  }
  SECTION("byte skip longer than the data") {
    const std::string path = dir.file("bs.nrrd");
    WriteFile(path, Nrrd(fields + "byte skip: 100\n", std::string(16, '\1')));
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "byte skip", path);
  }
}

TEST_CASE("ReadNrrd inflates gzip data that compress far beyond the first output guess", "[io]") {
  TempDir dir;
  std::string raw(256 * 256 * 64, '\0');  // 4 MiB that deflate to a few KB
  raw[1000] = 3;
  raw.back() = 7;
  const std::string path = dir.file("zeros.nrrd");
  WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 256 256 64\nencoding: gzip\n", Gzip(raw)));
  REQUIRE(test::ReadFileBytes(path).size() < 64 * 1024);
  auto v = ReadNrrd(path);
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->value(1000) == 3);
  CHECK(v->value(255, 255, 63) == 7);
  CHECK(ComputeStats(v.value(), 4).zero_fraction == Approx(1 - 2.0 / raw.size()));
}

TEST_CASE("ReadNrrd rejects a truncated gzip payload", "[io]") {
  TempDir dir;
  const std::string raw = AsBytes(std::vector<uint16_t>(1000, 0)) + AsBytes(Pattern(ScalarType::kU8, {1000, 1, 1}, {1, 1, 1}).data);
  const std::string gz = Gzip(raw);
  const std::string path = dir.file("t.nrrd");
  WriteFile(path, Nrrd("type: uint8\ndimension: 3\nsizes: 3000 1 1\nencoding: gzip\n",
                       gz.substr(0, gz.size() / 2)));
  CHECK_FAILS_WITH(ReadNrrd(path), Code::kCorrupt, "truncated", "3000", path);
}

TEST_CASE("ReadNrrd rejects a damaged gzip payload", "[io]") {
  TempDir dir;
  const std::string raw = AsBytes(Pattern(ScalarType::kU16, {500, 1, 1}, {1, 1, 1}).data);
  std::string gz = Gzip(raw);
  const std::string fields = "type: uint16\ndimension: 3\nsizes: 500 1 1\nencoding: gzip\nendian: little\n";
  SECTION("wrong CRC in the gzip trailer") {
    gz[gz.size() - 8] = static_cast<char>(gz[gz.size() - 8] ^ 0x5a);
    WriteFile(dir.file("crc.nrrd"), Nrrd(fields, gz));
    CHECK_FAILS_WITH(ReadNrrd(dir.file("crc.nrrd")), Code::kCorrupt, "damaged", "zlib",
                     dir.file("crc.nrrd"));
  }
  SECTION("bad compression method in the gzip header") {
    gz[2] = 7;
    WriteFile(dir.file("cm.nrrd"), Nrrd(fields, gz));
    CHECK_FAILS_WITH(ReadNrrd(dir.file("cm.nrrd")), Code::kCorrupt, "damaged", dir.file("cm.nrrd"));
  }
  SECTION("more data than the sizes give") {
    WriteFile(dir.file("big.nrrd"),
              Nrrd("type: uint16\ndimension: 3\nsizes: 400 1 1\nencoding: gzip\nendian: little\n", gz));
    CHECK_FAILS_WITH(ReadNrrd(dir.file("big.nrrd")), Code::kCorrupt, "more than", "800",
                     dir.file("big.nrrd"));
  }
}

TEST_CASE("ReadNrrd rejects sizes beyond 64 GiB at once, without allocating", "[io]") {
  TempDir dir;
  const std::string path = dir.file("huge.nrrd");
  for (const char* sizes : {"100000 100000 100000", "4294967296 4294967296 4294967296",
                            "99999999999999999999 2 2"}) {
    INFO(sizes);
    WriteFile(path, Nrrd(std::string("type: uint8\ndimension: 3\nsizes: ") + sizes + "\nencoding: raw\n", "x"));
    test::AddressSpaceLimit limit(1024);  // an attempt to allocate the volume throws
    CHECK_FAILS_WITH(ReadNrrd(path), Code::kTooLarge, "64 GiB", path);
  }
  // Just over the limit because of the type's size (2^36 voxels of 2 bytes).
  WriteFile(path, Nrrd("type: int16\ndimension: 3\nsizes: 4096 4096 4096\nencoding: raw\nendian: little\n", "x"));
  CHECK_FAILS_WITH(ReadNrrd(path), Code::kTooLarge, "64 GiB", path);
}

// Bug: the readers allocated (and zeroed) the whole volume the header describes before looking
// at the data, so a 200-byte file claiming 4000^3 voxels died of std::bad_alloc (or zeroed 64 GB).
TEST_CASE("ReadNrrd rejects a tiny payload for huge sizes without allocating the volume (bad_alloc bug)",
          "[io]") {
  TempDir dir;
  const std::string fields = "type: uint8\ndimension: 3\nsizes: 4000 4000 4000\n";
  test::AddressSpaceLimit limit(1024);  // an attempt to allocate the 64 GB volume throws
  WriteFile(dir.file("raw.nrrd"), Nrrd(fields + "encoding: raw\n", "tiny"));
  CHECK_FAILS_WITH(ReadNrrd(dir.file("raw.nrrd")), Code::kCorrupt, "truncated", "64000000000");
  WriteFile(dir.file("gz.nrrd"), Nrrd(fields + "encoding: gzip\n", Gzip(std::string(1000, 'a'))));
  CHECK_FAILS_WITH(ReadNrrd(dir.file("gz.nrrd")), Code::kCorrupt, "truncated", "64000000000");
  WriteFile(dir.file("txt.nrrd"), Nrrd(fields + "encoding: ascii\n", "1 2 3\n"));
  CHECK_FAILS_WITH(ReadNrrd(dir.file("txt.nrrd")), Code::kCorrupt, "truncated", "3 of 64000000000");
}

// ---- MetaImage -----------------------------------------------------------------------------------

TEST_CASE("ReadMetaImage reads .mha with LOCAL data and .mhd with a separate .raw", "[io]") {
  TempDir dir;
  std::vector<uint16_t> values(12);
  for (int i = 0; i < 12; ++i) values[i] = static_cast<uint16_t>(1000 * i + 7);
  SECTION(".mha, LOCAL") {
    WriteFile(dir.file("a.mha"),
              MetaHeader("MET_USHORT", "ElementSpacing = 0.5 0.75 2.5\nBinaryData = True\n", "LOCAL") +
                  AsBytes(values));
    auto v = ReadMetaImage(dir.file("a.mha"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kU16);
    CHECK(v->dims == Dims{3, 2, 2});
    CHECK(v->spacing == Vec3d{0.5, 0.75, 2.5});
    CHECK(v->value(0) == 7);
    CHECK(v->value(2, 1, 1) == 11007);
  }
  SECTION(".mhd + .raw, CRLF lines") {
    WriteFile(dir.file("b.raw"), AsBytes(values));
    WriteFile(dir.file("b.mhd"),
              "ObjectType = Image\r\nNDims = 3\r\nDimSize = 3 2 2\r\nElementSpacing = 1 1 3\r\n"
              "ElementType = MET_USHORT\r\nElementDataFile = b.raw\r\n");
    auto v = ReadMetaImage(dir.file("b.mhd"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->dims == Dims{3, 2, 2});
    CHECK(v->spacing == Vec3d{1, 1, 3});
    CHECK(v->value(11) == 11007);
  }
}

TEST_CASE("ReadMetaImage decodes MET_SHORT big-endian (BinaryDataByteOrderMSB = True)", "[io]") {
  TempDir dir;
  std::string data = Bytes({0x01, 0x02, 0xfc, 0x00});  // 258, -1024
  data += std::string(20, '\0');
  WriteFile(dir.file("be.mha"), MetaHeader("MET_SHORT", "BinaryDataByteOrderMSB = True\n", "LOCAL") + data);
  auto v = ReadMetaImage(dir.file("be.mha"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->value(0) == 258);
  CHECK(v->value(1) == -1024);
  // The same bytes little-endian give other numbers.
  WriteFile(dir.file("le.mha"), MetaHeader("MET_SHORT", "BinaryDataByteOrderMSB = False\n", "LOCAL") + data);
  auto le = ReadMetaImage(dir.file("le.mha"));
  REQUIRE(le.ok());
  CHECK(le->value(0) == 0x0201);
  CHECK(le->value(1) == 0x00fc);
}

TEST_CASE("ReadMetaImage inflates CompressedData = True (zlib stream)", "[io]") {
  TempDir dir;
  std::vector<float> values(12);
  for (int i = 0; i < 12; ++i) values[i] = -3.25f + static_cast<float>(i);
  const std::string z = Zlib(AsBytes(values));
  WriteFile(dir.file("c.mha"),
            MetaHeader("MET_FLOAT",
                       "ElementSpacing = 0.9 0.9 1.5\nCompressedData = True\nCompressedDataSize = " +
                           std::to_string(z.size()) + "\n",
                       "LOCAL") +
                z);
  auto v = ReadMetaImage(dir.file("c.mha"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kF32);
  CHECK(v->spacing == Vec3d{0.9, 0.9, 1.5});
  for (int i = 0; i < 12; ++i) CHECK(v->value(static_cast<uint64_t>(i)) == values[i]);

  // Cut short, the same stream is an error that names the file.
  WriteFile(dir.file("cut.mha"),
            MetaHeader("MET_FLOAT", "CompressedData = True\n", "LOCAL") + z.substr(0, z.size() / 2));
  CHECK_FAILS_WITH(ReadMetaImage(dir.file("cut.mha")), Code::kCorrupt, dir.file("cut.mha"));
}

TEST_CASE("ReadMetaImage errors name the file and what is wrong", "[io]") {
  TempDir dir;
  const std::string data(24, '\0');
  SECTION("missing ElementDataFile line") {
    const std::string path = dir.file("nodf.mhd");
    WriteFile(path, "ObjectType = Image\nNDims = 3\nDimSize = 3 2 2\nElementType = MET_SHORT\n");
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kCorrupt, "ElementDataFile", path);
  }
  SECTION("bad ElementType") {
    const std::string path = dir.file("type.mha");
    WriteFile(path, MetaHeader("MET_COMPLEX", "", "LOCAL") + data);
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kUnsupported, "ElementType 'MET_COMPLEX'", path);
  }
  SECTION("NDims 5") {
    const std::string path = dir.file("5d.mha");
    WriteFile(path, "NDims = 5\nDimSize = 3 2 2 1 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n" + data);
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kUnsupported, "NDims '5'", "NDims 4", path);
  }
  SECTION("truncated data") {
    const std::string path = dir.file("short.mha");
    WriteFile(path, MetaHeader("MET_SHORT", "", "LOCAL") + data.substr(0, 23));
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kCorrupt, "truncated", "23 bytes", "24", path);
  }
  SECTION("too much data") {
    const std::string path = dir.file("long.mha");
    WriteFile(path, MetaHeader("MET_SHORT", "", "LOCAL") + data + "x");
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kCorrupt, "too long", "25 bytes", path);
  }
  SECTION("missing data file") {
    const std::string path = dir.file("gone.mhd");
    WriteFile(path, MetaHeader("MET_SHORT", "", "gone.raw"));
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kNotFound, path, "'gone.raw'", "does not exist");
  }
  SECTION("a header line without '='") {
    const std::string path = dir.file("eq.mhd");
    WriteFile(path, "NDims 3\nElementDataFile = x.raw\n");
    CHECK_FAILS_WITH(ReadMetaImage(path), Code::kCorrupt, path + ":1:", "'NDims 3'");
  }
}

// Same bug as in ReadNrrd: the volume was allocated before the data size was checked.
TEST_CASE("ReadMetaImage rejects a tiny payload for huge DimSize without allocating (bad_alloc bug)",
          "[io]") {
  TempDir dir;
  const std::string header = "NDims = 3\nDimSize = 4000 4000 4000\nElementType = MET_UCHAR\n";
  test::AddressSpaceLimit limit(1024);  // an attempt to allocate the 64 GB volume throws
  WriteFile(dir.file("raw.mha"), header + "ElementDataFile = LOCAL\ntiny");
  CHECK_FAILS_WITH(ReadMetaImage(dir.file("raw.mha")), Code::kCorrupt, "truncated", "64000000000");
  WriteFile(dir.file("z.mha"), header + "CompressedData = True\nElementDataFile = LOCAL\n" +
                                   Zlib(std::string(1000, 'a')));
  CHECK_FAILS_WITH(ReadMetaImage(dir.file("z.mha")), Code::kCorrupt, "truncated", "64000000000");
}

// ---- NIfTI ---------------------------------------------------------------------------------------

template <typename T>
void SwapInPlace(T* v) {
  char b[sizeof(T)];
  std::memcpy(b, v, sizeof(T));
  std::reverse(b, b + sizeof(T));
  std::memcpy(v, b, sizeof(T));
}

nifti_1_header Nifti1(const std::array<short, 4>& dim, short datatype, short bitpix,
                      const Vec3d& spacing) {
  nifti_1_header h;
  std::memset(&h, 0, sizeof h);
  h.sizeof_hdr = 348;
  for (int i = 0; i < 4; ++i) h.dim[i] = dim[i];
  for (int i = 4; i < 8; ++i) h.dim[i] = 1;
  h.datatype = datatype;
  h.bitpix = bitpix;
  h.pixdim[0] = 1;
  for (int i = 0; i < 3; ++i) h.pixdim[i + 1] = static_cast<float>(spacing[i]);
  h.vox_offset = 352;
  h.scl_slope = 1;
  h.scl_inter = 0;
  std::memcpy(h.magic, "n+1\0", 4);
  return h;
}

// Header, the 4 zero bytes of the (empty) extension flag, then the data.
std::string NiiFile(const nifti_1_header& h, const std::string& data) {
  std::string out(reinterpret_cast<const char*>(&h), sizeof h);
  out += std::string(4, '\0');
  return out + data;
}

nifti_2_header Nifti2(const std::array<int64_t, 4>& dim, short datatype, short bitpix,
                      const Vec3d& spacing) {
  nifti_2_header h;
  std::memset(&h, 0, sizeof h);
  h.sizeof_hdr = 540;
  std::memcpy(h.magic, "n+2\0\r\n\032\n", 8);
  for (int i = 0; i < 4; ++i) h.dim[i] = dim[i];
  for (int i = 4; i < 8; ++i) h.dim[i] = 1;
  h.datatype = datatype;
  h.bitpix = bitpix;
  h.pixdim[0] = 1;
  for (int i = 0; i < 3; ++i) h.pixdim[i + 1] = spacing[i];
  h.vox_offset = 544;
  h.scl_slope = 1;
  h.scl_inter = 0;
  return h;
}

std::string Nii2File(const nifti_2_header& h, const std::string& data) {
  static_assert(sizeof(nifti_2_header) == 540);
  std::string out(reinterpret_cast<const char*>(&h), sizeof h);
  out += std::string(4, '\0');
  return out + data;
}

void WriteGz(const std::string& path, const std::string& bytes) {
  gzFile gz = gzopen(path.c_str(), "wb");
  REQUIRE(gz != nullptr);
  REQUIRE(gzwrite(gz, bytes.data(), static_cast<unsigned>(bytes.size())) == static_cast<int>(bytes.size()));
  REQUIRE(gzclose(gz) == Z_OK);
}

TEST_CASE("ReadNifti reads NIfTI-1 int16, uint8 and float with spacing from pixdim", "[io]") {
  TempDir dir;
  SECTION("int16 stays i16") {
    std::vector<int16_t> values = {-1024, -1, 0, 1, 3071, 32767};
    WriteFile(dir.file("i16.nii"),
              NiiFile(Nifti1({3, 3, 2, 1}, DT_INT16, 16, {0.8, 0.9, 2.5}), AsBytes(values)));
    auto v = ReadNifti(dir.file("i16.nii"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kI16);
    CHECK(v->dims == Dims{3, 2, 1});
    CHECK(v->spacing[0] == Approx(0.8));
    CHECK(v->spacing[1] == Approx(0.9));
    CHECK(v->spacing[2] == 1);  // a single slice has no z spacing
    for (size_t i = 0; i < values.size(); ++i) CHECK(v->value(static_cast<uint64_t>(i)) == values[i]);
  }
  SECTION("uint8 stays u8") {
    std::vector<uint8_t> values = {0, 1, 128, 255, 17, 42, 99, 200};
    WriteFile(dir.file("u8.nii"), NiiFile(Nifti1({3, 2, 2, 2}, DT_UINT8, 8, {1, 2, 3}), AsBytes(values)));
    auto v = ReadNifti(dir.file("u8.nii"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kU8);
    CHECK(v->dims == Dims{2, 2, 2});
    CHECK(v->spacing == Vec3d{1, 2, 3});
    CHECK(v->value(1, 1, 1) == 200);
    CHECK(v->value(1, 1, 0) == 255);
  }
  SECTION("float stays f32") {
    std::vector<float> values = {-0.5f, 1e-3f, 123456.75f, 0.f};
    WriteFile(dir.file("f.nii"), NiiFile(Nifti1({3, 1, 2, 2}, DT_FLOAT32, 32, {1, 1, 0.5}), AsBytes(values)));
    auto v = ReadNifti(dir.file("f.nii"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kF32);
    CHECK(v->dims == Dims{1, 2, 2});
    CHECK(v->spacing[2] == 0.5);
    for (size_t i = 0; i < values.size(); ++i) CHECK(v->value(static_cast<uint64_t>(i)) == values[i]);
  }
}

TEST_CASE("ReadNifti reads NIfTI-2 (vox_offset 544) and gzipped .nii.gz", "[io]") {
  TempDir dir;
  std::vector<uint16_t> values(4 * 3 * 2);
  for (size_t i = 0; i < values.size(); ++i) values[i] = static_cast<uint16_t>(i * 1000);
  const std::string n2 = Nii2File(Nifti2({3, 4, 3, 2}, DT_UINT16, 16, {0.25, 0.5, 4}), AsBytes(values));
  WriteFile(dir.file("two.nii"), n2);
  WriteGz(dir.file("two.nii.gz"), n2);
  const std::string n1 = NiiFile(Nifti1({3, 4, 3, 2}, DT_UINT16, 16, {0.25, 0.5, 4}), AsBytes(values));
  WriteGz(dir.file("one.nii.gz"), n1);
  for (const char* name : {"two.nii", "two.nii.gz", "one.nii.gz"}) {
    INFO(name);
    auto v = ReadNifti(dir.file(name));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kU16);
    CHECK(v->dims == Dims{4, 3, 2});
    CHECK(v->spacing == Vec3d{0.25, 0.5, 4});
    CHECK(v->value(3, 2, 1) == 23000);
    CHECK(v->value(1, 0, 0) == 1000);
  }
}

TEST_CASE("ReadNifti applies scl_slope and scl_inter", "[io]") {
  TempDir dir;
  SECTION("slope 1, inter -1024 on uint16 gives i16 with negative values") {
    nifti_1_header h = Nifti1({3, 2, 2, 1}, DT_UINT16, 16, {1, 1, 1});
    h.scl_slope = 1;
    h.scl_inter = -1024;
    WriteFile(dir.file("ct.nii"), NiiFile(h, AsBytes(std::vector<uint16_t>{0, 1024, 2048, 4095})));
    auto v = ReadNifti(dir.file("ct.nii"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kI16);
    CHECK(v->value(0) == -1024);
    CHECK(v->value(1) == 0);
    CHECK(v->value(2) == 1024);
    CHECK(v->value(3) == 3071);
  }
  SECTION("a non-integer slope gives f32 scaled values") {
    nifti_1_header h = Nifti1({3, 2, 2, 1}, DT_INT16, 16, {1, 1, 1});
    h.scl_slope = 0.5f;
    h.scl_inter = 10;
    WriteFile(dir.file("s.nii"), NiiFile(h, AsBytes(std::vector<int16_t>{0, 1, -3, 1000})));
    auto v = ReadNifti(dir.file("s.nii"));
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kF32);
    CHECK(v->value(0) == 10);
    CHECK(v->value(1) == 10.5);
    CHECK(v->value(2) == 8.5);
    CHECK(v->value(3) == 510);
  }
  SECTION("slope 0 means no scaling") {
    nifti_1_header h = Nifti1({3, 2, 1, 1}, DT_UINT16, 16, {1, 1, 1});
    h.scl_slope = 0;
    h.scl_inter = 5;
    WriteFile(dir.file("z.nii"), NiiFile(h, AsBytes(std::vector<uint16_t>{3, 60000})));
    auto v = ReadNifti(dir.file("z.nii"));
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kU16);
    CHECK(v->value(1) == 60000);
  }
}

// `content` written to `name` in `dir` does not read, with an error that says `says`.
void FailsToRead(const TempDir& dir, const std::string& name, const std::string& content, const std::string& says) {
  INFO(name);
  WriteFile(dir.file(name), content);
  auto v = ReadVolume(dir.file(name));
  REQUIRE_FALSE(v.ok());
  CHECK_THAT(v.status().message(), Catch::Contains(says));
}

// A VTK legacy STRUCTURED_POINTS file as vtkStructuredPointsWriter writes it: `head` the lines
// from the version to LOOKUP_TABLE, `data` what follows.
std::string VtkFile(const std::string& encoding, const std::string& attributes, const std::string& data,
                    const std::string& geometry = "DIMENSIONS 3 2 2\nSPACING 0.5 0.75 2\nORIGIN -1 2 3\nPOINT_DATA 12\n") {
  return "# vtk DataFile Version 3.0\nvtk output\n" + encoding + "\nDATASET STRUCTURED_POINTS\n" + geometry + attributes +
         data;
}

template <typename T>
std::string BigEndian(const std::vector<T>& v) {
  std::string out = AsBytes(v);
  for (size_t i = 0; i < out.size(); i += sizeof(T)) std::reverse(out.begin() + static_cast<std::ptrdiff_t>(i),
                                                                  out.begin() + static_cast<std::ptrdiff_t>(i + sizeof(T)));
  return out;
}

TEST_CASE("VTK legacy STRUCTURED_POINTS files (ParaView's .vtk) read in ASCII and BINARY, with their geometry", "[io]") {
  TempDir dir;
  const std::vector<uint16_t> u16 = {1, 2, 3, 400, 500, 600, 7000, 8000, 9000, 10, 11, 65535};
  SECTION("ASCII unsigned_short: values, spacing, origin") {
    std::string text;
    for (uint16_t x : u16) text += std::to_string(x) + (x == 600 ? "\n" : " ");
    WriteFile(dir.file("a.vtk"), VtkFile("ASCII", "SCALARS ImageScalars unsigned_short 1\nLOOKUP_TABLE default\n", text + "\n"));
    auto v = ReadVolume(dir.file("a.vtk"));
    REQUIRE(v.ok());
    REQUIRE(v->dims == Dims{3, 2, 2});
    CHECK(v->type == ScalarType::kU16);
    for (size_t i = 0; i < u16.size(); ++i) CHECK(v->value(i) == u16[i]);
    CHECK(v->spacing[1] == Approx(0.75));
    CHECK(v->spacing[2] == Approx(2));
    CHECK(v->origin[0] == Approx(-1));
    CHECK(v->origin[2] == Approx(3));
    CHECK(v->notes.empty());
    auto info = test::RunShastra({"info", dir.file("a.vtk")});
    CHECK(info.exit_code == 0);
    CHECK_THAT(info.out, Catch::Contains("dims:      3 x 2 x 2"));
  }
  SECTION("BINARY float (big-endian) after a vector array: the scalars, with a note naming the other") {
    const std::vector<float> f = {-1.5f, 0, 2.25f, 1e6f, 7, 8, 9, 10, 11, 12, 13, 14};
    std::vector<float> vec(36, 0.5f);
    const std::string attrs = "VECTORS flow float\n" + BigEndian(vec) + "\nSCALARS density float\nLOOKUP_TABLE default\n";
    WriteFile(dir.file("b.vtk"), VtkFile("BINARY", attrs, BigEndian(f) + "\n"));
    auto v = ReadVolume(dir.file("b.vtk"));
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kF32);
    for (size_t i = 0; i < f.size(); ++i) CHECK(v->value(i) == f[i]);
    REQUIRE(v->notes.size() == 1);
    CHECK_THAT(v->notes[0], Catch::Contains("the scalars \"density\" are read; the point data also hold flow (vectors, 3 components)"));
  }
  SECTION("BINARY short, two scalar arrays: the first") {
    const std::vector<int16_t> a = {-1024, -1, 0, 1, 2, 3, 4, 5, 6, 7, 8, 3071}, b(12, 9);
    const std::string data = BigEndian(a) + "\nSCALARS second short 1\nLOOKUP_TABLE default\n" + BigEndian(b) + "\n";
    WriteFile(dir.file("c.vtk"), VtkFile("BINARY", "SCALARS first short 1\nLOOKUP_TABLE default\n", data));
    auto v = ReadVolume(dir.file("c.vtk"));
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kI16);
    CHECK(v->value(0) == -1024);
    CHECK(v->value(11) == 3071);
    REQUIRE(v->notes.size() == 1);
    CHECK_THAT(v->notes[0], Catch::Contains("second (scalars, 1 component)"));
  }
  SECTION("truncated, lying or other files: errors that say what is wrong") {
    auto fails = [&](const std::string& name, const std::string& content, const std::string& says) {
      FailsToRead(dir, name, content, says);
    };
    const std::string lut = "SCALARS s unsigned_short 1\nLOOKUP_TABLE default\n";
    fails("short.vtk", VtkFile("BINARY", lut, AsBytes(u16).substr(0, 7)),
          "s needs 12 values (24 bytes), the file has 7 bytes after its header; the file is truncated");
    fails("few.vtk", VtkFile("ASCII", lut, "1 2 3\n"), "s needs 12 values, the file has 6 bytes after its header");
    fails("spaces.vtk", VtkFile("ASCII", lut, "1 2 3" + std::string(40, ' ') + "\n"),
          "s ends after 3 of its 12 values; the file is truncated");
    // A header that claims 1.6 GB of voxels with a few bytes after it: refused before allocating.
    fails("claims.vtk", VtkFile("BINARY", lut, "0123", "DIMENSIONS 1000 1000 800\nPOINT_DATA 800000000\n"),
          "the file has 4 bytes after its header");
    fails("word.vtk", VtkFile("ASCII", lut, "1 2 x 4 5 6 7 8 9 10 11 12\n"), "value 2 of s is \"x\", not a number");
    fails("lying.vtk", VtkFile("ASCII", lut, "1\n", "DIMENSIONS 3 2 2\nPOINT_DATA 11\n"),
          "POINT_DATA 11 does not match DIMENSIONS 3 2 2 (12 points)");
    fails("huge.vtk", VtkFile("BINARY", lut, "", "DIMENSIONS 100000 100000 100000\nPOINT_DATA 1000000000000000\n"),
          "DIMENSIONS");
    fails("grid.vtk", "# vtk DataFile Version 3.0\nt\nASCII\nDATASET RECTILINEAR_GRID\n",
          "only STRUCTURED_POINTS (image data) is read as a volume");
    fails("cells.vtk", VtkFile("ASCII", "", "", "DIMENSIONS 3 2 2\nCELL_DATA 2\n"), "cell data");
    fails("not.vtk", "hello\n", "not a VTK legacy file");
  }
}

std::string Base64Of(const std::string& in) {
  static const char* a = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (size_t i = 0; i < in.size(); i += 3) {
    const uint32_t n = static_cast<uint8_t>(in[i]) << 16 | (i + 1 < in.size() ? static_cast<uint8_t>(in[i + 1]) << 8 : 0) |
                       (i + 2 < in.size() ? static_cast<uint8_t>(in[i + 2]) : 0);
    out += a[n >> 18 & 63];
    out += a[n >> 12 & 63];
    out += i + 1 < in.size() ? a[n >> 6 & 63] : '=';
    out += i + 2 < in.size() ? a[n & 63] : '=';
  }
  return out;
}

template <typename T>
std::string Le(T v) {
  return std::string(reinterpret_cast<const char*>(&v), sizeof v);
}

// A .vti as vtkXMLImageDataWriter writes it: 3x2x2 points, `arrays` the DataArray elements,
// `appended` the bytes after the '_' of <AppendedData> (none when empty).
std::string Vti(const std::string& file_attrs, const std::string& arrays, const std::string& appended = "",
                const std::string& appended_encoding = "raw") {
  std::string x = "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"1.0\" " + file_attrs +
                  ">\n  <ImageData WholeExtent=\"0 2 0 1 0 1\" Origin=\"-1 2 3\" Spacing=\"0.5 0.75 2\">\n"
                  "    <Piece Extent=\"0 2 0 1 0 1\">\n      <PointData Scalars=\"density\">\n" +
                  arrays + "      </PointData>\n      <CellData>\n      </CellData>\n    </Piece>\n  </ImageData>\n";
  if (!appended.empty()) x += "  <AppendedData encoding=\"" + appended_encoding + "\">\n   _" + appended + "\n  </AppendedData>\n";
  return x + "</VTKFile>\n";
}

TEST_CASE("VTK XML image data (.vti) read in every data mode ParaView writes", "[io]") {
  TempDir dir;
  const std::vector<float> f = {-1.5f, 0, 2.25f, 1e6f, 7, 8, 9, 10, 11, 12, 13, 14};
  const std::string fb = AsBytes(f);
  auto check = [&](const std::string& name, const std::string& content, const std::string& array = "") {
    INFO(name);
    WriteFile(dir.file(name), content);
    ReadOptions o;
    o.array = array;
    auto v = ReadVolume(dir.file(name), o);
    INFO(v.status().ToString());
    REQUIRE(v.ok());
    REQUIRE(v->dims == Dims{3, 2, 2});
    CHECK(v->type == ScalarType::kF32);
    for (size_t i = 0; i < f.size(); ++i) CHECK(v->value(i) == f[i]);
    CHECK(v->spacing[1] == Approx(0.75));
    CHECK(v->origin[2] == Approx(3));
    return v;
  };
  SECTION("ascii") {
    std::string text;
    for (float x : f) text += std::to_string(x) + " ";
    check("ascii.vti", Vti("byte_order=\"LittleEndian\"",
                           "<DataArray type=\"Float32\" Name=\"density\" format=\"ascii\">" + text + "</DataArray>\n"));
  }
  SECTION("binary (base64), UInt32 header; and a second array, named with --array") {
    const std::string density = Base64Of(Le<uint32_t>(48)) + Base64Of(fb);
    const std::string other = Base64Of(Le<uint32_t>(48)) + Base64Of(AsBytes(std::vector<float>(12, 5)));
    const std::string xml = Vti("byte_order=\"LittleEndian\" header_type=\"UInt32\"",
                                "<DataArray type=\"Float32\" Name=\"other\" format=\"binary\">" + other + "</DataArray>\n" +
                                "<DataArray type=\"Float32\" Name=\"density\" format=\"binary\">\n  " + density + "\n</DataArray>\n");
    auto v = check("binary.vti", xml);  // the PointData's Scalars: density
    REQUIRE(v->notes.size() == 1);
    CHECK_THAT(v->notes[0], Catch::Contains("the array \"density\" is read (--array NAME picks another); the point data also hold other"));
    WriteFile(dir.file("pick.vti"), xml);
    ReadOptions o;
    o.array = "other";
    auto other_v = ReadVolume(dir.file("pick.vti"), o);
    REQUIRE(other_v.ok());
    CHECK(other_v->value(3) == 5);
    o.array = "nope";
    auto none = ReadVolume(dir.file("pick.vti"), o);
    REQUIRE_FALSE(none.ok());
    CHECK_THAT(none.status().message(), Catch::Contains("no point data array named \"nope\"; it has other, density"));
  }
  SECTION("appended raw, zlib in blocks of 20 bytes, UInt64 headers") {
    std::string blocks, sizes;
    for (size_t at = 0; at < fb.size(); at += 20) {
      const std::string part = fb.substr(at, 20);
      uLongf n = compressBound(part.size());
      std::string c(n, '\0');
      REQUIRE(compress2(reinterpret_cast<Bytef*>(c.data()), &n, reinterpret_cast<const Bytef*>(part.data()), part.size(), 6) == Z_OK);
      c.resize(n);
      blocks += c;
      sizes += Le<uint64_t>(n);
    }
    const std::string head = Le<uint64_t>(3) + Le<uint64_t>(20) + Le<uint64_t>(8) + sizes;  // 20 + 20 + 8 bytes
    check("zlib.vti", Vti("byte_order=\"LittleEndian\" header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\"",
                          "<DataArray type=\"Float32\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n",
                          head + blocks));
  }
  SECTION("appended raw, LZ4 in blocks of 16 bytes, UInt32 headers (ParaView's LZ4 compressor)") {
    std::string blocks, sizes;
    for (size_t at = 0; at < fb.size(); at += 16) {
      const std::string part = fb.substr(at, 16);
      std::string c(static_cast<size_t>(LZ4_compressBound(static_cast<int>(part.size()))), '\0');
      const int n = LZ4_compress_default(part.data(), c.data(), static_cast<int>(part.size()), static_cast<int>(c.size()));
      REQUIRE(n > 0);
      c.resize(static_cast<size_t>(n));
      blocks += c;
      sizes += Le<uint32_t>(static_cast<uint32_t>(n));
    }
    const std::string head = Le<uint32_t>(3) + Le<uint32_t>(16) + Le<uint32_t>(0) + sizes;  // 3 full blocks
    check("lz4.vti", Vti("header_type=\"UInt32\" compressor=\"vtkLZ4DataCompressor\"",
                         "<DataArray type=\"Float32\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n", head + blocks));
    FailsToRead(dir, "badlz4.vti",
                Vti("header_type=\"UInt32\" compressor=\"vtkLZ4DataCompressor\"",
                    "<DataArray type=\"Float32\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n",
                    Le<uint32_t>(1) + Le<uint32_t>(48) + Le<uint32_t>(48) + Le<uint32_t>(10) + "0123456789"),
                "does not inflate");
  }
  SECTION("appended base64, big-endian") {
    std::string be = fb;
    for (size_t i = 0; i < be.size(); i += 4) std::reverse(be.begin() + static_cast<std::ptrdiff_t>(i), be.begin() + static_cast<std::ptrdiff_t>(i + 4));
    std::string h = Le<uint32_t>(48);
    std::reverse(h.begin(), h.end());
    check("b64.vti", Vti("byte_order=\"BigEndian\" header_type=\"UInt32\"",
                         "<DataArray type=\"Float32\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n",
                         Base64Of(h) + Base64Of(be), "base64"));
  }
  SECTION("damaged, truncated, lying or other files: errors that say what is wrong") {
    auto fails = [&](const std::string& name, const std::string& content, const std::string& says) {
      FailsToRead(dir, name, content, says);
    };
    const std::string arr = "<DataArray type=\"Float32\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n";
    fails("short.vti", Vti("header_type=\"UInt32\"", arr, Le<uint32_t>(48) + fb.substr(0, 20)), "data is cut short");
    fails("lying.vti", Vti("header_type=\"UInt32\"", arr, Le<uint32_t>(4000) + fb), "its header gives 4000 bytes");
    fails("zlying.vti", Vti("header_type=\"UInt32\" compressor=\"vtkZLibDataCompressor\"", arr,
                            Le<uint32_t>(1) + Le<uint32_t>(1u << 30) + Le<uint32_t>(0) + Le<uint32_t>(10) + "0123456789"),
          "compression header gives");
    fails("badz.vti", Vti("header_type=\"UInt32\" compressor=\"vtkZLibDataCompressor\"", arr,
                          Le<uint32_t>(1) + Le<uint32_t>(48) + Le<uint32_t>(48) + Le<uint32_t>(10) + "0123456789"),
          "does not inflate");
    fails("lzma.vti", Vti("compressor=\"vtkLZMADataCompressor\"", arr, "x"), "compressed with vtkLZMADataCompressor");
    fails("xml.vti", "<VTKFile type=\"ImageData\"><ImageData>", "not well-formed XML");
    fails("poly.vti", "<VTKFile type=\"PolyData\"></VTKFile>", "only ImageData (.vti) is read");
    fails("few.vti", Vti("", "<DataArray type=\"Float32\" Name=\"density\" format=\"ascii\">1 2 3</DataArray>\n"),
          "5 characters cannot hold its 12 ascii values");
    fails("gap.vti", Vti("", "<DataArray type=\"Float32\" Name=\"density\" format=\"ascii\">1 2 3" + std::string(40, ' ') +
                             "</DataArray>\n"),
          "has 3 of its 12 ascii values");
    fails("bomb.vti", Vti("header_type=\"UInt32\" compressor=\"vtkZLibDataCompressor\"", arr,
                          Le<uint32_t>(1) + Le<uint32_t>(48) + Le<uint32_t>(48) + Le<uint32_t>(0) + ""),
          "0 compressed bytes cannot inflate to 48");
  }
}

TEST_CASE("A gzipped NIfTI whose header claims more voxels than the file can hold is refused before allocating", "[io]") {
  TempDir dir;
  WriteGz(dir.file("claims.nii.gz"), NiiFile(Nifti1({3, 1024, 1024, 512}, DT_UINT16, 16, {1, 1, 1}), "abcd"));
  auto v = ReadVolume(dir.file("claims.nii.gz"));
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kCorrupt);
  CHECK_THAT(v.status().message(), Catch::Contains("gzipped bytes cannot hold the 1073741824 bytes of voxels its header gives"));
}

TEST_CASE("A 4D NIfTI (dim[4] time steps) reads the step --time names, and info says how many there are", "[io]") {
  TempDir dir;
  std::vector<int16_t> values;
  for (int t = 0; t < 3; ++t)
    for (int i = 0; i < 12; ++i) values.push_back(static_cast<int16_t>(100 * t + i));
  nifti_1_header h = Nifti1({4, 3, 2, 2}, DT_INT16, 16, {1, 1, 1});
  h.dim[4] = 3;
  WriteFile(dir.file("run.nii"), NiiFile(h, AsBytes(values)));
  for (int t = 0; t < 3; ++t) {
    ReadOptions o;
    o.time = t;
    auto v = ReadVolume(dir.file("run.nii"), o);
    REQUIRE(v.ok());
    CHECK(v->time_steps == 3);
    CHECK(v->time_index == t);
    for (int i = 0; i < 12; ++i) CHECK(v->value(static_cast<uint64_t>(i)) == 100 * t + i);
    auto m = MappedVolume::Open(dir.file("run.nii"), o);  // by reference: the step's bytes
    REQUIRE(m.ok());
    CHECK(m.value()->layout().offset == 352 + static_cast<uint64_t>(t) * 24);
  }
  ReadOptions past;
  past.time = 3;
  auto v = ReadVolume(dir.file("run.nii"), past);
  REQUIRE_FALSE(v.ok());
  CHECK_THAT(v.status().message(), Catch::Contains("--time 3 is not one of its 3 time steps (0..2)"));
  auto info = test::RunShastra({"info", dir.file("run.nii"), "--time", "2"});
  CHECK(info.exit_code == 0);
  CHECK_THAT(info.out, Catch::Contains("time:      step 2 of 3 (0..2; --time T picks another)"));
  CHECK_THAT(info.out, Catch::Contains("range:     200 .. 211"));
  // A step short: truncated, saying so; a fifth dimension (components): refused.
  WriteFile(dir.file("short.nii"), NiiFile(h, AsBytes(values).substr(0, 60)));
  auto cut = ReadVolume(dir.file("short.nii"));
  REQUIRE_FALSE(cut.ok());
  CHECK_THAT(cut.status().message(), Catch::Contains("data of 3 time steps"));
  nifti_1_header h5 = h;
  h5.dim[0] = 5, h5.dim[5] = 3;
  WriteFile(dir.file("vec.nii"), NiiFile(h5, AsBytes(values) + AsBytes(values) + AsBytes(values)));
  auto vec = ReadVolume(dir.file("vec.nii"));
  REQUIRE_FALSE(vec.ok());
  CHECK_THAT(vec.status().message(), Catch::Contains("vector or tensor components"));
  // Other formats hold one step.
  const Volume one = MakePhantom(PhantomKind::kSheppLogan, {8, 8, 8}, ScalarType::kU8).value();
  REQUIRE(WriteNrrd(one, dir.file("one.nrrd"), false).ok());
  ReadOptions o1;
  o1.time = 1;
  CHECK_FALSE(ReadVolume(dir.file("one.nrrd"), o1).ok());
}

// Three steps of a 3x2x2 i16 volume: step t holds 100 t + i.
std::string ThreeSteps() {
  std::vector<int16_t> values;
  for (int t = 0; t < 3; ++t)
    for (int i = 0; i < 12; ++i) values.push_back(static_cast<int16_t>(100 * t + i));
  return AsBytes(values);
}

// Reads every step of `path` (and maps it when `mapped_offset` gives where step 0 lies), checking
// its values and its place among the steps.
void CheckThreeSteps(const std::string& path, uint64_t mapped_offset = UINT64_MAX) {
  for (int t = 0; t < 3; ++t) {
    INFO(path << " step " << t);
    ReadOptions o;
    o.time = t;
    auto v = ReadVolume(path, o);
    REQUIRE(v.ok());
    CHECK(v->dims == Dims{3, 2, 2});
    CHECK(v->time_steps == 3);
    CHECK(v->time_index == t);
    for (int i = 0; i < 12; ++i) CHECK(v->value(static_cast<uint64_t>(i)) == 100 * t + i);
    if (mapped_offset == UINT64_MAX) continue;
    auto m = MappedVolume::Open(path, o);
    REQUIRE(m.ok());
    CHECK(m.value()->layout().offset == mapped_offset + static_cast<uint64_t>(t) * 24);
    CHECK(m.value()->geometry().time_steps == 3);
  }
  ReadOptions past;
  past.time = 3;
  auto v = ReadVolume(path, past);
  REQUIRE_FALSE(v.ok());
  CHECK(v.status().code() == Code::kInvalidArgument);
  CHECK_THAT(v.status().message(), Catch::Contains("--time 3 is not one of its 3 time steps (0..2)"));
}

TEST_CASE("A 4D NRRD (time axis last) reads the step --time names, raw, gzip, ascii and detached", "[io]") {
  TempDir dir;
  const std::string steps = ThreeSteps();
  const std::string head = "type: int16\ndimension: 4\nsizes: 3 2 2 3\nendian: little\n";
  const std::string raw = Nrrd(head + "kinds: domain domain domain time\nencoding: raw\n", steps);
  WriteFile(dir.file("raw.nrrd"), raw);
  CheckThreeSteps(dir.file("raw.nrrd"), raw.size() - steps.size());
  // space directions with 'none' for time; the spacing is the spatial vectors' lengths.
  WriteFile(dir.file("sd.nrrd"), Nrrd(head + "space: left-posterior-superior\n"
                                             "space directions: (2,0,0) (0,3,0) (0,0,4) none\nencoding: raw\n", steps));
  CheckThreeSteps(dir.file("sd.nrrd"));
  CHECK(ReadVolume(dir.file("sd.nrrd"))->spacing == Vec3d{2, 3, 4});
  WriteFile(dir.file("gz.nrrd"), Nrrd(head + "encoding: gzip\n", Gzip(steps)));
  CheckThreeSteps(dir.file("gz.nrrd"));
  std::string text;
  for (size_t i = 0; i < steps.size() / 2; ++i) {
    int16_t x;
    std::memcpy(&x, steps.data() + 2 * i, 2);
    text += std::to_string(x) + (i % 3 == 2 ? "\n" : " ");
  }
  WriteFile(dir.file("a.nrrd"), Nrrd(head + "encoding: ascii\n", text));
  CheckThreeSteps(dir.file("a.nrrd"));
  WriteFile(dir.file("d.raw"), steps);
  WriteFile(dir.file("d.nhdr"), "NRRD0004\n" + head + "encoding: raw\ndata file: d.raw\n");
  CheckThreeSteps(dir.file("d.nhdr"), 0);

  // The info tool lists the steps.
  auto info = test::RunShastra({"info", dir.file("gz.nrrd"), "--time", "1"});
  CHECK(info.exit_code == 0);
  CHECK_THAT(info.out, Catch::Contains("time:      step 1 of 3 (0..2; --time T picks another)"));
  CHECK_THAT(info.out, Catch::Contains("range:     100 .. 111"));

  // Truncated: the steps the file holds read, the missing one is named as truncated.
  WriteFile(dir.file("cut.nrrd"), Nrrd(head + "encoding: gzip\n", Gzip(steps.substr(0, 48))));
  ReadOptions o1, o2;
  o1.time = 1, o2.time = 2;
  CHECK(ReadVolume(dir.file("cut.nrrd"), o1).ok());
  CHECK_FAILS_WITH(ReadVolume(dir.file("cut.nrrd"), o2), Code::kCorrupt, "truncated", "48 of the 72 bytes");
  WriteFile(dir.file("cut-raw.nrrd"), Nrrd(head + "encoding: raw\n", steps.substr(0, 70)));
  CHECK_FAILS_WITH(ReadVolume(dir.file("cut-raw.nrrd")), Code::kCorrupt, "truncated", "70 bytes", "72");
  WriteFile(dir.file("cut.txt.nrrd"), Nrrd(head + "encoding: ascii\n", text.substr(0, text.size() / 2)));
  CHECK_FAILS_WITH(ReadVolume(dir.file("cut.txt.nrrd"), o2), Code::kCorrupt, "ascii data is truncated", "of 36 values");

  // Components, or a non-spatial axis first, are refused with what to do.
  WriteFile(dir.file("rgb.nrrd"), Nrrd(head + "kinds: domain domain domain RGB-color\nencoding: raw\n", steps));
  CHECK_FAILS_WITH(ReadVolume(dir.file("rgb.nrrd")), Code::kUnsupported, "axis 3 is 'RGB-color'", "unu slice");
  WriteFile(dir.file("list.nrrd"), Nrrd("type: int16\ndimension: 4\nsizes: 3 3 2 2\nendian: little\n"
                                        "kinds: list domain domain domain\nencoding: raw\n", steps));
  CHECK_FAILS_WITH(ReadVolume(dir.file("list.nrrd")), Code::kUnsupported, "axis 0 is 'list'", "unu permute");
  WriteFile(dir.file("none0.nrrd"), Nrrd(head + "space directions: none (1,0,0) (0,1,0) (0,0,1)\nencoding: raw\n", steps));
  CHECK_FAILS_WITH(ReadVolume(dir.file("none0.nrrd")), Code::kUnsupported, "axis 0 has none", "time axis last");
  WriteFile(dir.file("kinds3.nrrd"), Nrrd(head + "kinds: domain domain time\nencoding: raw\n", steps));
  CHECK_FAILS_WITH(ReadVolume(dir.file("kinds3.nrrd")), Code::kCorrupt, "'kinds' has 3 words");
  // A header claiming more steps than any file holds is refused before anything is allocated.
  WriteFile(dir.file("many.nrrd"), Nrrd("type: int16\ndimension: 4\nsizes: 512 512 512 9000000000\nendian: little\n"
                                        "encoding: gzip\n", Gzip(steps)));
  CHECK_FAILS_WITH(ReadVolume(dir.file("many.nrrd")), Code::kTooLarge, "9000000000 time steps");
}

TEST_CASE("A 4D MetaImage (NDims 4) reads the step --time names, raw, compressed and detached", "[io]") {
  TempDir dir;
  const std::string steps = ThreeSteps();
  const std::string head = "ObjectType = Image\nNDims = 4\nDimSize = 3 2 2 3\nElementSpacing = 2 3 4 0.5\n"
                           "ElementType = MET_SHORT\n";
  const std::string local = head + "ElementDataFile = LOCAL\n";
  WriteFile(dir.file("a.mha"), local + steps);
  CheckThreeSteps(dir.file("a.mha"), local.size());
  CHECK(ReadVolume(dir.file("a.mha"))->spacing == Vec3d{2, 3, 4});
  WriteFile(dir.file("z.mha"), head + "CompressedData = True\nElementDataFile = LOCAL\n" + Zlib(steps));
  CheckThreeSteps(dir.file("z.mha"));
  WriteFile(dir.file("b.raw"), steps);
  WriteFile(dir.file("b.mhd"), head + "ElementDataFile = b.raw\n");
  CheckThreeSteps(dir.file("b.mhd"), 0);
  WriteFile(dir.file("cut.mha"), local + steps.substr(0, 60));
  CHECK_FAILS_WITH(ReadVolume(dir.file("cut.mha")), Code::kCorrupt, "truncated", "60 bytes", "72");
  WriteFile(dir.file("cutz.mha"), head + "CompressedData = True\nElementDataFile = LOCAL\n" + Zlib(steps.substr(0, 48)));
  ReadOptions o2;
  o2.time = 2;
  CHECK_FAILS_WITH(ReadVolume(dir.file("cutz.mha"), o2), Code::kCorrupt, "truncated", "48 of the 72 bytes");
}

TEST_CASE("NIfTI float NaN and infinite voxels are kept as they are, and info counts them apart", "[io]") {
  TempDir dir;
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const std::vector<float> values = {409, nan, 1000, 13361, nan, 500, -inf, 700, nan, 800, 900, 1000};
  WriteFile(dir.file("nan.nii"), NiiFile(Nifti1({3, 3, 2, 2}, DT_FLOAT32, 32, {1, 1, 1}), AsBytes(values)));
  auto v = ReadVolume(dir.file("nan.nii"));
  REQUIRE(v.ok());
  int nans = 0;
  for (uint64_t i = 0; i < v->voxel_count(); ++i) nans += std::isnan(v->value(i));
  CHECK(nans == 3);  // (libnifti's own read turns them into 0)
  auto info = test::RunShastra({"info", dir.file("nan.nii")});
  CHECK(info.exit_code == 0);
  CHECK_THAT(info.out, Catch::Contains("range:     409 .. 13361"));
  CHECK_THAT(info.out, Catch::Contains("non-finite: 3 NaN, 0 +Inf, 1 -Inf"));
  CHECK_THAT(info.out, Catch::Contains("mean:      2333.75"));  // of the 8 finite ones
}

TEST_CASE("NIfTI-1/2 and ANALYZE 7.5 .hdr/.img pairs open from either file, gzipped or not", "[io]") {
  TempDir dir;
  const std::vector<uint16_t> values = {1, 2, 3, 400, 500, 600, 7000, 8000, 9000, 10, 11, 12};
  nifti_1_header ni1 = Nifti1({3, 3, 2, 2}, DT_UINT16, 16, {0.5, 0.75, 2});
  std::memcpy(ni1.magic, "ni1\0", 4);
  ni1.vox_offset = 0;
  const std::string hdr1(reinterpret_cast<const char*>(&ni1), sizeof ni1);
  auto check = [&](const std::string& path) {
    INFO(path);
    auto v = ReadVolume(path);
    REQUIRE(v.ok());
    REQUIRE(v->dims == Dims{3, 2, 2});
    CHECK(v->type == ScalarType::kU16);
    for (size_t i = 0; i < values.size(); ++i) CHECK(v->value(i) == values[i]);
    CHECK(v->spacing[0] == Approx(0.5));
    CHECK(v->spacing[2] == Approx(2));
    return v;
  };
  SECTION("NIfTI-1 'ni1': by the .hdr and by the .img") {
    WriteFile(dir.file("a.hdr"), hdr1);
    WriteFile(dir.file("a.img"), AsBytes(values));
    check(dir.file("a.hdr"));
    check(dir.file("a.img"));
    CHECK(check(dir.file("a.hdr"))->notes.empty());
  }
  SECTION("gzipped .hdr.gz and .img.gz") {
    WriteGz(dir.file("g.hdr.gz"), hdr1);
    WriteGz(dir.file("g.img.gz"), AsBytes(values));
    check(dir.file("g.hdr.gz"));
    check(dir.file("g.img.gz"));
  }
  SECTION("NIfTI-2 'ni2'") {
    nifti_2_header ni2 = Nifti2({3, 3, 2, 2}, DT_UINT16, 16, {0.5, 0.75, 2});
    std::memcpy(ni2.magic, "ni2\0\r\n\032\n", 8);
    ni2.vox_offset = 0;
    WriteFile(dir.file("b.hdr"), std::string(reinterpret_cast<const char*>(&ni2), sizeof ni2));
    WriteFile(dir.file("b.img"), AsBytes(values));
    check(dir.file("b.img"));
  }
  SECTION("ANALYZE 7.5 (no magic): read as libnifti reads it, with a note") {
    nifti_1_header an = ni1;
    std::memset(an.magic, 0, 4);
    WriteFile(dir.file("an.hdr"), std::string(reinterpret_cast<const char*>(&an), sizeof an));
    WriteFile(dir.file("an.img"), AsBytes(values));
    auto v = check(dir.file("an.img"));
    REQUIRE(v->notes.size() == 1);
    CHECK_THAT(v->notes[0], Catch::Contains("ANALYZE 7.5"));
    // A lone .nii without magic is still refused.
    WriteFile(dir.file("an.nii"), std::string(reinterpret_cast<const char*>(&an), sizeof an) + AsBytes(values));
    auto nii = ReadVolume(dir.file("an.nii"));
    REQUIRE_FALSE(nii.ok());
    CHECK_THAT(nii.status().message(), Catch::Contains("no 'n+1' magic"));
  }
  SECTION("a missing or short .img, a missing .hdr: errors naming the file") {
    WriteFile(dir.file("m.hdr"), hdr1);
    auto missing = ReadVolume(dir.file("m.hdr"));
    REQUIRE_FALSE(missing.ok());
    CHECK_THAT(missing.status().message(), Catch::Contains("its data file " + dir.file("m") + ".img is missing"));
    WriteFile(dir.file("m.img"), AsBytes(values).substr(0, 10));
    auto shorter = ReadVolume(dir.file("m.hdr"));
    REQUIRE_FALSE(shorter.ok());
    CHECK(shorter.status().code() == Code::kCorrupt);
    CHECK_THAT(shorter.status().message(),
               Catch::Contains(dir.file("m.img") + ": data file is too short: 10 bytes, its header " + dir.file("m.hdr") +
                               " needs 24"));
    WriteFile(dir.file("lone.img"), AsBytes(values));
    auto lone = ReadVolume(dir.file("lone.img"));
    REQUIRE_FALSE(lone.ok());
    CHECK_THAT(lone.status().message(), Catch::Contains("its header " + dir.file("lone") + ".hdr is missing"));
  }
  SECTION("an uncompressed pair maps its .img (data by reference)") {
    WriteFile(dir.file("r.hdr"), hdr1);
    WriteFile(dir.file("r.img"), AsBytes(values));
    auto m = MappedVolume::Open(dir.file("r.hdr"));
    REQUIRE(m.ok());
    CHECK(m.value()->layout().path.find("r.img") != std::string::npos);
    CHECK(m.value()->layout().offset == 0);
    CHECK(m.value()->geometry().dims == Dims{3, 2, 2});
  }
}

TEST_CASE("ReadNifti reads a byte-swapped (big-endian) header and data", "[io]") {
  TempDir dir;
  nifti_1_header h = Nifti1({3, 3, 1, 2}, DT_INT16, 16, {0.5, 0.75, 3});
  h.scl_slope = 1;
  SwapInPlace(&h.sizeof_hdr);
  for (auto& d : h.dim) SwapInPlace(&d);
  SwapInPlace(&h.datatype);
  SwapInPlace(&h.bitpix);
  for (auto& p : h.pixdim) SwapInPlace(&p);
  SwapInPlace(&h.vox_offset);
  SwapInPlace(&h.scl_slope);
  SwapInPlace(&h.scl_inter);
  const std::vector<int16_t> values = {258, -1024, 0, 1, -2, 3000};
  WriteFile(dir.file("be.nii"), NiiFile(h, AsBytes(values, /*big_endian=*/true)));
  auto v = ReadNifti(dir.file("be.nii"));
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->dims == Dims{3, 1, 2});
  CHECK(v->spacing[0] == Approx(0.5));
  CHECK(v->spacing[2] == Approx(3));
  for (size_t i = 0; i < values.size(); ++i) CHECK(v->value(static_cast<uint64_t>(i)) == values[i]);
}

TEST_CASE("ReadNifti errors name the file and what is wrong", "[io]") {
  TempDir dir;
  const std::string data(2 * 2 * 2 * 2, '\0');
  const std::string path = dir.file("bad.nii");
  SECTION("truncated data") {
    WriteFile(path, NiiFile(Nifti1({3, 2, 2, 2}, DT_INT16, 16, {1, 1, 1}), data.substr(0, 15)));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "truncated", "367", "368", path);
  }
  SECTION("truncated .nii.gz") {
    const std::string gzpath = dir.file("bad.nii.gz");
    WriteGz(gzpath, NiiFile(Nifti1({3, 2, 2, 2}, DT_INT16, 16, {1, 1, 1}), data.substr(0, 15)));
    CHECK_FAILS_WITH(ReadNifti(gzpath), Code::kCorrupt, "truncated", gzpath);
  }
  SECTION("bad magic") {
    nifti_1_header h = Nifti1({3, 2, 2, 2}, DT_INT16, 16, {1, 1, 1});
    std::memcpy(h.magic, "abc\0", 4);
    WriteFile(path, NiiFile(h, data));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "magic", path);
  }
  SECTION("bad NIfTI-2 magic") {
    nifti_2_header h = Nifti2({3, 2, 2, 2}, DT_INT16, 16, {1, 1, 1});
    std::memcpy(h.magic, "xyz\0\0\0\0\0", 8);
    WriteFile(path, Nii2File(h, data));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "n+2", path);
  }
  SECTION("header too short") {
    WriteFile(path, std::string(100, '\0'));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "too short", "100 bytes", "348", path);
  }
  SECTION("not a NIfTI header size") {
    WriteFile(path, std::string(400, 'x'));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "not a NIfTI file", path);
  }
  SECTION("unsupported datatype DT_COMPLEX64") {
    WriteFile(path, NiiFile(Nifti1({3, 2, 2, 2}, DT_COMPLEX64, 64, {1, 1, 1}), data + data + data + data));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kUnsupported, "datatype 32", path);
  }
  SECTION("5D with 3 components (4D reads a time step: its own test case)") {
    nifti_1_header h = Nifti1({5, 2, 2, 2}, DT_INT16, 16, {1, 1, 1});
    h.dim[4] = 1, h.dim[5] = 3;
    WriteFile(path, NiiFile(h, data + data + data));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kUnsupported, "dim[5] = 3", path);
  }
  SECTION("dim[1] = 0") {
    WriteFile(path, NiiFile(Nifti1({3, 0, 2, 2}, DT_INT16, 16, {1, 1, 1}), data));
    CHECK_FAILS_WITH(ReadNifti(path), Code::kCorrupt, "dim[1] is 0", path);
  }
  SECTION("missing file") {
    CHECK_FAILS_WITH(ReadNifti(dir.file("none.nii")), Code::kNotFound, dir.file("none.nii"));
  }
}

// Same bug as in ReadNrrd: a "probe" volume of the full size was allocated to check the sizes.
TEST_CASE("ReadNifti rejects a short file with huge dims without allocating (bad_alloc bug)", "[io]") {
  TempDir dir;
  nifti_2_header h = Nifti2({3, 4000, 4000, 4000}, DT_UINT8, 8, {1, 1, 1});
  test::AddressSpaceLimit limit(1024);  // an attempt to allocate the 64 GB volume throws
  WriteFile(dir.file("huge.nii"), Nii2File(h, "tiny"));
  CHECK_FAILS_WITH(ReadNifti(dir.file("huge.nii")), Code::kCorrupt, "truncated", "64000000544");
  // Beyond 64 GiB it is kTooLarge.
  h.dim[1] = h.dim[2] = h.dim[3] = 100000;
  WriteFile(dir.file("huger.nii"), Nii2File(h, "tiny"));
  CHECK_FAILS_WITH(ReadNifti(dir.file("huger.nii")), Code::kTooLarge, "64 GiB");
}

// ---- Raw bricks ----------------------------------------------------------------------------------

TEST_CASE("ParseRawLayout parses WxHxD:TYPE[:le|be]", "[io]") {
  auto a = ParseRawLayout("512x512x113:u16:be");
  REQUIRE(a.ok());
  CHECK(a->dims == Dims{512, 512, 113});
  CHECK(a->type == ScalarType::kU16);
  CHECK(a->big_endian);
  auto b = ParseRawLayout("4x5x6:f32");
  REQUIRE(b.ok());
  CHECK(b->dims == Dims{4, 5, 6});
  CHECK(b->type == ScalarType::kF32);
  CHECK_FALSE(b->big_endian);
  auto c = ParseRawLayout("1x1x1:int16:le");
  REQUIRE(c.ok());
  CHECK(c->type == ScalarType::kI16);
}

TEST_CASE("ParseRawLayout rejects bad layouts, naming the part that is wrong", "[io]") {
  CHECK_FAILS_WITH(ParseRawLayout("512x512x113"), Code::kInvalidArgument, "'512x512x113'",
                   "missing ':TYPE'", "512x512x113:u16:be");
  CHECK_FAILS_WITH(ParseRawLayout("512x512x113:u12"), Code::kInvalidArgument, "type 'u12'",
                   "u8, u16, i16, f32");
  CHECK_FAILS_WITH(ParseRawLayout("512x512x113:u16:middle"), Code::kInvalidArgument,
                   "byte order 'middle'", "le or be");
  CHECK_FAILS_WITH(ParseRawLayout("512x512:u16"), Code::kInvalidArgument, "three sizes");
  CHECK_FAILS_WITH(ParseRawLayout("512x0x113:u16"), Code::kInvalidArgument, "size '0'", "positive");
  CHECK_FAILS_WITH(ParseRawLayout("512xx113:u16"), Code::kInvalidArgument, "size ''");
  CHECK_FAILS_WITH(ParseRawLayout("axbxc:u8"), Code::kInvalidArgument, "size 'a'");
}

// Bug: a fourth size was ignored, so "4x4x4x4:u8" read a 4x4x4 brick without complaint.
TEST_CASE("ParseRawLayout rejects four sizes (4x4x4x4 was read as 4x4x4)", "[io]") {
  CHECK_FAILS_WITH(ParseRawLayout("4x4x4x4:u8"), Code::kInvalidArgument, "three sizes");
  CHECK_FAILS_WITH(ParseRawLayout("4x4x4x:u8"), Code::kInvalidArgument, "'4x4x4x:u8'");
}

TEST_CASE("ParseSpacing accepts three positive numbers only", "[io]") {
  auto s = ParseSpacing("0.5,0.5,2");
  REQUIRE(s.ok());
  CHECK(s.value() == Vec3d{0.5, 0.5, 2});
  for (const char* bad : {"1,2", "1,2,3,4", "1,0,2", "1,-1,2", "a,b,c", "1,,2", "", "1,2,inf", "1,2,nan"}) {
    INFO(bad);
    CHECK_FAILS_WITH(ParseSpacing(bad), Code::kInvalidArgument, "--spacing", "three positive numbers");
  }
}

TEST_CASE("ReadRaw reads little- and big-endian u16 and f32", "[io]") {
  TempDir dir;
  const std::vector<uint16_t> u = {1, 258, 65535, 0, 4000, 7, 8, 9};
  WriteFile(dir.file("le.raw"), AsBytes(u));
  WriteFile(dir.file("be.raw"), AsBytes(u, /*big_endian=*/true));
  for (bool big : {false, true}) {
    INFO((big ? "be" : "le"));
    auto layout = ParseRawLayout(big ? "2x2x2:u16:be" : "2x2x2:u16:le");
    REQUIRE(layout.ok());
    auto v = ReadRaw(dir.file(big ? "be.raw" : "le.raw"), layout.value());
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->type == ScalarType::kU16);
    CHECK(v->dims == Dims{2, 2, 2});
    for (size_t i = 0; i < u.size(); ++i) CHECK(v->value(static_cast<uint64_t>(i)) == u[i]);
  }
  const std::vector<float> f = {-1.5f, 3.25f, 1e6f, 0.f};
  WriteFile(dir.file("f_be.raw"), AsBytes(f, /*big_endian=*/true));
  auto layout = ParseRawLayout("4x1x1:f32:be");
  REQUIRE(layout.ok());
  auto v = ReadRaw(dir.file("f_be.raw"), layout.value());
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->type == ScalarType::kF32);
  for (size_t i = 0; i < f.size(); ++i) CHECK(v->value(static_cast<uint64_t>(i)) == f[i]);
  layout->big_endian = false;
  WriteFile(dir.file("f_le.raw"), AsBytes(f));
  auto w = ReadRaw(dir.file("f_le.raw"), layout.value());
  REQUIRE(w.ok());
  CHECK(w->value(2) == 1e6);
}

TEST_CASE("ReadRaw rejects a file of the wrong size, naming both sizes", "[io]") {
  TempDir dir;
  auto layout = ParseRawLayout("4x4x4:u16");
  REQUIRE(layout.ok());
  WriteFile(dir.file("short.raw"), std::string(127, '\0'));
  CHECK_FAILS_WITH(ReadRaw(dir.file("short.raw"), layout.value()), Code::kCorrupt,
                   dir.file("short.raw"), "127 bytes", "needs 128", "4x4x4:u16");
  WriteFile(dir.file("long.raw"), std::string(129, '\0'));
  CHECK_FAILS_WITH(ReadRaw(dir.file("long.raw"), layout.value()), Code::kCorrupt, "129 bytes", "128");
  CHECK_FAILS_WITH(ReadRaw(dir.file("none.raw"), layout.value()), Code::kNotFound, dir.file("none.raw"));
}

// ---- ReadVolume ----------------------------------------------------------------------------------

TEST_CASE("ReadVolume chooses the reader by extension", "[io]") {
  TempDir dir;
  const Volume want = Pattern(ScalarType::kI16, {3, 2, 2}, {0.5, 1, 2});
  REQUIRE(WriteNrrd(want, dir.file("a.nrrd"), true).ok());
  REQUIRE(WriteNrrd(want, dir.file("b.nhdr"), false).ok());
  // The same voxels in every other format.
  const std::string raw(want.data.begin(), want.data.end());
  WriteFile(dir.file("c.mha"), MetaHeader("MET_SHORT", "ElementSpacing = 0.5 1 2\n", "LOCAL") + raw);
  WriteFile(dir.file("d.raw"), raw);
  WriteFile(dir.file("d.mhd"), MetaHeader("MET_SHORT", "ElementSpacing = 0.5 1 2\n", "d.raw"));
  const std::string nii = NiiFile(Nifti1({3, 3, 2, 2}, DT_INT16, 16, {0.5, 1, 2}), raw);
  WriteFile(dir.file("e.nii"), nii);
  WriteGz(dir.file("f.nii.gz"), nii);
  WriteFile(dir.file("G.NRRD"), test::ReadFileBytes(dir.file("a.nrrd")));
  for (const char* name : {"a.nrrd", "b.nhdr", "c.mha", "d.mhd", "e.nii", "f.nii.gz", "G.NRRD"}) {
    INFO(name);
    auto v = ReadVolume(dir.file(name));
    INFO(v.status().message());
    REQUIRE(v.ok());
    RequireSameVolume(v.value(), want);
  }
}

TEST_CASE("ReadVolume rejects an unknown extension with a hint listing the formats", "[io]") {
  TempDir dir;
  WriteFile(dir.file("head.vol"), std::string(64, '\0'));
  CHECK_FAILS_WITH(ReadVolume(dir.file("head.vol")), Code::kUnsupported, dir.file("head.vol"),
                   "unknown volume format", ".nii", ".nrrd", ".mhd", "DICOM", "--raw");
}

TEST_CASE("ReadVolume reports a missing file as not found", "[io]") {
  TempDir dir;
  for (const char* name : {"none.vol", "none.nrrd", "none.nhdr", "none.mha", "none.nii", "none.nii.gz"}) {
    INFO(name);
    CHECK_FAILS_WITH(ReadVolume(dir.file(name)), Code::kNotFound, dir.file(name));
  }
}

TEST_CASE("ReadVolume applies the ReadOptions spacing override and raw layout", "[io]") {
  TempDir dir;
  const Volume want = Pattern(ScalarType::kU8, {4, 4, 4}, {1, 1, 1});
  REQUIRE(WriteNrrd(want, dir.file("a.nrrd")).ok());
  ReadOptions options;
  options.has_spacing = true;
  options.spacing = {0.3, 0.4, 5};
  auto v = ReadVolume(dir.file("a.nrrd"), options);
  REQUIRE(v.ok());
  CHECK(v->spacing == Vec3d{0.3, 0.4, 5});

  WriteFile(dir.file("brick.bin"), std::string(want.data.begin(), want.data.end()));
  options.raw = true;
  options.raw_layout = ParseRawLayout("4x4x4:u8").value();
  auto r = ReadVolume(dir.file("brick.bin"), options);
  INFO(r.status().message());
  REQUIRE(r.ok());
  CHECK(r->spacing == Vec3d{0.3, 0.4, 5});
  CHECK(r->data == want.data);
}

// ---- Real scans ----------------------------------------------------------------------------------

TEST_CASE("ReadVolume loads the real CThead scan (big-endian int16) right", "[io][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: skipping real-scan checks");
    return;
  }
  auto v = ReadVolume(data + "/CThead.nhdr");
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->dims == Dims{256, 256, 113});
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->spacing == Vec3d{1, 1, 2});
  double lo, hi;
  ComputeRange(v.value(), &lo, &hi);
  CHECK(lo == 0);     // read little-endian, the data would be noise from -32768 up
  CHECK(hi == 3272);
}

TEST_CASE("ReadVolume loads the real InVesalius cranium scan right", "[io][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: skipping real-scan checks");
    return;
  }
  auto v = ReadVolume(data + "/InVesalius_Cranium.nhdr");
  INFO(v.status().message());
  REQUIRE(v.ok());
  CHECK(v->dims == Dims{256, 256, 108});
  CHECK(v->type == ScalarType::kI16);
  CHECK(v->spacing[0] == Approx(0.9570312));
  CHECK(v->spacing[1] == Approx(0.9570312));
  CHECK(v->spacing[2] == 1.5);
  double lo, hi;
  ComputeRange(v.value(), &lo, &hi);
  CHECK(lo == -1024);
  CHECK(hi == 2986);
}

TEST_CASE("The real CThead scan read back from each format the new readers take: pairs, .vtk, .vti, 4D", "[io][data]") {
  const std::string data = test::SharedDataDir();
  if (data.empty()) {
    test::Skip("../shared/data not found: skipping real-scan checks");
    return;
  }
  auto read = ReadVolume(data + "/CThead.nhdr");
  REQUIRE(read.ok());
  const Volume& ct = read.value();
  const std::string voxels(reinterpret_cast<const char*>(ct.data.data()), ct.data.size());  // i16, host order
  TempDir dir;
  auto same = [&](const std::string& path, const ReadOptions& o = {}) {
    INFO(path);
    auto v = ReadVolume(path, o);
    INFO(v.status().message());
    REQUIRE(v.ok());
    CHECK(v->dims == ct.dims);
    CHECK(v->type == ScalarType::kI16);
    CHECK(v->spacing == ct.spacing);
    CHECK(v->data == ct.data);
    return v;
  };
  // An ANALYZE-style pair: NIfTI-1 'ni1' header, the voxels in the .img.
  nifti_1_header h = Nifti1({3, 256, 256, 113}, DT_INT16, 16, ct.spacing);
  std::memcpy(h.magic, "ni1\0", 4);
  h.vox_offset = 0;
  WriteFile(dir.file("ct.hdr"), std::string(reinterpret_cast<const char*>(&h), sizeof h));
  WriteFile(dir.file("ct.img"), voxels);
  same(dir.file("ct.hdr"));
  // Legacy VTK, BINARY (big-endian, as VTK writes it).
  std::string be = voxels;
  for (size_t i = 0; i < be.size(); i += 2) std::swap(be[i], be[i + 1]);
  WriteFile(dir.file("ct.vtk"), "# vtk DataFile Version 3.0\nCThead\nBINARY\nDATASET STRUCTURED_POINTS\nDIMENSIONS 256 256 113\n"
                                "SPACING 1 1 2\nORIGIN 0 0 0\nPOINT_DATA 7405568\nSCALARS density short 1\n"
                                "LOOKUP_TABLE default\n" + be + "\n");
  same(dir.file("ct.vtk"));
  // XML image data, appended raw and zlib-compressed in VTK's 32 KiB blocks, UInt64 headers.
  std::string blocks, sizes;
  const size_t kBlock = 32768;
  for (size_t at = 0; at < voxels.size(); at += kBlock) {
    const std::string part = voxels.substr(at, kBlock);
    uLongf n = compressBound(part.size());
    std::string c(n, '\0');
    REQUIRE(compress2(reinterpret_cast<Bytef*>(c.data()), &n, reinterpret_cast<const Bytef*>(part.data()), part.size(), 6) == Z_OK);
    c.resize(n);
    blocks += c;
    sizes += Le<uint64_t>(n);
  }
  const uint64_t count = (voxels.size() + kBlock - 1) / kBlock, last = voxels.size() % kBlock;
  WriteFile(dir.file("ct.vti"),
            "<?xml version=\"1.0\"?>\n<VTKFile type=\"ImageData\" version=\"1.0\" byte_order=\"LittleEndian\" "
            "header_type=\"UInt64\" compressor=\"vtkZLibDataCompressor\">\n<ImageData WholeExtent=\"0 255 0 255 0 112\" "
            "Origin=\"0 0 0\" Spacing=\"1 1 2\">\n<Piece Extent=\"0 255 0 255 0 112\">\n<PointData Scalars=\"density\">\n"
            "<DataArray type=\"Int16\" Name=\"density\" format=\"appended\" offset=\"0\"/>\n</PointData>\n</Piece>\n"
            "</ImageData>\n<AppendedData encoding=\"raw\">\n_" +
                Le<uint64_t>(count) + Le<uint64_t>(kBlock) + Le<uint64_t>(last) + sizes + blocks +
                "\n</AppendedData>\n</VTKFile>\n");
  same(dir.file("ct.vti"));
  // A 4D NRRD of three steps: the scan, the scan with the top half zeroed, the scan again.
  std::string half = voxels;
  std::fill(half.begin(), half.begin() + static_cast<std::ptrdiff_t>(half.size() / 2), '\0');
  WriteFile(dir.file("ct4.nrrd"), "NRRD0004\ntype: int16\ndimension: 4\nsizes: 256 256 113 3\nspacings: 1 1 2 nan\n"
                                  "kinds: domain domain domain time\nendian: little\nencoding: raw\n\n" + voxels + half + voxels);
  ReadOptions o;
  o.time = 2;
  auto step2 = same(dir.file("ct4.nrrd"), o);
  CHECK(step2->time_steps == 3);
  o.time = 1;
  auto step1 = ReadVolume(dir.file("ct4.nrrd"), o);
  REQUIRE(step1.ok());
  CHECK(step1->value(0, 0, 112) == ct.value(0, 0, 112));
  CHECK(step1->value(128, 128, 20) == 0);
}

}  // namespace
}  // namespace shastra
