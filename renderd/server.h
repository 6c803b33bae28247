// renderd/server.h — the render server's cell work, without the event loop (renderd/renderd.h
// owns that): checking a request and gathering its voxels, then casting it.
//
// It owns the server's block store (BlockCache: decoded blocks by hash, shared by every
// connection) and its assembled volumes (VolumeStore). PrepareCell runs on the loop thread in
// message order, so a block one request sends is there for the next; RenderPreparedCell runs on
// a worker of the pool. The cast is byte-identical to the same pixels of a local render (the
// renderer's guarantee plus the footprint's).
//
// Errors are values, each naming the field or the limit: kInvalidArgument (settings; a block
// listed twice; a cached block named with another type or extent than it was sent with), kTooLarge
// (the brick is above --max-cell-mb, or far larger than what the request can fill; a declared size
// its coded bytes cannot hold; memory this server could not allocate — never an abort), kCorrupt
// (a block that does not decode or does not match its hash), kNotFound (referenced blocks this
// server does not hold: the client must send them).
#ifndef SHASTRA_RENDERD_SERVER_H_
#define SHASTRA_RENDERD_SERVER_H_

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <unordered_map>
#include <vector>

#include "renderd/protocol.h"
#include "renderd/source.h"
#include "volume/render.h"
#include "xdr/messages.h"

namespace shastra {

using BlockData = std::shared_ptr<const std::vector<uint8_t>>;

// What a block's hash was taken over besides its bytes (renderd/protocol.h's HashBlock): a block
// of this shape holds exactly extent[0] * extent[1] * extent[2] values of `type`.
struct BlockShape {
  ScalarType type = ScalarType::kU8;
  std::array<int64_t, 3> extent{};
  uint64_t bytes() const;
  bool operator==(const BlockShape&) const = default;
};

// The render server's block store, by hash, each block with its shape: a reference is served
// only with the shape the block was sent with, so no copy ever reads past a block's bytes. A block
// in use by a cell being rendered stays alive (shared_ptr) even if evicted meanwhile. Thread-safe.
class BlockCache {
 public:
  explicit BlockCache(uint64_t capacity_bytes) : lru_(capacity_bytes) {}
  BlockData Get(const xdr::BlockHash& hash);  // nullptr when absent; marks it recently used
  // The block when held with `shape` (nullptr when absent); kInvalidArgument when it is held with
  // another shape: the reference does not match what was sent under that hash.
  Result<BlockData> Get(const xdr::BlockHash& hash, const BlockShape& shape);
  // A no-op when larger than the capacity, or when `data` does not hold `shape`'s bytes.
  void Put(const xdr::BlockHash& hash, const BlockShape& shape, BlockData data);
  void Erase(const xdr::BlockHash& hash);  // a no-op when absent
  // Shrinks (or grows) the cache to `bytes`, evicting the least recently used blocks: a render
  // server's assembled volumes and its cache share one budget.
  void Limit(uint64_t bytes);
  uint64_t capacity() const { return lru_.capacity(); }
  uint64_t used() const;
  size_t size() const;

 private:
  struct Entry {
    BlockShape shape;
    BlockData data;
  };
  mutable std::mutex mu_;
  BlockLru<Entry> lru_;  // guarded by mu_
};

// Limits on what one request may make this server allocate.
// A brick above kFreeBrickVoxels must be filled to at least 1 / kMaxFillRatio by the request's
// slice rectangles (mode 0) or its distinct blocks (mode 1): a legitimate footprint's bounding box
// is a few hundred times its voxels at most (thin cells seen at a slant).
constexpr uint64_t kFreeBrickVoxels = uint64_t{16} << 20;
constexpr uint64_t kMaxFillRatio = 4096;

// The render server's assembled volumes: for each volume (type, size, spacing, block side) that
// clients send as blocks, one whole-size array into which every block received is copied once,
// with a BlockGrid kept current block by block and the last renderer (whose classification the
// next cell of the same transfer function shares). A cell of such a volume then costs only its
// rays: no per-cell brick, grid or classification. Blocks not yet received are zero and never
// read (the footprint guarantee); their grid blocks span the type's range, so nothing is skipped
// on a guess. Volumes that differ in a block at the same place get separate slots. Bounded by
// bytes: the bookkeeping of each slot and the voxels of the blocks it holds (resident only where
// blocks arrived; cells take gradients from the voxels, GradientVolume::Direct), least recently
// used slots dropped first; a block that does not fit even then stays out of its slot, and the
// cells that need it are cast from a brick of their own.
// Call Admit in message order from one thread.
class VolumeStore {
 public:
  struct Slot;
  explicit VolumeStore(uint64_t capacity_bytes) : capacity_(capacity_bytes) {}
  ~VolumeStore();
  // The slot holding (or able to hold) the request's blocks, or null when the volume exceeds the
  // capacity.
  std::shared_ptr<Slot> Find(const xdr::CellRequest& request);
  // Copies the blocks the slot lacks, refreshes its grid when due; returns the grid to render with.
  std::shared_ptr<const BlockGrid> Admit(Slot* slot, const xdr::CellRequest& request, const std::vector<BlockData>& data);
  static bool Holds(const Slot& slot, const xdr::WireBlock& block);
  static bool InGrid(const Slot& slot, const xdr::WireBlock& block);
  // Data by reference: a slot whose voxels are those of `file` (mapped, from the query's offset)
  // when the file holds them in the host's byte order, aligned. It takes every block as the
  // query's hash says at once and checks each against its hash when a request first names it
  // (VerifyFileBlocks); it costs only its bookkeeping, and replaces a slot of the
  // same volume made from sent blocks. Without `grid`: kHeld when such a slot is there already,
  // kNeedsGrid when one can be made (build its grid with FileGrid, off the loop thread, then call
  // again with it), kNo when the file cannot be used in place (blocks are then read per cell and
  // copied as when sent). With the grid: makes the slot (kHeld), or kNo without room.
  enum class Adoption { kNo, kHeld, kNeedsGrid };
  Adoption AdoptFile(const xdr::SourceQuery& query, std::shared_ptr<const MappedFile> file,
                     std::shared_ptr<const BlockGrid> grid = nullptr);
  // The grid of the file's volume (a pass over its voxels on `threads` threads; any thread), or
  // null when it cannot be used in place.
  static std::shared_ptr<const BlockGrid> FileGrid(const xdr::SourceQuery& query, const MappedFile& file, int threads);
  // Takes the blocks of the file's slot (AdoptFile's, `file` from the query's offset) whose
  // query hash equals `hashes`' (this host's own record of the file's, index_cache.h's
  // CachedBlockHashes) as checked: VerifyFileBlocks need not read them. Returns how many.
  size_t TrustHashes(const xdr::SourceQuery& query, const MappedFile& file, const std::vector<xdr::BlockHash>& hashes);
  // Checks the blocks of `request` that a file's slot has not checked yet against their hashes
  // (on up to `threads` threads). False when one differs: the slot is dropped. True for other slots.
  bool VerifyFileBlocks(Slot* slot, const xdr::CellRequest& request, int threads);
  // Drops the slots of files that have changed since they were mapped (another inode, size or
  // modification time): their voxels may no longer be the ones checked.
  void DropChanged();
  static bool IsFile(const Slot& slot);
  // A mode 3 request (a file's blocks by place) made a mode 2 one: its blocks named as held, with
  // the hashes of the file slot whose list of hashes it names. kNotFound when there is none.
  Status NameByPlace(xdr::CellRequest* request);
  // Whether some slot holds a block of this hash (what a cache query counts as held).
  bool HoldsHash(const xdr::BlockHash& hash) const;
  // A copy of the voxels a slot holds under this hash (`first` looked in first), for a request
  // that names them at another place; nullptr when no slot holds them, kInvalidArgument when
  // they were sent with another shape.
  Result<BlockData> Copy(const xdr::BlockHash& hash, const BlockShape& shape, const Slot* first) const;
  size_t slots() const { return slots_.size(); }
  uint64_t capacity() const { return capacity_; }
  uint64_t used() const;  // bookkeeping, the voxels held, and the records made by brick
  // How much larger than the capacity a slot's volume may be. A slot now holds its blocks'
  // voxels and nothing per voxel besides, so it could hold a band of a larger volume; that waits
  // for the client's picture of each server's cache to follow a slot that drops blocks (with 16,
  // a renderd test's client names blocks the server left out). 1: the whole must fit.
  static constexpr uint64_t kMaxSlotRatio = 1;

 private:
  // Drops least recently used slots other than `keep` until `bytes` more fit; false when they
  // cannot.
  bool MakeRoom(uint64_t bytes, const Slot* keep);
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
  std::shared_ptr<const GradientVolume> gradients;  // its gradients (from the voxels)
  bool whole = false;  // the grid is exact over this cell's blocks: render from the whole slot;
                       // else (a volume still streaming in) from a brick of the cell's own
  size_t blocks_cached = 0, blocks_received = 0, blocks_read = 0;  // read: from the source file
  uint64_t brick_bytes = 0;  // what RenderPreparedCell will allocate for the brick (0: none)
};
// Validates the settings, checks the brick against max_brick_bytes (0: no limit; kTooLarge) and
// against what the request can fill (kMaxFillRatio), and for mode 1 checks that no block is
// listed twice and that the inline blocks' declared bytes stay within max_brick_bytes, decodes
// and verifies each inline block against its hash (kCorrupt), stores it in `cache` (may be null)
// and looks referenced blocks up in `volumes` and `cache` by hash and shape (kInvalidArgument for
// another shape; kNotFound names how many are missing: the client must send them); mode 2 reads
// the blocks it lacks from the source file through `sources` and verifies them (kUnavailable:
// the file cannot be read here or differs from the client's; the client must send them). Call in
// message order, so a block sent in one request is there for the next. An allocation that fails
// is kTooLarge; here and in RenderPreparedCell nothing throws.
Result<PreparedCell> PrepareCell(xdr::CellRequest request, BlockCache* cache, uint64_t max_brick_bytes,
                                 VolumeStore* volumes = nullptr, SourceFiles* sources = nullptr, int threads = 1);
// How a cell was cast, for the server's log line.
struct CastNote {
  bool by_brick = false;  // from a file's slot's records by brick (else from the voxels)
  uint64_t given_up = 0;  // bricks of those records given up to make room for this cell's
};
// Assembles the brick (decoding mode 0 data) and casts the cell; `note` (may be null) says how.
Result<xdr::CellResult> RenderPreparedCell(const PreparedCell& cell, int threads, CastNote* note = nullptr);
// Both, without a cache.
Result<xdr::CellResult> RenderCellRequest(const xdr::CellRequest& request, int threads);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_SERVER_H_
