// xdr/messages.h — the message catalogue: one struct, one Encode and one Decode per message.
//
// Encode* produces a complete message body (header + payload) ready for FrameRecord; Decode*
// takes the payload decoder positioned after the header and must consume it exactly. Field limits
// are the k* constants below; shastra-protocol(5) documents every field in XDR terms.
#ifndef SHASTRA_XDR_MESSAGES_H_
#define SHASTRA_XDR_MESSAGES_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "xdr/xdr.h"

namespace shastra::xdr {

enum class MsgType : uint32_t {
  kHello = 1,
  kError = 2,
  kCellRequest = 3,
  kCellResult = 4,
  kCacheQuery = 5,   // version 2
  kCacheState = 6,   // version 2
  // Authentication (version 2): shared-secret HMAC-SHA256 challenge-response, both ways.
  kAuthBegin = 7,
  kAuthChallenge = 8,
  kAuthResponse = 9,
  kAuthOk = 10,
  // The kernel (version 2): directory, location, distribution, peering, brokering.
  kRegister = 11,
  kLoad = 12,
  kList = 13,
  kDirectory = 14,
  kSpawn = 15,
  kSpawnReply = 16,
  kBroker = 17,
  kHeartbeat = 18,
  kOk = 19,
  // The session manager (version 2).
  kSessionRequest = 20,
  kSessionEvent = 21,
  // Data by reference (version 2): which blocks of this file's volume can you hold?
  kSourceQuery = 22,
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

// ---- Cells (distributed rendering) ---------------------------------------------------------------
// A cell request carries everything a render server needs and nothing it must remember: the
// view, the classification, the volume's geometry, the cell's rectangle, and the voxels of the
// cell's footprint as per-slice rectangles (paper §2.4), concatenated slice by slice, row by row,
// and coded with `codec`. Plain numbers only: renderd/protocol.h converts to and from the engine.

constexpr uint32_t kMaxImageSide = 16384;
constexpr uint32_t kMaxCutaways = 64;
constexpr uint32_t kMaxCellViews = 16;  // views of one cell request (version 3)
constexpr uint32_t kMaxTfPoints = 4096;
constexpr uint32_t kMaxSlices = 1 << 16;
constexpr uint64_t kMaxCellVoxelBytes = uint64_t{4} << 30;

struct WireCutaway {
  uint32_t kind = 0;  // 0 plane, 1 box
  double v[6] = {};
};
struct WireOpacity {
  double value = 0, alpha = 0;
};
struct WireColor {
  double value = 0, r = 0, g = 0, b = 0;
};
struct WireSlice {
  int64_t x0 = 0, y0 = 0, x1 = 0, y1 = 0;
};

// Version 2: the volume travels as cubes of `block_side` voxels (edge blocks are smaller), each
// named by the SHA-256 of its type, extent and bytes. A server keeps the blocks it received in a
// bounded LRU cache; a request names the blocks its cell needs and carries the data only of those
// the client believes the server lacks.
constexpr size_t kHashSize = 32;
using BlockHash = std::array<uint8_t, kHashSize>;
constexpr uint32_t kMinBlockSide = 4;
constexpr uint32_t kMaxBlockSide = 256;
constexpr uint32_t kMaxBlocks = 1u << 20;  // per CACHE_QUERY and per cell

struct WireBlock {
  uint32_t bx = 0, by = 0, bz = 0;  // block coordinates (voxel origin = b * block_side)
  BlockHash hash{};
  uint32_t has_data = 0;            // 1: raw_size + data follow (coded with the cell's codec);
                                    // 2 (mode 2 only): nothing follows, read it from the source file
  uint64_t raw_size = 0;
  std::vector<uint8_t> data;
};

// Version 4, mode 3: blocks bx0..bx1-1 of row (by, bz), x fastest.
struct WireRun {
  uint32_t bx0 = 0, bx1 = 0, by = 0, bz = 0;
};

constexpr size_t kMaxPathLength = 4096;
struct WireSource {
  std::string path;          // absolute
  uint64_t size = 0;         // of the whole file
  uint64_t offset = 0;       // where the voxels start
  uint32_t big_endian = 0;   // their byte order
};

// The voxel extent of block (bx, by, bz) of a volume of `dims`; zero when it lies outside.
std::array<int64_t, 3> BlockExtent(const int64_t dims[3], uint32_t side, uint32_t bx, uint32_t by, uint32_t bz);

struct CellRequest {
  // view
  uint32_t width = 0, height = 0;
  uint32_t projection = 0, explicit_eye = 0;
  double azimuth = 0, elevation = 0, roll = 0, zoom = 1, fov = 30;
  double eye[3] = {}, at[3] = {}, up[3] = {0, 0, 1};
  uint32_t sampler = 1, shading = 2, jitter = 1, skipping = 1;
  double step = 0.5, termination = 0.02;
  float light[4] = {};       // ambient, diffuse, specular, shininess
  std::vector<WireCutaway> cutaways;
  std::vector<WireOpacity> opacity;
  std::vector<WireColor> color;
  // volume
  uint32_t scalar_type = 0;  // ScalarType
  int64_t dims[3] = {};
  double spacing[3] = {1, 1, 1};
  // cell
  int32_t x = 0, y = 0, w = 0, h = 0;
  // mode 0 footprint: slices [z0, z0 + slices.size()), their voxels in `data`
  int64_t z0 = 0;
  std::vector<WireSlice> slices;
  uint32_t codec = 0;        // Codec
  uint64_t raw_size = 0;     // bytes of voxels before coding
  std::vector<uint8_t> data;
  // version 2 only: mode 1 leaves slices/data empty and sends the brick's box and its blocks.
  uint32_t mode = 0;         // 0 footprint inline, 1 blocks, 2 blocks and a source file, 3 runs of a file's
  int64_t box[6] = {};       // x0, y0, z0, x1, y1, z1: the brick the server assembles
  uint32_t block_side = 0;
  std::vector<WireBlock> blocks;
  // Version 4, mode 3 (data by reference to a server that took the whole file): the blocks are
  // named by their place only, in runs along x (ascending, none twice), instead of `blocks`; their
  // hashes are those of the SOURCE_QUERY whose list of hashes has the SHA-256 `volume`
  // (BlockListDigest). A server without that file's volume answers ERROR 11 (missing data).
  BlockHash volume{};
  std::vector<WireRun> runs;
  // Mode 2 only (data by reference): the file the client read the volume from, which the server
  // may see too (a shared file system): its voxels, x fastest, start at `offset` of a file of
  // `size` bytes. Blocks with has_data 2 are read from it, and checked against their hashes.
  WireSource source;
  // Version 3: several views of this camera that differ only in their cutaways, cast in one pass
  // (`cutaways` is then not used); the result carries an image per view. Empty: the one view of
  // `cutaways`. At most kMaxCellViews, each of at most kMaxCutaways.
  std::vector<std::vector<WireCutaway>> views;
};
// `version` is the connection's: version 1 has no mode field (and so no blocks), version 2 no
// views.
std::vector<uint8_t> EncodeCellRequest(const CellRequest& m, uint32_t request_id, uint32_t version = kMaxVersion);
bool DecodeCellRequest(Decoder* d, CellRequest* m, uint32_t version = kMaxVersion);

// Version 2: which of these blocks do you hold? Sent once per connection and volume, so that a
// client that reconnects (or a second client of the same data) sends only what is missing.
struct CacheQuery {
  uint32_t block_side = 0;
  std::vector<BlockHash> hashes;
};
std::vector<uint8_t> EncodeCacheQuery(const CacheQuery& m, uint32_t request_id);
bool DecodeCacheQuery(Decoder* d, CacheQuery* m);

// Version 2, data by reference: CACHE_QUERY for a volume whose voxels lie in a file the server
// may read itself (renderd --data-root). A server that can maps it, checks every block against its
// hash and answers CACHE_STATE with the blocks it now holds (all of them when the file is the
// client's); ERROR 13 when it cannot read the file (the client then asks CACHE_QUERY).
struct SourceQuery {
  uint32_t block_side = 0;
  uint32_t scalar_type = 0;
  int64_t dims[3] = {};
  double spacing[3] = {1, 1, 1};
  WireSource source;
  std::vector<BlockHash> hashes;  // every block of the volume, x fastest
};
std::vector<uint8_t> EncodeSourceQuery(const SourceQuery& m, uint32_t request_id);
bool DecodeSourceQuery(Decoder* d, SourceQuery* m);

struct CacheState {
  uint64_t capacity = 0, used = 0;  // bytes of the server's block cache
  std::vector<uint8_t> held;        // one 0/1 per queried hash, in query order
};
std::vector<uint8_t> EncodeCacheState(const CacheState& m, uint32_t request_id);
bool DecodeCacheState(Decoder* d, CacheState* m);

// Version 1 sends the pixels as they are (8 bytes a pixel). Version 2 codes them with `codec` (the
// request's): the RGBA bytes, and the depths as big-endian float bits XORed with those of
// "nothing hit" (3e38), so that empty pixels are zeros for rle0 and zstd. Lossless: the z-buffer
// shading needs the exact depths.
struct CellResult {
  int32_t x = 0, y = 0, w = 0, h = 0;
  std::vector<uint8_t> rgba;  // premultiplied RGBA8, 4*w*h
  std::vector<float> depth;   // w*h
  uint64_t rays = 0, samples = 0, skipped = 0, terminated = 0;
  double seconds = 0;
  uint32_t codec = 0;         // version 2: how the pixels travel (Codec)
  // Version 3, for a request with views: the pixels of views 1.. (view 0's are above), coded the
  // same way, and what the pass shared (renderer SharedSamples: evaluated, wanted, shared).
  struct ViewPixels {
    std::vector<uint8_t> rgba;
    std::vector<float> depth;
    uint64_t rays = 0, samples = 0, skipped = 0, terminated = 0;
  };
  std::vector<ViewPixels> more;
  uint64_t evaluated = 0, wanted = 0, shared = 0;
};
std::vector<uint8_t> EncodeCellResult(const CellResult& m, uint32_t request_id, uint32_t version = kMaxVersion);
bool DecodeCellResult(Decoder* d, CellResult* m, uint32_t version = kMaxVersion);

// ---- Authentication (version 2) ------------------------------------------------------------------
// After HELLO a client that holds the secret sends AUTH_BEGIN with a fresh nonce; the server
// answers AUTH_CHALLENGE with its own fresh nonce and proof = HMAC(secret, "shastra server" |
// client nonce | server nonce); the client checks the proof (the server knows the secret too) and
// sends AUTH_RESPONSE mac = HMAC(secret, "shastra client" | server nonce | client nonce); the
// server checks it and answers AUTH_OK. A server with a secret accepts nothing else before that; a
// replayed response fails because the server's nonce is new on every connection.
using Digest = std::array<uint8_t, 32>;
struct AuthBegin {
  Digest nonce{};
};
std::vector<uint8_t> EncodeAuthBegin(const AuthBegin& m, uint32_t request_id);
bool DecodeAuthBegin(Decoder* d, AuthBegin* m);
struct AuthChallenge {
  Digest nonce{}, proof{};
};
std::vector<uint8_t> EncodeAuthChallenge(const AuthChallenge& m, uint32_t request_id);
bool DecodeAuthChallenge(Decoder* d, AuthChallenge* m);
struct AuthResponse {
  Digest mac{};
};
std::vector<uint8_t> EncodeAuthResponse(const AuthResponse& m, uint32_t request_id);
bool DecodeAuthResponse(Decoder* d, AuthResponse* m);
// AUTH_OK and OK carry a sentence only (OK acknowledges REGISTER and the like).
struct Ok {
  std::string text;
};
std::vector<uint8_t> EncodeOk(const Ok& m, uint32_t request_id, MsgType type = MsgType::kOk);
bool DecodeOk(Decoder* d, Ok* m);

// ---- The kernel (version 2) -----------------------------------------------------------------------
constexpr uint32_t kMaxEntries = 4096;
constexpr uint32_t kMaxPeers = 64;
constexpr uint32_t kMaxSpawn = 64;

// One service in a directory: where to reach it and how busy it is.
struct WireService {
  std::string service;   // "renderd", "session", "poly", "kernel"
  std::string host;      // address to connect to
  uint32_t port = 0;
  uint32_t pid = 0;
  uint32_t load = 0;     // renderd: cells being rendered
  uint32_t cpus = 0;     // of its host
  uint64_t since = 0;    // Unix seconds when it registered
  std::string user;      // poly: the user's name
  std::string kernel;    // the kernel it belongs to ("host:port")
};

// A service announces itself to its host's kernel and keeps the connection open: the kernel drops
// the entry when the connection or the process goes. Answered with OK.
struct Register {
  WireService entry;
};
std::vector<uint8_t> EncodeRegister(const Register& m, uint32_t request_id);
bool DecodeRegister(Decoder* d, Register* m);

// A registered service's load changed (no answer).
struct Load {
  uint32_t load = 0;
};
std::vector<uint8_t> EncodeLoad(const Load& m, uint32_t request_id);
bool DecodeLoad(Decoder* d, Load* m);

// LIST (empty body) asks for the environment's directory; answered with DIRECTORY. Kernels also
// send each other DIRECTORY (id 0) with their own services whenever these change, and the
// kernels they are peered with (so that the environment becomes a full mesh).
std::vector<uint8_t> EncodeList(uint32_t request_id);
bool DecodeList(Decoder* d);
struct Directory {
  std::string kernel;                // who sends it
  uint32_t cpus = 0;
  std::vector<WireService> entries;
  std::vector<std::string> peers;    // kernels the sender is peered with
};
std::vector<uint8_t> EncodeDirectory(const Directory& m, uint32_t request_id);
bool DecodeDirectory(Decoder* d, Directory* m);

// Start `count` processes of `role` ("renderd" or "session") on kernel `host` ("" = this one;
// another kernel of the environment = forwarded). Answered with SPAWN_REPLY: their entries.
struct Spawn {
  std::string role;
  uint32_t count = 1;
  std::string host;
};
std::vector<uint8_t> EncodeSpawn(const Spawn& m, uint32_t request_id);
bool DecodeSpawn(Decoder* d, Spawn* m);
struct SpawnReply {
  std::vector<WireService> entries;
};
std::vector<uint8_t> EncodeSpawnReply(const SpawnReply& m, uint32_t request_id);
bool DecodeSpawnReply(Decoder* d, SpawnReply* m);

// Find `count` services of `role` for a job: idle ones first, then new ones spawned on the
// least loaded hosts of the environment. Answered with SPAWN_REPLY.
struct Broker {
  std::string role;
  uint32_t count = 1;
};
std::vector<uint8_t> EncodeBroker(const Broker& m, uint32_t request_id);
bool DecodeBroker(Decoder* d, Broker* m);

// Between peered kernels, every heartbeat interval: alive, and how busy the host is.
struct Heartbeat {
  uint32_t cpus = 0, load = 0;
};
std::vector<uint8_t> EncodeHeartbeat(const Heartbeat& m, uint32_t request_id);
bool DecodeHeartbeat(Decoder* d, Heartbeat* m);

// ---- The session manager (version 2) -------------------------------------------------------------
// A POLY's request to its session manager: an operation and up to three arguments (see
// session/session.h). The first on a connection is "hello" with a = the user's name. Answered with
// OK (text) or ERROR 12 (refused, naming what is missing; nothing applied) — except "pointer" and
// "viewpos", which are not answered (they are sent at high rate and coalesced).
constexpr size_t kMaxSessionField = size_t{16} << 20;
struct SessionRequest {
  std::string op, a, b, c;
};
std::vector<uint8_t> EncodeSessionRequest(const SessionRequest& m, uint32_t request_id);
bool DecodeSessionRequest(Decoder* d, SessionRequest* m);

// From the manager: an ordered action (seq > 0), a snapshot of the shared objects (a = the
// archive, seq = the last action in it), or a notice (joined, left, baton, mode, say, pointer, ...).
struct SessionEvent {
  uint64_t seq = 0;
  std::string kind, user, a, b, c;
};
std::vector<uint8_t> EncodeSessionEvent(const SessionEvent& m, uint32_t request_id);
bool DecodeSessionEvent(Decoder* d, SessionEvent* m);

// Picks the highest version in both [a_min, a_max] and [b_min, b_max]; 0 when none.
uint32_t NegotiateVersion(uint32_t a_min, uint32_t a_max, uint32_t b_min, uint32_t b_max);

}  // namespace shastra::xdr

#endif  // SHASTRA_XDR_MESSAGES_H_
