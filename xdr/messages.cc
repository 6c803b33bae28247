#include "xdr/messages.h"

#include <algorithm>
#include <bit>
#include <cstring>

#include "xdr/codec.h"

namespace shastra::xdr {

const char* MsgTypeName(uint32_t type) {
  switch (static_cast<MsgType>(type)) {
    case MsgType::kHello: return "HELLO";
    case MsgType::kError: return "ERROR";
    case MsgType::kCellRequest: return "CELL_REQUEST";
    case MsgType::kCellResult: return "CELL_RESULT";
    case MsgType::kCacheQuery: return "CACHE_QUERY";
    case MsgType::kCacheState: return "CACHE_STATE";
    case MsgType::kAuthBegin: return "AUTH_BEGIN";
    case MsgType::kAuthChallenge: return "AUTH_CHALLENGE";
    case MsgType::kAuthResponse: return "AUTH_RESPONSE";
    case MsgType::kAuthOk: return "AUTH_OK";
    case MsgType::kRegister: return "REGISTER";
    case MsgType::kLoad: return "LOAD";
    case MsgType::kList: return "LIST";
    case MsgType::kDirectory: return "DIRECTORY";
    case MsgType::kSpawn: return "SPAWN";
    case MsgType::kSpawnReply: return "SPAWN_REPLY";
    case MsgType::kBroker: return "BROKER";
    case MsgType::kHeartbeat: return "HEARTBEAT";
    case MsgType::kOk: return "OK";
    case MsgType::kSessionRequest: return "SESSION_REQUEST";
    case MsgType::kSessionEvent: return "SESSION_EVENT";
    case MsgType::kSourceQuery: return "SOURCE_QUERY";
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

bool CheckBlockSide(Decoder* d, uint32_t side, const char* field) {
  if (side >= kMinBlockSide && side <= kMaxBlockSide) return true;
  return d->Fail(std::string(field) + ": " + std::to_string(side) + " is outside " + std::to_string(kMinBlockSide) +
                 ".." + std::to_string(kMaxBlockSide));
}

void EncodeSource(Encoder* e, const WireSource& s) {
  e->String(s.path);
  e->U64(s.size), e->U64(s.offset), e->U32(s.big_endian);
}

bool CheckCodec(Decoder* d, uint32_t codec, const char* field) {
  if (codec <= 2) return true;
  return d->Fail(std::string(field) + ": " + std::to_string(codec) + " is not 0 (none), 1 (rle0) or 2 (zstd)");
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

std::array<int64_t, 3> BlockExtent(const int64_t dims[3], uint32_t side, uint32_t bx, uint32_t by, uint32_t bz) {
  std::array<int64_t, 3> e{};
  const uint32_t b[3] = {bx, by, bz};
  for (int a = 0; a < 3; ++a) {
    const int64_t lo = static_cast<int64_t>(b[a]) * side;
    e[a] = lo >= dims[a] ? 0 : std::min<int64_t>(side, dims[a] - lo);
  }
  if (e[0] == 0 || e[1] == 0 || e[2] == 0) e = {0, 0, 0};
  return e;
}

std::vector<uint8_t> EncodeCellRequest(const CellRequest& m, uint32_t request_id, uint32_t version) {
  Encoder e = Start(MsgType::kCellRequest, request_id);
  // Its size, near enough (a frame-0 request carries megabytes of blocks): one allocation.
  size_t size = 1024 + 64 * (m.cutaways.size() + m.slices.size() + m.runs.size()) + 32 * m.color.size() +
                16 * m.opacity.size() + m.data.size() + m.source.path.size();
  for (const auto& b : m.blocks) size += 64 + b.data.size();
  for (const auto& view : m.views) size += 4 + 64 * view.size();
  e.Reserve(size);
  e.U32(m.width), e.U32(m.height), e.U32(m.projection), e.U32(m.explicit_eye);
  for (double v : {m.azimuth, m.elevation, m.roll, m.zoom, m.fov}) e.F64(v);
  for (const double* v : {m.eye, m.at, m.up})
    for (int i = 0; i < 3; ++i) e.F64(v[i]);
  e.U32(m.sampler), e.U32(m.shading), e.U32(m.jitter), e.U32(m.skipping);
  e.F64(m.step), e.F64(m.termination);
  for (float f : m.light) e.F32(f);
  e.U32(static_cast<uint32_t>(m.cutaways.size()));
  for (const auto& c : m.cutaways) {
    e.U32(c.kind);
    for (double v : c.v) e.F64(v);
  }
  e.U32(static_cast<uint32_t>(m.opacity.size()));
  for (const auto& o : m.opacity) e.F64(o.value), e.F64(o.alpha);
  e.U32(static_cast<uint32_t>(m.color.size()));
  for (const auto& c : m.color) e.F64(c.value), e.F64(c.r), e.F64(c.g), e.F64(c.b);
  e.U32(m.scalar_type);
  for (int64_t d : m.dims) e.I64(d);
  for (double s : m.spacing) e.F64(s);
  e.I32(m.x), e.I32(m.y), e.I32(m.w), e.I32(m.h);
  e.I64(m.z0);
  e.U32(static_cast<uint32_t>(m.slices.size()));
  for (const auto& s : m.slices) e.I64(s.x0), e.I64(s.y0), e.I64(s.x1), e.I64(s.y1);
  e.U32(m.codec);
  e.U64(m.raw_size);
  e.Opaque(m.data.data(), m.data.size());
  if (version >= 2) {
    e.U32(m.mode);
    if (m.mode == 1 || m.mode == 2) {
      for (int64_t v : m.box) e.I64(v);
      e.U32(m.block_side);
      e.U32(static_cast<uint32_t>(m.blocks.size()));
      for (const auto& b : m.blocks) {
        e.U32(b.bx), e.U32(b.by), e.U32(b.bz);
        e.FixedOpaque(b.hash.data(), b.hash.size());
        e.U32(b.has_data);
        if (b.has_data == 1) {
          e.U64(b.raw_size);
          e.Opaque(b.data.data(), b.data.size());
        }
      }
      if (m.mode == 2) EncodeSource(&e, m.source);
    } else if (m.mode == 3) {
      for (int64_t v : m.box) e.I64(v);
      e.U32(m.block_side);
      e.FixedOpaque(m.volume.data(), m.volume.size());
      e.U32(static_cast<uint32_t>(m.runs.size()));
      for (const auto& r : m.runs) e.U32(r.bx0), e.U32(r.bx1), e.U32(r.by), e.U32(r.bz);
      EncodeSource(&e, m.source);
    }
  }
  if (version >= 3) {
    e.U32(static_cast<uint32_t>(m.views.size()));
    for (const auto& view : m.views) {
      e.U32(static_cast<uint32_t>(view.size()));
      for (const auto& c : view) {
        e.U32(c.kind);
        for (double v : c.v) e.F64(v);
      }
    }
  }
  std::vector<uint8_t> body = e.Take();
  StampVersion(&body, version);
  return body;
}

namespace {

uint64_t ScalarBytes(uint32_t scalar_type) { return scalar_type == 0 ? 1 : scalar_type == 3 ? 4 : 2; }

// The file a volume lies in (CELL_REQUEST mode 2, SOURCE_QUERY): an absolute path, and a size
// that holds the volume's voxels from the offset on.
bool DecodeSource(Decoder* d, const int64_t dims[3], uint32_t scalar_type, const std::string& field, WireSource* s) {
  if (!(d->String(&s->path, kMaxPathLength, (field + ".path").c_str()) && d->U64(&s->size, (field + ".size").c_str()) &&
        d->U64(&s->offset, (field + ".offset").c_str()) && d->U32(&s->big_endian, (field + ".big_endian").c_str()))) {
    return false;
  }
  if (s->path.empty() || s->path[0] != '/') return d->Fail(field + ".path: must be an absolute path");
  if (s->big_endian > 1) return d->Fail(field + ".big_endian: " + std::to_string(s->big_endian) + " is not 0 or 1");
  const uint64_t bytes = static_cast<uint64_t>(dims[0] * dims[1] * dims[2]) * ScalarBytes(scalar_type);
  if (s->offset > s->size || s->size - s->offset < bytes) {
    return d->Fail(field + ": a file of " + std::to_string(s->size) + " bytes cannot hold " + std::to_string(bytes) +
                   " bytes of voxels from offset " + std::to_string(s->offset));
  }
  return true;
}

// Modes 1 to 3: the brick's box inside the volume and the block side.
bool DecodeBox(Decoder* d, CellRequest* m) {
  for (int64_t& v : m->box) {
    if (!d->I64(&v, "cell.box")) return false;
  }
  for (int a = 0; a < 3; ++a) {
    if (m->box[a] < 0 || m->box[a + 3] > m->dims[a] || m->box[a] >= m->box[a + 3]) {
      return d->Fail("cell.box: " + std::to_string(m->box[a]) + ".." + std::to_string(m->box[a + 3]) + " on axis " +
                     std::to_string(a) + " is empty or outside the volume");
    }
  }
  return d->U32(&m->block_side, "cell.block_side") && CheckBlockSide(d, m->block_side, "cell.block_side");
}

// Mode 3: the runs, each inside the volume's block grid, in ascending order of place (x
// fastest) and apart, at most kMaxBlocks blocks in all. Nothing is allocated beyond the runs the
// sender sent (16 bytes each).
bool DecodeRuns(Decoder* d, CellRequest* m) {
  if (!DecodeBox(d, m) || !d->FixedOpaque(m->volume.data(), m->volume.size(), "cell.volume")) return false;
  uint32_t n;
  if (!d->Count(&n, kMaxBlocks, 16, "cell.runs")) return false;
  m->runs.resize(n);
  uint64_t grid[3], total = 0, next = 0;  // `next`: the first place the next run may start at
  for (int a = 0; a < 3; ++a) grid[a] = static_cast<uint64_t>((m->dims[a] + m->block_side - 1) / m->block_side);
  for (auto& r : m->runs) {
    if (!(d->U32(&r.bx0, "cell.runs.bx0") && d->U32(&r.bx1, "cell.runs.bx1") && d->U32(&r.by, "cell.runs.by") &&
          d->U32(&r.bz, "cell.runs.bz"))) {
      return false;
    }
    const std::string name = "cell.runs: blocks " + std::to_string(r.bx0) + ".." + std::to_string(r.bx1) + " of row " +
                             std::to_string(r.by) + "," + std::to_string(r.bz);
    if (r.bx0 >= r.bx1 || r.bx1 > grid[0] || r.by >= grid[1] || r.bz >= grid[2]) {
      return d->Fail(name + ": empty or outside the volume's " + std::to_string(grid[0]) + "x" + std::to_string(grid[1]) +
                     "x" + std::to_string(grid[2]) + " blocks");
    }
    const uint64_t at = (r.bz * grid[1] + r.by) * grid[0] + r.bx0;
    if (at < next) return d->Fail(name + ": not after the run before it (runs ascend, none overlaps)");
    next = at + (r.bx1 - r.bx0);
    total += r.bx1 - r.bx0;
    if (total > kMaxBlocks) return d->Fail("cell.runs: more than " + std::to_string(kMaxBlocks) + " blocks");
  }
  return true;
}

bool DecodeBlocks(Decoder* d, CellRequest* m) {
  if (!DecodeBox(d, m)) return false;
  uint32_t n;
  if (!d->Count(&n, kMaxBlocks, 12 + kHashSize + 4, "cell.blocks")) return false;
  m->blocks.resize(n);
  uint64_t total = 0;
  const uint64_t vs = ScalarBytes(m->scalar_type);
  for (auto& b : m->blocks) {
    if (!(d->U32(&b.bx, "cell.blocks.b") && d->U32(&b.by, "cell.blocks.b") && d->U32(&b.bz, "cell.blocks.b") &&
          d->FixedOpaque(b.hash.data(), b.hash.size(), "cell.blocks.hash") && d->U32(&b.has_data, "cell.blocks.has_data"))) {
      return false;
    }
    const auto ext = BlockExtent(m->dims, m->block_side, b.bx, b.by, b.bz);
    if (ext[0] == 0) {
      return d->Fail("cell.blocks: block " + std::to_string(b.bx) + "," + std::to_string(b.by) + "," +
                     std::to_string(b.bz) + " lies outside the volume");
    }
    const uint32_t most = m->mode == 2 ? 2 : 1;
    if (b.has_data > most) {
      return d->Fail("cell.blocks.has_data: " + std::to_string(b.has_data) +
                     (most == 2 ? " is not 0, 1 or 2" : " is not 0 or 1 (2, from the source file, needs mode 2)"));
    }
    if (b.has_data != 1) continue;
    if (!d->U64(&b.raw_size, "cell.blocks.raw_size")) return false;
    const uint64_t want = static_cast<uint64_t>(ext[0] * ext[1] * ext[2]) * vs;
    if (b.raw_size != want) {
      return d->Fail("cell.blocks.raw_size: " + std::to_string(b.raw_size) + " bytes, the block holds " +
                     std::to_string(want));
    }
    total += want;
    if (total > kMaxCellVoxelBytes) return d->Fail("cell.blocks: more than " + std::to_string(kMaxCellVoxelBytes) + " bytes of voxels");
    if (!d->Opaque(&b.data, kMaxCellVoxelBytes, "cell.blocks.data")) return false;
  }
  return true;
}

}  // namespace

namespace {

// A list of cutaways (at most kMaxCutaways), each a kind and six numbers.
bool DecodeCutaways(Decoder* d, std::vector<WireCutaway>* out, const std::string& field) {
  uint32_t n;
  if (!d->Count(&n, kMaxCutaways, 4 + 48, field.c_str())) return false;
  out->resize(n);
  for (auto& c : *out) {
    bool ok = d->U32(&c.kind, (field + ".kind").c_str());
    for (double& v : c.v) ok = ok && d->F64(&v, (field + ".v").c_str());
    if (!ok) return false;
    if (c.kind > 1) return d->Fail(field + ".kind: " + std::to_string(c.kind) + " is not 0 (plane) or 1 (box)");
  }
  return true;
}

}  // namespace

bool DecodeCellRequest(Decoder* d, CellRequest* m, uint32_t version) {
  bool ok = d->U32(&m->width, "cell.width") && d->U32(&m->height, "cell.height") &&
            d->U32(&m->projection, "cell.projection") && d->U32(&m->explicit_eye, "cell.explicit_eye");
  for (double* v : {&m->azimuth, &m->elevation, &m->roll, &m->zoom, &m->fov}) ok = ok && d->F64(v, "cell.camera");
  for (double* v : {m->eye, m->at, m->up})
    for (int i = 0; i < 3; ++i) ok = ok && d->F64(&v[i], "cell.camera.vectors");
  ok = ok && d->U32(&m->sampler, "cell.sampler") && d->U32(&m->shading, "cell.shading") &&
       d->U32(&m->jitter, "cell.jitter") && d->U32(&m->skipping, "cell.skipping") && d->F64(&m->step, "cell.step") &&
       d->F64(&m->termination, "cell.termination");
  for (float& f : m->light) ok = ok && d->F32(&f, "cell.light");
  if (!ok) return false;
  if (m->width == 0 || m->height == 0 || m->width > kMaxImageSide || m->height > kMaxImageSide) {
    return d->Fail("cell.width/height: " + std::to_string(m->width) + "x" + std::to_string(m->height) +
                   " is outside 1.." + std::to_string(kMaxImageSide));
  }
  if (m->projection > 1 || m->sampler > 1 || m->shading > 2) return d->Fail("cell: projection, sampler or shading out of range");
  uint32_t n;
  if (!DecodeCutaways(d, &m->cutaways, "cell.cutaways")) return false;
  if (!d->Count(&n, kMaxTfPoints, 16, "cell.opacity")) return false;
  if (n == 0) return d->Fail("cell.opacity: a transfer function needs at least one point");
  m->opacity.resize(n);
  for (auto& o : m->opacity) {
    if (!(d->F64(&o.value, "cell.opacity.value") && d->F64(&o.alpha, "cell.opacity.alpha"))) return false;
  }
  if (!d->Count(&n, kMaxTfPoints, 32, "cell.color")) return false;
  m->color.resize(n);
  for (auto& c : m->color) {
    if (!(d->F64(&c.value, "cell.color") && d->F64(&c.r, "cell.color") && d->F64(&c.g, "cell.color") &&
          d->F64(&c.b, "cell.color"))) {
      return false;
    }
  }
  if (!d->U32(&m->scalar_type, "cell.scalar_type")) return false;
  if (m->scalar_type > 3) return d->Fail("cell.scalar_type: " + std::to_string(m->scalar_type) + " is not 0..3");
  for (int64_t& v : m->dims) {
    if (!d->I64(&v, "cell.dims")) return false;
    if (v < 1 || v > (int64_t{1} << 20)) return d->Fail("cell.dims: " + std::to_string(v) + " is outside 1..2^20");
  }
  for (double& v : m->spacing) {
    if (!d->F64(&v, "cell.spacing")) return false;
    if (!(v > 0)) return d->Fail("cell.spacing: must be positive");
  }
  if (!(d->I32(&m->x, "cell.rect") && d->I32(&m->y, "cell.rect") && d->I32(&m->w, "cell.rect") &&
        d->I32(&m->h, "cell.rect"))) {
    return false;
  }
  if (m->w < 1 || m->h < 1 || m->x < 0 || m->y < 0 || int64_t{m->x} + m->w > int64_t{m->width} ||
      int64_t{m->y} + m->h > int64_t{m->height}) {
    return d->Fail("cell.rect: " + std::to_string(m->w) + "x" + std::to_string(m->h) + "+" + std::to_string(m->x) +
                   "+" + std::to_string(m->y) + " is not inside the " + std::to_string(m->width) + "x" +
                   std::to_string(m->height) + " image");
  }
  if (!d->I64(&m->z0, "cell.z0")) return false;
  if (!d->Count(&n, kMaxSlices, 32, "cell.slices")) return false;
  if (m->z0 < 0 || m->z0 + n > m->dims[2]) return d->Fail("cell.z0/slices: slices run past the volume's depth");
  m->slices.resize(n);
  uint64_t voxels = 0;
  for (auto& s : m->slices) {
    if (!(d->I64(&s.x0, "cell.slices") && d->I64(&s.y0, "cell.slices") && d->I64(&s.x1, "cell.slices") &&
          d->I64(&s.y1, "cell.slices"))) {
      return false;
    }
    if (s.x0 < 0 || s.y0 < 0 || s.x1 > m->dims[0] || s.y1 > m->dims[1] || s.x1 < s.x0 || s.y1 < s.y0) {
      return d->Fail("cell.slices: rectangle " + std::to_string(s.x0) + "," + std::to_string(s.y0) + ".." +
                     std::to_string(s.x1) + "," + std::to_string(s.y1) + " is not inside the slice");
    }
    voxels += static_cast<uint64_t>(s.x1 - s.x0) * static_cast<uint64_t>(s.y1 - s.y0);
  }
  if (!(d->U32(&m->codec, "cell.codec") && CheckCodec(d, m->codec, "cell.codec") &&
        d->U64(&m->raw_size, "cell.raw_size"))) {
    return false;
  }
  const uint64_t vsize = ScalarBytes(m->scalar_type);
  if (m->raw_size != voxels * vsize || m->raw_size > kMaxCellVoxelBytes) {
    return d->Fail("cell.raw_size: " + std::to_string(m->raw_size) + " bytes, the slices hold " +
                   std::to_string(voxels * vsize));
  }
  if (!d->Opaque(&m->data, kMaxCellVoxelBytes, "cell.data")) return false;
  m->mode = 0;
  m->blocks.clear();
  m->runs.clear();
  if (version >= 2) {
    if (!d->U32(&m->mode, "cell.mode")) return false;
    if (m->mode > 3) {
      return d->Fail("cell.mode: " + std::to_string(m->mode) +
                     " is not 0 (footprint), 1 (blocks), 2 (blocks and a file) or 3 (a file's blocks by place)");
    }
    if (m->mode == 3 && version < 4) {
      return d->Fail("cell.mode 3 (a file's blocks by place) needs protocol version 4; this connection speaks " +
                     std::to_string(version));
    }
    if (m->mode != 0) {
      if (!m->slices.empty() || m->raw_size != 0) return d->Fail("cell.mode " + std::to_string(m->mode) + ": slices and data must be empty");
      if (!(m->mode == 3 ? DecodeRuns(d, m) : DecodeBlocks(d, m))) return false;
    }
    if (m->mode == 2 || m->mode == 3) {
      if (!DecodeSource(d, m->dims, m->scalar_type, "cell.source", &m->source)) return false;
    }
  }
  m->views.clear();
  if (version >= 3) {
    // Each view costs at least its count on the wire: Count bounds the list by what was sent.
    if (!d->Count(&n, kMaxCellViews, 4, "cell.views")) return false;
    if (n == 1) return d->Fail("cell.views: one view travels as cutaways, not as views");
    m->views.resize(n);
    for (auto& view : m->views) {
      if (!DecodeCutaways(d, &view, "cell.views.cutaways")) return false;
    }
  }
  return d->End("cell request");
}

std::vector<uint8_t> EncodeCacheQuery(const CacheQuery& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kCacheQuery, request_id);
  e.U32(m.block_side);
  e.U32(static_cast<uint32_t>(m.hashes.size()));
  for (const auto& h : m.hashes) e.FixedOpaque(h.data(), h.size());
  return e.Take();
}

bool DecodeCacheQuery(Decoder* d, CacheQuery* m) {
  if (!d->U32(&m->block_side, "cache_query.block_side") || !CheckBlockSide(d, m->block_side, "cache_query.block_side")) {
    return false;
  }
  uint32_t n;
  if (!d->Count(&n, kMaxBlocks, kHashSize, "cache_query.hashes")) return false;
  m->hashes.resize(n);
  for (auto& h : m->hashes) {
    if (!d->FixedOpaque(h.data(), h.size(), "cache_query.hashes")) return false;
  }
  return d->End("cache query");
}

std::vector<uint8_t> EncodeSourceQuery(const SourceQuery& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kSourceQuery, request_id);
  e.U32(m.block_side), e.U32(m.scalar_type);
  for (int64_t v : m.dims) e.I64(v);
  for (double v : m.spacing) e.F64(v);
  EncodeSource(&e, m.source);
  e.U32(static_cast<uint32_t>(m.hashes.size()));
  for (const auto& h : m.hashes) e.FixedOpaque(h.data(), h.size());
  return e.Take();
}

bool DecodeSourceQuery(Decoder* d, SourceQuery* m) {
  if (!d->U32(&m->block_side, "source_query.block_side") || !CheckBlockSide(d, m->block_side, "source_query.block_side")) {
    return false;
  }
  if (!d->U32(&m->scalar_type, "source_query.scalar_type")) return false;
  if (m->scalar_type > 3) return d->Fail("source_query.scalar_type: " + std::to_string(m->scalar_type) + " is not 0..3");
  for (int64_t& v : m->dims) {
    if (!d->I64(&v, "source_query.dims")) return false;
    if (v < 1 || v > (int64_t{1} << 20)) return d->Fail("source_query.dims: " + std::to_string(v) + " is outside 1..2^20");
  }
  for (double& v : m->spacing) {
    if (!d->F64(&v, "source_query.spacing")) return false;
    if (!(v > 0)) return d->Fail("source_query.spacing: must be positive");
  }
  if (!DecodeSource(d, m->dims, m->scalar_type, "source_query.source", &m->source)) return false;
  uint64_t blocks = 1;
  for (int a = 0; a < 3; ++a) blocks *= static_cast<uint64_t>((m->dims[a] + m->block_side - 1) / m->block_side);
  uint32_t n;
  if (!d->Count(&n, kMaxBlocks, kHashSize, "source_query.hashes")) return false;
  if (n != blocks) {
    return d->Fail("source_query.hashes: " + std::to_string(n) + " hashes for a volume of " + std::to_string(blocks) + " blocks");
  }
  m->hashes.resize(n);
  for (auto& h : m->hashes) {
    if (!d->FixedOpaque(h.data(), h.size(), "source_query.hashes")) return false;
  }
  return d->End("source query");
}

std::vector<uint8_t> EncodeCacheState(const CacheState& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kCacheState, request_id);
  e.U64(m.capacity), e.U64(m.used);
  e.Opaque(m.held.data(), m.held.size());
  return e.Take();
}

bool DecodeCacheState(Decoder* d, CacheState* m) {
  if (!(d->U64(&m->capacity, "cache_state.capacity") && d->U64(&m->used, "cache_state.used") &&
        d->Opaque(&m->held, kMaxBlocks, "cache_state.held"))) {
    return false;
  }
  for (uint8_t b : m->held) {
    if (b > 1) return d->Fail("cache_state.held: " + std::to_string(b) + " is not 0 or 1");
  }
  return d->End("cache state");
}

namespace {

// The bits of "nothing hit" (3.0e38f, volume/render.h's kNoDepth).
constexpr uint32_t kNoDepthBits = std::bit_cast<uint32_t>(3.0e38f);
static_assert(kNoDepthBits == 0x7f61b1e6u);

std::vector<uint8_t> DepthBytes(const std::vector<float>& depth) {
  std::vector<uint8_t> out(depth.size() * 4);
  for (size_t i = 0; i < depth.size(); ++i) {
    uint32_t bits;
    std::memcpy(&bits, &depth[i], 4);
    bits ^= kNoDepthBits;
    for (int b = 0; b < 4; ++b) out[4 * i + b] = static_cast<uint8_t>(bits >> (24 - 8 * b));
  }
  return out;
}

void DepthFromBytes(const std::vector<uint8_t>& in, std::vector<float>* depth) {
  depth->resize(in.size() / 4);
  for (size_t i = 0; i < depth->size(); ++i) {
    uint32_t bits = 0;
    for (int b = 0; b < 4; ++b) bits = (bits << 8) | in[4 * i + b];
    bits ^= kNoDepthBits;
    std::memcpy(&(*depth)[i], &bits, 4);
  }
}

}  // namespace

std::vector<uint8_t> EncodeCellResult(const CellResult& m, uint32_t request_id, uint32_t version) {
  Encoder e = Start(MsgType::kCellResult, request_id);
  e.I32(m.x), e.I32(m.y), e.I32(m.w), e.I32(m.h);
  if (version >= 2) {
    const Codec codec = static_cast<Codec>(m.codec);
    e.U32(m.codec);
    const auto rgba = Encode(codec, m.rgba.data(), m.rgba.size(), 1);
    e.Opaque(rgba.data(), rgba.size());
    const auto raw = DepthBytes(m.depth);
    const auto depth = Encode(codec, raw.data(), raw.size(), 4);
    e.Opaque(depth.data(), depth.size());
  } else {
    e.Opaque(m.rgba.data(), m.rgba.size());
    e.U32(static_cast<uint32_t>(m.depth.size()));
    for (float f : m.depth) e.F32(f);
  }
  e.U64(m.rays), e.U64(m.samples), e.U64(m.skipped), e.U64(m.terminated);
  e.F64(m.seconds);
  if (version >= 3) {
    const Codec codec = static_cast<Codec>(m.codec);
    e.U32(static_cast<uint32_t>(m.more.size()));
    for (const auto& v : m.more) {
      const auto rgba = Encode(codec, v.rgba.data(), v.rgba.size(), 1);
      e.Opaque(rgba.data(), rgba.size());
      const auto raw = DepthBytes(v.depth);
      const auto depth = Encode(codec, raw.data(), raw.size(), 4);
      e.Opaque(depth.data(), depth.size());
      e.U64(v.rays), e.U64(v.samples), e.U64(v.skipped), e.U64(v.terminated);
    }
    e.U64(m.evaluated), e.U64(m.wanted), e.U64(m.shared);
  }
  std::vector<uint8_t> body = e.Take();
  StampVersion(&body, version);
  return body;
}

bool DecodeCellResult(Decoder* d, CellResult* m, uint32_t version) {
  if (!(d->I32(&m->x, "result.rect") && d->I32(&m->y, "result.rect") && d->I32(&m->w, "result.rect") &&
        d->I32(&m->h, "result.rect"))) {
    return false;
  }
  if (m->w < 1 || m->h < 1 || m->w > static_cast<int32_t>(kMaxImageSide) || m->h > static_cast<int32_t>(kMaxImageSide)) {
    return d->Fail("result.rect: size out of range");
  }
  const size_t pixels = static_cast<size_t>(m->w) * static_cast<size_t>(m->h);
  // Version 2 and up: one view's colour and depth, coded with the result's codec.
  auto coded_pixels = [&](std::vector<uint8_t>* rgba_out, std::vector<float>* depth_out) {
    const Codec codec = static_cast<Codec>(m->codec);
    // Coded sizes: rle0 at worst doubles, zstd's bound is a little above the input.
    const size_t bound = 2 * pixels * 4 + 1024;
    std::vector<uint8_t> coded;
    if (!d->Opaque(&coded, bound, "result.rgba")) return false;
    auto rgba = Decode(codec, coded.data(), coded.size(), pixels * 4, 1);
    if (!rgba.ok()) return d->Fail("result.rgba: " + rgba.status().message());
    *rgba_out = std::move(rgba.value());
    if (!d->Opaque(&coded, bound, "result.depth")) return false;
    auto depth = Decode(codec, coded.data(), coded.size(), pixels * 4, 4);
    if (!depth.ok()) return d->Fail("result.depth: " + depth.status().message());
    DepthFromBytes(depth.value(), depth_out);
    return true;
  };
  if (version >= 2) {
    if (!d->U32(&m->codec, "result.codec") || !CheckCodec(d, m->codec, "result.codec")) return false;
    if (!coded_pixels(&m->rgba, &m->depth)) return false;
  } else {
    if (!d->Opaque(&m->rgba, pixels * 4, "result.rgba")) return false;
    if (m->rgba.size() != pixels * 4) return d->Fail("result.rgba: " + std::to_string(m->rgba.size()) + " bytes for " + std::to_string(pixels) + " pixels");
    uint32_t n;
    if (!d->Count(&n, static_cast<uint32_t>(pixels), 4, "result.depth")) return false;
    if (n != pixels) return d->Fail("result.depth: " + std::to_string(n) + " values for " + std::to_string(pixels) + " pixels");
    m->depth.resize(n);
    for (float& f : m->depth) {
      if (!d->F32(&f, "result.depth")) return false;
    }
  }
  if (!(d->U64(&m->rays, "result.stats") && d->U64(&m->samples, "result.stats") && d->U64(&m->skipped, "result.stats") &&
        d->U64(&m->terminated, "result.stats") && d->F64(&m->seconds, "result.stats"))) {
    return false;
  }
  m->more.clear();
  m->evaluated = m->wanted = m->shared = 0;
  if (version >= 3) {
    uint32_t n;
    // A view's pixels cost at least their two lengths and its counts on the wire.
    if (!d->Count(&n, kMaxCellViews - 1, 8 + 32, "result.views")) return false;
    m->more.resize(n);
    for (auto& v : m->more) {
      if (!coded_pixels(&v.rgba, &v.depth)) return false;
      if (!(d->U64(&v.rays, "result.views.stats") && d->U64(&v.samples, "result.views.stats") &&
            d->U64(&v.skipped, "result.views.stats") && d->U64(&v.terminated, "result.views.stats"))) {
        return false;
      }
    }
    if (!(d->U64(&m->evaluated, "result.shared") && d->U64(&m->wanted, "result.shared") &&
          d->U64(&m->shared, "result.shared"))) {
      return false;
    }
  }
  return d->End("cell result");
}

// ---- Authentication ---------------------------------------------------------------------------------

std::vector<uint8_t> EncodeAuthBegin(const AuthBegin& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kAuthBegin, request_id);
  e.FixedOpaque(m.nonce.data(), m.nonce.size());
  return e.Take();
}
bool DecodeAuthBegin(Decoder* d, AuthBegin* m) {
  return d->FixedOpaque(m->nonce.data(), m->nonce.size(), "auth_begin.nonce") && d->End("auth begin");
}

std::vector<uint8_t> EncodeAuthChallenge(const AuthChallenge& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kAuthChallenge, request_id);
  e.FixedOpaque(m.nonce.data(), m.nonce.size());
  e.FixedOpaque(m.proof.data(), m.proof.size());
  return e.Take();
}
bool DecodeAuthChallenge(Decoder* d, AuthChallenge* m) {
  return d->FixedOpaque(m->nonce.data(), m->nonce.size(), "auth_challenge.nonce") &&
         d->FixedOpaque(m->proof.data(), m->proof.size(), "auth_challenge.proof") && d->End("auth challenge");
}

std::vector<uint8_t> EncodeAuthResponse(const AuthResponse& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kAuthResponse, request_id);
  e.FixedOpaque(m.mac.data(), m.mac.size());
  return e.Take();
}
bool DecodeAuthResponse(Decoder* d, AuthResponse* m) {
  return d->FixedOpaque(m->mac.data(), m->mac.size(), "auth_response.mac") && d->End("auth response");
}

std::vector<uint8_t> EncodeOk(const Ok& m, uint32_t request_id, MsgType type) {
  Encoder e = Start(type, request_id);
  e.String(m.text.size() > kMaxErrorText ? m.text.substr(0, kMaxErrorText) : m.text);
  return e.Take();
}
bool DecodeOk(Decoder* d, Ok* m) { return d->String(&m->text, kMaxErrorText, "ok.text") && d->End("ok"); }

// ---- The kernel -------------------------------------------------------------------------------------

namespace {

void EncodeService(const WireService& s, Encoder* e) {
  e->String(s.service), e->String(s.host);
  e->U32(s.port), e->U32(s.pid), e->U32(s.load), e->U32(s.cpus);
  e->U64(s.since);
  e->String(s.user), e->String(s.kernel);
}

bool DecodeService(Decoder* d, WireService* s) {
  if (!(d->String(&s->service, kMaxRoleLength, "service.service") && d->String(&s->host, kMaxNameLength, "service.host") &&
        d->U32(&s->port, "service.port") && d->U32(&s->pid, "service.pid") && d->U32(&s->load, "service.load") &&
        d->U32(&s->cpus, "service.cpus") && d->U64(&s->since, "service.since") &&
        d->String(&s->user, kMaxNameLength, "service.user") && d->String(&s->kernel, kMaxNameLength, "service.kernel"))) {
    return false;
  }
  if (s->port > 65535) return d->Fail("service.port: " + std::to_string(s->port) + " is not a TCP port");
  if (s->service.empty()) return d->Fail("service.service: empty");
  return true;
}

void EncodeServices(const std::vector<WireService>& v, Encoder* e) {
  e->U32(static_cast<uint32_t>(v.size()));
  for (const auto& s : v) EncodeService(s, e);
}

bool DecodeServices(Decoder* d, std::vector<WireService>* v, const char* field) {
  uint32_t n;
  // The smallest entry: 4 empty strings (4 bytes each) + 4 u32 + u64 + ... = 44 bytes.
  if (!d->Count(&n, kMaxEntries, 44, field)) return false;
  v->resize(n);
  for (auto& s : *v) {
    if (!DecodeService(d, &s)) return false;
  }
  return true;
}

}  // namespace

std::vector<uint8_t> EncodeRegister(const Register& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kRegister, request_id);
  EncodeService(m.entry, &e);
  return e.Take();
}
bool DecodeRegister(Decoder* d, Register* m) { return DecodeService(d, &m->entry) && d->End("register"); }

std::vector<uint8_t> EncodeLoad(const Load& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kLoad, request_id);
  e.U32(m.load);
  return e.Take();
}
bool DecodeLoad(Decoder* d, Load* m) { return d->U32(&m->load, "load.load") && d->End("load"); }

std::vector<uint8_t> EncodeList(uint32_t request_id) { return Start(MsgType::kList, request_id).Take(); }
bool DecodeList(Decoder* d) { return d->End("list"); }

std::vector<uint8_t> EncodeDirectory(const Directory& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kDirectory, request_id);
  e.String(m.kernel);
  e.U32(m.cpus);
  EncodeServices(m.entries, &e);
  e.U32(static_cast<uint32_t>(m.peers.size()));
  for (const auto& p : m.peers) e.String(p);
  return e.Take();
}
bool DecodeDirectory(Decoder* d, Directory* m) {
  if (!(d->String(&m->kernel, kMaxNameLength, "directory.kernel") && d->U32(&m->cpus, "directory.cpus") &&
        DecodeServices(d, &m->entries, "directory.entries"))) {
    return false;
  }
  uint32_t n;
  if (!d->Count(&n, kMaxPeers, 4, "directory.peers")) return false;
  m->peers.resize(n);
  for (auto& p : m->peers) {
    if (!d->String(&p, kMaxNameLength, "directory.peers")) return false;
  }
  return d->End("directory");
}

std::vector<uint8_t> EncodeSpawn(const Spawn& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kSpawn, request_id);
  e.String(m.role);
  e.U32(m.count);
  e.String(m.host);
  return e.Take();
}
bool DecodeSpawn(Decoder* d, Spawn* m) {
  if (!(d->String(&m->role, kMaxRoleLength, "spawn.role") && d->U32(&m->count, "spawn.count") &&
        d->String(&m->host, kMaxNameLength, "spawn.host"))) {
    return false;
  }
  if (m->count < 1 || m->count > kMaxSpawn) {
    return d->Fail("spawn.count: " + std::to_string(m->count) + " is outside 1.." + std::to_string(kMaxSpawn));
  }
  return d->End("spawn");
}

std::vector<uint8_t> EncodeSpawnReply(const SpawnReply& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kSpawnReply, request_id);
  EncodeServices(m.entries, &e);
  return e.Take();
}
bool DecodeSpawnReply(Decoder* d, SpawnReply* m) {
  return DecodeServices(d, &m->entries, "spawn_reply.entries") && d->End("spawn reply");
}

std::vector<uint8_t> EncodeBroker(const Broker& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kBroker, request_id);
  e.String(m.role);
  e.U32(m.count);
  return e.Take();
}
bool DecodeBroker(Decoder* d, Broker* m) {
  if (!(d->String(&m->role, kMaxRoleLength, "broker.role") && d->U32(&m->count, "broker.count"))) return false;
  if (m->count < 1 || m->count > kMaxSpawn) {
    return d->Fail("broker.count: " + std::to_string(m->count) + " is outside 1.." + std::to_string(kMaxSpawn));
  }
  return d->End("broker");
}

std::vector<uint8_t> EncodeHeartbeat(const Heartbeat& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kHeartbeat, request_id);
  e.U32(m.cpus), e.U32(m.load);
  return e.Take();
}
bool DecodeHeartbeat(Decoder* d, Heartbeat* m) {
  return d->U32(&m->cpus, "heartbeat.cpus") && d->U32(&m->load, "heartbeat.load") && d->End("heartbeat");
}

std::vector<uint8_t> EncodeSessionRequest(const SessionRequest& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kSessionRequest, request_id);
  e.String(m.op), e.String(m.a), e.String(m.b), e.String(m.c);
  return e.Take();
}
bool DecodeSessionRequest(Decoder* d, SessionRequest* m) {
  return d->String(&m->op, kMaxRoleLength, "session_request.op") && d->String(&m->a, kMaxSessionField, "session_request.a") &&
         d->String(&m->b, kMaxSessionField, "session_request.b") && d->String(&m->c, kMaxSessionField, "session_request.c") &&
         d->End("session request");
}

std::vector<uint8_t> EncodeSessionEvent(const SessionEvent& m, uint32_t request_id) {
  Encoder e = Start(MsgType::kSessionEvent, request_id);
  e.U64(m.seq);
  e.String(m.kind), e.String(m.user), e.String(m.a), e.String(m.b), e.String(m.c);
  return e.Take();
}
bool DecodeSessionEvent(Decoder* d, SessionEvent* m) {
  return d->U64(&m->seq, "session_event.seq") && d->String(&m->kind, kMaxRoleLength, "session_event.kind") &&
         d->String(&m->user, kMaxNameLength, "session_event.user") && d->String(&m->a, kMaxSessionField, "session_event.a") &&
         d->String(&m->b, kMaxSessionField, "session_event.b") && d->String(&m->c, kMaxSessionField, "session_event.c") &&
         d->End("session event");
}

uint32_t NegotiateVersion(uint32_t a_min, uint32_t a_max, uint32_t b_min, uint32_t b_max) {
  const uint32_t hi = std::min(a_max, b_max), lo = std::max(a_min, b_min);
  return hi >= lo ? hi : 0;
}

}  // namespace shastra::xdr
