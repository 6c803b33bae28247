// `shastra iso`: an isosurface mesh by marching cubes (see man/shastra-iso.1).
#include <chrono>
#include <cstdio>

#include "tools/tools.h"
#include "volume/extract.h"

namespace shastra {

int RunIso(int argc, char** argv) {
  ToolSpec spec = {"iso", "FILE --value V -o MESH.ply|.obj|.stl [options]",
                   "Extract the isosurface value == V with marching cubes and write it as a mesh:\n"
                   "binary PLY, OBJ (with vertex normals) or binary STL, chosen by the extension.\n"
                   "Vertices are in millimetres (voxel index x spacing); the surface encloses the\n"
                   "voxels >= V and its normals point towards lower values.",
                   VolumeFlags(), 1, 1, "output"};
  spec.flags.push_back({"value", "V", "the iso value (required)"});
  spec.flags.push_back({"output", "MESH", "the mesh file to write: .ply, .obj or .stl (required)"});
  spec.flags.push_back({"threads", "N", "worker threads (default: one per hardware thread)"});
  ParsedArgs args;
  if (auto rc = ParseArgs(spec, argc, argv, &args)) return *rc;

  if (!args.has("value")) return UsageError("iso", "missing --value V (the iso value)");
  auto value = args.Double("value", 0);
  if (!value.ok()) return Fail("iso", value.status());
  if (!args.has("output")) return UsageError("iso", "missing -o MESH.ply|.obj|.stl");
  const std::string output = args.get("output");
  MeshFormat format;
  if (!MeshFormatForPath(output, &format)) {
    return UsageError("iso", "-o: " + Quote(output) + " has no mesh extension; name it .ply, .obj or .stl");
  }
  IsoOptions options;
  if (args.has("threads")) {
    auto t = args.Int("threads", 0, 1, 1024);
    if (!t.ok()) return Fail("iso", t.status());
    options.threads = static_cast<int>(t.value());
  }

  const std::string path = args.positional()[0];
  auto vol = LoadVolume(args, path);
  if (!vol.ok()) return Fail("iso", vol.status());
  const Volume& v = vol.value();

  using Clock = std::chrono::steady_clock;
  const auto t0 = Clock::now();
  auto mesh = ExtractIsosurface(v, value.value(), options);
  if (!mesh.ok()) return Fail("iso", mesh.status());
  const auto t1 = Clock::now();
  Status written = WriteMesh(mesh.value(), output);
  if (!written.ok()) return Fail("iso", written);
  const auto t2 = Clock::now();
  auto seconds = [](Clock::duration d) { return std::chrono::duration<double>(d).count(); };

  const Mesh& m = mesh.value();
  std::printf("%s: %zu triangles, %zu vertices (%s); marching cubes %.3f s, writing %.3f s\n", output.c_str(),
              m.triangle_count(), m.vertex_count(), MeshFormatName(format), seconds(t1 - t0), seconds(t2 - t1));
  if (m.triangle_count() == 0) {
    double lo = 0, hi = 0;
    ComputeRange(v, &lo, &hi);
    std::fprintf(stderr, "shastra iso: note: the mesh is empty; %s has values %g..%g, so choose --value inside that range\n",
                 path.c_str(), lo, hi);
  }
  return kExitOk;
}

}  // namespace shastra
