// Helpers for tests: scratch directories, running the real ./shastra binary, shared data.
#ifndef SHASTRA_TESTS_TEST_UTIL_H_
#define SHASTRA_TESTS_TEST_UTIL_H_

#include <cstddef>
#include <functional>
#include <initializer_list>
#include <string>
#include <vector>

#include "volume/render.h"

// Checks (Catch2) that `result` failed with `want_code` and that its message holds every one of
// the words that follow.
#define CHECK_FAILS_WITH(result, want_code, ...)                              \
  do {                                                                        \
    const auto& r_ = (result);                                                \
    REQUIRE_FALSE(r_.ok());                                                   \
    INFO("message: " << r_.status().message());                              \
    CHECK(r_.status().code() == (want_code));                                 \
    for (const std::string& w_ : std::initializer_list<std::string>{__VA_ARGS__}) \
      CHECK_THAT(r_.status().message(), Catch::Contains(w_));                 \
  } while (0)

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
// Runs ShastraBinary() with args (no shell), capturing stdout and stderr. A non-empty `prefix`
// (absolute program path first) runs it under that, e.g. {"/usr/sbin/ip", "netns", "exec", NS}.
// A run that has not finished after kRunLimitSeconds is killed (exit_code -1, said in err).
constexpr int kRunLimitSeconds = 300;
// A Shepp-Logan phantom (u16, x,y,z voxels) written as NRRD to `path`, which it returns.
std::string WritePhantom(const std::string& path, int x, int y, int z);
// A 4D NRRD of `steps` time steps (at most 5) of a 48^3 Shepp-Logan phantom (u16, raw, attached):
// step t has a bright 8^3 cube (60000) at x = 8t..8t+7, y and z 20..27, so that consecutive
// steps differ only in the blocks the cube leaves and enters. Returns `path`.
std::string WriteMovingCube(const std::string& path, int steps);

// The prefix that runs a program on a fresh virtual X display (1280x1024, 24-bit colour).
extern const std::vector<std::string> kXvfb;
// Says why the running test case checks nothing here (data, a display or privileges missing);
// scripts/run-tests.sh counts such a case as skipped, not passed. The case returns after it.
void Skip(const std::string& why);
// Whether xvfb-run is there; when not, Skip()s saying that `what` is not tested here.
bool HaveXvfb(const std::string& what);
RunResult RunShastra(const std::vector<std::string>& args, const std::vector<std::string>& prefix = {});

// While it lives, this process may map at most `headroom_mb` MiB more than when it was made
// (RLIMIT_AS): an allocation of the size a bad header claims throws std::bad_alloc at once,
// instead of succeeding lazily. For tests of "rejects it without allocating".
class AddressSpaceLimit {
 public:
  explicit AddressSpaceLimit(size_t headroom_mb);
  ~AddressSpaceLimit();
  AddressSpaceLimit(const AddressSpaceLimit&) = delete;
  AddressSpaceLimit& operator=(const AddressSpaceLimit&) = delete;

 private:
  unsigned long long old_soft_ = 0;
  bool set_ = false;
};

// A real ./shastra process running in the background (a daemon under test). Start() waits for
// the readiness line that begins with `ready_prefix` on its stdout (no sleeps; 60 s at most) and
// returns its text; stderr goes to `log_path`. The destructor kills the process (SIGKILL) and
// reaps it.
class Process {
 public:
  Process() = default;
  ~Process();
  Process(const Process&) = delete;
  Process& operator=(const Process&) = delete;
  // Returns the readiness line, or "" when the process exited before printing it.
  std::string Start(const std::vector<std::string>& args, const std::string& ready_prefix, const std::string& log_path,
                    const std::vector<std::string>& prefix = {});
  // Start without waiting: false when it could not be started. WaitLine then waits for its line.
  bool Launch(const std::vector<std::string>& args, const std::string& log_path, const std::vector<std::string>& prefix = {});
  // Another program (a launcher's daemon): argv[0] an absolute path; stdout as for Launch.
  bool LaunchProgram(const std::vector<std::string>& argv, const std::string& log_path);
  // The next stdout line that begins with `ready_prefix` (a launcher's further tasks), or "" when
  // none comes within timeout_ms or the output ends.
  std::string WaitLine(const std::string& ready_prefix, int timeout_ms = 60000);
  void Kill(int sig);  // and waits for it to exit
  int pid() const { return pid_; }

 private:
  int pid_ = -1;
  int out_fd_ = -1;
};

// A shastra process driven line by line (shastra poly --ascii): Send writes a line to its stdin,
// lines come from its stdout. Lines starting with "event " are session notices: Command skips and
// keeps them (events), WaitEvent looks for one. Killed (SIGKILL) on destruction.
class Interactive {
 public:
  Interactive() = default;
  ~Interactive();
  Interactive(const Interactive&) = delete;
  Interactive& operator=(const Interactive&) = delete;
  bool Start(const std::vector<std::string>& args, const std::string& log_path);
  void Send(const std::string& line);
  std::string ReadLine(int timeout_ms = 20000);  // "" on timeout or end of output
  std::string Command(const std::string& line, int timeout_ms = 20000);  // its result line
  bool WaitEvent(const std::string& text, int timeout_ms = 20000);       // an event line containing text
  void Kill(int sig);
  int pid() const { return pid_; }
  std::vector<std::string> events;

 private:
  int pid_ = -1, in_fd_ = -1, out_fd_ = -1;
  std::string buffer_;
};

// A figure of /proc/PID/status in KiB: "VmRSS" (resident), "VmHWM" (peak resident), "VmSize"
// (mapped, which a reserve() by a claimed length grows at once, touched or not); -1 when the
// process is gone or the field is missing.
long ProcStatusKb(int pid, const std::string& field);

// The port at the end of "… HOST:PORT".
int PortOf(const std::string& ready_line);

// Starts the daemon `shastra ROLE --listen LISTEN ARGS...` in `p` and waits for its "ROLE
// listening on" line; returns "HOST:PORT" to reach it (the --listen host, the port it bound), or ""
// when it did not start. stderr goes to `log_path`; `prefix` as for Process::Start.
std::string StartDaemon(Process* p, const std::string& role, const std::vector<std::string>& args,
                        const std::string& log_path, const std::string& listen = "127.0.0.1:0",
                        const std::vector<std::string>& prefix = {});

// Whether this host can listen on the IPv6 loopback [::1] (a container may have IPv6 off); the
// IPv6 tests are skipped, saying so, where it cannot.
bool HaveIpv6Loopback();

// Polls `done` until it holds (daemons converging: directories, heartbeats); false after
// `seconds`. The pause between polls is not synchronisation: each poll asks the real state.
bool Eventually(const std::function<bool()>& done, double seconds = 10);

// Directory of the real scans (../shared/data), or "" when absent (a user's fresh clone).
std::string SharedDataDir();

// Issue 11's real-scan scene for CThead (values as stored, HU + 1024): skin faint over bone, the
// camera 15 degrees above the head (its z runs downward: elevation -15, roll 180), lighting
// 0.2 / 0.7 / 0.2 / 10, a square image of `size` pixels.
RenderSettings SkinOverBoneScene(int size, double azimuth);

// Whether `overlay_png` is a PNG of the size of `base_png` whose pixels differ from it (cells
// drawn over the image): false when either is missing or unreadable.
bool DrawnOver(const std::string& overlay_png, const std::string& base_png);

void WriteFile(const std::string& path, const std::string& bytes);
std::string ReadFileBytes(const std::string& path);

}  // namespace shastra::test

#endif  // SHASTRA_TESTS_TEST_UTIL_H_
