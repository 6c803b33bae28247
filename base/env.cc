// base/env.cc — the POSIX Env (base/env.h).
#include "base/env.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <fstream>
#include <iterator>

#include "base/log.h"
#include "base/parallel.h"

namespace shastra {

namespace {
Status Errno() { return IoError(std::strerror(errno)); }
}  // namespace

uint64_t Env::UnixNow() { return static_cast<uint64_t>(std::time(nullptr)); }

int Env::Cpus() { return HardwareThreads(); }

void Env::Log(const char* role, const std::string& text) { LogEvent(role, "%s", text.c_str()); }

Result<int> Env::Open(const std::string& path, int flags, int mode) {
  const int fd = ::open(path.c_str(), flags | O_CLOEXEC, mode);
  if (fd < 0) return Errno();
  return fd;
}

Status Env::Write(int fd, const void* data, size_t size) {
  const auto* p = static_cast<const char*>(data);
  size_t at = 0;
  while (at < size) {
    const ssize_t k = ::write(fd, p + at, size - at);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return k < 0 ? Errno() : IoError("write made no progress");
    at += static_cast<size_t>(k);
  }
  return Status::Ok();
}

Status Env::Sync(int fd) { return ::fsync(fd) == 0 ? Status::Ok() : Errno(); }

Status Env::SyncData(int fd) { return ::fdatasync(fd) == 0 ? Status::Ok() : Errno(); }

Status Env::Truncate(int fd, uint64_t size) {
  if (::ftruncate(fd, static_cast<off_t>(size)) != 0 || ::lseek(fd, 0, SEEK_END) < 0) return Errno();
  return Status::Ok();
}

Status Env::Rename(const std::string& from, const std::string& to) {
  return ::rename(from.c_str(), to.c_str()) == 0 ? Status::Ok() : Errno();
}

void Env::Close(int fd) { ::close(fd); }

void Env::Unlink(const std::string& path) { ::unlink(path.c_str()); }

Result<std::string> Env::ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return errno == ENOENT ? NotFound(std::strerror(errno)) : Errno();
  std::string all((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  if (in.bad()) return Errno();
  return all;
}

Result<pid_t> Env::Spawn(const std::vector<std::string>& argv, const SpawnOptions& options) {
  return shastra::Spawn(argv, options);
}

void Env::Kill(pid_t pid, int sig) { ::kill(pid, sig); }

std::vector<std::pair<pid_t, int>> Env::Reap() {
  std::vector<std::pair<pid_t, int>> out;
  int status;
  for (pid_t pid; (pid = ::waitpid(-1, &status, WNOHANG)) > 0;) out.emplace_back(pid, status);
  return out;
}

Env* DefaultEnv() {
  static Env env;
  return &env;
}

}  // namespace shastra
