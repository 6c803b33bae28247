#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>

#include "base/flags.h"

namespace shastra {

namespace {
const std::vector<std::string> kEmpty;

size_t EditDistance(std::string_view a, std::string_view b) {
  std::vector<size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (size_t j = 1; j <= b.size(); ++j) {
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (a[i - 1] != b[j - 1])});
    }
    std::swap(prev, cur);
  }
  return prev[b.size()];
}
}  // namespace

std::string ParsedArgs::get(const std::string& name, const std::string& fallback) const {
  auto it = values_.find(name);
  return it == values_.end() || it->second.empty() ? fallback : it->second.back();
}

Result<long long> ParsedArgs::Int(const std::string& name, long long fallback, long long lo, long long hi) const {
  if (!has(name)) return fallback;
  return ParseInt("--" + name, get(name), lo, hi);
}

Result<double> ParsedArgs::Double(const std::string& name, double fallback) const {
  if (!has(name)) return fallback;
  return ParseDouble("--" + name, get(name));
}

const std::vector<std::string>& ParsedArgs::all(const std::string& name) const {
  auto it = values_.find(name);
  return it == values_.end() ? kEmpty : it->second;
}

std::string Closest(std::string_view word, const std::vector<std::string>& candidates) {
  std::string best;
  size_t best_d = std::max<size_t>(2, word.size() / 3) + 1;
  for (const auto& c : candidates) {
    size_t d = EditDistance(word, c);
    if (c.rfind(word, 0) == 0 && word.size() >= 3) d = std::min<size_t>(d, 1);
    if (d < best_d) best_d = d, best = c;
  }
  return best;
}

void PrintHelp(const ToolSpec& spec) {
  std::printf("usage: shastra %s %s\n\n%s\n", spec.name, spec.usage, spec.summary);
  if (!spec.flags.empty()) std::printf("\noptions:\n");
  for (const auto& f : spec.flags) {
    std::string left = std::string("--") + f.name;
    if (spec.short_o && std::string(spec.short_o) == f.name) left = "-o, " + left;
    if (f.arg) left += std::string(" ") + f.arg;
    std::printf("  %-28s %s%s\n", left.c_str(), f.help, f.repeatable ? " (repeatable)" : "");
  }
  std::printf("  %-28s %s\n", "--help", "show this help");
  std::printf("\nSee man shastra-%s for details.\n", spec.name);
}

std::optional<int> ParseArgs(const ToolSpec& spec, int argc, char** argv, ParsedArgs* out) {
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--help" || a == "-h") {
      PrintHelp(spec);
      return kExitOk;
    }
    if (a == "-o" && spec.short_o) a = std::string("--") + spec.short_o;
    if (a.size() > 2 && a.rfind("--", 0) == 0) {
      std::string name = a.substr(2), value;
      bool has_inline = false;
      if (auto eq = name.find('='); eq != std::string::npos) {
        value = name.substr(eq + 1), name = name.substr(0, eq), has_inline = true;
      }
      auto f = std::find_if(spec.flags.begin(), spec.flags.end(),
                            [&](const FlagSpec& s) { return name == s.name; });
      if (f == spec.flags.end()) {
        std::vector<std::string> names;
        for (const auto& s : spec.flags) names.push_back(s.name);
        std::string hint = Closest(name, names);
        return UsageError(spec.name, "unknown option --" + name +
                                         (hint.empty() ? "" : "; did you mean --" + hint + "?"));
      }
      if (f->arg) {
        if (!has_inline) {
          if (i + 1 >= argc) return UsageError(spec.name, "--" + name + " needs a value " + f->arg);
          value = argv[++i];
        }
      } else if (has_inline) {
        return UsageError(spec.name, "--" + name + " takes no value");
      }
      auto& slot = out->values_[name];
      if (!slot.empty() && !f->repeatable && f->arg) {
        return UsageError(spec.name, "--" + name + " given twice; give it once");
      }
      slot.push_back(value);
      continue;
    }
    if (a.size() > 1 && a[0] == '-' && !(std::isdigit(static_cast<unsigned char>(a[1])) || a[1] == '.')) {
      return UsageError(spec.name, "unknown option " + Quote(a));
    }
    out->positional_.push_back(a);
  }
  int n = static_cast<int>(out->positional_.size());
  if (n < spec.min_positional) {
    return UsageError(spec.name, std::string("missing argument; usage: shastra ") + spec.name + " " + spec.usage);
  }
  if (n > spec.max_positional) {
    return UsageError(spec.name, "unexpected argument " + Quote(out->positional_[spec.max_positional]) +
                                     "; usage: shastra " + spec.name + " " + spec.usage);
  }
  return std::nullopt;
}

int UsageError(const char* tool, const std::string& message) {
  std::fprintf(stderr, "shastra %s: error: %s\n  (run 'shastra %s --help' for the options)\n", tool,
               message.c_str(), tool);
  return kExitUsage;
}

int Fail(const char* tool, const std::string& message) {
  std::fprintf(stderr, "shastra %s: error: %s\n", tool, message.c_str());
  return kExitFailure;
}

int Fail(const char* tool, const Status& status) {
  if (status.code() == Code::kInvalidArgument) return UsageError(tool, status.message());
  return Fail(tool, status.message());
}

Result<long long> ParseInt(std::string_view flag, std::string_view text, long long lo, long long hi) {
  std::string s(text);
  char* end = nullptr;
  errno = 0;
  long long v = std::strtoll(s.c_str(), &end, 10);
  if (s.empty() || *end != '\0' || errno == ERANGE) {
    return InvalidArgument(std::string(flag) + ": " + Quote(text) + " is not a whole number");
  }
  if (v < lo || v > hi) {
    return InvalidArgument(std::string(flag) + ": " + std::to_string(v) + " is out of range " +
                           std::to_string(lo) + ".." + std::to_string(hi));
  }
  return v;
}

Result<double> ParseDouble(std::string_view flag, std::string_view text) {
  std::string s(text);
  char* end = nullptr;
  double v = std::strtod(s.c_str(), &end);
  if (s.empty() || *end != '\0' || !std::isfinite(v)) {
    return InvalidArgument(std::string(flag) + ": " + Quote(text) + " is not a number");
  }
  return v;
}

Result<std::vector<long long>> ParseSize(std::string_view flag, std::string_view text, int parts) {
  std::vector<long long> out;
  size_t start = 0;
  while (true) {
    size_t x = text.find_first_of("xX", start);
    auto part = text.substr(start, x == std::string_view::npos ? std::string_view::npos : x - start);
    auto v = ParseInt(flag, part, 1, 1 << 20);
    if (!v.ok()) {
      return InvalidArgument(std::string(flag) + ": " + Quote(text) + " is not a size like " +
                             (parts == 2 ? "512x512" : "256x256x128"));
    }
    out.push_back(v.value());
    if (x == std::string_view::npos) break;
    start = x + 1;
  }
  if (static_cast<int>(out.size()) != parts) {
    return InvalidArgument(std::string(flag) + ": " + Quote(text) + " needs " + std::to_string(parts) +
                           " numbers separated by 'x'");
  }
  return out;
}

Result<std::vector<double>> ParseList(std::string_view flag, std::string_view text, int parts) {
  std::vector<double> out;
  size_t start = 0;
  while (true) {
    size_t c = text.find(',', start);
    auto part = text.substr(start, c == std::string_view::npos ? std::string_view::npos : c - start);
    auto v = ParseDouble(flag, part);
    if (!v.ok()) return v.status();
    out.push_back(v.value());
    if (c == std::string_view::npos) break;
    start = c + 1;
  }
  if (parts > 0 && static_cast<int>(out.size()) != parts) {
    return InvalidArgument(std::string(flag) + ": " + Quote(text) + " needs " + std::to_string(parts) +
                           " comma-separated numbers");
  }
  return out;
}

}  // namespace shastra
