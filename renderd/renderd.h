// renderd/renderd.h — the headless render server (`shastra renderd`, paper §2.5): casts the image
// cells that clients send it over TCP.
//
// Serve runs the server until SIGTERM or SIGINT: one Boost.Asio event-loop thread owns every
// connection (xdr::Connection: handshake, framing, ERROR-and-close), the block cache and the
// assembled volumes; cells render on a pool of `threads` workers and their results are posted
// back to the loop. It prints "renderd listening on HOST:PORT" to stdout when ready and logs one
// line per event to stderr. With a kernel address it registers there and reports how many cells
// it is rendering.
#ifndef SHASTRA_RENDERD_RENDERD_H_
#define SHASTRA_RENDERD_RENDERD_H_

#include <cstdint>
#include <string>
#include <vector>

#include "xdr/limits.h"

namespace shastra::renderd {

struct Config {
  std::string listen = "127.0.0.1:0";  // HOST:PORT; port 0 picks one
  int threads = 1;                     // cells rendered at once
  uint32_t max_record = 0;             // largest message accepted (bytes)
  uint64_t cache_bytes = 0;            // assembled volumes and the block cache, together
  uint64_t max_brick_bytes = uint64_t{1} << 30;  // refuse cells whose brick needs more; 0: no limit
  // Cells queued or rendering, refused beyond these (ERROR 12 naming the limit): per connection,
  // from all connections, and the bytes they hold (request, decoded blocks, brick).
  uint32_t max_queued = 16;
  uint32_t max_queued_total = 64;
  uint64_t max_queued_bytes = uint64_t{4} << 30;
  std::string secret;                  // empty: no challenge-response
  bool insecure = false;               // allow a non-loopback listen without a secret
  std::string kernel;                  // HOST:PORT to register with; empty: none
  // Real paths of the directories whose files clients may name for this server to read volume
  // blocks from (renderd/source.h); empty: none.
  std::vector<std::string> data_roots;
  xdr::NetLimits limits = xdr::Limits();  // on the connections it accepts, and its message deadline
};

// Runs the server; returns the process exit code (2 for a listen address it cannot use).
int Serve(const Config& config);

}  // namespace shastra::renderd

#endif  // SHASTRA_RENDERD_RENDERD_H_
