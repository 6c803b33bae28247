// base/log.h — daemons log one line per event: "2026-12-12T08:16:09Z ROLE: text", on stderr or
// the file SetLogFile names. Lines have a level: errors, events (starts, connections, stops: the
// default) and debug detail (a line per rendered cell, per cache query); SetLogLevel chooses
// how much is written (`--log-level error|info|debug` of every daemon).
// Thread-safe (one write per line); lines longer than 2 KiB are cut.
#ifndef SHASTRA_BASE_LOG_H_
#define SHASTRA_BASE_LOG_H_

#include <string>

#include "base/status.h"

namespace shastra {

enum class LogLevel : int { kError = 0, kInfo = 1, kDebug = 2 };
// "error", "info" or "debug"; false for anything else.
bool ParseLogLevel(const std::string& text, LogLevel* level);
void SetLogLevel(LogLevel level);
bool LogEnabled(LogLevel level);
// From now on lines go to `path` (created, or appended to; 0644), not stderr. Errors name it.
Status SetLogFile(const std::string& path);

// An event (kInfo).
void LogEvent(const char* role, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
// A line of `level`, written only when SetLogLevel allows it.
void LogAt(LogLevel level, const char* role, const char* fmt, ...) __attribute__((format(printf, 3, 4)));

}  // namespace shastra

#endif  // SHASTRA_BASE_LOG_H_
