// xdr/codec.h — codecs for voxel payloads on the wire (paper §2.6).
//
// kRle0 is the paper's scheme: only zeros are run-length coded. Values are kept as they are;
// a run of r zeros becomes the value 0 followed by r (a count of the same width as the values,
// so an isolated zero doubles, as the paper notes). kZstd is libzstd; kNone copies.
//
// The declared size is a peer's claim: Decode refuses it before allocating anything when it is
// more than kMaxCodecRatio times the coded bytes (no encoder here ever codes tighter: zstd's
// densest block, a run, is 4 bytes for 128 KiB; Encode cuts rle0 runs of 4-byte values to keep
// within it), and the output can never outgrow what was declared (a zstd frame without a content
// size is decoded as a stream into a buffer that grows as output arrives, up to the declared size).
// Decoders check every count against the declared output size before writing.
#ifndef SHASTRA_XDR_CODEC_H_
#define SHASTRA_XDR_CODEC_H_

#include <cstdint>
#include <string_view>
#include <vector>

#include "base/status.h"

namespace shastra::xdr {

enum class Codec : uint32_t { kNone = 0, kRle0 = 1, kZstd = 2 };
// The most raw bytes one coded byte may stand for.
constexpr uint64_t kMaxCodecRatio = 32768;
const char* CodecName(Codec c);
bool ParseCodec(std::string_view text, Codec* c);

// value_size is 1, 2 or 4 (u8; u16/i16; f32). size must be a multiple of it.
std::vector<uint8_t> Encode(Codec codec, const uint8_t* data, size_t size, int value_size);
// raw_size is the size the sender declared (checked against the caller's own limit first);
// kCorrupt names what is wrong, kTooLarge a declared size above kMaxCodecRatio times `size`.
Result<std::vector<uint8_t>> Decode(Codec codec, const uint8_t* data, size_t size, size_t raw_size,
                                    int value_size);

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_CODEC_H_
