// renderd/index_cache.h — the block hashes (and the range of values) of a mapped volume, kept
// between runs.
//
// Naming a file to render servers (data by reference) needs the SHA-256 of each of its blocks,
// which for a big scan takes seconds (about 3 s for 482 MB on this project's 2-core VM). They are
// kept in $XDG_CACHE_HOME/shastra/blocks/ (else ~/.cache/shastra/blocks/), one file per volume,
// named by a hash of the file's identity — real path, device, inode, size, modification time —
// and of the volume's layout (offset, byte order, type, dims, block side). An entry is used only
// when its identity, size and checksum match; a stale, foreign or damaged one is computed again and
// replaced (written beside and renamed, mode 600 in a directory of mode 700). A cache that cannot
// be written is no error: the hashes are simply computed each time. A render server only reads
// them (CachedBlockHashes), to check the blocks of a file a client names without hashing them.
#ifndef SHASTRA_RENDERD_INDEX_CACHE_H_
#define SHASTRA_RENDERD_INDEX_CACHE_H_

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "renderd/protocol.h"
#include "volume/mapped.h"

namespace shastra {

// The volume's block index: from the cache when it holds this file's, else computed on
// `threads` threads and stored. *cached says which.
BlockIndex MappedBlockIndex(const MappedVolume& volume, uint32_t side, int threads, bool* cached = nullptr);
// The volume's range of values (MappedVolume::Range, a pass over the whole file: 0.3 s of CPU for
// a 460 MB scan here): from the cache when it holds this file's, else computed on `threads`
// threads and stored, in an entry of its own under the same identity. *cached says which.
void MappedRange(const MappedVolume& volume, double* lo, double* hi, int threads, bool* cached = nullptr);
// The hashes the cache holds for the volume of `type` and `dims` at `offset` in `file` (as it
// was when mapped: its real path, device, inode, size and modification time), in blocks of
// `side`: none when there is no sound entry. Nothing is computed. A render server compares them
// with a client's to check the blocks of a file it reads (data by reference) without reading them.
std::optional<std::vector<xdr::BlockHash>> CachedBlockHashes(const MappedFile& file, uint64_t offset, bool big_endian,
                                                             ScalarType type, const int64_t dims[3], uint32_t side);
// The cache directory ("" when neither XDG_CACHE_HOME nor HOME is set).
std::string BlockIndexCacheDir();

}  // namespace shastra

#endif  // SHASTRA_RENDERD_INDEX_CACHE_H_
