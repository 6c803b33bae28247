// DICOM series: one directory of single-frame slices (or one multi-frame file), read with GDCM.
//
// GDCM as Debian builds it keeps its assert()s: a truncated or damaged file aborts the whole
// process instead of making Read() return false. So no file reaches GDCM before our own walk of
// its element structure (CheckStructure) has shown that every element, sequence, item and
// fragment fits inside the file; GDCM then parses and decodes that same in-memory copy, so the
// file cannot change between the check and the parse.
//
// Two passes: the first reads every file's header (up to the pixel data) to group slices by
// series and to order them; the second decodes only the chosen series' slices, straight into the
// volume, so memory is one volume plus one file at a time.
#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <istream>
#include <limits>
#include <map>
#include <mutex>
#include <sstream>
#include <streambuf>
#include <type_traits>

#include <gdcmDataSet.h>
#include <gdcmDict.h>
#include <gdcmDicts.h>
#include <gdcmGlobal.h>
#include <gdcmImage.h>
#include <gdcmImageHelper.h>
#include <gdcmImageReader.h>
#include <gdcmReader.h>
#include <gdcmStringFilter.h>
#include <gdcmTrace.h>

#include "volume/io_internal.h"
#include "volume/volume.h"

namespace shastra {

namespace {

// GDCM keeps global state (its trace streams, lazily filled dictionaries); we serialize every
// call into it. Held for one file's parse or decode at a time.
std::mutex& GdcmMutex() {
  static std::mutex m;
  return m;
}

// While alive, GDCM's warnings and errors (stderr by default) go into a string instead, so a
// damaged file does not spray the terminal; the last line can be quoted in our error.
// Construct only under GdcmMutex().
class GdcmLogCapture {
 public:
  GdcmLogCapture()
      : debug_(&gdcm::Trace::GetDebugStream()),
        warning_(&gdcm::Trace::GetWarningStream()),
        error_(&gdcm::Trace::GetErrorStream()) {
    gdcm::Trace::SetDebugStream(log_);
    gdcm::Trace::SetWarningStream(log_);
    gdcm::Trace::SetErrorStream(log_);
  }
  ~GdcmLogCapture() {
    gdcm::Trace::SetDebugStream(*debug_);
    gdcm::Trace::SetWarningStream(*warning_);
    gdcm::Trace::SetErrorStream(*error_);
  }
  GdcmLogCapture(const GdcmLogCapture&) = delete;
  GdcmLogCapture& operator=(const GdcmLogCapture&) = delete;

  // " (GDCM: '...')" with GDCM's last message line, or "" when it said nothing.
  std::string Suffix() const {
    std::istringstream in(log_.str());
    std::string line, last;
    while (std::getline(in, line)) {
      std::string t = io::Trim(line);
      if (!t.empty()) last = t;
    }
    return last.empty() ? "" : " (GDCM: " + Quote(last, 120) + ")";
  }

 private:
  std::ostringstream log_;
  std::ostream* debug_;
  std::ostream* warning_;
  std::ostream* error_;
};

// A read-only seekable istream buffer over bytes we own, for gdcm::Reader::SetStream.
class MemoryBuf : public std::streambuf {
 public:
  MemoryBuf(const uint8_t* data, size_t size) {
    char* p = const_cast<char*>(reinterpret_cast<const char*>(data));
    setg(p, p, p + size);
  }

 protected:
  pos_type seekoff(off_type off, std::ios_base::seekdir dir, std::ios_base::openmode which) override {
    if (!(which & std::ios_base::in)) return pos_type(off_type(-1));
    off_type base = dir == std::ios_base::beg ? 0 : dir == std::ios_base::cur ? gptr() - eback() : egptr() - eback();
    off_type to = base + off;
    if (to < 0 || to > egptr() - eback()) return pos_type(off_type(-1));
    setg(eback(), eback() + to, egptr());
    return pos_type(to);
  }
  pos_type seekpos(pos_type pos, std::ios_base::openmode which) override {
    return seekoff(off_type(pos), std::ios_base::beg, which);
  }
};

// ---- Structural check ---------------------------------------------------------------------------

constexpr uint32_t kPixelDataTag = 0x7FE00010;
constexpr uint32_t kItemTag = 0xFFFEE000;
constexpr uint32_t kItemDelimTag = 0xFFFEE00D;
constexpr uint32_t kSeqDelimTag = 0xFFFEE0DD;
constexpr uint32_t kUndefinedLength = 0xFFFFFFFF;
constexpr int kMaxNesting = 16;  // sequences within sequences; real files use 3 or 4

std::string TagText(uint32_t tag) {
  char buf[16];
  std::snprintf(buf, sizeof buf, "(%04X,%04X)", tag >> 16, tag & 0xFFFF);
  return buf;
}

bool IsVr(const uint8_t* p, const char* list) {
  for (const char* v = list; *v; v += 3) {
    if (p[0] == static_cast<uint8_t>(v[0]) && p[1] == static_cast<uint8_t>(v[1])) return true;
  }
  return false;
}
constexpr const char* kShortVrs = "AE AS AT CS DA DS DT FL FD IS LO LT PN SH SL SS ST TM UI UL US ";
constexpr const char* kLongVrs = "OB OD OF OL OV OW SQ SV UC UN UR UT UV ";

struct Layout {
  std::string transfer_syntax;  // from (0002,0010), "" when the file has no meta header
  bool has_pixel_data = false;  // (7FE0,0010) in the top-level data set
  bool encapsulated = false;    // compressed: pixel data in fragments
  uint64_t pixel_bytes = 0;     // length of native pixel data
};

// Walks the encoding of a DICOM file without interpreting values: every length must fit in its
// container, sequences and items must be terminated, nesting is bounded. Errors say where.
class Walker {
 public:
  Walker(const uint8_t* data, uint64_t size) : d_(data), size_(size) {}

  // Returns "" when the file is sound, else what is wrong.
  std::string Check(bool part10, Layout* layout) {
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
    if (ts == "1.2.840.10008.1.2.1.99") {
      return "uses the deflated transfer syntax, which SHASTRA does not read; "
             "decompress it first (gdcmconv --raw)";
    }
    const uint64_t start = pos_;
    bool guessed = ts.empty();
    if (guessed) {
      explicit_ = size_ - pos_ >= 6 && (IsVr(d_ + pos_ + 4, kShortVrs) || IsVr(d_ + pos_ + 4, kLongVrs));
    } else {
      explicit_ = ts != "1.2.840.10008.1.2";
      big_ = ts == "1.2.840.10008.1.2.2";
    }
    if (DataSet(size_, false, 0, true)) return "";
    // Some writers declare one VR encoding and use the other; GDCM copes, so do we.
    std::string first_error = error_;
    if (big_) return first_error;
    Layout saved = *layout;
    *layout = Layout{};
    layout->transfer_syntax = saved.transfer_syntax;
    pos_ = start;
    explicit_ = !explicit_;
    if (DataSet(size_, false, 0, true)) return "";
    *layout = saved;
    return first_error;
  }

 private:
  uint16_t U16(uint64_t at) const {
    return big_ ? static_cast<uint16_t>(d_[at] << 8 | d_[at + 1])
                : static_cast<uint16_t>(d_[at] | d_[at + 1] << 8);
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
  std::string At(uint64_t at) const { return " at byte " + std::to_string(at); }

  static bool DictSaysSequence(uint32_t tag) {
    if ((tag >> 16) & 1) return false;  // private: the dictionary needs the creator to know
    const gdcm::DictEntry& e =
        gdcm::Global::GetInstance().GetDicts().GetPublicDict().GetDictEntry(gdcm::Tag(tag >> 16, tag & 0xFFFF));
    return e.GetVR() == gdcm::VR::SQ;
  }

  // Elements from pos_ up to `end` (or up to an item delimiter when `in_item`).
  bool DataSet(uint64_t end, bool until_delimiter, int depth, bool top) {
    while (true) {
      if (pos_ == end) {
        if (until_delimiter) return Fail("an item of undefined length has no delimiter (FFFE,E00D)");
        return true;
      }
      if (top && std::all_of(d_ + pos_, d_ + end, [](uint8_t b) { return b == 0; })) return true;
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
      if (explicit_) {
        const uint8_t* vr = d_ + pos_ + 4;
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
      if (meta_ && tag == 0x00020010) {
        if (length > end - pos_) return Fail("transfer syntax (0002,0010) is cut short");
        std::string ts(reinterpret_cast<const char*>(d_ + pos_), length);
        while (!ts.empty() && (ts.back() == '\0' || ts.back() == ' ')) ts.pop_back();
        layout_->transfer_syntax = ts;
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
        if (un) {  // an undefined-length UN is a sequence in implicit little endian (CP-246)
          const bool e = explicit_, b = big_;
          explicit_ = false;
          big_ = false;
          const bool ok = Sequence(end, true, depth + 1);
          explicit_ = e;
          big_ = b;
          if (!ok) return false;
        } else if (!Sequence(end, true, depth + 1)) {
          return false;
        }
        continue;
      }
      if (length > end - pos_) {
        return Fail("element " + TagText(tag) + At(start) + " needs " + std::to_string(length) + " bytes, only " +
                    std::to_string(end - pos_) + " are left");
      }
      const uint64_t value_end = pos_ + length;
      const bool starts_with_item = length >= 8 && TagAt(pos_) == kItemTag;
      if (sq || (!explicit_ && tag != kPixelDataTag && (starts_with_item || DictSaysSequence(tag)))) {
        if (!Sequence(value_end, false, depth + 1)) return false;
      } else if (un && starts_with_item) {
        const bool e = explicit_, b = big_;
        explicit_ = false;
        big_ = false;
        const bool ok = Sequence(value_end, false, depth + 1);
        explicit_ = e;
        big_ = b;
        if (!ok) return false;
      }
      if (top && tag == kPixelDataTag) {
        layout_->has_pixel_data = true;
        layout_->encapsulated = false;
        layout_->pixel_bytes = length;
      }
      pos_ = value_end;
    }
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
      if (end - pos_ < 8) return Fail("compressed pixel data" + At(start) + " is cut short (no delimiter)");
      const uint32_t tag = TagAt(pos_);
      const uint32_t length = U32(pos_ + 4);
      pos_ += 8;
      if (tag == kSeqDelimTag) return true;
      if (tag != kItemTag || length == kUndefinedLength) {
        return Fail("compressed pixel data has a malformed fragment" + At(start));
      }
      if (length > end - pos_) {
        return Fail("compressed pixel data fragment" + At(start) + " needs " + std::to_string(length) +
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

bool HasDicmMagic(const uint8_t* d, uint64_t size) { return size >= 132 && std::memcmp(d + 128, "DICM", 4) == 0; }

// A file without the "DICM" preamble may still be a bare data set (old exports, ACR-NEMA): its
// first element is then in group 0002 or 0008, little endian.
bool LooksLikeBareDataSet(const uint8_t* d, uint64_t size) {
  if (size < 8) return false;
  const uint16_t group = static_cast<uint16_t>(d[0] | d[1] << 8);
  return group == 0x0002 || group == 0x0008;
}

// ---- Header facts -------------------------------------------------------------------------------

struct Slice {
  std::string path;  // for messages and the second pass
  std::string name;  // file name alone
  std::string series;
  bool has_ipp = false;
  Vec3d ipp{0, 0, 0};
  bool has_iop = false;
  std::array<double, 6> iop{};
  bool has_instance = false;
  long long instance = 0;
  bool has_pixel_spacing = false;
  double row_spacing = 1, col_spacing = 1;  // PixelSpacing[0], [1]
  double thickness = 0, between = 0;        // 0 = absent
  int64_t rows = 0, cols = 0, frames = 1;
  int bits = 0, pixel_rep = 0, samples = 1;
  bool has_rescale = false;
  double slope = 1, intercept = 0;
  Layout layout;
  // Multi-frame files: geometry as GDCM derives it (it knows the functional groups).
  Vec3d mf_spacing{1, 1, 1};
  Vec3d mf_origin{0, 0, 0};
  double key = 0;  // sort key along the slice normal (or InstanceNumber)
};

std::string Stripped(std::string s) {
  while (!s.empty() && (s.back() == '\0' || s.back() == ' ')) s.pop_back();
  size_t i = 0;
  while (i < s.size() && s[i] == ' ') ++i;
  return s.substr(i);
}

// Parses a backslash-separated list of decimal numbers (DS, IS, or US turned into text).
bool ParseNumbers(const std::string& text, std::vector<double>* out) {
  out->clear();
  std::string s = Stripped(text);
  if (s.empty()) return false;
  size_t start = 0;
  while (true) {
    size_t bs = s.find('\\', start);
    std::string part = Stripped(s.substr(start, bs == std::string::npos ? std::string::npos : bs - start));
    if (part.empty()) return false;
    char* endp = nullptr;
    errno = 0;
    double v = std::strtod(part.c_str(), &endp);
    if (endp != part.c_str() + part.size() || errno == ERANGE || !std::isfinite(v)) return false;
    out->push_back(v);
    if (bs == std::string::npos) return true;
    start = bs + 1;
  }
}

class HeaderReader {
 public:
  HeaderReader(const Slice& slice, const gdcm::File& file) : slice_(slice) { filter_.SetFile(file); }

  bool Present(uint16_t g, uint16_t e) const { return !Stripped(filter_.ToString(gdcm::Tag(g, e))).empty(); }
  std::string Text(uint16_t g, uint16_t e) const { return Stripped(filter_.ToString(gdcm::Tag(g, e))); }

  // Numbers of a present element; `count` values exactly (0 = at least one).
  Status Numbers(uint16_t g, uint16_t e, const char* name, size_t count, std::vector<double>* out) const {
    std::string text = Text(g, e);
    if (!ParseNumbers(text, out) || (count != 0 && out->size() != count)) {
      char tag[16];
      std::snprintf(tag, sizeof tag, "(%04X,%04X)", g, e);
      std::string want = count == 0 ? "a number" : count == 1 ? "one number" : std::to_string(count) + " numbers";
      return Corrupt(slice_.path + ": " + name + " " + tag + " is " + Quote(text) + ", expected " + want +
                     "; the file is damaged or was written by a faulty exporter");
    }
    return Status::Ok();
  }
  Status Integer(uint16_t g, uint16_t e, const char* name, int64_t lo, int64_t hi, int64_t* out) const {
    std::vector<double> v;
    SHASTRA_RETURN_IF_ERROR(Numbers(g, e, name, 1, &v));
    if (v[0] != std::floor(v[0]) || v[0] < static_cast<double>(lo) || v[0] > static_cast<double>(hi)) {
      char tag[16];
      std::snprintf(tag, sizeof tag, "(%04X,%04X)", g, e);
      return Corrupt(slice_.path + ": " + name + " " + tag + " is " + Quote(Text(g, e)) + ", must be a whole number in " +
                     std::to_string(lo) + ".." + std::to_string(hi));
    }
    *out = static_cast<int64_t>(v[0]);
    return Status::Ok();
  }

 private:
  const Slice& slice_;
  gdcm::StringFilter filter_;
};

// Fills everything but path/name/layout from a header GDCM has parsed.
Status ExtractHeader(const gdcm::File& file, Slice* s) {
  HeaderReader h(*s, file);
  std::vector<double> v;
  s->series = h.Text(0x0020, 0x000E);
  if (h.Present(0x0020, 0x0032)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x0020, 0x0032, "ImagePositionPatient", 3, &v));
    s->has_ipp = true;
    s->ipp = {v[0], v[1], v[2]};
  }
  if (h.Present(0x0020, 0x0037)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x0020, 0x0037, "ImageOrientationPatient", 6, &v));
    double nr = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    double nc = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5]);
    if (!(nr > 1e-6) || !(nc > 1e-6)) {
      return Corrupt(s->path + ": ImageOrientationPatient (0020,0037) is " + Quote(h.Text(0x0020, 0x0037)) +
                     ", a zero direction; the file is damaged");
    }
    s->has_iop = true;
    for (int i = 0; i < 3; ++i) {
      s->iop[i] = v[i] / nr;
      s->iop[i + 3] = v[i + 3] / nc;
    }
  }
  if (h.Present(0x0020, 0x0013)) {
    int64_t n;
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x0020, 0x0013, "InstanceNumber", -(int64_t{1} << 40), int64_t{1} << 40, &n));
    s->has_instance = true;
    s->instance = n;
  }
  if (h.Present(0x0028, 0x0030)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x0028, 0x0030, "PixelSpacing", 2, &v));
    if (!(v[0] > 0) || !(v[1] > 0)) {
      return Corrupt(s->path + ": PixelSpacing (0028,0030) is " + Quote(h.Text(0x0028, 0x0030)) +
                     ", both values must be positive; pass --spacing to override");
    }
    s->has_pixel_spacing = true;
    s->row_spacing = v[0];
    s->col_spacing = v[1];
  }
  if (h.Present(0x0018, 0x0050) && ParseNumbers(h.Text(0x0018, 0x0050), &v) && v[0] > 0) s->thickness = v[0];
  if (h.Present(0x0018, 0x0088) && ParseNumbers(h.Text(0x0018, 0x0088), &v) && v[0] > 0) s->between = std::fabs(v[0]);

  int64_t n;
  if (!h.Present(0x0028, 0x0010) || !h.Present(0x0028, 0x0011) || !h.Present(0x0028, 0x0100)) {
    return Corrupt(s->path + ": has pixel data but lacks Rows (0028,0010), Columns (0028,0011) or BitsAllocated "
                             "(0028,0100); the file is damaged");
  }
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0010, "Rows", 1, 65535, &s->rows));
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0011, "Columns", 1, 65535, &s->cols));
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0100, "BitsAllocated", 1, 64, &n));
  s->bits = static_cast<int>(n);
  if (h.Present(0x0028, 0x0103)) {
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0103, "PixelRepresentation", 0, 1, &n));
    s->pixel_rep = static_cast<int>(n);
  }
  if (h.Present(0x0028, 0x0002)) {
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0002, "SamplesPerPixel", 1, 4, &n));
    s->samples = static_cast<int>(n);
  }
  if (h.Present(0x0028, 0x0008)) {
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0008, "NumberOfFrames", 1, 1 << 20, &s->frames));
  }
  if (h.Present(0x0028, 0x0101)) {  // GDCM asserts on a BitsStored it cannot hold
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0101, "BitsStored", 1, s->bits, &n));
    if (h.Present(0x0028, 0x0102)) {
      int64_t high;
      SHASTRA_RETURN_IF_ERROR(h.Integer(0x0028, 0x0102, "HighBit", n - 1, s->bits - 1, &high));
    }
  }
  if (s->samples != 1) {
    return Unsupported(s->path + ": has " + std::to_string(s->samples) + " samples per pixel (" +
                       Quote(h.Text(0x0028, 0x0004)) + " colour); SHASTRA reads grey-scale (SamplesPerPixel 1) only");
  }
  if (h.Text(0x0028, 0x0004) == "PALETTE COLOR") {
    return Unsupported(s->path + ": is a PALETTE COLOR image; SHASTRA reads grey-scale images only");
  }
  if (s->bits != 8 && s->bits != 16 && s->bits != 32) {
    return Unsupported(s->path + ": BitsAllocated is " + std::to_string(s->bits) +
                       "; SHASTRA reads 8, 16 and 32-bit pixels");
  }

  const bool has_slope = h.Present(0x0028, 0x1053), has_intercept = h.Present(0x0028, 0x1052);
  if (has_slope) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x0028, 0x1053, "RescaleSlope", 1, &v));
    if (v[0] == 0) {
      return Corrupt(s->path + ": RescaleSlope (0028,1053) is 0, which would make every voxel the same; "
                               "the file is damaged");
    }
    s->slope = v[0];
  }
  if (has_intercept) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x0028, 0x1052, "RescaleIntercept", 1, &v));
    s->intercept = v[0];
  }
  s->has_rescale = has_slope || has_intercept;

  if (s->frames > 1) {
    std::vector<double> sp = gdcm::ImageHelper::GetSpacingValue(file);
    std::vector<double> org = gdcm::ImageHelper::GetOriginValue(file);
    if (sp.size() >= 3) s->mf_spacing = {sp[0], sp[1], sp[2]};
    if (org.size() >= 3) s->mf_origin = {org[0], org[1], org[2]};
    for (double& x : s->mf_spacing) {
      if (!(x > 0) || !std::isfinite(x)) x = 1;
    }
    if (!s->has_rescale) {
      std::vector<double> is = gdcm::ImageHelper::GetRescaleInterceptSlopeValue(file);
      if (is.size() == 2 && std::isfinite(is[0]) && std::isfinite(is[1]) && is[1] != 0 &&
          !(is[0] == 0 && is[1] == 1)) {
        s->has_rescale = true;
        s->intercept = is[0];
        s->slope = is[1];
      }
    }
  }
  return Status::Ok();
}

uint64_t SliceBytes(const Slice& s) {
  return static_cast<uint64_t>(s.rows) * static_cast<uint64_t>(s.cols) * static_cast<uint64_t>(s.frames) *
         static_cast<uint64_t>(s.bits / 8);
}

enum class Probe { kImage, kNotDicom, kNoPixels };

// Reads one file; checks its structure and, when it is an image, its header.
Status ProbeFile(const std::string& path, const std::string& name, Slice* slice, Probe* probe) {
  *probe = Probe::kNotDicom;
  const uint64_t size = io::FileSize(path);
  if (size == UINT64_MAX) return IoError(path + ": cannot read (" + std::strerror(errno) + "); check its permissions");
  {
    auto head = io::ReadFile(path, 0, std::min<uint64_t>(size, 132));
    if (!head.ok()) return head.status();
    if (!HasDicmMagic(head->data(), head->size()) && !LooksLikeBareDataSet(head->data(), head->size())) {
      return Status::Ok();
    }
  }
  if (size > kMaxVolumeBytes) {
    return TooLarge(path + ": file is " + std::to_string(size) + " bytes, more than SHASTRA reads (" +
                    std::to_string(kMaxVolumeBytes) + ")");
  }
  auto bytes = io::ReadFile(path);
  if (!bytes.ok()) return bytes.status();
  const bool part10 = HasDicmMagic(bytes->data(), bytes->size());
  slice->path = path;
  slice->name = name;
  Walker walker(bytes->data(), bytes->size());
  std::string problem;
  {
    std::lock_guard<std::mutex> lock(GdcmMutex());  // the walker consults GDCM's dictionary
    problem = walker.Check(part10, &slice->layout);
  }
  if (!problem.empty()) {
    if (!part10) return Status::Ok();  // no magic and no sound structure: not DICOM after all
    return Corrupt(path + ": DICOM file is truncated or damaged: " + problem +
                   "; copy or export it again, or remove it from the directory");
  }
  if (!slice->layout.has_pixel_data) {
    *probe = Probe::kNoPixels;
    return Status::Ok();
  }

  std::lock_guard<std::mutex> lock(GdcmMutex());
  GdcmLogCapture log;
  try {
    MemoryBuf buf(bytes->data(), bytes->size());
    std::istream in(&buf);
    gdcm::Reader reader;
    reader.SetStream(in);
    if (!reader.ReadUpToTag(gdcm::Tag(0x7FE0, 0x0010), {gdcm::Tag(0x7FE0, 0x0010)})) {
      if (!part10) return Status::Ok();
      return Corrupt(path + ": GDCM could not parse the DICOM header" + log.Suffix() +
                     "; copy or export the file again, or remove it from the directory");
    }
    SHASTRA_RETURN_IF_ERROR(ExtractHeader(reader.GetFile(), slice));
  } catch (const std::exception& e) {
    return Corrupt(path + ": GDCM failed on the header: " + Quote(e.what(), 120) + "; the file is damaged");
  }
  if (!slice->layout.encapsulated && slice->layout.pixel_bytes < SliceBytes(*slice)) {
    return Corrupt(path + ": pixel data (7FE0,0010) holds " + std::to_string(slice->layout.pixel_bytes) +
                   " bytes, but " + std::to_string(slice->cols) + " columns x " + std::to_string(slice->rows) +
                   " rows x " + std::to_string(slice->frames) + " frames x " + std::to_string(slice->bits / 8) +
                   " bytes need " + std::to_string(SliceBytes(*slice)) + "; the file is truncated");
  }
  *probe = Probe::kImage;
  return Status::Ok();
}

// Decodes one file's pixels (all frames) in native byte order; exactly SliceBytes(s) bytes.
Status DecodePixels(const Slice& s, std::vector<uint8_t>* pixels) {
  auto bytes = io::ReadFile(s.path);
  if (!bytes.ok()) return bytes.status();
  Layout layout;
  Walker walker(bytes->data(), bytes->size());
  std::lock_guard<std::mutex> lock(GdcmMutex());
  std::string problem = walker.Check(HasDicmMagic(bytes->data(), bytes->size()), &layout);
  if (!problem.empty() || !layout.has_pixel_data || layout.encapsulated != s.layout.encapsulated ||
      layout.pixel_bytes != s.layout.pixel_bytes) {
    return Corrupt(s.path + ": file changed while the series was read" + (problem.empty() ? "" : " (" + problem + ")") +
                   "; try again when nothing is writing to the directory");
  }
  GdcmLogCapture log;
  try {
    MemoryBuf buf(bytes->data(), bytes->size());
    std::istream in(&buf);
    gdcm::ImageReader reader;
    reader.SetStream(in);
    if (!reader.Read()) {
      return Corrupt(s.path + ": GDCM could not read the image" + log.Suffix() +
                     "; copy or export the file again, or remove it from the directory");
    }
    const gdcm::Image& image = reader.GetImage();
    const gdcm::PixelFormat& pf = image.GetPixelFormat();
    const unsigned* dims = image.GetDimensions();
    const uint64_t frames = image.GetNumberOfDimensions() >= 3 ? dims[2] : 1;
    if (dims[0] != s.cols || dims[1] != s.rows || frames != static_cast<uint64_t>(s.frames) ||
        pf.GetBitsAllocated() != s.bits || pf.GetPixelRepresentation() != s.pixel_rep ||
        pf.GetSamplesPerPixel() != 1 || image.GetBufferLength() != SliceBytes(s)) {
      return Corrupt(s.path + ": GDCM decodes the image as " + std::to_string(dims[0]) + "x" + std::to_string(dims[1]) +
                     "x" + std::to_string(frames) + ", " + std::to_string(pf.GetBitsAllocated()) +
                     " bits, which disagrees with its header (" + std::to_string(s.cols) + "x" +
                     std::to_string(s.rows) + "x" + std::to_string(s.frames) + ", " + std::to_string(s.bits) +
                     " bits); the file is inconsistent");
    }
    pixels->assign(SliceBytes(s), 0);
    if (!image.GetBuffer(reinterpret_cast<char*>(pixels->data()))) {
      gdcm::TransferSyntax::TSType ts = image.GetTransferSyntax();
      const char* ts_name = gdcm::TransferSyntax::GetTSString(ts);
      return Corrupt(s.path + ": the pixel data could not be decoded (transfer syntax " +
                     Quote(ts_name ? ts_name : "unknown") + ")" + log.Suffix() +
                     "; the data is damaged or the codec is missing; convert it with gdcmconv --raw");
    }
  } catch (const std::exception& e) {
    return Corrupt(s.path + ": GDCM failed on the pixel data: " + Quote(e.what(), 120) + "; the file is damaged");
  }
  return Status::Ok();
}

// ---- Pixel conversion ---------------------------------------------------------------------------

bool ElemOf(const Slice& s, io::Elem* e) {
  switch (s.bits) {
    case 8: *e = s.pixel_rep ? io::Elem::kI8 : io::Elem::kU8; return true;
    case 16: *e = s.pixel_rep ? io::Elem::kI16 : io::Elem::kU16; return true;
    case 32: *e = s.pixel_rep ? io::Elem::kI32 : io::Elem::kU32; return true;
    default: return false;
  }
}

template <typename In, typename Out>
void CopyAs(const uint8_t* src, uint64_t n, Out* dst, double* lo, double* hi) {
  double mn = std::numeric_limits<double>::infinity(), mx = -mn;
  for (uint64_t i = 0; i < n; ++i) {
    In v;
    std::memcpy(&v, src + i * sizeof(In), sizeof(In));
    dst[i] = static_cast<Out>(v);
    mn = std::min(mn, static_cast<double>(v));
    mx = std::max(mx, static_cast<double>(v));
  }
  *lo = mn;
  *hi = mx;
}

// Stores n decoded elements at voxel offset `at` of `out` (of type ModelType(e)); returns their range.
void StorePixels(const uint8_t* src, io::Elem e, uint64_t n, uint64_t at, Volume* out, double* lo, double* hi) {
  switch (e) {
    case io::Elem::kU8: CopyAs<uint8_t>(src, n, out->as<uint8_t>() + at, lo, hi); break;
    case io::Elem::kI8: CopyAs<int8_t>(src, n, out->as<int16_t>() + at, lo, hi); break;
    case io::Elem::kU16: CopyAs<uint16_t>(src, n, out->as<uint16_t>() + at, lo, hi); break;
    case io::Elem::kI16: CopyAs<int16_t>(src, n, out->as<int16_t>() + at, lo, hi); break;
    case io::Elem::kU32: CopyAs<uint32_t>(src, n, out->as<float>() + at, lo, hi); break;
    case io::Elem::kI32: CopyAs<int32_t>(src, n, out->as<float>() + at, lo, hi); break;
    default: break;  // ElemOf yields no other
  }
}

// dst[i] = src[i] * slope + intercept for i in [begin, end). src and dst may be the same storage
// when In and Out have the same size: each element is read before it is overwritten.
template <typename In, typename Out>
void RescaleRange(const uint8_t* src, uint8_t* dst, uint64_t begin, uint64_t end, double slope, double intercept) {
  for (uint64_t i = begin; i < end; ++i) {
    In v;
    std::memcpy(&v, src + i * sizeof(In), sizeof(In));
    const double x = static_cast<double>(v) * slope + intercept;
    Out o;
    if constexpr (std::is_integral_v<Out>) {
      o = static_cast<Out>(std::lround(x));
    } else {
      o = static_cast<Out>(x);
    }
    std::memcpy(dst + i * sizeof(Out), &o, sizeof(Out));
  }
}

template <typename Out>
void RescaleFrom(ScalarType in, const uint8_t* src, uint8_t* dst, uint64_t begin, uint64_t end, double slope,
                 double intercept) {
  switch (in) {
    case ScalarType::kU8: RescaleRange<uint8_t, Out>(src, dst, begin, end, slope, intercept); break;
    case ScalarType::kU16: RescaleRange<uint16_t, Out>(src, dst, begin, end, slope, intercept); break;
    case ScalarType::kI16: RescaleRange<int16_t, Out>(src, dst, begin, end, slope, intercept); break;
    case ScalarType::kF32: RescaleRange<float, Out>(src, dst, begin, end, slope, intercept); break;
  }
}

// ---- Series assembly ----------------------------------------------------------------------------

std::string Num(double v) {
  std::ostringstream o;
  o << v;
  return o.str();
}

// All slices must agree with the first on what makes them one grid.
Status CheckConsistent(const std::vector<Slice>& slices) {
  const Slice& a = slices[0];
  for (const Slice& b : slices) {
    std::string what;
    if (b.rows != a.rows || b.cols != a.cols) {
      what = "is " + std::to_string(b.cols) + "x" + std::to_string(b.rows) + " (Columns x Rows) but " + a.name +
             " is " + std::to_string(a.cols) + "x" + std::to_string(a.rows);
    } else if (b.bits != a.bits || b.pixel_rep != a.pixel_rep) {
      what = "has " + std::to_string(b.bits) + "-bit " + (b.pixel_rep ? "signed" : "unsigned") + " pixels but " +
             a.name + " has " + std::to_string(a.bits) + "-bit " + (a.pixel_rep ? "signed" : "unsigned");
    } else if (b.has_pixel_spacing != a.has_pixel_spacing ||
               std::fabs(b.row_spacing - a.row_spacing) > 1e-4 * a.row_spacing ||
               std::fabs(b.col_spacing - a.col_spacing) > 1e-4 * a.col_spacing) {
      what = "has PixelSpacing " + Num(b.row_spacing) + "\\" + Num(b.col_spacing) + " but " + a.name + " has " +
             Num(a.row_spacing) + "\\" + Num(a.col_spacing);
    } else if (a.has_iop && b.has_iop) {
      for (int i = 0; i < 6 && what.empty(); ++i) {
        if (std::fabs(a.iop[i] - b.iop[i]) > 1e-3) {
          what = "has a different ImageOrientationPatient (0020,0037) than " + a.name + " (a localizer?)";
        }
      }
    }
    if (!what.empty()) {
      return Unsupported(b.path + ": " + what + "; all slices of a series must share size, pixel type, spacing and "
                                            "orientation; remove the odd file from the directory");
    }
  }
  return Status::Ok();
}

// Orders slices along the normal; sets *positions when the order comes from ImagePositionPatient.
Status SortSlices(const std::string& dir, std::vector<Slice>* slices, bool* positions) {
  const size_t n = slices->size();
  *positions = std::all_of(slices->begin(), slices->end(), [](const Slice& s) { return s.has_ipp && s.has_iop; });
  if (*positions) {
    const auto& r = (*slices)[0].iop;
    const Vec3d normal{r[1] * r[5] - r[2] * r[4], r[2] * r[3] - r[0] * r[5], r[0] * r[4] - r[1] * r[3]};
    for (Slice& s : *slices) s.key = s.ipp[0] * normal[0] + s.ipp[1] * normal[1] + s.ipp[2] * normal[2];
  } else if (n > 1) {
    for (Slice& s : *slices) {
      if (!s.has_instance) {
        return Unsupported(s.path + ": has neither ImagePositionPatient (0020,0032) with ImageOrientationPatient "
                                    "(0020,0037) nor InstanceNumber (0020,0013), so the slices of " + dir +
                           " cannot be ordered");
      }
      s.key = static_cast<double>(s.instance);
    }
  }
  std::stable_sort(slices->begin(), slices->end(), [](const Slice& a, const Slice& b) { return a.key < b.key; });
  for (size_t i = 0; i + 1 < n; ++i) {
    const Slice& a = (*slices)[i];
    const Slice& b = (*slices)[i + 1];
    if (*positions && b.key - a.key < 1e-3) {
      return Corrupt(dir + ": " + a.name + " and " + b.name + " are at the same position (" + Num(a.key) +
                     " mm along the slice normal); the series holds several images per position (echoes, phases, "
                     "repeated acquisitions?); put each stack in its own directory");
    }
    if (!*positions && b.key == a.key) {
      return Corrupt(dir + ": " + a.name + " and " + b.name + " have the same InstanceNumber " +
                     std::to_string(a.instance) + " and no ImagePositionPatient, so their order is unknown; "
                     "put each stack in its own directory");
    }
  }
  return Status::Ok();
}

// Median gap between sorted positions; errors if a gap deviates from it by more than 1%.
Status CheckGaps(const std::string& dir, const std::vector<Slice>& slices, double* median) {
  std::vector<double> gaps;
  for (size_t i = 0; i + 1 < slices.size(); ++i) gaps.push_back(slices[i + 1].key - slices[i].key);
  std::vector<double> sorted = gaps;
  std::sort(sorted.begin(), sorted.end());
  const size_t m = sorted.size();
  *median = m % 2 ? sorted[m / 2] : (sorted[m / 2 - 1] + sorted[m / 2]) / 2;
  std::string bad;
  int count = 0;
  for (size_t i = 0; i < gaps.size(); ++i) {
    if (std::fabs(gaps[i] - *median) > 0.01 * *median) {
      if (++count <= 5) {
        bad += std::string(bad.empty() ? "" : "; ") + "slices " + std::to_string(i) + " and " + std::to_string(i + 1) +
               " (" + slices[i].name + ", " + slices[i + 1].name + ") are " + Num(gaps[i]) + " mm apart";
      }
    }
  }
  if (count == 0) return Status::Ok();
  if (count > 5) bad += "; and " + std::to_string(count - 5) + " more";
  return Unsupported(dir + ": slice spacing is not uniform (median gap " + Num(*median) + " mm): " + bad +
                     "; a slice may be missing or the directory mixes stacks; SHASTRA needs evenly spaced slices");
}

}  // namespace

Result<Volume> ReadDicomSeries(const std::string& directory) {
  namespace fs = std::filesystem;
  std::string dir = directory;
  while (dir.size() > 1 && dir.back() == '/') dir.pop_back();
  std::error_code ec;
  const fs::file_status st = fs::status(dir, ec);
  if (ec || !fs::exists(st)) return NotFound(dir + ": no such directory; check the path");
  if (!fs::is_directory(st)) return InvalidArgument(dir + ": is not a directory; pass the directory holding the DICOM slices");

  std::vector<std::string> names;
  bool has_subdirs = false;
  fs::directory_iterator it(dir, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    std::error_code e2;
    if (it->is_regular_file(e2)) {
      names.push_back(it->path().filename().string());
    } else if (it->is_directory(e2)) {
      has_subdirs = true;
    }
  }
  if (ec) return IoError(dir + ": cannot list the directory (" + ec.message() + "); check its permissions");
  std::sort(names.begin(), names.end());

  std::map<std::string, std::vector<Slice>> series;
  std::vector<std::string> no_pixels;  // DICOM, but not images (DICOMDIR, reports) or cut short
  for (const std::string& name : names) {
    Slice slice;
    Probe probe;
    SHASTRA_RETURN_IF_ERROR(ProbeFile(dir + "/" + name, name, &slice, &probe));
    if (probe == Probe::kImage) {
      series[slice.series].push_back(std::move(slice));
    } else if (probe == Probe::kNoPixels) {
      no_pixels.push_back(name);
    }
  }
  if (series.empty()) {
    std::string msg = dir + ": no DICOM images found (" + std::to_string(names.size()) + " files looked at)";
    if (!no_pixels.empty()) {
      msg += "; DICOM files without pixel data (not images, or cut short):";
      for (size_t i = 0; i < no_pixels.size() && i < 3; ++i) msg += " " + Quote(no_pixels[i]);
      if (no_pixels.size() > 3) msg += " and " + std::to_string(no_pixels.size() - 3) + " more";
    }
    if (has_subdirs) msg += "; subdirectories are not searched: pass the directory that holds the slices";
    return NotFound(msg);
  }

  // The series with the most slices wins; a tie is the user's to settle.
  auto count = [](const std::vector<Slice>& v) {
    int64_t c = 0;
    for (const Slice& s : v) c += s.frames;
    return c;
  };
  std::vector<std::pair<int64_t, std::string>> ranked;
  for (const auto& [uid, v] : series) ranked.push_back({count(v), uid});
  std::stable_sort(ranked.begin(), ranked.end(), [](const auto& a, const auto& b) { return a.first > b.first; });
  if (ranked.size() > 1 && ranked[0].first == ranked[1].first) {
    std::string list;
    for (size_t i = 0; i < ranked.size() && i < 10; ++i) {
      list += std::string(i ? ", " : "") + (ranked[i].second.empty() ? "(no SeriesInstanceUID)" : ranked[i].second) +
              " (" + std::to_string(ranked[i].first) + " slices)";
    }
    if (ranked.size() > 10) list += ", and " + std::to_string(ranked.size() - 10) + " more";
    return Unsupported(dir + ": holds " + std::to_string(ranked.size()) + " series and the largest ones tie: " + list +
                       "; put one series per directory");
  }
  std::vector<Slice> slices = std::move(series[ranked[0].second]);

  const bool multi_frame = std::any_of(slices.begin(), slices.end(), [](const Slice& s) { return s.frames > 1; });
  if (multi_frame && slices.size() > 1) {
    return Unsupported(dir + ": series mixes a multi-frame file with other files (" + slices[0].name + " and " +
                       slices[1].name + "); put one multi-frame file per directory");
  }
  SHASTRA_RETURN_IF_ERROR(CheckConsistent(slices));

  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  if (multi_frame) {
    spacing = slices[0].mf_spacing;
    origin = slices[0].mf_origin;
  } else {
    bool positions = false;
    SHASTRA_RETURN_IF_ERROR(SortSlices(dir, &slices, &positions));
    const Slice& first = slices[0];
    spacing[0] = first.col_spacing;
    spacing[1] = first.row_spacing;
    if (positions && slices.size() > 1) {
      SHASTRA_RETURN_IF_ERROR(CheckGaps(dir, slices, &spacing[2]));
    } else if (slices.size() > 1 && first.between > 0) {
      spacing[2] = first.between;
    } else if (first.thickness > 0) {
      spacing[2] = first.thickness;
    }
    if (first.has_ipp) origin = first.ipp;
  }

  io::Elem elem;
  if (!ElemOf(slices[0], &elem)) return Internal(slices[0].path + ": pixel type not caught by the header check");
  const int64_t depth = multi_frame ? slices[0].frames : static_cast<int64_t>(slices.size());
  const Dims dims{slices[0].cols, slices[0].rows, depth};
  auto raw = MakeVolume(io::ModelType(elem), dims, spacing, dir + ": DICOM series");
  if (!raw.ok()) return raw.status();
  raw->origin = origin;

  // Decode straight into the volume, noting each slice's value range for the rescale decision.
  const uint64_t file_voxels = static_cast<uint64_t>(dims[0]) * dims[1] * slices[0].frames;
  bool rescale = false, integral = true;
  double out_lo = std::numeric_limits<double>::infinity(), out_hi = -out_lo;
  std::vector<uint8_t> pixels;
  for (size_t z = 0; z < slices.size(); ++z) {
    const Slice& s = slices[z];
    SHASTRA_RETURN_IF_ERROR(DecodePixels(s, &pixels));
    double lo, hi;
    StorePixels(pixels.data(), elem, file_voxels, z * file_voxels, &raw.value(), &lo, &hi);
    if (s.slope != 1 || s.intercept != 0) rescale = true;
    integral = integral && s.slope == std::floor(s.slope) && s.intercept == std::floor(s.intercept);
    const double a = lo * s.slope + s.intercept, b = hi * s.slope + s.intercept;
    out_lo = std::min({out_lo, a, b});
    out_hi = std::max({out_hi, a, b});
  }
  if (!rescale) return raw;

  // Whole-number slopes and intercepts that land in int16 are CT Hounsfield units: keep them
  // integral; anything else becomes f32.
  const ScalarType out_type = integral && raw->type != ScalarType::kF32 && out_lo >= -32768 && out_hi <= 32767
                                  ? ScalarType::kI16
                                  : ScalarType::kF32;
  // i16 from a 16-bit raw volume is done in place, saving a second copy of a large CT.
  const bool in_place = ScalarSize(out_type) == ScalarSize(raw->type);
  Result<Volume> fresh = Internal("unused");
  if (!in_place) {
    fresh = MakeVolume(out_type, dims, spacing, dir + ": DICOM series");
    if (!fresh.ok()) return fresh.status();
    fresh->origin = origin;
  }
  const uint8_t* src = raw->data.data();
  uint8_t* dst = in_place ? raw->data.data() : fresh->data.data();
  for (size_t z = 0; z < slices.size(); ++z) {
    const uint64_t begin = z * file_voxels, stop = begin + file_voxels;
    if (out_type == ScalarType::kI16) {
      RescaleFrom<int16_t>(raw->type, src, dst, begin, stop, slices[z].slope, slices[z].intercept);
    } else {
      RescaleFrom<float>(raw->type, src, dst, begin, stop, slices[z].slope, slices[z].intercept);
    }
  }
  if (!in_place) return fresh;
  raw->type = out_type;
  return raw;
}

}  // namespace shastra
