// Placeholder until tools/slice_tool.cc and tools/iso_tool.cc land.
#include "tools/tools.h"
namespace shastra {
int RunSlice(int, char**) { return Fail("slice", "not built yet"); }
int RunIso(int, char**) { return Fail("iso", "not built yet"); }
}  // namespace shastra
