// The batch kernel built with -mavx2 (no FMA: the Makefile adds -mavx2 only), chosen at run time
// on CPUs that have AVX2. Its bytes are those of cast_sse2.cc's (tests/simd_test.cc).
#if defined(__x86_64__)
#include "volume/cast_kernel_inl.h"

namespace shastra::cast {

const Kernels* Avx2Kernels() {
  static const Kernels k = {"avx2", {{kBatchFns[0][0], kBatchFns[0][1]}, {kBatchFns[1][0], kBatchFns[1][1]}},
                            {{kDirectFns[0][0], kDirectFns[0][1]}, {kDirectFns[1][0], kDirectFns[1][1]},
                             {kDirectFns[2][0], kDirectFns[2][1]}, {kDirectFns[3][0], kDirectFns[3][1]}},
                            {{kBrickedFns[0][0], kBrickedFns[0][1]}, {kBrickedFns[1][0], kBrickedFns[1][1]}}};
  return &k;
}

}  // namespace shastra::cast
#else
#include "volume/cast_batch.h"
namespace shastra::cast {
const Kernels* Avx2Kernels() { return nullptr; }
}  // namespace shastra::cast
#endif
