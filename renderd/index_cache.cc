// renderd/index_cache.cc — block hashes of mapped volumes between runs (renderd/index_cache.h).
#include "renderd/index_cache.h"

#include <openssl/evp.h>
#include <sys/stat.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <string_view>

#include "base/files.h"

namespace shastra {

namespace {

constexpr char kMagic[] = "SHASTRA-BLOCK-HASHES 1\n";

// What an entry must say to be this volume's: the file as fstat saw it when mapped, and where
// and how the volume lies in it.
std::string Identity(const MappedFile& f, const std::string& path, uint64_t offset, bool big_endian, ScalarType type,
                     const int64_t dims[3], uint32_t side) {
  return "path " + path + "\ndevice " + std::to_string(f.device()) + "\ninode " + std::to_string(f.inode()) +
         "\nsize " + std::to_string(f.size()) + "\nmtime_ns " + std::to_string(f.mtime_ns()) + "\noffset " +
         std::to_string(offset) + "\nbig_endian " + std::to_string(big_endian ? 1 : 0) + "\ntype " +
         ScalarTypeName(type) + "\ndims " + std::to_string(dims[0]) + " " + std::to_string(dims[1]) + " " +
         std::to_string(dims[2]) + "\nblock_side " + std::to_string(side) + "\n\n";
}

// SHA-256 of bytes: an entry's name (of its identity) and its checksum (a damaged entry is never used).
xdr::BlockHash Sha256(const char* data, size_t size) {
  xdr::BlockHash h{};
  unsigned int len = 0;
  EVP_Digest(data, size, h.data(), &len, EVP_sha256(), nullptr);
  return h;
}

}  // namespace

std::string BlockIndexCacheDir() {
  if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg && xdg[0] == '/') return std::string(xdg) + "/shastra/blocks";
  if (const char* home = std::getenv("HOME"); home && home[0] == '/') return std::string(home) + "/.cache/shastra/blocks";
  return "";
}

namespace {

// The entry's path and header for this identity ("" when there is no cache directory).
struct Entry {
  std::string dir, path, head;
};
Entry EntryFor(const std::string& identity) {
  Entry e;
  e.dir = BlockIndexCacheDir();
  if (e.dir.empty()) return e;
  const xdr::BlockHash name = Sha256(identity.data(), identity.size());
  e.path = e.dir + "/" + HexBytes(name.data(), name.size());
  e.head = std::string(kMagic) + identity;
  return e;
}

// The `size` bytes after the header of a sound entry: a regular file of exactly the size such an
// entry has (never a FIFO, never more), this identity's header, its checksum right.
std::optional<std::string> LoadPayload(const Entry& e, size_t size) {
  if (e.path.empty()) return std::nullopt;
  std::ifstream in(e.path, std::ios::binary);
  struct stat st;
  const size_t want = e.head.size() + size + xdr::kHashSize;  // the payload, then a SHA-256 of all before it
  if (!in || ::stat(e.path.c_str(), &st) != 0 || !S_ISREG(st.st_mode) || static_cast<uint64_t>(st.st_size) != want) {
    return std::nullopt;
  }
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const size_t body = want - xdr::kHashSize;
  if (bytes.size() != want || bytes.compare(0, e.head.size(), e.head) != 0 ||
      std::memcmp(Sha256(bytes.data(), body).data(), bytes.data() + body, xdr::kHashSize) != 0) {
    return std::nullopt;
  }
  return bytes.substr(e.head.size(), size);
}

// Writes the entry: header, payload, checksum (mode 600, in a directory of mode 700). A cache that
// cannot be written is only slower.
void StorePayload(const Entry& e, std::string_view payload) {
  if (e.path.empty()) return;
  std::string bytes = e.head;
  bytes.append(payload);
  const xdr::BlockHash seal = Sha256(bytes.data(), bytes.size());
  bytes.append(reinterpret_cast<const char*>(seal.data()), seal.size());
  std::error_code ec;
  std::filesystem::create_directories(e.dir, ec);
  if (ec) return;
  ::chmod(e.dir.c_str(), 0700);
  (void)ReplaceFile(e.path, bytes, 0600);
}

// The n hashes the entry holds, when it is sound.
std::optional<std::vector<xdr::BlockHash>> Load(const Entry& e, size_t n) {
  auto payload = LoadPayload(e, n * xdr::kHashSize);
  if (!payload) return std::nullopt;
  std::vector<xdr::BlockHash> hashes(n);
  for (size_t i = 0; i < n; ++i) std::memcpy(hashes[i].data(), payload->data() + i * xdr::kHashSize, xdr::kHashSize);
  return hashes;
}

}  // namespace

BlockIndex MappedBlockIndex(const MappedVolume& v, uint32_t side, int threads, bool* cached) {
  if (cached) *cached = false;
  const Volume& g = v.geometry();
  const VoxelView view = ViewOf(v);
  const VoxelLayout& l = v.layout();
  const Entry e = EntryFor(Identity(v.file(), l.path, l.offset, l.big_endian, g.type, g.dims.data(), side));
  if (e.path.empty()) return BuildBlockIndex(view, side, threads);
  BlockIndex index;
  index.side = side;
  for (int a = 0; a < 3; ++a) index.grid[a] = (g.dims[a] + side - 1) / side;
  const size_t n = static_cast<size_t>(index.grid[0] * index.grid[1] * index.grid[2]);
  if (auto hashes = Load(e, n)) {
    index.hashes = std::move(*hashes);
    if (cached) *cached = true;
    return index;
  }
  index = BuildBlockIndex(view, side, threads);
  std::string payload;
  for (const auto& h : index.hashes) payload.append(reinterpret_cast<const char*>(h.data()), h.size());
  StorePayload(e, payload);
  return index;
}

void MappedRange(const MappedVolume& v, double* lo, double* hi, int threads, bool* cached) {
  if (cached) *cached = false;
  const Volume& g = v.geometry();
  const VoxelLayout& l = v.layout();
  // The same identity as the volume's hashes (any block side), its own entry.
  const Entry e = EntryFor("range\n" + Identity(v.file(), l.path, l.offset, l.big_endian, g.type, g.dims.data(), 0));
  if (auto payload = LoadPayload(e, 2 * sizeof(double))) {
    std::memcpy(lo, payload->data(), sizeof(double));
    std::memcpy(hi, payload->data() + sizeof(double), sizeof(double));
    if (std::isfinite(*lo) && std::isfinite(*hi) && *lo <= *hi) {
      if (cached) *cached = true;
      return;
    }
  }
  v.Range(lo, hi, threads);
  char payload[2 * sizeof(double)];
  std::memcpy(payload, lo, sizeof(double));
  std::memcpy(payload + sizeof(double), hi, sizeof(double));
  StorePayload(e, std::string_view(payload, sizeof payload));
}

std::optional<std::vector<xdr::BlockHash>> CachedBlockHashes(const MappedFile& file, uint64_t offset, bool big_endian,
                                                             ScalarType type, const int64_t dims[3], uint32_t side) {
  if (side == 0) return std::nullopt;
  uint64_t n = 1;
  for (int a = 0; a < 3; ++a) n *= static_cast<uint64_t>((dims[a] + side - 1) / side);
  return Load(EntryFor(Identity(file, file.path(), offset, big_endian, type, dims, side)), static_cast<size_t>(n));
}

}  // namespace shastra
