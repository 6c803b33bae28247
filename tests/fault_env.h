// tests/fault_env.h — Envs (base/env.h) for testing daemons in process.
//
// FaultEnv counts the operations that change files (Write, Sync, SyncData, Rename, Truncate) and
// makes the Nth one fail (it does not happen; a sync that fails also loses what was not yet
// synced, as Linux drops dirty pages on an fsync error) or cut it (a crash there: half of the
// write, or the rename, is done, then the machine loses power: every open file falls back to what
// was last synced, and every later operation fails). Its log is kept, not printed.
//
// FakeProcesses replaces child processes: Spawn records the argv and hands out pids that are not
// real processes; Exit(pid) queues an exit for Reap, Kill queues one for the signal. Its
// PeerOnHost asks the real one (the uid is real: the test's), and says that a pid it handed out
// holds the socket unless the test made it an impostor; SetRemote makes every peer a remote one.
// All are thread-safe: a daemon's thread calls them while the test's thread reads them.
//
// Running<D> runs a daemon D (kernel::Daemon, session::Daemon: built from a config and an Env) on
// a thread of its own for the length of a scope.
#ifndef SHASTRA_TESTS_FAULT_ENV_H_
#define SHASTRA_TESTS_FAULT_ENV_H_

#include <chrono>
#include <condition_variable>
#include <map>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "base/env.h"

namespace shastra::test {

class FaultEnv : public Env {
 public:
  enum class Mode { kNone, kFail, kCut };
  explicit FaultEnv(int fault_at = 0, Mode mode = Mode::kNone) : fault_at_(fault_at), mode_(mode) {}

  int ops() const;         // file-changing operations so far
  bool faulted() const;    // the fault happened
  std::vector<std::string> log() const;
  // Waits up to `wait` for a logged line containing `needle`; whether one came.
  bool WaitForLog(const std::string& needle, std::chrono::milliseconds wait = std::chrono::seconds(20));

  void Log(const char* role, const std::string& text) override;
  Result<int> Open(const std::string& path, int flags, int mode) override;
  Status Write(int fd, const void* data, size_t size) override;
  Status Sync(int fd) override;
  Status SyncData(int fd) override;
  Status Truncate(int fd, uint64_t size) override;
  Status Rename(const std::string& from, const std::string& to) override;
  void Close(int fd) override;

 private:
  enum class Hit { kGo, kFail, kCut, kDead };
  Hit Next();              // counts one operation
  void PowerLoss();        // every open file back to its synced size
  Status Synced(int fd, Status st);
  Status SyncBy(int fd, bool data_only);  // Sync or SyncData, faulted

  mutable std::mutex mu_;
  std::condition_variable logged_;
  const int fault_at_;
  const Mode mode_;
  int ops_ = 0;
  bool faulted_ = false, dead_ = false;
  std::map<int, uint64_t> synced_;  // open descriptor -> bytes known to be on disk
  std::vector<std::string> log_;
};

class FakeProcesses : public FaultEnv {
 public:
  explicit FakeProcesses(int cpus = 1) : cpus_(cpus) {}
  int Cpus() override { return cpus_; }
  Result<pid_t> Spawn(const std::vector<std::string>& argv, const SpawnOptions& options) override;
  void Kill(pid_t pid, int sig) override;
  std::vector<std::pair<pid_t, int>> Reap() override;
  Result<SocketPeer> PeerOnHost(int fd, pid_t pid) override;

  // The test's side.
  void Exit(pid_t pid, int status);  // the child exits (status as waitpid gives it)
  // The argv of spawn number i (0, 1, ...), waiting up to `wait` for it; empty when none came.
  std::vector<std::string> Spawned(size_t i, std::chrono::milliseconds wait = std::chrono::seconds(20));
  pid_t PidOf(size_t i);             // the pid spawn number i was given
  std::vector<std::pair<pid_t, int>> Signals();  // every Kill so far
  size_t SpawnCount();
  void SetRemote(bool remote);       // every peer is on another host (PeerOnHost: kNotFound)
  void SetImpostor(bool impostor);   // a pid handed out does not hold the registering socket

 private:
  const int cpus_;
  std::mutex mu_;
  std::condition_variable changed_;
  bool remote_ = false, impostor_ = false;
  pid_t next_pid_ = 4000000;  // above any real pid_max, so never a real process
  std::vector<std::pair<pid_t, std::vector<std::string>>> spawned_;
  std::vector<std::pair<pid_t, int>> exited_, signals_;
};

template <class D>
class Running {
 public:
  template <class Config>
  Running(Config cfg, Env* env) : daemon_(std::move(cfg), env) {
    started_ = daemon_.Start();
    if (started_.ok()) thread_ = std::thread([this] { rc_ = daemon_.Run(); });
  }
  ~Running() { Stop(); }
  Running(const Running&) = delete;
  Running& operator=(const Running&) = delete;
  // Stops the daemon and waits for it; its Run's exit code (-1 when it never ran).
  int Stop() {
    if (thread_.joinable()) {
      daemon_.Stop();
      thread_.join();
    }
    return rc_;
  }
  const Status& started() const { return started_; }
  const std::string& address() const { return daemon_.listening(); }
  D& daemon() { return daemon_; }

 private:
  D daemon_;
  Status started_;
  std::thread thread_;
  int rc_ = -1;
};

}  // namespace shastra::test

#endif  // SHASTRA_TESTS_FAULT_ENV_H_
