// base/files.cc — atomic file replacement (base/files.h).
#include "base/files.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <climits>
#include <cstdlib>
#include <cstring>
#include <filesystem>

#include "base/env.h"

namespace shastra {

Status ReplaceFile(const std::string& path, std::string_view contents, int mode) {
  return ReplaceFile(DefaultEnv(), path, contents, mode);
}

Status ReplaceFile(Env* env, const std::string& path, std::string_view contents, int mode) {
  const std::string tmp = path + ".tmp" + std::to_string(::getpid());
  // Created afresh, never through a link someone left at the temporary name.
  env->Unlink(tmp);
  auto fd = env->Open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_NOFOLLOW, mode);
  if (!fd.ok()) {
    return IoError("cannot write " + Quote(tmp, 200) + ": " + fd.status().message() +
                   "; check the directory exists and is writable");
  }
  Status st = env->Write(fd.value(), contents.data(), contents.size());
  if (st.ok()) st = env->Sync(fd.value());
  env->Close(fd.value());
  if (!st.ok()) {
    env->Unlink(tmp);
    return IoError("cannot write " + Quote(tmp, 200) + ": " + st.message() + "; check the disk has room");
  }
  if (Status r = env->Rename(tmp, path); !r.ok()) {
    env->Unlink(tmp);
    return IoError("cannot replace " + Quote(path, 200) + ": " + r.message());
  }
  // The rename itself must be on disk before anything that relies on the new file (a journal
  // emptied after a snapshot).
  const std::string parent = std::filesystem::path(path).parent_path().string();
  const std::string dir = parent.empty() ? "." : parent;
  auto dfd = env->Open(dir, O_RDONLY | O_DIRECTORY, 0);
  Status synced = dfd.ok() ? env->Sync(dfd.value()) : dfd.status();
  if (dfd.ok()) env->Close(dfd.value());
  if (!synced.ok()) return IoError(dir + ": cannot sync the directory: " + synced.message());
  return Status::Ok();
}

Result<std::string> RealPath(const std::string& path) {
  char buf[PATH_MAX];
  if (!::realpath(path.c_str(), buf)) return Status(errno == ENOENT ? Code::kNotFound : Code::kIoError, std::strerror(errno));
  return std::string(buf);
}

bool PathUnder(const std::string& path, const std::string& root) {
  if (root == "/") return !path.empty() && path[0] == '/';
  return path == root ||
         (path.size() > root.size() && path.compare(0, root.size(), root) == 0 && path[root.size()] == '/');
}

}  // namespace shastra
