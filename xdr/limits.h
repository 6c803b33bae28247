// xdr/limits.h — the limits every daemon applies to the connections it accepts. The defaults come
// from the environment (read once; a value that does not parse is ignored with a warning on
// stderr); each daemon's --max-connections, --max-connections-per-peer and --message-deadline-ms
// override them (tools/common.cc). Documented in shastra-protocol(5). No Asio here: daemon configs
// include it.
#ifndef SHASTRA_XDR_LIMITS_H_
#define SHASTRA_XDR_LIMITS_H_

#include <cstdint>

namespace shastra::xdr {

struct NetLimits {
  uint32_t max_connections = 512;    // --max-connections, SHASTRA_MAX_CONNECTIONS: open per daemon
  uint32_t max_per_peer = 128;       // --max-connections-per-peer, SHASTRA_MAX_CONNECTIONS_PER_PEER: from one IP
  int message_deadline_ms = 60000;   // --message-deadline-ms, SHASTRA_MESSAGE_DEADLINE_MS: a begun message must complete
  int accept_backoff_ms = 100;       // after a failed accept (no file descriptors)
};

// The defaults above as the environment changes them.
const NetLimits& Limits();

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_LIMITS_H_
