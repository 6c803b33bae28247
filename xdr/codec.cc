#include "xdr/codec.h"

#include <zstd.h>

#include <algorithm>
#include <cstring>
#include <memory>

namespace shastra::xdr {

namespace {

// Values are handled as unsigned integers of their width; zero means all bits zero.
template <typename U>
std::vector<uint8_t> Rle0Encode(const uint8_t* data, size_t size) {
  const size_t n = size / sizeof(U);
  std::vector<U> out;
  out.reserve(n / 2 + 16);
  // A run is 2 values; 65535 values at most keeps 4-byte values within kMaxCodecRatio.
  constexpr uint64_t kMaxRun = std::min<uint64_t>(static_cast<U>(~U{0}), 65535);
  static_assert(kMaxRun * sizeof(U) <= kMaxCodecRatio * 2 * sizeof(U));
  size_t i = 0;
  while (i < n) {
    U v;
    std::memcpy(&v, data + i * sizeof(U), sizeof(U));
    if (v != 0) {
      out.push_back(v);
      ++i;
      continue;
    }
    size_t run = 1;
    while (i + run < n && run < kMaxRun) {
      U w;
      std::memcpy(&w, data + (i + run) * sizeof(U), sizeof(U));
      if (w != 0) break;
      ++run;
    }
    out.push_back(0);
    out.push_back(static_cast<U>(run));
    i += run;
  }
  std::vector<uint8_t> bytes(out.size() * sizeof(U));
  if (!out.empty()) std::memcpy(bytes.data(), out.data(), bytes.size());
  return bytes;
}

template <typename U>
Result<std::vector<uint8_t>> Rle0Decode(const uint8_t* data, size_t size, size_t raw_size) {
  if (size % sizeof(U) != 0 || raw_size % sizeof(U) != 0) {
    return Corrupt("rle0: payload of " + std::to_string(size) + " bytes is not whole values of " +
                   std::to_string(sizeof(U)) + " bytes");
  }
  const size_t n_in = size / sizeof(U), n_out = raw_size / sizeof(U);
  std::vector<uint8_t> out(raw_size);
  size_t o = 0;
  for (size_t i = 0; i < n_in; ++i) {
    U v;
    std::memcpy(&v, data + i * sizeof(U), sizeof(U));
    if (v != 0) {
      if (o >= n_out) return Corrupt("rle0: decodes to more than the declared " + std::to_string(raw_size) + " bytes");
      std::memcpy(out.data() + o * sizeof(U), &v, sizeof(U));
      ++o;
      continue;
    }
    if (i + 1 >= n_in) return Corrupt("rle0: a zero at the end has no run length");
    U run;
    std::memcpy(&run, data + (i + 1) * sizeof(U), sizeof(U));
    ++i;
    if (run == 0) return Corrupt("rle0: run length 0");
    if (run > n_out - o) return Corrupt("rle0: a run of " + std::to_string(run) + " zeros overflows the declared size");
    o += run;  // `out` is already zero
  }
  if (o != n_out) {
    return Corrupt("rle0: decodes to " + std::to_string(o * sizeof(U)) + " bytes, " + std::to_string(raw_size) +
                   " were declared");
  }
  return out;
}

Result<std::vector<uint8_t>> ZstdDecode(const uint8_t* data, size_t size, size_t raw_size) {
  const unsigned long long content = ZSTD_getFrameContentSize(data, size);
  if (content == ZSTD_CONTENTSIZE_ERROR) return Corrupt("zstd: not a zstd frame");
  const auto declared = [&](size_t n) {
    return Corrupt("zstd: decodes to " + std::string(n > raw_size ? "more than " : "") + std::to_string(n) +
                   " bytes, " + std::to_string(raw_size) + " declared");
  };
  if (content != ZSTD_CONTENTSIZE_UNKNOWN) {
    if (content != raw_size) {
      return Corrupt("zstd: frame holds " + std::to_string(content) + " bytes, " + std::to_string(raw_size) + " declared");
    }
    std::vector<uint8_t> out(raw_size);
    const size_t n = ZSTD_decompress(out.data(), out.size(), data, size);
    if (ZSTD_isError(n)) return Corrupt(std::string("zstd: ") + ZSTD_getErrorName(n));
    if (n != raw_size) return declared(n);
    return out;
  }
  // No content size in the frame: decode as a stream into a buffer that grows with the output,
  // never past the declared size; a byte more is an error, not a reallocation.
  std::unique_ptr<ZSTD_DCtx, size_t (*)(ZSTD_DCtx*)> dctx(ZSTD_createDCtx(), ZSTD_freeDCtx);
  if (!dctx) return Corrupt("zstd: cannot create a decoder");
  std::vector<uint8_t> out;
  ZSTD_inBuffer in{data, size, 0};
  size_t have = 0, hint = 1;
  uint8_t spare = 0;
  while (hint != 0 || in.pos < in.size) {
    if (have == out.size() && have < raw_size) {
      out.resize(std::min<size_t>(raw_size, std::max<size_t>(2 * out.size(), size_t{1} << 16)));
    }
    const bool full = have == raw_size;
    ZSTD_outBuffer o = full ? ZSTD_outBuffer{&spare, 1, 0} : ZSTD_outBuffer{out.data(), out.size(), have};
    const size_t in_before = in.pos, out_before = o.pos;
    hint = ZSTD_decompressStream(dctx.get(), &o, &in);
    if (ZSTD_isError(hint)) return Corrupt(std::string("zstd: ") + ZSTD_getErrorName(hint));
    if (full && o.pos > 0) return declared(raw_size + 1);
    if (!full) have = o.pos;
    if (in.pos == in_before && o.pos == out_before) return Corrupt("zstd: the frame is truncated");
  }
  if (have != raw_size) return declared(have);
  return out;
}

}  // namespace

const char* CodecName(Codec c) {
  switch (c) {
    case Codec::kNone: return "none";
    case Codec::kRle0: return "rle0";
    case Codec::kZstd: return "zstd";
  }
  return "?";
}

bool ParseCodec(std::string_view text, Codec* c) {
  if (text == "none") *c = Codec::kNone;
  else if (text == "rle0") *c = Codec::kRle0;
  else if (text == "zstd") *c = Codec::kZstd;
  else return false;
  return true;
}

std::vector<uint8_t> Encode(Codec codec, const uint8_t* data, size_t size, int value_size) {
  switch (codec) {
    case Codec::kNone: return std::vector<uint8_t>(data, data + size);
    case Codec::kRle0:
      if (value_size == 1) return Rle0Encode<uint8_t>(data, size);
      if (value_size == 2) return Rle0Encode<uint16_t>(data, size);
      return Rle0Encode<uint32_t>(data, size);
    case Codec::kZstd: {
      std::vector<uint8_t> out(ZSTD_compressBound(size));
      const size_t n = ZSTD_compress(out.data(), out.size(), data, size, 1);
      if (ZSTD_isError(n)) return std::vector<uint8_t>(data, data + size);  // cannot happen with compressBound
      out.resize(n);
      return out;
    }
  }
  return {};
}

Result<std::vector<uint8_t>> Decode(Codec codec, const uint8_t* data, size_t size, size_t raw_size, int value_size) {
  // Before anything is allocated: no codec here stands for more than kMaxCodecRatio bytes a byte.
  if (raw_size / kMaxCodecRatio > size || (raw_size > 0 && size == 0)) {
    return TooLarge(std::string(CodecName(codec)) + ": " + std::to_string(size) + " coded bytes cannot hold the " +
                    std::to_string(raw_size) + " declared (at most " + std::to_string(kMaxCodecRatio) +
                    " bytes a byte); the sender's sizes are wrong");
  }
  switch (codec) {
    case Codec::kNone:
      if (size != raw_size) {
        return Corrupt("none: payload has " + std::to_string(size) + " bytes, " + std::to_string(raw_size) + " declared");
      }
      return std::vector<uint8_t>(data, data + size);
    case Codec::kRle0:
      if (value_size == 1) return Rle0Decode<uint8_t>(data, size, raw_size);
      if (value_size == 2) return Rle0Decode<uint16_t>(data, size, raw_size);
      return Rle0Decode<uint32_t>(data, size, raw_size);
    case Codec::kZstd: return ZstdDecode(data, size, raw_size);
  }
  return Corrupt("unknown codec " + std::to_string(static_cast<uint32_t>(codec)));
}

}  // namespace shastra::xdr
