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

// Erodes (or dilates) `m` in place by a box of `r[a] + extra` voxels each side along each axis.
void Box(std::vector<uint8_t>* m, const Dims& d, const int64_t r[3], int64_t extra, bool erode) {
  std::vector<uint8_t> t;
  for (int a = 0; a < 3; ++a) {
    Filter(*m, d, a, r[a] + extra, erode, &t);
    m->swap(t);
  }
}

// How many voxels carry each label (index: the label).
std::vector<uint64_t> Sizes(const std::vector<uint32_t>& label) {
  std::vector<uint64_t> size;
  for (uint32_t l : label) {
    if (l >= size.size()) size.resize(l + 1, 0);
    ++size[l];
  }
  return size;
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
  std::vector<uint8_t> mask(n);
  for (uint64_t i = 0; i < n; ++i) mask[i] = v->value(i) > tissue ? 1 : 0;
  // Thin contacts (the head on its holder, the back on the table) are cut by eroding 3 mm.
  int64_t r[3];
  for (int k = 0; k < 3; ++k) r[k] = std::max<int64_t>(1, std::lround(3.0 / v->spacing[k]));
  std::vector<uint8_t> a = mask;
  Box(&a, v->dims, r, 0, true);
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
  const std::vector<uint64_t> size = Sizes(label);
  std::vector<uint8_t> patient(n), others(n);
  for (uint64_t i = 0; i < n; ++i) {
    patient[i] = label[i] == best;
    others[i] = label[i] != 0 && label[i] != best && size[label[i]] * 200 >= size[best];
  }
  Box(&patient, v->dims, r, 0, false);
  Box(&others, v->dims, r, 1, false);
  std::vector<uint8_t> kept(n);
  uint64_t seed = n;
  for (uint64_t i = 0; i < n; ++i) {
    kept[i] = mask[i] && !(others[i] && !patient[i]);
    if (seed == n && label[i] == best) seed = i;
  }
  // A thin table or head rest (a sheet under 6 mm, which the erosion took whole, so no body of
  // its own) that touches the patient: of what is thin (kept, outside the patient's grown-back
  // core), a part that reaches more than 30 mm from the patient goes, but for its rim on the
  // patient. The thin parts of the patient stay: the ears and the nose reach out 25 mm at most.
  {
    std::vector<uint8_t> thin(n), near = patient, skin = patient;
    for (uint64_t i = 0; i < n; ++i) thin[i] = kept[i] && !patient[i];
    int64_t reach[3], rim[3];
    for (int k = 0; k < 3; ++k) {
      reach[k] = std::max<int64_t>(1, std::lround(30.0 / v->spacing[k]));
      rim[k] = std::max<int64_t>(1, std::lround(4.0 / v->spacing[k]));
    }
    Box(&near, v->dims, reach, 0, false);
    Box(&skin, v->dims, rim, 0, false);
    std::vector<uint32_t> sheets = std::move(label);  // (the cores' labels are used up: their memory serves)
    const uint32_t any = Label(thin, v->dims, &sheets);
    if (any != 0) {
      std::vector<uint8_t> far(Sizes(sheets).size(), 0);
      for (uint64_t i = 0; i < n; ++i) {
        if (sheets[i] != 0 && !near[i]) far[sheets[i]] = 1;
      }
      // (Its part within 4 mm of the patient stays: where the head lies on it, the skin.)
      for (uint64_t i = 0; i < n; ++i) {
        if (sheets[i] != 0 && far[sheets[i]] && !skin[i]) kept[i] = 0;
      }
    }
  }
  // Of that, the body the patient's core is in, and whatever small is apart from it (an island
  // of tissue in a sinus is the patient's); sizeable bodies apart from it go too.
  std::vector<uint32_t> parts;
  Label(kept, v->dims, &parts);
  const uint32_t mine = parts[seed];
  const std::vector<uint64_t> part_size = Sizes(parts);
  // A small part apart from the patient stays only where it lies within 10 mm of the patient's
  // core (in a sinus, beside the skin): a sheet of the head rest a few cm behind the head goes.
  std::vector<uint8_t> inside = patient;
  int64_t ten[3];
  for (int k = 0; k < 3; ++k) ten[k] = std::max<int64_t>(1, std::lround(10.0 / v->spacing[k]));
  Box(&inside, v->dims, ten, 0, false);
  std::vector<uint8_t> strays(part_size.size(), 0);
  for (uint64_t i = 0; i < n; ++i) {
    if (parts[i] != 0 && parts[i] != mine && !inside[i]) strays[parts[i]] = 1;
  }
  std::vector<uint8_t> b(n);
  for (uint64_t i = 0; i < n; ++i) {
    b[i] = parts[i] == mine || (parts[i] != 0 && part_size[parts[i]] * 200 < part_size[mine] && !strays[parts[i]]);
  }
  uint64_t removed = 0;
  const size_t vs = ScalarSize(v->type);
  // The lowest value stands for air: its bytes as the volume stores it.
  uint8_t air[4] = {};
  const uint8_t u8 = static_cast<uint8_t>(lo);
  const uint16_t u16 = static_cast<uint16_t>(lo);
  const int16_t i16 = static_cast<int16_t>(lo);
  const float f32 = static_cast<float>(lo);
  std::memcpy(air, v->type == ScalarType::kU8 ? static_cast<const void*>(&u8) : v->type == ScalarType::kU16 ? static_cast<const void*>(&u16)
                   : v->type == ScalarType::kI16 ? static_cast<const void*>(&i16) : static_cast<const void*>(&f32), vs);
  // Faint material (-700 to -400 HU, which the skin presets begin to show: a foam head rest, a
  // cushion) goes too where it lies more than 3 mm from the body kept.
  std::vector<uint8_t> body(n);
  for (uint64_t i = 0; i < n; ++i) body[i] = mask[i] && b[i];
  Box(&body, v->dims, r, 0, false);
  const double faint = -700 + offset;
  for (uint64_t i = 0; i < n; ++i) {
    if ((mask[i] && !b[i]) || (!mask[i] && !body[i] && v->value(i) > faint)) {
      std::memcpy(v->data.data() + i * vs, air, vs);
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
