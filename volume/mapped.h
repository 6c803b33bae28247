// volume/mapped.h — a volume read in place: the voxels of an uncompressed file mapped, not copied.
//
// A render client that names a file its render servers can read themselves (a cluster's shared
// file system; renderd --data-root) holds only the volume's geometry and its block hashes: the
// voxels stay in the file, mapped read-only, paged in as blocks are hashed or sent and dropped by
// the kernel under memory pressure. LocateVoxels says where a file's voxels lie when they can be
// used as they are; MappedFile maps a whole regular file; MappedVolume is the two together.
//
// Mappable: raw bricks (--raw), NRRD with raw encoding (attached or one detached data file, line
// and byte skips included), MetaImage with one uncompressed ElementDataFile (or LOCAL), and
// uncompressed single-file NIfTI-1/2 (.nii) — each holding one of the model's types (u8, u16,
// i16, f32) as stored, with no scaling to apply. Everything else (gzip, ascii, a type that is
// converted on read, NIfTI scl_slope, DICOM) is kUnsupported, naming why and saying that
// `shastra convert IN OUT.nrrd` writes a mappable copy.
//
// A mapped file that is truncated while mapped makes reads past its new end fault (SIGBUS), as
// with any mapping: MappedFile::Changed lets a long-lived holder notice a file replaced or cut
// before it reads again.
#ifndef SHASTRA_VOLUME_MAPPED_H_
#define SHASTRA_VOLUME_MAPPED_H_

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <string>

#include "base/status.h"
#include "volume/volume.h"

namespace shastra {

// Where a volume's voxels lie in a file.
struct VoxelLayout {
  std::string path;         // the file holding the voxels: absolute, links resolved (realpath)
  uint64_t file_size = 0;   // its size in bytes when located
  uint64_t offset = 0;      // where the voxels start; voxel_count * ScalarSize(type) bytes follow
  bool big_endian = false;  // their byte order (false for u8, whatever the header says)
};

// Fills *geometry (type, dims, spacing, origin; data left empty) and *layout when the voxels of
// `path` (read as ReadVolume reads it with `options`, spacing override included) can be used as
// they lie; kUnsupported (why, and `shastra convert`) when not; the readers' own errors (kNotFound,
// kCorrupt: a short data file) otherwise. Reads only headers.
Status LocateVoxels(const std::string& path, const ReadOptions& options, Volume* geometry, VoxelLayout* layout);

// A regular file mapped read-only as a whole. Thread-safe (immutable).
class MappedFile {
 public:
  // Opens (O_NONBLOCK, fstat: a FIFO or device is refused unread) and maps `path`. Errors name
  // the path: kNotFound, kUnsupported (not a regular file), kIoError.
  static Result<std::shared_ptr<const MappedFile>> Open(const std::string& path);
  ~MappedFile();
  MappedFile(const MappedFile&) = delete;
  MappedFile& operator=(const MappedFile&) = delete;
  const uint8_t* data() const { return data_; }
  uint64_t size() const { return size_; }
  // Whether the file at the mapped path is no longer the one mapped (another inode, another size
  // or modification time): its contents may have changed.
  bool Changed() const;
  // Gives the pages of [offset, offset + length) back to the page cache (madvise MADV_DONTNEED
  // on the whole pages inside it): a pass over a big file need not leave all of it resident in
  // this process. Reading them again faults them back in; safe while other threads read.
  void Release(uint64_t offset, uint64_t length) const;
  // Copies [offset, offset + length) of the file into `out` with pread: through the page cache,
  // not this process's mapping, so a pass that reads much of a big file once (checking hashes)
  // leaves none of it resident here. False on an error or a short read (the file shrank).
  bool ReadAt(uint64_t offset, uint8_t* out, uint64_t length) const;
  const std::string& path() const { return path_; }
  // Which file was mapped, as fstat said when it was opened.
  dev_t device() const { return dev_; }
  ino_t inode() const { return ino_; }
  int64_t mtime_ns() const { return mtime_ns_; }

 private:
  MappedFile() = default;
  std::string path_;
  int fd_ = -1;  // kept open for ReadAt
  const uint8_t* data_ = nullptr;
  uint64_t size_ = 0;
  dev_t dev_ = 0;
  ino_t ino_ = 0;
  int64_t mtime_ns_ = 0;
};

// A volume whose voxels are those of a mapped file. Thread-safe (immutable).
class MappedVolume {
 public:
  // LocateVoxels, then maps the file and checks that it still holds the voxels (kCorrupt when it
  // has become shorter).
  static Result<std::shared_ptr<const MappedVolume>> Open(const std::string& path, const ReadOptions& options = {});
  const Volume& geometry() const { return geometry_; }  // its data is empty
  const VoxelLayout& layout() const { return layout_; }
  // voxel_count * ScalarSize(type) bytes in layout().big_endian order.
  const uint8_t* voxels() const { return file_->data() + layout_.offset; }
  bool swapped() const;  // their byte order is not the host's
  const MappedFile& file() const { return *file_; }
  // An in-memory copy (in the host's byte order), for what needs the whole volume.
  Result<Volume> Load() const;
  // ComputeRange of its voxels, read slab by slab (of about slab_bytes) with each slab's pages
  // given back once read: a pass over a big file leaves none of it resident.
  void Range(double* lo, double* hi, int threads, uint64_t slab_bytes = uint64_t{64} << 20) const;

 private:
  MappedVolume() = default;
  Volume geometry_;
  VoxelLayout layout_;
  std::shared_ptr<const MappedFile> file_;
};

// Where a mapped volume's voxels lie.
inline VoxelView ViewOf(const MappedVolume& v) {
  const Volume& g = v.geometry();
  return {g.type, g.dims, g.spacing, v.voxels(), v.swapped()};
}

}  // namespace shastra

#endif  // SHASTRA_VOLUME_MAPPED_H_
