#include "base/log.h"

#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <ctime>

namespace shastra {

namespace {

std::atomic<int> g_level{static_cast<int>(LogLevel::kInfo)};
std::atomic<int> g_fd{2};

void Write(const char* role, const char* fmt, va_list ap) {
  char when[32];
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm;
  gmtime_r(&t, &tm);
  std::strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
  char text[2048];
  std::vsnprintf(text, sizeof text, fmt, ap);
  char line[2200];
  const int n = std::snprintf(line, sizeof line, "%s %s: %s\n", when, role, text);
  // One write(2), so that lines of concurrent threads or processes sharing the file never interleave.
  if (n > 0 && ::write(g_fd.load(), line, static_cast<size_t>(std::min<int>(n, sizeof line - 1))) < 0) {
  }
}

}  // namespace

bool ParseLogLevel(const std::string& text, LogLevel* level) {
  if (text == "error") *level = LogLevel::kError;
  else if (text == "info") *level = LogLevel::kInfo;
  else if (text == "debug") *level = LogLevel::kDebug;
  else return false;
  return true;
}

void SetLogLevel(LogLevel level) { g_level = static_cast<int>(level); }

bool LogEnabled(LogLevel level) { return static_cast<int>(level) <= g_level.load(); }

Status SetLogFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) return IoError("--log " + path + ": cannot open it for appending: " + std::strerror(errno));
  const int old = g_fd.exchange(fd);
  if (old != 2) ::close(old);
  return Status::Ok();
}

void LogEvent(const char* role, const char* fmt, ...) {
  if (!LogEnabled(LogLevel::kInfo)) return;
  va_list ap;
  va_start(ap, fmt);
  Write(role, fmt, ap);
  va_end(ap);
}

void LogAt(LogLevel level, const char* role, const char* fmt, ...) {
  if (!LogEnabled(level)) return;
  va_list ap;
  va_start(ap, fmt);
  Write(role, fmt, ap);
  va_end(ap);
}

}  // namespace shastra
