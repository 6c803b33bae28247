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
  const RecordAccess<S> vox = RecordsOf<S>(c);
  const F4 e4 = {ray.e[0], ray.e[1], ray.e[2], 0}, d4 = {ray.d[0], ray.d[1], ray.d[2], 0};
  const F4 gscale = {1.0f, c.gscale[0], c.gscale[1], c.gscale[2]};
  const Shade shade = {{ray.l[0], ray.l[1], ray.l[2]}, c.ambient, c.diffuse, c.specular, c.spec};
  unsigned opaque = 0;
  for (int j = 0; j < kLanes; ++j) {
    const float kk = static_cast<float>(k + j) + ray.offset;
    const F4 sample = vox.Sample(e4 + F4{kk, kk, kk, kk} * d4);
    const float v = sample[0];
    const TableEntry& e = c.table[TableIndex(v, c.lo, c.scale)];
    float r = e.r, g = e.g, b = e.b;
    if (kGradient && e.a > 0.0f) {
      const F4 n = sample * gscale;
      Light(shade, n[1], n[2], n[3], &r, &g, &b);
    }
    out->v[j] = v, out->a[j] = e.a, out->r[j] = r, out->g[j] = g, out->b[j] = b;
    opaque |= (e.a > 0.0f ? 1u : 0u) << j;
  }
  out->opaque = opaque;
}

}  // namespace

const Kernels& Sse2Kernels() {
  static const Kernels k = {"sse2", {{SampleBatch<int16_t, false>, SampleBatch<int16_t, true>},
                                     {SampleBatch<float, false>, SampleBatch<float, true>}}};
  return k;
}

}  // namespace shastra::cast
