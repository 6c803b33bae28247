#include "base/log.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdarg>
#include <cstdio>
#include <ctime>

namespace shastra {

void LogEvent(const char* role, const char* fmt, ...) {
  char when[32];
  const std::time_t t = std::chrono::system_clock::to_time_t(std::chrono::system_clock::now());
  std::tm tm;
  gmtime_r(&t, &tm);
  std::strftime(when, sizeof when, "%Y-%m-%dT%H:%M:%SZ", &tm);
  char text[2048];
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(text, sizeof text, fmt, ap);
  va_end(ap);
  char line[2200];
  const int n = std::snprintf(line, sizeof line, "%s %s: %s\n", when, role, text);
  // One write(2), so that lines of concurrent threads or processes sharing the file never interleave.
  if (n > 0 && ::write(2, line, static_cast<size_t>(std::min<int>(n, sizeof line - 1))) < 0) {
  }
}

}  // namespace shastra
