// `shastra convert IN OUT.nrrd|OUT.nhdr`: any readable volume to an uncompressed NRRD, which a
// render server can map as it lies (the data-by-reference path of big volumes).
#include <unistd.h>

#include <cstdio>

#include "tools/tools.h"
#include "volume/io_internal.h"
#include "volume/volume.h"

namespace shastra {

int RunConvert(int argc, char** argv) {
  static const ToolSpec kSpec = [] {
    ToolSpec s = {"convert", "IN OUT.nrrd|OUT.nhdr [--raw WxHxD:TYPE[:le|be]] [--spacing SX,SY,SZ] [--quiet]",
                  "Write any volume shastra reads (NRRD, MetaImage, NIfTI, DICOM series, raw) as an\n"
                  "uncompressed NRRD: OUT.nrrd with the header attached, or OUT.nhdr beside OUT.raw. The\n"
                  "data is raw, in this machine's byte order, so that it can be mapped as it lies.\n"
                  "Shows its progress on standard error; prints one line when done.",
                  {{"quiet", nullptr, "no progress line"}},
                  2, 2};
    for (const auto& f : VolumeFlags()) s.flags.push_back(f);
    return s;
  }();
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  const std::string in = args.positional()[0], out = args.positional()[1];
  const std::string lower = io::Lower(out);
  if (!io::EndsWith(lower, ".nrrd") && !io::EndsWith(lower, ".nhdr")) {
    return UsageError("convert", Quote(out) + " is not a .nrrd or .nhdr name; the output is NRRD (e.g. " +
                                     Quote(out + ".nrrd") + ")");
  }
  const bool quiet = args.has("quiet");
  const bool tty = ::isatty(STDERR_FILENO) == 1;
  if (!quiet) std::fprintf(stderr, "convert: reading %s\n", in.c_str());
  auto vol = LoadVolume(args, in);
  if (!vol.ok()) return Fail("convert", vol.status());
  // On a terminal one line redrawn; otherwise a line at each quarter.
  int shown = -1;
  auto progress = [&](uint64_t done, uint64_t total) {
    if (quiet || total == 0) return;
    const int pct = static_cast<int>(100 * done / total);
    if (tty) {
      std::fprintf(stderr, "\rconvert: writing %s: %3d%% (%.0f of %.0f MB)", out.c_str(), pct, done / 1e6, total / 1e6);
      if (done == total) std::fputc('\n', stderr);
    } else if (pct / 25 != shown / 25 || done == total) {
      std::fprintf(stderr, "convert: writing %s: %d%% (%.0f of %.0f MB)\n", out.c_str(), pct, done / 1e6, total / 1e6);
    }
    shown = pct;
  };
  if (Status st = WriteNrrd(vol.value(), out, false, progress); !st.ok()) return Fail("convert", st);
  const Volume& v = vol.value();
  std::printf("wrote %s: %lldx%lldx%lld %s, %.1f MB raw (uncompressed: mappable)\n", out.c_str(),
              static_cast<long long>(v.dims[0]), static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]),
              ScalarTypeName(v.type), v.data.size() / 1e6);
  return kExitOk;
}

}  // namespace shastra
