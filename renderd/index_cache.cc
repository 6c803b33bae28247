// renderd/index_cache.cc — block hashes of mapped volumes between runs (renderd/index_cache.h).
#include "renderd/index_cache.h"

#include <openssl/evp.h>
#include <sys/stat.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iterator>

#include "base/files.h"

namespace shastra {

namespace {

constexpr char kMagic[] = "SHASTRA-BLOCK-HASHES 1\n";

// What an entry must say to be this volume's.
std::string Identity(const MappedVolume& v, uint32_t side) {
  const MappedFile& f = v.file();
  const Volume& g = v.geometry();
  const VoxelLayout& l = v.layout();
  return "path " + l.path + "\ndevice " + std::to_string(f.device()) + "\ninode " + std::to_string(f.inode()) +
         "\nsize " + std::to_string(f.size()) + "\nmtime_ns " + std::to_string(f.mtime_ns()) + "\noffset " +
         std::to_string(l.offset) + "\nbig_endian " + std::to_string(l.big_endian ? 1 : 0) + "\ntype " +
         ScalarTypeName(g.type) + "\ndims " + std::to_string(g.dims[0]) + " " + std::to_string(g.dims[1]) + " " +
         std::to_string(g.dims[2]) + "\nblock_side " + std::to_string(side) + "\n\n";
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

BlockIndex MappedBlockIndex(const MappedVolume& v, uint32_t side, int threads, bool* cached) {
  if (cached) *cached = false;
  const Volume& g = v.geometry();
  const VoxelView view = ViewOf(v);
  const std::string dir = BlockIndexCacheDir();
  if (dir.empty()) return BuildBlockIndex(view, side, threads);
  const std::string identity = Identity(v, side);
  const xdr::BlockHash name = Sha256(identity.data(), identity.size());
  const std::string path = dir + "/" + HexBytes(name.data(), name.size());
  BlockIndex index;
  index.side = side;
  for (int a = 0; a < 3; ++a) index.grid[a] = (g.dims[a] + side - 1) / side;
  const size_t n = static_cast<size_t>(index.grid[0] * index.grid[1] * index.grid[2]);
  const std::string head = std::string(kMagic) + identity;
  {
    std::ifstream in(path, std::ios::binary);
    struct stat st;
    // Only a regular file of exactly the size this volume's entry has (never a FIFO, never more).
    const size_t want = head.size() + (n + 1) * xdr::kHashSize;  // the hashes, then a SHA-256 of all before it
    if (in && ::stat(path.c_str(), &st) == 0 && S_ISREG(st.st_mode) && static_cast<uint64_t>(st.st_size) == want) {
      std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
      const size_t body = want - xdr::kHashSize;
      if (bytes.size() == want && bytes.compare(0, head.size(), head) == 0 &&
          std::memcmp(Sha256(bytes.data(), body).data(), bytes.data() + body, xdr::kHashSize) == 0) {
        index.hashes.resize(n);
        for (size_t i = 0; i < n; ++i) std::memcpy(index.hashes[i].data(), bytes.data() + head.size() + i * xdr::kHashSize, xdr::kHashSize);
        if (cached) *cached = true;
        return index;
      }
    }
  }
  index = BuildBlockIndex(view, side, threads);
  std::string bytes = head;
  for (const auto& h : index.hashes) bytes.append(reinterpret_cast<const char*>(h.data()), h.size());
  const xdr::BlockHash seal = Sha256(bytes.data(), bytes.size());
  bytes.append(reinterpret_cast<const char*>(seal.data()), seal.size());
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (!ec) {
    ::chmod(dir.c_str(), 0700);
    (void)ReplaceFile(path, bytes, 0600);  // a cache that cannot be written is only slower
  }
  return index;
}

}  // namespace shastra
