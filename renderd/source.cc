// renderd/source.cc — files a render server reads blocks from (renderd/source.h).
#include "renderd/source.h"

#include <sys/stat.h>

#include <filesystem>

#include "base/files.h"

namespace shastra {

Result<std::vector<std::string>> SourceFiles::Resolve(const std::vector<std::string>& dirs) {
  std::vector<std::string> out;
  for (const auto& d : dirs) {
    auto real = RealPath(d);
    struct stat st;
    if (!real.ok() || ::stat(real->c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
      return InvalidArgument("--data-root " + Quote(d) + " is not a directory" +
                             (real.ok() ? "" : " (" + real.status().message() + ")") +
                             "; name a directory holding volumes the clients also see");
    }
    out.push_back(real.value());
  }
  return out;
}

Result<std::shared_ptr<const MappedFile>> SourceFiles::Open(const xdr::WireSource& source) {
  const std::string named = Quote(source.path, 200);
  if (dirs_.empty()) {
    return Unavailable("this server reads no files (it was started without --data-root), so it cannot read " + named +
                       "; the client sends the blocks");
  }
  // Whether a path outside the data roots exists is nobody's business: both answers are
  // the same.
  const auto under_dirs = [&](const std::string& path) {
    bool allowed = false;
    for (const auto& d : dirs_) allowed = allowed || PathUnder(path, d);
    return allowed;
  };
  const Status outside = Unavailable(named + " is not under this server's --data-root; the client sends the blocks");
  auto real = RealPath(source.path);
  if (!real.ok()) {
    if (!under_dirs(std::filesystem::path(source.path).lexically_normal().string())) return outside;
    return Unavailable("cannot open " + named + " here: " + real.status().message() + "; the client sends the blocks");
  }
  if (!under_dirs(real.value())) return outside;
  std::shared_ptr<const MappedFile> file;
  for (auto it = open_.begin(); it != open_.end(); ++it) {
    if ((*it)->path() != real.value()) continue;
    if ((*it)->Changed()) {
      open_.erase(it);  // replaced or rewritten: map it again (holders keep the old mapping)
    } else {
      file = *it;
      open_.splice(open_.begin(), open_, it);
    }
    break;
  }
  if (!file) {
    auto opened = MappedFile::Open(real.value());
    if (!opened.ok()) return Unavailable("cannot read " + named + " here: " + opened.status().message() + "; the client sends the blocks");
    file = opened.value();
    open_.push_front(file);
    if (open_.size() > kMaxOpen) open_.pop_back();
  }
  if (file->size() != source.size) {
    return Unavailable(named + " is " + std::to_string(file->size()) + " bytes here, " + std::to_string(source.size) +
                       " at the client: not the same file; the client sends the blocks");
  }
  return file;
}

}  // namespace shastra
