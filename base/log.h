// base/log.h — daemons log one line per event on stderr: "2026-12-12T08:16:09Z ROLE: text".
// Thread-safe (one write per line); lines longer than 2 KiB are cut.
#ifndef SHASTRA_BASE_LOG_H_
#define SHASTRA_BASE_LOG_H_

namespace shastra {

void LogEvent(const char* role, const char* fmt, ...) __attribute__((format(printf, 2, 3)));

}  // namespace shastra

#endif  // SHASTRA_BASE_LOG_H_
