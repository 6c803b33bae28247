#include "tools/tools.h"
#include "volume/volume.h"

namespace shastra {

const std::vector<Tool>& AllTools() {
  static const std::vector<Tool> kTools = {
      {"render", "ray cast a volume file to a PNG image, locally or on render servers", RunRender},
      {"renderd", "render server: casts the image cells that clients send it over TCP", RunRenderd},
      {"kernel", "per-host daemon: directory, spawning of servers, peering between hosts, brokering", RunKernel},
      {"ls", "list the services of a kernel's environment (host, port, pid, load, since)", RunLs},
      {"spawn", "ask a kernel to start render servers, here or on a peer host", RunSpawn},
      {"session", "collaboration session manager: members, baton, permissions, hot spots, ordered changes", RunSession},
      {"poly", "the POLY client: load volumes, set views, render (ASCII command interface)", RunPoly},
      {"phantom", "generate a test volume (Shepp-Logan head, Marschner-Lobb, spheres)", RunPhantom},
      {"info", "describe a volume file: dims, type, spacing, value range, histogram", RunInfo},
      {"slice", "cut a cross section (axis-aligned or oblique) to a PNG image", RunSlice},
      {"iso", "extract an isosurface mesh with marching cubes (PLY, OBJ, STL)", RunIso},
      {"convert", "write any readable volume as an uncompressed, mappable NRRD", RunConvert},
      {"dicom-worker", "the GDCM helper process of DICOM reading", RunDicomWorker, true},
  };
  return kTools;
}

}  // namespace shastra
