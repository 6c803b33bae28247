#include "tools/tools.h"

#include <cstdio>

#include "base/log.h"
#include "xdr/conn.h"

namespace shastra {

const std::vector<FlagSpec>& VolumeFlags() {
  static const std::vector<FlagSpec> kFlags = {
      {"raw", "WxHxD:TYPE[:le|be]", "read FILE as a headerless brick, e.g. 512x512x113:u16:be"},
      {"spacing", "SX,SY,SZ", "voxel spacing, overriding the file's (e.g. 0.5,0.5,2)"},
      {"no-resample", nullptr, "DICOM: refuse unevenly spaced slices and leave a gantry tilt uncorrected"},
      {"array", "NAME", "VTK .vti: the point data array to read (default: its Scalars, else the first)"},
      {"time", "T", "a file of several time steps (4D NIfTI, NRRD, MetaImage, a DICOM time series): the one to read "
                    "(default 0, the first)"},
      {"remove-table", nullptr, "CT: keep the largest connected body, dropping the table and the head holder"},
      {"orient", "CODE", "the patient direction each voxel axis points toward, e.g. LPS, RAS, LPI (default: the "
                         "file's, else LPS)"},
  };
  return kFlags;
}

Result<ReadOptions> ReadOptionsFrom(const ParsedArgs& args) {
  ReadOptions options;
  if (args.has("raw")) {
    auto layout = ParseRawLayout(args.get("raw"));
    if (!layout.ok()) return layout.status();
    options.raw = true;
    options.raw_layout = layout.value();
  }
  options.resample = !args.has("no-resample");
  if (args.has("array")) options.array = args.get("array");
  if (args.has("time")) {
    auto t = args.Int("time", 0, 0, int64_t{1} << 24);
    if (!t.ok()) return t.status();
    options.time = t.value();
  }
  options.remove_table = args.has("remove-table");
  if (args.has("orient")) {
    auto axes = ParseOrientation(args.get("orient"));
    if (!axes.ok()) return axes.status();
    options.orient = args.get("orient");
  }
  if (args.has("spacing")) {
    auto s = ParseSpacing(args.get("spacing"));
    if (!s.ok()) return s.status();
    options.has_spacing = true;
    options.spacing = s.value();
  }
  return options;
}

Result<Volume> LoadVolume(const ParsedArgs& args, const std::string& path) {
  auto options = ReadOptionsFrom(args);
  if (!options.ok()) return options.status();
  auto volume = ReadVolume(path, options.value());
  if (volume.ok()) {
    for (const auto& note : volume->notes) std::fprintf(stderr, "note: %s\n", note.c_str());
  }
  return volume;
}

const std::vector<FlagSpec>& NetLimitFlags() {
  static const std::vector<FlagSpec> kFlags = {
      {"max-connections", "N",
       "connections open at once; the next is refused with ERROR (default 512, or SHASTRA_MAX_CONNECTIONS)"},
      {"max-connections-per-peer", "N",
       "of those, from one IP address (default 128, or SHASTRA_MAX_CONNECTIONS_PER_PEER)"},
      {"message-deadline-ms", "MS",
       "a message begun must be complete this long after its first byte, or the connection closes (default "
       "60000, or SHASTRA_MESSAGE_DEADLINE_MS)"},
  };
  return kFlags;
}

ToolSpec WithNetLimits(ToolSpec spec) {
  for (const auto& f : NetLimitFlags()) spec.flags.push_back(f);
  // Every daemon's log: how much, and where.
  spec.flags.push_back({"log-level", "error|info|debug",
                        "errors only; events: starts, connections, stops, errors (default); or also a line per cell "
                        "and cache query"});
  spec.flags.push_back({"log", "FILE", "append the log to FILE instead of standard error"});
  return spec;
}

std::optional<int> ReadLogFlags(const char* tool, const ParsedArgs& args) {
  if (args.has("log-level")) {
    LogLevel level;
    if (!ParseLogLevel(args.get("log-level"), &level)) {
      return UsageError(tool, "--log-level " + Quote(args.get("log-level")) + " is not error, info or debug");
    }
    SetLogLevel(level);
  }
  if (args.has("log")) {
    Status st = SetLogFile(args.get("log"));
    if (!st.ok()) return Fail(tool, st);
  }
  return std::nullopt;
}

std::optional<int> ReadNetLimits(const char* tool, const ParsedArgs& args, xdr::NetLimits* limits) {
  auto max = args.Int("max-connections", limits->max_connections, 1, 1 << 20);
  if (!max.ok()) return Fail(tool, max.status());
  auto per_peer = args.Int("max-connections-per-peer", limits->max_per_peer, 1, 1 << 20);
  if (!per_peer.ok()) return Fail(tool, per_peer.status());
  auto deadline = args.Int("message-deadline-ms", limits->message_deadline_ms, 10, 24 * 3600 * 1000);
  if (!deadline.ok()) return Fail(tool, deadline.status());
  limits->max_connections = static_cast<uint32_t>(max.value());
  limits->max_per_peer = static_cast<uint32_t>(per_peer.value());
  limits->message_deadline_ms = static_cast<int>(deadline.value());
  return std::nullopt;
}

std::optional<int> ReadSecretFlag(const char* tool, const ParsedArgs& args, std::string* secret) {
  if (!args.has("secret-file")) return std::nullopt;
  auto s = xdr::ReadSecretFile(args.get("secret-file"));
  if (!s.ok()) return Fail(tool, s.status());
  *secret = std::move(s.value());
  return std::nullopt;
}

}  // namespace shastra
