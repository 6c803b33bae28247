// renderd/server.cc — the render server's block cache, assembled volumes and cell casts
// (renderd/server.h).
#include "renderd/server.h"

#include "volume/bricked_records.h"

#include "base/parallel.h"
#include "base/populate.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cstdio>
#include <cstring>
#include <new>
#include <stdexcept>

namespace shastra {

namespace {

// The footprint a mode 0 request's slice rectangles describe.
CellFootprint FootprintOf(const xdr::CellRequest& m) {
  CellFootprint fp;
  fp.z0 = m.z0;
  fp.z1 = m.z0 + static_cast<int64_t>(m.slices.size());
  for (const auto& s : m.slices) fp.slices.push_back({s.x0, s.y0, s.x1, s.y1});
  return fp;
}

BlockShape ShapeOf(const xdr::CellRequest& m, const xdr::WireBlock& b) {
  return {static_cast<ScalarType>(m.scalar_type), xdr::BlockExtent(m.dims, m.block_side, b.bx, b.by, b.bz)};
}

std::string BlockName(const xdr::WireBlock& b) {
  return "block " + std::to_string(b.bx) + "," + std::to_string(b.by) + "," + std::to_string(b.bz);
}

std::string CellName(const xdr::CellRequest& m) { return "cell " + RectText({m.x, m.y, m.w, m.h}); }

std::string MiB(uint64_t bytes) { return std::to_string(bytes >> 20) + " MiB"; }

std::string ShapeText(const BlockShape& s) {
  return std::string(ScalarTypeName(s.type)) + " " + std::to_string(s.extent[0]) + "x" + std::to_string(s.extent[1]) +
         "x" + std::to_string(s.extent[2]);
}

// A reference by hash to `held` (what `what` was sent as) that names another shape.
Status OtherShape(const char* what, const BlockShape& held, const BlockShape& named) {
  return InvalidArgument(std::string(what) + " was sent as " + ShapeText(held) + ", not " + ShapeText(named) +
                         "; a hash names one block of one shape: send the block's data");
}

// Mode 1: each block once, and the inline blocks' declared voxels within the cap (before any is
// decoded).
Status CheckBlocks(const xdr::CellRequest& m, uint64_t max_brick_bytes) {
  std::vector<uint64_t> at;
  at.reserve(m.blocks.size());
  uint64_t inline_bytes = 0;
  for (const auto& b : m.blocks) {
    // A block inside the volume has coordinates below 2^20 / kMinBlockSide < 2^21.
    at.push_back(uint64_t{b.bz} << 42 | uint64_t{b.by} << 21 | b.bx);
    // Inline data, and blocks this server may read from the source file: bounded alike.
    if (b.has_data) inline_bytes += ShapeOf(m, b).bytes();
  }
  std::sort(at.begin(), at.end());
  const auto twice = std::adjacent_find(at.begin(), at.end());
  if (twice != at.end()) {
    const uint64_t k = *twice, mask = (uint64_t{1} << 21) - 1;
    xdr::WireBlock b;
    b.bx = static_cast<uint32_t>(k & mask), b.by = static_cast<uint32_t>(k >> 21 & mask);
    b.bz = static_cast<uint32_t>(k >> 42);
    return InvalidArgument("cell.blocks: " + BlockName(b) + " is listed twice; name each block once");
  }
  if (max_brick_bytes > 0 && inline_bytes > max_brick_bytes) {
    return TooLarge(CellName(m) + " carries " + MiB(inline_bytes) + " of block voxels, above this server's --max-cell-mb " +
                    MiB(max_brick_bytes) + "; send the blocks over several cells");
  }
  return Status::Ok();
}

// The bytes of the brick the request asks for, checked against the cap and against the voxels
// the request can fill: a brick mostly out of reach of its slice rectangles or blocks is refused
// before it is allocated.
Result<uint64_t> CheckBrick(const xdr::CellRequest& m, uint64_t max_brick_bytes) {
  const uint64_t vs = ScalarSize(static_cast<ScalarType>(m.scalar_type));
  uint64_t brick = 1, filled = 0;
  if (m.mode != 0) {
    for (int a = 0; a < 3; ++a) brick *= static_cast<uint64_t>(m.box[a + 3] - m.box[a]);
    for (const auto& b : m.blocks) {
      const auto ext = xdr::BlockExtent(m.dims, m.block_side, b.bx, b.by, b.bz);
      const int64_t org[3] = {int64_t{b.bx} * m.block_side, int64_t{b.by} * m.block_side, int64_t{b.bz} * m.block_side};
      uint64_t overlap = 1;
      for (int a = 0; a < 3; ++a) {
        const int64_t lo = std::max(org[a], m.box[a]), hi = std::min(org[a] + ext[a], m.box[a + 3]);
        overlap *= static_cast<uint64_t>(std::max<int64_t>(0, hi - lo));
      }
      filled += overlap;
    }
  } else {
    const CellFootprint fp = FootprintOf(m);
    filled = fp.voxels();
    if (filled > 0) {
      const Dims d = fp.box_dims();
      brick = static_cast<uint64_t>(d[0]) * static_cast<uint64_t>(d[1]) * static_cast<uint64_t>(d[2]);
    }
  }
  if (max_brick_bytes > 0 && brick * vs > max_brick_bytes) {
    return TooLarge(CellName(m) + " needs a brick of " + MiB(brick * vs) + ", above this server's --max-cell-mb " +
                    MiB(max_brick_bytes) + "; use smaller cells or another server");
  }
  if (brick > kFreeBrickVoxels && brick / kMaxFillRatio > filled) {
    return TooLarge(CellName(m) + " asks for a brick of " + std::to_string(brick) + " voxels but its " +
                    (m.mode != 0 ? "blocks" : "slice rectangles") + " fill only " + std::to_string(filled) +
                    " of them (at most " + std::to_string(kMaxFillRatio) +
                    " to one is served); the brick must be the bounding box of what the request carries");
  }
  return brick * vs;
}

// Voxels coded with the request's codec; a size the coded bytes cannot hold stays kTooLarge.
Result<std::vector<uint8_t>> DecodeVoxels(const xdr::CellRequest& m, const std::vector<uint8_t>& coded,
                                          uint64_t raw_size, const char* field) {
  auto raw = xdr::Decode(static_cast<xdr::Codec>(m.codec), coded.data(), coded.size(), raw_size,
                         static_cast<int>(ScalarSize(static_cast<ScalarType>(m.scalar_type))));
  if (raw.ok()) return raw;
  const std::string what = std::string(field) + ": " + raw.status().message();
  return raw.status().code() == Code::kTooLarge ? TooLarge(what) : Corrupt(what);
}

// Whatever a request makes this server allocate: a failure is an answer, never an abort.
template <typename T, typename Fn>
Result<T> WithinMemory(const xdr::CellRequest& m, uint64_t brick_bytes, Fn&& fn) {
  try {
    return fn();
  } catch (const std::bad_alloc&) {
  } catch (const std::length_error&) {
  }
  return TooLarge(CellName(m) + ": this server could not allocate the memory it needs (a brick of " + MiB(brick_bytes) +
                  "); try again later, or use smaller cells or another server");
}

xdr::CellResult CastCell(const Renderer& renderer, const xdr::CellRequest& m, int threads) {
  if (!m.views.empty()) {
    // Several views in one pass (version 3): view 0 in the result's own fields, the others after.
    std::vector<RenderStats> stats;
    SharedSamples shared;
    std::vector<CellImage> casts = renderer.CastViews({m.x, m.y, m.w, m.h}, ViewsFromWire(m), threads, &stats, &shared);
    xdr::CellResult r;
    r.x = m.x, r.y = m.y, r.w = m.w, r.h = m.h;
    r.rgba = std::move(casts[0].rgba);
    r.depth = std::move(casts[0].depth);
    r.rays = stats[0].rays, r.samples = stats[0].samples, r.skipped = stats[0].skipped;
    r.terminated = stats[0].terminated, r.seconds = stats[0].seconds;
    for (size_t v = 1; v < casts.size(); ++v) {
      xdr::CellResult::ViewPixels px;
      px.rgba = std::move(casts[v].rgba);
      px.depth = std::move(casts[v].depth);
      px.rays = stats[v].rays, px.samples = stats[v].samples, px.skipped = stats[v].skipped;
      px.terminated = stats[v].terminated;
      r.more.push_back(std::move(px));
    }
    r.evaluated = shared.evaluated, r.wanted = shared.wanted, r.shared = shared.shared;
    return r;
  }
  RenderStats stats;
  CellImage cast = renderer.Cast({m.x, m.y, m.w, m.h}, threads, &stats);
  xdr::CellResult r;
  r.x = m.x, r.y = m.y, r.w = m.w, r.h = m.h;
  r.rgba = std::move(cast.rgba);
  r.depth = std::move(cast.depth);
  r.rays = stats.rays, r.samples = stats.samples, r.skipped = stats.skipped, r.terminated = stats.terminated;
  r.seconds = stats.seconds;
  return r;
}

}  // namespace

uint64_t BlockShape::bytes() const {
  return static_cast<uint64_t>(extent[0] * extent[1] * extent[2]) * ScalarSize(type);
}

BlockData BlockCache::Get(const xdr::BlockHash& hash) {
  std::lock_guard<std::mutex> lock(mu_);
  Entry* e = lru_.Find(hash);
  return e ? e->data : nullptr;
}

Result<BlockData> BlockCache::Get(const xdr::BlockHash& hash, const BlockShape& shape) {
  std::lock_guard<std::mutex> lock(mu_);
  Entry* e = lru_.Find(hash);
  if (!e) return BlockData();
  if (!(e->shape == shape)) {
    return OtherShape("a cached block", e->shape, shape);
  }
  return e->data;
}

void BlockCache::Limit(uint64_t bytes) {
  std::lock_guard<std::mutex> lock(mu_);
  lru_.SetCapacity(bytes);
}

void BlockCache::Erase(const xdr::BlockHash& hash) {
  std::lock_guard<std::mutex> lock(mu_);
  lru_.Erase(hash);
}

void BlockCache::Put(const xdr::BlockHash& hash, const BlockShape& shape, BlockData data) {
  if (!data || data->size() != shape.bytes()) return;
  const uint64_t bytes = data->size();
  std::lock_guard<std::mutex> lock(mu_);
  lru_.Insert(hash, Entry{shape, std::move(data)}, bytes);
}

uint64_t BlockCache::used() const {
  std::lock_guard<std::mutex> lock(mu_);
  return lru_.used();
}

size_t BlockCache::size() const {
  std::lock_guard<std::mutex> lock(mu_);
  return lru_.size();
}

struct VolumeStore::Slot {
  ScalarType type = ScalarType::kU8;
  int64_t dims[3] = {};
  double spacing[3] = {};
  uint32_t side = 0;
  int64_t grid[3] = {};              // cache blocks per axis
  ZeroedVector<uint8_t> voxels;      // whole volume, x fastest: resident only where blocks arrived
  // Or (AdoptFile) the voxels of a mapped file the client named, from `base`: nothing copied,
  // nothing to arrive. Its blocks are taken as the client's at once (the grid is built whole)
  // and each is checked against its hash when a request first names it (VerifyFileBlocks),
  // before any cell reads it: one that differs drops the slot.
  std::shared_ptr<const MappedFile> file;
  const uint8_t* base = nullptr;
  std::vector<uint8_t> verified;     // per cache block, file slots only
  std::vector<xdr::BlockHash> hash;  // per cache block
  xdr::BlockHash digest{};           // file slots: BlockListDigest(hash), what mode 3 requests name
  std::vector<uint8_t> known;        // per cache block
  std::unordered_map<xdr::BlockHash, size_t, BlockHashOf> where;  // a known block of each hash
  std::vector<uint8_t> in_grid;      // per cache block: its voxels are in `block_grid`
  std::vector<size_t> dirty;         // known blocks not yet in `block_grid`
  size_t clean = 0;                  // known blocks in `block_grid`
  std::shared_ptr<const BlockGrid> block_grid;
  // The trilinear caster's gradients: taken from the voxels as cells sample them (no records).
  std::shared_ptr<const GradientVolume> gradients;
  // A file's slot of integer voxels: records by brick (volume/bricked_records.h), made as cells
  // need them near their material, up to the store's capacity; cells with empty-space skipping
  // cast from them (faster, and without the file's pages), others and any cell they have no
  // room for from the voxels.
  std::shared_ptr<const GradientVolume> bricked;
  uint64_t bytes = 0;  // what this slot counts against the store's capacity
  uint64_t last_use = 0;
  std::mutex mu;
  std::shared_ptr<const Renderer> last;  // guarded by mu

  size_t at(int64_t bx, int64_t by, int64_t bz) const { return BlockAt(grid, bx, by, bz); }
  Brick brick() const {
    Brick b;
    b.type = type;
    b.full_dims = b.dims = {dims[0], dims[1], dims[2]};
    b.spacing = {spacing[0], spacing[1], spacing[2]};
    b.data = data();
    return b;
  }
  const uint8_t* data() const { return base ? base : voxels.data(); }
};

VolumeStore::~VolumeStore() = default;

uint64_t VolumeStore::used() const {
  uint64_t records = 0;
  for (const auto& slot : slots_) {
    if (slot->bricked) records += slot->bricked->bricked()->bytes();
  }
  return used_ + records;
}

bool VolumeStore::MakeRoom(uint64_t bytes, const Slot* keep) {
  while (used_ + bytes > capacity_) {
    auto oldest = slots_.end();
    for (auto it = slots_.begin(); it != slots_.end(); ++it) {
      if (it->get() != keep && (oldest == slots_.end() || (*it)->last_use < (*oldest)->last_use)) oldest = it;
    }
    if (oldest == slots_.end()) return false;
    used_ -= (*oldest)->bytes;
    slots_.erase(oldest);
  }
  return true;
}

bool VolumeStore::InGrid(const Slot& slot, const xdr::WireBlock& b) { return slot.in_grid[slot.at(b.bx, b.by, b.bz)]; }

bool VolumeStore::Holds(const Slot& slot, const xdr::WireBlock& b) {
  const size_t p = slot.at(b.bx, b.by, b.bz);
  return slot.known[p] && slot.hash[p] == b.hash;
}

std::shared_ptr<VolumeStore::Slot> VolumeStore::Find(const xdr::CellRequest& m) {
  const ScalarType type = static_cast<ScalarType>(m.scalar_type);
  // The voxels are resident only where blocks arrived, and counted as they arrive (Admit); cells
  // take gradients from the voxels as they go (GradientVolume::Direct), so a server holds in
  // memory the part it is sent (its band of the image, by cache affinity) and nothing per voxel
  // besides. A slot stands for a volume of up to kMaxSlotRatio times the capacity. What a slot
  // costs at once is its bookkeeping: per cache block, and per 4^3 voxels the grid's min and max
  // and a flag.
  for (auto& slot : slots_) {
    if (slot->type != type || slot->side != m.block_side ||
        !std::equal(slot->dims, slot->dims + 3, m.dims) || !std::equal(slot->spacing, slot->spacing + 3, m.spacing)) {
      continue;
    }
    bool conflict = false;
    for (const auto& b : m.blocks) {
      const size_t p = slot->at(b.bx, b.by, b.bz);
      conflict = conflict || (slot->known[p] && slot->hash[p] != b.hash);
    }
    if (conflict) continue;  // the same place holds other data: another volume of this shape
    slot->last_use = ++clock_;
    return slot;
  }
  // A new one. (A file's slot, AdoptFile, may stand for a volume larger than the capacity: its
  // voxels are the file's pages, not counted here.)
  const uint64_t voxels = static_cast<uint64_t>(m.dims[0] * m.dims[1] * m.dims[2]);
  if (voxels > kMaxSlotRatio * capacity_) return nullptr;  // first: 2^60 voxels times 4 bytes would wrap
  if (voxels * ScalarSize(type) > kMaxSlotRatio * capacity_) return nullptr;
  uint64_t nblocks64 = 1;
  for (int a = 0; a < 3; ++a) nblocks64 *= static_cast<uint64_t>((m.dims[a] + m.block_side - 1) / m.block_side);
  const uint64_t bytes = nblocks64 * (sizeof(xdr::BlockHash) + 3 + 4) + voxels / 64 * 9 + voxels / 256 + 4096;
  if (bytes > capacity_) return nullptr;
  // A new slot, making room by dropping the least recently used (cells rendering from a dropped
  // slot keep it alive until they finish).
  MakeRoom(bytes, nullptr);
  auto slot = std::make_shared<Slot>();
  slot->type = type;
  std::copy(m.dims, m.dims + 3, slot->dims);
  std::copy(m.spacing, m.spacing + 3, slot->spacing);
  slot->side = m.block_side;
  for (int a = 0; a < 3; ++a) slot->grid[a] = (m.dims[a] + m.block_side - 1) / m.block_side;
  const size_t nblocks = static_cast<size_t>(slot->grid[0] * slot->grid[1] * slot->grid[2]);
  slot->voxels.resize(voxels * ScalarSize(type));  // zeros, untouched
  slot->bytes = bytes;
  slot->hash.resize(nblocks);
  slot->known.assign(nblocks, 0);
  slot->in_grid.assign(nblocks, 0);
  slot->block_grid = BlockGrid::Unknown(slot->brick());
  slot->gradients = GradientVolume::Direct(slot->brick());
  slot->last_use = ++clock_;
  used_ += bytes;
  slots_.push_back(slot);
  return slot;
}

namespace {

// Whether the query's volume can be used in place in `file`: the host's byte order, each value
// at a multiple of its size, the size the client saw.
bool UsableInPlace(const xdr::SourceQuery& q, const MappedFile* file) {
  const size_t vs = ScalarSize(static_cast<ScalarType>(q.scalar_type));
  const bool host_big = std::endian::native == std::endian::big;
  if ((q.source.big_endian != 0) != host_big && vs > 1) return false;
  return q.source.offset % vs == 0 && file && file->size() == q.source.size;
}

Brick FileBrick(const xdr::SourceQuery& q, const MappedFile& file) {
  Brick b;
  b.type = static_cast<ScalarType>(q.scalar_type);
  b.full_dims = b.dims = {q.dims[0], q.dims[1], q.dims[2]};
  b.spacing = {q.spacing[0], q.spacing[1], q.spacing[2]};
  b.data = file.data() + q.source.offset;
  return b;
}

}  // namespace

std::shared_ptr<const BlockGrid> VolumeStore::FileGrid(const xdr::SourceQuery& q, const MappedFile& file, int threads) {
  if (!UsableInPlace(q, &file)) return nullptr;
  // Slab by slab (each slab's grid blocks read one slice beyond it), each slab's pages given back
  // once read: the pass over a big file does not leave the server holding all of it, only the
  // blocks its cells go on to read. The same values as one Build of the whole.
  const Brick whole = FileBrick(q, file);
  constexpr int64_t B = BlockGrid::kBlock, kSlab = 16 * B;
  auto grid = std::make_shared<BlockGrid>();
  for (int a = 0; a < 3; ++a) grid->blocks[a] = (whole.dims[a] + B - 1) / B;
  const size_t row = static_cast<size_t>(grid->blocks[0] * grid->blocks[1]);
  grid->min.resize(row * static_cast<size_t>(grid->blocks[2]));
  grid->max.resize(grid->min.size());
  const uint64_t slice = static_cast<uint64_t>(whole.dims[0] * whole.dims[1]) * ScalarSize(whole.type);
  const int64_t nz = whole.dims[2];
  for (int64_t z0 = 0; z0 < nz; z0 += kSlab) {
    const int64_t z1 = std::min(nz, z0 + kSlab);
    Brick part = whole;
    part.dims[2] = part.full_dims[2] = std::min(nz, z1 + 1) - z0;
    part.data = static_cast<const uint8_t*>(whole.data) + static_cast<uint64_t>(z0) * slice;
    PopulateForRead(part.data, static_cast<size_t>(part.dims[2]) * slice);  // at once, not a fault per 64 KiB
    const auto slab = BlockGrid::Build(part, std::max(1, threads));
    const size_t from = static_cast<size_t>(z0 / B) * row, n = static_cast<size_t>((z1 - z0 + B - 1) / B) * row;
    std::copy(slab->min.begin(), slab->min.begin() + static_cast<std::ptrdiff_t>(n), grid->min.begin() + static_cast<std::ptrdiff_t>(from));
    std::copy(slab->max.begin(), slab->max.begin() + static_cast<std::ptrdiff_t>(n), grid->max.begin() + static_cast<std::ptrdiff_t>(from));
    file.Release(q.source.offset + static_cast<uint64_t>(z0) * slice, static_cast<uint64_t>(z1 - z0) * slice);
  }
  return grid;
}

VolumeStore::Adoption VolumeStore::AdoptFile(const xdr::SourceQuery& q, std::shared_ptr<const MappedFile> file,
                                             std::shared_ptr<const BlockGrid> built) {
  const ScalarType type = static_cast<ScalarType>(q.scalar_type);
  if (!UsableInPlace(q, file.get())) return Adoption::kNo;
  const uint8_t* base = file->data() + q.source.offset;
  int64_t grid[3];
  for (int a = 0; a < 3; ++a) grid[a] = (q.dims[a] + q.block_side - 1) / q.block_side;
  const size_t n = static_cast<size_t>(grid[0] * grid[1] * grid[2]);
  if (q.hashes.size() != n) return Adoption::kNo;
  // A slot of this volume already: this file's (held), or one made from sent blocks (replaced).
  auto same = slots_.end();
  for (auto it = slots_.begin(); it != slots_.end(); ++it) {
    Slot& old = **it;
    if (old.type != type || old.side != q.block_side || !std::equal(old.dims, old.dims + 3, q.dims) ||
        !std::equal(old.spacing, old.spacing + 3, q.spacing)) {
      continue;
    }
    bool other = false;
    for (size_t p = 0; p < n && !other; ++p) other = old.known[p] && old.hash[p] != q.hashes[p];
    if (other) continue;
    if (old.base == base && old.file == file) {
      old.last_use = ++clock_;
      return Adoption::kHeld;
    }
    same = it;
    break;
  }
  if (!built) return Adoption::kNeedsGrid;
  if (same != slots_.end()) {
    used_ -= (*same)->bytes;
    slots_.erase(same);
  }
  const uint64_t voxels = static_cast<uint64_t>(q.dims[0] * q.dims[1] * q.dims[2]);
  const uint64_t bytes = static_cast<uint64_t>(n) * (sizeof(xdr::BlockHash) + 3 + 4) + voxels / 64 * 9 + voxels / 256 + 4096;
  if (!MakeRoom(bytes, nullptr)) return Adoption::kNo;
  auto slot = std::make_shared<Slot>();
  slot->type = type;
  std::copy(q.dims, q.dims + 3, slot->dims);
  std::copy(q.spacing, q.spacing + 3, slot->spacing);
  slot->side = q.block_side;
  std::copy(grid, grid + 3, slot->grid);
  slot->file = std::move(file);
  slot->base = base;
  slot->bytes = bytes;
  slot->hash = q.hashes;
  slot->digest = BlockListDigest(q.hashes);
  slot->verified.assign(n, 0);
  slot->known.assign(n, 1);
  slot->in_grid.assign(n, 1);
  slot->clean = n;
  for (size_t p = 0; p < n; ++p) slot->where.emplace(q.hashes[p], p);
  slot->block_grid = std::move(built);
  slot->gradients = GradientVolume::Direct(slot->brick());
  // Its records take what --cache-mb leaves beside the slot's own tables (the whole budget).
  slot->bricked = GradientVolume::BrickedFor(slot->brick(), *slot->block_grid, capacity_ - std::min(capacity_, bytes));
  slot->last_use = ++clock_;
  used_ += bytes;
  slots_.push_back(std::move(slot));
  return Adoption::kHeld;
}

size_t VolumeStore::TrustHashes(const xdr::SourceQuery& q, const MappedFile& file, const std::vector<xdr::BlockHash>& hashes) {
  if (hashes.size() != q.hashes.size()) return 0;
  // Every slot of this file's volume (one per list of hashes a client named): a block is checked
  // when its slot's hash is the host's.
  const uint8_t* base = file.data() + q.source.offset;
  for (auto& slot : slots_) {
    if (slot->base != base || slot->file.get() != &file || slot->hash.size() != hashes.size() ||
        slot->type != static_cast<ScalarType>(q.scalar_type) || slot->side != q.block_side ||
        !std::equal(slot->dims, slot->dims + 3, q.dims)) {
      continue;
    }
    for (size_t p = 0; p < hashes.size(); ++p) {
      if (slot->hash[p] == hashes[p]) slot->verified[p] = 1;
    }
  }
  size_t n = 0;
  for (size_t p = 0; p < hashes.size(); ++p) n += q.hashes[p] == hashes[p] ? 1 : 0;
  return n;
}

// The voxels of cache block p of a slot, x fastest.
static std::vector<uint8_t> SlotBlock(const VolumeStore::Slot& slot, size_t p) {
  VoxelView view{slot.type, {slot.dims[0], slot.dims[1], slot.dims[2]}, {slot.spacing[0], slot.spacing[1], slot.spacing[2]},
                 slot.data(), false};
  const auto at = BlockCoords(slot.grid, p);
  return ExtractBlock(view, slot.side, at[0], at[1], at[2]);
}

static bool FileBlockMatches(const VolumeStore::Slot& slot, size_t p) {
  const auto block = SlotBlock(slot, p);
  const auto at = BlockCoords(slot.grid, p);
  const auto ext = xdr::BlockExtent(slot.dims, slot.side, static_cast<uint32_t>(at[0]), static_cast<uint32_t>(at[1]),
                                    static_cast<uint32_t>(at[2]));
  return HashBlock(slot.type, ext, block.data(), block.size()) == slot.hash[p];
}

// The file-backed pages this process has mapped (/proc/self/statm's third field), in bytes.
static uint64_t ResidentFileBytes() {
  FILE* f = std::fopen("/proc/self/statm", "r");
  if (!f) return 0;
  unsigned long long size = 0, resident = 0, shared = 0;
  const int n = std::fscanf(f, "%llu %llu %llu", &size, &resident, &shared);
  std::fclose(f);
  return n == 3 ? shared * static_cast<uint64_t>(::sysconf(_SC_PAGESIZE)) : 0;
}

// After a cell cast from a file's slot: when this process has more file pages mapped than a
// third of the volume, the volume's are all given back, and the next cells fault in again what
// their rays read. The kernel maps whole page-cache folios around each voxel read (a file
// written just before comes in folios of up to 2 MB), so what a server maps can exceed what its
// rays touch many times over; this bounds it. Safe while other cells read (they fault back in).
static void TrimFilePages(const VolumeStore::Slot& slot, uint64_t keep = 0) {
  const uint64_t bytes = static_cast<uint64_t>(slot.dims[0] * slot.dims[1] * slot.dims[2]) * ScalarSize(slot.type);
  if (ResidentFileBytes() <= (keep ? keep : bytes / 3)) return;
  slot.file->Release(static_cast<uint64_t>(slot.base - slot.file->data()), bytes);
}

// The voxel boxes of a request's blocks: where its rays sample.
static std::vector<Renderer::VoxelBox> BlockBoxes(const xdr::CellRequest& m) {
  std::vector<Renderer::VoxelBox> boxes;
  boxes.reserve(m.blocks.size());
  const int64_t side = m.block_side;
  for (const auto& b : m.blocks) {
    const int64_t at[3] = {b.bx * side, b.by * side, b.bz * side};
    Renderer::VoxelBox box;
    for (int a = 0; a < 3; ++a) box.lo[a] = at[a], box.hi[a] = std::min(at[a] + side, m.dims[a]);
    boxes.push_back(box);
  }
  return boxes;
}

// Whether the cache blocks `row` of a file's slot (one row of blocks along x: the same by and bz,
// ascending) hold the voxels their hashes name. Read with pread, a slice's rows of the block row
// at a time, so that checking a cell's blocks (its whole footprint, empty space included) maps
// none of the file into this process: a server's memory stays what it renders. A row wider than
// 8 MiB a slice is read through the mapping instead (*mapped set).
static bool FileRowMatches(const VolumeStore::Slot& slot, const std::vector<size_t>& row, bool* mapped) {
  const size_t vs = ScalarSize(slot.type);
  const auto at = BlockCoords(slot.grid, row.front());
  const int64_t y0 = at[1] * slot.side, y1 = std::min<int64_t>(slot.dims[1], y0 + slot.side);
  const int64_t z0 = at[2] * slot.side, z1 = std::min<int64_t>(slot.dims[2], z0 + slot.side);
  const uint64_t line = static_cast<uint64_t>(slot.dims[0]) * vs, rows = static_cast<uint64_t>(y1 - y0) * line;
  if (rows > (uint64_t{8} << 20)) {
    *mapped = true;
    for (size_t p : row) {
      if (!FileBlockMatches(slot, p)) return false;
    }
    return true;
  }
  std::vector<uint8_t> slab(static_cast<size_t>(rows) * static_cast<size_t>(z1 - z0));
  const uint64_t base = static_cast<uint64_t>(slot.base - slot.file->data());
  const uint64_t slice = static_cast<uint64_t>(slot.dims[1]) * line;
  for (int64_t z = z0; z < z1; ++z) {
    const uint64_t from = base + static_cast<uint64_t>(z) * slice + static_cast<uint64_t>(y0) * line;
    if (!slot.file->ReadAt(from, slab.data() + static_cast<size_t>(z - z0) * rows, rows)) return false;
  }
  std::vector<uint8_t> block;
  for (size_t p : row) {
    const auto c = BlockCoords(slot.grid, p);
    const auto ext = xdr::BlockExtent(slot.dims, slot.side, static_cast<uint32_t>(c[0]), static_cast<uint32_t>(c[1]),
                                      static_cast<uint32_t>(c[2]));
    const size_t width = static_cast<size_t>(ext[0]) * vs;
    block.resize(width * static_cast<size_t>(ext[1] * ext[2]));
    size_t k = 0;
    for (int64_t z = 0; z < ext[2]; ++z) {
      for (int64_t y = 0; y < ext[1]; ++y, k += width) {
        std::memcpy(&block[k], &slab[static_cast<size_t>(z) * rows + static_cast<size_t>(y) * line + static_cast<size_t>(c[0] * slot.side) * vs],
                    width);
      }
    }
    if (HashBlock(slot.type, ext, block.data(), block.size()) != slot.hash[p]) return false;
  }
  return true;
}

bool VolumeStore::VerifyFileBlocks(Slot* slot, const xdr::CellRequest& m, int threads) {
  if (!slot->base) return true;
  std::vector<size_t> todo;
  for (const auto& b : m.blocks) {
    const size_t p = slot->at(b.bx, b.by, b.bz);
    if (!slot->verified[p] && slot->hash[p] == b.hash) todo.push_back(p);
  }
  std::sort(todo.begin(), todo.end());
  todo.erase(std::unique(todo.begin(), todo.end()), todo.end());
  // Rows of blocks along x (index order is x fastest), each read and checked on one thread.
  std::vector<std::vector<size_t>> rows;
  for (size_t p : todo) {
    if (rows.empty() || p / static_cast<size_t>(slot->grid[0]) != rows.back().front() / static_cast<size_t>(slot->grid[0])) {
      rows.emplace_back();
    }
    rows.back().push_back(p);
  }
  std::atomic<bool> same{true}, mapped{false};
  ParallelFor(std::max(1, threads), static_cast<int64_t>(rows.size()), [&](int64_t i) {
    bool m = false;
    if (same.load(std::memory_order_relaxed) && !FileRowMatches(*slot, rows[static_cast<size_t>(i)], &m)) same = false;
    if (m) mapped = true;
  });
  if (same) {
    for (size_t p : todo) slot->verified[p] = 1;
    // Rows read through the mapping made their pages resident; the cells fault back in only
    // those their rays reach (empty space is leapt over), so a server holds what it renders.
    if (!todo.empty() && mapped) {
      const uint64_t slice = static_cast<uint64_t>(slot->dims[0] * slot->dims[1]) * ScalarSize(slot->type);
      const int64_t z0 = BlockCoords(slot->grid, todo.front())[2] * slot->side;
      const int64_t z1 = std::min<int64_t>(slot->dims[2], (BlockCoords(slot->grid, todo.back())[2] + 1) * slot->side);
      const uint64_t at = static_cast<uint64_t>(slot->base - slot->file->data());
      slot->file->Release(at + static_cast<uint64_t>(z0) * slice, static_cast<uint64_t>(z1 - z0) * slice);
    }
    return true;
  }
  for (auto it = slots_.begin(); it != slots_.end(); ++it) {
    if (it->get() != slot) continue;
    used_ -= slot->bytes;
    slots_.erase(it);  // cells in flight keep it alive; none read a block that differs
    break;
  }
  return false;
}

void VolumeStore::DropChanged() {
  for (auto it = slots_.begin(); it != slots_.end();) {
    if ((*it)->file && (*it)->file->Changed()) {
      used_ -= (*it)->bytes;
      it = slots_.erase(it);
    } else {
      ++it;
    }
  }
}

bool VolumeStore::IsFile(const Slot& slot) { return slot.base != nullptr; }

Status VolumeStore::NameByPlace(xdr::CellRequest* m) {
  const ScalarType type = static_cast<ScalarType>(m->scalar_type);
  for (const auto& slot : slots_) {
    if (!IsFile(*slot) || slot->digest != m->volume || slot->type != type || slot->side != m->block_side ||
        !std::equal(slot->dims, slot->dims + 3, m->dims) || !std::equal(slot->spacing, slot->spacing + 3, m->spacing)) {
      continue;
    }
    m->blocks = PlacedBlocks(*m, slot->hash, slot->grid);
    m->runs.clear();
    m->mode = 2;  // blocks named as held, of the file the request names
    return Status::Ok();
  }
  return NotFound("this server holds no file's volume of that list of block hashes (given up, or the file changed); "
                  "name the cell's blocks by hash");
}

std::shared_ptr<const BlockGrid> VolumeStore::Admit(Slot* slot, const xdr::CellRequest& m,
                                                    const std::vector<BlockData>& data) {
  const size_t vs = ScalarSize(slot->type);
  const Brick brick = slot->brick();
  const int64_t side = slot->side;
  const auto box_of = [&](size_t p, Dims* lo, Dims* hi) {
    const auto [bx, by, bz] = BlockCoords(slot->grid, p);
    *lo = {bx * side, by * side, bz * side};
    *hi = {std::min(lo->at(0) + side, m.dims[0]), std::min(lo->at(1) + side, m.dims[1]), std::min(lo->at(2) + side, m.dims[2])};
  };
  size_t added = 0;
  for (size_t k = 0; k < m.blocks.size() && !slot->base; ++k) {  // a file's slot knows every block
    const xdr::WireBlock& b = m.blocks[k];
    const size_t p = slot->at(b.bx, b.by, b.bz);
    if (slot->known[p]) continue;
    const auto ext = xdr::BlockExtent(m.dims, m.block_side, b.bx, b.by, b.bz);
    const size_t row = static_cast<size_t>(ext[0]) * vs;
    // PrepareCell hands over only blocks of this position's shape; never copy past one that is not.
    if (!data[k] || data[k]->size() != row * static_cast<size_t>(ext[1] * ext[2])) continue;
    // Its voxels, counted now; a block for which there is no room (even with the other slots
    // dropped) stays out: cells that need it are cast from a brick of their own.
    const uint64_t cost = data[k]->size();
    if (!MakeRoom(cost, slot)) continue;
    slot->bytes += cost;
    used_ += cost;
    const uint8_t* src = data[k]->data();
    // Slice by slice: the pages the slice's rows of the block touch made resident in one call
    // (they are the slot's own, part pages included), then the rows copied. A fault a page was
    // 256 a 32^3 block of u16 on a 512-wide volume: a fresh server's frame 0 of the skull took
    // 25 200 faults and 563 ms of CPU, and takes 10 200 and 529 ms.
    const size_t page = 4096, pitch = static_cast<size_t>(m.dims[0]) * vs;
    const size_t span = static_cast<size_t>(ext[1] - 1) * pitch + row;
    const uintptr_t begin = reinterpret_cast<uintptr_t>(slot->voxels.data()), end = begin + slot->voxels.size();
    for (int64_t z = 0; z < ext[2]; ++z) {
      const size_t dst = ((static_cast<size_t>(b.bz * m.block_side + z) * m.dims[1] + b.by * m.block_side) * m.dims[0] +
                          static_cast<size_t>(b.bx) * m.block_side) * vs;
      const uintptr_t lo = std::max(begin, (begin + dst) / page * page);
      const uintptr_t hi = std::min(end, (begin + dst + span + page - 1) / page * page);
      if (hi > lo) PopulateForWrite(reinterpret_cast<void*>(lo), hi - lo);
      for (int64_t y = 0; y < ext[1]; ++y) {
        std::memcpy(&slot->voxels[dst + static_cast<size_t>(y) * pitch], src, row);
        src += row;
      }
    }
    slot->known[p] = 1;
    slot->hash[p] = b.hash;
    slot->where.emplace(b.hash, p);
    slot->dirty.push_back(p);
    ++added;
  }
  // The grid (what empty space is skipped) is refreshed when this request's new blocks reach a
  // sixty-fourth of those already in it (a volume arriving: frame 0, whose cells then skip what
  // the local renderer skips), or the new blocks
  // since the last refresh an eighth, or a sixty-fourth once a request brings nothing new (the
  // volume has settled). Each refresh is a copy of the grid and a new classification for the
  // cells after it (for a big volume, tens of milliseconds), so not for every few blocks at the
  // edge of a turning view. Until then the new blocks' grid entries span the whole range: never
  // skipped — exact, only slower there.
  const size_t dirty = slot->dirty.size();
  const bool due = dirty > 0 && (64 * added >= slot->clean || 8 * dirty >= std::max<size_t>(64, slot->clean) ||
                                 (added == 0 && 64 * dirty >= slot->clean));
  if (due) {
    auto grid = std::make_shared<BlockGrid>(*slot->block_grid);
    auto known = [&](const Dims& first, const Dims& last) {
      for (int64_t bz = first[2] / side; bz <= last[2] / side; ++bz)
        for (int64_t by = first[1] / side; by <= last[1] / side; ++by)
          for (int64_t bx = first[0] / side; bx <= last[0] / side; ++bx) {
            if (!slot->known[slot->at(bx, by, bz)]) return false;
          }
      return true;
    };
    for (size_t p : slot->dirty) {
      Dims lo, hi;
      box_of(p, &lo, &hi);
      grid->Refresh(brick, lo, hi, known);
    }
    slot->clean += slot->dirty.size();
    for (size_t p : slot->dirty) slot->in_grid[p] = 1;
    slot->dirty.clear();
    slot->block_grid = std::move(grid);
  }
  return slot->block_grid;
}

bool VolumeStore::HoldsHash(const xdr::BlockHash& hash) const {
  return std::any_of(slots_.begin(), slots_.end(), [&](const auto& slot) { return slot->where.count(hash) != 0; });
}

Result<BlockData> VolumeStore::Copy(const xdr::BlockHash& hash, const BlockShape& shape, const Slot* first) const {
  const Slot* holder = nullptr;
  size_t p = 0;
  auto look = [&](const Slot* slot) {
    auto it = slot->where.find(hash);
    if (it == slot->where.end()) return false;
    holder = slot, p = it->second;
    return true;
  };
  if (!(first && look(first))) {
    for (const auto& slot : slots_) {
      if (look(slot.get())) break;
    }
  }
  if (!holder) return BlockData();
  // A file's block not yet checked is served only when it matches (else: not held here).
  if (holder->base && !holder->verified[p] && !FileBlockMatches(*holder, p)) return BlockData();
  const auto [bx, by, bz] = BlockCoords(holder->grid, p);
  const int64_t side = holder->side;
  const int64_t lo[3] = {bx * side, by * side, bz * side};
  BlockShape held{holder->type, {}};
  for (int a = 0; a < 3; ++a) held.extent[a] = std::min(lo[a] + side, holder->dims[a]) - lo[a];
  if (!(held == shape)) {
    return OtherShape("a held block", held, shape);
  }
  const size_t vs = ScalarSize(holder->type);
  const size_t row = static_cast<size_t>(held.extent[0]) * vs;
  auto out = std::make_shared<std::vector<uint8_t>>(shape.bytes());
  uint8_t* dst = out->data();
  for (int64_t z = 0; z < held.extent[2]; ++z)
    for (int64_t y = 0; y < held.extent[1]; ++y) {
      const size_t src = ((static_cast<size_t>(lo[2] + z) * holder->dims[1] + lo[1] + y) * holder->dims[0] + lo[0]) * vs;
      std::memcpy(dst, holder->data() + src, row);
      dst += row;
    }
  return BlockData(std::move(out));
}

namespace {

// Modes 1 and 2: decodes and verifies the inline blocks (caching them), finds the referenced ones
// in the request's slot or the cache, by hash and shape, reads those of the source file it lacks
// (mode 2) and verifies them, and admits them all into the slot.
Status GatherBlocks(xdr::CellRequest* request, BlockCache* cache, VolumeStore* volumes, SourceFiles* sources,
                    int threads, bool checked_files, PreparedCell* p) {
  const ScalarType type = static_cast<ScalarType>(request->scalar_type);
  size_t missing = 0;
  p->blocks.resize(request->blocks.size());
  std::vector<char> fresh(request->blocks.size(), 0);  // decoded or read by this request
  std::shared_ptr<const MappedFile> source;            // mode 2, once a block must be read
  // A file whose voxels may have changed since it was mapped (checked_files: done for this request).
  if (volumes && !checked_files) volumes->DropChanged();
  if (volumes) p->slot = volumes->Find(*request);
  if (p->slot && VolumeStore::IsFile(*p->slot) && !volumes->VerifyFileBlocks(p->slot.get(), *request, threads)) {
    // The file differs from the client's copy: its slot is gone. Blocks sent with this request
    // go into a slot of their own; a request that would read them from the file cannot.
    if (request->mode == 2) {
      return Unavailable(Quote(request->source.path, 200) +
                         ": a block differs here from the client's copy of the file (another version of it?); the "
                         "client sends the blocks");
    }
    p->slot = volumes->Find(*request);
  }
  // The first block that cannot be used ends the loop; the blocks verified before it are kept
  // all the same (the client counts them as held).
  Status failed = Status::Ok();
  // This request's blocks with data so far, by hash: equal blocks at other places of the same
  // request are named without it (a volume's many all-air blocks). Without a slot the cache
  // already holds them (and must see the reference, to evict as the client's picture does).
  std::unordered_map<xdr::BlockHash, size_t, BlockHashOf> sent_here;
  for (size_t k = 0; k < request->blocks.size() && failed.ok(); ++k) {
    xdr::WireBlock& b = request->blocks[k];
    const BlockShape shape = ShapeOf(*request, b);
    if (b.has_data != 1) {
      if (p->slot && VolumeStore::Holds(*p->slot, b)) {
        ++p->blocks_cached;  // already in the assembled volume
        continue;
      }
      if (auto it = sent_here.find(b.hash); it != sent_here.end()) {
        if (!(ShapeOf(*request, request->blocks[it->second]) == shape)) {
          failed = InvalidArgument("cell.blocks: " + BlockName(b) + ": " +
                                   OtherShape("a block of this request", ShapeOf(*request, request->blocks[it->second]),
                                              shape).message());
          continue;
        }
        p->blocks[k] = p->blocks[it->second];
        ++p->blocks_cached;
        continue;
      }
      if (cache) {
        auto cached = cache->Get(b.hash, shape);
        if (!cached.ok()) {
          failed = InvalidArgument("cell.blocks: " + BlockName(b) + ": " + cached.status().message());
          continue;
        }
        p->blocks[k] = std::move(cached.value());
      }
      if (!p->blocks[k] && volumes) {
        // The same voxels elsewhere in an assembled volume (the cache keeps no copy of those).
        auto copied = volumes->Copy(b.hash, shape, p->slot.get());
        if (!copied.ok()) {
          failed = InvalidArgument("cell.blocks: " + BlockName(b) + ": " + copied.status().message());
          continue;
        }
        p->blocks[k] = std::move(copied.value());
      }
      if (p->blocks[k]) {
        ++p->blocks_cached;
        continue;
      }
      if (b.has_data == 0) {
        ++missing;
        continue;
      }
      // Not held here: read it from the file the client named, if this server sees it.
      if (!source) {
        auto opened = sources ? sources->Open(request->source)
                              : Result<std::shared_ptr<const MappedFile>>(Unavailable(
                                    "this server reads no files; the client sends the blocks"));
        if (!opened.ok()) {
          failed = opened.status();
          continue;
        }
        source = std::move(opened.value());
      }
      auto read = std::make_shared<const std::vector<uint8_t>>(
          ReadSourceBlock(source->data() + request->source.offset, *request, b));
      if (HashBlock(type, shape.extent, read->data(), read->size()) != b.hash) {
        failed = Unavailable(Quote(request->source.path, 200) + ": " + BlockName(b) +
                             " differs here from the client's copy of the file (another version of it?); the client "
                             "sends the blocks");
        continue;
      }
      p->blocks[k] = std::move(read);
      fresh[k] = 1;
      if (p->slot) sent_here.emplace(b.hash, k);
      if (cache && !p->slot) cache->Put(b.hash, shape, p->blocks[k]);
      ++p->blocks_read;
      continue;
    }
    auto raw = DecodeVoxels(*request, b.data, b.raw_size, "cell.blocks.data");
    if (!raw.ok()) {
      failed = raw.status();
      continue;
    }
    if (raw->size() != shape.bytes() || HashBlock(type, shape.extent, raw->data(), raw->size()) != b.hash) {
      failed = Corrupt("cell.blocks: " + BlockName(b) + " does not match its SHA-256; the data was damaged on the way");
      continue;
    }
    p->blocks[k] = std::make_shared<const std::vector<uint8_t>>(std::move(raw.value()));
    fresh[k] = 1;
    if (p->slot) sent_here.emplace(b.hash, k);
    // Without an assembled volume, cached at once, in message order: the client's picture of the
    // cache evicts in the same order (renderd/protocol.h's BlockLru).
    if (cache && !p->slot) cache->Put(b.hash, shape, p->blocks[k]);
    ++p->blocks_received;
    std::vector<uint8_t>().swap(b.data);
  }
  // With one, the blocks go into the request's assembled volume when it has room, else into the
  // cache: one copy per block. A cached block the volume took leaves the cache.
  if (p->slot) p->grid = volumes->Admit(p->slot.get(), *request, p->blocks);
  if (cache && p->slot) {
    for (size_t k = 0; k < request->blocks.size(); ++k) {
      const xdr::WireBlock& b = request->blocks[k];
      if (!p->blocks[k]) continue;
      if (VolumeStore::Holds(*p->slot, b)) cache->Erase(b.hash);
      else if (fresh[k]) cache->Put(b.hash, ShapeOf(*request, b), p->blocks[k]);
    }
  }
  // The cache keeps what the assembled volumes leave of the budget (--cache-mb is the whole).
  const auto share_budget = [&] {
    if (cache && volumes) cache->Limit(volumes->capacity() - std::min(volumes->capacity(), volumes->used()));
  };
  if (!failed.ok()) {
    share_budget();
    return failed;
  }
  if (missing > 0) {
    share_budget();
    return NotFound(std::to_string(missing) + " of the cell's " + std::to_string(request->blocks.size()) +
                    " volume blocks are not in this server's cache; send them");
  }
  if (p->slot) {
    // Every block of the cell is in the slot: render from the whole volume.
    p->whole = std::all_of(request->blocks.begin(), request->blocks.end(),
                           [&](const xdr::WireBlock& b) { return VolumeStore::Holds(*p->slot, b); });
    p->gradients = p->slot->gradients;
    if (p->whole) p->blocks.clear();
  }
  share_budget();
  return Status::Ok();
}

}  // namespace

Result<PreparedCell> PrepareCell(xdr::CellRequest request, BlockCache* cache, uint64_t max_brick_bytes,
                                 VolumeStore* volumes, SourceFiles* sources, int threads) {
  auto settings = SettingsFromWire(request);
  if (!settings.ok()) return settings.status();
  const bool by_place = request.mode == 3;
  if (by_place) {
    if (!volumes) return NotFound("this server keeps no volumes; name the cell's blocks by hash");
    volumes->DropChanged();  // (not a changed file's volume)
    SHASTRA_RETURN_IF_ERROR(volumes->NameByPlace(&request));
  }
  if (request.mode != 0) SHASTRA_RETURN_IF_ERROR(CheckBlocks(request, max_brick_bytes));
  auto brick_bytes = CheckBrick(request, max_brick_bytes);
  if (!brick_bytes.ok()) return brick_bytes.status();
  return WithinMemory<PreparedCell>(request, brick_bytes.value(), [&]() -> Result<PreparedCell> {
    PreparedCell p;
    p.settings = std::move(settings.value());
    p.brick_bytes = brick_bytes.value();
    if (request.mode != 0) SHASTRA_RETURN_IF_ERROR(GatherBlocks(&request, cache, volumes, sources, threads, by_place, &p));
    p.request = std::move(request);
    return p;
  });
}

namespace {

Result<xdr::CellResult> AssembleAndCast(const PreparedCell& p, int threads, CastNote* note) {
  const xdr::CellRequest& m = p.request;
  const ScalarType type = static_cast<ScalarType>(m.scalar_type);
  const size_t vs = ScalarSize(type);
  Brick brick;
  brick.type = type;
  brick.full_dims = {m.dims[0], m.dims[1], m.dims[2]};
  brick.spacing = {m.spacing[0], m.spacing[1], m.spacing[2]};
  std::vector<uint8_t> box;
  auto alloc = [&](const Dims& offset, const Dims& dims) {
    brick.offset = offset;
    brick.dims = dims;
    box.assign(static_cast<size_t>(dims[0] * dims[1] * dims[2]) * vs, 0);
  };
  if (p.slot && p.whole) {
    // The assembled volume: no copy, its grid, and the classification of the slot's last cell
    // when the transfer function and grid are the same.
    std::shared_ptr<const Renderer> previous;
    {
      std::lock_guard<std::mutex> lock(p.slot->mu);
      previous = p.slot->last;
    }
    // From records by brick when the slot keeps them and the store has room for this cell's (made
    // now: they read the file's pages, given back as they go, and the cast reads none), else
    // from the voxels.
    const bool by_brick = p.slot->bricked && p.settings.sampler == Sampler::kTrilinear && p.settings.empty_space_skipping;
    auto renderer = Renderer::Create(p.slot->brick(), p.settings, p.grid, previous.get(), by_brick ? p.slot->bricked : p.gradients);
    if (!renderer.ok()) return renderer.status();
    // The cell's ticket of the slot's records: bricks it reads are not given up for another
    // cell's room until its cast is done.
    BrickedRecords* store = by_brick ? p.slot->bricked->bricked() : nullptr;
    struct Ticket {
      BrickedRecords* store;
      uint64_t id;
      ~Ticket() {
        if (store) store->End(id);
      }
    } ticket{store, store ? store->Begin() : 0};
    bool read_file = !by_brick;  // whether this cell may have mapped the file's pages
    if (by_brick) {
      const uint64_t made = store->made(), given_up = store->given_up();
      const Rect rays{m.x, m.y, m.w, m.h};
      const bool room = renderer.value()->PrepareRecords(BlockBoxes(m), [&] { TrimFilePages(*p.slot, 32u << 20); }, 1,
                                                         &rays, ticket.id);
      if (p.slot->file && store->made() != made) TrimFilePages(*p.slot, 1);
      if (note) note->by_brick = room, note->given_up = store->given_up() - given_up;
      read_file = !room;
      if (!room) {
        renderer = Renderer::Create(p.slot->brick(), p.settings, p.grid, previous.get(), p.gradients);
        if (!renderer.ok()) return renderer.status();
      }
    }
    std::shared_ptr<const Renderer> r(std::move(renderer.value()));
    {
      std::lock_guard<std::mutex> lock(p.slot->mu);
      p.slot->last = r;
    }
    auto cast = CastCell(*r, m, threads);
    // (A cast from records by brick reads none of the file's pages; one the records had no room
    // for keeps no more of them than a cell making records may: it is the exception there.)
    if (p.slot->file && read_file) TrimFilePages(*p.slot, by_brick ? (32u << 20) : 0);
    return cast;
  }
  if (m.mode != 0) {
    // Copy each block's part inside the box; box voxels no block covers are never read.
    alloc({m.box[0], m.box[1], m.box[2]}, {m.box[3] - m.box[0], m.box[4] - m.box[1], m.box[5] - m.box[2]});
    const int64_t side = m.block_side;
    for (size_t k = 0; k < m.blocks.size(); ++k) {
      const xdr::WireBlock& b = m.blocks[k];
      const auto ext = xdr::BlockExtent(m.dims, m.block_side, b.bx, b.by, b.bz);
      const int64_t org[3] = {b.bx * side, b.by * side, b.bz * side};
      int64_t lo[3], hi[3];
      bool empty = false;
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::max(org[a], m.box[a]);
        hi[a] = std::min(org[a] + ext[a], m.box[a + 3]);
        empty = empty || lo[a] >= hi[a];
      }
      if (empty) continue;
      // From the block's own bytes, or (already in a slot, which never rewrites a known block)
      // from the assembled volume.
      const uint8_t* data = p.blocks[k] ? p.blocks[k]->data() : p.slot->data();
      const size_t n = static_cast<size_t>(hi[0] - lo[0]) * vs;
      for (int64_t z = lo[2]; z < hi[2]; ++z) {
        for (int64_t y = lo[1]; y < hi[1]; ++y) {
          const size_t src = p.blocks[k] ? (((z - org[2]) * ext[1] + (y - org[1])) * ext[0] + (lo[0] - org[0])) * vs
                                         : ((z * m.dims[1] + y) * m.dims[0] + lo[0]) * vs;
          const size_t dst = (((z - m.box[2]) * brick.dims[1] + (y - m.box[1])) * brick.dims[0] + (lo[0] - m.box[0])) * vs;
          std::memcpy(&box[dst], data + src, n);
        }
      }
    }
  } else {
    auto raw = DecodeVoxels(m, m.data, m.raw_size, "cell.data");
    if (!raw.ok()) return raw.status();
    // Assemble the slice rectangles into their bounding box; the rest stays zero and is never read.
    const CellFootprint fp = FootprintOf(m);
    if (fp.voxels() == 0) {
      // Nothing of the volume is in this cell's frustum: every ray misses. A one-voxel brick keeps
      // the renderer's contract; it is never read.
      alloc({0, 0, 0}, {1, 1, 1});
    } else {
      alloc(fp.box_offset(), fp.box_dims());
      size_t at = 0;
      for (int64_t k = fp.z0; k < fp.z1; ++k) {
        const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
        if (r.empty()) continue;  // carries no voxels, and may lie outside the box (found by renderd_fuzz)
        for (int64_t y = r.y0; y < r.y1; ++y) {
          const size_t n = static_cast<size_t>(r.x1 - r.x0) * vs;
          const size_t dst = (((k - brick.offset[2]) * brick.dims[1] + (y - brick.offset[1])) * brick.dims[0] +
                              (r.x0 - brick.offset[0])) * vs;
          std::memcpy(&box[dst], &raw.value()[at], n);
          at += n;
        }
      }
    }
  }
  brick.data = box.data();
  // Trilinear sampling reads the box's voxels and their differences as it goes: no records.
  auto renderer = Renderer::Create(brick, p.settings, nullptr, nullptr,
                                   p.settings.sampler == Sampler::kTrilinear ? GradientVolume::Direct(brick) : nullptr);
  if (!renderer.ok()) return renderer.status();
  return CastCell(*renderer.value(), m, threads);
}

}  // namespace

Result<xdr::CellResult> RenderPreparedCell(const PreparedCell& p, int threads, CastNote* note) {
  return WithinMemory<xdr::CellResult>(p.request, p.brick_bytes, [&] { return AssembleAndCast(p, threads, note); });
}

Result<xdr::CellResult> RenderCellRequest(const xdr::CellRequest& request, int threads) {
  auto prepared = PrepareCell(request, nullptr, 0);
  if (!prepared.ok()) return prepared.status();
  return RenderPreparedCell(prepared.value(), threads);
}

}  // namespace shastra
