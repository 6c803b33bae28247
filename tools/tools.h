// tools/tools.h — the command-line front doors (`shastra render`, `phantom`, `info`, `slice`,
// `iso`) and the small argument parser they share, so that every tool has the same --help,
// the same error format ("shastra TOOL: error: ...") and the same exit codes.
#ifndef SHASTRA_TOOLS_TOOLS_H_
#define SHASTRA_TOOLS_TOOLS_H_

#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"
#include "volume/volume.h"

namespace shastra {

enum ExitCode : int { kExitOk = 0, kExitFailure = 1, kExitUsage = 2 };

// One role or tool of the binary; main.cc holds the table.
struct Tool {
  const char* name;
  const char* summary;
  int (*run)(int argc, char** argv);  // argv[0] is the tool name
};
const std::vector<Tool>& AllTools();

int RunPhantom(int argc, char** argv);
int RunInfo(int argc, char** argv);
int RunRender(int argc, char** argv);
int RunSlice(int argc, char** argv);
int RunIso(int argc, char** argv);
int RunRenderd(int argc, char** argv);
int RunKernel(int argc, char** argv);
int RunLs(int argc, char** argv);
int RunSpawn(int argc, char** argv);
int RunPoly(int argc, char** argv);
int RunSession(int argc, char** argv);

// ---- argument parsing --------------------------------------------------------------------------

struct FlagSpec {
  const char* name;     // without the leading "--"
  const char* arg;      // placeholder for the value ("FILE"), or nullptr for a switch
  const char* help;     // one line
  bool repeatable = false;
};

struct ToolSpec {
  const char* name;      // "render"
  const char* usage;     // "FILE -o OUT.png [options]"
  const char* summary;   // one paragraph
  std::vector<FlagSpec> flags;
  int min_positional = 0;
  int max_positional = 0;
  const char* short_o = nullptr;  // flag that "-o" abbreviates, e.g. "output"
};

class ParsedArgs {
 public:
  bool has(const std::string& name) const { return values_.count(name) != 0; }
  std::string get(const std::string& name, const std::string& fallback = "") const;
  const std::vector<std::string>& all(const std::string& name) const;
  const std::vector<std::string>& positional() const { return positional_; }
  // The flag's value as a number (`fallback` without the flag), with errors that name the flag
  // as ParseInt and ParseDouble do.
  Result<long long> Int(const std::string& name, long long fallback, long long lo, long long hi) const;
  Result<double> Double(const std::string& name, double fallback) const;

 private:
  friend std::optional<int> ParseArgs(const ToolSpec&, int, char**, ParsedArgs*);
  std::map<std::string, std::vector<std::string>> values_;
  std::vector<std::string> positional_;
};

// Parses argv (argv[0] = tool name). Returns an exit code when the tool must stop now: kExitOk
// after printing --help, kExitUsage after printing an error (unknown flag with a "did you mean",
// missing value, wrong number of arguments). std::nullopt means: go on.
std::optional<int> ParseArgs(const ToolSpec& spec, int argc, char** argv, ParsedArgs* out);
void PrintHelp(const ToolSpec& spec);

// Print "shastra TOOL: error: MESSAGE" (+ a hint for usage errors) and return the exit code.
int UsageError(const char* tool, const std::string& message);
int Fail(const char* tool, const Status& status);
int Fail(const char* tool, const std::string& message);

// The closest of `candidates` to `word` by edit distance, or "" when none is close.
std::string Closest(std::string_view word, const std::vector<std::string>& candidates);

// Number parsing with errors that name the flag: ParseInt("--threads", "x") fails with
// "--threads: 'x' is not a whole number".
Result<long long> ParseInt(std::string_view flag, std::string_view text, long long lo, long long hi);
Result<double> ParseDouble(std::string_view flag, std::string_view text);
// "512x512" -> {512, 512}; "64x64x32" -> three.
Result<std::vector<long long>> ParseSize(std::string_view flag, std::string_view text, int parts);
// "1,2,3" -> three doubles (count must match `parts`, or any count when parts == 0).
Result<std::vector<double>> ParseList(std::string_view flag, std::string_view text, int parts);

// --secret-file F read into *secret (left empty without the flag); an exit code on error.
std::optional<int> ReadSecretFlag(const char* tool, const ParsedArgs& args, std::string* secret);

// The flags every tool that reads a volume accepts: --raw WxHxD:TYPE[:le|be], --spacing sx,sy,sz.
const std::vector<FlagSpec>& VolumeFlags();
// Reads the volume named by `path` honouring VolumeFlags() in `args`.
Result<Volume> LoadVolume(const ParsedArgs& args, const std::string& path);

}  // namespace shastra

#endif  // SHASTRA_TOOLS_TOOLS_H_
