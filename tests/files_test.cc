// ReplaceFile (base/files.h): the whole new file or the old one, never a part; no temporary left.
#include <sys/stat.h>

#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include <catch2/catch.hpp>

#include "base/files.h"
#include "tests/test_util.h"

namespace shastra {
namespace {

std::string Slurp(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

TEST_CASE("ReplaceFile writes a new file, replaces an old one whole, and leaves no temporary", "[files]") {
  test::TempDir dir;
  const std::string path = dir.file("state");
  REQUIRE(ReplaceFile(path, "first\n").ok());
  CHECK(Slurp(path) == "first\n");
  const std::string big(1 << 20, 'x');
  REQUIRE(ReplaceFile(path, big, 0600).ok());
  CHECK(Slurp(path) == big);
  struct stat st {};
  REQUIRE(::stat(path.c_str(), &st) == 0);
  CHECK((st.st_mode & 0777) == 0600);  // the new file's mode, not the old one's
  size_t entries = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) entries += e.path().filename() == "state" ? 0 : 1;
  CHECK(entries == 0);
}

TEST_CASE("ReplaceFile names the file and keeps the old one when it cannot write", "[files]") {
  test::TempDir dir;
  const Status missing = ReplaceFile(dir.file("no/such/dir/state"), "x");
  CHECK(missing.code() == Code::kIoError);
  CHECK_THAT(missing.message(), Catch::Contains("no/such/dir/state.tmp") && Catch::Contains("check the directory"));
  // A directory in the way of the rename: the old "file" stays, the temporary goes.
  std::filesystem::create_directories(dir.file("taken/inside"));
  const Status blocked = ReplaceFile(dir.file("taken"), "x");
  CHECK(blocked.code() == Code::kIoError);
  CHECK_THAT(blocked.message(), Catch::Contains("cannot replace") && Catch::Contains("taken"));
  CHECK(std::filesystem::is_directory(dir.file("taken/inside")));
  size_t entries = 0;
  for (const auto& e : std::filesystem::directory_iterator(dir.path())) entries += e.path().filename() == "taken" ? 0 : 1;
  CHECK(entries == 0);
}

}  // namespace
}  // namespace shastra
