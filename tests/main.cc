// The Catch2 runner; kept alone in its own translation unit because it is slow to compile.
#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include <stdlib.h>
#include <unistd.h>

#include <cstring>
#include <filesystem>
#include <string>

#include "volume/volume.h"

int main(int argc, char** argv) {
  // Reading a DICOM series starts this binary again as its GDCM helper (volume/volume.h).
  if (argc >= 2 && std::strcmp(argv[1], "dicom-worker") == 0) return shastra::RunDicomWorker(argc - 1, argv + 1);
  // The programs the tests start keep per-user files (POLY's recent list) under
  // $XDG_CONFIG_HOME: give them a directory of this run's own, never the user's.
  std::string config = (std::filesystem::temp_directory_path() / ("shastra-test-config." + std::to_string(::getpid()))).string();
  ::setenv("XDG_CONFIG_HOME", config.c_str(), 1);
  // And the block hashes `shastra render` keeps of mapped files ($XDG_CACHE_HOME/shastra).
  ::setenv("XDG_CACHE_HOME", (config + "/cache").c_str(), 1);
  const int failed = Catch::Session().run(argc, argv);
  std::error_code ec;
  std::filesystem::remove_all(config, ec);
  return failed;
}
