// base/env.h — what a daemon asks of the operating system, behind one interface so that tests can
// put faults and fakes in its place: the wall clock, the CPU count, the log, the file operations a
// journal and an atomic replacement are made of (open, write, sync, truncate, rename), and child
// processes (spawn, signal, reap), and who is at the other end of a socket.
//
// Env's own methods are the POSIX ones; DefaultEnv() is that, shared by the whole process. Tests
// derive from Env and override what they fault or fake (tests/fault_env.h). An Env is used from
// the thread that owns the daemon using it; DefaultEnv() is thread-safe. File errors are kIoError
// whose message is the system's text for errno alone ("No space left on device"): callers name the
// file and say what to do, as they did before there was an Env.
#ifndef SHASTRA_BASE_ENV_H_
#define SHASTRA_BASE_ENV_H_

#include <sys/types.h>

#include <cstddef>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "base/status.h"
#include "base/subprocess.h"

namespace shastra {

class Env {
 public:
  virtual ~Env() = default;

  virtual uint64_t UnixNow();  // seconds since the epoch
  virtual int Cpus();          // hardware threads, at least 1
  // One line for the event log (base/log.h: "TIME ROLE: text" on stderr).
  virtual void Log(const char* role, const std::string& text);

  virtual Result<int> Open(const std::string& path, int flags, int mode);
  virtual Status Write(int fd, const void* data, size_t size);  // all of it, or an error
  virtual Status Sync(int fd);                                  // fsync
  virtual Status SyncData(int fd);                              // fdatasync
  virtual Status Truncate(int fd, uint64_t size);               // ftruncate, then seek to the end
  virtual Status Rename(const std::string& from, const std::string& to);
  virtual void Close(int fd);
  virtual void Unlink(const std::string& path);
  // The whole file; kNotFound when there is none.
  virtual Result<std::string> ReadFile(const std::string& path);

  virtual Result<pid_t> Spawn(const std::vector<std::string>& argv, const SpawnOptions& options);
  virtual void Kill(pid_t pid, int sig);
  // The children that have exited since the last call, with their wait status; never blocks.
  virtual std::vector<std::pair<pid_t, int>> Reap();

  // The process at the other end of the connected socket `fd`, when it is on this host: the uid
  // that owns its socket, and whether process `pid` holds that socket. A Unix socket answers by
  // SO_PEERCRED; a TCP one (where SO_PEERCRED says nothing) by the kernel's own table of this
  // network namespace's sockets (/proc/net/tcp, tcp6) and /proc/PID/fd. kNotFound when the other
  // end is not a socket of this host (a remote peer).
  struct SocketPeer {
    uid_t uid = 0;
    bool held_by_pid = false;
  };
  virtual Result<SocketPeer> PeerOnHost(int fd, pid_t pid);
};

Env* DefaultEnv();

}  // namespace shastra

#endif  // SHASTRA_BASE_ENV_H_
