#include "xdr/messages.h"

#include <algorithm>

namespace shastra::xdr {

const char* MsgTypeName(uint32_t type) {
  switch (static_cast<MsgType>(type)) {
    case MsgType::kHello: return "HELLO";
    case MsgType::kError: return "ERROR";
  }
  return "unknown";
}

namespace {

Encoder Start(MsgType type, uint32_t request_id) {
  Encoder e;
  Header h;
  h.type = static_cast<uint32_t>(type);
  h.request_id = request_id;
  EncodeHeader(h, &e);
  return e;
}

}  // namespace

std::vector<uint8_t> EncodeHello(const Hello& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kHello, request_id);
  e.U32(m.min_version);
  e.U32(m.max_version);
  e.String(m.role);
  e.String(m.name);
  return e.Take();
}

bool DecodeHello(Decoder* d, Hello* m) {
  if (!(d->U32(&m->min_version, "hello.min_version") && d->U32(&m->max_version, "hello.max_version") &&
        d->String(&m->role, kMaxRoleLength, "hello.role") && d->String(&m->name, kMaxNameLength, "hello.name"))) {
    return false;
  }
  if (m->min_version > m->max_version) {
    return d->Fail("hello: min_version " + std::to_string(m->min_version) + " is above max_version " +
                   std::to_string(m->max_version));
  }
  return d->End("hello");
}

std::vector<uint8_t> EncodeError(const Error& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kError, request_id);
  e.U32(m.code);
  e.String(m.text.size() > kMaxErrorText ? m.text.substr(0, kMaxErrorText) : m.text);
  return e.Take();
}

bool DecodeError(Decoder* d, Error* m) {
  return d->U32(&m->code, "error.code") && d->String(&m->text, kMaxErrorText, "error.text") && d->End("error");
}

uint32_t NegotiateVersion(uint32_t a_min, uint32_t a_max, uint32_t b_min, uint32_t b_max) {
  const uint32_t hi = std::min(a_max, b_max), lo = std::max(a_min, b_min);
  return hi >= lo ? hi : 0;
}

}  // namespace shastra::xdr
