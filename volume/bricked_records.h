// volume/bricked_records.h — GradientVolume's records (value and central differences per voxel)
// kept by brick, made only for the bricks that rays can read: a volume's records cost 4 values a
// voxel, but a transfer function leaves most blocks of a scan empty and rays leap over them, so a
// render server (and a local render of a big volume) holds the records near the material only.
//
// A brick covers 8^3 voxels and stores 9^3 records: its own and the first of the next brick on
// each axis (at the volume's far faces, the face voxel's again: the clamp-to-edge the caster
// applies), so that the eight corners of any trilinear sample whose lower corner lies in the brick
// are in it, in rows of two neighbouring records as the flat records have them. The records are
// the flat ones (GradientVolume::Build) bit for bit; the caster reads them through a table of
// brick offsets (cast_batch.h's Context::brick_at) and gives the same pixels.
//
// Which bricks a renderer needs is its classification's business (Renderer::PrepareRecords); this
// store only makes and keeps them. Bricks are made under the store's lock and never change or
// move while a cast may read them (the pool is one reservation), so casts that have prepared
// theirs read them without locks while others are being made.
//
// A full store makes room by giving up the least recently used bricks, but only for users that
// hold a ticket (Begin/End: a render server's cells): each Make with a ticket stamps the bricks
// it names with it, and a brick is given up only when its stamp is older than every ticket still
// held, so no cast in flight loses one it prepared. Without tickets (local renders) a full store
// makes nothing more (Make says so).
#ifndef SHASTRA_VOLUME_BRICKED_RECORDS_H_
#define SHASTRA_VOLUME_BRICKED_RECORDS_H_

#include <cstdint>
#include <functional>
#include <mutex>
#include <vector>

#include "volume/volume.h"

namespace shastra {

struct Brick;

class BrickedRecords {
 public:
  static constexpr int kSide = 8;   // voxels per brick edge
  static constexpr int kStore = 9;  // records per brick edge
  static constexpr int32_t kNone = -1;  // table entry of a brick not made
  // Records of a volume of `dims` voxels (int16 when `compact`, else float), at most `max_bytes`
  // of them (capped below 2 GiB: offsets are 32-bit). The pool is reserved, not touched: what is
  // resident is what has been made.
  BrickedRecords(const Dims& dims, bool compact, uint64_t max_bytes);
  ~BrickedRecords();
  BrickedRecords(const BrickedRecords&) = delete;
  BrickedRecords& operator=(const BrickedRecords&) = delete;

  const Dims& dims() const { return dims_; }
  const Dims& bricks() const { return bricks_; }  // per axis
  bool compact() const { return compact_; }
  int64_t brick_bytes() const { return brick_bytes_; }
  const char* pool() const { return pool_; }
  // Per brick (x fastest): byte offset of its records in pool(), or kNone. Read an entry of a
  // brick that is not surely made with an atomic load (another thread may be making it).
  const int32_t* table() const { return table_.data(); }
  uint64_t made() const;      // bricks made so far
  uint64_t bytes() const;     // their records' bytes (the resident part of the pool)
  uint64_t capacity() const { return capacity_; }

  // Makes the bricks of `wanted` (indices into table()) that are not made yet, from `voxels` (the
  // whole volume: dims as this store's, offset 0). False when the pool is full before all are
  // made (those made stay). `every` is called after each 64 bricks made (a server gives back the
  // file pages read so far); may be empty.
  // With threads > 1 the bricks are filled in parallel (and `every` is not called).
  // With a `ticket` (Begin), the bricks of `wanted` and of `keep` (made ones the caller reads;
  // any given up meanwhile are made again) are stamped with it, and a full pool gives up the
  // least recently stamped bricks that no held ticket stamped.
  // `stamped`: `keep` lists every made brick the ticket's holder reads (MustStamp said so).
  bool Make(const Brick& voxels, const std::vector<size_t>& wanted, const std::function<void()>& every = {},
            int threads = 1, uint64_t ticket = 0, const std::vector<size_t>& keep = {}, bool stamped = false);
  // A ticket for one cast's Make and reads (nonzero), held until End.
  uint64_t Begin();
  void End(uint64_t ticket);
  // Whether the holder of a ticket must stamp the made bricks it reads (pass them all as Make's
  // `keep`, with `stamped`). Not until the pool has first been full: till then a cell's reads go
  // unstamped (a server's cell names ten thousand made bricks and more). Reclaim gives up nothing
  // while a ticket that has not stamped is held (its bricks may be any): the Make that finds the
  // pool full first fails, and its caller asks again with its reads stamped (PrepareRecords does).
  bool MustStamp() const;
  uint64_t given_up() const;  // bricks given up for room so far
  // A brick of records all equal to (value, 0, 0, 0), made once per value: where a renderer reads
  // a brick nobody made (a sample that its classification leaves transparent), what it reads
  // instead. -1 when the pool is full.
  int32_t Constant(float value);

 private:
  int32_t Allocate();  // under mu_: the next brick's offset, or -1
  // Makes resident at once the voxels that bricks (ky0..ky1, kz) read (their rows of all x).
  void PrefaultRows(const Brick& voxels, int64_t kz, int64_t ky0, int64_t ky1) const;
  // Under mu_: gives up at least `want` bricks (an eighth of the pool at least) whose stamps are
  // older than every held ticket, oldest first; false when none could go.
  bool Reclaim(uint64_t want);
  Dims dims_, bricks_;
  bool compact_;
  int64_t brick_bytes_;
  uint64_t capacity_;
  char* pool_ = nullptr;
  std::vector<int32_t> table_;
  mutable std::mutex mu_;
  uint64_t used_ = 0, made_ = 0;  // guarded by mu_ (used_: the pool's high-water mark)
  uint64_t populated_ = 0;        // guarded by mu_: the pool's bytes made resident (PopulateForWrite)
  static constexpr uint64_t kPopulateStep = 4u << 20;
  std::vector<int32_t> free_;       // guarded by mu_: offsets of bricks given up
  std::vector<uint64_t> stamp_;     // guarded by mu_: per brick, the last ticket that named it
  std::vector<std::pair<uint64_t, bool>> held_;  // guarded by mu_: the tickets held (a few), and whether each stamped
  uint64_t next_ticket_ = 1, given_up_ = 0;  // guarded by mu_
  bool pressure_ = false;  // guarded by mu_: the pool has been full (from then on, tickets stamp)
  std::vector<std::pair<float, int32_t>> constants_;  // guarded by mu_
};

// Per brick of a brick grid (`bricks` per axis, x fastest), whether a block of BlockGrid's
// layout (`blocks` per axis) that is not empty (`block_empty`, 0) lies within `reach` voxels of
// it on every axis: the bricks a renderer's samples can read (Renderer::PrepareRecords).
std::vector<uint8_t> NearBricks(const std::vector<uint8_t>& block_empty, const Dims& blocks, const Dims& bricks,
                                int reach);

}  // namespace shastra

#endif  // SHASTRA_VOLUME_BRICKED_RECORDS_H_
