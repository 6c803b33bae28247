// xdr/xdr.h — the SHASTRA layer's wire format: XDR (RFC 4506) through libtirpc, inside ONC-RPC
// record marking (RFC 5531 §11), with a header on every message.
//
//   record   = { u32 mark: top bit = last fragment, low 31 bits = fragment length } fragment...
//   message  = u32 magic 'SHST' | u32 version | u32 type | u32 request_id | payload (XDR)
//
// Every message type has exactly one Encode and one Decode function (xdr/messages.h). Decoders
// check every length against the bytes that remain and against per-field limits before anything
// is allocated, and name the field that failed ("hello.role: length 70000 exceeds 64").
// Nothing here knows about sockets; xdr/connection.h carries frames over Boost.Asio.
//
// Thread safety: Encoder and Decoder are plain values used by one thread at a time.
#ifndef SHASTRA_XDR_XDR_H_
#define SHASTRA_XDR_XDR_H_

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "base/status.h"

namespace shastra::xdr {

constexpr uint32_t kMagic = 0x53485354;  // "SHST"
// Protocol versions this build speaks; HELLO negotiates the highest common one.
//   1: HELLO, ERROR, CELL_REQUEST with the footprint's voxels inline, CELL_RESULT.
//   2: adds CACHE_QUERY / CACHE_STATE and CELL_REQUEST mode 1 (volume blocks by content hash).
constexpr uint32_t kMinVersion = 1;
//   3: cell requests for several views at once.
//   4: CELL_REQUEST mode 3 (a mapped file's blocks named by their place, in runs).
constexpr uint32_t kMaxVersion = 4;
// Default ceiling on one record (all fragments together); daemons may lower or raise it.
constexpr uint32_t kDefaultMaxRecord = 512u << 20;
// The ceiling until the peer is authenticated (without a secret: until its HELLO is answered):
// the handshake's messages are a few hundred bytes, so a stranger cannot make a daemon reserve
// more (xdr/handshake.h, Handshake::MaxRecord).
constexpr uint32_t kPreAuthMaxRecord = 4096;

// Wire error codes (sent in ERROR messages; stable numbers, documented in shastra-protocol(5)).
enum class WireError : uint32_t {
  kBadFrame = 1,        // record mark / length invalid or above the limit
  kBadMagic = 2,
  kVersion = 3,         // no common protocol version, or a message of the wrong version
  kUnknownType = 4,
  kMalformed = 5,       // truncated body, trailing bytes, a field out of range
  kUnexpected = 6,      // a valid message that is not allowed now (e.g. before HELLO)
  kAuth = 7,
  kRenderFailed = 8,
  kInternal = 9,
  kTooLarge = 10,       // the request exceeds a limit of this server (e.g. renderd --max-cell-mb)
  kMissingData = 11,    // a referenced volume block is not (or no longer) cached: send it inline
  kRefused = 12,        // a valid request that cannot be done (unknown role or host, spawn failed)
  kNoSource = 13,       // the cell's source file cannot be read here (or differs): send its blocks inline
};

// Appends XDR items to a growing buffer through libtirpc's xdrmem streams.
class Encoder {
 public:
  Encoder();
  void U32(uint32_t v);
  void I32(int32_t v);
  void U64(uint64_t v);
  void I64(int64_t v);
  void F32(float v);
  void F64(double v);
  void Bool(bool v) { U32(v ? 1 : 0); }
  void String(std::string_view s);                 // u32 length + bytes + padding
  void Opaque(const void* data, size_t size);      // u32 length + bytes + padding
  void FixedOpaque(const void* data, size_t size);  // bytes + padding, no length
  // Room for `more` bytes after those encoded so far (a message that knows its size: one
  // allocation, not a copy per doubling).
  void Reserve(size_t more) { buf_.reserve(buf_.size() + more); }
  const std::vector<uint8_t>& bytes() const { return buf_; }
  std::vector<uint8_t> Take() { return std::move(buf_); }

 private:
  template <typename Fn>
  void Put(size_t size, Fn&& fn);
  std::vector<uint8_t> buf_;
};

// Reads XDR items from a byte range. The first failure sticks: later reads fail too, and
// status() names the first field that could not be read.
class Decoder {
 public:
  Decoder(const uint8_t* data, size_t size);
  bool U32(uint32_t* v, const char* field);
  bool I32(int32_t* v, const char* field);
  bool U64(uint64_t* v, const char* field);
  bool I64(int64_t* v, const char* field);
  bool F32(float* v, const char* field);
  bool F64(double* v, const char* field);
  bool Bool(bool* v, const char* field);
  bool String(std::string* s, size_t max_len, const char* field);
  bool Opaque(std::vector<uint8_t>* out, size_t max_len, const char* field);
  bool FixedOpaque(void* out, size_t size, const char* field);
  // A count of items, each at least min_item_bytes on the wire: fails before any allocation
  // when the remaining bytes cannot hold that many.
  bool Count(uint32_t* n, uint32_t max, size_t min_item_bytes, const char* field);
  // Fails unless every byte was consumed.
  bool End(const char* what);
  bool Fail(const std::string& message);  // records a field-specific error; returns false
  bool ok() const { return status_.ok(); }
  const Status& status() const { return status_; }
  size_t remaining() const { return size_ - pos_; }

 private:
  bool Take(size_t n, const char* field);
  // One item of `bytes` wire bytes, decoded by fn(pointer to them): false names `field`.
  template <typename Fn>
  bool Item(size_t bytes, const char* field, Fn&& fn);
  const uint8_t* data_;
  size_t size_;
  size_t pos_ = 0;
  Status status_;
};

// ---- Record marking ------------------------------------------------------------------------------

// Wraps one message body as a single-fragment record.
// The 4-byte mark of a one-fragment record of `body_size` bytes (RFC 5531 §11: last fragment).
std::array<uint8_t, 4> RecordMark(size_t body_size);
std::vector<uint8_t> FrameRecord(const std::vector<uint8_t>& body);

// Incremental record reader for a byte stream: feed bytes as they arrive; complete records
// come out. Lengths are checked against max_record before any buffer grows, and the buffer grows
// with the bytes that arrive, never by what a length claims.
class RecordReader {
 public:
  explicit RecordReader(uint32_t max_record = kDefaultMaxRecord) : max_(max_record) {}
  // The ceiling for the records whose first mark is read from now on (the handshake lifts it).
  void set_max_record(uint32_t max_record) { max_ = max_record; }
  // True while a record has begun (a byte of it arrived) and is not complete: the span a
  // read-progress deadline covers.
  bool in_record() const { return mark_have_ > 0 || in_fragment_ || !record_.empty(); }
  // Consumes up to `size` bytes; returns how many were used. Stops after a complete record
  // (take it with TakeRecord) or on error (status()).
  size_t Feed(const uint8_t* data, size_t size);
  bool has_record() const { return complete_; }
  std::vector<uint8_t> TakeRecord();
  const Status& status() const { return status_; }
  // Bytes of the header still expected (4 when idle), for readers that pull exact sizes.
  size_t WantBytes() const;

 private:
  uint32_t max_;
  uint8_t mark_[4];
  size_t mark_have_ = 0;
  uint32_t frag_left_ = 0;
  bool last_frag_ = false;
  bool in_fragment_ = false;
  bool complete_ = false;
  std::vector<uint8_t> record_;
  Status status_;
};

// ---- Message header --------------------------------------------------------------------------------

struct Header {
  uint32_t version = kMaxVersion;
  uint32_t type = 0;
  uint32_t request_id = 0;
};
void EncodeHeader(const Header& h, Encoder* e);
// Sets the version field of an encoded message body (Encode* stamp kMaxVersion; a connection that
// agreed on an older version stamps that one before sending).
void StampVersion(std::vector<uint8_t>* body, uint32_t version);
// Checks the magic; leaves version/type checks to the caller (who knows the negotiated version).
bool DecodeHeader(Decoder* d, Header* h);

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_XDR_H_
