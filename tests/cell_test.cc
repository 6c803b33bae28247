// The distributed algorithm without sockets: cells out, results back, assembled image identical
// to the local render (DESIGN: "byte-identical ... for every partition").
#include <catch2/catch.hpp>

#include "renderd/cell.h"
#include "volume/partition.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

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

TEST_CASE("Distributed cells assemble to the local render's bytes", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSheppLogan, {48, 44, 36}, ScalarType::kU16);
  REQUIRE(vol.ok());
  vol->spacing = {1, 1, 1.5};
  TfContext ctx;
  ctx.data_min = 0, ctx.data_max = 2500;
  int images = 0;
  for (Sampler sampler : {Sampler::kNearest, Sampler::kTrilinear}) {
    for (Shading shading : {Shading::kNone, Shading::kZBuffer, Shading::kGradient}) {
      RenderSettings s;
      s.width = 80, s.height = 64;
      s.camera.azimuth = 35, s.camera.elevation = 20;
      s.sampler = sampler, s.shading = shading;
      s.tf = ResolveTransferFunction("ct-skin", ctx).value();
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
          const xdr::CellRequest req = RoundTrip(MakeCellRequest(vol.value(), s, cell, fp, codec),
                                                 xdr::EncodeCellRequest, xdr::DecodeCellRequest);
          auto res = RenderCellRequest(req, 1);
          REQUIRE(res.ok());
          results.push_back(RoundTrip(res.value(), xdr::EncodeCellResult, xdr::DecodeCellResult));
        }
        const RenderedImage assembled = AssembleImage(results, s, geo);
        INFO(SamplerName(sampler) << " " << ShadingName(shading) << " partition " << p << " codec "
                                  << xdr::CodecName(codec) << " cells " << cells.size());
        CHECK(assembled.rgba == local->rgba);
        CHECK(assembled.depth == local->depth);
        ++images;
      }
    }
  }
  CHECK(images == 18);
}

TEST_CASE("RenderCellRequest rejects inconsistent requests naming the field", "[cell]") {
  auto vol = MakePhantom(PhantomKind::kSpheres, {16, 16, 16}, ScalarType::kU8);
  RenderSettings s;
  s.width = s.height = 16;
  TfContext ctx;
  ctx.data_max = 255;
  s.tf = ResolveTransferFunction("grey", ctx).value();
  const ViewGeometry geo(vol->dims, vol->spacing, s.camera, 16, 16);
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
