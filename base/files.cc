// base/files.cc — atomic file replacement (base/files.h).
#include "base/files.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>

namespace shastra {

Status ReplaceFile(const std::string& path, std::string_view contents, int mode) {
  const std::string tmp = path + ".tmp" + std::to_string(::getpid());
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, mode);
  if (fd < 0) {
    return IoError("cannot write " + Quote(tmp, 200) + ": " + std::strerror(errno) +
                   "; check the directory exists and is writable");
  }
  size_t at = 0;
  bool ok = true;
  while (ok && at < contents.size()) {
    const ssize_t k = ::write(fd, contents.data() + at, contents.size() - at);
    if (k < 0 && errno == EINTR) continue;
    ok = k > 0;
    if (ok) at += static_cast<size_t>(k);
  }
  ok = ok && ::fsync(fd) == 0;
  const int write_errno = errno;
  ::close(fd);
  if (!ok) {
    ::unlink(tmp.c_str());
    return IoError("cannot write " + Quote(tmp, 200) + ": " + std::strerror(write_errno) + "; check the disk has room");
  }
  if (::rename(tmp.c_str(), path.c_str()) != 0) {
    const int e = errno;
    ::unlink(tmp.c_str());
    return IoError("cannot replace " + Quote(path, 200) + ": " + std::strerror(e));
  }
  // The rename itself must be on disk before anything that relies on the new file (a journal
  // emptied after a snapshot).
  const std::string dir = std::filesystem::path(path).parent_path().string();
  const int dfd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  const bool synced = dfd >= 0 && ::fsync(dfd) == 0;
  const int sync_errno = errno;
  if (dfd >= 0) ::close(dfd);
  if (!synced) {
    return IoError((dir.empty() ? std::string(".") : dir) + ": cannot sync the directory: " + std::strerror(sync_errno));
  }
  return Status::Ok();
}

}  // namespace shastra
