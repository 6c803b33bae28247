// base/files.h — replacing a file so that a crash never leaves half of it; whether a path lies
// under a directory.
//
// ReplaceFile writes the new contents to a temporary file beside the old one (PATH.tmpPID, so two
// processes replacing the same file do not clash), flushes it to disk, renames it over PATH and
// syncs the directory: after a crash PATH is the old file or the new one, whole. Errors are
// kIoError naming the file and what to check; the temporary file is removed on failure. Every
// step goes through an Env (base/env.h), so tests can fail or cut each write, sync and rename.
#ifndef SHASTRA_BASE_FILES_H_
#define SHASTRA_BASE_FILES_H_

#include <string>
#include <string_view>

#include "base/status.h"

namespace shastra {
class Env;
}

namespace shastra {

Status ReplaceFile(const std::string& path, std::string_view contents, int mode = 0644);
Status ReplaceFile(Env* env, const std::string& path, std::string_view contents, int mode = 0644);

// The canonical absolute name of an existing path (every link and ".." resolved: realpath(3)),
// or the reason alone (kNotFound when something on the way does not exist, else kIoError): the
// caller names the path, quoted as it must be.
Result<std::string> RealPath(const std::string& path);
// Whether the canonical path `path` is the canonical directory `root` or lies below it (data
// roots: what another participant's or a client's path may reach).
bool PathUnder(const std::string& path, const std::string& root);

}  // namespace shastra

#endif  // SHASTRA_BASE_FILES_H_
