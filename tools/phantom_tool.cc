#include <cstdio>

#include "tools/tools.h"
#include "volume/volume.h"

namespace shastra {

int RunPhantom(int argc, char** argv) {
  static const ToolSpec kSpec = {
      "phantom",
      "[--kind shepp-logan|marschner-lobb|spheres] [--size WxHxD] [--type u8|u16|i16|f32] -o FILE.nrrd",
      "Generate a deterministic test volume and write it as NRRD (.nrrd attached, .nhdr detached).\n"
      "shepp-logan is a 3D head phantom with CT-like values: air 0, brain ~1000, skull 2500.",
      {
          {"kind", "KIND", "shepp-logan (default), marschner-lobb or spheres"},
          {"size", "WxHxD", "voxels per axis (default 128x128x128)"},
          {"type", "TYPE", "u8, u16 (default), i16 or f32"},
          {"output", "FILE", "output file, .nrrd or .nhdr"},
          {"raw-encoding", nullptr, "write raw instead of gzip-compressed data"},
      },
      0, 0, "output"};
  ParsedArgs args;
  if (auto rc = ParseArgs(kSpec, argc, argv, &args)) return *rc;
  PhantomKind kind = PhantomKind::kSheppLogan;
  if (args.has("kind") && !ParsePhantomKind(args.get("kind"), &kind)) {
    return UsageError("phantom", "--kind " + Quote(args.get("kind")) +
                                     " is not one of shepp-logan, marschner-lobb, spheres");
  }
  auto size = ParseSize("--size", args.get("size", "128x128x128"), 3);
  if (!size.ok()) return Fail("phantom", size.status());
  ScalarType type = ScalarType::kU16;
  if (args.has("type") && !ParseScalarType(args.get("type"), &type)) {
    return UsageError("phantom", "--type " + Quote(args.get("type")) + " is not one of u8, u16, i16, f32");
  }
  if (!args.has("output")) return UsageError("phantom", "missing -o FILE.nrrd");
  auto vol = MakePhantom(kind, {size.value()[0], size.value()[1], size.value()[2]}, type);
  if (!vol.ok()) return Fail("phantom", vol.status());
  Status st = WriteNrrd(vol.value(), args.get("output"), !args.has("raw-encoding"));
  if (!st.ok()) return Fail("phantom", st);
  std::printf("wrote %s: %s %lldx%lldx%lld %s\n", args.get("output").c_str(), args.get("kind", "shepp-logan").c_str(),
              static_cast<long long>(vol->dims[0]), static_cast<long long>(vol->dims[1]),
              static_cast<long long>(vol->dims[2]), ScalarTypeName(type));
  return kExitOk;
}

}  // namespace shastra
