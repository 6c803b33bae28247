// Placeholder until the GDCM reader lands (being written now).
#include "volume/volume.h"
namespace shastra {
Result<Volume> ReadDicomSeries(const std::string& directory) {
  return Unsupported(directory + ": DICOM reading is not built yet");
}
}  // namespace shastra
