#include "tools/tools.h"
namespace shastra {
int RunRender(int, char**) { return Fail("render", "not built yet"); }
}  // namespace shastra
