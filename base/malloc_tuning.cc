// base/malloc_tuning.cc — glibc's mallopt for base/malloc_tuning.h.
#include "base/malloc_tuning.h"

#include <malloc.h>

namespace shastra {

void KeepFrameBuffers() {
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  mallopt(M_TRIM_THRESHOLD, 64 << 20);
}

void KeepCellBuffers() {
  mallopt(M_MMAP_THRESHOLD, 8 << 20);
  mallopt(M_TRIM_THRESHOLD, 4 << 20);
}

}  // namespace shastra
