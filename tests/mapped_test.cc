// Tests for volumes read in place (volume/mapped.h): for each mappable format a small volume of
// every model type is written (both byte orders where the format has them), located, mapped and
// loaded, and must equal what ReadVolume reads from the same file, byte for byte and in geometry;
// what cannot be mapped is refused naming why and `shastra convert`; the file mapping itself
// (Changed, FIFOs, empty files).
#include <fcntl.h>
#include <nifti1.h>
#include <nifti2.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <future>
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

constexpr ScalarType kTypes[] = {ScalarType::kU8, ScalarType::kU16, ScalarType::kI16, ScalarType::kF32};
const Dims kDims{7, 5, 3};  // odd sizes: no row or slice is a power of two

bool HostBig() {
  const uint16_t probe = 1;
  uint8_t first;
  std::memcpy(&first, &probe, 1);
  return first == 0;
}

std::string RealPath(const std::string& path) {
  char* r = ::realpath(path.c_str(), nullptr);
  REQUIRE(r != nullptr);
  std::string out(r);
  std::free(r);
  return out;
}

// Values over each type's range, every byte of a voxel different from its neighbours' (so that a
// wrong byte order or offset cannot go unseen); negatives for i16 and f32.
Volume Pattern(ScalarType type) {
  auto made = MakeVolume(type, kDims, {0.5, 0.75, 2}, "test");
  REQUIRE(made.ok());
  Volume v = std::move(made.value());
  v.origin = {-10.5, 3.25, 7};
  for (uint64_t i = 0; i < v.voxel_count(); ++i) {
    const uint32_t h = static_cast<uint32_t>((i + 1) * 2654435761u);
    switch (type) {
      case ScalarType::kU8: v.data[i] = static_cast<uint8_t>(h >> 24); break;
      case ScalarType::kU16: v.as<uint16_t>()[i] = static_cast<uint16_t>(h >> 16); break;
      case ScalarType::kI16: v.as<int16_t>()[i] = static_cast<int16_t>(h >> 16); break;
      case ScalarType::kF32: v.as<float>()[i] = static_cast<float>(std::sin(static_cast<double>(i)) * 1234.5678); break;
    }
  }
  return v;
}

// The voxels as a file stores them in the given byte order.
std::string Stored(const Volume& v, bool big_endian) {
  std::string out(reinterpret_cast<const char*>(v.data.data()), v.data.size());
  const size_t n = ScalarSize(v.type);
  if (n > 1 && big_endian != HostBig()) {
    for (size_t i = 0; i < out.size(); i += n) std::reverse(out.begin() + i, out.begin() + i + n);
  }
  return out;
}

void RequireSameVolume(const Volume& got, const Volume& want) {
  REQUIRE(got.type == want.type);
  REQUIRE(got.dims == want.dims);
  CHECK(got.spacing == want.spacing);
  CHECK(got.origin == want.origin);
  REQUIRE(got.data.size() == want.data.size());
  CHECK(std::memcmp(got.data.data(), want.data.data(), want.data.size()) == 0);
}

// Locates, maps and loads `path`, checks all three against ReadVolume (geometry and bytes, the
// mapped voxels against the file's bytes at the offset), and returns the layout for the caller's
// own checks.
VoxelLayout CheckMapsAsRead(const std::string& path, const ReadOptions& options = {}) {
  INFO("file " << path);
  auto read = ReadVolume(path, options);
  INFO("ReadVolume: " << read.status().message());
  REQUIRE(read.ok());
  Volume geometry;
  VoxelLayout layout;
  const Status located = LocateVoxels(path, options, &geometry, &layout);
  INFO("LocateVoxels: " << located.message());
  REQUIRE(located.ok());
  CHECK(geometry.type == read->type);
  CHECK(geometry.dims == read->dims);
  CHECK(geometry.spacing == read->spacing);
  CHECK(geometry.origin == read->origin);
  CHECK(geometry.data.empty());
  CHECK(layout.path == RealPath(layout.path));
  const std::string file = test::ReadFileBytes(layout.path);
  CHECK(layout.file_size == file.size());
  const uint64_t bytes = read->voxel_count() * ScalarSize(read->type);
  REQUIRE(layout.offset + bytes <= file.size());

  auto mapped = MappedVolume::Open(path, options);
  INFO("MappedVolume::Open: " << mapped.status().message());
  REQUIRE(mapped.ok());
  const MappedVolume& mv = *mapped.value();
  CHECK(mv.layout().path == layout.path);
  CHECK(mv.layout().offset == layout.offset);
  CHECK(mv.layout().big_endian == layout.big_endian);
  CHECK(mv.geometry().dims == read->dims);
  CHECK(mv.geometry().data.empty());
  CHECK(mv.swapped() == (ScalarSize(read->type) > 1 && layout.big_endian != HostBig()));
  CHECK(std::memcmp(mv.voxels(), file.data() + layout.offset, bytes) == 0);
  auto loaded = mv.Load();
  INFO("Load: " << loaded.status().message());
  REQUIRE(loaded.ok());
  RequireSameVolume(loaded.value(), read.value());
  return layout;
}

const char* NrrdType(ScalarType t) {
  switch (t) {
    case ScalarType::kU8: return "uint8";
    case ScalarType::kU16: return "uint16";
    case ScalarType::kI16: return "int16";
    case ScalarType::kF32: return "float";
  }
  return "?";
}

const char* MetType(ScalarType t) {
  switch (t) {
    case ScalarType::kU8: return "MET_UCHAR";
    case ScalarType::kU16: return "MET_USHORT";
    case ScalarType::kI16: return "MET_SHORT";
    case ScalarType::kF32: return "MET_FLOAT";
  }
  return "?";
}

// A raw NRRD header for Pattern(type) (no final empty line: `extra` fields may follow).
std::string NrrdFields(ScalarType type, bool big_endian, const std::string& extra = "") {
  return std::string("NRRD0004\ntype: ") + NrrdType(type) +
         "\ndimension: 3\nsizes: 7 5 3\nspacings: 0.5 0.75 2\nspace origin: (-10.5,3.25,7)\nencoding: raw\nendian: " +
         (big_endian ? "big" : "little") + "\n" + extra;
}

std::string MetaFields(ScalarType type, bool big_endian, const std::string& extra, const std::string& data_file) {
  return std::string("ObjectType = Image\nNDims = 3\nDimSize = 7 5 3\nElementType = ") + MetType(type) +
         "\nElementSpacing = 0.5 0.75 2\nOffset = -10.5 3.25 7\nBinaryData = True\nBinaryDataByteOrderMSB = " +
         (big_endian ? "True" : "False") + "\n" + extra + "ElementDataFile = " + data_file + "\n";
}

// ---- NIfTI headers by hand ------------------------------------------------------------------------

short NiftiDatatype(ScalarType t) {
  switch (t) {
    case ScalarType::kU8: return DT_UINT8;
    case ScalarType::kU16: return DT_UINT16;
    case ScalarType::kI16: return DT_INT16;
    case ScalarType::kF32: return DT_FLOAT32;
  }
  return 0;
}

template <typename T>
void SwapInPlace(T* v) {
  char b[sizeof(T)];
  std::memcpy(b, v, sizeof(T));
  std::reverse(b, b + sizeof(T));
  std::memcpy(v, b, sizeof(T));
}

// A NIfTI-1 header for Pattern(type)'s sizes, spacing and origin (qform code 1, identity
// rotation), stored in the given byte order.
// The fields NIfTI-1 and NIfTI-2 headers share, as these tests write them.
template <typename Header>
Header NiftiHeader(int sizeof_hdr, short datatype, short bitpix, double vox_offset) {
  Header h;
  std::memset(&h, 0, sizeof h);
  h.sizeof_hdr = sizeof_hdr;
  h.dim[0] = 3;
  for (int i = 0; i < 3; ++i) h.dim[i + 1] = static_cast<std::remove_reference_t<decltype(h.dim[0])>>(kDims[i]);
  for (int i = 4; i < 8; ++i) h.dim[i] = 1;
  h.datatype = datatype;
  h.bitpix = bitpix;
  h.pixdim[0] = 1;
  h.pixdim[1] = 0.5;
  h.pixdim[2] = 0.75;
  h.pixdim[3] = 2;
  h.vox_offset = static_cast<std::remove_reference_t<decltype(h.vox_offset)>>(vox_offset);
  h.scl_slope = 1;
  h.scl_inter = 0;
  h.qform_code = 1;
  h.qoffset_x = -10.5;
  h.qoffset_y = 3.25;
  h.qoffset_z = 7;
  return h;
}

nifti_1_header Nifti1(short datatype, short bitpix, bool big_endian) {
  nifti_1_header h = NiftiHeader<nifti_1_header>(348, datatype, bitpix, 352);
  std::memcpy(h.magic, "n+1\0", 4);
  if (big_endian != HostBig()) {
    SwapInPlace(&h.sizeof_hdr);
    for (auto& d : h.dim) SwapInPlace(&d);
    SwapInPlace(&h.datatype);
    SwapInPlace(&h.bitpix);
    for (auto& p : h.pixdim) SwapInPlace(&p);
    SwapInPlace(&h.vox_offset);
    SwapInPlace(&h.scl_slope);
    SwapInPlace(&h.scl_inter);
    SwapInPlace(&h.qform_code);
    SwapInPlace(&h.qoffset_x);
    SwapInPlace(&h.qoffset_y);
    SwapInPlace(&h.qoffset_z);
  }
  return h;
}

nifti_2_header Nifti2(short datatype, short bitpix) {
  nifti_2_header h = NiftiHeader<nifti_2_header>(540, datatype, bitpix, 544);
  std::memcpy(h.magic, "n+2\0\r\n\032\n", 8);
  return h;
}

// Header, the 4 zero bytes of the (empty) extension flag, then the data.
template <typename Header>
std::string NiiFile(const Header& h, const std::string& data) {
  return std::string(reinterpret_cast<const char*>(&h), sizeof h) + std::string(4, '\0') + data;
}

std::string Gzip(const std::string& raw) {
  std::string out(compressBound(static_cast<uLong>(raw.size())) + 64, '\0');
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

// ---- Mappable files --------------------------------------------------------------------------------

TEST_CASE("LocateVoxels maps WriteNrrd's raw output of every type, attached and detached, as ReadVolume reads it",
          "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    INFO(ScalarTypeName(type));
    const Volume v = Pattern(type);
    const uint64_t bytes = v.data.size();
    const std::string attached = dir.file(std::string("a-") + ScalarTypeName(type) + ".nrrd");
    REQUIRE(WriteNrrd(v, attached, /*gzip=*/false).ok());
    VoxelLayout a = CheckMapsAsRead(attached);
    CHECK(a.path == RealPath(attached));
    CHECK(a.offset == test::ReadFileBytes(attached).size() - bytes);  // the data end the file
    CHECK(a.big_endian == HostBig());

    const std::string detached = dir.file(std::string("d-") + ScalarTypeName(type) + ".nhdr");
    REQUIRE(WriteNrrd(v, detached, /*gzip=*/false).ok());
    VoxelLayout d = CheckMapsAsRead(detached);
    CHECK(d.path == RealPath(dir.file(std::string("d-") + ScalarTypeName(type) + ".raw")));
    CHECK(d.offset == 0);
    CHECK(d.file_size == bytes);
  }
  // The phantom the tools write, too.
  auto phantom = MakePhantom(PhantomKind::kSheppLogan, {9, 7, 5}, ScalarType::kU16);
  REQUIRE(phantom.ok());
  REQUIRE(WriteNrrd(phantom.value(), dir.file("head.nrrd"), false).ok());
  CheckMapsAsRead(dir.file("head.nrrd"));
}

TEST_CASE("A mapped volume's range, read slab by slab and given back, is ComputeRange's of its voxels", "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    INFO(ScalarTypeName(type));
    const Volume v = Pattern(type);
    const std::string path = dir.file(std::string("r-") + ScalarTypeName(type) + ".nrrd");
    REQUIRE(WriteNrrd(v, path, /*gzip=*/false).ok());
    auto mapped = MappedVolume::Open(path);
    REQUIRE(mapped.ok());
    double want_lo = 0, want_hi = 0;
    ComputeRange(v, &want_lo, &want_hi);
    const uint64_t slice = static_cast<uint64_t>(v.dims[0] * v.dims[1]) * ScalarSize(type);
    for (uint64_t slab : {uint64_t{1}, slice, 3 * slice, uint64_t{64} << 20}) {
      double lo = 1, hi = -1;
      mapped.value()->Range(&lo, &hi, 2, slab);
      CHECK(lo == want_lo);
      CHECK(hi == want_hi);
    }
    // Its pages given back, the voxels read again are the same.
    CHECK(mapped.value()->Load().value().data == v.data);
  }
}

TEST_CASE("LocateVoxels maps raw NRRD in both byte orders, with byte skip, byte skip -1 and line skip", "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    for (bool big : {false, true}) {
      INFO(ScalarTypeName(type) << (big ? " big" : " little") << "-endian");
      const Volume v = Pattern(type);
      const std::string data = Stored(v, big);
      const std::string tag = std::string(ScalarTypeName(type)) + (big ? "-be" : "-le");

      const std::string plain = dir.file(tag + ".nrrd");
      const std::string plain_header = NrrdFields(type, big) + "\n";
      WriteFile(plain, plain_header + data);
      VoxelLayout l = CheckMapsAsRead(plain);
      CHECK(l.offset == plain_header.size());
      CHECK(l.big_endian == (big && ScalarSize(type) > 1));  // single bytes have no order: little

      const std::string skip = dir.file(tag + "-skip.nrrd");
      const std::string skip_header = NrrdFields(type, big, "byte skip: 5\n") + "\n";
      WriteFile(skip, skip_header + "12345" + data);
      CHECK(CheckMapsAsRead(skip).offset == skip_header.size() + 5);

      // byte skip -1: the data end the file, whatever comes between.
      const std::string tail = dir.file(tag + "-tail.nrrd");
      WriteFile(tail, NrrdFields(type, big, "byte skip: -1\n") + "\n" + "a preamble of 27 bytes here" + data);
      CHECK(CheckMapsAsRead(tail).offset == test::ReadFileBytes(tail).size() - data.size());

      // Line skip in a detached data file (and one in attached data).
      WriteFile(dir.file(tag + "-lines.dat"), "a first line\nand a second\n!" + data);
      const std::string lines = dir.file(tag + "-lines.nhdr");
      WriteFile(lines, NrrdFields(type, big, "data file: " + tag + "-lines.dat\nline skip: 2\nbyte skip: 1\n"));
      VoxelLayout ll = CheckMapsAsRead(lines);
      CHECK(ll.path == RealPath(dir.file(tag + "-lines.dat")));
      CHECK(ll.offset == std::string("a first line\nand a second\n").size() + 1);
      const std::string attached_lines = dir.file(tag + "-lines.nrrd");
      const std::string al_header = NrrdFields(type, big, "line skip: 1\n") + "\n";
      WriteFile(attached_lines, al_header + "skip me\n" + data);
      CHECK(CheckMapsAsRead(attached_lines).offset == al_header.size() + 8);
    }
  }
}

TEST_CASE("LocateVoxels reads a NRRD header longer than its first read (a 200 KB comment)", "[mapped]") {
  TempDir dir;
  const Volume v = Pattern(ScalarType::kI16);
  const std::string header = NrrdFields(ScalarType::kI16, false, "# " + std::string(200000, 'c') + "\n") + "\n";
  WriteFile(dir.file("long.nrrd"), header + Stored(v, false));
  CHECK(CheckMapsAsRead(dir.file("long.nrrd")).offset == header.size());
  const std::string mha = MetaFields(ScalarType::kI16, false, "Comment = " + std::string(150000, 'm') + "\n", "LOCAL");
  WriteFile(dir.file("long.mha"), mha + Stored(v, false));
  CHECK(CheckMapsAsRead(dir.file("long.mha")).offset == mha.size());
}

TEST_CASE("LocateVoxels reads only the header: a sparse 1 GiB NRRD is located under a 64 MiB address-space limit",
          "[mapped]") {
  TempDir dir;
  const std::string header = "NRRD0004\ntype: uint8\ndimension: 3\nsizes: 1024 1024 1024\nencoding: raw\n\n";
  const std::string path = dir.file("big.nrrd");
  WriteFile(path, header);
  REQUIRE(::truncate(path.c_str(), static_cast<off_t>(header.size() + (uint64_t{1} << 30))) == 0);
  Volume geometry;
  VoxelLayout layout;
  Status st;
  {
    test::AddressSpaceLimit limit(64);  // reading the voxels (or allocating them) would fail
    st = LocateVoxels(path, {}, &geometry, &layout);
  }
  INFO(st.message());
  REQUIRE(st.ok());
  CHECK(geometry.dims == Dims{1024, 1024, 1024});
  CHECK(layout.offset == header.size());
  CHECK(layout.file_size == header.size() + (uint64_t{1} << 30));
}

TEST_CASE("LocateVoxels maps raw bricks in both byte orders after a header skip, spacing override included",
          "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    for (bool big : {false, true}) {
      INFO(ScalarTypeName(type) << (big ? " big" : " little") << "-endian");
      const Volume v = Pattern(type);
      const std::string path = dir.file(std::string("brick-") + ScalarTypeName(type) + (big ? "-be" : "-le") + ".bin");
      WriteFile(path, std::string(13, 'h') + Stored(v, big));
      ReadOptions options;
      options.raw = true;
      options.raw_layout.dims = kDims;
      options.raw_layout.type = type;
      options.raw_layout.big_endian = big;
      options.raw_layout.header_bytes = 13;
      VoxelLayout l = CheckMapsAsRead(path, options);
      CHECK(l.offset == 13);
      CHECK(l.big_endian == (big && ScalarSize(type) > 1));
      options.has_spacing = true;
      options.spacing = {0.25, 0.5, 3};
      Volume geometry;
      REQUIRE(LocateVoxels(path, options, &geometry, &l).ok());
      CHECK(geometry.spacing == Vec3d{0.25, 0.5, 3});
      CheckMapsAsRead(path, options);
    }
  }
}

TEST_CASE("LocateVoxels maps MetaImage .mhd + .raw and .mha LOCAL of every type in both byte orders, "
          "HeaderSize included",
          "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    for (bool big : {false, true}) {
      INFO(ScalarTypeName(type) << (big ? " big" : " little") << "-endian");
      const Volume v = Pattern(type);
      const std::string data = Stored(v, big);
      const std::string tag = std::string(ScalarTypeName(type)) + (big ? "-be" : "-le");

      WriteFile(dir.file(tag + ".raw"), data);
      WriteFile(dir.file(tag + ".mhd"), MetaFields(type, big, "", tag + ".raw"));
      VoxelLayout l = CheckMapsAsRead(dir.file(tag + ".mhd"));
      CHECK(l.path == RealPath(dir.file(tag + ".raw")));
      CHECK(l.offset == 0);
      CHECK(l.big_endian == (big && ScalarSize(type) > 1));

      WriteFile(dir.file(tag + "-hs.raw"), "0123456789" + data);
      WriteFile(dir.file(tag + "-hs.mhd"), MetaFields(type, big, "HeaderSize = 10\n", tag + "-hs.raw"));
      CHECK(CheckMapsAsRead(dir.file(tag + "-hs.mhd")).offset == 10);

      WriteFile(dir.file(tag + "-end.raw"), "some bytes of a header we skip" + data);
      WriteFile(dir.file(tag + "-end.mhd"), MetaFields(type, big, "HeaderSize = -1\n", tag + "-end.raw"));
      CHECK(CheckMapsAsRead(dir.file(tag + "-end.mhd")).offset == 30);

      const std::string header = MetaFields(type, big, "", "LOCAL");
      WriteFile(dir.file(tag + ".mha"), header + data);
      VoxelLayout local = CheckMapsAsRead(dir.file(tag + ".mha"));
      CHECK(local.path == RealPath(dir.file(tag + ".mha")));
      CHECK(local.offset == header.size());

      const std::string header_hs = MetaFields(type, big, "HeaderSize = 3\n", "LOCAL");
      WriteFile(dir.file(tag + "-hs.mha"), header_hs + "xyz" + data);
      CHECK(CheckMapsAsRead(dir.file(tag + "-hs.mha")).offset == header_hs.size() + 3);
    }
  }
}

TEST_CASE("LocateVoxels maps single-file NIfTI-1 in both byte orders and NIfTI-2, every model type", "[mapped]") {
  TempDir dir;
  for (ScalarType type : kTypes) {
    const Volume v = Pattern(type);
    const short bitpix = static_cast<short>(8 * ScalarSize(type));
    for (bool big : {false, true}) {
      INFO(ScalarTypeName(type) << (big ? " big" : " little") << "-endian NIfTI-1");
      const std::string path = dir.file(std::string("one-") + ScalarTypeName(type) + (big ? "-be" : "-le") + ".nii");
      WriteFile(path, NiiFile(Nifti1(NiftiDatatype(type), bitpix, big), Stored(v, big)));
      VoxelLayout l = CheckMapsAsRead(path);
      CHECK(l.path == RealPath(path));
      CHECK(l.offset == 352);
      CHECK(l.big_endian == (big && ScalarSize(type) > 1));
    }
    INFO(ScalarTypeName(type) << " NIfTI-2");
    const std::string path2 = dir.file(std::string("two-") + ScalarTypeName(type) + ".nii");
    WriteFile(path2, NiiFile(Nifti2(NiftiDatatype(type), bitpix), Stored(v, HostBig())));
    VoxelLayout l2 = CheckMapsAsRead(path2);
    CHECK(l2.offset == 544);
  }
  // scl_slope 0 means no scaling (ReadNifti applies none), whatever scl_inter says.
  nifti_1_header h = Nifti1(DT_INT16, 16, HostBig());
  h.scl_slope = 0;
  h.scl_inter = 5;
  WriteFile(dir.file("slope0.nii"), NiiFile(h, Stored(Pattern(ScalarType::kI16), HostBig())));
  CheckMapsAsRead(dir.file("slope0.nii"));
}

// ---- What cannot be mapped ------------------------------------------------------------------------

TEST_CASE("LocateVoxels refuses what is not stored as it is read: kUnsupported naming why and shastra convert",
          "[mapped]") {
  TempDir dir;
  const Volume v = Pattern(ScalarType::kI16);
  const std::string data = Stored(v, HostBig());
  auto refused = [](const std::string& path, const std::string& why) {
    INFO("file " << path);
    REQUIRE(ReadVolume(path).ok());  // readable, only not mappable
    Volume geometry;
    VoxelLayout layout;
    const Status st = LocateVoxels(path, {}, &geometry, &layout);
    INFO("message: " << st.message());
    CHECK(st.code() == Code::kUnsupported);
    CHECK_THAT(st.message(), Catch::StartsWith(path + ": "));
    CHECK_THAT(st.message(), Catch::Contains(why));
    CHECK_THAT(st.message(), Catch::Contains("`shastra convert " + path + " "));
    CHECK_THAT(st.message(), Catch::Contains("-raw.nrrd` writes a mappable copy"));
    auto mapped = MappedVolume::Open(path);
    REQUIRE_FALSE(mapped.ok());
    CHECK(mapped.status().message() == st.message());
  };
  SECTION("gzip NRRD") {
    REQUIRE(WriteNrrd(v, dir.file("g.nrrd"), /*gzip=*/true).ok());
    refused(dir.file("g.nrrd"), "its data is gzip-compressed");
  }
  SECTION("gzip NRRD, detached") {
    REQUIRE(WriteNrrd(v, dir.file("g.nhdr"), /*gzip=*/true).ok());
    refused(dir.file("g.nhdr"), "its data is gzip-compressed");
  }
  SECTION("ascii NRRD") {
    WriteFile(dir.file("t.nrrd"), "NRRD0004\ntype: int16\ndimension: 3\nsizes: 2 1 1\nencoding: ascii\n\n-3 7\n");
    refused(dir.file("t.nrrd"), "its data is ascii text");
  }
  SECTION("int8 NRRD (widened to i16 on read)") {
    WriteFile(dir.file("i8.nrrd"), "NRRD0004\ntype: int8\ndimension: 3\nsizes: 2 1 1\nencoding: raw\n\n\x01\xff");
    refused(dir.file("i8.nrrd"), "its type int8 is converted to i16 on read");
  }
  SECTION("double NRRD (narrowed to f32 on read)") {
    WriteFile(dir.file("f64.nrrd"), "NRRD0004\ntype: double\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n"
                                    "endian: little\n\n" + std::string(8, '\0'));
    refused(dir.file("f64.nrrd"), "its type float64 is converted to f32 on read");
  }
  SECTION("NIfTI with scl_slope 2") {
    nifti_1_header h = Nifti1(DT_INT16, 16, HostBig());
    h.scl_slope = 2;
    WriteFile(dir.file("scaled.nii"), NiiFile(h, data));
    refused(dir.file("scaled.nii"), "its values are scaled on read (scl_slope 2, scl_inter 0)");
  }
  SECTION("NIfTI int8") {
    WriteFile(dir.file("i8.nii"), NiiFile(Nifti1(DT_INT8, 8, HostBig()), std::string(7 * 5 * 3, '\x80')));
    refused(dir.file("i8.nii"), "its datatype int8 is converted to i16 on read");
  }
  SECTION(".nii.gz") {
    WriteFile(dir.file("z.nii.gz"), Gzip(NiiFile(Nifti1(DT_INT16, 16, HostBig()), data)));
    refused(dir.file("z.nii.gz"), "its data is gzip-compressed");
  }
  SECTION("compressed MetaImage") {
    const std::string packed = Gzip(data);
    WriteFile(dir.file("c.mha"), MetaFields(ScalarType::kI16, HostBig(),
                                            "CompressedData = True\nCompressedDataSize = " +
                                                std::to_string(packed.size()) + "\n",
                                            "LOCAL") +
                                     packed);
    refused(dir.file("c.mha"), "its data is compressed (CompressedData = True)");
  }
  SECTION("MetaImage MET_CHAR") {
    WriteFile(dir.file("c8.raw"), std::string(7 * 5 * 3, '\x7f'));
    WriteFile(dir.file("c8.mhd"), "NDims = 3\nDimSize = 7 5 3\nElementType = MET_CHAR\nElementDataFile = c8.raw\n");
    refused(dir.file("c8.mhd"), "its ElementType MET_CHAR is converted to i16 on read");
  }
}

TEST_CASE("LocateVoxels refuses a directory (a DICOM series) as not mappable, naming shastra convert", "[mapped]") {
  TempDir dir;
  Volume geometry;
  VoxelLayout layout;
  const Status st = LocateVoxels(dir.path(), {}, &geometry, &layout);
  INFO(st.message());
  CHECK(st.code() == Code::kUnsupported);
  CHECK_THAT(st.message(), Catch::Contains("DICOM series"));
  CHECK_THAT(st.message(), Catch::Contains("`shastra convert " + dir.path() + " " + dir.path() + "-raw.nrrd`"));
}

TEST_CASE("LocateVoxels reports a data file shorter than the voxels as kCorrupt, naming it as the readers do",
          "[mapped]") {
  TempDir dir;
  const Volume v = Pattern(ScalarType::kU16);
  const std::string data = Stored(v, HostBig());
  const std::string short_data = data.substr(0, data.size() - 3);
  auto corrupt = [](const std::string& path, const ReadOptions& options, const std::string& names) {
    INFO("file " << path);
    auto read = ReadVolume(path, options);
    REQUIRE_FALSE(read.ok());
    Volume geometry;
    VoxelLayout layout;
    const Status st = LocateVoxels(path, options, &geometry, &layout);
    INFO("message: " << st.message());
    CHECK(st.code() == Code::kCorrupt);
    CHECK_THAT(st.message(), Catch::StartsWith(names + ": "));
    CHECK(st.message() == read.status().message());  // the reader's own words
    auto mapped = MappedVolume::Open(path, options);
    CHECK(mapped.status().code() == Code::kCorrupt);
  };
  SECTION("raw brick") {
    WriteFile(dir.file("brick.bin"), short_data);
    ReadOptions options;
    options.raw = true;
    options.raw_layout.dims = kDims;
    options.raw_layout.type = ScalarType::kU16;
    corrupt(dir.file("brick.bin"), options, dir.file("brick.bin"));
  }
  SECTION("detached NRRD data file") {
    WriteFile(dir.file("d.raw"), short_data);
    WriteFile(dir.file("d.nhdr"), NrrdFields(ScalarType::kU16, HostBig(), "data file: d.raw\n"));
    corrupt(dir.file("d.nhdr"), {}, dir.file("d.raw"));
  }
  SECTION("attached NRRD") {
    WriteFile(dir.file("a.nrrd"), NrrdFields(ScalarType::kU16, HostBig()) + "\n" + short_data);
    corrupt(dir.file("a.nrrd"), {}, dir.file("a.nrrd"));
  }
  SECTION("MetaImage data file") {
    WriteFile(dir.file("m.raw"), short_data);
    WriteFile(dir.file("m.mhd"), MetaFields(ScalarType::kU16, HostBig(), "", "m.raw"));
    corrupt(dir.file("m.mhd"), {}, dir.file("m.raw"));
  }
  SECTION("NIfTI") {
    WriteFile(dir.file("n.nii"), NiiFile(Nifti1(DT_UINT16, 16, HostBig()), short_data));
    corrupt(dir.file("n.nii"), {}, dir.file("n.nii"));
  }
}

TEST_CASE("LocateVoxels passes on the readers' own errors: missing file, missing data file, unknown format",
          "[mapped]") {
  TempDir dir;
  WriteFile(dir.file("x.nhdr"), NrrdFields(ScalarType::kU8, false, "data file: gone.raw\n"));
  WriteFile(dir.file("y.mhd"), MetaFields(ScalarType::kU8, false, "", "gone.raw"));
  WriteFile(dir.file("z.vol"), "voxels");
  WriteFile(dir.file("bad.nrrd"), "NRRD0004\ntype: uint8\nno colon here\n\n");
  for (const std::string& path : {dir.file("none.nrrd"), dir.file("x.nhdr"), dir.file("y.mhd"), dir.file("z.vol"),
                                  dir.file("none.nii"), dir.file("bad.nrrd")}) {
    INFO("file " << path);
    auto read = ReadVolume(path);
    REQUIRE_FALSE(read.ok());
    Volume geometry;
    VoxelLayout layout;
    const Status st = LocateVoxels(path, {}, &geometry, &layout);
    CHECK(st.code() == read.status().code());
    CHECK(st.message() == read.status().message());
  }
}

// ---- The mapping ----------------------------------------------------------------------------------

TEST_CASE("MappedFile maps a whole regular file, and Changed turns true when it is rewritten with another size",
          "[mapped]") {
  TempDir dir;
  const std::string path = dir.file("f.bin");
  WriteFile(path, "0123456789");
  auto file = MappedFile::Open(path);
  INFO(file.status().message());
  REQUIRE(file.ok());
  const MappedFile& f = *file.value();
  CHECK(f.path() == RealPath(path));
  REQUIRE(f.size() == 10);
  CHECK(std::memcmp(f.data(), "0123456789", 10) == 0);
  CHECK_FALSE(f.Changed());
  WriteFile(path, "01234567890123");  // rewritten in place with another size
  CHECK(f.Changed());

  // A file replaced by rename (another inode) of the same size is changed too.
  WriteFile(dir.file("g.bin"), "abcdef");
  auto g = MappedFile::Open(dir.file("g.bin"));
  REQUIRE(g.ok());
  CHECK_FALSE(g.value()->Changed());
  WriteFile(dir.file("g.new"), "ABCDEF");
  REQUIRE(::rename(dir.file("g.new").c_str(), dir.file("g.bin").c_str()) == 0);
  CHECK(g.value()->Changed());
  CHECK(std::memcmp(g.value()->data(), "abcdef", 6) == 0);  // the mapping keeps the old file
  // And one removed.
  REQUIRE(::unlink(dir.file("g.bin").c_str()) == 0);
  CHECK(g.value()->Changed());
}

TEST_CASE("MappedFile maps an empty file as no bytes", "[mapped]") {
  TempDir dir;
  WriteFile(dir.file("empty"), "");
  auto file = MappedFile::Open(dir.file("empty"));
  INFO(file.status().message());
  REQUIRE(file.ok());
  CHECK(file.value()->size() == 0);
  CHECK(file.value()->data() == nullptr);
  CHECK_FALSE(file.value()->Changed());
}

TEST_CASE("MappedFile refuses a directory and a missing path, naming them", "[mapped]") {
  TempDir dir;
  auto d = MappedFile::Open(dir.path());
  REQUIRE_FALSE(d.ok());
  CHECK(d.status().code() == Code::kUnsupported);
  CHECK_THAT(d.status().message(), Catch::Contains(dir.path() + ": is a directory"));
  auto m = MappedFile::Open(dir.file("none"));
  REQUIRE_FALSE(m.ok());
  CHECK(m.status().code() == Code::kNotFound);
  CHECK_THAT(m.status().message(), Catch::Contains(dir.file("none")));
}

TEST_CASE("MappedFile, LocateVoxels and MappedVolume refuse a FIFO at once, without blocking", "[mapped]") {
  TempDir dir;
  const std::string fifo = dir.file("pipe.nrrd");
  REQUIRE(::mkfifo(fifo.c_str(), 0600) == 0);
  // A FIFO named as a detached header's data file, too.
  WriteFile(dir.file("via.nhdr"), NrrdFields(ScalarType::kU8, false, "data file: pipe.nrrd\n"));
  // Run where a blocking open cannot hang the test: if it has not answered in 10 s, a writer
  // opens the FIFO (which releases the reader) and the case fails.
  auto run = std::async(std::launch::async, [&] {
    std::vector<Status> out;
    out.push_back(MappedFile::Open(fifo).status());
    Volume geometry;
    VoxelLayout layout;
    out.push_back(LocateVoxels(fifo, {}, &geometry, &layout));
    out.push_back(MappedVolume::Open(fifo).status());
    out.push_back(LocateVoxels(dir.file("via.nhdr"), {}, &geometry, &layout));
    return out;
  });
  if (run.wait_for(std::chrono::seconds(10)) != std::future_status::ready) {
    const int w = ::open(fifo.c_str(), O_WRONLY | O_NONBLOCK);
    if (w >= 0) ::close(w);
    FAIL("opening the FIFO blocked");
  }
  for (const Status& st : run.get()) {
    INFO(st.message());
    CHECK(st.code() == Code::kUnsupported);
    CHECK_THAT(st.message(), Catch::Contains("pipe.nrrd: is a FIFO"));
  }
}

}  // namespace
}  // namespace shastra
