// Eight consecutive trilinear samples of one ray at once: positions, gradient-record
// interpolation, classification and lighting, lane i being sample k + i. The ray caster
// (renderer.cc) composites the lanes one by one, so skipping, early termination and the
// statistics are exactly those of one sample at a time; the lanes past a leap or a termination
// are simply not used.
//
// Byte-identical on every instruction set: every lane does the scalar operations of one sample in
// the scalar order (no fused multiply-add: -ffp-contract=off; IEEE +, -, *, /, sqrt only; selects
// written as the comparisons std::min / std::max make). The kernels are compiled once per target
// (cast_sse2.cc for every x86-64, cast_avx2.cc with -mavx2) and chosen at run time; the test
// forces each one and compares the bytes.
#pragma once

#include <cstdint>

namespace shastra::cast {

constexpr int kLanes = 8;
constexpr int kTableSize = 4096;       // transfer-function table entries
constexpr int kSpecularTable = 2048;   // specular table steps (kSpecularTable + 1 entries)

struct TableEntry {
  float r, g, b, a;  // colour and step-corrected opacity
};

// What does not change during a Cast.
struct Context {
  const void* records = nullptr;  // GradientVolume records, 4 per voxel: int16_t or float
  const void* voxels = nullptr;   // without records (GradientVolume::Direct): the brick's voxels
  int64_t vsy = 0, vsz = 0;       // their strides in voxels
  bool voxels32 = false;          // every voxel's byte offset (and a slice beyond) fits an int32
  int off[3] = {0, 0, 0};         // brick offset in the full volume
  int last[3] = {0, 0, 0};        // brick dims - 1
  int bdim[3] = {1, 1, 1};        // brick dims
  float fmax[3] = {0, 0, 0};      // full dims - 1: the clamp-to-edge limits
  int64_t sy = 0, sz = 0;         // strides in record elements (4 per voxel)
  bool offsets32 = false;         // every record's byte offset fits an int32
  // Records by brick (volume/bricked_records.h; records = the pool): per brick of 8^3 voxels the
  // byte offset of its 9^3 records, or < 0 for a brick not made, read as the one at `clear_at`.
  const int32_t* brick_at = nullptr;
  int32_t nbx = 0, nbxy = 0;      // bricks along x, and per z layer
  int32_t clear_at = 0;
  const TableEntry* table = nullptr;
  float lo = 0, scale = 1;        // table index = (v - lo) * scale + 0.5, clamped
  float gscale[3] = {1, 1, 1};    // central difference -> gradient (1 / (2 spacing))
  float ambient = 0, diffuse = 0, specular = 0;
  const float* spec = nullptr;    // kSpecularTable + 1 entries: (i / kSpecularTable)^shininess
};

// One ray: sample k lies at e + (k + offset) * d (voxels of the full volume).
struct RayConsts {
  float e[3], d[3];
  float offset;
  float l[3];         // light direction (towards the eye)
};

struct Batch {
  alignas(32) float v[kLanes];
  alignas(32) float a[kLanes];
  alignas(32) float r[kLanes];
  alignas(32) float g[kLanes];
  alignas(32) float b[kLanes];
  unsigned opaque;  // bit i: a[i] > 0
};

// Samples k .. k + 7 (k + 7 < 2^24). Positions past the ray's end or the brick are clamped, never
// read out of bounds.
using BatchFn = void (*)(const Context& c, const RayConsts& ray, int32_t k, Batch* out);

struct Kernels {
  const char* name;
  BatchFn fn[2][2];      // [float records][gradient shading]
  BatchFn direct[4][2];  // from the voxels: [ScalarType][gradient shading]
  BatchFn bricked[2][2]; // from records by brick: [float records][gradient shading]
};

const Kernels& Sse2Kernels();
const Kernels* Avx2Kernels();  // null when not built for x86-64

}  // namespace shastra::cast
