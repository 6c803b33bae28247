// The distributed algorithm without sockets: cells out, results back, assembled image identical
// to the local render (DESIGN: "byte-identical ... for every partition").
#include <catch2/catch.hpp>

#include <cstring>
#include <limits>
#include <random>
#include <set>

#include "renderd/assemble.h"
#include "renderd/protocol.h"
#include "renderd/server.h"
#include "volume/partition.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

// For each of `blocks`: whether `cache` lacks it (its data must be sent).
// Which of `blocks` the server lacks: neither its cache nor (when given) its assembled volumes
// hold them (what a CACHE_QUERY answers).
std::vector<bool> NotIn(BlockCache& cache, const BlockIndex& index, const std::vector<size_t>& blocks,
                        const VolumeStore* volumes = nullptr) {
  std::vector<bool> send(blocks.size());
  for (size_t k = 0; k < blocks.size(); ++k) {
    const xdr::BlockHash& h = index.hashes[blocks[k]];
    send[k] = cache.Get(h) == nullptr && !(volumes && volumes->HoldsHash(h));
  }
  return send;
}

// Encodes, decodes and re-encodes a message; the bytes must agree (STYLE 9).
template <typename M, typename Enc, typename Dec>
M RoundTrip(const M& m, Enc encode, Dec decode) {
  const auto bytes = encode(m, 9u);
  xdr::Decoder d(bytes.data(), bytes.size());
  xdr::Header h;
  REQUIRE(xdr::DecodeHeader(&d, &h));
  M back;
  REQUIRE(decode(&d, &back));
  CHECK(encode(back, 9u) == bytes);
  return back;
}

TEST_CASE("BuildBlockIndex hashes each block as ExtractBlock and HashBlock do, partial and byte-swapped blocks too",
          "[cell]") {
  std::mt19937 rng(7);
  std::vector<uint8_t> data(static_cast<size_t>(37 * 21 * 19) * 2);
  for (auto& b : data) b = static_cast<uint8_t>(rng());
  for (bool swapped : {false, true}) {
    VoxelView v;
    v.type = ScalarType::kU16;
    v.dims = {37, 21, 19};  // 3 x 2 x 2 blocks of 16, the last of each axis partial
    v.data = data.data();
    v.swapped = swapped;
    for (int threads : {1, 3}) {
      const BlockIndex index = BuildBlockIndex(v, 16, threads);
      REQUIRE(index.count() == 12);
      const int64_t dims[3] = {37, 21, 19};
      std::set<xdr::BlockHash> distinct;
      for (size_t i = 0; i < index.count(); ++i) {
        const auto [bx, by, bz] = index.coords(i);
        const auto block = ExtractBlock(v, 16, bx, by, bz);
        const auto ext = xdr::BlockExtent(dims, 16, static_cast<uint32_t>(bx), static_cast<uint32_t>(by),
                                          static_cast<uint32_t>(bz));
        CHECK(index.hashes[i] == HashBlock(v.type, ext, block.data(), block.size()));
        distinct.insert(index.hashes[i]);
      }
      CHECK(distinct.size() == 12);  // random voxels: a hash each
    }
  }
}

TEST_CASE("Distributed cells assemble to the local render's bytes", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSheppLogan, {48, 44, 36}, ScalarType::kU16);
  REQUIRE(vol.ok());
  vol->spacing = {1, 1, 1.5};
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 2500;
  for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
    for (Shading shading : {Shading::kNone, Shading::kZBuffer, Shading::kGradient}) {
      RenderSettings s;
      s.width = 80, s.height = 64;
      s.camera.azimuth = 35, s.camera.elevation = 20;
      s.sampler = sampler, s.shading = shading;
      s.tf = ResolveTransferFunction("ct-skin-bone", ctx).value();
      s.cutaways = {ParseCutaway("box:24,-1,18,60,22,60").value()};
      auto local = RenderImage(vol.value(), s, 2);
      REQUIRE(local.ok());
      const ViewGeometry geo(vol->dims, vol->spacing, s.camera, s.width, s.height);
      AdaptiveBounds bounds;
      bounds.max_bytes = 16 << 10, bounds.min_bytes = 1 << 10, bounds.min_side = 4;
      const std::vector<std::vector<Rect>> partitions = {
          PartitionEqual(s.width, s.height, 16), PartitionEqual(s.width, s.height, 7),
          PartitionAdaptive(geo, vol->dims, vol->type, s.width, s.height, StencilRadius(s), bounds)};
      int p = 0;
      for (const auto& cells : partitions) {
        const xdr::Codec codec = static_cast<xdr::Codec>(p++ % 3);
        std::vector<xdr::CellResult> results;
        for (const Rect& cell : cells) {
          const CellFootprint fp = ComputeFootprint(geo, vol->dims, cell, StencilRadius(s));
          const xdr::CellRequest req = RoundTrip(
              MakeCellRequest(vol.value(), s, cell, fp, codec),
              [](const xdr::CellRequest& m, uint32_t id) { return xdr::EncodeCellRequest(m, id); },
              [](xdr::Decoder* d, xdr::CellRequest* m) { return xdr::DecodeCellRequest(d, m); });
          auto res = RenderCellRequest(req, 1);
          REQUIRE(res.ok());
          res->codec = static_cast<uint32_t>(codec);
          const uint32_t version = p == 2 ? 1 : 2;  // version 1 sends the pixels plain
          results.push_back(RoundTrip(
              res.value(), [&](const xdr::CellResult& m, uint32_t id) { return xdr::EncodeCellResult(m, id, version); },
              [&](xdr::Decoder* d, xdr::CellResult* m) { return xdr::DecodeCellResult(d, m, version); }));
        }
        const RenderedImage assembled = AssembleImage(results, s, geo);
        INFO(SamplerName(sampler) << " " << ShadingName(shading) << " partition " << p << " codec "
                                  << xdr::CodecName(codec) << " cells " << cells.size());
        CHECK(assembled.rgba == local->rgba);
        CHECK(assembled.depth == local->depth);
      }
    }
  }
}

// The version-2 path: blocks by content hash, first sent, then named from the server's cache.
TEST_CASE("Cells sent as cached blocks render the local bytes; a second frame sends no voxels", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSheppLogan, {70, 66, 40}, ScalarType::kI16);
  REQUIRE(vol.ok());
  vol->spacing = {1, 1, 1.25};
  TfContext ctx;
  ComputeRange(vol.value(), &ctx.data_min, &ctx.data_max);
  RenderSettings s;
  s.width = 96, s.height = 80;
  s.camera.azimuth = 20, s.camera.elevation = 25;
  s.tf = ResolveTransferFunction("ct-soft", ctx).value();
  const BlockIndex index = BuildBlockIndex(vol.value(), 16, 2);
  CHECK(index.grid[0] == 5);
  CHECK(index.grid[2] == 3);
  BlockCache cache(64 << 20);
  for (Shading shading : {Shading::kZBuffer, Shading::kGradient}) {
    s.shading = shading;
    for (int frame = 0; frame < 2; ++frame) {
      s.camera.azimuth += 7;
      auto local = RenderImage(vol.value(), s, 1);
      REQUIRE(local.ok());
      const ViewGeometry geo(vol->dims, vol->spacing, s.camera, s.width, s.height);
      std::vector<xdr::CellResult> results;
      size_t with_data = 0, referenced = 0;
      for (const Rect& cell : PartitionEqual(s.width, s.height, 24)) {
        const CellFootprint fp = ComputeFootprint(geo, vol->dims, cell, StencilRadius(s));
        if (fp.voxels() == 0) continue;
        const std::vector<size_t> blocks = FootprintBlocks(fp, index);
        // Every footprint voxel lies in one of the named blocks.
        for (int64_t k = fp.z0; k < fp.z1; ++k) {
          const SliceRect& r = fp.slices[static_cast<size_t>(k - fp.z0)];
          for (int64_t y : {r.y0, r.y1 - 1})
            for (int64_t x : {r.x0, r.x1 - 1}) {
              if (r.empty()) continue;
              CHECK(std::binary_search(blocks.begin(), blocks.end(), index.at(x / 16, y / 16, k / 16)));
            }
        }
        const std::vector<bool> send = NotIn(cache, index, blocks);
        with_data += static_cast<size_t>(std::count(send.begin(), send.end(), true));
        referenced += static_cast<size_t>(std::count(send.begin(), send.end(), false));
        const xdr::CellRequest req = RoundTrip(
            MakeBlockCellRequest(vol.value(), s, cell, fp, index, blocks, send, xdr::Codec::kZstd),
            [](const xdr::CellRequest& m, uint32_t id) { return xdr::EncodeCellRequest(m, id, 2); },
            [](xdr::Decoder* d, xdr::CellRequest* m) { return xdr::DecodeCellRequest(d, m, 2); });
        auto prepared = PrepareCell(req, &cache, 0);
        REQUIRE(prepared.ok());
        auto res = RenderPreparedCell(prepared.value(), 1);
        REQUIRE(res.ok());
        results.push_back(std::move(res.value()));
      }
      const RenderedImage assembled = AssembleImage(results, s, geo);
      INFO(ShadingName(shading) << " frame " << frame);
      CHECK(assembled.rgba == local->rgba);
      CHECK(assembled.depth == local->depth);
      if (frame == 1 || shading == Shading::kGradient) {
        CHECK(with_data == 0);  // everything this view needs was cached by the frame before
        CHECK(referenced > 0);
      } else {
        CHECK(with_data > 0);
      }
    }
  }
  CHECK(cache.size() <= index.count());
}

// The assembled-volume tests' scene: a 60x52x44 u16 head, a copy of the same shape with other
// voxels, and a 72x64 view of them in ct-skin.
struct SlotScene {
  Result<Volume> vol = MakePhantom(PhantomKind::kSheppLogan, {60, 52, 44}, ScalarType::kU16);
  Volume other;
  RenderSettings s;
  SlotScene() {
    REQUIRE(vol.ok());
    other = vol.value();
    for (size_t i = 0; i < other.data.size(); i += 7) other.data[i] ^= 0x5;  // same shape, other voxels
    TfContext ctx;
    ComputeRange(vol.value(), &ctx.data_min, &ctx.data_max);
    s.width = 72, s.height = 64;
    s.camera.azimuth = 40, s.camera.elevation = 20;
    s.tf = ResolveTransferFunction("ct-skin-bone", ctx).value();
  }
};

TEST_CASE("A server's assembled volumes render cells byte-identically, one slot per distinct volume", "[cell]") {
  SlotScene scene;
  auto& vol = scene.vol;
  const Volume& other = scene.other;
  RenderSettings s = scene.s;
  BlockCache cache(64 << 20);
  VolumeStore volumes(64 << 20);
  size_t whole = 0;
  for (int pass = 0; pass < 3; ++pass) {
    const Volume& v = pass == 1 ? other : vol.value();
    const BlockIndex index = BuildBlockIndex(v, 16, 1);
    for (Shading shading : {Shading::kZBuffer, Shading::kGradient}) {
      s.shading = shading;
      auto local = RenderImage(v, s, 1);
      REQUIRE(local.ok());
      const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
      std::vector<xdr::CellResult> results;
      for (const Rect& cell : PartitionEqual(s.width, s.height, 16)) {
        const CellFootprint fp = ComputeFootprint(geo, v.dims, cell, StencilRadius(s));
        if (fp.voxels() == 0) continue;
        const std::vector<size_t> blocks = FootprintBlocks(fp, index);
        const std::vector<bool> send = NotIn(cache, index, blocks, &volumes);
        auto prepared = PrepareCell(MakeBlockCellRequest(v, s, cell, fp, index, blocks, send, xdr::Codec::kRle0),
                                    &cache, 0, &volumes);
        REQUIRE(prepared.ok());
        REQUIRE(prepared->slot != nullptr);
        whole += prepared->whole ? 1 : 0;
        auto res = RenderPreparedCell(prepared.value(), 1);
        REQUIRE(res.ok());
        results.push_back(std::move(res.value()));
      }
      const RenderedImage img = AssembleImage(results, s, geo);
      INFO("pass " << pass << " " << ShadingName(shading));
      CHECK(img.rgba == local->rgba);
      CHECK(img.depth == local->depth);
    }
  }
  CHECK(volumes.slots() == 2);  // the altered volume could not share the first one's slot
  CHECK(whole > 0);             // settled volumes render from the whole slot
}

TEST_CASE("A server's assembled volume counts the blocks it holds, not the volume; another volume makes room",
          "[cell]") {
  SlotScene scene;
  auto& vol = scene.vol;
  const Volume& other = scene.other;
  RenderSettings s = scene.s;
  s.shading = Shading::kGradient;
  // Voxels only (a server's slot keeps no gradient records): 137 280 voxels x 2 bytes = 268 KiB
  // a volume; the store holds one, not two.
  const uint64_t whole = vol->voxel_count() * 2;
  const uint64_t kStore = whole * 2 - 1;
  BlockCache cache(64 << 20);
  VolumeStore volumes(kStore);
  const ViewGeometry geo(vol->dims, vol->spacing, s.camera, s.width, s.height);
  // Renders the cells of `v` within the image's rows [y0, y1); returns them.
  auto render = [&](const Volume& v, int y0, int y1) {
    const BlockIndex index = BuildBlockIndex(v, 16, 1);
    std::vector<xdr::CellResult> results;
    for (const Rect& cell : PartitionEqual(s.width, s.height, 16)) {
      if (cell.y < y0 || cell.y >= y1) continue;
      const CellFootprint fp = ComputeFootprint(geo, v.dims, cell, StencilRadius(s));
      if (fp.voxels() == 0) continue;
      const std::vector<size_t> blocks = FootprintBlocks(fp, index);
      const std::vector<bool> send = NotIn(cache, index, blocks, &volumes);
      auto prepared = PrepareCell(MakeBlockCellRequest(v, s, cell, fp, index, blocks, send, xdr::Codec::kRle0), &cache,
                                  0, &volumes);
      REQUIRE(prepared.ok());
      REQUIRE(prepared->slot != nullptr);
      CHECK(prepared->whole);  // every cell from the assembled volume
      CHECK(volumes.used() <= kStore);
      auto res = RenderPreparedCell(prepared.value(), 1);
      REQUIRE(res.ok());
      results.push_back(std::move(res.value()));
    }
    return results;
  };
  // The top band's blocks only: a part of the volume.
  render(vol.value(), 0, 16);
  const uint64_t band = volumes.used();
  CHECK(band > 0);
  CHECK(band < whole * 3 / 4);
  // Then the rest: the whole image, identical to the local render.
  std::vector<xdr::CellResult> results = render(vol.value(), 0, s.height);
  auto local = RenderImage(vol.value(), s, 1);
  REQUIRE(local.ok());
  const RenderedImage img = AssembleImage(results, s, geo);
  CHECK(img.rgba == local->rgba);
  CHECK(img.depth == local->depth);
  CHECK(volumes.used() > band);
  CHECK(volumes.used() <= whole + (64 << 10));  // the voxels held, and the bookkeeping
  // Another volume of the same shape needs a slot of its own: the first one makes room.
  render(other, 0, s.height);
  CHECK(volumes.slots() == 1);
  CHECK(volumes.used() <= kStore);
}

TEST_CASE("A server's assembled volume holds the voxels the view reaches, each block once, and no gradient records",
          "[cell]") {
  auto phantom = MakePhantom(PhantomKind::kSheppLogan, {128, 112, 96}, ScalarType::kU16);
  REQUIRE(phantom.ok());
  const Volume& vol = phantom.value();
  RenderSettings s = SlotScene().s;
  s.shading = Shading::kGradient;
  TfContext ctx;
  ComputeRange(vol, &ctx.data_min, &ctx.data_max);
  BlockCache cache(64 << 20);
  VolumeStore volumes(64 << 20);
  const BlockIndex index = BuildBlockIndex(vol, 16, 1);
  const uint64_t voxels = vol.voxel_count() * 2;
  std::set<size_t> seen;  // the blocks cells were sent with or named
  // One frame of every cell, bottom band first (so that blocks arrive beside records already
  // made); returns how many cells were cast from the whole slot, and checks the image.
  auto frame = [&]() {
    const ViewGeometry geo(vol.dims, vol.spacing, s.camera, s.width, s.height);
    // Cells as big against the volume as a server's cells of a big one: each brings a good part
    // of what it needs.
    std::vector<Rect> cells = PartitionEqual(s.width, s.height, 36);
    std::reverse(cells.begin(), cells.end());
    std::vector<xdr::CellResult> results;
    size_t whole = 0;
    for (const Rect& cell : cells) {
      const CellFootprint fp = ComputeFootprint(geo, vol.dims, cell, StencilRadius(s));
      if (fp.voxels() == 0) continue;
      const std::vector<size_t> blocks = FootprintBlocks(fp, index);
      seen.insert(blocks.begin(), blocks.end());
      const std::vector<bool> send = NotIn(cache, index, blocks, &volumes);
      auto prepared = PrepareCell(MakeBlockCellRequest(vol, s, cell, fp, index, blocks, send, xdr::Codec::kRle0),
                                  &cache, 0, &volumes);
      INFO(prepared.status().message());
      REQUIRE(prepared.ok());
      whole += prepared->whole ? 1 : 0;
      auto res = RenderPreparedCell(prepared.value(), 1);
      REQUIRE(res.ok());
      results.push_back(std::move(res.value()));
    }
    auto local = RenderImage(vol, s, 1);
    REQUIRE(local.ok());
    const RenderedImage img = AssembleImage(results, s, geo);
    CHECK(img.rgba == local->rgba);
    CHECK(img.depth == local->depth);
    return whole;
  };
  // Bone only: a thin shell of the head. Trilinear sampling with gradient shading takes the
  // differences from the voxels as it goes: what the slot holds is the voxels the cells reached.
  s.tf = ResolveTransferFunction("ct-bone", ctx).value();
  CHECK(frame() > 0);
  const uint64_t bone = volumes.used();
  INFO("bone: " << bone << " bytes of " << voxels << " bytes of voxels");
  CHECK(bone > voxels * seen.size() / index.count() * 9 / 10);  // the voxels the view reaches
  CHECK(bone <= voxels * seen.size() / index.count() + (256 << 10));  // and nothing else but bookkeeping
  CHECK(cache.used() == 0);  // each block once: in the assembled volume, not the cache too
  for (size_t b : seen) CHECK(volumes.HoldsHash(index.hashes[b]));
  // A second frame turned a little, another transfer function that shows more of the head, and
  // nearest sampling: the images still match, and the slot still holds only voxels.
  s.camera.azimuth += 3;
  CHECK(frame() > 0);
  s.tf = ResolveTransferFunction("grey", ctx).value();
  CHECK(frame() > 0);
  s.sampler = Sampler::kNearest;
  CHECK(frame() > 0);
  CHECK(volumes.used() <= voxels + (256 << 10));
}

TEST_CASE("BlockGrid::Refresh gives Build's values where voxels are known and the type's range elsewhere", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSheppLogan, {37, 30, 21}, ScalarType::kI16);
  const Brick brick = WholeBrick(vol.value());
  const auto built = BlockGrid::Build(brick, 1);
  auto grid = BlockGrid::Unknown(brick);
  CHECK(grid->blocks == built->blocks);
  CHECK(grid->min[0] == -32768.0f);
  CHECK(grid->max[0] == 32767.0f);
  auto all = [](const Dims&, const Dims&) { return true; };
  grid->Refresh(brick, {0, 0, 0}, {37, 15, 21}, all);
  grid->Refresh(brick, {0, 15, 0}, {37, 30, 21}, all);
  CHECK(grid->min == built->min);
  CHECK(grid->max == built->max);
  // Voxels x >= 20 unknown: blocks reading them span the range; the others are exact.
  auto left = [](const Dims&, const Dims& last) { return last[0] < 20; };
  auto part = BlockGrid::Unknown(brick);
  part->Refresh(brick, {0, 0, 0}, {37, 30, 21}, left);
  for (int64_t bx = 0; bx < part->blocks[0]; ++bx) {
    const size_t i = static_cast<size_t>(bx);
    if (bx * 4 + 4 < 20) {
      CHECK(part->min[i] == built->min[i]);
    } else {
      CHECK(part->max[i] == 32767.0f);
    }
  }
}

TEST_CASE("FootprintBlocks lists, ascending and once each, every block some slice rectangle of a footprint meets", "[cell]") {
  std::mt19937 rng(5);
  for (int trial = 0; trial < 300; ++trial) {
    const Dims dims = {1 + static_cast<int64_t>(rng() % 150), 1 + static_cast<int64_t>(rng() % 150),
                       1 + static_cast<int64_t>(rng() % 150)};
    BlockIndex index;
    index.side = trial % 2 ? 32 : 16;
    for (int a = 0; a < 3; ++a) index.grid[a] = (dims[a] + index.side - 1) / index.side;
    CellFootprint fp;
    fp.z0 = static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[2]));
    fp.z1 = fp.z0 + static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[2] - fp.z0 + 1));
    std::set<size_t> want;
    for (int64_t k = fp.z0; k < fp.z1; ++k) {
      SliceRect r;
      if (rng() % 5 != 0) {
        r.x0 = static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[0]));
        r.x1 = r.x0 + 1 + static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[0] - r.x0));
        r.y0 = static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[1]));
        r.y1 = r.y0 + 1 + static_cast<int64_t>(rng() % static_cast<uint64_t>(dims[1] - r.y0));
        for (int64_t y = r.y0; y < r.y1; ++y)
          for (int64_t x = r.x0; x < r.x1; ++x) want.insert(index.at(x / index.side, y / index.side, k / index.side));
      }
      fp.slices.push_back(r);
    }
    const std::vector<size_t> got = FootprintBlocks(fp, index);
    CHECK(got == std::vector<size_t>(want.begin(), want.end()));
  }
}

TEST_CASE("BlockGrid::Build and ComputeRange give each block's and the volume's exact min and max for every type (the range of finite voxels)", "[cell]") {
  // Random voxels over each type's whole range (float: with infinities), shapes with rows
  // shorter and longer than the vector runs and partial blocks on every axis; each block against
  // its own loop over the same voxels (Refresh), the range against a plain loop.
  std::mt19937 rng(11);
  const Dims shapes[] = {{37, 30, 21}, {70, 9, 5}, {1, 1, 1}, {33, 1, 4}, {64, 8, 9}, {5, 66, 3}};
  for (ScalarType type : {ScalarType::kU8, ScalarType::kU16, ScalarType::kI16, ScalarType::kF32}) {
    for (const Dims& d : shapes) {
      Volume vol;
      vol.type = type, vol.dims = d;
      const size_t n = static_cast<size_t>(d[0] * d[1] * d[2]);
      vol.data.resize(n * ScalarSize(type));
      double lo = std::numeric_limits<double>::infinity(), hi = -lo;
      for (size_t i = 0; i < n; ++i) {
        double v = 0;
        switch (type) {
          case ScalarType::kU8: vol.data[i] = static_cast<uint8_t>(rng()), v = vol.data[i]; break;
          case ScalarType::kU16: {
            const uint16_t x = static_cast<uint16_t>(rng());
            std::memcpy(vol.data.data() + 2 * i, &x, 2), v = x;
            break;
          }
          case ScalarType::kI16: {
            const int16_t x = static_cast<int16_t>(rng());
            std::memcpy(vol.data.data() + 2 * i, &x, 2), v = x;
            break;
          }
          case ScalarType::kF32: {
            const float x = rng() % 97 == 0 ? std::numeric_limits<float>::infinity()
                                            : static_cast<float>(static_cast<int32_t>(rng())) / 1024.0f;
            std::memcpy(vol.data.data() + 4 * i, &x, 4), v = x;
            break;
          }
        }
        if (std::isfinite(v)) lo = std::min(lo, v), hi = std::max(hi, v);  // (the range is of finite voxels)
      }
      const Brick brick = WholeBrick(vol);
      const auto built = BlockGrid::Build(brick, 2);
      auto each = BlockGrid::Unknown(brick);
      each->Refresh(brick, {0, 0, 0}, d, [](const Dims&, const Dims&) { return true; });
      INFO("type " << ScalarTypeName(type) << ", " << d[0] << "x" << d[1] << "x" << d[2]);
      CHECK(built->min == each->min);
      CHECK(built->max == each->max);
      double rlo = 0, rhi = 0;
      ComputeRange(ViewOf(vol), &rlo, &rhi, 2);
      CHECK(rlo == lo);
      CHECK(rhi == hi);
    }
  }
}

// A u8 spheres phantom of side n viewed whole in a side x side image with the grey preset.
struct GreyScene {
  Volume vol;
  RenderSettings s;
  GreyScene(int64_t n, int side) : vol(MakePhantom(PhantomKind::kSpheres, {n, n, n}, ScalarType::kU8).value()) {
    s.width = s.height = side;
    TfContext ctx;
    ctx.data_max = 255;
    s.tf = ResolveTransferFunction("grey", ctx).value();
  }
  ViewGeometry geometry() const { return ViewGeometry(vol.dims, vol.spacing, s.camera, s.width, s.height); }
};

TEST_CASE("PrepareCell names missing blocks, damaged blocks and oversized bricks", "[cell]") {
  GreyScene scene(40, 32);
  auto vol = Result<Volume>(scene.vol);
  const RenderSettings& s = scene.s;
  const ViewGeometry geo = scene.geometry();
  const Rect cell{8, 8, 16, 16};
  const CellFootprint fp = ComputeFootprint(geo, vol->dims, cell, 1);
  const BlockIndex index = BuildBlockIndex(vol.value(), 8, 1);
  const std::vector<size_t> blocks = FootprintBlocks(fp, index);
  REQUIRE(blocks.size() > 1);
  BlockCache cache(1 << 20);
  SECTION("referenced blocks the cache lacks") {
    auto req = MakeBlockCellRequest(vol.value(), s, cell, fp, index, blocks, std::vector<bool>(blocks.size(), false),
                                    xdr::Codec::kNone);
    auto r = PrepareCell(req, &cache, 0);
    REQUIRE_FALSE(r.ok());
    CHECK(r.status().code() == Code::kNotFound);
    CHECK_THAT(r.status().message(), Catch::Contains(std::to_string(blocks.size()) + " of the cell's"));
  }
  SECTION("a block whose bytes do not match its hash is refused and not cached") {
    auto req = MakeBlockCellRequest(vol.value(), s, cell, fp, index, blocks, std::vector<bool>(blocks.size(), true),
                                    xdr::Codec::kNone);
    req.blocks[1].data[3] ^= 0x40;
    auto r = PrepareCell(req, &cache, 0);
    REQUIRE_FALSE(r.ok());
    CHECK(r.status().code() == Code::kCorrupt);
    CHECK_THAT(r.status().message(), Catch::Contains("SHA-256"));
    CHECK(cache.Get(req.blocks[1].hash) == nullptr);
  }
  SECTION("a brick above the server's limit") {
    auto req = MakeCellRequest(vol.value(), s, cell, fp, xdr::Codec::kRle0);
    auto r = PrepareCell(req, &cache, 1024);
    REQUIRE_FALSE(r.ok());
    CHECK(r.status().code() == Code::kTooLarge);
    CHECK_THAT(r.status().message(), Catch::Contains("--max-cell-mb"));
  }
}

TEST_CASE("BlockCache evicts the least recently used blocks to stay within its bytes", "[cell]") {
  BlockCache cache(3000);
  auto block = [](uint8_t v) { return std::make_shared<const std::vector<uint8_t>>(1000, v); };
  auto hash = [](uint8_t v) {
    xdr::BlockHash h{};
    h[0] = v;
    h[31] = v;
    return h;
  };
  cache.Put(hash(1), {ScalarType::kU8, {10, 10, 10}}, block(1));
  cache.Put(hash(2), {ScalarType::kU8, {10, 10, 10}}, block(2));
  cache.Put(hash(3), {ScalarType::kU8, {10, 10, 10}}, block(3));
  CHECK(cache.used() == 3000);
  REQUIRE(cache.Get(hash(1)) != nullptr);  // 1 is now the most recent; 2 the least
  cache.Put(hash(4), {ScalarType::kU8, {10, 10, 10}}, block(4));
  CHECK(cache.Get(hash(2)) == nullptr);
  CHECK(cache.Get(hash(1)) != nullptr);
  CHECK(cache.Get(hash(3)) != nullptr);
  CHECK((*cache.Get(hash(4)))[0] == 4);
  CHECK(cache.used() == 3000);
  cache.Put(hash(9), {ScalarType::kU8, {10, 10, 50}}, std::make_shared<const std::vector<uint8_t>>(5000, 9));  // larger than it all
  CHECK(cache.Get(hash(9)) == nullptr);
  CHECK(cache.size() == 3);
  // A block handed out stays valid after eviction.
  BlockData held = cache.Get(hash(3));
  for (uint8_t v = 10; v < 14; ++v) cache.Put(hash(v), {ScalarType::kU8, {10, 10, 10}}, block(v));
  CHECK(cache.Get(hash(3)) == nullptr);
  CHECK((*held)[999] == 3);
}

TEST_CASE("BlockLru as the client's mirror evicts what the server's BlockCache evicts", "[cell]") {
  // The coordinator names a block without its data when its mirror says the server holds it: the
  // two must agree after any sequence of sends (and the mirror forgets what the server lacked).
  BlockCache server(3500);
  BlockLru<char> mirror(3500);
  auto hash = [](int v) {
    xdr::BlockHash h{};
    h[0] = static_cast<uint8_t>(v);
    h[7] = static_cast<uint8_t>(v >> 8);
    return h;
  };
  const int sends[] = {1, 2, 3, 1, 4, 2, 5, 5, 6, 1, 7, 3, 8, 2};
  for (int v : sends) {
    const uint64_t bytes = 500 + 100 * static_cast<uint64_t>(v % 4);
    const BlockShape shape{ScalarType::kU8, {static_cast<int64_t>(bytes), 1, 1}};
    if (!server.Get(hash(v))) server.Put(hash(v), shape, std::make_shared<const std::vector<uint8_t>>(bytes, 0));
    mirror.Insert(hash(v), 0, bytes);
    CHECK(mirror.used() == server.used());
    CHECK(mirror.size() == server.size());
  }
  // Worked by hand: 3, 4, 5 and 6 were the least recently used when room was made; 3 came back.
  const std::set<int> expected = {1, 2, 3, 7, 8};
  for (int v = 1; v <= 8; ++v) {
    INFO("block " << v);
    const bool held = mirror.Find(hash(v)) != nullptr;
    CHECK(held == (expected.count(v) > 0));
    CHECK(held == (server.Get(hash(v)) != nullptr));
  }
  mirror.Erase(hash(8));
  CHECK(mirror.Find(hash(8)) == nullptr);
  CHECK(mirror.used() < server.used());
  mirror.Reset(100);
  CHECK(mirror.size() == 0);
  mirror.Insert(hash(2), 0, 200);  // above the new capacity: not kept
  CHECK(mirror.Find(hash(2)) == nullptr);
}

TEST_CASE("ImageAssembler shades cells as they arrive, borders once neighbours are in", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSheppLogan, {40, 40, 30}, ScalarType::kU16);
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 2500;
  RenderSettings s;
  s.width = 64, s.height = 48;
  s.shading = Shading::kZBuffer;
  s.camera.zoom = 1.6;  // the volume fills the image: every cell has work
  s.tf = ResolveTransferFunction("ct-skin-bone", ctx).value();
  auto local = RenderImage(vol.value(), s, 1);
  REQUIRE(local.ok());
  const ViewGeometry geo(vol->dims, vol->spacing, s.camera, s.width, s.height);
  const std::vector<Rect> cells = PartitionEqual(s.width, s.height, 16);
  REQUIRE(cells.size() == 12);
  std::vector<xdr::CellResult> results;
  for (const Rect& c : cells) {
    auto res = RenderCellRequest(MakeCellRequest(vol.value(), s, c, ComputeFootprint(geo, vol->dims, c, 1), xdr::Codec::kNone), 1);
    REQUIRE(res.ok());
    results.push_back(std::move(res.value()));
  }
  // Arrival order: a reversed checkerboard, so most cells come before their neighbours.
  std::vector<size_t> order;
  for (int pass = 0; pass < 2; ++pass)
    for (size_t i = cells.size(); i-- > 0;)
      if (static_cast<int>((cells[i].x / 16 + cells[i].y / 16) % 2) == pass) order.push_back(i);
  ImageAssembler a(s, geo, cells);
  CHECK(a.shaded_pixels() == 0);
  a.Add(results[order[0]]);
  // The first cell's interior (16x16 less what touches an unknown neighbour) is final at once.
  CHECK(a.shaded_pixels() >= 14 * 14);
  CHECK(a.shaded_pixels() < 16 * 16);
  for (size_t k = 1; k < order.size(); ++k) a.Add(results[order[k]]);
  CHECK(a.shaded_pixels() == static_cast<size_t>(s.width) * s.height);
  const RenderedImage img = a.Finish();
  CHECK(img.rgba == local->rgba);
  CHECK(img.depth == local->depth);
}

TEST_CASE("RenderCellRequest rejects inconsistent requests naming the field", "[cell]") {
  GreyScene scene(16, 16);
  auto vol = Result<Volume>(scene.vol);
  const RenderSettings& s = scene.s;
  const ViewGeometry geo = scene.geometry();
  const Rect cell{0, 0, 16, 16};
  xdr::CellRequest req = MakeCellRequest(vol.value(), s, cell, ComputeFootprint(geo, vol->dims, cell, 2), xdr::Codec::kRle0);
  SECTION("damaged voxel payload") {
    req.data.resize(req.data.size() / 2);
    auto r = RenderCellRequest(req, 1);
    REQUIRE_FALSE(r.ok());
    CHECK_THAT(r.status().message(), Catch::Contains("cell.data"));
  }
  SECTION("unsorted transfer function") {
    req.opacity = {{10, 0.5}, {5, 0.1}};
    auto r = RenderCellRequest(req, 1);
    REQUIRE_FALSE(r.ok());
    CHECK_THAT(r.status().message(), Catch::Contains("not sorted"));
  }
  SECTION("a rectangle outside the image fails to decode") {
    req.w = 17;
    const auto bytes = xdr::EncodeCellRequest(req, 1);
    xdr::Decoder d(bytes.data(), bytes.size());
    xdr::Header h;
    REQUIRE(xdr::DecodeHeader(&d, &h));
    xdr::CellRequest back;
    CHECK_FALSE(xdr::DecodeCellRequest(&d, &back));
    CHECK_THAT(d.status().message(), Catch::Contains("cell.rect") && Catch::Contains("not inside"));
  }
  SECTION("every truncation of a request fails cleanly") {
    const auto bytes = xdr::EncodeCellRequest(req, 1);
    for (size_t n = 0; n < bytes.size(); n += 7) {
      xdr::Decoder d(bytes.data(), n);
      xdr::Header h;
      xdr::CellRequest back;
      CHECK_FALSE((xdr::DecodeHeader(&d, &h) && xdr::DecodeCellRequest(&d, &back)));
    }
  }
}

}  // namespace
}  // namespace shastra
