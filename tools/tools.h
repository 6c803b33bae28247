// tools/tools.h — the command-line front doors of every role and tool (`shastra render`,
// `phantom`, `info`, `slice`, `iso`, `kernel`, `renderd`, `session`, `poly`, `ls`, `spawn`): each
// turns its flags (base/flags.h) into a configuration and makes one library call. Nothing below
// tools/ includes this header.
#ifndef SHASTRA_TOOLS_TOOLS_H_
#define SHASTRA_TOOLS_TOOLS_H_

#include <optional>
#include <string>
#include <vector>

#include "base/flags.h"
#include "base/status.h"
#include "volume/volume.h"
#include "xdr/limits.h"

namespace shastra {

// One role or tool of the binary; main.cc holds the table.
struct Tool {
  const char* name;
  const char* summary;
  int (*run)(int argc, char** argv);  // argv[0] is the tool name
  bool hidden = false;                // started by shastra itself: not listed, no "did you mean"
};
const std::vector<Tool>& AllTools();

int RunPhantom(int argc, char** argv);
int RunInfo(int argc, char** argv);
int RunRender(int argc, char** argv);
int RunSlice(int argc, char** argv);
int RunIso(int argc, char** argv);
int RunConvert(int argc, char** argv);
int RunRenderd(int argc, char** argv);
int RunKernel(int argc, char** argv);
int RunLs(int argc, char** argv);
int RunSpawn(int argc, char** argv);
int RunPoly(int argc, char** argv);
int RunSession(int argc, char** argv);

// --secret-file F read into *secret (left empty without the flag); an exit code on error.
std::optional<int> ReadSecretFlag(const char* tool, const ParsedArgs& args, std::string* secret);

// The connection limits every daemon (kernel, renderd, session) accepts: --max-connections,
// --max-connections-per-peer, --message-deadline-ms; ReadNetLimits fills *limits from them
// (defaults: xdr::Limits(), the environment's). An exit code on error.
const std::vector<FlagSpec>& NetLimitFlags();
ToolSpec WithNetLimits(ToolSpec spec);  // spec with NetLimitFlags() added
std::optional<int> ReadNetLimits(const char* tool, const ParsedArgs& args, xdr::NetLimits* limits);
// WithNetLimits adds --log-level and --log too; ReadLogFlags applies them (base/log.h): a bad
// level is a usage error, a file that cannot be opened an error naming it.
std::optional<int> ReadLogFlags(const char* tool, const ParsedArgs& args);

// The flags every tool that reads a volume accepts: --raw WxHxD:TYPE[:le|be], --spacing sx,sy,sz.
const std::vector<FlagSpec>& VolumeFlags();
// Reads the volume named by `path` honouring VolumeFlags() in `args`.
Result<Volume> LoadVolume(const ParsedArgs& args, const std::string& path);
// What VolumeFlags() in `args` ask of a reader.
Result<ReadOptions> ReadOptionsFrom(const ParsedArgs& args);

}  // namespace shastra

#endif  // SHASTRA_TOOLS_TOOLS_H_
