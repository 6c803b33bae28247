// Volumes read in place (volume/mapped.h). Where the voxels lie is each reader's own answer
// (io::LocateNrrd and the others, beside the reader in its .cc, on the reader's header code), so
// that a mapped volume has exactly the geometry and the bytes that ReadVolume gives.
#include "volume/mapped.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <utility>

#include "base/files.h"
#include "volume/io_internal.h"

namespace shastra {

namespace {

// Absolute, links resolved (RealPath), or an error naming the path.
Result<std::string> Resolve(const std::string& path) {
  auto real = RealPath(path);
  if (!real.ok()) return Status(real.status().code(), path + ": cannot resolve the path: " + real.status().message());
  return real;
}

int64_t MtimeNs(const struct stat& st) {
  return static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + static_cast<int64_t>(st.st_mtim.tv_nsec);
}

}  // namespace

Status LocateVoxels(const std::string& path, const ReadOptions& options, Volume* geometry, VoxelLayout* layout) {
  // As ReadVolume: a FIFO, socket or device is refused before any reader opens it.
  bool is_dir = false;
  SHASTRA_RETURN_IF_ERROR(io::CheckVolumePath(path, &is_dir));
  auto format = io::ChooseFormat(path, options, is_dir);
  if (!format.ok()) return format.status();
  Volume geo;
  VoxelLayout where;
  switch (format.value()) {
    case io::Format::kRaw: SHASTRA_RETURN_IF_ERROR(io::LocateRaw(path, options.raw_layout, &geo, &where)); break;
    case io::Format::kDicomDir:
    case io::Format::kDicomFile:
      return io::NotMappable(path, "it is read as a DICOM series, whose pixels are decoded slice by slice, "
                                   "not stored as one block of voxels");
    case io::Format::kNifti: SHASTRA_RETURN_IF_ERROR(io::LocateNifti(path, options.time, &geo, &where)); break;
    case io::Format::kNrrd: SHASTRA_RETURN_IF_ERROR(io::LocateNrrd(path, options.time, &geo, &where)); break;
    case io::Format::kMetaImage: SHASTRA_RETURN_IF_ERROR(io::LocateMetaImage(path, options.time, &geo, &where)); break;
    case io::Format::kVtk:
    case io::Format::kVti:
      return io::NotMappable(path, "VTK files are read and converted, not mapped (shastra convert writes an "
                                   "mmap-able NRRD of it)");
  }
  if (options.remove_table) return io::NotMappable(path, "--remove-table changes its voxels");
  if (options.has_spacing) geo.spacing = options.spacing;
  if (!options.orient.empty()) {
    auto axes = ParseOrientation(options.orient);
    if (!axes.ok()) return axes.status();
    geo.axes = axes.value(), geo.oriented = true;
  }
  if (ScalarSize(geo.type) == 1) where.big_endian = false;  // single bytes have no order
  auto real = Resolve(where.path);
  if (!real.ok()) return real.status();
  where.path = std::move(real.value());
  *geometry = std::move(geo);
  *layout = std::move(where);
  return Status::Ok();
}

Result<std::shared_ptr<const MappedFile>> MappedFile::Open(const std::string& path) {
  int fd = -1;
  struct stat st;
  SHASTRA_RETURN_IF_ERROR(io::OpenRegularFile(path, &fd, &st));
  // The descriptor stays open with the mapping, for ReadAt.
  std::shared_ptr<MappedFile> file(new MappedFile());
  file->fd_ = fd;
  auto real = Resolve(path);
  if (!real.ok()) return real.status();
  file->path_ = std::move(real.value());
  file->size_ = static_cast<uint64_t>(st.st_size);
  file->dev_ = st.st_dev;
  file->ino_ = st.st_ino;
  file->mtime_ns_ = MtimeNs(st);
  if (file->size_ > 0) {  // mmap refuses a length of 0: an empty file has no mapping
    void* p = ::mmap(nullptr, static_cast<size_t>(file->size_), PROT_READ, MAP_PRIVATE, fd, 0);
    if (p == MAP_FAILED) {
      return IoError(path + ": cannot map its " + std::to_string(file->size_) + " bytes: " + std::strerror(errno));
    }
    file->data_ = static_cast<const uint8_t*>(p);
  }
  return std::shared_ptr<const MappedFile>(std::move(file));
}

MappedFile::~MappedFile() {
  if (data_) ::munmap(const_cast<uint8_t*>(data_), static_cast<size_t>(size_));
  if (fd_ >= 0) ::close(fd_);
}

bool MappedFile::ReadAt(uint64_t offset, uint8_t* out, uint64_t length) const {
  if (fd_ < 0 || offset > size_ || length > size_ - offset) return false;
  while (length > 0) {
    const ssize_t n = ::pread(fd_, out, static_cast<size_t>(std::min<uint64_t>(length, 1u << 30)), static_cast<off_t>(offset));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return false;
    out += n, offset += static_cast<uint64_t>(n), length -= static_cast<uint64_t>(n);
  }
  return true;
}

void MappedFile::Release(uint64_t offset, uint64_t length) const {
  if (!data_ || offset >= size_) return;
  length = std::min(length, size_ - offset);
  const uint64_t page = static_cast<uint64_t>(::sysconf(_SC_PAGESIZE));
  const uint64_t begin = (offset + page - 1) / page * page, end = (offset + length) / page * page;
  if (end <= begin) return;
  ::madvise(const_cast<uint8_t*>(data_) + begin, static_cast<size_t>(end - begin), MADV_DONTNEED);
}

bool MappedFile::Changed() const {
  struct stat st;
  // The path, not the descriptor: a file replaced by rename is another inode there.
  if (::stat(path_.c_str(), &st) != 0) return true;
  return st.st_dev != dev_ || st.st_ino != ino_ || static_cast<uint64_t>(st.st_size) != size_ ||
         MtimeNs(st) != mtime_ns_;
}

Result<std::shared_ptr<const MappedVolume>> MappedVolume::Open(const std::string& path, const ReadOptions& options) {
  std::shared_ptr<MappedVolume> volume(new MappedVolume());
  SHASTRA_RETURN_IF_ERROR(LocateVoxels(path, options, &volume->geometry_, &volume->layout_));
  auto file = MappedFile::Open(volume->layout_.path);
  if (!file.ok()) return file.status();
  const VoxelLayout& where = volume->layout_;
  const uint64_t bytes = volume->geometry_.voxel_count() * ScalarSize(volume->geometry_.type);
  if (file.value()->size() < where.offset + bytes) {
    return Corrupt(where.path + ": file is truncated: " + std::to_string(file.value()->size()) +
                   " bytes, the voxels need " + std::to_string(where.offset + bytes) +
                   " (it became shorter after its header was read)");
  }
  volume->file_ = std::move(file.value());
  return std::shared_ptr<const MappedVolume>(std::move(volume));
}

bool MappedVolume::swapped() const {
  return ScalarSize(geometry_.type) > 1 && layout_.big_endian != io::HostIsBigEndian();
}

Result<Volume> MappedVolume::Load() const {
  auto volume = MakeVolume(geometry_.type, geometry_.dims, geometry_.spacing, layout_.path);
  if (!volume.ok()) return volume.status();
  volume->origin = geometry_.origin;
  io::Convert(voxels(), io::ElemOf(geometry_.type), layout_.big_endian, &volume.value());
  return volume;
}

void MappedVolume::Range(double* lo, double* hi, int threads, uint64_t slab_bytes) const {
  const Volume& g = geometry_;
  const uint64_t slice = static_cast<uint64_t>(g.dims[0] * g.dims[1]) * ScalarSize(g.type);
  const int64_t slab = std::max<int64_t>(1, static_cast<int64_t>(slab_bytes / std::max<uint64_t>(1, slice)));
  bool first = true;
  *lo = *hi = 0;
  for (int64_t z0 = 0; z0 < g.dims[2]; z0 += slab) {
    const int64_t nz = std::min(slab, g.dims[2] - z0);
    VoxelView part = ViewOf(*this);
    part.dims[2] = nz;
    part.data = voxels() + static_cast<uint64_t>(z0) * slice;
    double a = 0, b = 0;
    ComputeRange(part, &a, &b, threads);
    if (first || a < *lo) *lo = a;
    if (first || b > *hi) *hi = b;
    first = false;
    file_->Release(layout_.offset + static_cast<uint64_t>(z0) * slice, static_cast<uint64_t>(nz) * slice);
  }
}

}  // namespace shastra
