// base/env.cc — the POSIX Env (base/env.h).
#include "base/env.h"

#include <arpa/inet.h>
#include <dirent.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <iterator>
#include <sstream>

#include "base/log.h"
#include "base/parallel.h"

namespace shastra {

namespace {
Status Errno() { return IoError(std::strerror(errno)); }

// An address as /proc/net/tcp{,6} prints it: each 32-bit group of the address in memory order as
// %08X, then the port as %04X.
std::string ProcAddress(const uint8_t* address, size_t size, uint16_t port) {
  std::string out;
  char buf[16];
  for (size_t i = 0; i + 4 <= size; i += 4) {
    uint32_t group;
    std::memcpy(&group, address + i, 4);
    std::snprintf(buf, sizeof buf, "%08X", group);
    out += buf;
  }
  std::snprintf(buf, sizeof buf, ":%04X", port);
  return out + buf;
}

// Both spellings of an endpoint (the IPv4 one, and the IPv4-mapped IPv6 one), since a socket's
// two ends may be of different families (a v4 client of a v6 listener).
struct Spellings {
  std::string v4, v6;
};
Spellings Spell(const sockaddr_storage& a) {
  Spellings s;
  if (a.ss_family == AF_INET) {
    const auto& in = reinterpret_cast<const sockaddr_in&>(a);
    uint8_t mapped[16] = {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xff, 0xff};
    std::memcpy(mapped + 12, &in.sin_addr, 4);
    s.v4 = ProcAddress(reinterpret_cast<const uint8_t*>(&in.sin_addr), 4, ntohs(in.sin_port));
    s.v6 = ProcAddress(mapped, 16, ntohs(in.sin_port));
  } else if (a.ss_family == AF_INET6) {
    const auto& in6 = reinterpret_cast<const sockaddr_in6&>(a);
    s.v6 = ProcAddress(in6.sin6_addr.s6_addr, 16, ntohs(in6.sin6_port));
    if (IN6_IS_ADDR_V4MAPPED(&in6.sin6_addr)) s.v4 = ProcAddress(in6.sin6_addr.s6_addr + 12, 4, ntohs(in6.sin6_port));
  }
  return s;
}

// The socket of this namespace whose local end is `local` and whose remote end is `remote`, in one
// /proc/net table: its owner's uid and its inode. False when there is none.
bool FindSocket(const char* table, const std::string& local, const std::string& remote, uid_t* uid,
                unsigned long* inode) {
  if (local.empty() || remote.empty()) return false;
  std::ifstream in(table);
  std::string line;
  std::getline(in, line);  // the heading
  while (std::getline(in, line)) {
    std::istringstream f(line);
    std::string sl, l, r, st, queues, timer, retransmits;
    unsigned long owner = 0, timeout = 0, ino = 0;
    if (!(f >> sl >> l >> r >> st >> queues >> timer >> retransmits >> owner >> timeout >> ino)) continue;
    if (l != local || r != remote) continue;
    *uid = static_cast<uid_t>(owner);
    *inode = ino;
    return true;
  }
  return false;
}

bool ProcessHoldsSocket(pid_t pid, unsigned long inode) {
  if (pid <= 0) return false;
  const std::string dir = "/proc/" + std::to_string(pid) + "/fd";
  DIR* d = ::opendir(dir.c_str());
  if (!d) return false;
  const std::string want = "socket:[" + std::to_string(inode) + "]";
  bool found = false;
  char target[64];
  while (const dirent* e = ::readdir(d)) {
    const ssize_t n = ::readlink((dir + "/" + e->d_name).c_str(), target, sizeof target - 1);
    if (n > 0 && want.compare(0, std::string::npos, target, static_cast<size_t>(n)) == 0) {
      found = true;
      break;
    }
  }
  ::closedir(d);
  return found;
}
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

Result<Env::SocketPeer> Env::PeerOnHost(int fd, pid_t pid) {
  sockaddr_storage self{}, other{};
  socklen_t self_len = sizeof self, other_len = sizeof other;
  if (::getsockname(fd, reinterpret_cast<sockaddr*>(&self), &self_len) != 0 ||
      ::getpeername(fd, reinterpret_cast<sockaddr*>(&other), &other_len) != 0) {
    return Errno();
  }
  SocketPeer peer;
  if (self.ss_family == AF_UNIX) {
    ucred cred{};
    socklen_t len = sizeof cred;
    if (::getsockopt(fd, SOL_SOCKET, SO_PEERCRED, &cred, &len) != 0) return Errno();
    peer.uid = cred.uid;
    peer.held_by_pid = pid > 0 && cred.pid == pid;
    return peer;
  }
  // The other end's socket, seen from its side: local = our remote, remote = our local.
  const Spellings mine = Spell(self), theirs = Spell(other);
  unsigned long inode = 0;
  if (!FindSocket("/proc/net/tcp", theirs.v4, mine.v4, &peer.uid, &inode) &&
      !FindSocket("/proc/net/tcp6", theirs.v6, mine.v6, &peer.uid, &inode)) {
    return NotFound("the other end is not a socket of this host");
  }
  peer.held_by_pid = ProcessHoldsSocket(pid, inode);
  return peer;
}

Env* DefaultEnv() {
  static Env env;
  return &env;
}

}  // namespace shastra
