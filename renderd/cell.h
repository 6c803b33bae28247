// renderd/cell.h — one image cell of the distributed algorithm, on both sides of the wire.
//
// The client (poly's coordinator) turns a view, a volume and a cell into an xdr::CellRequest
// carrying the cell's footprint voxels (volume/partition.h); the render server turns the request
// back into a Brick and RenderSettings and casts the cell. The cast is byte-identical to the same
// pixels of a local render (the renderer's guarantee plus the footprint's), so the client only
// has to paste results, shade with the z-buffer and composite: AssembleImage.
// Shape note: poly/ includes this header (DESIGN lists poly -> volume, xdr; this adds renderd).
#ifndef SHASTRA_RENDERD_CELL_H_
#define SHASTRA_RENDERD_CELL_H_

#include <array>
#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xdr/messages.h"

namespace shastra {

// Mode 0 (protocol version 1 and up): the footprint's voxels travel inline, slice by slice.
xdr::CellRequest MakeCellRequest(const Volume& volume, const RenderSettings& settings, const Rect& cell,
                                 const CellFootprint& footprint, xdr::Codec codec);

// ---- Volume blocks by content hash (protocol version 2) ---------------------------------------------
constexpr uint32_t kBlockSide = 32;

// SHA-256 over the scalar type, the block's extent and its bytes (so equal bytes of a different
// shape or type are different blocks).
xdr::BlockHash HashBlock(ScalarType type, const std::array<int64_t, 3>& extent, const uint8_t* data, size_t size);

// Position of block (bx, by, bz) in a grid of grid[0] x grid[1] x grid[2] blocks (x fastest), and
// the block at position i.
inline size_t BlockAt(const int64_t grid[3], int64_t bx, int64_t by, int64_t bz) {
  return static_cast<size_t>((bz * grid[1] + by) * grid[0] + bx);
}
inline std::array<int64_t, 3> BlockCoords(const int64_t grid[3], size_t i) {
  const int64_t p = static_cast<int64_t>(i);
  return {p % grid[0], p / grid[0] % grid[1], p / (grid[0] * grid[1])};
}

// Hash-table key for block hashes (they are SHA-256: the first bytes are as good as any).
struct BlockHashOf {
  size_t operator()(const xdr::BlockHash& h) const;
};

// A volume cut into blocks of `side` voxels (x fastest), each with its hash; built once per volume.
struct BlockIndex {
  uint32_t side = kBlockSide;
  int64_t grid[3] = {};
  std::vector<xdr::BlockHash> hashes;
  size_t count() const { return hashes.size(); }
  size_t at(int64_t bx, int64_t by, int64_t bz) const { return BlockAt(grid, bx, by, bz); }
  std::array<int64_t, 3> coords(size_t i) const { return BlockCoords(grid, i); }
};
BlockIndex BuildBlockIndex(const Volume& volume, uint32_t side, int threads);
// A block's voxels, x fastest.
std::vector<uint8_t> ExtractBlock(const Volume& volume, uint32_t side, int64_t bx, int64_t by, int64_t bz);
// The blocks (indices into the BlockIndex, ascending) that hold any voxel of the footprint.
std::vector<size_t> FootprintBlocks(const CellFootprint& footprint, const BlockIndex& index);
// Mode 1: the footprint's bounding box and the blocks covering it; the data of block i travels
// only when send_data[k] is true for its position k in `blocks`.
xdr::CellRequest MakeBlockCellRequest(const Volume& volume, const RenderSettings& settings, const Rect& cell,
                                      const CellFootprint& footprint, const BlockIndex& index,
                                      const std::vector<size_t>& blocks, const std::vector<bool>& send_data,
                                      xdr::Codec codec);

using BlockData = std::shared_ptr<const std::vector<uint8_t>>;

// Values by block hash, bounded by their bytes, the least recently used evicted first: the
// server's block cache, and the client's picture of it (HeldSet in poly/coordinator.cc), which
// must evict in the same order. Not thread-safe.
template <typename V>
class BlockLru {
 public:
  explicit BlockLru(uint64_t capacity = 0) : capacity_(capacity) {}
  void Reset(uint64_t capacity) {
    capacity_ = capacity;
    used_ = 0;
    lru_.clear();
    map_.clear();
  }
  // The value (nullptr when absent), marked most recently used.
  V* Find(const xdr::BlockHash& h) {
    auto it = map_.find(h);
    if (it == map_.end()) return nullptr;
    lru_.splice(lru_.begin(), lru_, it->second);
    return &it->second->value;
  }
  // A hash already held is only marked used; a value larger than the capacity is not kept.
  void Insert(const xdr::BlockHash& h, V value, uint64_t bytes) {
    if (Find(h) || bytes > capacity_) return;
    while (used_ + bytes > capacity_ && !lru_.empty()) Erase(lru_.back().hash);
    lru_.push_front({h, std::move(value), bytes});
    map_[h] = lru_.begin();
    used_ += bytes;
  }
  void Erase(const xdr::BlockHash& h) {
    auto it = map_.find(h);
    if (it == map_.end()) return;
    used_ -= it->second->bytes;
    lru_.erase(it->second);
    map_.erase(it);
  }
  uint64_t capacity() const { return capacity_; }
  uint64_t used() const { return used_; }
  size_t size() const { return map_.size(); }

 private:
  struct Entry {
    xdr::BlockHash hash;
    V value;
    uint64_t bytes;
  };
  uint64_t capacity_, used_ = 0;
  std::list<Entry> lru_;  // front = most recent
  std::unordered_map<xdr::BlockHash, typename std::list<Entry>::iterator, BlockHashOf> map_;
};

// The render server's block store. A block in use by a cell being rendered stays alive
// (shared_ptr) even if evicted meanwhile. Thread-safe.
class BlockCache {
 public:
  explicit BlockCache(uint64_t capacity_bytes) : lru_(capacity_bytes) {}
  BlockData Get(const xdr::BlockHash& hash);          // nullptr when absent; marks it recently used
  void Put(const xdr::BlockHash& hash, BlockData data);  // no-op when larger than the capacity
  uint64_t capacity() const { return lru_.capacity(); }
  uint64_t used() const;
  size_t size() const;

 private:
  mutable std::mutex mu_;
  BlockLru<BlockData> lru_;  // guarded by mu_
};

// The render server's assembled volumes: for each volume (type, size, spacing, block side) that
// clients send as blocks, one whole-size array into which every block received is copied once,
// with a BlockGrid kept current block by block and the last renderer (whose classification the
// next cell of the same transfer function shares). A cell of such a volume then costs only its
// rays: no per-cell brick, grid or classification. Blocks not yet received are zero and never
// read (the footprint guarantee); their grid blocks span the type's range, so nothing is skipped
// on a guess. Volumes that differ in a block at the same place get separate slots. Bounded by
// bytes, least recently used first. Call Admit in message order from one thread.
class VolumeStore {
 public:
  struct Slot;
  explicit VolumeStore(uint64_t capacity_bytes) : capacity_(capacity_bytes) {}
  ~VolumeStore();
  // The slot holding (or able to hold) the request's blocks, or null when the volume exceeds the
  // capacity. `have(k)` says whether block k's data is available to copy (`data[k]`).
  std::shared_ptr<Slot> Find(const xdr::CellRequest& request);
  // Copies the blocks the slot lacks, refreshes its grid when due; returns the grid to render with.
  std::shared_ptr<const BlockGrid> Admit(Slot* slot, const xdr::CellRequest& request, const std::vector<BlockData>& data);
  static bool Holds(const Slot& slot, const xdr::WireBlock& block);
  static bool InGrid(const Slot& slot, const xdr::WireBlock& block);
  size_t slots() const { return slots_.size(); }

 private:
  uint64_t capacity_, used_ = 0, clock_ = 0;
  std::vector<std::shared_ptr<Slot>> slots_;
};

// A checked request with its volume blocks in hand, ready for the worker pool.
struct PreparedCell {
  xdr::CellRequest request;
  RenderSettings settings;
  std::vector<BlockData> blocks;  // mode 1 without a slot: aligned with request.blocks
  std::shared_ptr<VolumeStore::Slot> slot;  // mode 1 with a slot: render from the whole volume
  std::shared_ptr<const BlockGrid> grid;    // the slot's grid as of this request
  std::shared_ptr<const GradientVolume> gradients;  // and its gradient records
  bool whole = false;  // the grid is exact over this cell's blocks: render from the whole slot;
                       // else (a volume still streaming in) from a brick of the cell's own
  size_t blocks_cached = 0, blocks_received = 0;
};
// Validates the settings, checks the brick against max_brick_bytes (0: no limit; kTooLarge),
// and for mode 1 decodes and verifies each inline block against its hash (kCorrupt), stores it in
// `cache` (may be null) and looks referenced blocks up in `volumes` and `cache` (kNotFound names
// how many are missing: the client must send them). Call in message order, so a block sent in one
// request is there for the next.
Result<PreparedCell> PrepareCell(xdr::CellRequest request, BlockCache* cache, uint64_t max_brick_bytes,
                                 VolumeStore* volumes = nullptr);
// Assembles the brick (decoding mode 0 data) and casts the cell.
Result<xdr::CellResult> RenderPreparedCell(const PreparedCell& cell, int threads);
// Both, without a cache.
Result<xdr::CellResult> RenderCellRequest(const xdr::CellRequest& request, int threads);

// Settings as they travel; SettingsFromWire validates.
void SettingsToWire(const RenderSettings& s, xdr::CellRequest* m);
Result<RenderSettings> SettingsFromWire(const xdr::CellRequest& m);

// Builds the image as cells arrive in any order: each cell is pasted and, with z-buffer shading,
// every pixel whose own and neighbours' depths are now all known is shaded at once — a cell's
// interior on arrival, its border pixels when the neighbouring cells are in (paper §2.6). Pixels
// of no expected cell are "nothing hit" from the start. Finish() composites; the result is the
// same pixels as RenderImage. Not thread-safe: the caller serializes Add.
class ImageAssembler {
 public:
  ImageAssembler(const RenderSettings& settings, const ViewGeometry& geometry, const std::vector<Rect>& expected);
  void Add(const xdr::CellResult& cell);
  size_t shaded_pixels() const { return shaded_count_; }  // pixels final so far
  RenderedImage Finish();

 private:
  bool Ready(int x, int y) const;
  void ShadeRun(int y, int x0, int x1);
  const RenderSettings& settings_;
  const ViewGeometry& geometry_;
  CellImage whole_;
  std::vector<uint8_t> shaded_rgba_;          // premultiplied, after shading
  std::vector<uint8_t> known_, shaded_;       // per pixel
  size_t shaded_count_ = 0;
  RenderStats stats_;
};

// One call: all cells at once.
RenderedImage AssembleImage(const std::vector<xdr::CellResult>& cells, const RenderSettings& settings,
                            const ViewGeometry& geometry);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_CELL_H_
