// renderd/client.h — the client side of the distributed algorithm (paper §2.2-2.6): what POLY's
// engine and `shastra render --servers` call to render a frame on a set of render servers.
//
// Cells go to whichever render server is free: a shared work queue, each server keeping up to
// `in_flight` cells outstanding so that transfer and rendering overlap. Each server takes first
// the cells whose volume blocks it holds (the one that rendered the cell last frame, or by the
// client's picture of its cache, or by image band at the start), and steals others' when it has
// none left: a turning view sends each server only the blocks at the edges of its part. A server that fails (the
// connection drops, it stops answering for `timeout_ms`, or it answers ERROR) has its cells put
// back in the queue for the others; a server that answers ERROR for one cell keeps its other cells
// and that cell goes to another server; when no server is left (or every server refused a cell)
// the render fails naming every server and why. Cells are shaded as they arrive (ImageAssembler, renderd/assemble.h).
// The image is byte-identical to the local render of the same view.
//
// Threads: one per server, each owning its socket; the queue is a CellScheduler
// (renderd/cell_scheduler.h), the results and byte counts are shared under one mutex. Render
// returns when every cell is in or all servers failed.
#ifndef SHASTRA_RENDERD_CLIENT_H_
#define SHASTRA_RENDERD_CLIENT_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "volume/mapped.h"
#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xs/xs.h"

namespace shastra {

// Where a distributed frame stands, as its cells come back.
struct FrameProgress {
  size_t cells_done = 0, cells = 0;  // of the frame's cells that need a server
  uint64_t bytes_sent = 0;           // so far this frame
  size_t blocks_sent = 0;            // volume blocks whose data went out so far this frame
  size_t blocks_in_view = 0;         // distinct blocks the frame's cells need (cache mode; 0 without)
  size_t blocks_by_file = 0;         // data by reference: blocks named for the servers to read
};

struct DistributedOptions {
  std::vector<std::string> servers;  // "host:port"
  enum class Partition { kEqual, kAdaptive } partition = Partition::kEqual;
  int cell_size = 64;                // kEqual
  AdaptiveBounds bounds;             // kAdaptive
  xdr::Codec codec = xdr::Codec::kRle0;
  int in_flight = 3;
  int timeout_ms = 30000;
  // Send the volume as content-hashed blocks that servers cache (protocol version 2); false sends
  // each cell's exact footprint every time (the paper's scheme, version 1).
  bool cache = true;
  std::string secret;                // shared secret the servers require (empty: none)
  // Called on the thread that called Render, as cells arrive.
  std::function<void(const FrameProgress&)> progress;
};

// Per frame.
struct DistributedStats {
  size_t cells = 0;
  uint64_t bytes_sent = 0, raw_bytes = 0, bytes_received = 0;  // raw: voxel bytes before coding
  uint64_t footprint_bytes = 0;                // voxel bytes of the cells' exact footprints
  size_t blocks_sent = 0, blocks_referenced = 0;  // cache mode: data sent vs named as held
  size_t blocks_by_file = 0;                   // data by reference: named for the server to read
  size_t blocks_by_place = 0;                  // of blocks_referenced, named by place (mode 3: the server took the file)
  size_t blocks_first_read = 0;                // blocks in cells a server rendered for the first time
  std::vector<std::string> source_refused;     // "host:port: why", servers that could not read the file
  size_t servers_mapped = 0;                   // servers that took the whole volume from the file this frame
  double index_seconds = 0;                    // hashing the volume's blocks (the frame a volume is new)
  bool index_cached = false;                   // a mapped file's hashes came from the cache instead
  size_t resent = 0;                           // cells sent again because a server lacked blocks
  size_t requeued = 0;
  size_t stolen = 0;                           // cells a free server took from the one holding their blocks
  std::vector<Rect> cell_rects;
  std::vector<int> cell_server;                // index into servers, per cell
  std::vector<double> cell_seconds;            // each cell's cast on its server, as it reported
  double plan_seconds = 0;                     // the client's partition, footprints and owners, before any cell is sent
  std::vector<double> server_done_seconds;     // per server: its last result of the frame, seconds after the plan
  std::vector<std::string> server_failures;    // "host:port: why", for servers that dropped out
  std::vector<std::string> cell_errors;        // "host:port: cell WxH+X+Y: why", re-queued elsewhere
};

// Parses a partition spec into `options`: "equal:SIZE" (square cells of SIZE pixels, 1..16384)
// or "adaptive:MIN_KB,MAX_KB" (0 <= MIN_KB < MAX_KB); the error says which form was meant.
Status ParsePartition(const std::string& spec, DistributedOptions* options);
// The spec of `options`' partition, as ParsePartition reads it.
std::string PartitionSpec(const DistributedOptions& options);

// Parses "h:p,h:p".
Result<std::vector<std::string>> ParseServerList(const std::string& text);

// Renders frames on a set of servers, keeping the connections and the knowledge of which volume
// blocks each server holds from one frame to the next (so a rotating view sends only what a
// server lacks). A server that failed in one frame is tried again in the next. The volume must not
// change while the Coordinator holds it; pass another shared_ptr for new data.
class Coordinator {
 public:
  explicit Coordinator(DistributedOptions options);
  ~Coordinator();
  Coordinator(const Coordinator&) = delete;
  Coordinator& operator=(const Coordinator&) = delete;
  // `progress`, when given, replaces the options' for this frame.
  using Progress = std::function<void(const FrameProgress&)>;
  Result<RenderedImage> Render(std::shared_ptr<const Volume> volume, const RenderSettings& settings,
                               DistributedStats* stats, const Progress& progress = nullptr);
  // The same from a mapped file, named to the servers (data by reference, protocol mode 2): a
  // server that sees the same file (renderd --data-root) reads the blocks it lacks from it
  // itself, checking each against its hash; one that cannot (or finds another file there) says
  // why and is sent the blocks from the mapping, as with a volume in memory. The client holds
  // only the geometry and the block hashes; the voxels stay in the file. Needs options.cache.
  Result<RenderedImage> Render(std::shared_ptr<const MappedVolume> volume, const RenderSettings& settings,
                               DistributedStats* stats, const Progress& progress = nullptr);
  // Several views of `settings` that differ only in their cutaways (views[v] in place of
  // settings.cutaways; 2..xdr::kMaxCellViews of them), each cell cast once for all of them on
  // its server (Renderer::CastViews; protocol 3: a server that speaks only 2 drops out of the
  // frame, naming why). Image v is byte for byte Render's of view v. `shared` (may be null)
  // adds what the servers' passes shared.
  Result<std::vector<RenderedImage>> RenderViews(std::shared_ptr<const Volume> volume, const RenderSettings& settings,
                                                 const ViewCuts& views, DistributedStats* stats,
                                                 SharedSamples* shared = nullptr, const Progress& progress = nullptr);
  Result<std::vector<RenderedImage>> RenderViews(std::shared_ptr<const MappedVolume> volume, const RenderSettings& settings,
                                                 const ViewCuts& views, DistributedStats* stats,
                                                 SharedSamples* shared = nullptr, const Progress& progress = nullptr);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

// The paper's Figure 3 over an image: each cell outlined and tinted by the server that rendered
// it (servers[i] indexes a fixed palette of 8), coordinates multiplied by `scale`.
void DrawCellOverlay(xs::Canvas* canvas, const std::vector<Rect>& cells, const std::vector<int>& servers, int scale = 1);

// One frame with a fresh Coordinator.
Result<RenderedImage> RenderDistributed(const Volume& volume, const RenderSettings& settings,
                                        const DistributedOptions& options, DistributedStats* stats);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_CLIENT_H_
