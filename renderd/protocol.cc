// renderd/protocol.cc — requests, settings and block hashes on both sides (renderd/protocol.h).
#include "renderd/protocol.h"

#include <openssl/evp.h>

#include <algorithm>
#include <bit>
#include <cstring>

#include "base/parallel.h"
#include "base/populate.h"

namespace shastra {

void SettingsToWire(const RenderSettings& s, xdr::CellRequest* m) {
  m->width = static_cast<uint32_t>(s.width);
  m->height = static_cast<uint32_t>(s.height);
  m->projection = static_cast<uint32_t>(s.camera.projection);
  m->explicit_eye = s.camera.explicit_eye ? 1 : 0;
  m->azimuth = s.camera.azimuth, m->elevation = s.camera.elevation, m->roll = s.camera.roll;
  m->zoom = s.camera.zoom, m->fov = s.camera.fov;
  for (int i = 0; i < 3; ++i) m->eye[i] = s.camera.eye[i], m->at[i] = s.camera.at[i], m->up[i] = s.camera.up[i];
  m->sampler = static_cast<uint32_t>(s.sampler);
  m->shading = static_cast<uint32_t>(s.shading);
  m->jitter = s.jitter ? 1 : 0;
  m->skipping = s.empty_space_skipping ? 1 : 0;
  m->step = s.step, m->termination = s.termination;
  m->light[0] = s.light.ambient, m->light[1] = s.light.diffuse, m->light[2] = s.light.specular;
  m->light[3] = s.light.shininess;
  m->cutaways.clear();
  for (const auto& c : s.cutaways) {
    xdr::WireCutaway w;
    w.kind = static_cast<uint32_t>(c.kind);
    std::copy(c.v.begin(), c.v.end(), w.v);
    m->cutaways.push_back(w);
  }
  m->opacity.clear();
  for (const auto& o : s.tf.opacity) m->opacity.push_back({o.value, o.alpha});
  m->color.clear();
  for (const auto& c : s.tf.color) m->color.push_back({c.value, c.r, c.g, c.b});
}

void ViewsToWire(const ViewCuts& views, xdr::CellRequest* m) {
  m->views.clear();
  if (views.size() < 2) return;
  for (const auto& cuts : views) {
    std::vector<xdr::WireCutaway> wire;
    for (const auto& c : cuts) {
      xdr::WireCutaway w;
      w.kind = static_cast<uint32_t>(c.kind);
      std::copy(c.v.begin(), c.v.end(), w.v);
      wire.push_back(w);
    }
    m->views.push_back(std::move(wire));
  }
}

ViewCuts ViewsFromWire(const xdr::CellRequest& m) {
  ViewCuts views;
  for (const auto& wire : m.views) {
    std::vector<Cutaway> cuts;
    for (const auto& w : wire) {
      Cutaway c;
      c.kind = static_cast<Cutaway::Kind>(w.kind);
      std::copy(w.v, w.v + 6, c.v.begin());
      cuts.push_back(c);
    }
    views.push_back(std::move(cuts));
  }
  return views;
}

Result<RenderSettings> SettingsFromWire(const xdr::CellRequest& m) {
  RenderSettings s;
  s.width = static_cast<int>(m.width);
  s.height = static_cast<int>(m.height);
  s.camera.projection = static_cast<Projection>(m.projection);
  s.camera.explicit_eye = m.explicit_eye != 0;
  s.camera.azimuth = m.azimuth, s.camera.elevation = m.elevation, s.camera.roll = m.roll;
  s.camera.zoom = m.zoom, s.camera.fov = m.fov;
  for (int i = 0; i < 3; ++i) s.camera.eye[i] = m.eye[i], s.camera.at[i] = m.at[i], s.camera.up[i] = m.up[i];
  s.sampler = static_cast<Sampler>(m.sampler);
  s.shading = static_cast<Shading>(m.shading);
  s.jitter = m.jitter != 0;
  s.empty_space_skipping = m.skipping != 0;
  s.step = m.step, s.termination = m.termination;
  s.light = {m.light[0], m.light[1], m.light[2], m.light[3]};
  for (const auto& w : m.cutaways) {
    Cutaway c;
    c.kind = static_cast<Cutaway::Kind>(w.kind);
    std::copy(w.v, w.v + 6, c.v.begin());
    s.cutaways.push_back(c);
  }
  for (const auto& o : m.opacity) s.tf.opacity.push_back({o.value, o.alpha});
  for (const auto& c : m.color) s.tf.color.push_back({c.value, c.r, c.g, c.b});
  auto by_value = [](const auto& a, const auto& b) { return a.value < b.value; };
  if (!std::is_sorted(s.tf.opacity.begin(), s.tf.opacity.end(), by_value) ||
      !std::is_sorted(s.tf.color.begin(), s.tf.color.end(), by_value)) {
    return InvalidArgument("cell.opacity/color: control points are not sorted by value");
  }
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(s));
  return s;
}

namespace {

// What both modes of a request carry: the view, the volume's geometry, the cell and the codec.
xdr::CellRequest RequestFor(const VoxelView& v, const RenderSettings& settings, const Rect& cell, xdr::Codec codec) {
  xdr::CellRequest m;
  SettingsToWire(settings, &m);
  m.scalar_type = static_cast<uint32_t>(v.type);
  for (int a = 0; a < 3; ++a) m.dims[a] = v.dims[a], m.spacing[a] = v.spacing[a];
  m.x = cell.x, m.y = cell.y, m.w = cell.w, m.h = cell.h;
  m.codec = static_cast<uint32_t>(codec);
  return m;
}

}  // namespace

xdr::CellRequest MakeCellRequest(const VoxelView& v, const RenderSettings& settings, const Rect& cell,
                                 const CellFootprint& fp, xdr::Codec codec) {
  xdr::CellRequest m = RequestFor(v, settings, cell, codec);
  m.z0 = fp.z0;
  const size_t vs = ScalarSize(v.type);
  std::vector<uint8_t> raw;
  raw.reserve(fp.voxels() * vs);
  for (int64_t k = fp.z0; k < fp.z1; ++k) {
    const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
    m.slices.push_back({r.x0, r.y0, r.x1, r.y1});
    for (int64_t y = r.y0; y < r.y1; ++y) {
      const uint8_t* row = v.data + ((static_cast<size_t>(k) * v.dims[1] + y) * v.dims[0] + r.x0) * vs;
      raw.insert(raw.end(), row, row + static_cast<size_t>(r.x1 - r.x0) * vs);
    }
  }
  if (v.swapped) SwapBytes(v.type, raw.data(), raw.size() / vs);
  m.raw_size = raw.size();
  m.data = xdr::Encode(codec, raw.data(), raw.size(), static_cast<int>(vs));
  return m;
}

xdr::BlockHash HashBlock(ScalarType type, const std::array<int64_t, 3>& extent, const uint8_t* data, size_t size) {
  uint8_t prefix[16];
  const uint32_t words[4] = {static_cast<uint32_t>(type), static_cast<uint32_t>(extent[0]),
                             static_cast<uint32_t>(extent[1]), static_cast<uint32_t>(extent[2])};
  for (int i = 0; i < 4; ++i)
    for (int b = 0; b < 4; ++b) prefix[4 * i + b] = static_cast<uint8_t>(words[i] >> (24 - 8 * b));
  xdr::BlockHash h{};
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  unsigned int len = 0;
  EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr);
  EVP_DigestUpdate(ctx, prefix, sizeof prefix);
  EVP_DigestUpdate(ctx, data, size);
  EVP_DigestFinal_ex(ctx, h.data(), &len);
  EVP_MD_CTX_free(ctx);
  return h;
}

xdr::BlockHash BlockListDigest(const std::vector<xdr::BlockHash>& hashes) {
  xdr::BlockHash h{};
  EVP_MD_CTX* ctx = EVP_MD_CTX_new();
  unsigned int len = 0;
  EVP_DigestInit_ex(ctx, EVP_sha256(), nullptr);
  if (!hashes.empty()) EVP_DigestUpdate(ctx, hashes.data(), hashes.size() * sizeof(xdr::BlockHash));
  EVP_DigestFinal_ex(ctx, h.data(), &len);
  EVP_MD_CTX_free(ctx);
  return h;
}

std::vector<uint8_t> ExtractBlock(const VoxelView& v, uint32_t side, int64_t bx, int64_t by, int64_t bz) {
  const int64_t dims[3] = {v.dims[0], v.dims[1], v.dims[2]};
  const auto ext = xdr::BlockExtent(dims, side, static_cast<uint32_t>(bx), static_cast<uint32_t>(by),
                                    static_cast<uint32_t>(bz));
  const size_t vs = ScalarSize(v.type);
  std::vector<uint8_t> out;
  out.reserve(static_cast<size_t>(ext[0] * ext[1] * ext[2]) * vs);  // filled row by row, not zeroed first
  const size_t row = static_cast<size_t>(ext[0]) * vs;
  for (int64_t z = 0; z < ext[2]; ++z) {
    for (int64_t y = 0; y < ext[1]; ++y) {
      const size_t src = ((static_cast<size_t>(bz * side + z) * v.dims[1] + by * side + y) * v.dims[0] + bx * side) * vs;
      out.insert(out.end(), v.data + src, v.data + src + row);
    }
  }
  if (v.swapped) SwapBytes(v.type, out.data(), out.size() / vs);
  return out;
}

std::vector<uint8_t> ReadSourceBlock(const uint8_t* base, const xdr::CellRequest& m, const xdr::WireBlock& b) {
  VoxelView v;
  v.type = static_cast<ScalarType>(m.scalar_type);
  v.dims = {m.dims[0], m.dims[1], m.dims[2]};
  v.data = base;
  v.swapped = (m.source.big_endian != 0) != (std::endian::native == std::endian::big);
  return ExtractBlock(v, m.block_side, b.bx, b.by, b.bz);
}

BlockIndex BuildBlockIndex(const VoxelView& v, uint32_t side, int threads) {
  BlockIndex index;
  index.side = side;
  for (int a = 0; a < 3; ++a) index.grid[a] = (v.dims[a] + side - 1) / side;
  index.hashes.resize(static_cast<size_t>(index.grid[0] * index.grid[1] * index.grid[2]));
  const int64_t dims[3] = {v.dims[0], v.dims[1], v.dims[2]};
  // A row of blocks (fixed by, bz) at a time: its slices' rows, each slice's a contiguous run,
  // copied into one strip (their pages made resident in one call, a mapped file's not faulted
  // in 64 KiB at a time), then each block taken from the strip, which stays in the cache, instead
  // of each block's 64-byte rows a slice apart in the whole volume (Freddy by reference without the
  // host cache: 0.46-0.55 s of hashing on 2 threads before, 0.40-0.49 s so).
  const size_t vs = ScalarSize(v.type);
  const uint64_t slice = static_cast<uint64_t>(v.dims[0] * v.dims[1]) * vs;
  const int64_t rows_of_blocks = index.grid[1] * index.grid[2];
  ParallelFor(threads, rows_of_blocks, [&](int64_t item) {
    const int64_t by = item % index.grid[1], bz = item / index.grid[1];
    VoxelView strip = v;
    strip.dims = {v.dims[0], std::min<int64_t>(side, v.dims[1] - by * side),
                  std::min<int64_t>(side, v.dims[2] - bz * side)};
    const size_t run = static_cast<size_t>(strip.dims[0] * strip.dims[1]) * vs;  // a slice's rows of the strip
    std::vector<uint8_t> copy(run * static_cast<size_t>(strip.dims[2]));
    for (int64_t z = 0; z < strip.dims[2]; ++z) {
      const uint8_t* from = v.data + static_cast<uint64_t>(bz * side + z) * slice +
                            static_cast<uint64_t>(by * side) * static_cast<uint64_t>(v.dims[0]) * vs;
      PopulateForRead(from, run);
      std::memcpy(copy.data() + static_cast<size_t>(z) * run, from, run);
    }
    strip.data = copy.data();
    for (int64_t bx = 0; bx < index.grid[0]; ++bx) {
      const auto block = ExtractBlock(strip, side, bx, 0, 0);
      index.hashes[index.at(bx, by, bz)] =
          HashBlock(v.type,
                    xdr::BlockExtent(dims, side, static_cast<uint32_t>(bx), static_cast<uint32_t>(by),
                                     static_cast<uint32_t>(bz)),
                    block.data(), block.size());
    }
  });
  return index;
}

std::vector<size_t> FootprintBlocks(const CellFootprint& fp, const BlockIndex& index) {
  // Layer by layer of blocks (side slices each), the blocks some slice's rectangle meets, marked
  // on the layer's columns and rows, then listed in index order: ascending, each once.
  std::vector<size_t> out;
  const int64_t side = index.side;
  const int64_t gx = index.grid[0], gy = index.grid[1];
  std::vector<uint8_t> mark;
  for (int64_t k = fp.z0; k < fp.z1;) {
    const int64_t bz = k / side, end = std::min(fp.z1, (bz + 1) * side);
    int64_t lo_y = gy, hi_y = -1, lo_x = gx, hi_x = -1;
    mark.assign(static_cast<size_t>(gx * gy), 0);
    for (; k < end; ++k) {
      const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
      if (r.empty()) continue;
      const int64_t y0 = r.y0 / side, y1 = (r.y1 - 1) / side, x0 = r.x0 / side, x1 = (r.x1 - 1) / side;
      lo_y = std::min(lo_y, y0), hi_y = std::max(hi_y, y1), lo_x = std::min(lo_x, x0), hi_x = std::max(hi_x, x1);
      for (int64_t by = y0; by <= y1; ++by)
        for (int64_t bx = x0; bx <= x1; ++bx) mark[static_cast<size_t>(by * gx + bx)] = 1;
    }
    for (int64_t by = lo_y; by <= hi_y; ++by)
      for (int64_t bx = lo_x; bx <= hi_x; ++bx) {
        if (mark[static_cast<size_t>(by * gx + bx)]) out.push_back(index.at(bx, by, bz));
      }
  }
  return out;
}

xdr::CellRequest MakeBlockCellRequest(const VoxelView& v, const RenderSettings& settings, const Rect& cell,
                                      const CellFootprint& fp, const BlockIndex& index,
                                      const std::vector<size_t>& blocks, const std::vector<bool>& send_data,
                                      xdr::Codec codec) {
  xdr::CellRequest m = RequestFor(v, settings, cell, codec);
  m.mode = 1;
  const Dims off = fp.box_offset(), dims = fp.box_dims();
  for (int a = 0; a < 3; ++a) m.box[a] = off[a], m.box[a + 3] = off[a] + dims[a];
  m.block_side = index.side;
  const int vs = static_cast<int>(ScalarSize(v.type));
  for (size_t k = 0; k < blocks.size(); ++k) {
    const size_t i = blocks[k];
    xdr::WireBlock b;
    const auto at = index.coords(i);
    b.bx = static_cast<uint32_t>(at[0]), b.by = static_cast<uint32_t>(at[1]), b.bz = static_cast<uint32_t>(at[2]);
    b.hash = index.hashes[i];
    if (send_data[k]) {
      const auto raw = ExtractBlock(v, index.side, b.bx, b.by, b.bz);
      b.has_data = 1;
      b.raw_size = raw.size();
      b.data = xdr::Encode(codec, raw.data(), raw.size(), vs);
    }
    m.blocks.push_back(std::move(b));
  }
  return m;
}

xdr::CellRequest MakeSourceCellRequest(const VoxelView& v, const xdr::WireSource& source,
                                       const RenderSettings& settings, const Rect& cell, const CellFootprint& fp,
                                       const BlockIndex& index, const std::vector<size_t>& blocks,
                                       const std::vector<bool>& held, xdr::Codec codec) {
  xdr::CellRequest m = MakeBlockCellRequest(v, settings, cell, fp, index, blocks, std::vector<bool>(blocks.size()), codec);
  m.mode = 2;
  m.source = source;
  for (size_t k = 0; k < blocks.size(); ++k) m.blocks[k].has_data = held[k] ? 0 : 2;
  return m;
}

xdr::CellRequest MakePlacedCellRequest(const VoxelView& v, const xdr::WireSource& source, const xdr::BlockHash& volume,
                                       const RenderSettings& settings, const Rect& cell, const CellFootprint& fp,
                                       const BlockIndex& index, const std::vector<size_t>& blocks, xdr::Codec codec) {
  xdr::CellRequest m = RequestFor(v, settings, cell, codec);
  m.mode = 3;
  const Dims off = fp.box_offset(), dims = fp.box_dims();
  for (int a = 0; a < 3; ++a) m.box[a] = off[a], m.box[a + 3] = off[a] + dims[a];
  m.block_side = index.side;
  m.volume = volume;
  m.source = source;
  for (size_t k = 0; k < blocks.size();) {
    // A run: the blocks after this one at the next places of the same row.
    const size_t first = blocks[k];
    const auto at = index.coords(first);
    size_t n = 1;
    while (k + n < blocks.size() && blocks[k + n] == first + n && at[0] + static_cast<int64_t>(n) < index.grid[0]) ++n;
    m.runs.push_back({static_cast<uint32_t>(at[0]), static_cast<uint32_t>(at[0] + static_cast<int64_t>(n)),
                      static_cast<uint32_t>(at[1]), static_cast<uint32_t>(at[2])});
    k += n;
  }
  return m;
}

std::vector<xdr::WireBlock> PlacedBlocks(const xdr::CellRequest& m, const std::vector<xdr::BlockHash>& hashes,
                                         const int64_t grid[3]) {
  std::vector<xdr::WireBlock> out;
  size_t n = 0;
  for (const auto& r : m.runs) n += r.bx1 - r.bx0;
  out.reserve(n);
  for (const auto& r : m.runs) {
    for (uint32_t bx = r.bx0; bx < r.bx1; ++bx) {
      xdr::WireBlock b;
      b.bx = bx, b.by = r.by, b.bz = r.bz;
      b.hash = hashes[BlockAt(grid, bx, r.by, r.bz)];
      out.push_back(b);
    }
  }
  return out;
}

size_t BlockHashOf::operator()(const xdr::BlockHash& h) const {
  size_t v;
  std::memcpy(&v, h.data(), sizeof v);
  return v;
}

}  // namespace shastra
