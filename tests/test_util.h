// Helpers for tests: scratch directories, running the real ./shastra binary, shared data.
#ifndef SHASTRA_TESTS_TEST_UTIL_H_
#define SHASTRA_TESTS_TEST_UTIL_H_

#include <string>
#include <vector>

namespace shastra::test {

// A fresh directory under $TMPDIR (or /tmp), removed with everything in it on destruction.
class TempDir {
 public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }

 private:
  std::string path_;
};

// Path of the shastra binary under test: $SHASTRA_BIN, else ./shastra (tests run from the
// repository root).
std::string ShastraBinary();

struct RunResult {
  int exit_code = -1;  // -1 when killed by a signal
  std::string out;     // stdout
  std::string err;     // stderr
};
// Runs ShastraBinary() with args (no shell), capturing stdout and stderr.
RunResult RunShastra(const std::vector<std::string>& args);

// Directory of the real scans (../shared/data), or "" when absent (a user's fresh clone).
std::string SharedDataDir();

void WriteFile(const std::string& path, const std::string& bytes);
std::string ReadFileBytes(const std::string& path);

}  // namespace shastra::test

#endif  // SHASTRA_TESTS_TEST_UTIL_H_
