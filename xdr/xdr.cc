#include "xdr/xdr.h"

#include <rpc/xdr.h>

#include <cstring>

namespace shastra::xdr {

namespace {

size_t Padded(size_t n) { return (n + 3) & ~size_t{3}; }

}  // namespace

// ---- Encoder -----------------------------------------------------------------------------------------

Encoder::Encoder() { buf_.reserve(256); }

// Encodes one item of `size` wire bytes at the end of the buffer with a libtirpc xdrmem stream.
template <typename Fn>
void Encoder::Put(size_t size, Fn&& fn) {
  const size_t at = buf_.size();
  buf_.resize(at + size);
  XDR xdrs;
  xdrmem_create(&xdrs, reinterpret_cast<char*>(buf_.data() + at), static_cast<u_int>(size), XDR_ENCODE);
  const bool ok = fn(&xdrs);
  xdr_destroy(&xdrs);
  if (!ok) buf_.resize(at);  // cannot happen for the sizes computed here; keep the buffer sane
}

void Encoder::U32(uint32_t v) { Put(4, [&](XDR* x) { return xdr_u_int(x, &v); }); }
void Encoder::I32(int32_t v) { Put(4, [&](XDR* x) { return xdr_int(x, &v); }); }
void Encoder::U64(uint64_t v) {
  u_quad_t q = v;
  Put(8, [&](XDR* x) { return xdr_u_quad_t(x, &q); });
}
void Encoder::I64(int64_t v) {
  quad_t q = v;
  Put(8, [&](XDR* x) { return xdr_quad_t(x, &q); });
}
void Encoder::F32(float v) { Put(4, [&](XDR* x) { return xdr_float(x, &v); }); }
void Encoder::F64(double v) { Put(8, [&](XDR* x) { return xdr_double(x, &v); }); }

void Encoder::String(std::string_view s) { Opaque(s.data(), s.size()); }

void Encoder::Opaque(const void* data, size_t size) {
  U32(static_cast<uint32_t>(size));
  FixedOpaque(data, size);
}

// The bytes as they are, then zeros to a multiple of 4 (RFC 4506 §4.9, what xdr_opaque writes),
// appended without first zero-filling the room: a block's data is the bulk of a frame-0 request.
void Encoder::FixedOpaque(const void* data, size_t size) {
  const auto* p = static_cast<const uint8_t*>(data);
  buf_.insert(buf_.end(), p, p + size);
  buf_.insert(buf_.end(), Padded(size) - size, uint8_t{0});
}

// ---- Decoder -----------------------------------------------------------------------------------------

Decoder::Decoder(const uint8_t* data, size_t size) : data_(data), size_(size) {}

bool Decoder::Fail(const std::string& message) {
  if (status_.ok()) status_ = Corrupt(message);
  return false;
}

bool Decoder::Take(size_t n, const char* field) {
  if (!status_.ok()) return false;
  if (n > size_ - pos_) {
    return Fail(std::string(field) + ": message ends after " + std::to_string(pos_) + " bytes, " +
                std::to_string(n) + " more needed");
  }
  return true;
}

namespace {

// Decodes one libtirpc item of type Wire at `at` (`size` bytes) into *out.
template <typename Wire, typename Out>
bool DecodeAs(const uint8_t* at, size_t size, Out* out, bool_t (*fn)(XDR*, Wire*)) {
  XDR xdrs;
  xdrmem_create(&xdrs, const_cast<char*>(reinterpret_cast<const char*>(at)), static_cast<u_int>(size), XDR_DECODE);
  Wire w{};
  const bool ok = fn(&xdrs, &w);
  xdr_destroy(&xdrs);
  if (ok) *out = static_cast<Out>(w);
  return ok;
}

}  // namespace

template <typename Fn>
bool Decoder::Item(size_t bytes, const char* field, Fn&& fn) {
  if (!Take(bytes, field)) return false;
  if (!fn(data_ + pos_)) return Fail(std::string(field) + ": cannot decode");
  pos_ += bytes;
  return true;
}

bool Decoder::U32(uint32_t* v, const char* field) {
  return Item(4, field, [v](const uint8_t* at) { return DecodeAs<u_int>(at, 4, v, xdr_u_int); });
}
bool Decoder::I32(int32_t* v, const char* field) {
  return Item(4, field, [v](const uint8_t* at) { return DecodeAs<int>(at, 4, v, xdr_int); });
}
bool Decoder::F32(float* v, const char* field) {
  return Item(4, field, [v](const uint8_t* at) { return DecodeAs<float>(at, 4, v, xdr_float); });
}
bool Decoder::F64(double* v, const char* field) {
  return Item(8, field, [v](const uint8_t* at) { return DecodeAs<double>(at, 8, v, xdr_double); });
}
// 64-bit items go through libtirpc's quad types, then into our fixed-width integers.
bool Decoder::U64(uint64_t* v, const char* field) {
  return Item(8, field, [v](const uint8_t* at) { return DecodeAs<u_quad_t>(at, 8, v, xdr_u_quad_t); });
}
bool Decoder::I64(int64_t* v, const char* field) {
  return Item(8, field, [v](const uint8_t* at) { return DecodeAs<quad_t>(at, 8, v, xdr_quad_t); });
}

bool Decoder::Bool(bool* v, const char* field) {
  uint32_t u;
  if (!U32(&u, field)) return false;
  if (u > 1) return Fail(std::string(field) + ": boolean is " + std::to_string(u) + ", must be 0 or 1");
  *v = u == 1;
  return true;
}

bool Decoder::FixedOpaque(void* out, size_t size, const char* field) {
  const size_t padded = Padded(size);
  if (!Take(padded, field)) return false;
  if (size > 0) std::memcpy(out, data_ + pos_, size);  // an empty vector's data() may be null
  for (size_t i = size; i < padded; ++i) {
    if (data_[pos_ + i] != 0) return Fail(std::string(field) + ": padding bytes are not zero");
  }
  pos_ += padded;
  return true;
}

bool Decoder::Opaque(std::vector<uint8_t>* out, size_t max_len, const char* field) {
  uint32_t n;
  if (!U32(&n, field)) return false;
  if (n > max_len) {
    return Fail(std::string(field) + ": length " + std::to_string(n) + " exceeds " + std::to_string(max_len));
  }
  if (Padded(n) > remaining()) {
    return Fail(std::string(field) + ": length " + std::to_string(n) + " but only " + std::to_string(remaining()) +
                " bytes remain");
  }
  out->resize(n);
  return FixedOpaque(out->data(), n, field);
}

bool Decoder::String(std::string* s, size_t max_len, const char* field) {
  std::vector<uint8_t> bytes;
  if (!Opaque(&bytes, max_len, field)) return false;
  s->assign(bytes.begin(), bytes.end());
  return true;
}

bool Decoder::Count(uint32_t* n, uint32_t max, size_t min_item_bytes, const char* field) {
  if (!U32(n, field)) return false;
  if (*n > max) return Fail(std::string(field) + ": count " + std::to_string(*n) + " exceeds " + std::to_string(max));
  if (min_item_bytes > 0 && static_cast<uint64_t>(*n) * min_item_bytes > remaining()) {
    return Fail(std::string(field) + ": count " + std::to_string(*n) + " does not fit the " +
                std::to_string(remaining()) + " bytes that remain");
  }
  return true;
}

bool Decoder::End(const char* what) {
  if (!status_.ok()) return false;
  if (pos_ != size_) {
    return Fail(std::string(what) + ": " + std::to_string(size_ - pos_) + " trailing bytes after the message");
  }
  return true;
}

// ---- Record marking ------------------------------------------------------------------------------------

std::array<uint8_t, 4> RecordMark(size_t body_size) {
  const uint32_t mark = 0x80000000u | static_cast<uint32_t>(body_size);
  return {static_cast<uint8_t>(mark >> 24), static_cast<uint8_t>(mark >> 16), static_cast<uint8_t>(mark >> 8),
          static_cast<uint8_t>(mark)};
}

std::vector<uint8_t> FrameRecord(const std::vector<uint8_t>& body) {
  std::vector<uint8_t> out(4 + body.size());
  const auto mark = RecordMark(body.size());
  std::memcpy(out.data(), mark.data(), mark.size());
  std::memcpy(out.data() + 4, body.data(), body.size());
  return out;
}

size_t RecordReader::WantBytes() const { return in_fragment_ ? frag_left_ : 4 - mark_have_; }

size_t RecordReader::Feed(const uint8_t* data, size_t size) {
  size_t used = 0;
  while (used < size && !complete_ && status_.ok()) {
    if (!in_fragment_) {
      const size_t n = std::min(size - used, 4 - mark_have_);
      std::memcpy(mark_ + mark_have_, data + used, n);
      mark_have_ += n;
      used += n;
      if (mark_have_ < 4) break;
      const uint32_t mark = (uint32_t{mark_[0]} << 24) | (uint32_t{mark_[1]} << 16) | (uint32_t{mark_[2]} << 8) | mark_[3];
      mark_have_ = 0;
      last_frag_ = (mark & 0x80000000u) != 0;
      frag_left_ = mark & 0x7fffffffu;
      // Check before the buffer grows: the whole record must stay within the limit.
      if (static_cast<uint64_t>(record_.size()) + frag_left_ > max_) {
        status_ = TooLarge("record of " + std::to_string(record_.size() + uint64_t{frag_left_}) +
                           " bytes exceeds the limit of " + std::to_string(max_));
        break;
      }
      if (frag_left_ == 0 && !last_frag_) {
        status_ = Corrupt("empty non-final fragment");
        break;
      }
      // No reserve by the claimed length: a 4-byte mark must not cost 512 MiB. The record grows
      // with the bytes that came (amortised doubling).
      in_fragment_ = true;
    }
    const size_t n = std::min<size_t>(size - used, frag_left_);
    record_.insert(record_.end(), data + used, data + used + n);
    used += n;
    frag_left_ -= static_cast<uint32_t>(n);
    if (frag_left_ == 0) {
      in_fragment_ = false;
      if (last_frag_) complete_ = true;
    }
  }
  return used;
}

std::vector<uint8_t> RecordReader::TakeRecord() {
  complete_ = false;
  std::vector<uint8_t> out = std::move(record_);
  record_.clear();
  return out;
}

// ---- Header --------------------------------------------------------------------------------------------

void EncodeHeader(const Header& h, Encoder* e) {
  e->U32(kMagic);
  e->U32(h.version);
  e->U32(h.type);
  e->U32(h.request_id);
}

void StampVersion(std::vector<uint8_t>* body, uint32_t version) {
  if (body->size() < 8) return;
  for (int i = 0; i < 4; ++i) (*body)[4 + i] = static_cast<uint8_t>(version >> (24 - 8 * i));
}

bool DecodeHeader(Decoder* d, Header* h) {
  uint32_t magic;
  if (!d->U32(&magic, "header.magic")) return false;
  if (magic != kMagic) {
    char buf[16];
    std::snprintf(buf, sizeof buf, "0x%08x", magic);
    return d->Fail(std::string("header.magic: ") + buf + " is not 0x53485354 ('SHST'); not a SHASTRA peer");
  }
  return d->U32(&h->version, "header.version") && d->U32(&h->type, "header.type") &&
         d->U32(&h->request_id, "header.request_id");
}

}  // namespace shastra::xdr
