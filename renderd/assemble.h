// renderd/assemble.h — the client's side of a distributed frame's pixels: cells that came back
// from render servers, in any order, made into the image (paper §2.6).
//
// It owns the whole frame's colour and depth as cells are pasted. The result is the same pixels
// as the local RenderImage of the same view (each cell's cast is byte-identical to the local one,
// and shading and compositing are the local code). Results are trusted to match `expected`: the
// caller (renderd/client.h) checks each result's rectangle first. ImageAssembler keeps references
// to the settings and geometry it is given: they must outlive it. Not thread-safe: the caller
// serializes Add; no errors.
#ifndef SHASTRA_RENDERD_ASSEMBLE_H_
#define SHASTRA_RENDERD_ASSEMBLE_H_

#include <cstdint>
#include <vector>

#include "volume/partition.h"
#include "volume/render.h"
#include "xdr/messages.h"

namespace shastra {

// Builds the image as cells arrive in any order: each cell is pasted and, with z-buffer shading,
// every pixel whose own and neighbours' depths are now all known is shaded at once — a cell's
// interior on arrival, its border pixels when the neighbouring cells are in (paper §2.6). Pixels
// of no expected cell are "nothing hit" from the start. Each shaded pixel is composited over the
// background as it is shaded, so that Finish() only hands the image over; the result is the same
// pixels as RenderImage. Not thread-safe: the caller serializes Add.
class ImageAssembler {
 public:
  ImageAssembler(const RenderSettings& settings, const ViewGeometry& geometry, const std::vector<Rect>& expected);
  void Add(const xdr::CellResult& cell);
  size_t shaded_pixels() const { return shaded_count_; }  // pixels final so far
  RenderedImage Finish();

 private:
  bool Ready(int x, int y) const;
  void ShadeRun(int y, int x0, int x1);
  const RenderSettings& settings_;
  const ViewGeometry& geometry_;
  CellImage whole_;
  std::vector<uint8_t> shaded_rgba_;          // premultiplied, after shading
  std::vector<uint8_t> final_rgba_;           // composited over the background, as shaded
  std::vector<uint8_t> known_, shaded_;       // per pixel
  size_t shaded_count_ = 0;
  RenderStats stats_;
};

// One call: all cells at once.
RenderedImage AssembleImage(const std::vector<xdr::CellResult>& cells, const RenderSettings& settings,
                            const ViewGeometry& geometry);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_ASSEMBLE_H_
