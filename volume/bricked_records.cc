// BrickedRecords (volume/bricked_records.h): records made by brick, in one reserved pool.
#include "volume/bricked_records.h"

#include <sys/mman.h>

#include <algorithm>
#include <type_traits>

#include "base/parallel.h"
#include "base/populate.h"
#include "volume/record_fill_inl.h"
#include "volume/render.h"

namespace shastra {

namespace {

constexpr int kS = BrickedRecords::kSide, kR = BrickedRecords::kStore;

// The records of brick (kx, ky, kz): record (i, j, k) is the flat record of voxel
// (min(8 kx + i, nx - 1), ...): value, then v(x+1) - v(x-1) per axis with the neighbours clamped
// into the volume, exactly as GradientVolume::Build's FillRecords takes them.
template <typename T, typename S>
void FillBrick(const Brick& b, int64_t kx, int64_t ky, int64_t kz, S* out) {
  const T* d = static_cast<const T*>(b.data);
  const int64_t nx = b.dims[0], ny = b.dims[1], nz = b.dims[2];
  if (kx * kS >= 1 && ky * kS >= 1 && kz * kS >= 1 && kx * kS + kR < nx && ky * kS + kR < ny && kz * kS + kR < nz) {
    // Inside, neighbours and all: no clamps (the same values).
    const int64_t sy = nx, sz = nx * ny;
    for (int k = 0; k < kR; ++k)
      for (int j = 0; j < kR; ++j) {
        const T* p = d + (kz * kS + k) * sz + (ky * kS + j) * sy + kx * kS;
        S* q = out + 4 * ((k * kR + j) * kR);
        for (int i = 0; i < kR; ++i, q += 4) PutRecord(q, p, i, i - 1, i + 1, p - sy, p + sy, p - sz, p + sz);
      }
    return;
  }
  int64_t xs[kR], xm[kR], xp[kR];
  for (int i = 0; i < kR; ++i) {
    xs[i] = std::min(kx * kS + i, nx - 1);
    xm[i] = std::max<int64_t>(xs[i] - 1, 0), xp[i] = std::min(xs[i] + 1, nx - 1);
  }
  for (int k = 0; k < kR; ++k) {
    const int64_t z = std::min(kz * kS + k, nz - 1);
    for (int j = 0; j < kR; ++j) {
      const NeighbourRows<T> n = RowsAt(d, nx, ny, nz, std::min(ky * kS + j, ny - 1), z);
      S* q = out + 4 * ((k * kR + j) * kR);
      for (int i = 0; i < kR; ++i, q += 4) PutRecord(q, n.row, xs[i], xm[i], xp[i], n.ym, n.yp, n.zm, n.zp);
    }
  }
}

template <typename S>
void FillAnyBrick(const Brick& b, int64_t kx, int64_t ky, int64_t kz, S* out) {
  switch (b.type) {
    case ScalarType::kU8: FillBrick<uint8_t, S>(b, kx, ky, kz, out); break;
    case ScalarType::kU16: FillBrick<uint16_t, S>(b, kx, ky, kz, out); break;
    case ScalarType::kI16: FillBrick<int16_t, S>(b, kx, ky, kz, out); break;
    case ScalarType::kF32: FillBrick<float, S>(b, kx, ky, kz, out); break;
  }
}

}  // namespace

BrickedRecords::BrickedRecords(const Dims& dims, bool compact, uint64_t max_bytes) : dims_(dims), compact_(compact) {
  for (int a = 0; a < 3; ++a) bricks_[a] = std::max<int64_t>(1, (dims[a] + kS - 1) / kS);
  brick_bytes_ = int64_t{kR} * kR * kR * 4 * (compact ? 2 : 4);
  // Offsets are int32 bytes: the pool ends below 2 GiB, less a brick's reach.
  const uint64_t cap = (uint64_t{1} << 31) - 4 * static_cast<uint64_t>(brick_bytes_);
  capacity_ = std::min(max_bytes, cap) / static_cast<uint64_t>(brick_bytes_) * static_cast<uint64_t>(brick_bytes_);
  if (capacity_ >= static_cast<uint64_t>(brick_bytes_)) {
    void* p = ::mmap(nullptr, capacity_, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_NORESERVE, -1, 0);
    if (p != MAP_FAILED) pool_ = static_cast<char*>(p);
  }
  if (!pool_) capacity_ = 0;
  table_.assign(static_cast<size_t>(bricks_[0] * bricks_[1] * bricks_[2]), kNone);
}

BrickedRecords::~BrickedRecords() {
  if (pool_) ::munmap(pool_, capacity_);
}

uint64_t BrickedRecords::made() const {
  std::lock_guard<std::mutex> lock(mu_);
  return made_;
}

uint64_t BrickedRecords::bytes() const {
  std::lock_guard<std::mutex> lock(mu_);
  return used_ - free_.size() * static_cast<uint64_t>(brick_bytes_);
}

uint64_t BrickedRecords::given_up() const {
  std::lock_guard<std::mutex> lock(mu_);
  return given_up_;
}

uint64_t BrickedRecords::Begin() {
  std::lock_guard<std::mutex> lock(mu_);
  held_.emplace_back(next_ticket_, false);
  return next_ticket_++;
}

bool BrickedRecords::MustStamp() const {
  std::lock_guard<std::mutex> lock(mu_);
  return pressure_;
}

void BrickedRecords::End(uint64_t ticket) {
  std::lock_guard<std::mutex> lock(mu_);
  const auto it = std::find_if(held_.begin(), held_.end(), [&](const auto& h) { return h.first == ticket; });
  if (it != held_.end()) held_.erase(it);
}

int32_t BrickedRecords::Allocate() {
  if (!free_.empty()) {
    const int32_t at = free_.back();
    free_.pop_back();
    return at;
  }
  if (!pool_ || used_ + static_cast<uint64_t>(brick_bytes_) > capacity_) return -1;
  const int32_t at = static_cast<int32_t>(used_);
  used_ += static_cast<uint64_t>(brick_bytes_);
  if (used_ > populated_) {
    // The pool's next pages at once, a few MiB at a time, not a fault per page as bricks fill.
    const uint64_t to = std::min(capacity_, std::max(used_, populated_ + kPopulateStep));
    PopulateForWrite(pool_ + populated_, static_cast<size_t>(to - populated_));
    populated_ = to;
  }
  return at;
}

bool BrickedRecords::Reclaim(uint64_t want) {
  pressure_ = true;  // the pool is full: tickets stamp from now on
  if (stamp_.empty()) return false;
  // A ticket that has not stamped may read any made brick: nothing goes while one is held.
  uint64_t oldest_held = next_ticket_;
  for (const auto& [t, stamped] : held_) {
    if (!stamped) return false;
    oldest_held = std::min(oldest_held, t);
  }
  std::vector<std::pair<uint64_t, size_t>> old;  // (stamp, brick)
  for (size_t b = 0; b < table_.size(); ++b) {
    if (table_[b] != kNone && stamp_[b] < oldest_held) old.emplace_back(stamp_[b], b);
  }
  if (old.empty()) return false;
  want = std::max<uint64_t>(want, capacity_ / static_cast<uint64_t>(brick_bytes_) / 8);
  const size_t n = static_cast<size_t>(std::min<uint64_t>(want, old.size()));
  std::nth_element(old.begin(), old.begin() + static_cast<std::ptrdiff_t>(n - 1), old.end());
  for (size_t i = 0; i < n; ++i) {
    const size_t b = old[i].second;
    free_.push_back(table_[b]);
    __atomic_store_n(&table_[b], kNone, __ATOMIC_RELEASE);
  }
  made_ -= n, given_up_ += n;
  return true;
}

void BrickedRecords::PrefaultRows(const Brick& voxels, int64_t kz, int64_t ky0, int64_t ky1) const {
  if (ky1 < ky0) return;
  const size_t vs = ScalarSize(voxels.type);
  // A brick's records are its 9^3 voxels' values and central differences: one more each side.
  const int64_t y0 = std::max<int64_t>(0, ky0 * kS - 1), y1 = std::min(voxels.dims[1], ky1 * kS + kR + 1);
  const int64_t z0 = std::max<int64_t>(0, kz * kS - 1), z1 = std::min(voxels.dims[2], kz * kS + kR + 1);
  const size_t row = static_cast<size_t>(voxels.dims[0]) * vs;
  for (int64_t z = z0; z < z1; ++z) {
    const size_t at = (static_cast<size_t>(z) * static_cast<size_t>(voxels.dims[1]) + static_cast<size_t>(y0)) * row;
    PopulateForRead(static_cast<const uint8_t*>(voxels.data) + at, static_cast<size_t>(y1 - y0) * row);
  }
}

bool BrickedRecords::Make(const Brick& voxels, const std::vector<size_t>& wanted, const std::function<void()>& every,
                          int threads, uint64_t ticket, const std::vector<size_t>& keep, bool stamped) {
  std::lock_guard<std::mutex> lock(mu_);
  if (stamped) {
    for (auto& h : held_) h.second = h.second || h.first == ticket;
  }
  std::vector<size_t> again;  // bricks of `keep` given up since the caller looked
  if (ticket != 0) {
    if (stamp_.empty()) stamp_.assign(table_.size(), 0);
    for (size_t b : wanted) {
      if (b < stamp_.size()) stamp_[b] = ticket;
    }
    for (size_t b : keep) {
      if (b >= stamp_.size()) continue;
      stamp_[b] = ticket;
      if (table_[b] == kNone) again.push_back(b);
    }
  }
  if (!again.empty()) {
    again.insert(again.end(), wanted.begin(), wanted.end());
    std::sort(again.begin(), again.end());
    again.erase(std::unique(again.begin(), again.end()), again.end());
  }
  const std::vector<size_t>& todo_list = again.empty() ? wanted : again;
  // The next brick's place, making room (with a ticket) when the pool is full.
  auto place = [&](size_t left) {
    int32_t at = Allocate();
    if (at < 0 && ticket != 0 && Reclaim(left)) at = Allocate();
    return at;
  };
  auto fill = [&](size_t b, int32_t at) {
    const int64_t kx = static_cast<int64_t>(b) % bricks_[0];
    const int64_t ky = static_cast<int64_t>(b) / bricks_[0] % bricks_[1];
    const int64_t kz = static_cast<int64_t>(b) / (bricks_[0] * bricks_[1]);
    if (compact_) FillAnyBrick(voxels, kx, ky, kz, reinterpret_cast<int16_t*>(pool_ + at));
    else FillAnyBrick(voxels, kx, ky, kz, reinterpret_cast<float*>(pool_ + at));
  };
  if (threads > 1) {
    // Places first, then the fills side by side, then the table entries.
    std::vector<std::pair<size_t, int32_t>> todo;
    bool room = true;
    for (size_t k = 0; k < todo_list.size(); ++k) {
      const size_t b = todo_list[k];
      if (b >= table_.size() || table_[b] != kNone) continue;
      const int32_t at = place(todo_list.size() - k);
      if (at < 0) {
        room = false;
        break;
      }
      todo.emplace_back(b, at);
    }
    ParallelFor(threads, static_cast<int64_t>(todo.size()),
                [&](int64_t i) { fill(todo[static_cast<size_t>(i)].first, todo[static_cast<size_t>(i)].second); });
    for (const auto& [b, at] : todo) __atomic_store_n(&table_[b], at, __ATOMIC_RELEASE);
    made_ += todo.size();
    return room;
  }
  int since = 0;
  int64_t slab = -1;  // the z row of bricks whose voxels were last made resident
  for (size_t k = 0; k < todo_list.size(); ++k) {
    const size_t b = todo_list[k];
    if (b >= table_.size() || table_[b] != kNone) continue;
    const int64_t kz = static_cast<int64_t>(b) / (bricks_[0] * bricks_[1]);
    if (kz != slab) {
      // The voxels this z row's bricks read (ascending, so together), mapped at once rather than
      // a fault at a time (a server's mapped file; cheap where they are resident already). Again
      // after `every`, which may have given the file's pages back. Only the rows of the y rows
      // of bricks still to make (each run of neighbouring ones at once), not every row between
      // the first and the last: a turning view's few new bricks a frame lie apart, at the edges
      // of what the cell sees (a render server's mapping over frames 1-19 of the 460 MB volume,
      // 20 frames turning 3 degrees, `shastra render` on 2 renderd: 28-35 ms against 37-48 ms).
      slab = kz;
      int64_t run0 = -1, run1 = -2;
      for (size_t j = k; j < todo_list.size() && static_cast<int64_t>(todo_list[j]) / (bricks_[0] * bricks_[1]) == kz; ++j) {
        const size_t bj = todo_list[j];
        if (bj >= table_.size() || table_[bj] != kNone) continue;
        const int64_t ky = static_cast<int64_t>(bj) / bricks_[0] % bricks_[1];
        if (ky <= run1 + 1) {
          run1 = std::max(run1, ky);
          continue;
        }
        if (run0 >= 0) PrefaultRows(voxels, kz, run0, run1);
        run0 = run1 = ky;
      }
      if (run0 >= 0) PrefaultRows(voxels, kz, run0, run1);
    }
    const int32_t at = place(todo_list.size() - k);
    if (at < 0) return false;
    fill(b, at);
    __atomic_store_n(&table_[b], at, __ATOMIC_RELEASE);
    ++made_;
    if (++since == 64) {
      since = 0;
      if (every) every(), slab = -1;
    }
  }
  return true;
}

int32_t BrickedRecords::Constant(float value) {
  std::lock_guard<std::mutex> lock(mu_);
  for (const auto& [v, at] : constants_) {
    if (v == value) return at;
  }
  const int32_t at = Allocate();
  if (at < 0) return -1;
  const int n = kR * kR * kR;
  if (compact_) {
    int16_t* q = reinterpret_cast<int16_t*>(pool_ + at);
    for (int i = 0; i < n; ++i) q[4 * i] = static_cast<int16_t>(value), q[4 * i + 1] = q[4 * i + 2] = q[4 * i + 3] = 0;
  } else {
    float* q = reinterpret_cast<float*>(pool_ + at);
    for (int i = 0; i < n; ++i) q[4 * i] = value, q[4 * i + 1] = q[4 * i + 2] = q[4 * i + 3] = 0;
  }
  constants_.emplace_back(value, at);
  return at;
}

// Brick k covers voxels [8k, 8k + 8), block j [4j, 4j + 4): j in [ceil((8k - 3 - reach) / 4),
// floor((8k + 7 + reach) / 4)]. One pass per axis (an OR over each brick's range of blocks).
std::vector<uint8_t> NearBricks(const std::vector<uint8_t>& empty, const Dims& nb, const Dims& bricks, int reach) {
  constexpr int64_t kB = BlockGrid::kBlock, kS = BrickedRecords::kSide;
  auto range = [&](int64_t k, int a, int64_t* j0, int64_t* j1) {
    const int64_t lo = kS * k - (kB - 1) - reach, hi = kS * k + (kS - 1) + reach;
    *j0 = std::max<int64_t>(0, lo >= 0 ? (lo + kB - 1) / kB : -((-lo) / kB));
    *j1 = std::min<int64_t>(nb[a] - 1, hi / kB);
  };
  // Along x: [z][y][kx] from the blocks' [z][y][x].
  std::vector<uint8_t> ax(static_cast<size_t>(nb[2] * nb[1] * bricks[0]), 0);
  for (int64_t z = 0; z < nb[2]; ++z)
    for (int64_t y = 0; y < nb[1]; ++y) {
      const size_t row = static_cast<size_t>((z * nb[1] + y) * nb[0]);
      for (int64_t k = 0; k < bricks[0]; ++k) {
        int64_t j0, j1;
        range(k, 0, &j0, &j1);
        uint8_t any = 0;
        for (int64_t j = j0; j <= j1 && !any; ++j) any = !empty[row + static_cast<size_t>(j)];
        ax[static_cast<size_t>((z * nb[1] + y) * bricks[0] + k)] = any;
      }
    }
  // Along y: [z][ky][kx].
  std::vector<uint8_t> ay(static_cast<size_t>(nb[2] * bricks[1] * bricks[0]), 0);
  for (int64_t z = 0; z < nb[2]; ++z)
    for (int64_t k = 0; k < bricks[1]; ++k) {
      int64_t j0, j1;
      range(k, 1, &j0, &j1);
      uint8_t* out = &ay[static_cast<size_t>((z * bricks[1] + k) * bricks[0])];
      for (int64_t j = j0; j <= j1; ++j) {
        const uint8_t* in = &ax[static_cast<size_t>((z * nb[1] + j) * bricks[0])];
        for (int64_t x = 0; x < bricks[0]; ++x) out[x] |= in[x];
      }
    }
  // Along z: [kz][ky][kx].
  const size_t layer = static_cast<size_t>(bricks[1] * bricks[0]);
  std::vector<uint8_t> near(layer * static_cast<size_t>(bricks[2]), 0);
  for (int64_t k = 0; k < bricks[2]; ++k) {
    int64_t j0, j1;
    range(k, 2, &j0, &j1);
    uint8_t* out = &near[static_cast<size_t>(k) * layer];
    for (int64_t j = j0; j <= j1; ++j) {
      const uint8_t* in = &ay[static_cast<size_t>(j) * layer];
      for (size_t i = 0; i < layer; ++i) out[i] |= in[i];
    }
  }
  return near;
}

}  // namespace shastra
