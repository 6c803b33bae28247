// libFuzzer target: sequences of CELL_REQUESTs through the render server's real path, as
// renderd serves them (make fuzz FUZZ_TARGET=renderd_fuzz; `make fuzz` runs both targets). Each
// input is one connection's worth of requests against a fresh small BlockCache and VolumeStore and
// a small --max-cell-mb: every request is encoded, decoded as the server decodes it
// (DecodeCellRequest), then PrepareCell (admit into the cache and the assembled volumes) and,
// when that succeeds, RenderPreparedCell. Blocks reuse hashes sent earlier in the same input, at
// other positions, with other types and extents; coded data is either right or the fuzzer's
// bytes. Mode 2 names a small file under the run's --data-root (right or wrong size, offset and
// byte order, its blocks' right hashes or others) or a path outside it; mode 3 names blocks by
// place in runs (inside or not, ascending or not) of the last SOURCE_QUERY's list of hashes (or
// another). Volumes and images are tiny, and at most one cell an input (the one it picks) is cast, so
// that an input costs little more than one small cast. It must never crash, read out of bounds,
// leak, or return a result of the wrong size.
#include <fuzzer/FuzzedDataProvider.h>
#include <stdlib.h>

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "renderd/protocol.h"
#include "renderd/server.h"
#include "xdr/codec.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

using namespace shastra;

namespace {

constexpr uint64_t kCache = 16 << 10;     // bytes of blocks, and as much for assembled volumes
constexpr uint64_t kMaxBrick = 64 << 10;  // this run's --max-cell-mb

// The run's data root and the one file in it (12^3 four-byte voxels after up to 64 bytes).
struct SourceFile {
  std::string dir, path;
  std::vector<uint8_t> bytes;
  SourceFile() {
    char tmpl[] = "/tmp/renderd_fuzz.XXXXXX";
    if (!::mkdtemp(tmpl)) __builtin_trap();
    dir = tmpl;
    path = dir + "/volume.raw";
    bytes.resize(12 * 12 * 12 * 4 + 64);
    for (size_t i = 0; i < bytes.size(); ++i) bytes[i] = static_cast<uint8_t>((i * 31 + 7) >> 3);
    FILE* f = std::fopen(path.c_str(), "wb");
    if (!f || std::fwrite(bytes.data(), 1, bytes.size(), f) != bytes.size()) __builtin_trap();
    std::fclose(f);
  }
  ~SourceFile() {
    std::remove(path.c_str());
    std::remove(dir.c_str());
  }
};
const SourceFile& Source() {
  static const SourceFile file;
  return file;
}

struct Sent {
  xdr::BlockHash hash;
  std::vector<uint8_t> coded;  // as it was sent (with the codec of its request)
  uint64_t raw_size;
};

// The fixed part of a request: a tiny image, one grey transfer function, the fuzzer's camera.
xdr::CellRequest Base(FuzzedDataProvider& in) {
  RenderSettings s;
  s.width = in.ConsumeIntegralInRange(1, 8);
  s.height = in.ConsumeIntegralInRange(1, 8);
  s.camera.azimuth = in.ConsumeIntegralInRange(-180, 180);
  s.camera.elevation = in.ConsumeIntegralInRange(-90, 90);
  s.camera.projection = in.ConsumeBool() ? Projection::kPerspective : Projection::kOrthographic;
  s.shading = static_cast<Shading>(in.ConsumeIntegralInRange(0, 2));
  s.sampler = static_cast<Sampler>(in.ConsumeIntegralInRange(0, 1));
  s.empty_space_skipping = in.ConsumeBool();
  s.tf.opacity = {{0, 0}, {100, 0.5}, {255, 1}};
  s.tf.color = {{0, 0, 0, 0}, {255, 1, 1, 1}};
  xdr::CellRequest m;
  SettingsToWire(s, &m);
  m.x = in.ConsumeIntegralInRange(0, s.width - 1);
  m.y = in.ConsumeIntegralInRange(0, s.height - 1);
  m.w = in.ConsumeIntegralInRange(1, s.width - m.x);
  m.h = in.ConsumeIntegralInRange(1, s.height - m.y);
  m.scalar_type = in.ConsumeIntegralInRange(0, 3);
  // Mostly one of two shapes (so that slots and blocks are shared), sometimes any small one.
  const int shape = in.ConsumeIntegralInRange(0, 3);
  for (int a = 0; a < 3; ++a) {
    m.dims[a] = shape == 0 ? 9 : shape == 1 ? 6 : in.ConsumeIntegralInRange(1, 12);
    m.spacing[a] = 1;
  }
  m.codec = in.ConsumeIntegralInRange(0, 2);
  return m;
}

std::vector<uint8_t> Voxels(FuzzedDataProvider& in, size_t bytes) {
  std::vector<uint8_t> v(bytes, 0);
  const uint8_t fill = in.ConsumeIntegral<uint8_t>();
  for (size_t i = 0; i < bytes; i += 7) v[i] = fill;
  return v;
}

int ValueSize(const xdr::CellRequest& m) { return static_cast<int>(ScalarSize(static_cast<ScalarType>(m.scalar_type))); }

void Footprint(FuzzedDataProvider& in, xdr::CellRequest* m) {
  m->mode = 0;
  m->z0 = in.ConsumeIntegralInRange<int64_t>(0, m->dims[2] - 1);
  const int64_t n = in.ConsumeIntegralInRange<int64_t>(0, m->dims[2] - m->z0);
  uint64_t voxels = 0;
  for (int64_t k = 0; k < n; ++k) {
    xdr::WireSlice r;
    r.x0 = in.ConsumeIntegralInRange<int64_t>(0, m->dims[0]);
    r.x1 = in.ConsumeIntegralInRange<int64_t>(r.x0, m->dims[0]);
    r.y0 = in.ConsumeIntegralInRange<int64_t>(0, m->dims[1]);
    r.y1 = in.ConsumeIntegralInRange<int64_t>(r.y0, m->dims[1]);
    voxels += static_cast<uint64_t>((r.x1 - r.x0) * (r.y1 - r.y0));
    m->slices.push_back(r);
  }
  m->raw_size = voxels * static_cast<uint64_t>(ValueSize(*m));
  if (in.ConsumeBool()) {
    const auto raw = Voxels(in, m->raw_size);
    m->data = xdr::Encode(static_cast<xdr::Codec>(m->codec), raw.data(), raw.size(), ValueSize(*m));
  } else {
    m->data = in.ConsumeBytes<uint8_t>(in.ConsumeIntegralInRange(0, 64));
  }
}

void Blocks(FuzzedDataProvider& in, std::vector<Sent>* sent, const xdr::BlockHash& digest, xdr::CellRequest* m) {
  const int pick = in.ConsumeIntegralInRange(0, 7);
  m->mode = pick < 2 ? 2 : pick == 2 ? 3 : 1;
  if (m->mode >= 2) {
    const SourceFile& f = Source();
    const int where = in.ConsumeIntegralInRange(0, 7);
    m->source.path = where == 0 ? "/etc/passwd" : where == 1 ? f.dir + "/../volume.raw" : where == 2 ? f.dir + "/none" : f.path;
    m->source.size = f.bytes.size() + (in.ConsumeIntegralInRange(0, 7) == 0 ? 1 : 0);
    m->source.offset = in.ConsumeIntegralInRange(0, 64);
    m->source.big_endian = in.ConsumeBool();
  }
  for (int a = 0; a < 3; ++a) {
    m->box[a] = in.ConsumeIntegralInRange<int64_t>(0, m->dims[a] - 1);
    m->box[a + 3] = in.ConsumeIntegralInRange<int64_t>(m->box[a] + 1, m->dims[a]);
  }
  m->block_side = in.ConsumeBool() ? 4 : 8;
  if (m->mode == 3) {
    // By place: mostly the last SOURCE_QUERY's list of hashes, runs mostly ascending and inside.
    m->volume = digest;
    if (in.ConsumeIntegralInRange(0, 7) == 0) m->volume[in.ConsumeIntegralInRange(0, 31)] ^= 1;
    const int runs = in.ConsumeIntegralInRange(0, 5);
    uint32_t by = 0, bz = 0;
    for (int k = 0; k < runs; ++k) {
      xdr::WireRun r;
      by += in.ConsumeIntegralInRange(0, 1), bz += in.ConsumeIntegralInRange(0, 1);
      r.by = by, r.bz = bz;
      r.bx0 = in.ConsumeIntegralInRange(0, 3);
      r.bx1 = r.bx0 + in.ConsumeIntegralInRange(0, 3);
      m->runs.push_back(r);
    }
    return;
  }
  const int n = in.ConsumeIntegralInRange(0, 6);
  for (int k = 0; k < n; ++k) {
    xdr::WireBlock b;
    b.bx = in.ConsumeIntegralInRange(0, 3), b.by = in.ConsumeIntegralInRange(0, 3), b.bz = in.ConsumeIntegralInRange(0, 3);
    auto ext = xdr::BlockExtent(m->dims, m->block_side, b.bx, b.by, b.bz);
    const int how = in.ConsumeIntegralInRange(0, 3);
    if (how == 0 && !sent->empty()) {  // a hash sent before, named here (maybe elsewhere, maybe with data)
      const Sent& s = (*sent)[in.ConsumeIntegralInRange<size_t>(0, sent->size() - 1)];
      b.hash = s.hash;
      if (in.ConsumeBool()) b.has_data = 1, b.raw_size = s.raw_size, b.data = s.coded;
    } else {
      // Data for this position's extent, or (how 3) for a one-voxel block under this position.
      if (how == 3) ext = {1, 1, 1};
      const ScalarType type = static_cast<ScalarType>(m->scalar_type);
      const auto raw = Voxels(in, static_cast<size_t>(ext[0] * ext[1] * ext[2]) * ScalarSize(type));
      b.hash = HashBlock(type, ext, raw.data(), raw.size());
      b.has_data = how != 2;
      if (m->mode == 2 && how == 2) {
        // To be read from the file: mostly with the hash of what is there.
        b.has_data = 2;
        if (ext[0] > 0 && m->source.offset + static_cast<uint64_t>(m->dims[0] * m->dims[1] * m->dims[2]) * ScalarSize(type) <=
                              Source().bytes.size() && in.ConsumeIntegralInRange(0, 3) != 0) {
          const auto there = ReadSourceBlock(Source().bytes.data() + m->source.offset, *m, b);
          b.hash = HashBlock(type, ext, there.data(), there.size());
        }
      }
      if (b.has_data) {
        b.raw_size = raw.size();
        b.data = xdr::Encode(static_cast<xdr::Codec>(m->codec), raw.data(), raw.size(), ValueSize(*m));
        if (in.ConsumeIntegralInRange(0, 7) == 0) b.data = in.ConsumeBytes<uint8_t>(in.ConsumeIntegralInRange(0, 32));
        sent->push_back({b.hash, b.data, b.raw_size});
      }
    }
    m->blocks.push_back(std::move(b));
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  FuzzedDataProvider in(data, size);
  BlockCache cache(kCache);
  VolumeStore volumes(kCache);
  SourceFiles sources({Source().dir});
  std::vector<Sent> sent;
  xdr::BlockHash digest{};  // of the last SOURCE_QUERY's hashes
  bool cast = false;
  for (int step = 0; step < 8 && in.remaining_bytes() > 0; ++step) {
    xdr::CellRequest m = Base(in);
    if (in.ConsumeIntegralInRange(0, 7) == 0) {
      // SOURCE_QUERY: the file's volume taken whole, with its blocks' hashes or some others.
      xdr::SourceQuery q;
      q.block_side = in.ConsumeBool() ? 4 : 8;
      q.scalar_type = m.scalar_type;
      std::copy(m.dims, m.dims + 3, q.dims);
      std::copy(m.spacing, m.spacing + 3, q.spacing);
      q.source = {Source().path, Source().bytes.size(), static_cast<uint64_t>(in.ConsumeIntegralInRange(0, 16) * 4), 0};
      xdr::CellRequest shape = m;
      shape.block_side = q.block_side;
      shape.source = q.source;
      int64_t g[3];
      for (int a = 0; a < 3; ++a) g[a] = (q.dims[a] + q.block_side - 1) / q.block_side;
      for (size_t i = 0; i < static_cast<size_t>(g[0] * g[1] * g[2]); ++i) {
        const auto at = BlockCoords(g, i);
        xdr::WireBlock b;
        b.bx = static_cast<uint32_t>(at[0]), b.by = static_cast<uint32_t>(at[1]), b.bz = static_cast<uint32_t>(at[2]);
        const auto there = ReadSourceBlock(Source().bytes.data() + q.source.offset, shape, b);
        q.hashes.push_back(HashBlock(static_cast<ScalarType>(q.scalar_type),
                                     xdr::BlockExtent(q.dims, q.block_side, b.bx, b.by, b.bz), there.data(), there.size()));
        if (in.ConsumeIntegralInRange(0, 15) == 0) q.hashes.back()[0] ^= 1;
        sent.push_back({q.hashes.back(), {}, 0});  // named later without data
      }
      digest = BlockListDigest(q.hashes);
      auto file = MappedFile::Open(Source().path);
      if (file.ok() && volumes.AdoptFile(q, file.value()) == VolumeStore::Adoption::kNeedsGrid) {
        volumes.AdoptFile(q, file.value(), VolumeStore::FileGrid(q, *file.value(), 1));
      }
      continue;
    }
    if (in.ConsumeBool()) Blocks(in, &sent, digest, &m);
    else Footprint(in, &m);
    // Through the wire as renderd reads it: what the decoder refuses never reaches PrepareCell.
    const std::vector<uint8_t> body = xdr::EncodeCellRequest(m, 1);
    xdr::Decoder d(body.data(), body.size());
    xdr::Header h;
    xdr::CellRequest got;
    if (!xdr::DecodeHeader(&d, &h) || !xdr::DecodeCellRequest(&d, &got)) continue;
    auto prepared = PrepareCell(std::move(got), &cache, kMaxBrick, &volumes, &sources);
    if (!prepared.ok() || cast || !in.ConsumeBool()) continue;
    cast = true;
    auto result = RenderPreparedCell(prepared.value(), 1);
    if (result.ok() && (result->rgba.size() != static_cast<size_t>(m.w * m.h) * 4 ||
                        result->depth.size() != static_cast<size_t>(m.w * m.h))) {
      __builtin_trap();
    }
    if (cache.used() > kCache) __builtin_trap();
  }
  return 0;
}
