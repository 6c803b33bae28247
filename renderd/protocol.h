// renderd/protocol.h — what both sides of a cell request build and check (paper §2.2-2.5).
//
// The client (renderd/client.h) turns a view, a volume and a cell into an xdr::CellRequest; the
// render server (renderd/server.h) turns it back into RenderSettings and voxels and casts the
// cell. Two modes: mode 0 (protocol version 1 and up) carries the cell's footprint voxels
// (volume/partition.h) inline, slice by slice; mode 1 (version 2) names the volume's 32³ blocks
// by content hash and carries the data only of those the server lacks. The block index, the
// hashes and BlockLru, the eviction order both the server's cache and the client's mirror of it
// follow, live here so that the two sides cannot disagree.
//
// Pure functions and a plain value template: no threads, no sockets. SettingsFromWire is the one
// check of a peer's values here (kInvalidArgument naming the field); the rest trusts its caller.
#ifndef SHASTRA_RENDERD_PROTOCOL_H_
#define SHASTRA_RENDERD_PROTOCOL_H_

#include <array>
#include <cstdint>
#include <list>
#include <unordered_map>
#include <vector>

#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xdr/messages.h"

namespace shastra {

// Settings as they travel; SettingsFromWire validates.
void SettingsToWire(const RenderSettings& s, xdr::CellRequest* m);
Result<RenderSettings> SettingsFromWire(const xdr::CellRequest& m);
// Version 3: several views that differ only in cutaways, to and from the request's views (a
// single view is sent as cutaways, never as one view).
void ViewsToWire(const ViewCuts& views, xdr::CellRequest* m);
ViewCuts ViewsFromWire(const xdr::CellRequest& m);

// Mode 0 (protocol version 1 and up): the footprint's voxels travel inline, slice by slice.
xdr::CellRequest MakeCellRequest(const VoxelView& voxels, const RenderSettings& settings, const Rect& cell,
                                 const CellFootprint& footprint, xdr::Codec codec);
inline xdr::CellRequest MakeCellRequest(const Volume& volume, const RenderSettings& settings, const Rect& cell,
                                        const CellFootprint& footprint, xdr::Codec codec) {
  return MakeCellRequest(ViewOf(volume), settings, cell, footprint, codec);
}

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
BlockIndex BuildBlockIndex(const VoxelView& voxels, uint32_t side, int threads);
inline BlockIndex BuildBlockIndex(const Volume& volume, uint32_t side, int threads) {
  return BuildBlockIndex(ViewOf(volume), side, threads);
}
// A block's voxels, x fastest, in the host's byte order.
std::vector<uint8_t> ExtractBlock(const VoxelView& voxels, uint32_t side, int64_t bx, int64_t by, int64_t bz);
inline std::vector<uint8_t> ExtractBlock(const Volume& volume, uint32_t side, int64_t bx, int64_t by, int64_t bz) {
  return ExtractBlock(ViewOf(volume), side, bx, by, bz);
}
// The blocks (indices into the BlockIndex, ascending) that hold any voxel of the footprint.
std::vector<size_t> FootprintBlocks(const CellFootprint& footprint, const BlockIndex& index);
// Mode 1: the footprint's bounding box and the blocks covering it; the data of block i travels
// only when send_data[k] is true for its position k in `blocks`.
xdr::CellRequest MakeBlockCellRequest(const VoxelView& voxels, const RenderSettings& settings, const Rect& cell,
                                      const CellFootprint& footprint, const BlockIndex& index,
                                      const std::vector<size_t>& blocks, const std::vector<bool>& send_data,
                                      xdr::Codec codec);
inline xdr::CellRequest MakeBlockCellRequest(const Volume& volume, const RenderSettings& settings, const Rect& cell,
                                             const CellFootprint& footprint, const BlockIndex& index,
                                             const std::vector<size_t>& blocks, const std::vector<bool>& send_data,
                                             xdr::Codec codec) {
  return MakeBlockCellRequest(ViewOf(volume), settings, cell, footprint, index, blocks, send_data, codec);
}
// Mode 2 (data by reference): as mode 1 without data, naming `source` (the file the voxels lie
// in, which the server may read itself): block k is named as held (has_data 0) when held[k], else
// as one to take from the server's cache or to read from the file (has_data 2).
xdr::CellRequest MakeSourceCellRequest(const VoxelView& voxels, const xdr::WireSource& source,
                                       const RenderSettings& settings, const Rect& cell, const CellFootprint& footprint,
                                       const BlockIndex& index, const std::vector<size_t>& blocks,
                                       const std::vector<bool>& held, xdr::Codec codec);
// Version 4, mode 3 (data by reference to a server that took the whole file from a SOURCE_QUERY
// naming `index`'s hashes): the blocks named by place, in runs along x, the file's volume by the
// SHA-256 of its list of hashes (BlockListDigest). `blocks` ascend.
xdr::CellRequest MakePlacedCellRequest(const VoxelView& voxels, const xdr::WireSource& source, const xdr::BlockHash& volume,
                                       const RenderSettings& settings, const Rect& cell, const CellFootprint& footprint,
                                       const BlockIndex& index, const std::vector<size_t>& blocks, xdr::Codec codec);
xdr::BlockHash BlockListDigest(const std::vector<xdr::BlockHash>& hashes);
// A mode 3 request's blocks as named ones (has_data 0), each with its hash from `hashes`, the
// volume's list (a grid of grid[0] x grid[1] x grid[2] blocks that the request's runs lie in:
// xdr's decoder checked them against the request's dims).
std::vector<xdr::WireBlock> PlacedBlocks(const xdr::CellRequest& request, const std::vector<xdr::BlockHash>& hashes,
                                         const int64_t grid[3]);
// Block (bx, by, bz) of `side` read from a request's source voxels at `base` (the file's bytes
// from the source offset on), in the host's byte order.
std::vector<uint8_t> ReadSourceBlock(const uint8_t* base, const xdr::CellRequest& request, const xdr::WireBlock& block);

// Values by block hash, bounded by their bytes, the least recently used evicted first: the
// server's block cache (renderd/server.h), and the client's picture of it (HeldSet in
// renderd/client.cc), which must evict in the same order. Not thread-safe.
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
  // Whether it is held, without marking it used.
  bool Contains(const xdr::BlockHash& h) const { return map_.count(h) != 0; }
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
  // A new capacity, evicting the least recently used values down to it.
  void SetCapacity(uint64_t capacity) {
    capacity_ = capacity;
    while (used_ > capacity_ && !lru_.empty()) Erase(lru_.back().hash);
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

}  // namespace shastra

#endif  // SHASTRA_RENDERD_PROTOCOL_H_
