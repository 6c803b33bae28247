// volume/dicom_geometry.h — what ReadDicomSeries (volume/dicom.cc) does to a series' voxels and
// bytes beyond decoding them: the deflated transfer syntax inflated for the structure check, a
// gantry tilt measured and corrected, unevenly spaced slices resampled, MONOCHROME1 inverted.
// Plain functions on bytes and a Volume; no GDCM.
#ifndef SHASTRA_VOLUME_DICOM_GEOMETRY_H_
#define SHASTRA_VOLUME_DICOM_GEOMETRY_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "base/status.h"
#include "volume/volume.h"

namespace shastra::dicom {

// The most a deflated data set may inflate to (and at most 1000 times its stream).
constexpr uint64_t kMaxInflated = uint64_t{2} << 30;

// `bytes` up to `offset`, then the raw deflate stream after it inflated (kCorrupt naming `path`
// for a damaged or cut stream, kTooLarge past the bounds).
Result<std::vector<uint8_t>> Inflate(const std::string& path, const std::vector<uint8_t>& bytes, uint64_t offset);

// Gantry tilt: where each slice (ImagePositionPatient `ipp`, in order along the normal of the
// orientation `iop`) lies off the normal line through the first, in pixels along the rows (x) and
// the columns (y); *degrees the largest tilt. Empty when the slices stack straight (no offset
// above a twentieth of a pixel).
std::vector<std::array<double, 2>> InPlaneOffsets(const std::array<double, 6>& iop, const std::vector<Vec3d>& ipp,
                                                  double row_spacing, double col_spacing, double* degrees);

// Shifts each slice z back by offsets[z] (bilinear; outside the slice: the volume's lowest value).
void Unshear(Volume* v, const std::vector<std::array<double, 2>>& offsets);

// The slices of `v` (at `keys` mm along the normal, ascending) interpolated linearly onto planes
// `step` apart from the first; `dir` names the series in errors.
Result<Volume> ResampleEven(const std::string& dir, const Volume& v, const std::vector<double>& keys, double step);

// MONOCHROME1 turned around (lowest + highest - value): a higher value is brighter and denser.
void Invert(Volume* v);

}  // namespace shastra::dicom

#endif  // SHASTRA_VOLUME_DICOM_GEOMETRY_H_
