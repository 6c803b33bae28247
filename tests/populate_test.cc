// tests/populate_test.cc — base/populate.h: fresh pages made resident in one call.
#include <catch2/catch.hpp>

#include <sys/mman.h>
#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <vector>

#include "base/populate.h"

namespace shastra {
namespace {

// Pages of [p, p + pages * page) that are resident, by mincore.
size_t Resident(void* p, size_t pages) {
  const size_t page = static_cast<size_t>(::sysconf(_SC_PAGESIZE));
  std::vector<unsigned char> in(pages);
  REQUIRE(::mincore(p, pages * page, in.data()) == 0);
  size_t n = 0;
  for (unsigned char c : in) n += c & 1;
  return n;
}

TEST_CASE("PopulateForWrite makes the whole pages of a fresh range resident, leaves the part pages at its ends, "
          "and changes no byte",
          "[populate]") {
  const size_t page = static_cast<size_t>(::sysconf(_SC_PAGESIZE));
  const size_t pages = 64;
  void* map = ::mmap(nullptr, pages * page, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
  REQUIRE(map != MAP_FAILED);
  char* p = static_cast<char*>(map);
  CHECK(Resident(p, pages) == 0);
  // From the middle of page 2 to the middle of page 40: pages 3..39 are whole.
  PopulateForWrite(p + 2 * page + 100, 38 * page);
  const size_t got = Resident(p, pages);
  // (A kernel before 5.14 refuses the advice: nothing is populated, and nothing may break.)
  if (got != 0) {
    CHECK(got == 37);
    CHECK(Resident(p + 3 * page, 37) == 37);
    CHECK(Resident(p, 3) == 0);
    CHECK(Resident(p + 40 * page, pages - 40) == 0);
  } else {
    WARN("this kernel does not populate (MADV_POPULATE_WRITE): pages fault as before");
  }
  for (size_t i = 0; i < pages * page; i += 997) CHECK(p[i] == 0);
  p[5 * page] = 7;
  CHECK(p[5 * page] == 7);
  PopulateForWrite(p, 0);              // nothing
  PopulateForWrite(p + 10, page - 20);  // no whole page
  CHECK(p[5 * page] == 7);
  ::munmap(map, pages * page);
}

TEST_CASE("ResidentZeros is n zero bytes, resident", "[populate]") {
  const size_t page = static_cast<size_t>(::sysconf(_SC_PAGESIZE));
  const std::vector<uint8_t> v = ResidentZeros(300 * page + 5);
  REQUIRE(v.size() == 300 * page + 5);
  CHECK(std::all_of(v.begin(), v.end(), [](uint8_t b) { return b == 0; }));
  // Its whole pages (a malloc'd block starts inside a page) are all resident.
  const uintptr_t first = (reinterpret_cast<uintptr_t>(v.data()) + page - 1) / page * page;
  CHECK(Resident(reinterpret_cast<void*>(first), 299) == 299);
  CHECK(ResidentZeros(0).empty());
}

TEST_CASE("PopulateForRead maps a file's pages and part pages, and reads the same bytes", "[populate]") {
  const size_t page = static_cast<size_t>(::sysconf(_SC_PAGESIZE));
  char path[] = "/tmp/populate_test.XXXXXX";
  const int fd = ::mkstemp(path);
  REQUIRE(fd >= 0);
  std::vector<unsigned char> bytes(16 * page);
  for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<unsigned char>(i * 31 + 7);
  REQUIRE(::write(fd, bytes.data(), bytes.size()) == static_cast<ssize_t>(bytes.size()));
  void* map = ::mmap(nullptr, bytes.size(), PROT_READ, MAP_SHARED, fd, 0);
  REQUIRE(map != MAP_FAILED);
  const unsigned char* p = static_cast<const unsigned char*>(map);
  PopulateForRead(p + page + 5, 3 * page);  // pages 1..4, the part pages included
  PopulateForRead(p, 0);
  for (size_t i = 0; i < bytes.size(); ++i) {
    if (p[i] != bytes[i]) FAIL("byte " << i << " differs");
  }
  CHECK(Resident(const_cast<unsigned char*>(p) + page, 4) == 4);  // (in the page cache: written just now)
  ::munmap(map, bytes.size());
  ::close(fd);
  std::remove(path);
}

}  // namespace
}  // namespace shastra
