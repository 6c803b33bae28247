// base/flags.h — the command-line flag parser every role and tool of the binary shares, so that
// each has the same --help, the same error format ("shastra TOOL: error: ...") and the same exit
// codes; and number parsing whose errors name the flag.
//
// Plain functions on argv; no global state. ParseArgs prints --help and usage errors itself (to
// stdout and stderr) and returns the exit code to stop with.
#ifndef SHASTRA_BASE_FLAGS_H_
#define SHASTRA_BASE_FLAGS_H_

#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"

namespace shastra {

enum ExitCode : int { kExitOk = 0, kExitFailure = 1, kExitUsage = 2 };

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

}  // namespace shastra

#endif  // SHASTRA_BASE_FLAGS_H_
