// libFuzzer target: a byte stream as a peer would send it, through the record reader and every
// message decoder (make fuzz; FUZZ_SECONDS bounds the run). It must never crash, hang, leak or
// read out of bounds; the seed corpus (written by `frame_fuzz --write-seeds DIR`) holds one valid
// message of each type.
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

#include "xdr/codec.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

using namespace shastra::xdr;

namespace {

// What decodes must encode back to the same bytes: the decoders accept only the canonical form
// (zero padding, booleans 0 or 1, no trailing bytes). Anything else is a bug to stop on.
void Same(std::vector<uint8_t> again, const std::vector<uint8_t>& body, uint32_t version) {
  StampVersion(&again, version);
  if (again != body) __builtin_trap();
}

void DecodeBody(const std::vector<uint8_t>& body) {
  Decoder d(body.data(), body.size());
  Header h;
  if (!DecodeHeader(&d, &h)) return;
  switch (static_cast<MsgType>(h.type)) {
    case MsgType::kHello: {
      Hello m;
      if (DecodeHello(&d, &m)) Same(EncodeHello(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kError: {
      Error m;
      if (DecodeError(&d, &m)) Same(EncodeError(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kCellRequest: {
      // The header's version picks the layout (1: no mode field), as a server would after HELLO.
      CellRequest m;
      if (DecodeCellRequest(&d, &m, h.version == 1 ? 1 : 2)) {
        const int vs = m.scalar_type == 0 ? 1 : m.scalar_type == 3 ? 4 : 2;
        (void)Decode(static_cast<Codec>(m.codec), m.data.data(), m.data.size(), m.raw_size, vs);
        for (const auto& b : m.blocks) {
          if (b.has_data) (void)Decode(static_cast<Codec>(m.codec), b.data.data(), b.data.size(), b.raw_size, vs);
        }
        Same(EncodeCellRequest(m, h.request_id, h.version == 1 ? 1 : 2), body, h.version);
      }
      break;
    }
    case MsgType::kCacheQuery: {
      CacheQuery m;
      if (DecodeCacheQuery(&d, &m)) Same(EncodeCacheQuery(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kSourceQuery: {
      SourceQuery m;
      if (DecodeSourceQuery(&d, &m)) Same(EncodeSourceQuery(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kCacheState: {
      CacheState m;
      if (DecodeCacheState(&d, &m)) Same(EncodeCacheState(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kAuthBegin: {
      AuthBegin m;
      if (DecodeAuthBegin(&d, &m)) Same(EncodeAuthBegin(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kAuthChallenge: {
      AuthChallenge m;
      if (DecodeAuthChallenge(&d, &m)) Same(EncodeAuthChallenge(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kAuthResponse: {
      AuthResponse m;
      if (DecodeAuthResponse(&d, &m)) Same(EncodeAuthResponse(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kAuthOk:
    case MsgType::kOk: {
      Ok m;
      if (DecodeOk(&d, &m)) Same(EncodeOk(m, h.request_id, static_cast<MsgType>(h.type)), body, h.version);
      break;
    }
    case MsgType::kRegister: {
      Register m;
      if (DecodeRegister(&d, &m)) Same(EncodeRegister(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kLoad: {
      Load m;
      if (DecodeLoad(&d, &m)) Same(EncodeLoad(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kList:
      (void)DecodeList(&d);
      break;
    case MsgType::kDirectory: {
      Directory m;
      if (DecodeDirectory(&d, &m)) Same(EncodeDirectory(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kSpawn: {
      Spawn m;
      if (DecodeSpawn(&d, &m)) Same(EncodeSpawn(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kSpawnReply: {
      SpawnReply m;
      if (DecodeSpawnReply(&d, &m)) Same(EncodeSpawnReply(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kBroker: {
      Broker m;
      if (DecodeBroker(&d, &m)) Same(EncodeBroker(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kHeartbeat: {
      Heartbeat m;
      if (DecodeHeartbeat(&d, &m)) Same(EncodeHeartbeat(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kSessionRequest: {
      SessionRequest m;
      if (DecodeSessionRequest(&d, &m)) Same(EncodeSessionRequest(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kSessionEvent: {
      SessionEvent m;
      if (DecodeSessionEvent(&d, &m)) Same(EncodeSessionEvent(m, h.request_id), body, h.version);
      break;
    }
    case MsgType::kCellResult: {
      CellResult m;
      if (DecodeCellResult(&d, &m, h.version == 1 ? 1 : 2)) {
        // Version 2 codes the pixels again, which need not give the sender's bytes; version 1 must.
        auto again = EncodeCellResult(m, h.request_id, h.version == 1 ? 1 : 2);
        if (h.version == 1) Same(std::move(again), body, h.version);
      }
      break;
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  RecordReader reader(1 << 20);
  size_t used = 0;
  while (used < size && reader.status().ok()) {
    used += reader.Feed(data + used, size - used);
    if (reader.has_record()) DecodeBody(reader.TakeRecord());
  }
  return 0;
}

// `frame_fuzz --write-seeds DIR` writes the seed corpus (libFuzzer ignores our flag otherwise).
extern "C" int LLVMFuzzerInitialize(int* argc, char*** argv) {
  for (int i = 1; i + 1 < *argc; ++i) {
    if (std::strcmp((*argv)[i], "--write-seeds") != 0) continue;
    const std::string dir = (*argv)[i + 1];
    auto write = [&](const char* name, const std::vector<uint8_t>& body) {
      const auto rec = FrameRecord(body);
      FILE* f = std::fopen((dir + "/" + name).c_str(), "wb");
      if (!f) return;
      std::fwrite(rec.data(), 1, rec.size(), f);
      std::fclose(f);
    };
    write("hello", EncodeHello({1, 1, "client", "seed"}, 1));
    write("error", EncodeError({5, "malformed"}, 2));
    CellRequest req;
    req.width = req.height = 8;
    req.opacity = {{0, 0}, {100, 1}};
    req.color = {{0, 1, 1, 1}};
    req.dims[0] = req.dims[1] = req.dims[2] = 4;
    req.w = req.h = 8;
    req.slices = {{0, 0, 4, 4}, {0, 0, 4, 4}};
    std::vector<uint8_t> voxels(32, 0);
    voxels[3] = 7;
    req.scalar_type = 0;
    req.codec = 1;
    req.raw_size = voxels.size();
    req.data = Encode(Codec::kRle0, voxels.data(), voxels.size(), 1);
    write("cell_request_v1", EncodeCellRequest(req, 3, 1));
    write("cell_request", EncodeCellRequest(req, 3));
    CellRequest blocks = req;
    blocks.slices.clear();
    blocks.raw_size = 0;
    blocks.data.clear();
    blocks.mode = 1;
    blocks.box[3] = blocks.box[4] = blocks.box[5] = 4;
    blocks.block_side = 4;
    WireBlock with;
    with.hash[0] = 1;
    with.has_data = 1;
    with.raw_size = 64;
    with.data = Encode(Codec::kRle0, std::vector<uint8_t>(64, 3).data(), 64, 1);
    WireBlock without;
    without.bx = 0;
    without.hash[0] = 2;
    blocks.blocks = {with, without};
    write("cell_request_blocks", EncodeCellRequest(blocks, 4));
    CacheQuery q;
    q.block_side = 32;
    q.hashes.resize(3);
    q.hashes[1][5] = 9;
    write("cache_query", EncodeCacheQuery(q, 5));
    SourceQuery sq;
    sq.block_side = 32;
    sq.scalar_type = 1;
    sq.dims[0] = 40, sq.dims[1] = 20, sq.dims[2] = 10;
    sq.source = {"/data/head.nrrd", 40 * 20 * 10 * 2 + 300, 300, 0};
    sq.hashes.resize(2);
    write("source_query", EncodeSourceQuery(sq, 6));
    CellRequest by_file = blocks;
    by_file.mode = 2;
    by_file.blocks[0] = without;
    by_file.blocks[1].has_data = 2, by_file.blocks[1].raw_size = 0, by_file.blocks[1].data.clear();
    by_file.source = {"/data/head.nrrd", 1 << 20, 352, 1};
    write("cell_request_by_file", EncodeCellRequest(by_file, 7));
    write("cache_state", EncodeCacheState({1 << 20, 4096, {1, 0, 1}}, 5));
    Digest nonce{};
    nonce[7] = 7;
    write("auth_begin", EncodeAuthBegin({nonce}, 0));
    write("auth_challenge", EncodeAuthChallenge({nonce, nonce}, 0));
    write("auth_response", EncodeAuthResponse({nonce}, 0));
    write("auth_ok", EncodeOk({"authenticated"}, 0, MsgType::kAuthOk));
    WireService svc;
    svc.service = "renderd", svc.host = "127.0.0.1", svc.port = 7300, svc.pid = 9, svc.kernel = "127.0.0.1:7207";
    write("register", EncodeRegister({svc}, 1));
    write("load", EncodeLoad({2}, 0));
    write("list", EncodeList(3));
    write("directory", EncodeDirectory({"127.0.0.1:7207", 2, {svc, svc}, {"127.0.0.1:7208"}}, 3));
    write("spawn", EncodeSpawn({"renderd", 2, "127.0.0.1:7208"}, 4));
    write("spawn_reply", EncodeSpawnReply({{svc}}, 4));
    write("broker", EncodeBroker({"renderd", 3}, 5));
    write("heartbeat", EncodeHeartbeat({2, 1}, 0));
    write("ok", EncodeOk({"registered"}, 1));
    CellResult res;
    res.w = res.h = 2;
    res.rgba.assign(16, 9);
    res.depth.assign(4, 1.5f);
    write("session_request", EncodeSessionRequest({"set", "view", "30 20", ""}, 4));
    write("session_event", EncodeSessionEvent({7, "action", "ana", "set", "view", "30 20"}, 5));
    write("cell_result_v1", EncodeCellResult(res, 3, 1));
    res.codec = 1;
    write("cell_result", EncodeCellResult(res, 3));
    std::printf("wrote seeds to %s\n", dir.c_str());
    std::exit(0);
  }
  return 0;
}
