// Helpers shared by the volume readers and writers (not part of the public interface).
#ifndef SHASTRA_VOLUME_IO_INTERNAL_H_
#define SHASTRA_VOLUME_IO_INTERNAL_H_

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "volume/volume.h"

namespace shastra::io {

// Element types as they appear in files; converted to the four model types on read.
enum class Elem { kI8, kU8, kI16, kU16, kI32, kU32, kI64, kU64, kF32, kF64 };
size_t ElemSize(Elem e);
const char* ElemName(Elem e);
// u8 -> u8, i8/i16 -> i16, u16 -> u16, everything wider -> f32.
ScalarType ModelType(Elem e);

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

// Inflates a gzip or zlib stream that must hold exactly `expected` bytes.
// `what` names the source in errors ("CThead.raw.gz").
Result<std::vector<uint8_t>> Inflate(const uint8_t* data, size_t size, uint64_t expected,
                                     const std::string& what);
// Deflates as gzip (level 6) for writers.
Result<std::vector<uint8_t>> GzipCompress(const uint8_t* data, size_t size);

// Directory part of a path ("a/b/c.nhdr" -> "a/b/"; "c.nhdr" -> "").
std::string DirName(const std::string& path);
std::string Lower(std::string_view s);
std::string Trim(std::string_view s);
bool EndsWith(std::string_view s, std::string_view suffix);

}  // namespace shastra::io

#endif  // SHASTRA_VOLUME_IO_INTERNAL_H_
