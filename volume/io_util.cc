#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include "base/populate.h"
#include "volume/io_internal.h"

namespace shastra::io {

size_t ElemSize(Elem e) {
  switch (e) {
    case Elem::kI8: case Elem::kU8: return 1;
    case Elem::kI16: case Elem::kU16: return 2;
    case Elem::kI32: case Elem::kU32: case Elem::kF32: return 4;
    case Elem::kI64: case Elem::kU64: case Elem::kF64: return 8;
  }
  return 1;
}

const char* ElemName(Elem e) {
  static const char* kNames[] = {"int8", "uint8", "int16", "uint16", "int32",
                                 "uint32", "int64", "uint64", "float32", "float64"};
  return kNames[static_cast<int>(e)];
}

ScalarType ModelType(Elem e) {
  switch (e) {
    case Elem::kU8: return ScalarType::kU8;
    case Elem::kI8: case Elem::kI16: return ScalarType::kI16;
    case Elem::kU16: return ScalarType::kU16;
    default: return ScalarType::kF32;
  }
}

Elem ElemOf(ScalarType type) {
  switch (type) {
    case ScalarType::kU8: return Elem::kU8;
    case ScalarType::kU16: return Elem::kU16;
    case ScalarType::kI16: return Elem::kI16;
    case ScalarType::kF32: return Elem::kF32;
  }
  return Elem::kU8;
}

bool IsModelElem(Elem e) { return e == ElemOf(ModelType(e)); }

bool HostIsBigEndian() {
  const uint16_t probe = 1;
  uint8_t first;
  std::memcpy(&first, &probe, 1);
  return first == 0;
}

namespace {

template <typename T>
T Load(const uint8_t* p, bool swap) {
  uint8_t b[sizeof(T)];
  std::memcpy(b, p, sizeof(T));
  if (swap) std::reverse(b, b + sizeof(T));
  T v;
  std::memcpy(&v, b, sizeof(T));
  return v;
}

template <typename In, typename Out>
void ConvertLoop(const uint8_t* src, uint64_t n, bool swap, Out* dst) {
  for (uint64_t i = 0; i < n; ++i) dst[i] = static_cast<Out>(Load<In>(src + i * sizeof(In), swap));
}

}  // namespace

void Convert(const uint8_t* src, Elem e, bool big_endian, Volume* out) {
  const bool swap = big_endian != HostIsBigEndian();
  const uint64_t n = out->voxel_count();
  switch (e) {
    case Elem::kU8: std::memcpy(out->data.data(), src, n); break;
    case Elem::kI8: ConvertLoop<int8_t>(src, n, false, out->as<int16_t>()); break;
    case Elem::kI16: ConvertLoop<int16_t>(src, n, swap, out->as<int16_t>()); break;
    case Elem::kU16: ConvertLoop<uint16_t>(src, n, swap, out->as<uint16_t>()); break;
    case Elem::kI32: ConvertLoop<int32_t>(src, n, swap, out->as<float>()); break;
    case Elem::kU32: ConvertLoop<uint32_t>(src, n, swap, out->as<float>()); break;
    case Elem::kI64: ConvertLoop<int64_t>(src, n, swap, out->as<float>()); break;
    case Elem::kU64: ConvertLoop<uint64_t>(src, n, swap, out->as<float>()); break;
    case Elem::kF32: ConvertLoop<float>(src, n, swap, out->as<float>()); break;
    case Elem::kF64: ConvertLoop<double>(src, n, swap, out->as<float>()); break;
  }
}

uint64_t FileSize(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0 || !S_ISREG(st.st_mode)) return UINT64_MAX;
  return static_cast<uint64_t>(st.st_size);
}

namespace {

// A file descriptor closed when it goes out of scope.
struct Fd {
  int fd = -1;
  ~Fd() {
    if (fd >= 0) ::close(fd);
  }
};

// "a FIFO", "a socket", ... for an error message; nullptr for the kinds a volume may be.
const char* RefusedKind(mode_t mode) {
  if (S_ISREG(mode) || S_ISDIR(mode)) return nullptr;
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISSOCK(mode)) return "a socket";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  return "not a regular file";
}

Status RefuseKind(const std::string& path, const char* kind) {
  return Unsupported(path + ": is " + std::string(kind) +
                     "; only regular files and DICOM directories are read as volumes");
}

// Opens a regular file or a directory for reading without blocking (see CheckVolumePath).
Status OpenChecked(const std::string& path, Fd* fd, struct stat* st) {
  if (::stat(path.c_str(), st) != 0) return NotFound(path + ": " + std::strerror(errno) + "; check the path");
  if (const char* kind = RefusedKind(st->st_mode)) return RefuseKind(path, kind);
  fd->fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC | O_NOCTTY);
  if (fd->fd < 0) return IoError(path + ": cannot open: " + std::strerror(errno));
  if (::fstat(fd->fd, st) != 0) return IoError(path + ": cannot examine: " + std::strerror(errno));
  if (const char* kind = RefusedKind(st->st_mode)) return RefuseKind(path, kind);
  return Status::Ok();
}

}  // namespace

Status OpenRegularFile(const std::string& path, int* fd, struct stat* st) {
  Fd file;
  SHASTRA_RETURN_IF_ERROR(OpenChecked(path, &file, st));
  if (S_ISDIR(st->st_mode)) return Unsupported(path + ": is a directory, not a regular file");
  *fd = file.fd;
  file.fd = -1;
  return Status::Ok();
}

Status ParseHead(const std::string& path, const HeadParser& parse, uint64_t* file_size) {
  const uint64_t size = FileSize(path);
  if (size == UINT64_MAX) {
    auto probe = ReadFile(path, 0, 0);
    return probe.ok() ? IoError(path + ": cannot read") : probe.status();
  }
  *file_size = size;
  for (uint64_t want = uint64_t{64} << 10;; want *= 4) {
    auto head = ReadFile(path, 0, std::min(want, size));
    if (!head.ok()) return head.status();
    const bool whole = head->size() == size;
    if (!whole) {  // whole lines only: cut after the last '\n'
      size_t keep = head->size();
      while (keep > 0 && head.value()[keep - 1] != '\n') --keep;
      head->resize(keep);
    }
    bool ended = false;
    SHASTRA_RETURN_IF_ERROR(parse(head.value(), whole, &ended));
    if (ended || whole) return Status::Ok();
  }
}

Status CheckVolumePath(const std::string& path, bool* is_dir) {
  Fd fd;
  struct stat st;
  SHASTRA_RETURN_IF_ERROR(OpenChecked(path, &fd, &st));
  *is_dir = S_ISDIR(st.st_mode);
  return Status::Ok();
}

Result<std::vector<uint8_t>> ReadFile(const std::string& path, uint64_t offset, uint64_t length) {
  Fd fd;
  struct stat st;
  SHASTRA_RETURN_IF_ERROR(OpenChecked(path, &fd, &st));
  if (S_ISDIR(st.st_mode)) return InvalidArgument(path + ": is a directory, expected a file");
  uint64_t size = static_cast<uint64_t>(st.st_size);
  if (offset > size) {
    return Corrupt(path + ": file has " + std::to_string(size) + " bytes, fewer than the " +
                   std::to_string(offset) + "-byte header/skip");
  }
  if (length == UINT64_MAX) length = size - offset;
  if (length > size - offset) {
    return Corrupt(path + ": file is truncated: " + std::to_string(size - offset) +
                   " data bytes, expected " + std::to_string(length));
  }
  if (length > kMaxVolumeBytes) return TooLarge(path + ": file is larger than 64 GiB");
  std::vector<uint8_t> buf = ResidentZeros(length);  // not a fault per page as it is read
  uint64_t got = 0;
  while (got < length) {
    const ssize_t n = ::pread(fd.fd, buf.data() + got, length - got, static_cast<off_t>(offset + got));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      return IoError(path + ": read failed after " + std::to_string(got) + " bytes" +
                     (n < 0 ? std::string(": ") + std::strerror(errno) : std::string(" (the file shrank)")));
    }
    got += static_cast<uint64_t>(n);
  }
  return buf;
}

Result<std::vector<uint8_t>> Inflate(const uint8_t* data, size_t size, uint64_t expected,
                                     const std::string& what, uint64_t skip, bool more_follows) {
  if (expected > kMaxVolumeBytes) return TooLarge(what + ": decompressed size is larger than 64 GiB");
  // The output grows as data arrive rather than trusting `expected` up front: a few bytes whose
  // header claims a huge volume must fail as truncated, not allocate (or die of bad_alloc).
  std::vector<uint8_t> out(std::min<uint64_t>(expected, uint64_t{size} * 4 + (1u << 20)));
  // The first `skip` bytes (earlier time steps) pass through a small buffer and are dropped.
  std::vector<uint8_t> discard(skip > 0 ? std::min<uint64_t>(skip, 1u << 18) : 0);
  const uint64_t end = skip + expected;
  z_stream zs;
  std::memset(&zs, 0, sizeof zs);
  if (inflateInit2(&zs, 15 + 32) != Z_OK) return Internal("zlib inflateInit2 failed");
  uint64_t produced = 0;  // of the whole stream, the skipped bytes included
  size_t consumed = 0;
  // zlib counts in uInt; feed and drain in chunks so that volumes above 4 GiB work.
  const uInt kChunk = 1u << 30;
  uint8_t spill[64];
  bool overflow = false;
  std::string damage;
  while (true) {
    if (produced >= end && more_follows) break;  // the rest is later time steps'
    if (zs.avail_in == 0 && consumed < size) {
      zs.next_in = const_cast<Bytef*>(data + consumed);
      zs.avail_in = static_cast<uInt>(std::min<size_t>(kChunk, size - consumed));
      consumed += zs.avail_in;
    }
    const bool into_spill = produced >= end;
    if (produced < skip) {
      zs.next_out = discard.data();
      zs.avail_out = static_cast<uInt>(std::min<uint64_t>(discard.size(), skip - produced));
    } else if (!into_spill) {
      const uint64_t at = produced - skip;
      if (at == out.size()) out.resize(std::min<uint64_t>(expected, uint64_t{out.size()} * 2));
      zs.next_out = out.data() + at;
      zs.avail_out = static_cast<uInt>(std::min<uint64_t>(kChunk, out.size() - at));
    } else {
      zs.next_out = spill;
      zs.avail_out = sizeof spill;
    }
    const uInt before_out = zs.avail_out;
    const int rc = inflate(&zs, Z_NO_FLUSH);
    const uInt got = before_out - zs.avail_out;
    if (into_spill && got > 0) {
      overflow = true;
      break;
    }
    produced += got;
    const bool input_done = zs.avail_in == 0 && consumed >= size;
    if (rc == Z_STREAM_END) {
      if (produced >= end || input_done) break;  // done (bytes after the stream are ignored)
      if (inflateReset(&zs) != Z_OK) break;      // a further gzip member follows
      continue;
    }
    if (rc == Z_OK && got == 0 && input_done) break;  // input ended mid-stream
    if (rc == Z_BUF_ERROR && input_done) break;
    if (rc != Z_OK && rc != Z_BUF_ERROR) {
      damage = zs.msg ? zs.msg : ("code " + std::to_string(rc));
      break;
    }
  }
  inflateEnd(&zs);
  if (!damage.empty()) {
    return Corrupt(what + ": compressed data is damaged (zlib: " + damage + ") after " +
                   std::to_string(produced) + " of " + std::to_string(end) + " bytes");
  }
  if (overflow) {
    return Corrupt(what + ": decompresses to more than the " + std::to_string(end) +
                   " bytes that the header's sizes and type give; check the sizes and type");
  }
  if (produced < end) {
    return Corrupt(what + ": compressed data is truncated: it holds " + std::to_string(produced) +
                   " of the " + std::to_string(end) + " bytes expected");
  }
  return out;
}

Status CheckTime(const std::string& path, int64_t steps, int64_t time) {
  if (time >= 0 && time < steps) return Status::Ok();
  return InvalidArgument(path + ": --time " + std::to_string(time) + " is not one of its " +
                         (steps == 1 ? std::string("1 time step (0)") :
                                       std::to_string(steps) + " time steps (0.." + std::to_string(steps - 1) + ")"));
}

Result<std::vector<uint8_t>> GzipCompress(const uint8_t* data, size_t size) {
  z_stream zs;
  std::memset(&zs, 0, sizeof zs);
  if (deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) != Z_OK) {
    return Internal("zlib deflateInit2 failed");
  }
  std::vector<uint8_t> out;
  const size_t kChunk = 1 << 20;
  size_t fed = 0;
  int rc;
  do {
    if (zs.avail_in == 0 && fed < size) {
      zs.next_in = const_cast<Bytef*>(data + fed);
      zs.avail_in = static_cast<uInt>(std::min<size_t>(1u << 30, size - fed));
      fed += zs.avail_in;
    }
    size_t old = out.size();
    out.resize(old + kChunk);
    zs.next_out = out.data() + old;
    zs.avail_out = static_cast<uInt>(kChunk);
    rc = deflate(&zs, fed >= size ? Z_FINISH : Z_NO_FLUSH);
    out.resize(old + kChunk - zs.avail_out);
  } while (rc != Z_STREAM_END && rc != Z_STREAM_ERROR);
  deflateEnd(&zs);
  if (rc != Z_STREAM_END) return Internal("zlib deflate failed");
  return out;
}

namespace {

// The output NotMappable suggests: beside the input, its extension replaced ("a/scan.nii.gz" ->
// "a/scan-raw.nrrd"), never the input's own name.
std::string CopyName(std::string path) {
  while (path.size() > 1 && path.back() == '/') path.pop_back();
  const std::string lower = Lower(path);
  for (const char* ext : {".nii.gz", ".nii", ".nrrd", ".nhdr", ".mhd", ".mha", ".dcm"}) {
    if (EndsWith(lower, ext)) {
      path.resize(path.size() - std::strlen(ext));
      break;
    }
  }
  return path + "-raw.nrrd";
}

}  // namespace

Status NotMappable(const std::string& path, const std::string& why) {
  return Unsupported(path + ": " + why + "; `shastra convert " + path + " " + CopyName(path) +
                     "` writes a mappable copy");
}

std::string DirName(const std::string& path) {
  auto slash = path.rfind('/');
  return slash == std::string::npos ? "" : path.substr(0, slash + 1);
}

std::string Lower(std::string_view s) {
  std::string out(s);
  for (auto& c : out) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

std::string Trim(std::string_view s) {
  size_t a = 0, b = s.size();
  while (a < b && std::isspace(static_cast<unsigned char>(s[a]))) ++a;
  while (b > a && std::isspace(static_cast<unsigned char>(s[b - 1]))) --b;
  return std::string(s.substr(a, b - a));
}

bool EndsWith(std::string_view s, std::string_view suffix) {
  return s.size() >= suffix.size() && s.substr(s.size() - suffix.size()) == suffix;
}

Status LoadDataFile(bool read, const std::function<Status(const Status&)>& missing, Payload* out) {
  if (read) {
    auto d = ReadFile(out->name);
    if (!d.ok()) return missing(d.status());
    out->storage = std::move(d.value());
    out->data = out->storage.data();
    out->size = out->storage.size();
    return Status::Ok();
  }
  const uint64_t size = FileSize(out->name);
  if (size == UINT64_MAX) {
    auto probe = ReadFile(out->name, 0, 0);
    return missing(probe.ok() ? IoError(out->name + ": cannot read") : probe.status());
  }
  out->size = size;
  return Status::Ok();
}

}  // namespace shastra::io
