// The batch kernel for every x86-64 CPU (SSE2), and the portable one elsewhere. Without AVX2, eight
// lanes of 256-bit vectors become pairs of SSE2 operations with shuffles between them, slower
// than sampling one position at a time with its four channels in one register: so this kernel
// does that, eight times. Each sample is the same arithmetic as a lane of cast_kernel_inl.h's
// kernel, so the bytes are the same (tests/simd_test.cc compares them).
#include "volume/cast_batch.h"
#include "volume/record_access_inl.h"

namespace shastra::cast {
namespace {

template <typename S, bool kGradient>
void SampleBatch(const Context& c, const RayConsts& ray, int32_t k, Batch* out) {
  SampleEight<RecordAccess<S>, kGradient>(RecordsOf<S>(c), c, ray, k, out);
}

}  // namespace

const Kernels& Sse2Kernels() {
  static const Kernels k = {"sse2",
                            {{SampleBatch<int16_t, false>, SampleBatch<int16_t, true>},
                             {SampleBatch<float, false>, SampleBatch<float, true>}},
                            {{kDirectBatchFns[0][0], kDirectBatchFns[0][1]}, {kDirectBatchFns[1][0], kDirectBatchFns[1][1]},
                             {kDirectBatchFns[2][0], kDirectBatchFns[2][1]}, {kDirectBatchFns[3][0], kDirectBatchFns[3][1]}},
                            {{kBrickedBatchFns[0][0], kBrickedBatchFns[0][1]}, {kBrickedBatchFns[1][0], kBrickedBatchFns[1][1]}}};
  return k;
}

}  // namespace shastra::cast
