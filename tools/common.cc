#include "tools/tools.h"

#include "xdr/conn.h"

namespace shastra {

const std::vector<FlagSpec>& VolumeFlags() {
  static const std::vector<FlagSpec> kFlags = {
      {"raw", "WxHxD:TYPE[:le|be]", "read FILE as a headerless brick, e.g. 512x512x113:u16:be"},
      {"spacing", "SX,SY,SZ", "voxel spacing, overriding the file's (e.g. 0.5,0.5,2)"},
  };
  return kFlags;
}

Result<Volume> LoadVolume(const ParsedArgs& args, const std::string& path) {
  ReadOptions options;
  if (args.has("raw")) {
    auto layout = ParseRawLayout(args.get("raw"));
    if (!layout.ok()) return layout.status();
    options.raw = true;
    options.raw_layout = layout.value();
  }
  if (args.has("spacing")) {
    auto s = ParseSpacing(args.get("spacing"));
    if (!s.ok()) return s.status();
    options.has_spacing = true;
    options.spacing = s.value();
  }
  return ReadVolume(path, options);
}

std::optional<int> ReadSecretFlag(const char* tool, const ParsedArgs& args, std::string* secret) {
  if (!args.has("secret-file")) return std::nullopt;
  auto s = xdr::ReadSecretFile(args.get("secret-file"));
  if (!s.ok()) return Fail(tool, s.status());
  *secret = std::move(s.value());
  return std::nullopt;
}

}  // namespace shastra
