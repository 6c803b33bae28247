// The batch kernel for every x86-64 CPU (SSE2), and the portable fallback elsewhere.
#include "volume/cast_kernel_inl.h"

namespace shastra::cast {

const Kernels& Sse2Kernels() {
  static const Kernels k = {"sse2", {{kBatchFns[0][0], kBatchFns[0][1]}, {kBatchFns[1][0], kBatchFns[1][1]}}};
  return k;
}

}  // namespace shastra::cast
