// base/subprocess.h — starting a program: the one way SHASTRA starts processes (the kernel's
// render servers and session managers, the DICOM helper, the daemons tests and benchmarks run).
//
// Spawn uses posix_spawn: the child gets the descriptors named in `fds` (each dup'ed onto its
// number, or /dev/null), keeps 0..2 that are not named, and has every other descriptor closed —
// sockets and pipes of this process never leak into it, CLOEXEC or not. The caller owns the pid:
// it must reap the child (waitpid) and close its own ends of any pipes. Thread-safe. Errors are
// kIoError naming the program and what failed; nothing is left open on failure.
#ifndef SHASTRA_BASE_SUBPROCESS_H_
#define SHASTRA_BASE_SUBPROCESS_H_

#include <sys/types.h>

#include <string>
#include <utility>
#include <vector>

#include "base/status.h"

namespace shastra {

inline constexpr int kDevNull = -1;  // as a parent descriptor in SpawnOptions::fds

struct SpawnOptions {
  std::vector<std::pair<int, int>> fds;        // (descriptor in the child, this process's one or kDevNull)
  const std::vector<std::string>* env = nullptr;  // the child's environment; null: this process's
  bool search_path = false;                    // look argv[0] up in PATH (as execvp does)
  std::string program;                         // exec'd instead of argv[0] when not empty
};

Result<pid_t> Spawn(const std::vector<std::string>& argv, const SpawnOptions& options = {});

}  // namespace shastra

#endif  // SHASTRA_BASE_SUBPROCESS_H_
