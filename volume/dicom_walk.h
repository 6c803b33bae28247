// volume/dicom_walk.h — the structural walk of a DICOM file (volume/dicom.cc): every element,
// sequence, item and fragment is checked to fit in the file before any value is used, nesting is
// bounded, and the top-level values are recorded (Layout). Plain functions on bytes we hold; no
// allocation beyond the Layout; errors as text naming the element and its offset. Internal to
// volume/: the DICOM reader and its helper process use it, and a fuzzer can.
#ifndef SHASTRA_VOLUME_DICOM_WALK_H_
#define SHASTRA_VOLUME_DICOM_WALK_H_

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <map>
#include <string>

#include "base/status.h"

namespace shastra::dicom {

inline constexpr uint32_t kPixelDataTag = 0x7FE00010;
inline constexpr uint32_t kItemTag = 0xFFFEE000;
inline constexpr uint32_t kItemDelimTag = 0xFFFEE00D;
inline constexpr uint32_t kSeqDelimTag = 0xFFFEE0DD;
inline constexpr uint32_t kUndefinedLength = 0xFFFFFFFF;
inline constexpr int kMaxNesting = 16;  // sequences within sequences; real files use 3 or 4

inline constexpr const char* kImplicitLittle = "1.2.840.10008.1.2";
inline constexpr const char* kExplicitBig = "1.2.840.10008.1.2.2";
inline constexpr const char* kDeflated = "1.2.840.10008.1.2.1.99";

inline std::string TagText(uint32_t tag) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "(%04X,%04X)", tag >> 16, tag & 0xFFFF);
  return buf;
}

inline bool IsVr(const uint8_t* p, const char* list) {
  for (const char* v = list; *v; v += 3) {
    if (p[0] == static_cast<uint8_t>(v[0]) && p[1] == static_cast<uint8_t>(v[1])) return true;
  }
  return false;
}
inline constexpr const char* kShortVrs = "AE AS AT CS DA DS DT FL FD IS LO LT PN SH SL SS ST TM UI UL US ";
inline constexpr const char* kLongVrs = "OB OD OF OL OV OW SQ SV UC UN UR UT UV ";
inline constexpr const char* kTextVrs = "AE AS CS DA DS DT IS LO LT PN SH ST TM UC UI UR UT ";

struct Element {
  uint64_t offset = 0;  // of the value
  uint32_t length = 0;
  char vr[2] = {0, 0};  // {0, 0} in implicit VR
};

// What the walk learned about a file.
struct Layout {
  std::string transfer_syntax;  // from (0002,0010); "" when the file has no meta header
  bool explicit_vr = true;      // of the data set (the meta header is always explicit)
  bool big_endian = false;
  bool has_pixel_data = false;  // (7FE0,0010) in the top-level data set
  bool encapsulated = false;    // compressed: pixel data in fragments
  bool deflated = false;        // deflated transfer syntax: the data set was not walked
  uint64_t data_set_offset = 0; // where the data set begins (after the meta header)
  uint64_t pixel_bytes = 0;     // length of native pixel data
  std::map<uint32_t, Element> elements;  // top-level data set, pixel data excluded
};

// Walks the encoding of a DICOM file: every length must fit in its container, sequences and items
// must be terminated, nesting is bounded. Records where the top-level values are.
class Walker {
 public:
  Walker(const uint8_t* data, uint64_t size) : d_(data), size_(size) {}

  // Returns "" when the file is sound, else what is wrong (and where). `inflated`: the bytes after
  // the meta header of a deflated file have been inflated (they are explicit VR little endian).
  std::string Check(bool part10, Layout* layout, bool inflated = false) {
    layout_ = layout;
    pos_ = part10 ? 132 : 0;
    explicit_ = true;
    big_ = false;
    if (size_ - pos_ >= 8 && U16(pos_) == 0x0002) {
      meta_ = true;
      if (!DataSet(size_, false, 0, false)) return error_;
      meta_ = false;
    }
    const std::string& ts = layout->transfer_syntax;
    layout->data_set_offset = pos_;
    if (ts == kDeflated && !inflated) {
      layout->deflated = true;
      return "uses the deflated transfer syntax";
    }
    const uint64_t start = pos_;
    if (inflated) {
      explicit_ = true;
    } else if (ts.empty()) {
      explicit_ = size_ - pos_ >= 6 && (IsVr(d_ + pos_ + 4, kShortVrs) || IsVr(d_ + pos_ + 4, kLongVrs));
    } else {
      explicit_ = ts != kImplicitLittle;
      big_ = ts == kExplicitBig;
    }
    if (DataSet(size_, false, 0, true)) return Done();
    // Some writers declare one VR encoding and use the other; GDCM copes, so do we.
    const std::string first_error = error_;
    if (big_) return first_error;
    const std::string declared = layout->transfer_syntax;
    *layout = Layout{};
    layout->transfer_syntax = declared;
    pos_ = start;
    explicit_ = !explicit_;
    if (DataSet(size_, false, 0, true)) return Done();
    return first_error;
  }

 private:
  std::string Done() {
    layout_->explicit_vr = explicit_;
    layout_->big_endian = big_;
    return "";
  }
  uint16_t U16(uint64_t at) const {
    return big_ ? static_cast<uint16_t>(d_[at] << 8 | d_[at + 1]) : static_cast<uint16_t>(d_[at] | d_[at + 1] << 8);
  }
  uint32_t U32(uint64_t at) const {
    return big_ ? (uint32_t{d_[at]} << 24 | uint32_t{d_[at + 1]} << 16 | uint32_t{d_[at + 2]} << 8 | d_[at + 3])
                : (uint32_t{d_[at + 3]} << 24 | uint32_t{d_[at + 2]} << 16 | uint32_t{d_[at + 1]} << 8 | d_[at]);
  }
  uint32_t TagAt(uint64_t at) const { return uint32_t{U16(at)} << 16 | U16(at + 2); }

  bool Fail(std::string what) {
    error_ = std::move(what);
    return false;
  }
  static std::string At(uint64_t at) { return " at byte " + std::to_string(at); }

  // Elements from pos_ up to `end`, or up to an item delimiter when `until_delimiter`.
  bool DataSet(uint64_t end, bool until_delimiter, int depth, bool top) {
    while (true) {
      if (pos_ == end) {
        if (until_delimiter) return Fail("an item of undefined length has no delimiter (FFFE,E00D)");
        return true;
      }
      if (top && std::all_of(d_ + pos_, d_ + end, [](uint8_t b) { return b == 0; })) return true;  // padding
      const uint64_t start = pos_;
      if (end - pos_ < 8) return Fail("element header" + At(start) + " is cut short");
      if (meta_ && U16(pos_) != 0x0002) return true;
      const uint32_t tag = TagAt(pos_);
      if (tag == kItemDelimTag) {
        if (!until_delimiter) return Fail("stray item delimiter (FFFE,E00D)" + At(start));
        pos_ += 8;
        return true;
      }
      if ((tag >> 16) == 0xFFFE) return Fail("unexpected " + TagText(tag) + At(start) + " inside a data set");
      uint32_t length;
      bool sq = false, un = false;
      Element element;
      if (explicit_) {
        const uint8_t* vr = d_ + pos_ + 4;
        element.vr[0] = static_cast<char>(vr[0]);
        element.vr[1] = static_cast<char>(vr[1]);
        if (IsVr(vr, kLongVrs)) {
          if (end - pos_ < 12) return Fail("element " + TagText(tag) + " header" + At(start) + " is cut short");
          length = U32(pos_ + 8);
          pos_ += 12;
          sq = vr[0] == 'S' && vr[1] == 'Q';
          un = vr[0] == 'U' && vr[1] == 'N';
        } else if (IsVr(vr, kShortVrs)) {
          length = U16(pos_ + 6);
          pos_ += 8;
        } else {
          return Fail("element " + TagText(tag) + At(start) + " has no valid value representation");
        }
      } else {
        length = U32(pos_ + 4);
        pos_ += 8;
      }
      if (length == kUndefinedLength) {
        if (tag == kPixelDataTag) {
          if (!Fragments(end)) return false;
          if (top) {
            layout_->has_pixel_data = true;
            layout_->encapsulated = true;
          }
          continue;
        }
        if (explicit_ && !sq && !un) {
          return Fail("element " + TagText(tag) + At(start) + " has undefined length but is not a sequence");
        }
        if (!SequenceIn(un, end, true, depth + 1)) return false;
        continue;
      }
      if (length > end - pos_) {
        return Fail("element " + TagText(tag) + At(start) + " needs " + std::to_string(length) + " bytes, only " +
                    std::to_string(end - pos_) + " are left");
      }
      const uint64_t value_end = pos_ + length;
      if (meta_ && tag == 0x00020010) {
        std::string ts(reinterpret_cast<const char*>(d_ + pos_), length);
        while (!ts.empty() && (ts.back() == '\0' || ts.back() == ' ')) ts.pop_back();
        layout_->transfer_syntax = ts;
      }
      const bool starts_with_item = length >= 8 && TagAt(pos_) == kItemTag;
      if (sq || (!explicit_ && tag != kPixelDataTag && starts_with_item)) {
        if (!Sequence(value_end, false, depth + 1)) return false;
      } else if (un && length >= 8 && (uint32_t{d_[pos_ + 1]} << 24 | uint32_t{d_[pos_]} << 16 |
                                       uint32_t{d_[pos_ + 3]} << 8 | d_[pos_ + 2]) == kItemTag) {
        if (!SequenceIn(true, value_end, false, depth + 1)) return false;
      }
      if (top && tag == kPixelDataTag) {
        layout_->has_pixel_data = true;
        layout_->encapsulated = false;
        layout_->pixel_bytes = length;
      } else if (top) {
        element.offset = pos_;
        element.length = length;
        layout_->elements.emplace(tag, element);
      }
      pos_ = value_end;
    }
  }

  // A sequence; one inside a UN element is encoded in implicit little endian (CP-246).
  bool SequenceIn(bool implicit_little, uint64_t end, bool undefined, int depth) {
    if (!implicit_little) return Sequence(end, undefined, depth);
    const bool e = explicit_, b = big_;
    explicit_ = false;
    big_ = false;
    const bool ok = Sequence(end, undefined, depth);
    explicit_ = e;
    big_ = b;
    return ok;
  }

  // Items up to `end` (defined length) or up to the sequence delimiter.
  bool Sequence(uint64_t end, bool undefined, int depth) {
    if (depth > kMaxNesting) return Fail("sequences are nested more than " + std::to_string(kMaxNesting) + " deep");
    while (true) {
      if (!undefined && pos_ == end) return true;
      const uint64_t start = pos_;
      if (end - pos_ < 8) {
        return Fail(undefined ? "a sequence of undefined length has no delimiter (FFFE,E0DD)"
                              : "sequence item header" + At(start) + " is cut short");
      }
      const uint32_t tag = TagAt(pos_);
      const uint32_t length = U32(pos_ + 4);
      pos_ += 8;
      if (tag == kSeqDelimTag) {
        if (undefined) return true;
        return Fail("stray sequence delimiter (FFFE,E0DD)" + At(start));
      }
      if (tag != kItemTag) return Fail("expected a sequence item (FFFE,E000)" + At(start) + ", found " + TagText(tag));
      if (length == kUndefinedLength) {
        if (!DataSet(end, true, depth, false)) return false;
      } else {
        if (length > end - pos_) {
          return Fail("sequence item" + At(start) + " needs " + std::to_string(length) + " bytes, only " +
                      std::to_string(end - pos_) + " are left");
        }
        if (!DataSet(pos_ + length, false, depth, false)) return false;
      }
    }
  }

  // Encapsulated pixel data: items of defined length up to the sequence delimiter.
  bool Fragments(uint64_t end) {
    while (true) {
      const uint64_t start = pos_;
      if (end - pos_ < 8) return Fail("compressed pixel data (7FE0,0010)" + At(start) + " is cut short");
      const uint32_t tag = TagAt(pos_);
      const uint32_t length = U32(pos_ + 4);
      pos_ += 8;
      if (tag == kSeqDelimTag) return true;
      if (tag != kItemTag || length == kUndefinedLength) {
        return Fail("compressed pixel data (7FE0,0010) has a malformed fragment" + At(start));
      }
      if (length > end - pos_) {
        return Fail("compressed pixel data (7FE0,0010) fragment" + At(start) + " needs " + std::to_string(length) +
                    " bytes, only " + std::to_string(end - pos_) + " are left");
      }
      pos_ += length;
    }
  }

  const uint8_t* d_;
  uint64_t size_;
  uint64_t pos_ = 0;
  bool explicit_ = true;
  bool big_ = false;
  bool meta_ = false;
  Layout* layout_ = nullptr;
  std::string error_;
};

inline bool HasDicmMagic(const uint8_t* d, uint64_t size) { return size >= 132 && std::memcmp(d + 128, "DICM", 4) == 0; }

// A file without the "DICM" preamble may still be a bare data set (old exports, ACR-NEMA): its
// first element is then in group 0002 or 0008, little endian.
inline bool LooksLikeBareDataSet(const uint8_t* d, uint64_t size) {
  if (size < 8) return false;
  const uint16_t group = static_cast<uint16_t>(d[0] | d[1] << 8);
  return group == 0x0002 || group == 0x0008;
}

}  // namespace shastra::dicom

#endif  // SHASTRA_VOLUME_DICOM_WALK_H_
