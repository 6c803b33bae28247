// The SHASTRA layer's codec: XDR primitives, record marking, messages, payload codecs.
#include <catch2/catch.hpp>
#include <rpc/xdr.h>

#include <cstring>
#include <random>

#include "xdr/codec.h"
#include "xdr/conn.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra::xdr {
namespace {

TEST_CASE("XdrEncoder writes big-endian XDR that the Decoder reads back", "[xdr]") {
  Encoder e;
  e.U32(0x01020304);
  e.I32(-5);
  e.U64(0x1122334455667788ull);
  e.I64(-1234567890123ll);
  e.F32(1.5f);
  e.F64(-2.25);
  e.Bool(true);
  e.String("abc");
  const uint8_t blob[5] = {1, 2, 3, 4, 5};
  e.Opaque(blob, 5);
  const auto& b = e.bytes();
  // RFC 4506: u32 big-endian; strings padded to 4 bytes with zeros.
  CHECK(b[0] == 1);
  CHECK(b[3] == 4);
  CHECK(b.size() == 4 + 4 + 8 + 8 + 4 + 8 + 4 + (4 + 4) + (4 + 8));
  Decoder d(b.data(), b.size());
  uint32_t u;
  int32_t i;
  uint64_t u64;
  int64_t i64;
  float f;
  double g;
  bool t;
  std::string s;
  std::vector<uint8_t> o;
  REQUIRE(d.U32(&u, "u"));
  REQUIRE(d.I32(&i, "i"));
  REQUIRE(d.U64(&u64, "u64"));
  REQUIRE(d.I64(&i64, "i64"));
  REQUIRE(d.F32(&f, "f"));
  REQUIRE(d.F64(&g, "g"));
  REQUIRE(d.Bool(&t, "t"));
  REQUIRE(d.String(&s, 10, "s"));
  REQUIRE(d.Opaque(&o, 10, "o"));
  CHECK(d.End("test"));
  CHECK(u == 0x01020304);
  CHECK(i == -5);
  CHECK(u64 == 0x1122334455667788ull);
  CHECK(i64 == -1234567890123ll);
  CHECK(f == 1.5f);
  CHECK(g == -2.25);
  CHECK(t);
  CHECK(s == "abc");
  CHECK(o == std::vector<uint8_t>(blob, blob + 5));
}

TEST_CASE("XdrEncoder's opaque bytes and padding are what libtirpc's xdr_opaque writes", "[xdr]") {
  // FixedOpaque appends the bytes itself (no zero-filled room first); the wire must not change.
  for (size_t n = 0; n <= 9; ++n) {
    std::vector<uint8_t> data(n);
    for (size_t k = 0; k < n; ++k) data[k] = static_cast<uint8_t>(0xA0 + k);
    Encoder e;
    e.U32(7);
    e.FixedOpaque(data.data(), n);
    e.Opaque(data.data(), n);
    std::vector<uint8_t> want(4 + 2 * ((n + 3) / 4 * 4) + 4, 0xEE);  // 0xEE: any byte not written shows
    XDR x;
    xdrmem_create(&x, reinterpret_cast<char*>(want.data()), static_cast<u_int>(want.size()), XDR_ENCODE);
    u_int seven = 7, len = static_cast<u_int>(n);
    REQUIRE(xdr_u_int(&x, &seven));
    REQUIRE(xdr_opaque(&x, reinterpret_cast<char*>(data.data()), len));
    REQUIRE(xdr_u_int(&x, &len));
    REQUIRE(xdr_opaque(&x, reinterpret_cast<char*>(data.data()), len));
    CHECK(xdr_getpos(&x) == want.size());
    xdr_destroy(&x);
    CHECK(e.bytes() == want);
  }
}

TEST_CASE("XdrDecoder names the field that is truncated, too long or left over", "[xdr]") {
  Encoder e;
  e.String("hello world");
  auto bytes = e.Take();
  {
    Decoder d(bytes.data(), bytes.size() - 3);
    std::string s;
    CHECK_FALSE(d.String(&s, 100, "greeting"));
    CHECK_THAT(d.status().message(), Catch::Contains("greeting") && Catch::Contains("remain"));
  }
  {
    Decoder d(bytes.data(), bytes.size());
    std::string s;
    CHECK_FALSE(d.String(&s, 5, "greeting"));
    CHECK_THAT(d.status().message(), Catch::Contains("greeting: length 11 exceeds 5"));
  }
  {
    Decoder d(bytes.data(), bytes.size());
    uint32_t n;
    CHECK(d.U32(&n, "n"));
    CHECK_FALSE(d.End("msg"));
    CHECK_THAT(d.status().message(), Catch::Contains("trailing bytes"));
  }
  {
    // A count larger than what the remaining bytes could hold fails before any allocation.
    Encoder c;
    c.U32(1000000);
    auto cb = c.Take();
    Decoder d(cb.data(), cb.size());
    uint32_t n;
    CHECK_FALSE(d.Count(&n, 2000000, 8, "cell.chunks"));
    CHECK_THAT(d.status().message(), Catch::Contains("cell.chunks") && Catch::Contains("does not fit"));
  }
  {
    // Non-zero padding is malformed.
    std::vector<uint8_t> bad = {0, 0, 0, 1, 'x', 1, 0, 0};
    Decoder d(bad.data(), bad.size());
    std::string s;
    CHECK_FALSE(d.String(&s, 10, "s"));
    CHECK_THAT(d.status().message(), Catch::Contains("padding"));
  }
}

TEST_CASE("RecordReader reassembles records fed byte by byte and in fragments", "[xdr]") {
  std::vector<uint8_t> body(1000);
  for (size_t i = 0; i < body.size(); ++i) body[i] = static_cast<uint8_t>(i * 7);
  auto rec = FrameRecord(body);
  CHECK(rec[0] == 0x80);  // last-fragment bit
  RecordReader r;
  for (uint8_t b : rec) {
    CHECK(r.Feed(&b, 1) == 1);
  }
  REQUIRE(r.has_record());
  CHECK(r.TakeRecord() == body);
  // Two fragments: 0x00000003 "abc", 0x80000002 "de".
  std::vector<uint8_t> frags = {0, 0, 0, 3, 'a', 'b', 'c', 0x80, 0, 0, 2, 'd', 'e'};
  RecordReader r2;
  CHECK(r2.Feed(frags.data(), frags.size()) == frags.size());
  REQUIRE(r2.has_record());
  auto got = r2.TakeRecord();
  CHECK(std::string(got.begin(), got.end()) == "abcde");
}

TEST_CASE("RecordReader rejects a length above the limit before allocating", "[xdr]") {
  RecordReader r(1024);
  const uint8_t mark[4] = {0xff, 0xff, 0xff, 0xff};  // 2 GiB fragment
  r.Feed(mark, 4);
  CHECK_FALSE(r.status().ok());
  CHECK(r.status().code() == Code::kTooLarge);
  CHECK_THAT(r.status().message(), Catch::Contains("exceeds the limit of 1024"));
}

TEST_CASE("Hello and Error round-trip and re-encode to the same bytes", "[xdr]") {
  Hello h;
  h.min_version = 1;
  h.max_version = 3;
  h.role = "renderd";
  h.name = "host:123";
  auto bytes = EncodeHello(h, 42);
  Decoder d(bytes.data(), bytes.size());
  Header hdr;
  REQUIRE(DecodeHeader(&d, &hdr));
  CHECK(hdr.type == static_cast<uint32_t>(MsgType::kHello));
  CHECK(hdr.request_id == 42);
  Hello back;
  REQUIRE(DecodeHello(&d, &back));
  CHECK(EncodeHello(back, 42) == bytes);
  // Every truncation fails cleanly.
  for (size_t n = 0; n < bytes.size(); ++n) {
    Decoder t(bytes.data(), n);
    Header th;
    Hello tm;
    CHECK_FALSE((DecodeHeader(&t, &th) && DecodeHello(&t, &tm)));
  }
  Error e{static_cast<uint32_t>(WireError::kVersion), "no common version"};
  auto eb = EncodeError(e, 7);
  Decoder ed(eb.data(), eb.size());
  Header eh;
  Error eback;
  REQUIRE(DecodeHeader(&ed, &eh));
  REQUIRE(DecodeError(&ed, &eback));
  CHECK(eback.text == e.text);
  CHECK(EncodeError(eback, 7) == eb);
}

TEST_CASE("CELL_RESULT at version 2 codes the pixels losslessly; version 1 sends them plain", "[xdr]") {
  CellResult r;
  r.x = 3, r.y = 4, r.w = 40, r.h = 30;
  r.rgba.assign(40 * 30 * 4, 0);
  r.depth.assign(40 * 30, 3.0e38f);  // nothing hit, except a small object
  for (int i = 500; i < 540; ++i) {
    r.rgba[4 * i] = static_cast<uint8_t>(i), r.rgba[4 * i + 3] = 255;
    r.depth[i] = 100.0f + 0.37f * static_cast<float>(i);
  }
  r.depth[541] = 0.0f;  // a real depth of zero stays distinct from "nothing hit"
  r.depth[542] = -0.0f;
  const size_t plain = EncodeCellResult(r, 1, 1).size();
  for (uint32_t codec : {0u, 1u, 2u}) {
    r.codec = codec;
    for (uint32_t version : {1u, 2u}) {
      const auto bytes = EncodeCellResult(r, 9, version);
      Decoder d(bytes.data(), bytes.size());
      Header h;
      REQUIRE(DecodeHeader(&d, &h));
      CHECK(h.version == version);
      CellResult back;
      REQUIRE(DecodeCellResult(&d, &back, version));
      CHECK(back.rgba == r.rgba);
      REQUIRE(back.depth.size() == r.depth.size());
      CHECK(std::memcmp(back.depth.data(), r.depth.data(), r.depth.size() * 4) == 0);  // bit for bit, -0 too
      if (version == 2 && codec != 0) CHECK(bytes.size() * 20 < plain);
      // Truncations and a damaged coded payload fail naming the field.
      for (size_t n = 0; n < bytes.size(); n += 97) {
        Decoder t(bytes.data(), n);
        Header th;
        CellResult tm;
        CHECK_FALSE((DecodeHeader(&t, &th) && DecodeCellResult(&t, &tm, version)));
      }
    }
  }
  r.codec = 1;
  auto bytes = EncodeCellResult(r, 9, 2);
  bytes[16 + 16 + 4 + 4] ^= 0xff;  // inside the coded RGBA, after rect, codec and its length
  Decoder d(bytes.data(), bytes.size());
  Header h;
  REQUIRE(DecodeHeader(&d, &h));
  CellResult back;
  CHECK_FALSE(DecodeCellResult(&d, &back, 2));
  CHECK_THAT(d.status().message(), Catch::Contains("result.rgba"));
}

// Decodes a body with `decode` after its header; returns the decoder's status message ("" if ok).
template <typename M, typename Dec>
std::string DecodeBody(const std::vector<uint8_t>& bytes, M* m, Dec decode) {
  Decoder d(bytes.data(), bytes.size());
  Header h;
  if (!DecodeHeader(&d, &h)) return d.status().message();
  return decode(&d, m) ? "" : d.status().message();
}

TEST_CASE("Version 3 carries several views in a CELL_REQUEST and their pixels in its CELL_RESULT", "[xdr][views]") {
  CellRequest q;
  q.width = 64, q.height = 48, q.w = 16, q.h = 16;
  q.opacity = {{0, 0}, {1, 1}};
  q.color = {{0, 1, 1, 1}};
  q.dims[0] = q.dims[1] = q.dims[2] = 8;
  q.views = {{}, {{1, {0, 0, 0, 4, 4, 4}}}, {{0, {0, 0, 1, 3}}, {1, {1, 1, 1, 2, 2, 2}}}};
  const auto bytes = EncodeCellRequest(q, 7, 3);
  CellRequest back;
  CHECK(DecodeBody(bytes, &back, [](Decoder* d, CellRequest* m) { return DecodeCellRequest(d, m, 3); }) == "");
  REQUIRE(back.views.size() == 3);
  CHECK(back.views[0].empty());
  CHECK(back.views[2].size() == 2);
  CHECK(back.views[2][1].v[5] == 2);
  // Version 2 has no views: the same request travels without them.
  CellRequest v2;
  CHECK(DecodeBody(EncodeCellRequest(q, 7, 2), &v2, [](Decoder* d, CellRequest* m) { return DecodeCellRequest(d, m, 2); }) == "");
  CHECK(v2.views.empty());
  // A cutaway kind that is neither plane nor box, in a view, is named.
  q.views[1][0].kind = 2;
  CHECK_THAT(DecodeBody(EncodeCellRequest(q, 7, 3), &back, [](Decoder* d, CellRequest* m) { return DecodeCellRequest(d, m, 3); }),
             Catch::Contains("cell.views.cutaways.kind"));
  // The result: view 0 in its own fields, the others after, coded alike.
  CellResult r;
  r.x = 0, r.y = 0, r.w = 4, r.h = 2;
  r.codec = 2;
  r.rgba.assign(32, 7);
  r.depth.assign(8, 1.5f);
  r.more.resize(2);
  for (size_t v = 0; v < 2; ++v) {
    r.more[v].rgba.assign(32, static_cast<uint8_t>(v + 1));
    r.more[v].depth.assign(8, 3.0e38f);
    r.more[v].samples = 10 + v;
  }
  r.evaluated = 5, r.wanted = 12, r.shared = 9;
  const auto rb = EncodeCellResult(r, 9, 3);
  CellResult rr;
  CHECK(DecodeBody(rb, &rr, [](Decoder* d, CellResult* m) { return DecodeCellResult(d, m, 3); }) == "");
  REQUIRE(rr.more.size() == 2);
  CHECK(rr.more[1].rgba == r.more[1].rgba);
  CHECK(rr.more[1].depth == r.more[1].depth);
  CHECK(rr.more[1].samples == 11);
  CHECK((rr.evaluated == 5 && rr.wanted == 12 && rr.shared == 9));
  for (size_t n = 0; n + 1 < rb.size(); n += 5) {
    const std::vector<uint8_t> cut(rb.begin(), rb.begin() + static_cast<std::ptrdiff_t>(n));
    CHECK(DecodeBody(cut, &rr, [](Decoder* d, CellResult* m) { return DecodeCellResult(d, m, 3); }) != "");
  }
  r.more.resize(kMaxCellViews);  // one more than a result can carry
  CHECK_THAT(DecodeBody(EncodeCellResult(r, 9, 3), &rr, [](Decoder* d, CellResult* m) { return DecodeCellResult(d, m, 3); }),
             Catch::Contains("result.views"));
}

TEST_CASE("CACHE_QUERY and CACHE_STATE round-trip, empty and full, and reject what does not fit", "[xdr]") {
  CacheQuery q;
  q.block_side = 32;
  for (int i = 0; i < 300; ++i) {
    BlockHash h{};
    h[0] = static_cast<uint8_t>(i), h[31] = static_cast<uint8_t>(i >> 8);
    q.hashes.push_back(h);
  }
  for (size_t n : {size_t{0}, size_t{1}, q.hashes.size()}) {
    CacheQuery sub{32, std::vector<BlockHash>(q.hashes.begin(), q.hashes.begin() + static_cast<long>(n))};
    const auto bytes = EncodeCacheQuery(sub, 5);
    CacheQuery back;
    REQUIRE(DecodeBody(bytes, &back, DecodeCacheQuery) == "");
    CHECK(back.hashes == sub.hashes);
    CHECK(EncodeCacheQuery(back, 5) == bytes);
    for (size_t cut = 0; cut < bytes.size(); cut += 13) {
      CacheQuery t;
      CHECK(DecodeBody(std::vector<uint8_t>(bytes.begin(), bytes.begin() + static_cast<long>(cut)), &t, DecodeCacheQuery) != "");
    }
  }
  CacheQuery bad{2, {}};
  CacheQuery back;
  CHECK_THAT(DecodeBody(EncodeCacheQuery(bad, 1), &back, DecodeCacheQuery), Catch::Contains("block_side"));
  auto lying = EncodeCacheQuery(q, 1);
  lying[16 + 4 + 3] = 0xff;  // count 300 -> 511 hashes, more than the bytes that follow
  CHECK_THAT(DecodeBody(lying, &back, DecodeCacheQuery), Catch::Contains("does not fit"));

  CacheState st{uint64_t{1} << 40, 12345, {1, 0, 0, 1}};
  const auto sb = EncodeCacheState(st, 5);
  CacheState sback;
  REQUIRE(DecodeBody(sb, &sback, DecodeCacheState) == "");
  CHECK(sback.capacity == st.capacity);
  CHECK(sback.held == st.held);
  CHECK(EncodeCacheState(sback, 5) == sb);
  CacheState two{1, 0, {0, 2}};
  CHECK_THAT(DecodeBody(EncodeCacheState(two, 5), &sback, DecodeCacheState), Catch::Contains("is not 0 or 1"));
}

TEST_CASE("CELL_REQUEST mode 1 round-trips and rejects inconsistent blocks naming the field", "[xdr]") {
  CellRequest m;
  m.width = m.height = 16;
  m.opacity = {{0, 0}, {100, 1}};
  m.dims[0] = 40, m.dims[1] = 20, m.dims[2] = 10;
  m.w = m.h = 8;
  m.scalar_type = 1;  // u16
  m.codec = 0;
  m.mode = 1;
  m.box[0] = 0, m.box[1] = 0, m.box[2] = 0, m.box[3] = 40, m.box[4] = 20, m.box[5] = 10;
  m.block_side = 16;
  WireBlock edge;  // block (2,1,0) of a 40x20x10 volume: 8x4x10 voxels
  edge.bx = 2, edge.by = 1;
  edge.hash[3] = 7;
  edge.has_data = 1;
  edge.raw_size = 8 * 4 * 10 * 2;
  edge.data.assign(edge.raw_size, 9);
  WireBlock named;
  named.hash[9] = 1;
  m.blocks = {edge, named};
  auto enc = [](const CellRequest& r) { return EncodeCellRequest(r, 3, 2); };
  auto dec = [](Decoder* d, CellRequest* r) { return DecodeCellRequest(d, r, 2); };
  CellRequest back;
  REQUIRE(DecodeBody(enc(m), &back, dec) == "");
  REQUIRE(back.blocks.size() == 2);
  CHECK(back.blocks[0].data == edge.data);
  CHECK(back.blocks[1].hash == named.hash);
  CHECK(back.blocks[1].has_data == 0);
  CHECK(enc(back) == enc(m));
  // Version 1 has no mode field: the same request encodes without its blocks.
  CHECK(EncodeCellRequest(m, 3, 1).size() < enc(m).size());
  auto broken = [&](auto change) {
    CellRequest b = m;
    change(&b);
    CellRequest out;
    return DecodeBody(enc(b), &out, dec);
  };
  CHECK_THAT(broken([](CellRequest* b) { b->blocks[0].raw_size -= 2; }), Catch::Contains("cell.blocks.raw_size"));
  CHECK_THAT(broken([](CellRequest* b) { b->blocks[1].bx = 3; }), Catch::Contains("outside the volume"));
  CHECK_THAT(broken([](CellRequest* b) { b->box[3] = 41; }), Catch::Contains("cell.box"));
  CHECK_THAT(broken([](CellRequest* b) { b->block_side = 1000; }), Catch::Contains("cell.block_side"));
  CHECK_THAT(broken([](CellRequest* b) { b->mode = 3; }), Catch::Contains("cell.mode"));
  CHECK_THAT(broken([](CellRequest* b) { b->slices = {{0, 0, 1, 1}}; b->z0 = 0; b->raw_size = 2; b->data = {0, 0}; }),
             Catch::Contains("must be empty"));
  CHECK_THAT(broken([](CellRequest* b) { b->blocks[1].has_data = 2; }), Catch::Contains("has_data"));
  // Found by make fuzz: x + w overflowed int32 (undefined behaviour) before the range check.
  CHECK_THAT(broken([](CellRequest* b) { b->x = 0x7ffffff0; b->w = 0x7ffffff0; }), Catch::Contains("cell.rect"));
}

// Round trip + re-encode + every truncation for one message.
template <typename M, typename Enc, typename Dec>
M RoundTripAll(const M& m, Enc encode, Dec decode) {
  const auto bytes = encode(m);
  M back;
  REQUIRE(DecodeBody(bytes, &back, decode) == "");
  CHECK(encode(back) == bytes);
  for (size_t cut = 0; cut < bytes.size(); ++cut) {
    M t;
    CHECK(DecodeBody(std::vector<uint8_t>(bytes.begin(), bytes.begin() + static_cast<long>(cut)), &t, decode) != "");
  }
  return back;
}

TEST_CASE("Authentication and kernel messages round-trip and reject what is out of range", "[xdr]") {
  const Digest n1 = RandomNonce(), n2 = RandomNonce();
  CHECK(RoundTripAll(AuthBegin{n1}, [](const AuthBegin& m) { return EncodeAuthBegin(m, 1); }, DecodeAuthBegin).nonce == n1);
  auto ch = RoundTripAll(AuthChallenge{n1, n2}, [](const AuthChallenge& m) { return EncodeAuthChallenge(m, 1); },
                         DecodeAuthChallenge);
  CHECK((ch.nonce == n1 && ch.proof == n2));
  CHECK(RoundTripAll(AuthResponse{n2}, [](const AuthResponse& m) { return EncodeAuthResponse(m, 1); }, DecodeAuthResponse).mac == n2);
  CHECK(RoundTripAll(Ok{"registered"}, [](const Ok& m) { return EncodeOk(m, 1); }, DecodeOk).text == "registered");
  WireService s;
  s.service = "renderd", s.host = "10.0.0.2", s.port = 7300, s.pid = 4242, s.load = 3, s.cpus = 16;
  s.since = 1765500000, s.user = "", s.kernel = "10.0.0.2:7207";
  auto reg = RoundTripAll(Register{s}, [](const Register& m) { return EncodeRegister(m, 2); }, DecodeRegister);
  CHECK(reg.entry.kernel == s.kernel);
  CHECK(reg.entry.since == s.since);
  CHECK(RoundTripAll(Load{7}, [](const Load& m) { return EncodeLoad(m, 0); }, DecodeLoad).load == 7);
  Directory dir;
  dir.kernel = "10.0.0.2:7207", dir.cpus = 16;
  for (int i = 0; i < 3; ++i) dir.entries.push_back(s), dir.entries.back().port += i;
  dir.peers = {"10.0.0.3:7207", "10.0.0.4:7207"};
  auto dback = RoundTripAll(dir, [](const Directory& m) { return EncodeDirectory(m, 3); }, DecodeDirectory);
  CHECK(dback.entries.size() == 3);
  CHECK(dback.peers == dir.peers);
  RoundTripAll(Directory{}, [](const Directory& m) { return EncodeDirectory(m, 3); }, DecodeDirectory);  // empty
  CHECK(RoundTripAll(Spawn{"renderd", 4, "h:1"}, [](const Spawn& m) { return EncodeSpawn(m, 4); }, DecodeSpawn).count == 4);
  CHECK(RoundTripAll(SpawnReply{{s, s}}, [](const SpawnReply& m) { return EncodeSpawnReply(m, 4); }, DecodeSpawnReply)
            .entries.size() == 2);
  CHECK(RoundTripAll(Broker{"renderd", 2}, [](const Broker& m) { return EncodeBroker(m, 5); }, DecodeBroker).count == 2);
  CHECK(RoundTripAll(Heartbeat{16, 5}, [](const Heartbeat& m) { return EncodeHeartbeat(m, 0); }, DecodeHeartbeat).load == 5);
  {
    const auto list = EncodeList(9);
    Decoder d(list.data(), list.size());
    Header h;
    REQUIRE(DecodeHeader(&d, &h));
    CHECK(DecodeList(&d));
  }
  // Out of range: counts, ports, empty names.
  Spawn many{"renderd", 65, ""};
  Spawn back;
  CHECK_THAT(DecodeBody(EncodeSpawn(many, 1), &back, DecodeSpawn), Catch::Contains("spawn.count"));
  Broker zero{"renderd", 0};
  Broker bback;
  CHECK_THAT(DecodeBody(EncodeBroker(zero, 1), &bback, DecodeBroker), Catch::Contains("broker.count"));
  WireService bad = s;
  bad.port = 70000;
  Register rback;
  CHECK_THAT(DecodeBody(EncodeRegister({bad}, 1), &rback, DecodeRegister), Catch::Contains("service.port"));
  bad = s;
  bad.service = "";
  CHECK_THAT(DecodeBody(EncodeRegister({bad}, 1), &rback, DecodeRegister), Catch::Contains("service.service"));
  auto lying = EncodeDirectory(dir, 1);
  // The entry count (after header 16, kernel string 4+16, cpus 4) claims more entries than follow.
  lying[16 + 4 + 16 + 4 + 3] = 200;
  Directory lback;
  CHECK_THAT(DecodeBody(lying, &lback, DecodeDirectory), Catch::Contains("does not fit"));
  CHECK(std::string(MsgTypeName(static_cast<uint32_t>(MsgType::kBroker))) == "BROKER");
}

TEST_CASE("HMAC challenge values differ by label, order and secret; SameDigest compares every byte", "[xdr]") {
  // (SameDigest is CRYPTO_memcmp, constant time by OpenSSL's contract: a test cannot time it.)
  const Digest a = RandomNonce(), b = RandomNonce();
  CHECK_FALSE(SameDigest(a, b));
  for (size_t i : {size_t{0}, a.size() / 2, a.size() - 1}) {
    Digest c = a;
    c[i] ^= 0x01;
    CHECK_FALSE(SameDigest(a, c));  // a difference in any one byte, the last included
  }
  CHECK(SameDigest(a, Digest(a)));
  const Digest server = Hmac("secret-secret-secret", "shastra server", a, b);
  CHECK(SameDigest(server, Hmac("secret-secret-secret", "shastra server", a, b)));
  CHECK_FALSE(SameDigest(server, Hmac("secret-secret-secret", "shastra client", a, b)));  // labels bind the direction
  CHECK_FALSE(SameDigest(server, Hmac("secret-secret-secret", "shastra server", b, a)));  // order matters
  CHECK_FALSE(SameDigest(server, Hmac("secret-secret-secreT", "shastra server", a, b)));
}

TEST_CASE("DecodeHeader rejects a wrong magic naming it", "[xdr]") {
  std::vector<uint8_t> junk = {'G', 'E', 'T', ' ', 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0};
  Decoder d(junk.data(), junk.size());
  Header h;
  CHECK_FALSE(DecodeHeader(&d, &h));
  CHECK_THAT(d.status().message(), Catch::Contains("0x47455420") && Catch::Contains("not a SHASTRA peer"));
}

TEST_CASE("NegotiateVersion picks the highest common version or none", "[xdr]") {
  CHECK(NegotiateVersion(1, 3, 2, 5) == 3);
  CHECK(NegotiateVersion(1, 1, 1, 1) == 1);
  CHECK(NegotiateVersion(1, 2, 3, 4) == 0);
}

TEST_CASE("Rle0 codes only zeros, doubles an isolated zero, and round-trips", "[xdr]") {
  SECTION("16-bit values") {
    std::vector<uint16_t> v = {5, 0, 7, 0, 0, 0, 0, 9};
    auto enc = Encode(Codec::kRle0, reinterpret_cast<const uint8_t*>(v.data()), v.size() * 2, 2);
    // 5 | 0 1 | 7 | 0 4 | 9  -> 7 values
    CHECK(enc.size() == 7 * 2);
    auto dec = Decode(Codec::kRle0, enc.data(), enc.size(), v.size() * 2, 2);
    REQUIRE(dec.ok());
    CHECK(std::memcmp(dec->data(), v.data(), v.size() * 2) == 0);
  }
  SECTION("long runs split at the count's width (u8)") {
    std::vector<uint8_t> v(1000, 0);
    v[500] = 3;
    auto enc = Encode(Codec::kRle0, v.data(), v.size(), 1);
    auto dec = Decode(Codec::kRle0, enc.data(), enc.size(), v.size(), 1);
    REQUIRE(dec.ok());
    CHECK(dec.value() == v);
    CHECK(enc.size() < 20);
  }
  SECTION("every codec round-trips random and empty data") {
    std::mt19937 rng(3);
    for (Codec c : {Codec::kNone, Codec::kRle0, Codec::kZstd}) {
      for (size_t n : {size_t{0}, size_t{2}, size_t{4096}}) {
        std::vector<uint8_t> v(n);
        for (auto& x : v) x = rng() % 4 == 0 ? static_cast<uint8_t>(rng()) : 0;
        auto enc = Encode(c, v.data(), v.size(), 2);
        auto dec = Decode(c, enc.data(), enc.size(), v.size(), 2);
        INFO(CodecName(c) << " " << n);
        REQUIRE(dec.ok());
        CHECK(dec.value() == v);
      }
    }
  }
  SECTION("malformed input is an error, never an overflow") {
    std::vector<uint16_t> bad = {0, 60000};  // a run longer than declared
    CHECK_FALSE(Decode(Codec::kRle0, reinterpret_cast<const uint8_t*>(bad.data()), 4, 100, 2).ok());
    std::vector<uint16_t> dangling = {4, 0};  // zero without a count
    CHECK_FALSE(Decode(Codec::kRle0, reinterpret_cast<const uint8_t*>(dangling.data()), 4, 100, 2).ok());
    std::vector<uint8_t> junk = {1, 2, 3, 4, 5, 6, 7, 8};
    CHECK_FALSE(Decode(Codec::kZstd, junk.data(), junk.size(), 100, 1).ok());
    CHECK_FALSE(Decode(Codec::kNone, junk.data(), junk.size(), 9, 1).ok());
  }
}

}  // namespace
}  // namespace shastra::xdr
