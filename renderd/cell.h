// renderd/cell.h — one image cell of the distributed algorithm, on both sides of the wire.
//
// The client (poly's coordinator) turns a view, a volume and a cell into an xdr::CellRequest
// carrying the cell's footprint voxels (volume/partition.h); the render server turns the request
// back into a Brick and RenderSettings and casts the cell. The cast is byte-identical to the same
// pixels of a local render (the renderer's guarantee plus the footprint's), so the client only
// has to paste results, shade with the z-buffer and composite: AssembleImage.
// Shape note: poly/ includes this header (DESIGN lists poly -> volume, xdr; this adds renderd).
#ifndef SHASTRA_RENDERD_CELL_H_
#define SHASTRA_RENDERD_CELL_H_

#include <vector>

#include "volume/partition.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/codec.h"
#include "xdr/messages.h"

namespace shastra {

xdr::CellRequest MakeCellRequest(const Volume& volume, const RenderSettings& settings, const Rect& cell,
                                 const CellFootprint& footprint, xdr::Codec codec);

// Checks and converts the request (errors name the field), decodes the voxels, casts the cell.
Result<xdr::CellResult> RenderCellRequest(const xdr::CellRequest& request, int threads);

// Settings as they travel; SettingsFromWire validates.
void SettingsToWire(const RenderSettings& s, xdr::CellRequest* m);
Result<RenderSettings> SettingsFromWire(const xdr::CellRequest& m);

// Pastes cast cells into a whole image (pixels of no cell stay "nothing hit"), then z-buffer
// shading (when chosen) and compositing: the same pixels as RenderImage.
RenderedImage AssembleImage(const std::vector<xdr::CellResult>& cells, const RenderSettings& settings,
                            const ViewGeometry& geometry);

}  // namespace shastra

#endif  // SHASTRA_RENDERD_CELL_H_
