// DICOM series: one directory of single-frame slices (or one multi-frame file).
//
// GDCM decodes the pixels, but never inside this process. Debian builds GDCM with its assert()s
// on, and fuzzing showed that damaged files abort it (in the parser and in the codecs) and that
// its RLE decoder writes out of bounds. So:
//   * headers are read here, by our own walk of the element structure (Walker), which checks that
//     every element, sequence, item and fragment fits in the file before any value is used;
//   * pixel data is decoded by GDCM in a helper process (Decoder below): this same executable,
//     started through /proc/self/exe with SHASTRA_GDCM_WORKER_FD set, which turns into a decode
//     server before main() runs. A file that makes GDCM abort or crash costs an error naming the
//     file, not the caller's process.
// The first pass reads every file's header, groups by series and orders the slices; the second
// decodes only the chosen slices, one file at a time, straight into the volume.
//
// Thread safety: nothing is shared; concurrent calls each start their own helper.
#include <fcntl.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/time.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <sstream>
#include <streambuf>
#include <type_traits>

#include <gdcmAttribute.h>
#include <gdcmImage.h>
#include <gdcmImageReader.h>
#include <gdcmSequenceOfItems.h>
#include <gdcmPixelFormat.h>
#include <gdcmTrace.h>
#include <gdcmTransferSyntax.h>

#include "base/subprocess.h"
#include "volume/dicom_geometry.h"
#include "volume/dicom_walk.h"
#include "volume/io_internal.h"
#include "volume/volume.h"

extern char** environ;

namespace shastra {

namespace {

using dicom::Element;
using dicom::HasDicmMagic;
using dicom::IsVr;
using dicom::kTextVrs;
using dicom::Layout;
using dicom::LooksLikeBareDataSet;
using dicom::TagText;
using dicom::Walker;

// ---- Header facts -------------------------------------------------------------------------------

struct Slice {
  std::string path;  // for messages and for the decode pass
  std::string name;  // file name alone
  std::string series;
  bool has_ipp = false;
  Vec3d ipp{0, 0, 0};
  bool has_iop = false;
  std::array<double, 6> iop{};
  bool has_instance = false;
  int64_t instance = 0;
  bool has_pixel_spacing = false;
  double row_spacing = 1, col_spacing = 1;  // PixelSpacing[0], [1]
  double thickness = 0, between = 0;        // 0 = absent
  int64_t rows = 0, cols = 0, frames = 1;
  int bits = 0, pixel_rep = 0;
  bool has_rescale = false;
  double slope = 1, intercept = 0;
  Layout layout;
  double key = 0;  // sort key along the slice normal (or InstanceNumber)
  bool monochrome1 = false;  // PhotometricInterpretation MONOCHROME1: the lowest value is white
  // What tells images at one position apart in a time series (kTimeTags), NaN when absent or
  // malformed; and EchoNumbers (an echo is no time step).
  std::array<double, 4> when{NAN, NAN, NAN, NAN};
  double echo = NAN;
};

// The tags that order a time series' images at one position, in the order they are tried (the
// first that every image has and that tells the images at each position apart).
struct TimeTag {
  uint32_t tag;
  const char* name;
  bool is_time;  // TM (HHMMSS.FFFFFF), else a number (IS, DS)
};
constexpr std::array<TimeTag, 4> kTimeTags{{{0x00200100, "TemporalPositionIdentifier (0020,0100)", false},
                                            {0x00181060, "TriggerTime (0018,1060)", false},
                                            {0x00200012, "AcquisitionNumber (0020,0012)", false},
                                            {0x00080032, "AcquisitionTime (0008,0032)", true}}};

// A TM value ("HHMMSS.FFFFFF", or the older "HH:MM:SS.frac") in seconds; NaN when it is not one.
double TimeOfDay(const std::string& text) {
  std::string t;
  for (char c : text) {
    if (c != ':' && c != ' ' && c != '\0') t += c;
  }
  const size_t dot = t.find('.');
  const std::string whole = t.substr(0, dot);
  if (whole.empty() || whole.size() > 6 || whole.size() % 2 ||
      !std::all_of(whole.begin(), whole.end(), [](char c) { return c >= '0' && c <= '9'; })) {
    return NAN;
  }
  double seconds = 0;
  const double unit[3] = {3600, 60, 1};
  for (size_t i = 0; i < whole.size(); i += 2) seconds += unit[i / 2] * std::stoi(whole.substr(i, 2));
  if (dot != std::string::npos) {
    const std::string frac = t.substr(dot + 1);
    if (!frac.empty() && frac.size() <= 6 && std::all_of(frac.begin(), frac.end(), [](char c) { return c >= '0' && c <= '9'; })) {
      seconds += std::stod("0." + frac);
    }
  }
  return seconds;
}

std::string Stripped(std::string s) {
  while (!s.empty() && (s.back() == '\0' || s.back() == ' ')) s.pop_back();
  size_t i = 0;
  while (i < s.size() && s[i] == ' ') ++i;
  return s.substr(i);
}

// Parses a backslash-separated list of decimal numbers (DS, IS).
bool ParseNumbers(const std::string& text, std::vector<double>* out) {
  out->clear();
  const std::string s = Stripped(text);
  if (s.empty()) return false;
  size_t start = 0;
  while (true) {
    const size_t bs = s.find('\\', start);
    const std::string part = Stripped(s.substr(start, bs == std::string::npos ? std::string::npos : bs - start));
    if (part.empty()) return false;
    char* endp = nullptr;
    errno = 0;
    const double v = std::strtod(part.c_str(), &endp);
    if (endp != part.c_str() + part.size() || errno == ERANGE || !std::isfinite(v)) return false;
    out->push_back(v);
    if (bs == std::string::npos) return true;
    start = bs + 1;
  }
}

// Typed access to the top-level values the walk located. Errors name the file and the element.
class Header {
 public:
  Header(const std::vector<uint8_t>& bytes, const Slice& slice) : bytes_(bytes), slice_(slice) {}

  const Element* Find(uint32_t tag) const {
    auto it = slice_.layout.elements.find(tag);
    return it == slice_.layout.elements.end() || it->second.length == 0 ? nullptr : &it->second;
  }
  bool Has(uint32_t tag) const { return Find(tag) != nullptr && !Text(tag).empty(); }
  std::string Text(uint32_t tag) const {
    const Element* e = Find(tag);
    if (!e) return "";
    return Stripped(std::string(reinterpret_cast<const char*>(bytes_.data() + e->offset), e->length));
  }

  // `count` numbers exactly (DS/IS text).
  Status Numbers(uint32_t tag, const char* name, size_t count, std::vector<double>* out) const {
    const std::string text = Text(tag);
    if (!ParseNumbers(text, out) || out->size() != count) {
      const std::string want = count == 1 ? "one number" : std::to_string(count) + " numbers";
      return Corrupt(slice_.path + ": " + name + " " + TagText(tag) + " is " + Quote(text) + ", expected " + want +
                     "; the file is damaged or was written by a faulty exporter");
    }
    return Status::Ok();
  }

  // A whole number in [lo, hi], stored as text (IS) or binary (US, SS, UL, SL). `text` says which
  // the dictionary expects, for implicit-VR files; explicit ones say it themselves.
  Status Integer(uint32_t tag, const char* name, bool text, int64_t lo, int64_t hi, int64_t* out) const {
    const Element* e = Find(tag);
    std::string shown;
    bool ok = false;
    double v = 0;
    if (e && e->vr[0]) text = IsVr(reinterpret_cast<const uint8_t*>(e->vr), kTextVrs);
    if (e && text) {
      std::vector<double> values;
      shown = Quote(Text(tag));
      ok = ParseNumbers(Text(tag), &values) && values.size() == 1;
      if (ok) v = values[0];
    } else if (e && (e->length == 2 || e->length == 4)) {
      const uint8_t* p = bytes_.data() + e->offset;
      const bool big = slice_.layout.big_endian;
      const bool is_signed = e->vr[0] == 'S';
      if (e->length == 2) {
        const uint16_t u = big ? static_cast<uint16_t>(p[0] << 8 | p[1]) : static_cast<uint16_t>(p[0] | p[1] << 8);
        v = is_signed ? static_cast<int16_t>(u) : u;
      } else {
        const uint32_t u = big ? (uint32_t{p[0]} << 24 | uint32_t{p[1]} << 16 | uint32_t{p[2]} << 8 | p[3])
                               : (uint32_t{p[3]} << 24 | uint32_t{p[2]} << 16 | uint32_t{p[1]} << 8 | p[0]);
        v = is_signed ? static_cast<int32_t>(u) : u;
      }
      ok = true;
      shown = Num(v);
    } else {
      shown = e ? std::to_string(e->length) + " bytes" : "missing";
    }
    if (!ok || v != std::floor(v) || v < static_cast<double>(lo) || v > static_cast<double>(hi)) {
      return Corrupt(slice_.path + ": " + name + " " + TagText(tag) + " is " + shown + ", must be a whole number in " +
                     std::to_string(lo) + ".." + std::to_string(hi) + "; the file is damaged");
    }
    *out = static_cast<int64_t>(v);
    return Status::Ok();
  }

  static std::string Num(double v) {
    std::ostringstream o;
    o << v;
    return o.str();
  }

 private:
  const std::vector<uint8_t>& bytes_;
  const Slice& slice_;
};

std::string Num(double v) { return Header::Num(v); }

// Fills the geometry and pixel description of `s` from its header.
Status ExtractHeader(const std::vector<uint8_t>& bytes, Slice* s) {
  const Header h(bytes, *s);
  std::vector<double> v;
  s->series = h.Text(0x0020000E);
  if (h.Has(0x00200032)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x00200032, "ImagePositionPatient", 3, &v));
    s->has_ipp = true;
    s->ipp = {v[0], v[1], v[2]};
  }
  if (h.Has(0x00200037)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x00200037, "ImageOrientationPatient", 6, &v));
    const double nr = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    const double nc = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5]);
    if (!(nr > 1e-6) || !(nc > 1e-6)) {
      return Corrupt(s->path + ": ImageOrientationPatient (0020,0037) is " + Quote(h.Text(0x00200037)) +
                     ", which has a zero direction; the file is damaged");
    }
    s->has_iop = true;
    for (int i = 0; i < 3; ++i) {
      s->iop[i] = v[i] / nr;
      s->iop[i + 3] = v[i + 3] / nc;
    }
  }
  if (h.Has(0x00200013)) {
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x00200013, "InstanceNumber", true, -(int64_t{1} << 40), int64_t{1} << 40,
                                      &s->instance));
    s->has_instance = true;
  }
  if (h.Has(0x00280030)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x00280030, "PixelSpacing", 2, &v));
    if (!(v[0] > 0) || !(v[1] > 0)) {
      return Corrupt(s->path + ": PixelSpacing (0028,0030) is " + Quote(h.Text(0x00280030)) +
                     "; both values must be positive (pass --spacing to override)");
    }
    s->has_pixel_spacing = true;
    s->row_spacing = v[0];
    s->col_spacing = v[1];
  }
  // Optional: what orders a time series, ignored when malformed (a 3D series never needs it).
  for (size_t k = 0; k < kTimeTags.size(); ++k) {
    const std::string text = h.Text(kTimeTags[k].tag);
    if (kTimeTags[k].is_time) s->when[k] = TimeOfDay(text);
    else if (ParseNumbers(text, &v) && v.size() == 1) s->when[k] = v[0];
  }
  if (ParseNumbers(h.Text(0x00180086), &v) && v.size() == 1) s->echo = v[0];
  // Optional hints for z; ignored when malformed since positions usually decide.
  if (ParseNumbers(h.Text(0x00180050), &v) && v[0] > 0) s->thickness = v[0];
  if (ParseNumbers(h.Text(0x00180088), &v) && v[0] != 0) s->between = std::fabs(v[0]);

  int64_t n;
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280010, "Rows", false, 1, 65535, &s->rows));
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280011, "Columns", false, 1, 65535, &s->cols));
  SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280100, "BitsAllocated", false, 1, 64, &n));
  s->bits = static_cast<int>(n);
  if (h.Find(0x00280103)) {
    SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280103, "PixelRepresentation", false, 0, 1, &n));
    s->pixel_rep = static_cast<int>(n);
  }
  int64_t samples = 1;
  if (h.Find(0x00280002)) SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280002, "SamplesPerPixel", false, 1, 4, &samples));
  if (h.Has(0x00280008)) SHASTRA_RETURN_IF_ERROR(h.Integer(0x00280008, "NumberOfFrames", true, 1, 1 << 20, &s->frames));
  const std::string photometric = h.Text(0x00280004);
  if (samples != 1) {
    return Unsupported(s->path + ": has " + std::to_string(samples) + " samples per pixel (" + Quote(photometric) +
                       "); SHASTRA reads grey-scale images (SamplesPerPixel 1) only");
  }
  s->monochrome1 = Stripped(photometric) == "MONOCHROME1";
  if (photometric == "PALETTE COLOR") {
    return Unsupported(s->path + ": is a PALETTE COLOR image; SHASTRA reads grey-scale images only");
  }
  if (s->bits != 8 && s->bits != 16 && s->bits != 32) {
    return Unsupported(s->path + ": BitsAllocated (0028,0100) is " + std::to_string(s->bits) +
                       "; SHASTRA reads 8, 16 and 32-bit pixels");
  }

  if (h.Has(0x00281053)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x00281053, "RescaleSlope", 1, &v));
    if (v[0] == 0) {
      return Corrupt(s->path + ": RescaleSlope (0028,1053) is 0, which would make every voxel the same; "
                               "the file is damaged");
    }
    s->slope = v[0];
    s->has_rescale = true;
  }
  if (h.Has(0x00281052)) {
    SHASTRA_RETURN_IF_ERROR(h.Numbers(0x00281052, "RescaleIntercept", 1, &v));
    s->intercept = v[0];
    s->has_rescale = true;
  }
  return Status::Ok();
}

uint64_t SliceBytes(const Slice& s) {
  return static_cast<uint64_t>(s.rows) * static_cast<uint64_t>(s.cols) * static_cast<uint64_t>(s.frames) *
         static_cast<uint64_t>(s.bits / 8);
}

enum class Probe { kImage, kNotDicom, kNoPixels };


// Reads one file's header. A file that is not DICOM is no error (*probe says so); a damaged one is.
Status ProbeFile(const std::string& path, const std::string& name, Slice* slice, Probe* probe) {
  *probe = Probe::kNotDicom;
  const uint64_t size = io::FileSize(path);
  if (size == UINT64_MAX) return IoError(path + ": cannot be examined; check that it is a readable file");
  {
    auto head = io::ReadFile(path, 0, std::min<uint64_t>(size, 132));
    if (!head.ok()) return head.status();
    if (!HasDicmMagic(head->data(), head->size()) && !LooksLikeBareDataSet(head->data(), head->size())) {
      return Status::Ok();
    }
  }
  auto bytes = io::ReadFile(path);
  if (!bytes.ok()) return bytes.status();
  const bool part10 = HasDicmMagic(bytes->data(), bytes->size());
  slice->path = path;
  slice->name = name;
  std::string problem = Walker(bytes->data(), bytes->size()).Check(part10, &slice->layout);
  if (slice->layout.deflated) {
    // Deflated explicit VR little endian: the data set after the meta header is one raw deflate
    // stream. Inflated here (bounded) and walked as the rest are; GDCM inflates it again to decode.
    auto inflated = dicom::Inflate(path, bytes.value(), slice->layout.data_set_offset);
    if (!inflated.ok()) return inflated.status();
    bytes = std::move(inflated);
    slice->layout = Layout{};
    problem = Walker(bytes->data(), bytes->size()).Check(part10, &slice->layout, /*inflated=*/true);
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
  SHASTRA_RETURN_IF_ERROR(ExtractHeader(bytes.value(), slice));
  if (!slice->layout.encapsulated && slice->layout.pixel_bytes < SliceBytes(*slice)) {
    return Corrupt(path + ": pixel data (7FE0,0010) holds " + std::to_string(slice->layout.pixel_bytes) +
                   " bytes, but " + std::to_string(slice->cols) + " columns x " + std::to_string(slice->rows) +
                   " rows x " + std::to_string(slice->frames) + " frames x " + std::to_string(slice->bits / 8) +
                   " bytes need " + std::to_string(SliceBytes(*slice)) + "; the file is truncated");
  }
  *probe = Probe::kImage;
  return Status::Ok();
}

// ---- The GDCM helper process --------------------------------------------------------------------
//
// Protocol on a socket pair, both ends this same binary: the reader sends a DecodeRequest and the
// file's path; the helper answers with a DecodeReply, the error message (if any) and the pixels.
// One request at a time; the helper exits when the socket closes.

constexpr const char* kWorkerEnv = "SHASTRA_GDCM_WORKER_FD";
constexpr uint32_t kWireMagic = 0x57474853;  // "SHGW"
constexpr uint32_t kMaxWireText = 4096;
constexpr int kDecodeTimeoutSeconds = 300;

struct DecodeRequest {
  uint32_t magic = kWireMagic;
  uint32_t path_bytes = 0;
  int64_t cols = 0, rows = 0, frames = 0;
  int32_t bits = 0, pixel_rep = 0;
  uint64_t pixel_bytes = 0;  // what the header promises: cols*rows*frames*bits/8
};

struct DecodeReply {
  uint32_t magic = kWireMagic;
  int32_t code = 0;  // Code
  uint32_t message_bytes = 0;
  uint32_t reserved = 0;
  uint64_t pixel_bytes = 0;
  // GDCM's geometry for the file (it understands multi-frame functional groups).
  double spacing[3] = {1, 1, 1};
  double origin[3] = {0, 0, 0};
  double slope = 1, intercept = 0;
  double cosines[6] = {1, 0, 0, 0, 1, 0};  // the image orientation (row, then column direction)
  // A multi-frame file's per-frame ImagePositionPatient (functional groups), when every frame
  // has one: 3 doubles each follow the message.
  uint32_t positions = 0;
  uint32_t reserved2 = 0;
};

bool SendAll(int fd, const void* data, size_t n) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    const ssize_t k = ::send(fd, p, n, MSG_NOSIGNAL);
    if (k < 0 && errno == EINTR) continue;
    if (k <= 0) return false;
    p += k;
    n -= static_cast<size_t>(k);
  }
  return true;
}

// False on end of stream (errno 0), error, or the receive timeout (errno EAGAIN).
bool RecvAll(int fd, void* data, size_t n) {
  char* p = static_cast<char*>(data);
  while (n > 0) {
    const ssize_t k = ::recv(fd, p, n, 0);
    if (k < 0 && errno == EINTR) continue;
    if (k == 0) errno = 0;
    if (k <= 0) return false;
    p += k;
    n -= static_cast<size_t>(k);
  }
  return true;
}

// GDCM's warnings and errors (stderr by default) go into a string while this lives, so a damaged
// file does not spray the terminal and its last message can be quoted.
class GdcmLogCapture {
 public:
  GdcmLogCapture() {
    gdcm::Trace::SetDebugStream(log_);
    gdcm::Trace::SetWarningStream(log_);
    gdcm::Trace::SetErrorStream(log_);
  }
  ~GdcmLogCapture() {
    gdcm::Trace::SetDebugStream(std::cerr);
    gdcm::Trace::SetWarningStream(std::cerr);
    gdcm::Trace::SetErrorStream(std::cerr);
  }
  GdcmLogCapture(const GdcmLogCapture&) = delete;
  GdcmLogCapture& operator=(const GdcmLogCapture&) = delete;

  // " (GDCM: '...')" with GDCM's last message line, or "".
  std::string Suffix() const {
    std::istringstream in(log_.str());
    std::string line, last;
    while (std::getline(in, line)) {
      const std::string t = io::Trim(line);
      if (!t.empty()) last = t;
    }
    return last.empty() ? "" : " (GDCM: " + Quote(last, 120) + ")";
  }

 private:
  std::ostringstream log_;
};

// A read-only seekable stream buffer over bytes we hold, for gdcm::Reader::SetStream.
class MemoryBuf : public std::streambuf {
 public:
  MemoryBuf(const uint8_t* data, size_t size) {
    char* p = const_cast<char*>(reinterpret_cast<const char*>(data));
    setg(p, p, p + size);
  }

 protected:
  pos_type seekoff(off_type off, std::ios_base::seekdir dir, std::ios_base::openmode which) override {
    if (!(which & std::ios_base::in)) return pos_type(off_type(-1));
    const off_type base = dir == std::ios_base::beg ? 0 : dir == std::ios_base::cur ? gptr() - eback() : egptr() - eback();
    const off_type to = base + off;
    if (to < 0 || to > egptr() - eback()) return pos_type(off_type(-1));
    setg(eback(), eback() + to, egptr());
    return pos_type(to);
  }
  pos_type seekpos(pos_type pos, std::ios_base::openmode which) override {
    return seekoff(off_type(pos), std::ios_base::beg, which);
  }
};

// In the helper: decodes one file with GDCM, checking that it agrees with the header we read.
// The per-frame ImagePositionPatient of an enhanced multi-frame file: Per-frame Functional
// Groups (5200,9230), each item's Plane Position (0020,9113) > (0020,0032). Empty unless every
// one of `frames` frames has one.
std::vector<double> FramePositions(const gdcm::DataSet& ds, int64_t frames) {
  std::vector<double> out;
  const gdcm::Tag per_frame(0x5200, 0x9230), plane_position(0x0020, 0x9113);
  if (frames < 2 || !ds.FindDataElement(per_frame)) return out;
  gdcm::SmartPointer<gdcm::SequenceOfItems> items = ds.GetDataElement(per_frame).GetValueAsSQ();
  if (!items || static_cast<int64_t>(items->GetNumberOfItems()) != frames) return out;
  for (gdcm::SequenceOfItems::SizeType i = 1; i <= items->GetNumberOfItems(); ++i) {
    const gdcm::DataSet& frame = items->GetItem(i).GetNestedDataSet();
    if (!frame.FindDataElement(plane_position)) return {};
    gdcm::SmartPointer<gdcm::SequenceOfItems> pp = frame.GetDataElement(plane_position).GetValueAsSQ();
    if (!pp || pp->GetNumberOfItems() < 1) return {};
    const gdcm::DataSet& plane = pp->GetItem(1).GetNestedDataSet();
    gdcm::Attribute<0x0020, 0x0032> ipp;
    if (!plane.FindDataElement(ipp.GetTag()) || plane.GetDataElement(ipp.GetTag()).IsEmpty()) return {};
    ipp.SetFromDataElement(plane.GetDataElement(ipp.GetTag()));
    if (ipp.GetNumberOfValues() != 3) return {};
    for (unsigned k = 0; k < 3; ++k) {
      if (!std::isfinite(ipp[k])) return {};
      out.push_back(ipp[k]);
    }
  }
  return out;
}

Status DecodeInHelper(const std::string& path, const DecodeRequest& rq, std::vector<uint8_t>* pixels,
                      DecodeReply* reply, std::vector<double>* positions) {
  auto bytes = io::ReadFile(path);
  if (!bytes.ok()) return bytes.status();
  Layout layout;
  const bool part10 = HasDicmMagic(bytes->data(), bytes->size());
  std::string problem = Walker(bytes->data(), bytes->size()).Check(part10, &layout);
  if (layout.deflated) {  // walked inflated, as the probe did; GDCM inflates the original itself
    auto inflated = dicom::Inflate(path, bytes.value(), layout.data_set_offset);
    if (!inflated.ok()) return inflated.status();
    layout = Layout{};
    problem = Walker(inflated->data(), inflated->size()).Check(part10, &layout, /*inflated=*/true);
  }
  if (!problem.empty() || !layout.has_pixel_data) {
    return Corrupt(path + ": file changed while the series was read" + (problem.empty() ? "" : " (" + problem + ")") +
                   "; try again when nothing is writing to the directory");
  }
  GdcmLogCapture log;
  try {
    MemoryBuf buf(bytes->data(), bytes->size());
    std::istream in(&buf);
    gdcm::ImageReader reader;
    reader.SetStream(in);
    if (!reader.Read()) {
      return Corrupt(path + ": GDCM could not read the image" + log.Suffix() +
                     "; copy or export the file again, or remove it from the directory");
    }
    const gdcm::Image& image = reader.GetImage();
    const gdcm::PixelFormat& pf = image.GetPixelFormat();
    const unsigned* dims = image.GetDimensions();
    const int64_t frames = image.GetNumberOfDimensions() >= 3 ? dims[2] : 1;
    if (dims[0] != rq.cols || dims[1] != rq.rows || frames != rq.frames || pf.GetBitsAllocated() != rq.bits ||
        pf.GetPixelRepresentation() != rq.pixel_rep || pf.GetSamplesPerPixel() != 1 ||
        image.GetBufferLength() != rq.pixel_bytes) {
      return Corrupt(path + ": GDCM decodes the image as " + std::to_string(dims[0]) + "x" + std::to_string(dims[1]) +
                     "x" + std::to_string(frames) + " with " + std::to_string(pf.GetBitsAllocated()) +
                     "-bit pixels, which disagrees with its header (" + std::to_string(rq.cols) + "x" +
                     std::to_string(rq.rows) + "x" + std::to_string(rq.frames) + ", " + std::to_string(rq.bits) +
                     "-bit); the file is inconsistent");
    }
    pixels->assign(rq.pixel_bytes, 0);
    if (!image.GetBuffer(reinterpret_cast<char*>(pixels->data()))) {
      const char* ts = gdcm::TransferSyntax::GetTSString(image.GetTransferSyntax());
      return Corrupt(path + ": the pixel data could not be decoded (transfer syntax " + Quote(ts ? ts : "?") + ")" +
                     log.Suffix() + "; the data is damaged or its codec is not available: convert it with "
                                    "gdcmconv --raw");
    }
    for (int i = 0; i < 3; ++i) {
      reply->spacing[i] = image.GetSpacing(i);
      reply->origin[i] = image.GetOrigin(i);
    }
    reply->slope = image.GetSlope();
    reply->intercept = image.GetIntercept();
    if (const double* dc = image.GetDirectionCosines()) {
      for (int i = 0; i < 6; ++i) reply->cosines[i] = std::isfinite(dc[i]) ? dc[i] : (i == 0 || i == 4 ? 1 : 0);
    }
    *positions = FramePositions(reader.GetFile().GetDataSet(), frames);
    reply->positions = static_cast<uint32_t>(positions->size() / 3);
  } catch (const std::exception& e) {
    return Corrupt(path + ": GDCM failed: " + Quote(e.what(), 120) + "; the file is damaged");
  } catch (...) {
    return Corrupt(path + ": GDCM failed with an unknown exception; the file is damaged");
  }
  return Status::Ok();
}

// The helper's loop: one request, one reply, until the reader closes the socket.
void ServeDecodeRequests(int fd) {
  while (true) {
    DecodeRequest rq;
    if (!RecvAll(fd, &rq, sizeof rq) || rq.magic != kWireMagic || rq.path_bytes > kMaxWireText) return;
    std::string path(rq.path_bytes, '\0');
    if (!RecvAll(fd, path.data(), path.size())) return;
    std::vector<uint8_t> pixels;
    std::vector<double> positions;
    DecodeReply reply;
    const Status st = DecodeInHelper(path, rq, &pixels, &reply, &positions);
    const std::string message = st.message().substr(0, kMaxWireText);
    reply.code = static_cast<int32_t>(st.code());
    reply.message_bytes = static_cast<uint32_t>(message.size());
    reply.pixel_bytes = st.ok() ? pixels.size() : 0;
    if (!st.ok()) reply.positions = 0, positions.clear();
    if (!SendAll(fd, &reply, sizeof reply) || !SendAll(fd, message.data(), message.size()) ||
        !SendAll(fd, positions.data(), positions.size() * sizeof(double)) ||
        !SendAll(fd, pixels.data(), reply.pixel_bytes)) {
      return;
    }
  }
}

// The reader's side: starts the helper, sends requests, and turns a helper that died into an
// error naming the file it died on.
class Decoder {
 public:
  static Result<std::unique_ptr<Decoder>> Start(const std::string& dir) {
    int sv[2];
    if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, sv) != 0) return SpawnError(dir, errno);
    int err[2];
    if (::pipe2(err, O_CLOEXEC) != 0) {
      const int e = errno;
      ::close(sv[0]);
      ::close(sv[1]);
      return SpawnError(dir, e);
    }
    // The helper's stderr (where an assert() prints) must never block it: a full pipe drops text.
    // Neither may reading it block us.
    ::fcntl(err[1], F_SETFL, O_NONBLOCK);
    ::fcntl(err[0], F_SETFL, O_NONBLOCK);
    std::unique_ptr<Decoder> d(new Decoder(sv[0], err[0]));
    std::vector<std::string> env;
    const std::string key = std::string(kWorkerEnv) + "=";
    for (char** e = environ; e && *e; ++e) {
      if (std::strncmp(*e, key.c_str(), key.size()) != 0) env.push_back(*e);
    }
    env.push_back(key + "3");
    SpawnOptions options;
    options.fds = {{0, kDevNull}, {1, kDevNull}, {2, err[1]}, {3, sv[1]}};
    options.env = &env;
    options.program = "/proc/self/exe";
    // argv[1]: the hidden row of the tool table (RunDicomWorker)
    auto spawned = Spawn({"shastra-gdcm-helper", "dicom-worker"}, options);
    ::close(sv[1]);
    ::close(err[1]);
    if (!spawned.ok()) return SpawnError(dir, spawned.status());
    const pid_t pid = spawned.value();
    d->pid_ = pid;
    timeval tv{kDecodeTimeoutSeconds, 0};
    ::setsockopt(d->sock_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    return d;
  }

  ~Decoder() {
    ::close(sock_);  // the helper sees the end of the stream and exits
    Reap(false);
    ::close(err_);
  }
  Decoder(const Decoder&) = delete;
  Decoder& operator=(const Decoder&) = delete;

  // Decodes all of s's frames into dst (SliceBytes(s) bytes, native byte order); `positions`
  // gets a multi-frame file's per-frame positions (3 per frame) when GDCM found them.
  Status Decode(const Slice& s, uint8_t* dst, DecodeReply* reply, std::vector<double>* positions) {
    if (pid_ < 0) return Internal(s.path + ": the GDCM helper is gone");
    if (s.path.size() > kMaxWireText) return Unsupported(s.path.substr(0, 80) + "...: path is too long");
    DecodeRequest rq;
    rq.path_bytes = static_cast<uint32_t>(s.path.size());
    rq.cols = s.cols;
    rq.rows = s.rows;
    rq.frames = s.frames;
    rq.bits = s.bits;
    rq.pixel_rep = s.pixel_rep;
    rq.pixel_bytes = SliceBytes(s);
    if (!SendAll(sock_, &rq, sizeof rq) || !SendAll(sock_, s.path.data(), s.path.size()) ||
        !RecvAll(sock_, reply, sizeof *reply)) {
      return Died(s);
    }
    const bool ok = reply->code == static_cast<int32_t>(Code::kOk);
    if (reply->magic != kWireMagic || reply->message_bytes > kMaxWireText || reply->code < 0 ||
        reply->code > static_cast<int32_t>(Code::kInternal) || reply->pixel_bytes != (ok ? rq.pixel_bytes : 0) ||
        (reply->positions != 0 && (!ok || reply->positions != static_cast<uint64_t>(rq.frames)))) {
      return Died(s);
    }
    std::string message(reply->message_bytes, '\0');
    if (!RecvAll(sock_, message.data(), message.size())) return Died(s);
    positions->assign(size_t{3} * reply->positions, 0.0);
    if (!RecvAll(sock_, positions->data(), positions->size() * sizeof(double))) return Died(s);
    if (!ok) return Status(static_cast<Code>(reply->code), message);
    if (!RecvAll(sock_, dst, rq.pixel_bytes)) return Died(s);
    return Status::Ok();
  }

 private:
  Decoder(int sock, int err) : sock_(sock), err_(err) {}

  static Status SpawnError(const std::string& dir, int e) { return SpawnError(dir, IoError(std::strerror(e))); }
  static Status SpawnError(const std::string& dir, const Status& why) {
    return IoError(dir + ": cannot start the GDCM helper process (" + why.message() +
                   "); DICOM decoding needs /proc/self/exe and a free process slot");
  }

  // Waits for the helper (killing it first when `kill`: a helper that crashed is already a
  // zombie and keeps its own cause of death); returns how it ended, or "".
  std::string Reap(bool kill) {
    if (pid_ < 0) return "";
    if (kill) ::kill(pid_, SIGKILL);
    int status = 0;
    pid_t r;
    do {
      r = ::waitpid(pid_, &status, 0);
    } while (r < 0 && errno == EINTR);
    pid_ = -1;
    if (r < 0) return "";
    if (WIFSIGNALED(status)) {
      const int sig = WTERMSIG(status);
      const char* name = strsignal(sig);
      return "signal " + std::to_string(sig) + (name ? std::string(", ") + name : "");
    }
    if (WIFEXITED(status)) return "exit status " + std::to_string(WEXITSTATUS(status));
    return "";
  }

  // The helper stopped answering: it crashed (GDCM assert or fault) or timed out on this file.
  Status Died(const Slice& s) {
    const bool timed_out = errno == EAGAIN || errno == EWOULDBLOCK;
    const std::string how = Reap(true);
    std::string said, last;
    char buf[4096];
    ssize_t k;
    while ((k = ::read(err_, buf, sizeof buf)) > 0 && said.size() < 65536) said.append(buf, static_cast<size_t>(k));
    std::istringstream lines(said);
    for (std::string line; std::getline(lines, line);) {
      if (!io::Trim(line).empty()) last = io::Trim(line);
    }
    if (timed_out) {
      return Corrupt(s.path + ": GDCM did not finish decoding it within " + std::to_string(kDecodeTimeoutSeconds) +
                     " s; the file is probably damaged: copy or export it again, or remove it from the directory");
    }
    return Corrupt(s.path + ": GDCM crashed while decoding it" + (how.empty() ? "" : " (" + how + ")") +
                   (last.empty() ? "" : ": " + Quote(last, 160)) +
                   "; the file is damaged: copy or export it again, or remove it from the directory");
  }

  int sock_;
  int err_;
  pid_t pid_ = -1;
};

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

// Stores n decoded elements at voxel offset `at` of `out` (of type ModelType(e)); returns their
// range. `src` may be where they go already.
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
             a.name + " has " + std::to_string(a.bits) + "-bit " + (a.pixel_rep ? "signed" : "unsigned") + " ones";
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
      return Unsupported(b.path + ": " + what + "; all slices of a series must share size, pixel type, spacing "
                                                "and orientation; remove the odd file from the directory");
    }
  }
  return Status::Ok();
}

// A time series (dynamic CT, perfusion, cardiac phases, fMRI as DICOM): the same number of images
// at every position (ImagePositionPatient along the normal), told apart by the first of kTimeTags
// that every image has and that differs among the images at each position. Keeps the images of
// step `time` (each position's `time`-th in that tag's order) and sets *steps to how many there
// are. Anything else (one image a position, positions holding different numbers, images told
// apart by no time tag, or echoes) is left as it is for SortSlices to accept or refuse.
Status SelectTimeStep(const std::string& dir, std::vector<Slice>* slices, int64_t time, int64_t* steps,
                      std::string* tag_name) {
  *steps = 1;
  const size_t n = slices->size();
  const bool positions = n > 1 && std::all_of(slices->begin(), slices->end(),
                                              [](const Slice& s) { return s.has_ipp && s.has_iop; });
  if (!positions) return io::CheckTime(dir, 1, time);
  const auto& r = (*slices)[0].iop;
  const Vec3d normal{r[1] * r[5] - r[2] * r[4], r[2] * r[3] - r[0] * r[5], r[0] * r[4] - r[1] * r[3]};
  std::vector<double> key(n);
  std::vector<size_t> order(n);
  for (size_t i = 0; i < n; ++i) key[i] = Dot((*slices)[i].ipp, normal), order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return key[a] < key[b]; });
  std::vector<std::vector<size_t>> groups;  // the images at each position
  for (size_t i : order) {
    if (groups.empty() || key[i] - key[groups.back()[0]] >= 1e-3) groups.emplace_back();
    groups.back().push_back(i);
  }
  const size_t per = groups[0].size();
  const bool even = std::all_of(groups.begin(), groups.end(), [&](const auto& g) { return g.size() == per; });
  if (per == 1 || !even) return io::CheckTime(dir, 1, time);
  for (const auto& g : groups) {
    for (size_t i : g) {
      const double e = (*slices)[i].echo, e0 = (*slices)[g[0]].echo;
      if (std::isfinite(e) && std::isfinite(e0) && e != e0) return io::CheckTime(dir, 1, time);  // echoes
    }
  }
  for (size_t k = 0; k < kTimeTags.size(); ++k) {
    bool tells = true;
    for (auto& g : groups) {
      std::vector<double> seen;
      for (size_t i : g) seen.push_back((*slices)[i].when[k]);
      std::sort(seen.begin(), seen.end());
      tells = tells && std::all_of(seen.begin(), seen.end(), [](double w) { return std::isfinite(w); }) &&
              std::adjacent_find(seen.begin(), seen.end()) == seen.end();
    }
    if (!tells) continue;
    *steps = static_cast<int64_t>(per);
    *tag_name = kTimeTags[k].name;
    SHASTRA_RETURN_IF_ERROR(io::CheckTime(dir, *steps, time));
    std::vector<Slice> kept;
    for (auto& g : groups) {
      std::stable_sort(g.begin(), g.end(), [&](size_t a, size_t b) { return (*slices)[a].when[k] < (*slices)[b].when[k]; });
      kept.push_back(std::move((*slices)[g[static_cast<size_t>(time)]]));
    }
    *slices = std::move(kept);
    return Status::Ok();
  }
  return io::CheckTime(dir, 1, time);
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
                     "repeated acquisitions?) that are not a time series (the same number of images at every "
                     "position, told apart by TemporalPositionIdentifier, TriggerTime, AcquisitionNumber or "
                     "AcquisitionTime); put each stack in its own directory");
    }
    if (!*positions && b.key == a.key) {
      return Corrupt(dir + ": " + a.name + " and " + b.name + " have the same InstanceNumber " +
                     std::to_string(a.instance) + " and no ImagePositionPatient, so their order is unknown; "
                     "put each stack in its own directory");
    }
  }
  return Status::Ok();
}

// Median gap between sorted positions. A gap that deviates from it by more than 1% makes the
// series uneven: an error unless `uneven` may take it (the caller resamples).
Status CheckGaps(const std::string& dir, const std::vector<Slice>& slices, double* median, bool* uneven = nullptr) {
  std::vector<double> gaps;
  for (size_t i = 0; i + 1 < slices.size(); ++i) gaps.push_back(slices[i + 1].key - slices[i].key);
  std::vector<double> sorted = gaps;
  std::sort(sorted.begin(), sorted.end());
  const size_t m = sorted.size();
  *median = m % 2 ? sorted[m / 2] : (sorted[m / 2 - 1] + sorted[m / 2]) / 2;
  std::string bad;
  int count = 0;
  for (size_t i = 0; i < gaps.size(); ++i) {
    if (std::fabs(gaps[i] - *median) > 0.01 * *median && ++count <= 5) {
      bad += std::string(bad.empty() ? "" : "; ") + "slices " + std::to_string(i) + " and " + std::to_string(i + 1) +
             " (" + slices[i].name + ", " + slices[i + 1].name + ") are " + Num(gaps[i]) + " mm apart";
    }
  }
  if (count == 0) return Status::Ok();
  if (uneven) {
    *uneven = true;
    return Status::Ok();
  }
  if (count > 5) bad += "; and " + std::to_string(count - 5) + " more";
  return Unsupported(dir + ": slice spacing is not uniform (median gap " + Num(*median) + " mm): " + bad +
                     "; a slice may be missing or the directory mixes stacks (without --no-resample the series "
                     "is resampled to even spacing)");
}

// An enhanced multi-frame file's frames (`positions`: 3 a frame, in the file's order; `iop` the
// orientation): the planes of `v` put in order along the slice normal (with a note when they were
// stored out of order, not merely from the top down), `positions` reordered alike and the
// volume's origin the first's; *keys their positions along the normal; the gaps checked as a
// series' (CheckGaps: *median the median, *uneven when they differ and `resample`, else an
// error); two frames at one position are refused (phases, echoes or time points in one file).
Status OrderFrames(const std::string& dir, const std::string& name, const std::array<double, 6>& iop,
                   std::vector<double>& positions, bool resample, Volume* v, std::vector<double>* keys,
                   bool* uneven, double* median, std::vector<std::string>* notes) {
  const size_t n = positions.size() / 3;
  const Vec3d normal{iop[1] * iop[5] - iop[2] * iop[4], iop[2] * iop[3] - iop[0] * iop[5],
                     iop[0] * iop[4] - iop[1] * iop[3]};
  std::vector<double> key(n);
  for (size_t i = 0; i < n; ++i) {
    key[i] = positions[3 * i] * normal[0] + positions[3 * i + 1] * normal[1] + positions[3 * i + 2] * normal[2];
  }
  std::vector<size_t> order(n);
  for (size_t i = 0; i < n; ++i) order[i] = i;
  std::stable_sort(order.begin(), order.end(), [&](size_t a, size_t b) { return key[a] < key[b]; });
  bool same = true, reversed = true;
  for (size_t i = 0; i < n; ++i) same = same && order[i] == i, reversed = reversed && order[i] == n - 1 - i;
  if (!same) {
    const size_t plane = static_cast<size_t>(v->dims[0] * v->dims[1]) * ScalarSize(v->type);
    std::vector<uint8_t> sorted(v->data.size());
    std::vector<double> moved(positions.size());
    for (size_t j = 0; j < n; ++j) {
      std::memcpy(sorted.data() + j * plane, v->data.data() + order[j] * plane, plane);
      for (int a = 0; a < 3; ++a) moved[3 * j + static_cast<size_t>(a)] = positions[3 * order[j] + static_cast<size_t>(a)];
    }
    v->data = std::move(sorted);
    positions = std::move(moved);
    if (!reversed) {
      notes->push_back(name + ": its frames are stored out of order along the slice normal; ordered by their "
                       "positions (Plane Position, per-frame functional groups)");
    }
  }
  std::vector<Slice> frames(n);
  for (size_t j = 0; j < n; ++j) {
    frames[j].key = key[order[j]];
    frames[j].name = "frame " + std::to_string(order[j] + 1);
    keys->push_back(frames[j].key);
  }
  for (size_t j = 0; j + 1 < n; ++j) {
    if (frames[j + 1].key - frames[j].key < 1e-3) {
      return Corrupt(dir + ": " + name + ": " + frames[j].name + " and " + frames[j + 1].name +
                     " are at the same position (" + Num(frames[j].key) +
                     " mm along the slice normal); the file holds several images per position (phases, echoes or "
                     "time points?); extract one stack first (e.g. dcm2niix splits them)");
    }
  }
  SHASTRA_RETURN_IF_ERROR(CheckGaps(dir + ": " + name, frames, median, resample ? uneven : nullptr));
  v->spacing[2] = *median;
  v->origin = {positions[0], positions[1], positions[2]};
  return Status::Ok();
}

// Every file's header, and the series with the most slices (a tie is the user's to settle).
Result<std::vector<Slice>> ChooseSeries(const std::string& dir, const std::vector<std::string>& names,
                                        bool has_subdirs) {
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
  std::vector<std::pair<int64_t, std::string>> ranked;
  for (const auto& [uid, v] : series) {
    int64_t count = 0;
    for (const Slice& s : v) count += s.frames;
    ranked.push_back({count, uid});
  }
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
  return std::move(series[ranked[0].second]);
}

// The slices' rescale (slope, intercept) applied to the decoded volume, whose values after it
// lie in out_lo..out_hi; `integral` when every slope and intercept is a whole number.
Result<Volume> ApplyRescale(const std::string& dir, const std::vector<Slice>& slices, Volume decoded, bool integral,
                            double out_lo, double out_hi) {
  Volume* raw = &decoded;
  const Dims dims = decoded.dims;
  const uint64_t file_voxels = static_cast<uint64_t>(dims[0]) * dims[1] * slices[0].frames;
  // Whole-number slopes and intercepts that land in int16 are CT Hounsfield units: keep them
  // integral; anything else becomes f32.
  const ScalarType out_type = integral && raw->type != ScalarType::kF32 && out_lo >= -32768 && out_hi <= 32767
                                  ? ScalarType::kI16
                                  : ScalarType::kF32;
  // i16 from a 16-bit volume is done in place, sparing a second copy of a large CT.
  const bool in_place = ScalarSize(out_type) == ScalarSize(raw->type);
  Result<Volume> fresh = Internal("unused");
  if (!in_place) {
    fresh = MakeVolume(out_type, dims, raw->spacing, dir + ": DICOM series");
    if (!fresh.ok()) return fresh.status();
    fresh->origin = raw->origin;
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
  return decoded;
}

}  // namespace

int RunDicomWorker(int, char**) {
  const char* value = std::getenv(kWorkerEnv);
  struct stat st;
  if (value == nullptr || std::strcmp(value, "3") != 0 || ::fstat(3, &st) != 0 || !S_ISSOCK(st.st_mode)) {
    std::fprintf(stderr, "shastra dicom-worker: error: this is the GDCM helper that reading a DICOM series starts by "
                         "itself, not a command; read a series with e.g. shastra info DIRECTORY\n");
    return 2;
  }
  ServeDecodeRequests(3);
  return 0;
}

// The most files a series directory may hold (real series: a few thousand slices).
constexpr size_t kMaxSeriesEntries = 20000;

Result<Volume> ReadDicomSeries(const std::string& directory, bool resample, int64_t time) {
  namespace fs = std::filesystem;
  std::string dir = directory;
  while (dir.size() > 1 && dir.back() == '/') dir.pop_back();
  std::error_code ec;
  const fs::file_status st = fs::status(dir, ec);
  if (ec || !fs::exists(st)) return NotFound(dir + ": no such directory; check the path");
  if (!fs::is_directory(st)) {
    return InvalidArgument(dir + ": is not a directory; pass the directory that holds the DICOM slices");
  }

  std::vector<std::string> names;
  bool has_subdirs = false;
  size_t entries = 0;
  fs::directory_iterator it(dir, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    // Bounded: a directory of a million entries (or someone's home) is not a series to probe.
    if (++entries > kMaxSeriesEntries) {
      return TooLarge(dir + ": has more than " + std::to_string(kMaxSeriesEntries) +
                      " entries, more than a DICOM series; pass the directory that holds one series");
    }
    std::error_code e2;
    if (it->is_regular_file(e2)) {
      names.push_back(it->path().filename().string());
    } else if (it->is_directory(e2)) {
      has_subdirs = true;
    }
  }
  if (ec) return IoError(dir + ": cannot list the directory (" + ec.message() + "); check its permissions");
  std::sort(names.begin(), names.end());

  auto chosen = ChooseSeries(dir, names, has_subdirs);
  if (!chosen.ok()) return chosen.status();
  std::vector<Slice> slices = std::move(chosen.value());

  const bool multi_frame = std::any_of(slices.begin(), slices.end(), [](const Slice& s) { return s.frames > 1; });
  if (multi_frame && slices.size() > 1) {
    return Unsupported(dir + ": the series mixes a multi-frame file with other files (" + slices[0].name + ", " +
                       slices[1].name + "); put one multi-frame file per directory");
  }
  SHASTRA_RETURN_IF_ERROR(CheckConsistent(slices));

  Vec3d spacing{slices[0].col_spacing, slices[0].row_spacing, 1}, origin{0, 0, 0};
  bool uneven = false;
  std::vector<std::array<double, 2>> tilt;  // per slice, when the stack is tilted
  double tilt_degrees = 0;
  std::vector<std::string> notes;
  int64_t steps = 1;
  std::string time_tag;
  // The voxel axes' patient directions (LPS): the rows' and columns' cosines and the slice normal
  // (the order of the sorted slices, or frames), when the images say where they lie.
  Axes axes = kLpsAxes;
  bool oriented = false;
  auto orient = [&](const std::array<double, 6>& iop) {
    const Vec3d row{iop[0], iop[1], iop[2]}, col{iop[3], iop[4], iop[5]};
    axes = {row, col, Normalize(Cross(row, col))};
    oriented = true;
  };
  if (multi_frame) SHASTRA_RETURN_IF_ERROR(io::CheckTime(dir, 1, time));
  if (!multi_frame) {  // (a multi-frame file's geometry comes from GDCM, after decoding)
    SHASTRA_RETURN_IF_ERROR(SelectTimeStep(dir, &slices, time, &steps, &time_tag));
    if (steps > 1) {
      notes.push_back("a time series of " + std::to_string(steps) + " steps (" + std::to_string(slices.size()) +
                      " images each, ordered by " + time_tag + "): step " + std::to_string(time) +
                      " read; --time T picks another");
    }
    bool positions = false;
    SHASTRA_RETURN_IF_ERROR(SortSlices(dir, &slices, &positions));
    const Slice& first = slices[0];
    if (positions && slices.size() > 1) {
      SHASTRA_RETURN_IF_ERROR(CheckGaps(dir, slices, &spacing[2], resample ? &uneven : nullptr));
      std::vector<Vec3d> positions_mm;
      for (const Slice& sl : slices) positions_mm.push_back(sl.ipp);
      tilt = dicom::InPlaneOffsets(first.iop, positions_mm, first.row_spacing, first.col_spacing, &tilt_degrees);
      if (!tilt.empty() && !resample) {
        notes.push_back("the slices are tilted by " + Num(std::round(tilt_degrees * 10) / 10) +
                        " degrees (gantry tilt) and were not corrected (--no-resample): the anatomy is sheared");
        tilt.clear();
      }
    } else if (slices.size() > 1 && first.between > 0) {
      spacing[2] = first.between;
    } else if (first.thickness > 0) {
      spacing[2] = first.thickness;
    }
    if (first.has_ipp) origin = first.ipp;
    if (positions) orient(first.iop);
  }

  io::Elem elem;
  if (!ElemOf(slices[0], &elem)) return Internal(slices[0].path + ": pixel type not caught by the header check");
  const int64_t depth = multi_frame ? slices[0].frames : static_cast<int64_t>(slices.size());
  const Dims dims{slices[0].cols, slices[0].rows, depth};
  auto raw = MakeVolume(io::ModelType(elem), dims, spacing, dir + ": DICOM series");
  if (!raw.ok()) return raw.status();
  raw->origin = origin;

  // Decode straight into the volume, noting each file's value range for the rescale decision.
  auto decoder = Decoder::Start(dir);
  if (!decoder.ok()) return decoder.status();
  const uint64_t file_voxels = static_cast<uint64_t>(dims[0]) * dims[1] * slices[0].frames;
  bool rescale = false, integral = true;
  double out_lo = std::numeric_limits<double>::infinity(), out_hi = -out_lo;
  // Pixels that keep their type go straight into the volume; the others through `converted`.
  const bool direct = io::ElemSize(elem) == ScalarSize(raw->type);
  std::vector<uint8_t> converted(direct ? 0 : SliceBytes(slices[0]));
  std::vector<double> frame_positions;  // a multi-frame file's, 3 a frame, when it has them
  std::array<double, 6> frame_iop{1, 0, 0, 0, 1, 0};
  for (size_t z = 0; z < slices.size(); ++z) {
    Slice& s = slices[z];
    DecodeReply reply;
    uint8_t* at = direct ? raw->data.data() + z * file_voxels * ScalarSize(raw->type) : converted.data();
    std::vector<double> positions;
    SHASTRA_RETURN_IF_ERROR(decoder.value()->Decode(s, at, &reply, &positions));
    if (multi_frame) {
      frame_positions = std::move(positions);
      std::copy(reply.cosines, reply.cosines + 6, frame_iop.begin());
      for (int i = 0; i < 3; ++i) {
        raw->spacing[i] = reply.spacing[i] > 0 && std::isfinite(reply.spacing[i]) ? reply.spacing[i] : 1;
        raw->origin[i] = std::isfinite(reply.origin[i]) ? reply.origin[i] : 0;
      }
      if (!s.has_rescale && std::isfinite(reply.slope) && reply.slope != 0 && std::isfinite(reply.intercept)) {
        s.slope = reply.slope;  // enhanced multi-frame files keep it in a functional group
        s.intercept = reply.intercept;
      }
    }
    double lo, hi;
    StorePixels(at, elem, file_voxels, z * file_voxels, &raw.value(), &lo, &hi);
    if (s.slope != 1 || s.intercept != 0) rescale = true;
    integral = integral && s.slope == std::floor(s.slope) && s.intercept == std::floor(s.intercept);
    const double a = lo * s.slope + s.intercept, b = hi * s.slope + s.intercept;
    out_lo = std::min({out_lo, a, b});
    out_hi = std::max({out_hi, a, b});
  }
  decoder.value().reset();  // the helper exits now, not after the rescale
  Result<Volume> out = std::move(raw);
  if (rescale) out = ApplyRescale(dir, slices, std::move(out.value()), integral, out_lo, out_hi);
  if (!out.ok()) return out;
  if (std::any_of(slices.begin(), slices.end(), [](const Slice& s) { return s.monochrome1; })) {
    dicom::Invert(&out.value());
    notes.push_back("MONOCHROME1 (the lowest value shown white): values inverted so that brighter is denser, "
                    "as in MONOCHROME2");
  }
  // The planes' positions along the slice normal, ascending (for the resample), and what they are.
  std::vector<double> keys;
  const char* planes = "slices";
  if (multi_frame && slices[0].frames > 1 && frame_positions.size() == size_t{3} * static_cast<size_t>(slices[0].frames)) {
    // Frames that say where they lie (enhanced multi-frame): ordered along the normal and their
    // gaps checked as a series' slices are, with its tilt correction.
    planes = "frames";
    orient(frame_iop);
    SHASTRA_RETURN_IF_ERROR(OrderFrames(dir, slices[0].name, frame_iop, frame_positions, resample, &out.value(), &keys,
                                        &uneven, &spacing[2], &notes));
    std::vector<Vec3d> positions_mm;  // (in the frames' new order)
    for (size_t i = 0; i + 2 < frame_positions.size(); i += 3) {
      positions_mm.push_back({frame_positions[i], frame_positions[i + 1], frame_positions[i + 2]});
    }
    tilt = dicom::InPlaneOffsets(frame_iop, positions_mm, out->spacing[1], out->spacing[0], &tilt_degrees);
    if (!tilt.empty() && !resample) {
      notes.push_back("the frames are tilted by " + Num(std::round(tilt_degrees * 10) / 10) +
                      " degrees (gantry tilt) and were not corrected (--no-resample): the anatomy is sheared");
      tilt.clear();
    }
  } else {
    for (const Slice& s : slices) keys.push_back(s.key);
  }
  if (!tilt.empty()) {
    dicom::Unshear(&out.value(), tilt);
    notes.push_back("gantry tilt of " + Num(std::round(tilt_degrees * 10) / 10) +
                    " degrees corrected: each slice shifted back onto the stack's normal (as dcm2niix does); "
                    "--no-resample keeps the tilted slices");
  }
  if (uneven) {
    std::vector<double> gaps;
    for (size_t i = 0; i + 1 < keys.size(); ++i) gaps.push_back(keys[i + 1] - keys[i]);
    const double smallest = *std::min_element(gaps.begin(), gaps.end());
    const double largest = *std::max_element(gaps.begin(), gaps.end());
    // The smallest gap keeps every slice's detail; the median when that would make the volume
    // more than 4 times as deep as the slices given.
    double step = smallest;
    std::string which = "the smallest gap";
    if ((keys.back() - keys.front()) / smallest + 1 > 4.0 * static_cast<double>(keys.size())) {
      step = spacing[2];
      which = "the median gap (the smallest would make it more than 4 times as deep)";
    }
    auto even = dicom::ResampleEven(dir, out.value(), keys, step);
    if (!even.ok()) return even.status();
    even->notes = std::move(out->notes);
    out = std::move(even);
    notes.push_back(std::string(planes == std::string("frames") ? "frame" : "slice") + " gaps run from " + Num(smallest) +
                    " to " + Num(largest) + " mm: the " + std::to_string(keys.size()) + " " + planes +
                    " resampled to " + std::to_string(out->dims[2]) +
                    " evenly spaced " + Num(step) + " mm apart (" + which +
                    "), interpolating linearly between neighbours; --no-resample refuses such a series instead");
  }
  for (auto& n : notes) out->notes.push_back(dir + ": " + n);
  out->time_steps = steps, out->time_index = time;
  out->axes = axes, out->oriented = oriented;
  return out;
}

}  // namespace shastra
