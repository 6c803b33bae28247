#include "tests/test_util.h"

#include <catch2/catch.hpp>

#include <fcntl.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <thread>

#include "base/subprocess.h"
#include "volume/volume.h"
#include "xs/xs.h"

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

// ShastraBinary() + args, under `prefix` when given, started with `fds` (base/subprocess.h);
// -1 when it could not be started.
pid_t SpawnShastra(const std::vector<std::string>& args, const std::vector<std::string>& prefix,
                   std::vector<std::pair<int, int>> fds) {
  std::vector<std::string> argv = prefix;
  argv.push_back(ShastraBinary());
  argv.insert(argv.end(), args.begin(), args.end());
  SpawnOptions options;
  options.fds = std::move(fds);
  auto pid = Spawn(argv, options);
  return pid.ok() ? pid.value() : -1;
}

}  // namespace

RunResult RunShastra(const std::vector<std::string>& args, const std::vector<std::string>& prefix) {
  int out_pipe[2], err_pipe[2];
  if (pipe(out_pipe) != 0 || pipe(err_pipe) != 0) throw std::runtime_error("pipe failed");
  const pid_t pid = SpawnShastra(args, prefix, {{1, out_pipe[1]}, {2, err_pipe[1]}});
  close(out_pipe[1]);
  close(err_pipe[1]);
  RunResult r;
  if (pid < 0) {
    close(out_pipe[0]);
    close(err_pipe[0]);
    r.err = "posix_spawn failed for " + (prefix.empty() ? ShastraBinary() : prefix.front());
    return r;
  }
  pollfd fds[2] = {{out_pipe[0], POLLIN, 0}, {err_pipe[0], POLLIN, 0}};
  int open_fds = 2;
  char buf[65536];
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(kRunLimitSeconds);
  while (open_fds > 0) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    const int ready = poll(fds, 2, static_cast<int>(std::max<long long>(0, left.count())));
    if (ready == 0) {
      ::kill(pid, SIGKILL);
      r.err += "\ntest_util: killed shastra after " + std::to_string(kRunLimitSeconds) + " s without finishing\n";
      for (auto& f : fds) {
        if (f.fd >= 0) close(f.fd);
      }
      break;
    }
    if (ready < 0) break;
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
  return Launch(args, log_path, prefix) ? WaitLine(ready_prefix, 60000) : "";
}

bool Process::Launch(const std::vector<std::string>& args, const std::string& log_path,
                     const std::vector<std::string>& prefix) {
  std::vector<std::string> argv = prefix;
  argv.push_back(ShastraBinary());
  argv.insert(argv.end(), args.begin(), args.end());
  return LaunchProgram(argv, log_path);
}

bool Process::LaunchProgram(const std::vector<std::string>& argv, const std::string& log_path) {
  int out_pipe[2];
  if (pipe(out_pipe) != 0) throw std::runtime_error("pipe failed");
  const int log_fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  std::vector<std::pair<int, int>> fds = {{1, out_pipe[1]}};
  if (log_fd >= 0) fds.emplace_back(2, log_fd);
  SpawnOptions options;
  options.fds = std::move(fds);
  auto spawned = Spawn(argv, options);
  pid_ = spawned.ok() ? spawned.value() : -1;
  ::close(out_pipe[1]);
  if (log_fd >= 0) ::close(log_fd);
  if (pid_ < 0) {
    ::close(out_pipe[0]);
    return false;
  }
  out_fd_ = out_pipe[0];
  return true;
}

std::string Process::WaitLine(const std::string& ready_prefix, int timeout_ms) {
  if (out_fd_ < 0) return "";
  std::string line;
  char c;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    pollfd p{out_fd_, POLLIN, 0};
    if (left.count() <= 0 || ::poll(&p, 1, static_cast<int>(left.count())) <= 0) return "";  // no ready line
    if (::read(out_fd_, &c, 1) != 1) break;
    if (c == '\n') {
      if (line.rfind(ready_prefix, 0) == 0) return line;
      line.clear();
    } else {
      line += c;
    }
  }
  return "";
}

AddressSpaceLimit::AddressSpaceLimit(size_t headroom_mb) {
  // VmSize (pages) from /proc/self/statm: what the process maps now.
  std::ifstream statm("/proc/self/statm");
  unsigned long long pages = 0;
  rlimit lim{};
  if (!(statm >> pages) || ::getrlimit(RLIMIT_AS, &lim) != 0) throw std::runtime_error("cannot read the address space");
  old_soft_ = lim.rlim_cur;
  lim.rlim_cur = pages * static_cast<unsigned long long>(::sysconf(_SC_PAGESIZE)) + (headroom_mb << 20);
  if (lim.rlim_max != RLIM_INFINITY && lim.rlim_cur > lim.rlim_max) lim.rlim_cur = lim.rlim_max;
  if (::setrlimit(RLIMIT_AS, &lim) != 0) throw std::runtime_error("setrlimit(RLIMIT_AS) failed");
  set_ = true;
}

AddressSpaceLimit::~AddressSpaceLimit() {
  if (!set_) return;
  rlimit lim{};
  ::getrlimit(RLIMIT_AS, &lim);
  lim.rlim_cur = old_soft_;
  ::setrlimit(RLIMIT_AS, &lim);
}

long ProcStatusKb(int pid, const std::string& field) {
  const std::string status = ReadFileBytes("/proc/" + std::to_string(pid) + "/status");
  const std::string key = "\n" + field + ":";
  const auto at = status.find(key);
  return at == std::string::npos ? -1 : std::atol(status.c_str() + at + key.size());
}

int PortOf(const std::string& line) {
  const auto colon = line.rfind(':');
  return colon == std::string::npos ? -1 : std::atoi(line.c_str() + colon + 1);
}

std::string StartDaemon(Process* p, const std::string& role, const std::vector<std::string>& args,
                        const std::string& log_path, const std::string& listen, const std::vector<std::string>& prefix) {
  std::vector<std::string> all = {role, "--listen", listen};
  all.insert(all.end(), args.begin(), args.end());
  const std::string line = p->Start(all, role + " listening on ", log_path, prefix);
  if (line.empty()) return "";
  return listen.substr(0, listen.rfind(':')) + ":" + std::to_string(PortOf(line));
}

bool HaveIpv6Loopback() {
  const int fd = ::socket(AF_INET6, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return false;
  sockaddr_in6 a{};
  a.sin6_family = AF_INET6;
  a.sin6_addr = in6addr_loopback;
  const bool ok = ::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0;
  ::close(fd);
  return ok;
}

bool Eventually(const std::function<bool()>& done, double seconds) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(seconds);
  while (std::chrono::steady_clock::now() < deadline) {
    if (done()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // between polls
  }
  return done();
}

std::string SharedDataDir() {
  const char* env = std::getenv("SHASTRA_DATA");
  std::string dir = env && *env ? env : "../shared/data";
  struct stat st;
  if (::stat((dir + "/CThead.nhdr").c_str(), &st) == 0) return dir;
  return "";
}

RenderSettings SkinOverBoneScene(int size, double azimuth) {
  auto tf = ParseTransferFunction(
      "opacity 0 0\nopacity 900 0\nopacity 1040 0.008\nopacity 1300 0.008\nopacity 1500 0.15\n"
      "opacity 2500 0.9\nopacity 4095 0.9\ncolor 0 0 0 0\ncolor 900 0.55 0.25 0.15\ncolor 1300 0.88 0.6 0.29\n"
      "color 2000 0.95 0.9 0.8\ncolor 3000 1 1 1\n",
      "issue 11", TfContext{});
  REQUIRE(tf.ok());
  RenderSettings s;
  s.width = s.height = size;
  s.camera.elevation = -15, s.camera.roll = 180, s.camera.azimuth = azimuth;
  s.light = {0.2f, 0.7f, 0.2f, 10.0f};
  s.tf = tf.value();
  return s;
}

bool DrawnOver(const std::string& overlay_png, const std::string& base_png) {
  auto over = xs::ReadPng(overlay_png);
  auto base = xs::ReadPng(base_png);
  return over.ok() && base.ok() && over->width == base->width && over->height == base->height &&
         over->rgba != base->rgba;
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

Interactive::~Interactive() {
  if (in_fd_ >= 0) ::close(in_fd_);
  if (out_fd_ >= 0) ::close(out_fd_);
  if (pid_ > 0) {
    ::kill(pid_, SIGKILL);
    ::waitpid(pid_, nullptr, 0);
  }
}

bool Interactive::Start(const std::vector<std::string>& args, const std::string& log_path) {
  int in_pipe[2], out_pipe[2];
  if (pipe(in_pipe) != 0 || pipe(out_pipe) != 0) return false;
  const int log_fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  std::vector<std::pair<int, int>> fds = {{0, in_pipe[0]}, {1, out_pipe[1]}};
  if (log_fd >= 0) fds.emplace_back(2, log_fd);
  pid_ = SpawnShastra(args, {}, fds);
  ::close(in_pipe[0]);
  ::close(out_pipe[1]);
  if (log_fd >= 0) ::close(log_fd);
  in_fd_ = in_pipe[1];
  out_fd_ = out_pipe[0];
  return pid_ >= 0;
}

void Interactive::Send(const std::string& line) {
  const std::string l = line + "\n";
  // A process that has gone cannot take it: say so here, not as a puzzling missing answer later.
  CHECK(::write(in_fd_, l.data(), l.size()) == static_cast<ssize_t>(l.size()));
}

std::string Interactive::ReadLine(int timeout_ms) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (true) {
    const auto nl = buffer_.find('\n');
    if (nl != std::string::npos) {
      std::string line = buffer_.substr(0, nl);
      buffer_.erase(0, nl + 1);
      return line;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return "";
    pollfd p{out_fd_, POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left.count())) <= 0) return "";
    char chunk[4096];
    const ssize_t n = ::read(out_fd_, chunk, sizeof chunk);
    if (n <= 0) return "";
    buffer_.append(chunk, static_cast<size_t>(n));
  }
}

std::string Interactive::Command(const std::string& line, int timeout_ms) {
  Send(line);
  while (true) {
    std::string l = ReadLine(timeout_ms);
    if (l.empty()) return "(no answer)";
    if (l.rfind("event ", 0) == 0) {
      events.push_back(l);
      continue;
    }
    // `who` continues on a line per member ("ok MODE, N members", then N lines indented).
    static const std::regex kCounted("^ok (UN)?REGULATED, ([0-9]+) members?$");
    std::smatch m;
    if (std::regex_match(l, m, kCounted)) {
      for (int n = std::stoi(m[2].str()); n > 0; --n) {
        const std::string more = ReadLine(timeout_ms);
        if (more.empty()) break;
        l += "\n" + more;
      }
    }
    return l;
  }
}

bool Interactive::WaitEvent(const std::string& text, int timeout_ms) {
  for (auto it = events.begin(); it != events.end(); ++it) {
    if (it->find(text) != std::string::npos) {
      events.erase(it);
      return true;
    }
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(timeout_ms);
  while (std::chrono::steady_clock::now() < deadline) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    std::string l = ReadLine(static_cast<int>(std::max<long long>(1, left.count())));
    if (l.empty()) return false;
    if (l.find(text) != std::string::npos) return true;
    events.push_back(l);
  }
  return false;
}

void Interactive::Kill(int sig) {
  if (pid_ > 0) ::kill(pid_, sig);
}

std::string WritePhantom(const std::string& path, int x, int y, int z) {
  auto v = MakePhantom(PhantomKind::kSheppLogan, {x, y, z}, ScalarType::kU16);
  REQUIRE(v.ok());
  REQUIRE(WriteNrrd(v.value(), path).ok());
  return path;
}

std::string WriteMovingCube(const std::string& path, int steps) {
  Volume v = MakePhantom(PhantomKind::kSheppLogan, {48, 48, 48}, ScalarType::kU16).value();
  std::string data;
  for (int t = 0; t < steps; ++t) {
    Volume step = v;
    for (int z = 20; z < 28; ++z)
      for (int y = 20; y < 28; ++y)
        for (int x = 8 * t; x < 8 * t + 8; ++x) step.as<uint16_t>()[(z * 48 + y) * 48 + x] = 60000;
    data.append(reinterpret_cast<const char*>(step.data.data()), step.data.size());
  }
  std::ofstream out(path, std::ios::binary);
  out << "NRRD0004\ntype: uint16\ndimension: 4\nsizes: 48 48 48 " << steps
      << "\nkinds: domain domain domain time\nendian: little\nencoding: raw\n\n" << data;
  out.close();
  REQUIRE(out.good());
  return path;
}

const std::vector<std::string> kXvfb = {"/usr/bin/xvfb-run", "-a", "-s", "-screen 0 1280x1024x24"};

void Skip(const std::string& why) { WARN("SKIPPED: " << why); }

bool HaveXvfb(const std::string& what) {
  if (::access(kXvfb[0].c_str(), X_OK) == 0) return true;
  Skip("xvfb-run is not installed (scripts/deps.sh installs xvfb); " + what + " is not tested here");
  return false;
}

}  // namespace shastra::test
