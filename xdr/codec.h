// xdr/codec.h — codecs for voxel payloads on the wire (paper §2.6).
//
// kRle0 is the paper's scheme: only zeros are run-length coded. Values are kept as they are;
// a run of r zeros becomes the value 0 followed by r (a count of the same width as the values,
// so an isolated zero doubles, as the paper notes). kZstd is libzstd; kNone copies.
// Decoders check every count against the declared output size before writing.
#ifndef SHASTRA_XDR_CODEC_H_
#define SHASTRA_XDR_CODEC_H_

#include <cstdint>
#include <string_view>
#include <vector>

#include "base/status.h"

namespace shastra::xdr {

enum class Codec : uint32_t { kNone = 0, kRle0 = 1, kZstd = 2 };
const char* CodecName(Codec c);
bool ParseCodec(std::string_view text, Codec* c);

// value_size is 1, 2 or 4 (u8; u16/i16; f32). size must be a multiple of it.
std::vector<uint8_t> Encode(Codec codec, const uint8_t* data, size_t size, int value_size);
// raw_size is the size the sender declared (checked against the caller's own limit first).
Result<std::vector<uint8_t>> Decode(Codec codec, const uint8_t* data, size_t size, size_t raw_size,
                                    int value_size);

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_CODEC_H_
