// renderd/source.h — the files a render server reads volume blocks from itself (data by
// reference: renderd --data-root).
//
// A mode 2 cell request names the file its client read the volume from (path, size, where the
// voxels start). When this server sees the same file — under one of its data roots, a
// regular file of the same size — it maps it and reads the blocks it lacks from it, checking each
// against the hash the client named; otherwise the request is answered with kUnavailable (ERROR
// 13 on the wire) naming why, and the client sends the blocks. A path is judged after resolving
// every link and "..": a client never reads outside the data roots, whatever it names.
// A server started without --data-root reads no file.
//
// Loop thread only (not thread-safe); the mappings it hands out stay valid while anyone holds them.
#ifndef SHASTRA_RENDERD_SOURCE_H_
#define SHASTRA_RENDERD_SOURCE_H_

#include <list>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "volume/mapped.h"
#include "xdr/messages.h"

namespace shastra {

class SourceFiles {
 public:
  // The directories as given; Resolve turns them into real paths (an error names one that is
  // not a readable directory).
  static Result<std::vector<std::string>> Resolve(const std::vector<std::string>& dirs);
  explicit SourceFiles(std::vector<std::string> real_dirs) : dirs_(std::move(real_dirs)) {}
  bool enabled() const { return !dirs_.empty(); }
  const std::vector<std::string>& dirs() const { return dirs_; }
  // The file the source names, mapped: kUnavailable when this server reads no files, the path is
  // outside its data roots, cannot be opened, is not a regular file, or has another size
  // than the client's.
  Result<std::shared_ptr<const MappedFile>> Open(const xdr::WireSource& source);
  static constexpr size_t kMaxOpen = 16;  // files kept mapped, the least recently used unmapped

 private:
  std::vector<std::string> dirs_;
  std::list<std::shared_ptr<const MappedFile>> open_;  // front: most recently used
};

}  // namespace shastra

#endif  // SHASTRA_RENDERD_SOURCE_H_
