#include <algorithm>
#include <cstdio>

#include "tools/tools.h"
#include "volume/volume.h"

namespace shastra {

int RunInfo(int argc, char** argv) {
  ToolSpec spec = {"info", "FILE [--raw WxHxD:TYPE[:le|be]] [--spacing SX,SY,SZ] [--bins N]",
                   "Describe a volume: dims, type, spacing, physical size, value range, mean,\n"
                   "the fraction of zero voxels, and a coarse histogram.",
                   VolumeFlags(), 1, 1};
  spec.flags.push_back({"bins", "N", "histogram bins (default 16)"});
  ParsedArgs args;
  if (auto rc = ParseArgs(spec, argc, argv, &args)) return *rc;
  auto bins = args.Int("bins", 16, 1, 256);
  if (!bins.ok()) return Fail("info", bins.status());
  const std::string path = args.positional()[0];
  auto vol = LoadVolume(args, path);
  if (!vol.ok()) return Fail("info", vol.status());
  const Volume& v = vol.value();
  ValueStats s = ComputeStats(v, static_cast<int>(bins.value()));
  std::printf("file:      %s\n", path.c_str());
  std::printf("dims:      %lld x %lld x %lld (%llu voxels)\n", static_cast<long long>(v.dims[0]),
              static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]),
              static_cast<unsigned long long>(v.voxel_count()));
  std::printf("type:      %s (%zu bytes/voxel, %.1f MB)\n", ScalarTypeName(v.type), ScalarSize(v.type),
              v.data.size() / 1e6);
  std::printf("spacing:   %g %g %g\n", v.spacing[0], v.spacing[1], v.spacing[2]);
  std::printf("extent:    %g x %g x %g\n", v.spacing[0] * v.dims[0], v.spacing[1] * v.dims[1],
              v.spacing[2] * v.dims[2]);
  std::printf("origin:    %g %g %g\n", v.origin[0], v.origin[1], v.origin[2]);
  // Where the patient is: the voxel axes' directions, from the file, --orient, or assumed.
  const std::string plane = SlicePlane(v.axes);
  std::printf("orientation: %s, %s%s (%s)\n", OrientationCode(v.axes).c_str(), plane.c_str(),
              plane == "oblique" ? "" : " slices", args.has("orient") ? "--orient" : v.oriented ? "from the file"
                                                                       : "assumed: the file does not say; --orient CODE sets it");
  if (v.time_steps > 1) {
    std::printf("time:      step %lld of %lld (0..%lld; --time T picks another)\n", static_cast<long long>(v.time_index),
                static_cast<long long>(v.time_steps), static_cast<long long>(v.time_steps - 1));
  }
  std::printf("range:     %g .. %g\n", s.min, s.max);
  std::printf("mean:      %g\n", s.mean);
  std::printf("zeros:     %.1f%%\n", 100.0 * s.zero_fraction);
  if (s.non_finite() > 0) {
    std::printf("non-finite: %llu NaN, %llu +Inf, %llu -Inf (%.2f%%; left out of the range, mean, zeros and "
                "histogram; rendered transparent)\n",
                static_cast<unsigned long long>(s.nan), static_cast<unsigned long long>(s.pos_inf),
                static_cast<unsigned long long>(s.neg_inf),
                100.0 * static_cast<double>(s.non_finite()) / static_cast<double>(std::max<uint64_t>(1, v.voxel_count())));
  }
  for (const auto& note : v.notes) std::printf("note:      %s\n", note.c_str());
  std::printf("histogram:\n");
  uint64_t peak = *std::max_element(s.histogram.begin(), s.histogram.end());
  const double width = (s.max - s.min) / static_cast<double>(s.histogram.size());
  for (size_t b = 0; b < s.histogram.size(); ++b) {
    int bar = peak ? static_cast<int>(40.0 * static_cast<double>(s.histogram[b]) / static_cast<double>(peak) + 0.5) : 0;
    std::printf("  %10.4g .. %-10.4g %12llu %s\n", s.min + b * width, s.min + (b + 1) * width,
                static_cast<unsigned long long>(s.histogram[b]), std::string(bar, '#').c_str());
  }
  return kExitOk;
}

}  // namespace shastra
