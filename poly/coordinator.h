// poly/coordinator.h — the client side of the distributed algorithm (paper §2.2-2.6).
//
// Cells go to whichever render server is free: a shared work queue, each server keeping up to
// `in_flight` cells outstanding so that transfer and rendering overlap. A server that fails (the
// connection drops, it stops answering for `timeout_ms`, or it answers ERROR) has its cells put
// back in the queue for the others; when no server is left the render fails naming every server
// and why. The image is byte-identical to the local render of the same view.
//
// Threads: one per server, each owning its socket; the queue and the results are shared under one
// mutex (annotated below). RenderDistributed returns when every cell is in or all servers failed.
#ifndef SHASTRA_POLY_COORDINATOR_H_
#define SHASTRA_POLY_COORDINATOR_H_

#include <functional>
#include <string>
#include <vector>

#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"

namespace shastra {

struct DistributedOptions {
  std::vector<std::string> servers;  // "host:port"
  enum class Partition { kEqual, kAdaptive } partition = Partition::kEqual;
  int cell_size = 64;                // kEqual
  AdaptiveBounds bounds;             // kAdaptive
  xdr::Codec codec = xdr::Codec::kRle0;
  int in_flight = 2;
  int timeout_ms = 30000;
  // Called (from server threads, serialized) as cells arrive: done, total, bytes sent so far.
  std::function<void(size_t, size_t, uint64_t)> progress;
};

struct DistributedStats {
  size_t cells = 0;
  uint64_t bytes_sent = 0, raw_bytes = 0, bytes_received = 0;
  size_t requeued = 0;
  std::vector<Rect> cell_rects;
  std::vector<int> cell_server;                // index into servers, per cell
  std::vector<std::string> server_failures;    // "host:port: why", for servers that dropped out
};

// Parses "h:p,h:p".
Result<std::vector<std::string>> ParseServerList(const std::string& text);

Result<RenderedImage> RenderDistributed(const Volume& volume, const RenderSettings& settings,
                                        const DistributedOptions& options, DistributedStats* stats);

}  // namespace shastra

#endif  // SHASTRA_POLY_COORDINATOR_H_
