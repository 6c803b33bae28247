// volume/body.cc — RemoveTable (volume/volume.h): the largest connected body of a CT, the table
// and the head holder dropped.
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <vector>

#include "volume/volume.h"

namespace shastra {

namespace {

// Along axis `a`, a voxel of `in` stays set when every one within `r` of it is set (erode) or
// becomes set when any one is (dilate).
void Filter(const std::vector<uint8_t>& in, const Dims& d, int a, int64_t r, bool erode, std::vector<uint8_t>* out) {
  out->assign(in.size(), 0);
  const int64_t stride = a == 0 ? 1 : a == 1 ? d[0] : d[0] * d[1];
  const int64_t n = d[a];
  const int64_t lines = static_cast<int64_t>(in.size()) / n;
  for (int64_t line = 0; line < lines; ++line) {
    // The first voxel of this line: the line's index split over the two other axes.
    int64_t base;
    if (a == 0) base = line * d[0];
    else if (a == 1) base = (line / d[0]) * d[0] * d[1] + line % d[0];
    else base = line;
    // Voxels set (dilate) or unset (erode) within the window [i - r, i + r], kept as a running count.
    int64_t count = 0;
    auto hit = [&](int64_t i) { return (in[static_cast<size_t>(base + i * stride)] != 0) != erode; };
    for (int64_t i = 0; i < std::min(r, n); ++i) count += hit(i);
    for (int64_t i = 0; i < n; ++i) {
      if (i + r < n) count += hit(i + r);
      if (i - r - 1 >= 0) count -= hit(i - r - 1);
      const bool set = erode ? count == 0 && in[static_cast<size_t>(base + i * stride)] : count > 0;
      (*out)[static_cast<size_t>(base + i * stride)] = set ? 1 : 0;
    }
  }
}

// Labels the 6-connected parts of `set` (1, 2, ...; 0 outside) and returns the largest's label
// (0 when nothing is set).
uint32_t Label(const std::vector<uint8_t>& set, const Dims& d, std::vector<uint32_t>* label) {
  const uint64_t n = set.size();
  label->assign(n, 0);
  std::vector<uint64_t> queue;
  uint32_t next = 0, best = 0;
  uint64_t best_size = 0;
  const int64_t nx = d[0], ny = d[1], nz = d[2];
  for (uint64_t seed = 0; seed < n; ++seed) {
    if (!set[seed] || (*label)[seed]) continue;
    if (next == UINT32_MAX) break;
    const uint32_t id = ++next;
    uint64_t size = 0;
    queue.assign(1, seed);
    (*label)[seed] = id;
    while (!queue.empty()) {
      const uint64_t i = queue.back();
      queue.pop_back();
      ++size;
      const int64_t x = static_cast<int64_t>(i % static_cast<uint64_t>(nx));
      const int64_t y = static_cast<int64_t>(i / static_cast<uint64_t>(nx) % static_cast<uint64_t>(ny));
      const int64_t z = static_cast<int64_t>(i / static_cast<uint64_t>(nx * ny));
      static constexpr int64_t kStep[6][3] = {{-1, 0, 0}, {1, 0, 0}, {0, -1, 0}, {0, 1, 0}, {0, 0, -1}, {0, 0, 1}};
      for (const auto& s : kStep) {
        const int64_t X = x + s[0], Y = y + s[1], Z = z + s[2];
        if (X < 0 || Y < 0 || Z < 0 || X >= nx || Y >= ny || Z >= nz) continue;
        const uint64_t j = static_cast<uint64_t>((Z * ny + Y) * nx + X);
        if (set[j] && !(*label)[j]) (*label)[j] = id, queue.push_back(j);
      }
    }
    if (size > best_size) best_size = size, best = id;
  }
  return best;
}

}  // namespace

Status RemoveTable(Volume* v, std::string* note) {
  const uint64_t n = v->voxel_count();
  if (n == 0) return InvalidArgument("--remove-table: the volume is empty");
  double lo, hi;
  ComputeRange(*v, &lo, &hi);
  // Tissue is above -400 HU (the stored values of a CT without HU are taken as HU + 1024, as the
  // CT transfer functions take them).
  const double offset = lo < -200 ? 0 : 1024;
  const double tissue = -400 + offset;
  std::vector<uint8_t> mask(n), a, b;
  for (uint64_t i = 0; i < n; ++i) mask[i] = v->value(i) > tissue ? 1 : 0;
  // Thin contacts (the head on its holder, the back on the table) are cut by eroding 3 mm.
  int64_t r[3];
  for (int k = 0; k < 3; ++k) r[k] = std::max<int64_t>(1, std::lround(3.0 / v->spacing[k]));
  Filter(mask, v->dims, 0, r[0], true, &a);
  Filter(a, v->dims, 1, r[1], true, &b);
  Filter(b, v->dims, 2, r[2], true, &a);
  // The 6-connected bodies of what is left; the largest is the patient.
  std::vector<uint32_t> label;
  uint32_t best = Label(a, v->dims, &label);
  if (best == 0) {
    *note = "--remove-table: no tissue above -400 HU was found; the volume is unchanged";
    return Status::Ok();
  }
  // What to drop: the tissue near the other bodies' cores (grown back 1 voxel past the erosion)
  // that is not near the patient's. Thin parts of the patient (the nose, the ears), which the
  // erosion took away, belong to no other body and stay.
  // Only sizeable bodies count as others (0.5% of the patient's core and more): a small island
  // (tissue in a sinus, cut off by the erosion) is the patient's.
  std::vector<uint64_t> size;
  for (uint64_t i = 0; i < n; ++i) {
    if (label[i] >= size.size()) size.resize(label[i] + 1, 0);
    ++size[label[i]];
  }
  std::vector<uint8_t> patient(n), others(n);
  for (uint64_t i = 0; i < n; ++i) {
    patient[i] = label[i] == best;
    others[i] = label[i] != 0 && label[i] != best && size[label[i]] * 200 >= size[best];
  }
  Filter(patient, v->dims, 0, r[0], false, &b);
  Filter(b, v->dims, 1, r[1], false, &patient);
  Filter(patient, v->dims, 2, r[2], false, &b);
  patient.swap(b);
  Filter(others, v->dims, 0, r[0] + 1, false, &b);
  Filter(b, v->dims, 1, r[1] + 1, false, &others);
  Filter(others, v->dims, 2, r[2] + 1, false, &b);
  others.swap(b);
  std::vector<uint8_t> kept(n);
  uint64_t seed = n;
  for (uint64_t i = 0; i < n; ++i) {
    kept[i] = mask[i] && !(others[i] && !patient[i]);
    if (seed == n && label[i] == best) seed = i;
  }
  // Of that, the body the patient's core is in, and whatever small is apart from it (an island
  // of tissue in a sinus is the patient's); sizeable bodies apart from it go too.
  std::vector<uint32_t> parts;
  Label(kept, v->dims, &parts);
  const uint32_t mine = parts[seed];
  std::vector<uint64_t> part_size;
  for (uint64_t i = 0; i < n; ++i) {
    if (parts[i] >= part_size.size()) part_size.resize(parts[i] + 1, 0);
    ++part_size[parts[i]];
  }
  for (uint64_t i = 0; i < n; ++i) b[i] = parts[i] == mine || (parts[i] != 0 && part_size[parts[i]] * 200 < part_size[mine]);
  uint64_t removed = 0;
  const size_t vs = ScalarSize(v->type);
  std::vector<uint8_t> air(vs);
  // The lowest value stands for air.
  {
    Volume one;
    one.type = v->type, one.dims = {1, 1, 1};
    one.data.assign(vs, 0);
    switch (v->type) {
      case ScalarType::kU8: one.data[0] = static_cast<uint8_t>(lo); break;
      case ScalarType::kU16: { const uint16_t x = static_cast<uint16_t>(lo); std::memcpy(one.data.data(), &x, 2); break; }
      case ScalarType::kI16: { const int16_t x = static_cast<int16_t>(lo); std::memcpy(one.data.data(), &x, 2); break; }
      case ScalarType::kF32: { const float x = static_cast<float>(lo); std::memcpy(one.data.data(), &x, 4); break; }
    }
    air = one.data;
  }
  for (uint64_t i = 0; i < n; ++i) {
    if (mask[i] && !b[i]) {
      std::memcpy(v->data.data() + i * vs, air.data(), vs);
      ++removed;
    }
  }
  char text[320];
  std::snprintf(text, sizeof text,
                "--remove-table: kept the largest body (%.1f%% of the voxels); %llu voxels of other bodies (the table, "
                "the head holder) set to the lowest value, %g",
                100.0 * static_cast<double>(n - removed) / static_cast<double>(n), static_cast<unsigned long long>(removed), lo);
  *note = text;
  return Status::Ok();
}

}  // namespace shastra
