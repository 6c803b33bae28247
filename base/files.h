// base/files.h — replacing a file so that a crash never leaves half of it.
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

}  // namespace shastra

#endif  // SHASTRA_BASE_FILES_H_
