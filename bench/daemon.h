// bench/daemon.h — a `shastra` daemon started for a benchmark: its readiness line gives the
// address; killed on destruction. Header-only: each bench/*.cc is its own program.
#ifndef SHASTRA_BENCH_DAEMON_H_
#define SHASTRA_BENCH_DAEMON_H_

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "base/subprocess.h"

namespace shastra::bench {

// User and system CPU seconds of one of a process's threads, or of all of them (tid ""); 0 when gone.
struct TaskCpu {
  double user = 0, system = 0;
  double total() const { return user + system; }
};
inline TaskCpu ReadTaskCpu(pid_t pid, const std::string& tid) {
  TaskCpu c;
  const std::string path = "/proc/" + std::to_string(pid) + (tid.empty() ? "" : "/task/" + tid) + "/stat";
  FILE* f = std::fopen(path.c_str(), "r");
  if (!f) return c;
  char buf[1024];
  const size_t n = std::fread(buf, 1, sizeof buf - 1, f);
  std::fclose(f);
  buf[n] = 0;
  const char* p = std::strrchr(buf, ')');  // after "pid (comm)"
  unsigned long long utime = 0, stime = 0;
  if (!p || std::sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %*u %*u %*u %*u %llu %llu", &utime, &stime) != 2) return c;
  const double tick = static_cast<double>(::sysconf(_SC_CLK_TCK));
  c.user = static_cast<double>(utime) / tick;
  c.system = static_cast<double>(stime) / tick;
  return c;
}

class Daemon {
 public:
  // Runs `$SHASTRA_BIN args...` (default ./shastra) with stderr to /dev/null (a log line per
  // event would drown the table; see BENCH_DAEMON_LOG below) and waits for the line "ROLE
  // listening on HOST:PORT".
  explicit Daemon(std::vector<std::string> args) {
    const char* bin = std::getenv("SHASTRA_BIN");
    args.insert(args.begin(), bin ? bin : "./shastra");
    const std::string ready = args[1] + " listening on ";
    int out[2];
    if (::pipe(out) != 0) return;
    SpawnOptions options;
    // BENCH_DAEMON_LOG=DIR: each daemon's log, at debug level (a line per cell), to DIR/dN.log
    // (N counting the daemons this process started) instead of /dev/null.
    int log = -1;
    static int started = 0;
    if (const char* dir = std::getenv("BENCH_DAEMON_LOG")) {
      log = ::open((std::string(dir) + "/d" + std::to_string(started++) + ".log").c_str(),
                   O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
      if (log >= 0) args.insert(args.end(), {"--log-level", "debug"});
    }
    options.fds = {{1, out[1]}, {2, log >= 0 ? log : kDevNull}};
    auto pid = Spawn(args, options);
    pid_ = pid.ok() ? pid.value() : -1;
    if (log >= 0) ::close(log);
    ::close(out[1]);
    std::string line;
    char c;
    while (::read(out[0], &c, 1) == 1 && c != '\n') line += c;
    ::close(out[0]);
    if (line.rfind(ready, 0) == 0) address_ = line.substr(ready.size());
  }
  ~Daemon() {
    if (pid_ > 0) {
      ::kill(pid_, SIGKILL);
      ::waitpid(pid_, nullptr, 0);
    }
  }
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;
  const std::string& address() const { return address_; }  // "" when it did not start
  pid_t pid() const { return pid_; }
  // CPU seconds (user + system) it has used so far.
  double CpuSeconds() const { return ReadTaskCpu(pid_, "").total(); }
  // Its peak resident set so far (VmHWM, kB; 0 when gone).
  long PeakRssKb() const {
    FILE* f = std::fopen(("/proc/" + std::to_string(pid_) + "/status").c_str(), "r");
    if (!f) return 0;
    char line[256];
    long kb = 0;
    while (std::fgets(line, sizeof line, f)) {
      if (std::sscanf(line, "VmHWM: %ld", &kb) == 1) break;
    }
    std::fclose(f);
    return kb;
  }

 private:
  pid_t pid_ = -1;
  std::string address_;
};

}  // namespace shastra::bench

#endif  // SHASTRA_BENCH_DAEMON_H_
