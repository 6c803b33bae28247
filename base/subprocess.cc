// base/subprocess.cc — Spawn (base/subprocess.h).
#include "base/subprocess.h"

#include <fcntl.h>
#include <spawn.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>

extern char** environ;

namespace shastra {

Result<pid_t> Spawn(const std::vector<std::string>& argv, const SpawnOptions& options) {
  if (argv.empty()) return InvalidArgument("Spawn: no program named");
  const std::string& program = options.program.empty() ? argv[0] : options.program;
  // Each descriptor to give is first copied above every target, so that no dup2 of the child's
  // overwrites one that a later dup2 still reads from. The copies are CLOEXEC: gone in the child.
  std::vector<int> copies;
  auto close_copies = [&] {
    for (int fd : copies) ::close(fd);
  };
  int highest = 2;
  for (const auto& [child, parent] : options.fds) highest = std::max(highest, child);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  for (const auto& [child, parent] : options.fds) {
    if (parent == kDevNull) {
      posix_spawn_file_actions_addopen(&fa, child, "/dev/null", O_RDWR, 0);
      continue;
    }
    const int copy = ::fcntl(parent, F_DUPFD_CLOEXEC, highest + 1);
    if (copy < 0) {
      const int e = errno;
      posix_spawn_file_actions_destroy(&fa);
      close_copies();
      return IoError("cannot start " + program + ": descriptor " + std::to_string(parent) + ": " + std::strerror(e));
    }
    copies.push_back(copy);
    posix_spawn_file_actions_adddup2(&fa, copy, child);
  }
  posix_spawn_file_actions_addclosefrom_np(&fa, highest + 1);
  std::vector<char*> args;
  for (const auto& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  std::vector<char*> envp;
  if (options.env) {
    for (const auto& e : *options.env) envp.push_back(const_cast<char*>(e.c_str()));
    envp.push_back(nullptr);
  }
  pid_t pid = -1;
  char* const* env = options.env ? envp.data() : environ;
  const int rc = options.search_path ? ::posix_spawnp(&pid, program.c_str(), &fa, nullptr, args.data(), env)
                                     : ::posix_spawn(&pid, program.c_str(), &fa, nullptr, args.data(), env);
  posix_spawn_file_actions_destroy(&fa);
  close_copies();
  if (rc != 0) return IoError("cannot start " + program + ": " + std::strerror(rc));
  return pid;
}

}  // namespace shastra
