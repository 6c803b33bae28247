// tests/fault_env.cc — FaultEnv and FakeProcesses (tests/fault_env.h).
#include "tests/fault_env.h"

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>

namespace shastra::test {

namespace {
Status Eio() { return IoError(std::strerror(EIO)); }
uint64_t SizeOf(int fd) {
  struct stat st {};
  return ::fstat(fd, &st) == 0 ? static_cast<uint64_t>(st.st_size) : 0;
}
}  // namespace

int FaultEnv::ops() const {
  std::lock_guard<std::mutex> lock(mu_);
  return ops_;
}

bool FaultEnv::faulted() const {
  std::lock_guard<std::mutex> lock(mu_);
  return faulted_;
}

std::vector<std::string> FaultEnv::log() const {
  std::lock_guard<std::mutex> lock(mu_);
  return log_;
}

void FaultEnv::Log(const char* role, const std::string& text) {
  std::lock_guard<std::mutex> lock(mu_);
  log_.push_back(std::string(role) + ": " + text);
  logged_.notify_all();
}

bool FaultEnv::WaitForLog(const std::string& needle, std::chrono::milliseconds wait) {
  std::unique_lock<std::mutex> lock(mu_);
  return logged_.wait_for(lock, wait, [&] {
    for (const auto& line : log_) {
      if (line.find(needle) != std::string::npos) return true;
    }
    return false;
  });
}

FaultEnv::Hit FaultEnv::Next() {
  std::lock_guard<std::mutex> lock(mu_);
  if (dead_) return Hit::kDead;
  if (++ops_ != fault_at_ || mode_ == Mode::kNone) return Hit::kGo;
  faulted_ = true;
  if (mode_ == Mode::kFail) return Hit::kFail;
  dead_ = true;
  return Hit::kCut;
}

void FaultEnv::PowerLoss() {
  std::lock_guard<std::mutex> lock(mu_);
  for (const auto& [fd, size] : synced_) (void)::ftruncate(fd, static_cast<off_t>(size));
}

Result<int> FaultEnv::Open(const std::string& path, int flags, int mode) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (dead_) return Eio();
  }
  auto fd = Env::Open(path, flags, mode);
  if (fd.ok()) {
    std::lock_guard<std::mutex> lock(mu_);
    synced_[fd.value()] = SizeOf(fd.value());
  }
  return fd;
}

Status FaultEnv::Write(int fd, const void* data, size_t size) {
  switch (Next()) {
    case Hit::kGo: return Env::Write(fd, data, size);
    case Hit::kFail: return Eio();
    case Hit::kCut:
      (void)Env::Write(fd, data, size / 2);
      PowerLoss();
      return Eio();
    case Hit::kDead: return Eio();
  }
  return Eio();
}

Status FaultEnv::Synced(int fd, Status st) {
  if (st.ok()) {
    std::lock_guard<std::mutex> lock(mu_);
    synced_[fd] = SizeOf(fd);
  }
  return st;
}

Status FaultEnv::Sync(int fd) { return SyncBy(fd, false); }

Status FaultEnv::SyncData(int fd) { return SyncBy(fd, true); }

Status FaultEnv::SyncBy(int fd, bool data_only) {
  switch (Next()) {
    case Hit::kGo: return Synced(fd, data_only ? Env::SyncData(fd) : Env::Sync(fd));
    case Hit::kFail: {
      std::lock_guard<std::mutex> lock(mu_);
      (void)::ftruncate(fd, static_cast<off_t>(synced_[fd]));
      return Eio();
    }
    case Hit::kCut: PowerLoss(); return Eio();
    case Hit::kDead: return Eio();
  }
  return Eio();
}

Status FaultEnv::Truncate(int fd, uint64_t size) {
  switch (Next()) {
    case Hit::kGo: {
      Status st = Env::Truncate(fd, size);
      std::lock_guard<std::mutex> lock(mu_);
      if (st.ok() && synced_[fd] > size) synced_[fd] = size;
      return st;
    }
    case Hit::kFail: return Eio();
    case Hit::kCut: {
      (void)Env::Truncate(fd, size);
      {
        std::lock_guard<std::mutex> lock(mu_);
        if (synced_[fd] > size) synced_[fd] = size;
      }
      PowerLoss();
      return Eio();
    }
    case Hit::kDead: return Eio();
  }
  return Eio();
}

Status FaultEnv::Rename(const std::string& from, const std::string& to) {
  switch (Next()) {
    case Hit::kGo: return Env::Rename(from, to);
    case Hit::kFail: return Eio();
    case Hit::kCut:
      (void)Env::Rename(from, to);
      PowerLoss();
      return Eio();
    case Hit::kDead: return Eio();
  }
  return Eio();
}

void FaultEnv::Close(int fd) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    synced_.erase(fd);
  }
  Env::Close(fd);
}

Result<pid_t> FakeProcesses::Spawn(const std::vector<std::string>& argv, const SpawnOptions&) {
  std::lock_guard<std::mutex> lock(mu_);
  const pid_t pid = next_pid_++;
  spawned_.emplace_back(pid, argv);
  changed_.notify_all();
  return pid;
}

void FakeProcesses::Kill(pid_t pid, int sig) {
  std::lock_guard<std::mutex> lock(mu_);
  signals_.emplace_back(pid, sig);
  exited_.emplace_back(pid, sig);  // a wait status "killed by sig" (WIFSIGNALED, WTERMSIG == sig)
  changed_.notify_all();
}

std::vector<std::pair<pid_t, int>> FakeProcesses::Reap() {
  std::lock_guard<std::mutex> lock(mu_);
  return std::exchange(exited_, {});
}

Result<Env::SocketPeer> FakeProcesses::PeerOnHost(int fd, pid_t pid) {
  bool remote, impostor, ours;
  {
    std::lock_guard<std::mutex> lock(mu_);
    remote = remote_, impostor = impostor_;
    ours = std::any_of(spawned_.begin(), spawned_.end(), [&](const auto& s) { return s.first == pid; });
  }
  if (remote) return NotFound("the other end is not a socket of this host");
  auto peer = Env::PeerOnHost(fd, pid);
  if (peer.ok() && ours) peer.value().held_by_pid = !impostor;
  return peer;
}

void FakeProcesses::SetRemote(bool remote) {
  std::lock_guard<std::mutex> lock(mu_);
  remote_ = remote;
}

void FakeProcesses::SetImpostor(bool impostor) {
  std::lock_guard<std::mutex> lock(mu_);
  impostor_ = impostor;
}

void FakeProcesses::Exit(pid_t pid, int status) {
  std::lock_guard<std::mutex> lock(mu_);
  exited_.emplace_back(pid, status);
}

std::vector<std::string> FakeProcesses::Spawned(size_t i, std::chrono::milliseconds wait) {
  std::unique_lock<std::mutex> lock(mu_);
  changed_.wait_for(lock, wait, [&] { return spawned_.size() > i; });
  return spawned_.size() > i ? spawned_[i].second : std::vector<std::string>{};
}

pid_t FakeProcesses::PidOf(size_t i) {
  std::lock_guard<std::mutex> lock(mu_);
  return i < spawned_.size() ? spawned_[i].first : -1;
}

std::vector<std::pair<pid_t, int>> FakeProcesses::Signals() {
  std::lock_guard<std::mutex> lock(mu_);
  return signals_;
}

size_t FakeProcesses::SpawnCount() {
  std::lock_guard<std::mutex> lock(mu_);
  return spawned_.size();
}

}  // namespace shastra::test
