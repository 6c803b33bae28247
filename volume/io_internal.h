// Helpers shared by the volume readers and writers (not part of the public interface).
#ifndef SHASTRA_VOLUME_IO_INTERNAL_H_
#define SHASTRA_VOLUME_IO_INTERNAL_H_

#include <sys/stat.h>

#include <cstdint>
#include <functional>
#include <string>
#include <string_view>
#include <vector>

#include "volume/volume.h"

namespace shastra {
struct VoxelLayout;  // volume/mapped.h: the Locate functions fill one
}  // namespace shastra

namespace shastra::io {

// Element types as they appear in files; converted to the four model types on read.
enum class Elem { kI8, kU8, kI16, kU16, kI32, kU32, kI64, kU64, kF32, kF64 };
size_t ElemSize(Elem e);
const char* ElemName(Elem e);
// u8 -> u8, i8/i16 -> i16, u16 -> u16, everything wider -> f32.
ScalarType ModelType(Elem e);
// The element type that holds `type` as it is (ModelType(ElemOf(t)) == t).
Elem ElemOf(ScalarType type);
// Whether elements of `e` are model voxels as they lie (u8, u16, i16, f32): no widening on read.
bool IsModelElem(Elem e);

// Converts voxel_count elements at src (in the file's byte order) into out->data, which must
// already be allocated for out->type == ModelType(e).
void Convert(const uint8_t* src, Elem e, bool big_endian, Volume* out);

bool HostIsBigEndian();

// What `path` is, without blocking and without opening anything but a regular file or a
// directory: stat first (a device is never opened), then open(O_NONBLOCK) and fstat, so a path
// replaced by a FIFO in between cannot block either. Ok for a regular file (*is_dir false) or a
// directory (*is_dir true); a FIFO, socket or device is kUnsupported, naming what it is.
Status CheckVolumePath(const std::string& path, bool* is_dir);

// Reads bytes [offset, offset+length) of a regular file (opened O_NONBLOCK and checked with
// fstat: a FIFO, socket or device is refused, never read); length == UINT64_MAX means to the end.
// Errors name the path: missing file (kNotFound), short file (kCorrupt), not a file, I/O error.
Result<std::vector<uint8_t>> ReadFile(const std::string& path, uint64_t offset = 0,
                                      uint64_t length = UINT64_MAX);
uint64_t FileSize(const std::string& path);  // UINT64_MAX when it cannot be read

// Opens a regular file for reading as ReadFile does (stat first, then open with
// O_RDONLY|O_NONBLOCK|O_CLOEXEC and fstat: a FIFO, socket, device or directory is refused, never
// read); *fd is then the caller's to close, *st the open file's fstat. Errors name the path:
// kNotFound, kUnsupported (not a regular file), kIoError.
Status OpenRegularFile(const std::string& path, int* fd, struct stat* st);

// Reads the first lines of a regular file in growing pieces, for a header parser that must not
// read the voxels after the header: parse(head, whole, &ended) gets whole lines only (head ends
// with '\n' unless whole, when it is the entire file) and sets ended once it has seen the end of
// the header; it is called again with more lines until then or until the file ends. *file_size:
// the file's size. Errors are ReadFile's and parse's.
using HeadParser = std::function<Status(const std::vector<uint8_t>& head, bool whole, bool* ended)>;
Status ParseHead(const std::string& path, const HeadParser& parse, uint64_t* file_size);

// Where a reader finds its payload: `size` bytes of the file `name` from `offset` to its end. A
// reader that decodes them has them in memory at `data` (its own buffer, or `storage`); one that
// only locates them (LocateVoxels) has data == nullptr.
struct Payload {
  std::string name;
  uint64_t offset = 0;
  uint64_t size = 0;
  const uint8_t* data = nullptr;
  std::vector<uint8_t> storage;
  void Skip(uint64_t n) {  // n <= size
    offset += n;
    size -= n;
    if (data) data += n;
  }
};
// A detached data file `out->name`, whole: read into out->storage when `read`, else only its
// size. A failure to find it goes through `missing` (which names it as its header does).
Status LoadDataFile(bool read, const std::function<Status(const Status&)>& missing, Payload* out);

// Geometry only: checks type, dims and spacing as MakeVolume does (the same errors) and returns a
// volume with them and no data.
Result<Volume> MakeGeometry(ScalarType type, const Dims& dims, const Vec3d& spacing, std::string_view what);
// A raw reader's LocateVoxels answer: the geometry (MakeGeometry, with `origin`) and where the
// payload `in` lies in its file.
Status Located(ScalarType type, const Dims& dims, const Vec3d& spacing, const Vec3d& origin, bool big_endian,
               std::string_view what, const Payload& in, Volume* geometry, VoxelLayout* layout);

// The reader ReadVolume chooses for `path` (is_dir from CheckVolumePath), or its error for a name
// it does not know. kDicomFile: a .dcm file, read as the series in its directory.
enum class Format { kRaw, kDicomDir, kDicomFile, kNifti, kNrrd, kMetaImage, kVtk, kVti };
Result<Format> ChooseFormat(const std::string& path, const ReadOptions& options, bool is_dir);

// The readers' halves of LocateVoxels (volume/mapped.h): each parses only the header, with its
// reader's own code and so its errors, and fills *geometry (no data) and *layout (path as the
// header names it, not yet resolved; file_size; offset; byte order), or says with NotMappable why
// the voxels cannot be used as they lie.
Status LocateRaw(const std::string& path, const RawLayout& raw, Volume* geometry, VoxelLayout* layout);
Status LocateNrrd(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout);
Status LocateMetaImage(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout);
Status LocateNifti(const std::string& path, int64_t time, Volume* geometry, VoxelLayout* layout);
// kUnsupported: "PATH: WHY; `shastra convert PATH COPY.nrrd` writes a mappable copy".
Status NotMappable(const std::string& path, const std::string& why);

// Inflates a gzip or zlib stream that must hold exactly `expected` bytes.
// `what` names the source in errors ("CThead.raw.gz"). A time step of a 4D file: the stream's
// bytes [skip, skip + expected), the first `skip` dropped as they come; `more_follows` (not the
// last step) stops there instead of checking that the stream ends.
Result<std::vector<uint8_t>> Inflate(const uint8_t* data, size_t size, uint64_t expected,
                                     const std::string& what, uint64_t skip = 0, bool more_follows = false);

// The time step `time` of a file of `steps` (0 <= time < steps), else kInvalidArgument naming
// the path and the steps it has ("--time 5 is not one of its 3 time steps (0..2)").
Status CheckTime(const std::string& path, int64_t steps, int64_t time);
// Deflates as gzip (level 6) for writers.
Result<std::vector<uint8_t>> GzipCompress(const uint8_t* data, size_t size);

// Directory part of a path ("a/b/c.nhdr" -> "a/b/"; "c.nhdr" -> "").
std::string DirName(const std::string& path);
std::string Lower(std::string_view s);
std::string Trim(std::string_view s);
bool EndsWith(std::string_view s, std::string_view suffix);

}  // namespace shastra::io

#endif  // SHASTRA_VOLUME_IO_INTERNAL_H_
