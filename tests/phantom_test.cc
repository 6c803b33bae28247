// Phantoms (MakePhantom) and value statistics (ComputeStats).
#include <array>
#include <cstdint>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include <openssl/evp.h>

#include <catch2/catch.hpp>

#include "base/status.h"
#include "tests/test_util.h"
#include "volume/volume.h"

namespace shastra {
namespace {

TEST_CASE("MakePhantom makes the same voxels as when its digests were pinned", "[io]") {
  // Render servers, benchmarks and tests on other hosts and in other runs rely on every phantom
  // being the same bytes: any change to the generators shows here.
  const std::pair<PhantomKind, const char*> pinned[] = {
      {PhantomKind::kSheppLogan, "c308187dda5a7b330fc830634cceca260122a8413bf195f87d8317a27adfd1f1"},
      {PhantomKind::kMarschnerLobb, "c446d8c8eac12b4ca73eef085049be8a7636e0fe0a77cc8e04ce64e0ce16f1e4"},
      {PhantomKind::kSpheres, "2752f44c5b26b8add31e7056e47083f5b034a270b638c1b668d49f65fbbeaaa3"},
  };
  for (const auto& [kind, digest] : pinned) {
    auto a = MakePhantom(kind, {17, 12, 9}, ScalarType::kF32);
    REQUIRE(a.ok());
    std::array<uint8_t, 32> md{};
    unsigned int len = 0;
    EVP_Digest(a->data.data(), a->data.size(), md.data(), &len, EVP_sha256(), nullptr);
    std::string hex;
    for (uint8_t b : md) hex += "0123456789abcdef"[b >> 4], hex += "0123456789abcdef"[b & 15];
    INFO("phantom kind " << static_cast<int>(kind));
    CHECK(hex == digest);
  }
}

TEST_CASE("MakePhantom shepp-logan u16 has air, brain and skull at the right places", "[io]") {
  // Odd y and z sizes put a row of voxel centres exactly on the x axis; 257 voxels across make the
  // skull shell (0.6624..0.69 of the half width) several voxels thick.
  auto made = MakePhantom(PhantomKind::kSheppLogan, {257, 9, 9}, ScalarType::kU16);
  REQUIRE(made.ok());
  const Volume& v = made.value();
  CHECK(v.type == ScalarType::kU16);
  CHECK(v.value(0, 0, 0) == 0);
  CHECK(v.value(256, 8, 8) == 0);
  CHECK(v.value(128, 4, 4) == Approx(1000).margin(5));  // brain at the centre
  // x = (2*215+1)/257 - 1 = 0.677: inside the outer ellipsoid (0.69), outside the inner (0.6624).
  CHECK(v.value(215, 4, 4) == 2500);
  CHECK(v.value(257 - 1 - 215, 4, 4) == 2500);  // and on the other side
  CHECK(v.value(250, 4, 4) == 0);               // x = 0.949: outside the head
  CHECK(ComputeStats(v, 16).max <= 3000);

  auto cube = MakePhantom(PhantomKind::kSheppLogan, {32, 32, 32}, ScalarType::kU16);
  REQUIRE(cube.ok());
  CHECK(ComputeStats(cube.value(), 16).zero_fraction > 0.5);
}

TEST_CASE("MakePhantom shepp-logan u8 scales to 0..255", "[io]") {
  auto made = MakePhantom(PhantomKind::kSheppLogan, {257, 9, 9}, ScalarType::kU8);
  REQUIRE(made.ok());
  const Volume& v = made.value();
  CHECK(v.type == ScalarType::kU8);
  CHECK(v.value(128, 4, 4) == 85);   // 1000 * 255 / 3000
  CHECK(v.value(215, 4, 4) == 213);  // 2500 * 255 / 3000 = 212.5, rounded
  const ValueStats s = ComputeStats(v, 8);
  CHECK(s.min == 0);
  CHECK(s.max <= 255);
  CHECK(s.max >= 200);
}

TEST_CASE("MakePhantom marschner-lobb f32 stays within [0,1]", "[io]") {
  auto made = MakePhantom(PhantomKind::kMarschnerLobb, {24, 24, 24}, ScalarType::kF32);
  REQUIRE(made.ok());
  const ValueStats s = ComputeStats(made.value(), 8);
  CHECK(s.min >= 0);
  CHECK(s.max <= 1);
  CHECK(s.max - s.min > 0.8);  // the signal spans most of the range
  auto u16 = MakePhantom(PhantomKind::kMarschnerLobb, {24, 24, 24}, ScalarType::kU16);
  REQUIRE(u16.ok());
  CHECK(ComputeStats(u16.value(), 8).max > 50000);  // scaled to the type's range
}

TEST_CASE("MakePhantom spheres hold several distinct values on a zero background", "[io]") {
  auto made = MakePhantom(PhantomKind::kSpheres, {40, 40, 40}, ScalarType::kU16);
  REQUIRE(made.ok());
  const Volume& v = made.value();
  std::set<double> values;
  for (uint64_t i = 0; i < v.voxel_count(); ++i) values.insert(v.value(i));
  CHECK(values.count(0) == 1);
  CHECK(v.value(0, 39, 0) == 0);
  // Plateaus of the nested and separate spheres (partial-volume edges add more values).
  for (double plateau : {1000.0, 2000.0, 3000.0}) {
    INFO(plateau);
    CHECK(values.count(plateau) == 1);
  }
  CHECK(values.size() >= 5);
}

TEST_CASE("MakePhantom rejects bad sizes", "[io]") {
  CHECK_FAILS_WITH(MakePhantom(PhantomKind::kSpheres, {0, 4, 4}, ScalarType::kU8), Code::kCorrupt,
                   "phantom --size");
  CHECK_FAILS_WITH(MakePhantom(PhantomKind::kSpheres, {1 << 20, 1 << 20, 1 << 20}, ScalarType::kU8),
                   Code::kTooLarge, "64 GiB");
}

TEST_CASE("ComputeStats gives min, max, mean, zero fraction and histogram", "[io]") {
  auto made = MakeVolume(ScalarType::kI16, {4, 1, 1}, {1, 1, 1}, "test");
  REQUIRE(made.ok());
  Volume& v = made.value();
  const int16_t values[] = {-10, 0, 10, 30};
  std::memcpy(v.data.data(), values, sizeof values);
  ValueStats s = ComputeStats(v, 4);
  CHECK(s.min == -10);
  CHECK(s.max == 30);
  CHECK(s.mean == 7.5);
  CHECK(s.zero_fraction == 0.25);
  CHECK(s.histogram == std::vector<uint64_t>{1, 1, 1, 1});  // the maximum falls in the last bin

  ValueStats two = ComputeStats(v, 2);  // bins [-10,10) and [10,30]
  CHECK(two.histogram == std::vector<uint64_t>{2, 2});

  auto flat = MakeVolume(ScalarType::kU8, {3, 2, 1}, {1, 1, 1}, "test");
  REQUIRE(flat.ok());
  std::fill(flat->data.begin(), flat->data.end(), uint8_t{5});
  ValueStats f = ComputeStats(flat.value(), 3);
  CHECK(f.min == 5);
  CHECK(f.max == 5);
  CHECK(f.mean == 5);
  CHECK(f.zero_fraction == 0);
  CHECK(f.histogram == std::vector<uint64_t>{6, 0, 0});
}

}  // namespace
}  // namespace shastra
