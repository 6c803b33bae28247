// xdr/messages.h — the message catalogue: one struct, one Encode and one Decode per message.
//
// Encode* produces a complete message body (header + payload) ready for FrameRecord; Decode*
// takes the payload decoder positioned after the header and must consume it exactly. Field limits
// are the k* constants below; shastra-protocol(5) documents every field in XDR terms.
#ifndef SHASTRA_XDR_MESSAGES_H_
#define SHASTRA_XDR_MESSAGES_H_

#include <cstdint>
#include <string>
#include <vector>

#include "xdr/xdr.h"

namespace shastra::xdr {

enum class MsgType : uint32_t {
  kHello = 1,
  kError = 2,
};
const char* MsgTypeName(uint32_t type);  // "HELLO", ... or "unknown"

constexpr size_t kMaxRoleLength = 32;
constexpr size_t kMaxNameLength = 256;
constexpr size_t kMaxErrorText = 4096;

// First message on every connection, in both directions. The client offers [min, max]; the
// server answers with HELLO carrying chosen = the highest version both speak (min == max ==
// chosen), or ERROR kVersion naming both ranges.
struct Hello {
  uint32_t min_version = kMinVersion;
  uint32_t max_version = kMaxVersion;
  std::string role;  // "client", "renderd", "kernel", "session", "poly"
  std::string name;  // host:pid or user name, for logs
};
std::vector<uint8_t> EncodeHello(const Hello& m, uint32_t request_id);
bool DecodeHello(Decoder* d, Hello* m);

struct Error {
  uint32_t code = 0;  // WireError
  std::string text;   // one sentence for the person who must act
};
std::vector<uint8_t> EncodeError(const Error& m, uint32_t request_id);
bool DecodeError(Decoder* d, Error* m);

// Picks the highest version in both [a_min, a_max] and [b_min, b_max]; 0 when none.
uint32_t NegotiateVersion(uint32_t a_min, uint32_t a_max, uint32_t b_min, uint32_t b_max);

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_MESSAGES_H_
