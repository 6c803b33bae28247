// VTK XML ImageData (.vti): ParaView's and VTK's own image files (vtkXMLImageDataWriter). The
// XML is parsed with expat up to the raw appended data (which is not XML); the arrays' data may
// be ascii, base64 ("binary") or appended (raw or base64), each optionally zlib- or LZ4-compressed in
// VTK's blocks, with UInt32 or UInt64 headers, in either byte order. The volume is the point data
// array named with ReadOptions::array, else the one the PointData's Scalars attribute names, else
// the first one-component array; a note names the others. One piece covering the whole extent.
// Every size a header or attribute gives is checked against the bytes there before allocating.
#include <expat.h>
#include <lz4.h>
#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <map>
#include <sstream>
#include <string>
#include <vector>

#include "volume/io_internal.h"
#include "volume/volume.h"

namespace shastra {

namespace {

bool VtiElem(const std::string& t, io::Elem* e) {
  static const std::map<std::string, io::Elem> kTypes = {
      {"Int8", io::Elem::kI8},    {"UInt8", io::Elem::kU8},   {"Int16", io::Elem::kI16},  {"UInt16", io::Elem::kU16},
      {"Int32", io::Elem::kI32},  {"UInt32", io::Elem::kU32}, {"Int64", io::Elem::kI64},  {"UInt64", io::Elem::kU64},
      {"Float32", io::Elem::kF32}, {"Float64", io::Elem::kF64},
  };
  auto it = kTypes.find(t);
  if (it == kTypes.end()) return false;
  *e = it->second;
  return true;
}

struct Array {
  std::map<std::string, std::string> attr;
  std::string text;  // ascii or base64 content
  std::string name() const { return attr.count("Name") ? attr.at("Name") : "(unnamed)"; }
  int components() const { return attr.count("NumberOfComponents") ? std::atoi(attr.at("NumberOfComponents").c_str()) : 1; }
};

struct Parse {
  std::map<std::string, std::string> file, image, piece, point_data;
  std::vector<Array> point_arrays;
  int pieces = 0;
  bool in_point_data = false, in_array = false, in_cell_data = false;
  bool appended = false;       // <AppendedData> was reached (parsing stops there)
  int64_t appended_at = -1;    // byte index of its start tag
  std::string error;
  XML_Parser parser = nullptr;
};

std::map<std::string, std::string> Attrs(const XML_Char** a) {
  std::map<std::string, std::string> m;
  for (int i = 0; a[i] && a[i + 1]; i += 2) m[a[i]] = a[i + 1];
  return m;
}

void XMLCALL Start(void* data, const XML_Char* name, const XML_Char** attrs) {
  Parse& p = *static_cast<Parse*>(data);
  const std::string n = name;
  if (n == "VTKFile") p.file = Attrs(attrs);
  else if (n == "ImageData") p.image = Attrs(attrs);
  else if (n == "Piece") ++p.pieces, p.piece = Attrs(attrs);
  else if (n == "PointData") p.in_point_data = true, p.point_data = Attrs(attrs);
  else if (n == "CellData") p.in_cell_data = true;
  else if (n == "DataArray" && p.in_point_data) {
    p.in_array = true;
    p.point_arrays.push_back({Attrs(attrs), {}});
  } else if (n == "AppendedData") {
    p.appended = true;
    p.appended_at = XML_GetCurrentByteIndex(p.parser);
    XML_StopParser(p.parser, XML_FALSE);
  }
}

void XMLCALL End(void* data, const XML_Char* name) {
  Parse& p = *static_cast<Parse*>(data);
  const std::string n = name;
  if (n == "PointData") p.in_point_data = false;
  else if (n == "CellData") p.in_cell_data = false;
  else if (n == "DataArray") p.in_array = false;
}

void XMLCALL Text(void* data, const XML_Char* s, int len) {
  Parse& p = *static_cast<Parse*>(data);
  if (p.in_array && !p.point_arrays.empty()) {
    std::string& t = p.point_arrays.back().text;
    if (t.size() + static_cast<size_t>(len) > (size_t{1} << 34)) return;  // (bounded by the file anyway)
    t.append(s, static_cast<size_t>(len));
  }
}

std::vector<double> Numbers(const std::string& s) {
  std::istringstream in(s);
  std::vector<double> v;
  for (double d; in >> d;) v.push_back(d);
  return v;
}

// Base64 (RFC 4648, whitespace ignored) decoded from `s` starting at *at: up to `want` bytes
// (what the caller needs; the stream may hold more). *at moves past the groups read.
bool Base64(const std::string& s, size_t* at, uint64_t want, std::vector<uint8_t>* out) {
  struct Table {
    int8_t v[256];
    Table() {
      std::fill(std::begin(v), std::end(v), -1);
      const char* a = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
      for (int i = 0; i < 64; ++i) v[static_cast<uint8_t>(a[i])] = static_cast<int8_t>(i);
    }
  };
  static const Table kTable;  // (made once, thread-safely)
  const int8_t* table = kTable.v;
  out->clear();
  uint32_t acc = 0;
  int bits = 0, group = 0;
  size_t i = *at;
  while (i < s.size() && out->size() < want) {
    const uint8_t c = static_cast<uint8_t>(s[i++]);
    if (c == '=') {
      if (++group == 4) group = 0, acc = 0, bits = 0;
      continue;
    }
    if (table[c] < 0) continue;  // whitespace
    acc = acc << 6 | static_cast<uint32_t>(table[c]);
    bits += 6;
    if (++group == 4) group = 0;
    if (bits >= 8) {
      bits -= 8;
      out->push_back(static_cast<uint8_t>(acc >> bits & 0xFF));
    }
  }
  // Finish the current group of four characters (a header and the data are separate streams).
  while (group != 0 && i < s.size()) {
    const uint8_t c = static_cast<uint8_t>(s[i++]);
    if (c == '=' || table[c] >= 0) ++group, group %= 4;
  }
  *at = i;
  return out->size() == want;
}

uint64_t Header(const uint8_t* p, int size, bool big) {
  uint64_t v = 0;
  for (int i = 0; i < size; ++i) v |= static_cast<uint64_t>(p[big ? size - 1 - i : i]) << (8 * i);
  return v;
}

}  // namespace

Result<Volume> ReadVti(const std::string& path, const std::string& want_array) {
  auto file = io::ReadFile(path);
  if (!file.ok()) return file.status();
  const std::vector<uint8_t>& bytes = file.value();
  Parse p;
  p.parser = XML_ParserCreate(nullptr);
  if (!p.parser) return Internal(path + ": cannot create an XML parser");
  XML_SetUserData(p.parser, &p);
  XML_SetElementHandler(p.parser, Start, End);
  XML_SetCharacterDataHandler(p.parser, Text);
  const auto status = XML_Parse(p.parser, reinterpret_cast<const char*>(bytes.data()), static_cast<int>(std::min<size_t>(bytes.size(), 0x7FFFFFFF)), 1);
  std::string xml_error;
  if (status == XML_STATUS_ERROR && XML_GetErrorCode(p.parser) != XML_ERROR_ABORTED) {  // (aborted: at AppendedData)
    xml_error = std::string(XML_ErrorString(XML_GetErrorCode(p.parser))) + " at line " +
                std::to_string(XML_GetCurrentLineNumber(p.parser));
  }
  XML_ParserFree(p.parser);
  if (!xml_error.empty()) return Corrupt(path + ": not well-formed XML: " + xml_error);
  if (p.file.empty()) return Corrupt(path + ": no <VTKFile> element; not a VTK XML file");
  if (p.file["type"] != "ImageData") {
    return Unsupported(path + ": a VTK XML " + p.file["type"] + " file; only ImageData (.vti) is read as a volume");
  }
  if (p.pieces != 1) return Unsupported(path + ": " + std::to_string(p.pieces) + " pieces; one piece (the whole extent) is read");
  const bool big = p.file["byte_order"] == "BigEndian";
  const int header = p.file["header_type"] == "UInt64" ? 8 : 4;
  const std::string compressor = p.file["compressor"];
  if (!compressor.empty() && compressor != "vtkZLibDataCompressor" && compressor != "vtkLZ4DataCompressor") {
    return Unsupported(path + ": compressed with " + compressor + "; re-save it uncompressed, with zlib or with LZ4 "
                       "(ParaView: Data Mode binary, Compressor Type zlib or LZ4)");
  }
  const std::vector<double> ext = Numbers(p.image.count("WholeExtent") ? p.image["WholeExtent"] : p.piece["Extent"]);
  if (ext.size() != 6) return Corrupt(path + ": ImageData needs a WholeExtent of six numbers");
  Dims dims;
  for (int a = 0; a < 3; ++a) {
    const double n = ext[2 * a + 1] - ext[2 * a] + 1;
    if (!(n >= 1) || n != std::floor(n) || n > 1e9) return Corrupt(path + ": WholeExtent gives a size below 1 on axis " + std::to_string(a));
    dims[a] = static_cast<int64_t>(n);
  }
  SHASTRA_RETURN_IF_ERROR(CheckVolumeSize(ScalarType::kU8, dims, path + ": WholeExtent"));
  Vec3d spacing{1, 1, 1}, origin{0, 0, 0};
  const std::vector<double> sp = Numbers(p.image["Spacing"]), org = Numbers(p.image["Origin"]);
  for (int a = 0; a < 3 && sp.size() == 3; ++a) spacing[a] = std::fabs(sp[a]);
  for (int a = 0; a < 3 && org.size() == 3; ++a) origin[a] = org[a] + ext[2 * a] * spacing[a];
  // The array: named, else the PointData's Scalars, else the first with one component.
  const Array* chosen = nullptr;
  std::string want = want_array.empty() ? p.point_data["Scalars"] : want_array;
  for (const Array& a : p.point_arrays) {
    if (!want.empty() && a.name() == want) chosen = &a;
  }
  if (!chosen && !want_array.empty()) {
    std::string names;
    for (const Array& a : p.point_arrays) names += (names.empty() ? "" : ", ") + a.name();
    return NotFound(path + ": no point data array named \"" + want_array + "\"; it has " + (names.empty() ? "none" : names));
  }
  for (const Array& a : p.point_arrays) {
    if (!chosen && a.components() == 1) chosen = &a;
  }
  if (!chosen) {
    return Unsupported(path + ": its point data have no one-component array" +
                       std::string(p.in_cell_data || p.point_arrays.empty() ? " (cell data are not read)" : "") +
                       "; nothing to render");
  }
  if (chosen->components() != 1) {
    return Unsupported(path + ": the array \"" + chosen->name() + "\" has " + std::to_string(chosen->components()) +
                       " components; pick a one-component array with --array");
  }
  io::Elem elem;
  auto type_it = chosen->attr.find("type");
  if (type_it == chosen->attr.end() || !VtiElem(type_it->second, &elem)) {
    return Unsupported(path + ": the array \"" + chosen->name() + "\" has type \"" +
                       (type_it == chosen->attr.end() ? std::string() : type_it->second) + "\", not a scalar type");
  }
  const uint64_t n = static_cast<uint64_t>(dims[0]) * static_cast<uint64_t>(dims[1]) * static_cast<uint64_t>(dims[2]);
  const uint64_t raw_bytes = n * io::ElemSize(elem);
  const std::string what = path + ": array \"" + chosen->name() + "\"";
  // The volume is allocated only once the file is known to hold its data (below).
  const auto make = [&]() -> Result<Volume> {
    auto vol = MakeVolume(io::ModelType(elem), dims, spacing, path + ": WholeExtent");
    if (vol.ok()) vol->origin = origin;
    return vol;
  };
  const std::string format = chosen->attr.count("format") ? chosen->attr.at("format") : "ascii";
  if (format == "ascii") {
    if (chosen->text.size() + 1 < 2 * n) {  // at least a digit and a separator a value
      return Corrupt(what + ": " + std::to_string(chosen->text.size()) + " characters cannot hold its " +
                     std::to_string(n) + " ascii values; the file is truncated or damaged");
    }
    auto vol = make();
    if (!vol.ok()) return vol.status();
    std::istringstream in(chosen->text);
    for (uint64_t i = 0; i < n; ++i) {
      double v;
      if (!(in >> v)) {
        return Corrupt(what + ": has " + std::to_string(i) + " of its " + std::to_string(n) +
                       " ascii values (or a value that is not a number); the file is truncated or damaged");
      }
      if (vol->type == ScalarType::kF32) vol->as<float>()[i] = static_cast<float>(v);
      else if (vol->type == ScalarType::kU8) vol->data[i] = static_cast<uint8_t>(std::clamp(v, 0.0, 255.0));
      else if (vol->type == ScalarType::kU16) vol->as<uint16_t>()[i] = static_cast<uint16_t>(std::clamp(v, 0.0, 65535.0));
      else vol->as<int16_t>()[i] = static_cast<int16_t>(std::clamp(v, -32768.0, 32767.0));
    }
    return vol;
  }
  // Binary data: a header then the bytes, inline in base64 or in the appended section.
  std::string b64;
  size_t b64_at = 0;
  const uint8_t* raw = nullptr;  // appended raw: where the array's header begins
  uint64_t raw_left = 0;
  if (format == "binary") {
    b64 = chosen->text;
  } else if (format == "appended") {
    if (!p.appended) return Corrupt(what + ": appended, but the file has no <AppendedData>");
    const uint8_t* tag = bytes.data() + p.appended_at;
    const uint8_t* end = bytes.data() + bytes.size();
    const uint8_t* gt = std::find(tag, end, '>');
    const std::string open_tag(reinterpret_cast<const char*>(tag), static_cast<size_t>(gt - tag));
    const uint8_t* under = std::find(gt, end, '_');
    if (gt == end || under == end) return Corrupt(path + ": <AppendedData> has no '_' before its data");
    const double offset_d = chosen->attr.count("offset") ? std::atof(chosen->attr.at("offset").c_str()) : 0;
    const uint64_t offset = static_cast<uint64_t>(std::max(0.0, offset_d));
    // The data end where the file's last </AppendedData> begins (a cut file has none, or has it
    // too soon: either way its data stop there).
    static const std::string kClose = "</AppendedData>";
    const uint8_t* close = std::find_end(under + 1, end, kClose.begin(), kClose.end());
    const uint64_t avail = static_cast<uint64_t>((close != end ? close : end) - (under + 1));
    if (offset > avail) return Corrupt(what + ": its offset " + std::to_string(offset) + " is past the appended data");
    if (open_tag.find("base64") != std::string::npos) {
      b64.assign(reinterpret_cast<const char*>(under + 1 + offset), static_cast<size_t>(avail - offset));
    } else {
      raw = under + 1 + offset, raw_left = avail - offset;
    }
  } else {
    return Unsupported(what + ": format \"" + format + "\" (ascii, binary and appended are read)");
  }
  // Takes `count` bytes of the stream (raw or base64) into *out.
  auto take = [&](uint64_t count, std::vector<uint8_t>* out) -> bool {
    if (raw) {
      if (count > raw_left) return false;
      out->assign(raw, raw + count);
      raw += count, raw_left -= count;
      return true;
    }
    if (count > b64.size()) return false;  // base64 is longer than its bytes
    return Base64(b64, &b64_at, count, out);
  };
  std::vector<uint8_t> head;
  std::vector<uint8_t> data;
  const auto truncated = [&](const std::string& part) {
    return Corrupt(what + ": its " + part + " is cut short or damaged; the file is truncated");
  };
  if (compressor.empty()) {
    if (!take(static_cast<uint64_t>(header), &head)) return truncated("size header");
    const uint64_t size = Header(head.data(), header, big);
    if (size != raw_bytes) {
      return Corrupt(what + ": its header gives " + std::to_string(size) + " bytes, WholeExtent and the type need " +
                     std::to_string(raw_bytes));
    }
    if (!take(size, &data)) return truncated("data");
  } else {
    // [number of blocks, block size, last block's size, compressed size of each block]
    if (!take(static_cast<uint64_t>(3 * header), &head)) return truncated("compression header");
    const uint64_t blocks = Header(head.data(), header, big), block = Header(head.data() + header, header, big),
                   last = Header(head.data() + 2 * header, header, big);
    const uint64_t total = blocks == 0 ? 0 : (blocks - 1) * block + (last ? last : block);
    if (blocks > (uint64_t{1} << 32) || block == 0 || total != raw_bytes) {
      return Corrupt(what + ": its compression header gives " + std::to_string(total) + " bytes in " +
                     std::to_string(blocks) + " blocks, WholeExtent and the type need " + std::to_string(raw_bytes));
    }
    std::vector<uint8_t> sizes;
    if (raw) {
      if (!take(blocks * static_cast<uint64_t>(header), &sizes)) return truncated("compression header");
    } else {
      // Inline base64: the header is one base64 stream of its own.
      b64_at = 0;
      std::vector<uint8_t> all;
      if (!take(static_cast<uint64_t>((3 + blocks) * header), &all)) return truncated("compression header");
      sizes.assign(all.begin() + 3 * header, all.end());
    }
    // The compressed blocks follow as one stream.
    uint64_t compressed = 0;
    for (uint64_t k = 0; k < blocks; ++k) compressed += Header(sizes.data() + k * static_cast<uint64_t>(header), header, big);
    std::vector<uint8_t> comp;
    if (!take(compressed, &comp)) return truncated("compressed data");
    const bool lz4 = compressor == "vtkLZ4DataCompressor";
    // zlib inflates at most about 1032 to 1, LZ4 about 255 to 1.
    if (compressed * (lz4 ? 256 : 1032) < raw_bytes) {
      return Corrupt(what + ": " + std::to_string(compressed) + " compressed bytes cannot inflate to " +
                     std::to_string(raw_bytes) + "; the file is damaged");
    }
    try {
      data.resize(raw_bytes);
    } catch (const std::bad_alloc&) {
      return TooLarge(what + ": cannot allocate " + std::to_string(raw_bytes >> 20) + " MiB");
    }
    uint64_t at = 0, from = 0;
    for (uint64_t k = 0; k < blocks; ++k) {
      const uint64_t csize = Header(sizes.data() + k * static_cast<uint64_t>(header), header, big);
      const uint64_t usize = k + 1 == blocks && last ? last : block;
      bool ok = false;
      if (lz4) {
        ok = csize <= INT32_MAX && usize <= INT32_MAX &&
             LZ4_decompress_safe(reinterpret_cast<const char*>(comp.data() + from), reinterpret_cast<char*>(data.data() + at),
                                 static_cast<int>(csize), static_cast<int>(usize)) == static_cast<int>(usize);
      } else {
        uLongf out_len = static_cast<uLongf>(usize);
        ok = uncompress(data.data() + at, &out_len, comp.data() + from, static_cast<uLong>(csize)) == Z_OK && out_len == usize;
      }
      if (!ok) {
        return Corrupt(what + ": its compressed block " + std::to_string(k) + " does not inflate to " +
                       std::to_string(usize) + " bytes; the file is damaged");
      }
      at += usize, from += csize;
    }
  }
  auto vol = make();
  if (!vol.ok()) return vol.status();
  io::Convert(data.data(), elem, big, &vol.value());
  std::string others;
  for (const Array& a : p.point_arrays) {
    if (&a != chosen) others += (others.empty() ? "" : ", ") + a.name();
  }
  if (!others.empty()) {
    vol->notes.push_back(path + ": the array \"" + chosen->name() + "\" is read (--array NAME picks another); the point "
                         "data also hold " + others);
  }
  return vol;
}

}  // namespace shastra
