#include "tests/test_util.h"

#include <fcntl.h>
#include <poll.h>
#include <spawn.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <signal.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <stdexcept>

extern char** environ;

namespace shastra::test {

TempDir::TempDir() {
  const char* base = std::getenv("TMPDIR");
  std::string templ = std::string(base && *base ? base : "/tmp") + "/shastra-test-XXXXXX";
  std::vector<char> buf(templ.begin(), templ.end());
  buf.push_back('\0');
  if (!mkdtemp(buf.data())) throw std::runtime_error("mkdtemp failed");
  path_ = buf.data();
}

TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path_, ec);
}

std::string ShastraBinary() {
  const char* env = std::getenv("SHASTRA_BIN");
  return env && *env ? env : "./shastra";
}

namespace {

// argv for ShastraBinary() + args, under `prefix` when given; returns the program to exec.
std::string Command(const std::vector<std::string>& args, const std::vector<std::string>& prefix,
                    std::vector<std::string>* storage, std::vector<char*>* argv) {
  *storage = prefix;
  storage->push_back(ShastraBinary());
  storage->insert(storage->end(), args.begin(), args.end());
  for (auto& a : *storage) argv->push_back(a.data());
  argv->push_back(nullptr);
  return storage->front();
}

}  // namespace

RunResult RunShastra(const std::vector<std::string>& args, const std::vector<std::string>& prefix) {
  int out_pipe[2], err_pipe[2];
  if (pipe(out_pipe) != 0 || pipe(err_pipe) != 0) throw std::runtime_error("pipe failed");
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, out_pipe[1], 1);
  posix_spawn_file_actions_adddup2(&fa, err_pipe[1], 2);
  posix_spawn_file_actions_addclose(&fa, out_pipe[0]);
  posix_spawn_file_actions_addclose(&fa, err_pipe[0]);
  std::vector<std::string> storage;
  std::vector<char*> argv;
  const std::string bin = Command(args, prefix, &storage, &argv);
  pid_t pid;
  int rc = posix_spawn(&pid, bin.c_str(), &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  close(out_pipe[1]);
  close(err_pipe[1]);
  RunResult r;
  if (rc != 0) {
    close(out_pipe[0]);
    close(err_pipe[0]);
    r.err = "posix_spawn failed for " + bin;
    return r;
  }
  pollfd fds[2] = {{out_pipe[0], POLLIN, 0}, {err_pipe[0], POLLIN, 0}};
  int open_fds = 2;
  char buf[65536];
  while (open_fds > 0) {
    if (poll(fds, 2, -1) < 0) break;
    for (int i = 0; i < 2; ++i) {
      if (fds[i].fd < 0 || !(fds[i].revents & (POLLIN | POLLHUP))) continue;
      ssize_t n = read(fds[i].fd, buf, sizeof buf);
      if (n <= 0) {
        close(fds[i].fd);
        fds[i].fd = -1;
        --open_fds;
      } else {
        (i == 0 ? r.out : r.err).append(buf, static_cast<size_t>(n));
      }
    }
  }
  int status = 0;
  waitpid(pid, &status, 0);
  r.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

Process::~Process() {
  if (pid_ > 0) {
    ::kill(pid_, SIGKILL);
    int st;
    ::waitpid(pid_, &st, 0);
  }
  if (out_fd_ >= 0) ::close(out_fd_);
}

void Process::Kill(int sig) {
  if (pid_ <= 0) return;
  ::kill(pid_, sig);
  int st;
  ::waitpid(pid_, &st, 0);
  pid_ = -1;
}

std::string Process::Start(const std::vector<std::string>& args, const std::string& ready_prefix,
                           const std::string& log_path, const std::vector<std::string>& prefix) {
  int out_pipe[2];
  if (pipe(out_pipe) != 0) throw std::runtime_error("pipe failed");
  const int log_fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, out_pipe[1], 1);
  if (log_fd >= 0) posix_spawn_file_actions_adddup2(&fa, log_fd, 2);
  posix_spawn_file_actions_addclose(&fa, out_pipe[0]);
  std::vector<std::string> storage;
  std::vector<char*> argv;
  const std::string bin = Command(args, prefix, &storage, &argv);
  const int rc = posix_spawn(&pid_, bin.c_str(), &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  ::close(out_pipe[1]);
  if (log_fd >= 0) ::close(log_fd);
  if (rc != 0) {
    pid_ = -1;
    ::close(out_pipe[0]);
    return "";
  }
  out_fd_ = out_pipe[0];
  std::string line;
  char c;
  while (::read(out_fd_, &c, 1) == 1) {
    if (c == '\n') {
      if (line.rfind(ready_prefix, 0) == 0) return line;
      line.clear();
    } else {
      line += c;
    }
  }
  return "";
}

int PortOf(const std::string& line) {
  const auto colon = line.rfind(':');
  return colon == std::string::npos ? -1 : std::atoi(line.c_str() + colon + 1);
}

std::string SharedDataDir() {
  const char* env = std::getenv("SHASTRA_DATA");
  std::string dir = env && *env ? env : "../shared/data";
  struct stat st;
  if (::stat((dir + "/CThead.nhdr").c_str(), &st) == 0) return dir;
  return "";
}

void WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!out) throw std::runtime_error("cannot write " + path);
}

std::string ReadFileBytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

}  // namespace shastra::test
