// Data by reference: a client names the file its volume lies in (protocol mode 2), render servers
// started with --data-root read the blocks they lack from it themselves; real `shastra renderd`
// processes on 127.0.0.1, real files.
#include <catch2/catch.hpp>

#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <memory>
#include <set>

#include "poly/commands.h"
#include "poly/engine.h"
#include "renderd/client.h"
#include "renderd/index_cache.h"
#include "renderd/protocol.h"
#include "renderd/server.h"
#include "tests/test_util.h"
#include "tests/wire_peer.h"
#include "volume/mapped.h"
#include "volume/render.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {
namespace {

using test::Peer;
using test::Process;
using test::TempDir;

std::string StartServer(Process* p, const TempDir& dir, const std::string& name, const std::vector<std::string>& extra) {
  std::vector<std::string> args = {"--threads", "1"};
  args.insert(args.end(), extra.begin(), extra.end());
  args.insert(args.end(), {"--log-level", "debug"});  // (the tests read its per-cell lines)
  const std::string address = test::StartDaemon(p, "renderd", args, dir.file(name + ".log"));
  REQUIRE(!address.empty());
  return address;
}

RenderSettings Scene(double azimuth) {
  RenderSettings s;
  s.width = 96;
  s.height = 80;
  s.camera.azimuth = azimuth;
  s.camera.elevation = 15;
  s.shading = Shading::kGradient;
  TfContext ctx;
  ctx.data_max = 2500;
  s.tf = ResolveTransferFunction("ct-skin", ctx).value();
  return s;
}

// `mapped` rendered on the coordinator's servers, which must give the local render of `volume`.
void CheckRendersAsLocal(Coordinator* coordinator, const std::shared_ptr<const MappedVolume>& mapped,
                         const Volume& volume, const RenderSettings& s, DistributedStats* stats) {
  auto img = coordinator->Render(mapped, s, stats);
  REQUIRE(img.ok());
  auto local = RenderImage(volume, s, 1);
  REQUIRE(local.ok());
  CHECK(img->rgba == local->rgba);
}

// A 80x72x56 u16 phantom (3 x 3 x 2 blocks of 32^3) as raw NRRD in `dir`/data.
std::string WriteVolume(const TempDir& dir, Volume* volume) {
  std::filesystem::create_directories(dir.file("data"));
  *volume = MakePhantom(PhantomKind::kSheppLogan, {80, 72, 56}, ScalarType::kU16).value();
  const std::string path = dir.file("data/head.nrrd");
  REQUIRE(WriteNrrd(*volume, path, false).ok());
  return path;
}

// WriteVolume's file in a directory of its own, and where its voxels lie in it.
struct OnDisk {
  TempDir dir;
  Volume volume;
  std::string path = WriteVolume(dir, &volume);
  uint64_t size = std::filesystem::file_size(path);
  uint64_t offset = size - volume.data.size();
};

// XDG_CACHE_HOME (where block indexes are kept) set for a scope, and put back after it, even
// when an assertion ends the test.
class CacheHome {
 public:
  explicit CacheHome(const std::string& dir) {
    if (const char* s = std::getenv("XDG_CACHE_HOME")) had_ = true, before_ = s;
    Set(dir);
  }
  ~CacheHome() {
    if (had_) ::setenv("XDG_CACHE_HOME", before_.c_str(), 1);
    else ::unsetenv("XDG_CACHE_HOME");
  }
  void Set(const std::string& dir) { ::setenv("XDG_CACHE_HOME", dir.c_str(), 1); }

 private:
  bool had_ = false;
  std::string before_;
};

// The same voxels after a header of 301 bytes: not aligned for u16, so not used in place.
std::string WriteOddVolume(const TempDir& dir, const Volume& v) {
  std::string header = "NRRD0004\ntype: uint16\ndimension: 3\nsizes: " + std::to_string(v.dims[0]) + " " +
                       std::to_string(v.dims[1]) + " " + std::to_string(v.dims[2]) + "\nencoding: raw\nendian: little\n";
  header += "#" + std::string(301 - header.size() - 3, '-') + "\n\n";
  REQUIRE(header.size() == 301);
  const std::string path = dir.file("data/odd.nrrd");
  test::WriteFile(path, header + std::string(v.data.begin(), v.data.end()));
  return path;
}

TEST_CASE("Data by reference: servers with --data-root take the volume from the file, the client sends no voxels, "
          "and every frame equals the local render",
          "[reference][renderd][integration]") {
  TempDir dir;
  Volume volume;
  const std::string aligned = WriteVolume(dir, &volume);
  const std::string odd = WriteOddVolume(dir, volume);
  for (const std::string& path : {aligned, odd}) {
    const bool in_place = path == aligned;
    INFO(path);
    Process a, b;  // fresh servers: they hold nothing
    const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
    const std::string sb = StartServer(&b, dir, "b", {"--data-root", dir.file("data")});
    auto mapped = MappedVolume::Open(path);
    REQUIRE(mapped.ok());
    DistributedOptions opt;
    opt.servers = {sa, sb};
    opt.cell_size = 16;
    std::vector<FrameProgress> seen;
    opt.progress = [&](const FrameProgress& p) { seen.push_back(p); };
    Coordinator coordinator(opt);
    const uint64_t volume_bytes = volume.data.size();
    for (int f = 0; f < 3; ++f) {
      INFO("frame " << f);
      const RenderSettings s = Scene(20 + 3 * f);
      DistributedStats stats;
      seen.clear();
      CheckRendersAsLocal(&coordinator, mapped.value(), volume, s, &stats);
      CHECK(stats.source_refused.empty());
      CHECK(stats.blocks_sent == 0);  // no voxel travels
      CHECK(stats.raw_bytes == 0);
      CHECK(stats.bytes_sent * 10 < volume_bytes);
      // In place, each server takes the whole volume from the file at once (every block is named
      // as held); else it reads the blocks it lacks as cells name them. (A server slow to answer
      // on a loaded machine may miss a frame that the other finished alone: it is not counted.)
      const size_t rendering = std::set<int>(stats.cell_server.begin(), stats.cell_server.end()).size();
      CHECK(rendering >= 1);
      if (in_place) {
        CHECK(stats.servers_mapped >= rendering);
        CHECK(stats.servers_mapped <= 2u);
      } else {
        CHECK(stats.servers_mapped == 0u);
      }
      if (f == 0) {
        CHECK((stats.blocks_by_file > 0) == !in_place);
        REQUIRE_FALSE(seen.empty());
        CHECK(seen.back().blocks_by_file == stats.blocks_by_file);
      }
    }
    const std::string log = test::ReadFileBytes(dir.file("a.log")) + test::ReadFileBytes(dir.file("b.log"));
    CHECK_THAT(log, Catch::Contains("reads named files under"));
    if (in_place) {
      // The servers share this process's cache directory, where the client kept the file's
      // block index: they take its blocks as checked.
      CHECK_THAT(log, Catch::Contains("mapped; 18 of 18 blocks as this host's block index of the file says"));
    } else {
      CHECK_THAT(log, Catch::Contains("not used in place") && Catch::Contains("blocks read from its file"));
    }
  }
}

// A 128x128x64 u16 phantom (2 MiB of voxels) by reference on one renderd with --cache-mb 1,
// `frames` frames turning `turn` degrees in `cell`-pixel cells, each the local render, the file
// never sent; returns the server's log.
std::string RenderWithOneMegabyte(int cell, int frames, double turn) {
  TempDir dir;
  std::filesystem::create_directories(dir.file("data"));
  const Volume volume = MakePhantom(PhantomKind::kSheppLogan, {128, 128, 64}, ScalarType::kU16).value();
  const std::string path = dir.file("data/big.nrrd");
  REQUIRE(WriteNrrd(volume, path, false).ok());
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data"), "--cache-mb", "1"});
  auto mapped = MappedVolume::Open(path);
  REQUIRE(mapped.ok());
  DistributedOptions opt;
  opt.servers = {sa};
  opt.cell_size = cell;
  Coordinator coordinator(opt);
  for (int f = 0; f < frames; ++f) {
    INFO("frame " << f);
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), volume, Scene(20 + turn * f), &stats);
    CHECK(stats.servers_mapped == 1);
    CHECK(stats.raw_bytes == 0);
  }
  return test::ReadFileBytes(dir.file("a.log"));
}

TEST_CASE("Data by reference: a volume larger than a server's --cache-mb is held from its file, on the fast path",
          "[reference][renderd][integration]") {
  // Too big for a slot of sent blocks, not for the file's: every cell cast from the file's slot,
  // none from a brick of its own.
  const std::string log = RenderWithOneMegabyte(32, 2, 3);
  CHECK_THAT(log, Catch::Contains("; from the held volume"));
  CHECK_THAT(log, !Catch::Contains("from a brick of its own"));
}

TEST_CASE("Data by reference: records by brick larger than a server's --cache-mb give up what no cell in flight reads, "
          "and every frame is the local one",
          "[reference][renderd][integration]") {
  // 1 MiB of records (about 180 bricks) for a volume whose records near the skin take several
  // times that; each 16-pixel cell's fit.
  const std::string log = RenderWithOneMegabyte(16, 3, 40);
  CHECK_THAT(log, Catch::Contains("; from the held volume, by brick"));
  CHECK_THAT(log, Catch::Contains("bricks not used lately given up for room)"));
}

TEST_CASE("Data by reference: a server that cannot read the file says why and is sent the blocks; the image is the same",
          "[reference][renderd][integration]") {
  TempDir dir;
  Volume volume;
  const std::string path = WriteVolume(dir, &volume);
  std::filesystem::create_directories(dir.file("elsewhere"));
  Process a, b;
  const std::string sa = StartServer(&a, dir, "a", {});                                   // reads no file
  const std::string sb = StartServer(&b, dir, "b", {"--data-root", dir.file("elsewhere")});  // not this one
  auto mapped = MappedVolume::Open(path);
  REQUIRE(mapped.ok());
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 16;
  Coordinator coordinator(opt);
  for (int f = 0; f < 2; ++f) {
    INFO("frame " << f);
    const RenderSettings s = Scene(30 + 3 * f);
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), volume, s, &stats);
    CHECK(stats.requeued == 0);
    if (f == 0) {
      // Each server says once why, then gets the data.
      REQUIRE(stats.source_refused.size() == 2);
      std::string all = stats.source_refused[0] + "\n" + stats.source_refused[1];
      CHECK_THAT(all, Catch::Contains("started without --data-root") &&
                          Catch::Contains("is not under this server's --data-root"));
      CHECK(stats.blocks_sent > 0);
    } else {
      CHECK(stats.source_refused.empty());
    }
  }
}

// One cell of the volume's whole box, every block named to be read from `source`.
xdr::CellRequest ByFile(const Volume& v, const xdr::WireSource& source) {
  const RenderSettings s = Scene(0);
  const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
  const Rect cell{0, 0, s.width, s.height};
  const CellFootprint fp = ComputeFootprint(geo, v.dims, cell, StencilRadius(s));
  const BlockIndex index = BuildBlockIndex(v, kBlockSide, 1);
  const std::vector<size_t> blocks = FootprintBlocks(fp, index);
  return MakeSourceCellRequest(ViewOf(v), source, s, cell, fp, index, blocks, std::vector<bool>(blocks.size()),
                               xdr::Codec::kNone);
}

TEST_CASE("renderd reads only regular files under its --data-root, of the size the client saw, whose blocks match "
          "their hashes; every other name is ERROR 13 and the server goes on",
          "[reference][renderd][security]") {
  TempDir dir;
  Volume volume;
  const std::string path = WriteVolume(dir, &volume);
  const uint64_t size = std::filesystem::file_size(path);
  const uint64_t offset = size - volume.data.size();  // an attached header, then the voxels
  // Outside the root: a copy of the file, a link to it from inside, and a FIFO inside.
  std::filesystem::create_directories(dir.file("secret"));
  std::filesystem::copy_file(path, dir.file("secret/head.nrrd"));
  std::filesystem::create_symlink(dir.file("secret/head.nrrd"), dir.file("data/link.nrrd"));
  REQUIRE(::mkfifo(dir.file("data/fifo.nrrd").c_str(), 0600) == 0);
  std::filesystem::create_directories(dir.file("data/sub.nrrd"));
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data"), "--max-cell-mb", "64"});
  Peer peer(test::PortOf(sa));
  uint32_t id = 2;
  const auto ask = [&](const std::string& named, uint64_t named_size) {
    return peer.Ask(ByFile(volume, {named, named_size, offset, 0}), id++);
  };
  const uint32_t kNoSource = static_cast<uint32_t>(xdr::WireError::kNoSource);
  // (Each refused before a block is read: nothing is held, so every case must read the file.)
  struct Case {
    std::string named;
    uint64_t size;
    const char* says;
  };
  const std::vector<Case> cases = {
      {dir.file("secret/head.nrrd"), size, "is not under this server's --data-root"},
      {dir.file("data/../secret/head.nrrd"), size, "is not under this server's --data-root"},
      {dir.file("data/link.nrrd"), size, "is not under this server's --data-root"},
      // Whether a path outside exists is not told.
      {dir.file("secret/none.nrrd"), size, "is not under this server's --data-root"},
      {"/etc/passwd", std::filesystem::file_size("/etc/passwd") + size, "is not under this server's --data-root"},
      {dir.file("data/none.nrrd"), size, "cannot open"},
      {dir.file("data/fifo.nrrd"), size, "cannot read"},
      {dir.file("data/sub.nrrd"), size, "cannot read"},
      {path, size + 2, "bytes here"},
  };
  for (const Case& c : cases) {
    INFO(c.named);
    const xdr::Error e = ask(c.named, c.size);
    CHECK(e.code == kNoSource);
    CHECK_THAT(e.text, Catch::Contains(c.says) && Catch::Contains("the client sends the blocks"));
  }
  // A block whose hash is not the file's: another version of the file.
  {
    xdr::CellRequest m = ByFile(volume, {path, size, offset, 0});
    m.blocks[0].hash[0] ^= 1;
    const xdr::Error e = peer.Ask(m, id++);
    CHECK(e.code == kNoSource);
    CHECK_THAT(e.text, Catch::Contains("differs here from the client's copy"));
  }
  // Blocks to read count against --max-cell-mb as inline data does: 3 x 256^3 u16 blocks.
  {
    Volume big;
    big.type = ScalarType::kU16;
    big.dims = {600, 256, 256};
    xdr::CellRequest m = ByFile(volume, {path, size, offset, 0});
    m.dims[0] = 600, m.dims[1] = 256, m.dims[2] = 256;
    m.source.size = 600ull * 256 * 256 * 2 + offset;
    m.block_side = 256;
    m.box[0] = m.box[1] = m.box[2] = 0, m.box[3] = 600, m.box[4] = 256, m.box[5] = 1;
    m.blocks.resize(3);
    for (uint32_t i = 0; i < 3; ++i) m.blocks[i].bx = i, m.blocks[i].by = m.blocks[i].bz = 0, m.blocks[i].has_data = 2;
    const xdr::Error e = peer.Ask(m, id++);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kTooLarge));
    CHECK_THAT(e.text, Catch::Contains("--max-cell-mb"));
  }
  // And the server reads the right file, then holds what it read.
  CHECK(ask(path, size).code == 0);
  CHECK(ask(dir.file("secret/head.nrrd"), size).code == 0);
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("blocks read from its file"));
}

xdr::SourceQuery QueryFor(const Volume& v, const xdr::WireSource& source) {
  xdr::SourceQuery q;
  q.block_side = kBlockSide;
  q.scalar_type = static_cast<uint32_t>(v.type);
  for (int a = 0; a < 3; ++a) q.dims[a] = v.dims[a], q.spacing[a] = v.spacing[a];
  q.source = source;
  q.hashes = BuildBlockIndex(v, kBlockSide, 1).hashes;
  return q;
}

// Names block `at` (index order, WriteVolume's 3 x 3 x 2) of `m` by `hash`, without its data;
// false when `m` does not name that block.
bool NameBlock(xdr::CellRequest* m, uint32_t at, const xdr::BlockHash& hash) {
  bool named = false;
  for (auto& b : m->blocks) {
    if (b.bx + 3 * (b.by + 3 * b.bz) == at) b.hash = hash, b.has_data = 0, named = true;
  }
  return named;
}

TEST_CASE("Data by reference: a server takes as checked the blocks its host's block index of the file agrees on, "
          "checks the others when first named, and renders the same pixels either way",
          "[reference][renderd][security][integration]") {
  const OnDisk file;
  const TempDir& dir = file.dir;
  const Volume& volume = file.volume;
  const std::string& path = file.path;
  const uint64_t size = file.size, offset = file.offset;
  // Server a keeps its cache where the client does (one host, one user); b elsewhere, empty.
  CacheHome cache_home(dir.file("cache-b"));
  Process a, b;
  const std::string sb = StartServer(&b, dir, "b", {"--data-root", dir.file("data")});
  cache_home.Set(dir.file("cache"));
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  {
    // A client whose hash of block 4 is not the file's, after the client's index was kept: the
    // other 17 are taken as checked, block 4 is read and checked when named, and refused.
    auto mapped = MappedVolume::Open(path);
    REQUIRE(mapped.ok());
    REQUIRE(MappedBlockIndex(*mapped.value(), kBlockSide, 1).hashes == BuildBlockIndex(volume, kBlockSide, 1).hashes);
    Peer peer(test::PortOf(sa));
    xdr::SourceQuery q = QueryFor(volume, {path, size, offset, 0});
    q.hashes[4][0] ^= 1;
    CHECK(peer.AskBody(xdr::EncodeSourceQuery(q, 2), 2).code == 0);
    xdr::CellRequest m = ByFile(volume, {path, size, offset, 0});
    REQUIRE(NameBlock(&m, 4, q.hashes[4]));
    const xdr::Error e = peer.Ask(m, 3);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kNoSource));
    CHECK_THAT(e.text, Catch::Contains("a block differs here from the client's copy"));
  }
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("mapped; 17 of 18 blocks as this host's block index"));
  // A real client on both: the same pixels as the local render, frame after frame.
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 16;
  auto mapped = MappedVolume::Open(path);
  REQUIRE(mapped.ok());
  Coordinator coordinator(opt);
  for (int f = 0; f < 2; ++f) {
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), volume, Scene(20 + 3 * f), &stats);
    CHECK(stats.servers_mapped == 2u);
    CHECK(stats.blocks_sent == 0);
  }
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("mapped; 18 of 18 blocks as this host's block index"));
  CHECK_THAT(test::ReadFileBytes(dir.file("b.log")), Catch::Contains("mapped; each block checked against its hash when first named"));
}

TEST_CASE("renderd checks each block of a mapped file against its hash before a cell reads it; one that differs "
          "drops the file's volume (ERROR 13); a file replaced after it was mapped is read anew",
          "[reference][renderd][security]") {
  const OnDisk file;
  const TempDir& dir = file.dir;
  const Volume& volume = file.volume;
  const std::string& path = file.path;
  const uint64_t size = file.size, offset = file.offset;
  REQUIRE(offset % 4096 == 0);  // WriteNrrd aligns raw voxels
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  const uint32_t kNoSource = static_cast<uint32_t>(xdr::WireError::kNoSource);
  {
    Peer peer(test::PortOf(sa));
    // A query whose hash of block 4 is not the file's: the volume is taken (blocks are checked
    // when first named), and the cell that names block 4 with that hash is refused.
    xdr::SourceQuery q = QueryFor(volume, {path, size, offset, 0});
    q.hashes[4][0] ^= 1;
    std::vector<uint8_t> reply;
    CHECK(peer.AskBody(xdr::EncodeSourceQuery(q, 2), 2, &reply).code == 0);
    xdr::CellRequest m = ByFile(volume, {path, size, offset, 0});
    REQUIRE(NameBlock(&m, 4, q.hashes[4]));
    const xdr::Error e = peer.Ask(m, 3);
    CHECK(e.code == kNoSource);
    CHECK_THAT(e.text, Catch::Contains("a block differs here from the client's copy"));
    // The right hashes: served (the volume taken again, or its blocks read per cell).
    CHECK(peer.AskBody(xdr::EncodeSourceQuery(QueryFor(volume, {path, size, offset, 0}), 4), 4).code == 0);
    CHECK(peer.Ask(ByFile(volume, {path, size, offset, 0}), 5).code == 0);
    // Outside the data root: ERROR 13, the connection goes on.
    const xdr::Error outside = peer.AskBody(xdr::EncodeSourceQuery(QueryFor(volume, {"/etc/passwd", size, offset, 0}), 6), 6);
    CHECK(outside.code == kNoSource);
    CHECK_THAT(outside.text, Catch::Contains("is not under this server's --data-root"));
    CHECK(peer.Ask(ByFile(volume, {path, size, offset, 0}), 7).code == 0);
  }
  {
    // Hashes for another number of blocks: malformed.
    Peer peer(test::PortOf(sa));
    xdr::SourceQuery q = QueryFor(volume, {path, size, offset, 0});
    q.hashes.pop_back();
    const xdr::Error e = peer.AskBody(xdr::EncodeSourceQuery(q, 2), 2);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kMalformed));
    CHECK_THAT(e.text, Catch::Contains("source_query.hashes"));
  }
  // Render, replace the file (write beside, rename over), render again: the new voxels.
  DistributedOptions opt;
  opt.servers = {sa};
  opt.cell_size = 32;
  const RenderSettings s = Scene(10);
  {
    auto mapped = MappedVolume::Open(path);
    REQUIRE(mapped.ok());
    Coordinator coordinator(opt);
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), volume, s, &stats);
  }
  Volume other = MakePhantom(PhantomKind::kSpheres, volume.dims, ScalarType::kU16).value();
  for (size_t i = 0; i < other.data.size(); i += 2) other.data[i + 1] = static_cast<uint8_t>(other.data[i + 1] | 0x08);
  REQUIRE(WriteNrrd(other, path, false).ok());
  auto mapped = MappedVolume::Open(path);
  REQUIRE(mapped.ok());
  Coordinator coordinator(opt);
  DistributedStats stats;
  CheckRendersAsLocal(&coordinator, mapped.value(), other, s, &stats);
  CHECK(stats.raw_bytes == 0);
}

// The files in the block cache's directory (renderd/index_cache.h).
std::vector<std::filesystem::path> CacheEntries() {
  std::vector<std::filesystem::path> entries;
  for (const auto& e : std::filesystem::directory_iterator(BlockIndexCacheDir())) entries.push_back(e.path());
  return entries;
}

// For the cache tests: a volume written as a mappable file, under a cache directory of its own.
struct CachedFile {
  TempDir dir;
  Volume volume;
  std::string path = WriteVolume(dir, &volume);
  CacheHome cache_home{dir.file("cache")};
  std::shared_ptr<const MappedVolume> Open() const {
    auto mapped = MappedVolume::Open(path);
    REQUIRE(mapped.ok());
    return mapped.value();
  }
  // Flips a bit near the end of a cache entry (in what it keeps, after its identity checks).
  static void Damage(const std::filesystem::path& entry) {
    std::string bytes = test::ReadFileBytes(entry.string());
    bytes[bytes.size() - 40] ^= 1;
    test::WriteFile(entry.string(), bytes);
  }
};

TEST_CASE("The block hashes of a mapped file are kept between runs and never used for another file or a damaged entry",
          "[reference]") {
  CachedFile file;
  const Volume& volume = file.volume;
  const BlockIndex truth = BuildBlockIndex(volume, kBlockSide, 1);
  const auto index_of = [&](bool* cached) { return MappedBlockIndex(*file.Open(), kBlockSide, 1, cached); };
  bool cached = true;
  CHECK(index_of(&cached).hashes == truth.hashes);
  CHECK_FALSE(cached);
  CHECK(index_of(&cached).hashes == truth.hashes);
  CHECK(cached);
  // One entry, private.
  const std::vector<std::filesystem::path> entries = CacheEntries();
  REQUIRE(entries.size() == 1);
  CHECK((std::filesystem::status(entries[0]).permissions() & std::filesystem::perms::others_read) ==
        std::filesystem::perms::none);
  // A damaged entry (a hash flipped, or cut short) is not used, and is replaced.
  CachedFile::Damage(entries[0]);  // in the last block's hash
  CHECK(index_of(&cached).hashes == truth.hashes);
  CHECK_FALSE(cached);
  const std::string bytes = test::ReadFileBytes(entries[0].string());
  test::WriteFile(entries[0].string(), bytes.substr(0, bytes.size() - 1));
  CHECK(index_of(&cached).hashes == truth.hashes);
  CHECK_FALSE(cached);
  CHECK(index_of(&cached).hashes == truth.hashes);
  CHECK(cached);
  // Another file at the same path (rewritten): computed again.
  Volume other = MakePhantom(PhantomKind::kSpheres, volume.dims, ScalarType::kU16).value();
  REQUIRE(WriteNrrd(other, file.path, false).ok());
  CHECK(index_of(&cached).hashes == BuildBlockIndex(other, kBlockSide, 1).hashes);
  CHECK_FALSE(cached);
}

TEST_CASE("The range of a mapped file is kept between runs and never used for another file or a damaged entry",
          "[reference]") {
  CachedFile file;
  const Volume& volume = file.volume;
  double tlo = 0, thi = 0;
  ComputeRange(volume, &tlo, &thi);
  REQUIRE(tlo < thi);
  const auto range_of = [&](bool* cached) {
    std::pair<double, double> r;
    MappedRange(*file.Open(), &r.first, &r.second, 1, cached);
    return r;
  };
  bool cached = true;
  CHECK(range_of(&cached) == std::make_pair(tlo, thi));
  CHECK_FALSE(cached);
  CHECK(range_of(&cached) == std::make_pair(tlo, thi));
  CHECK(cached);
  const std::vector<std::filesystem::path> entries = CacheEntries();
  REQUIRE(entries.size() == 1);
  // A damaged entry (a bit of the range flipped) is not used, and is replaced.
  CachedFile::Damage(entries[0]);
  CHECK(range_of(&cached) == std::make_pair(tlo, thi));
  CHECK_FALSE(cached);
  CHECK(range_of(&cached) == std::make_pair(tlo, thi));
  CHECK(cached);
  // Another file at the same path (rewritten, another range): computed again.
  Volume other = MakePhantom(PhantomKind::kSpheres, volume.dims, ScalarType::kU16).value();
  for (size_t i = 0; i < other.data.size(); i += 2) other.data[i + 1] = static_cast<uint8_t>(other.data[i + 1] | 0x40);
  REQUIRE(WriteNrrd(other, file.path, false).ok());
  double olo = 0, ohi = 0;
  ComputeRange(other, &olo, &ohi);
  REQUIRE(std::make_pair(olo, ohi) != std::make_pair(tlo, thi));
  CHECK(range_of(&cached) == std::make_pair(olo, ohi));
  CHECK_FALSE(cached);
}

TEST_CASE("POLY names a loaded file to render servers that read it, and renders the same pixels as locally",
          "[reference][poly][renderd][integration]") {
  TempDir dir;
  Volume volume;
  const std::string path = WriteVolume(dir, &volume);
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  poly::Engine engine;
  poly::Interpreter in(&engine, "ana");
  REQUIRE_THAT(in.Execute("load head " + path), Catch::StartsWith("ok head 80x72x56 u16"));
  REQUIRE_THAT(in.Execute("render head " + dir.file("local.png") + " 96x80"), Catch::StartsWith("ok wrote"));
  REQUIRE_THAT(in.Execute("render-on servers " + sa), Catch::StartsWith("ok rendering on 1 server"));
  REQUIRE_THAT(in.Execute("render head " + dir.file("servers.png") + " 96x80"), Catch::StartsWith("ok wrote"));
  CHECK(test::ReadFileBytes(dir.file("servers.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("source query") && Catch::Contains("mapped;"));
}

TEST_CASE("A mode 2 request round-trips; has_data 2 outside mode 2, a relative path or a file too small for the "
          "voxels are malformed",
          "[reference][xdr]") {
  Volume v = MakePhantom(PhantomKind::kSheppLogan, {40, 36, 20}, ScalarType::kI16).value();
  const xdr::CellRequest m = ByFile(v, {"/data/head.nrrd", 1000000, 312, 1});
  const auto body = xdr::EncodeCellRequest(m, 7);
  const auto decode = [](const std::vector<uint8_t>& b, xdr::CellRequest* out) {
    xdr::Decoder d(b.data(), b.size());
    xdr::Header h;
    REQUIRE(xdr::DecodeHeader(&d, &h));
    const bool ok = xdr::DecodeCellRequest(&d, out);
    return ok ? std::string() : d.status().message();
  };
  xdr::CellRequest out;
  REQUIRE(decode(body, &out).empty());
  CHECK(out.mode == 2);
  CHECK(out.source.path == "/data/head.nrrd");
  CHECK(out.source.size == 1000000);
  CHECK(out.source.offset == 312);
  CHECK(out.source.big_endian == 1);
  REQUIRE(out.blocks.size() == m.blocks.size());
  CHECK(std::all_of(out.blocks.begin(), out.blocks.end(), [](const xdr::WireBlock& b) { return b.has_data == 2; }));
  CHECK(xdr::EncodeCellRequest(out, 7) == body);
  const auto broken = [&](auto change) {
    xdr::CellRequest b = m;
    change(&b);
    xdr::CellRequest o;
    return decode(xdr::EncodeCellRequest(b, 7), &o);
  };
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->mode = 1; }), Catch::Contains("has_data") && Catch::Contains("mode 2"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->source.path = "data/head.nrrd"; }), Catch::Contains("absolute"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->source.size = 1000; }), Catch::Contains("cannot hold"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->source.offset = 2000000; }), Catch::Contains("cannot hold"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->source.big_endian = 2; }), Catch::Contains("big_endian"));
}

// ByFile's cell as a mode 3 request: its blocks by place, of the volume whose hashes are `hashes`.
xdr::CellRequest ByPlace(const Volume& v, const xdr::WireSource& source, const std::vector<xdr::BlockHash>& hashes) {
  const RenderSettings s = Scene(0);
  const ViewGeometry geo(v.dims, v.spacing, s.camera, s.width, s.height);
  const Rect cell{0, 0, s.width, s.height};
  const CellFootprint fp = ComputeFootprint(geo, v.dims, cell, StencilRadius(s));
  const BlockIndex index = BuildBlockIndex(v, kBlockSide, 1);
  return MakePlacedCellRequest(ViewOf(v), source, BlockListDigest(hashes), s, cell, fp, index, FootprintBlocks(fp, index),
                               xdr::Codec::kNone);
}

TEST_CASE("A mode 3 request names a file's blocks by place in runs: it round-trips and names ByFile's blocks; runs "
          "outside the grid, empty, out of order or overlapping, and mode 3 below version 4 are malformed",
          "[reference][xdr]") {
  // 200 x 180 x 100: 7 x 6 x 4 blocks, a whole view names most of them.
  const Volume v = MakePhantom(PhantomKind::kSheppLogan, {200, 180, 100}, ScalarType::kI16).value();
  const xdr::WireSource source{"/data/head.nrrd", 8000000, 352, 0};
  const BlockIndex index = BuildBlockIndex(v, kBlockSide, 1);
  const xdr::CellRequest m = ByPlace(v, source, index.hashes);
  const xdr::CellRequest named = ByFile(v, source);
  CHECK(m.mode == 3);
  CHECK(m.volume == BlockListDigest(index.hashes));
  CHECK(m.volume != BlockListDigest({index.hashes.begin(), index.hashes.end() - 1}));
  REQUIRE(named.blocks.size() > 40);
  CHECK(m.runs.size() * 4 < named.blocks.size());  // rows of the footprint, not blocks
  // The runs name the same blocks, with the same hashes once the list is known.
  const auto placed = PlacedBlocks(m, index.hashes, index.grid);
  REQUIRE(placed.size() == named.blocks.size());
  for (size_t k = 0; k < placed.size(); ++k) {
    INFO("block " << k);
    CHECK(placed[k].bx == named.blocks[k].bx);
    CHECK(placed[k].by == named.blocks[k].by);
    CHECK(placed[k].bz == named.blocks[k].bz);
    CHECK(placed[k].hash == named.blocks[k].hash);
    CHECK(placed[k].has_data == 0);
  }
  const auto body = xdr::EncodeCellRequest(m, 7);
  CHECK(body.size() * 10 < xdr::EncodeCellRequest(named, 7).size() * 3);
  const auto decode = [](const std::vector<uint8_t>& b, xdr::CellRequest* out, uint32_t version) {
    xdr::Decoder d(b.data(), b.size());
    xdr::Header h;
    REQUIRE(xdr::DecodeHeader(&d, &h));
    const bool ok = xdr::DecodeCellRequest(&d, out, version);
    return ok ? std::string() : d.status().message();
  };
  xdr::CellRequest out;
  REQUIRE(decode(body, &out, xdr::kMaxVersion).empty());
  CHECK(out.mode == 3);
  CHECK(out.blocks.empty());
  CHECK(out.volume == m.volume);
  CHECK(out.source.path == source.path);
  REQUIRE(out.runs.size() == m.runs.size());
  CHECK(xdr::EncodeCellRequest(out, 7) == body);
  const auto broken = [&](auto change, uint32_t version = xdr::kMaxVersion) {
    xdr::CellRequest b = m;
    change(&b);
    xdr::CellRequest o;
    return decode(xdr::EncodeCellRequest(b, 7, version), &o, version);
  };
  CHECK_THAT(broken([](xdr::CellRequest*) {}, 3), Catch::Contains("mode 3") && Catch::Contains("version 4"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->runs[0].bx1 = 8; }), Catch::Contains("outside the volume's 7x6x4 blocks"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->runs[0].by = 6; }), Catch::Contains("outside the volume"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->runs[0].bz = 4; }), Catch::Contains("outside the volume"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->runs[0].bx1 = b->runs[0].bx0; }), Catch::Contains("empty"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { std::swap(b->runs[0], b->runs[1]); }), Catch::Contains("runs ascend"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->runs.push_back(b->runs.back()); }), Catch::Contains("none overlaps"));
  CHECK_THAT(broken([](xdr::CellRequest* b) { b->source.path = "head.nrrd"; }), Catch::Contains("absolute"));
  // A count of runs the message does not hold is refused before anything is allocated.
  std::vector<uint8_t> lying = body;
  const auto runs_at = std::search(lying.begin(), lying.end(), m.volume.begin(), m.volume.end()) - lying.begin() + 32;
  lying[static_cast<size_t>(runs_at)] = 0x7f;
  CHECK_THAT(decode(lying, &out, xdr::kMaxVersion), Catch::Contains("cell.runs"));
}

TEST_CASE("renderd casts a mode 3 request only from the file volume its list of hashes names: none yet, another "
          "list or a dropped volume is ERROR 11; a block that differs is ERROR 13; a version 3 peer cannot send it",
          "[reference][renderd][security]") {
  const OnDisk file;
  const TempDir& dir = file.dir;
  const Volume& volume = file.volume;
  const xdr::WireSource source{file.path, file.size, file.offset, 0};
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  const uint32_t kMissing = static_cast<uint32_t>(xdr::WireError::kMissingData);
  const uint32_t kNoSource = static_cast<uint32_t>(xdr::WireError::kNoSource);
  const xdr::SourceQuery q = QueryFor(volume, source);
  {
    Peer peer(test::PortOf(sa));
    // Before any SOURCE_QUERY: nothing to name by place.
    xdr::Error e = peer.Ask(ByPlace(volume, source, q.hashes), 2);
    CHECK(e.code == kMissing);
    CHECK_THAT(e.text, Catch::Contains("holds no file's volume of that list of block hashes"));
    REQUIRE(peer.AskBody(xdr::EncodeSourceQuery(q, 3), 3).code == 0);
    // The same pixels as the request that names every block by hash.
    std::vector<uint8_t> by_hash, by_place, reply;
    peer.Ask(ByFile(volume, source), 4, &reply);
    REQUIRE(test::ErrorOf(reply, &by_hash).code == 0);
    peer.Ask(ByPlace(volume, source, q.hashes), 5, &reply);
    REQUIRE(test::ErrorOf(reply, &by_place).code == 0);
    CHECK(by_place == by_hash);
    // Another list of hashes (a client that saw another version of the file): not this volume.
    std::vector<xdr::BlockHash> other = q.hashes;
    other[4][0] ^= 1;
    e = peer.Ask(ByPlace(volume, source, other), 6);
    CHECK(e.code == kMissing);
    // A client that names that list: its block 4 is checked against the file when first named,
    // differs, and its volume is dropped; by place it is then gone too.
    xdr::SourceQuery bad = q;
    bad.hashes = other;
    REQUIRE(peer.AskBody(xdr::EncodeSourceQuery(bad, 7), 7).code == 0);
    e = peer.Ask(ByPlace(volume, source, other), 8);
    CHECK(e.code == kNoSource);
    CHECK_THAT(e.text, Catch::Contains("a block differs here from the client's copy"));
    CHECK(peer.Ask(ByPlace(volume, source, other), 9).code == kMissing);
    // The right list still renders.
    peer.Ask(ByPlace(volume, source, q.hashes), 10, &reply);
    REQUIRE(test::ErrorOf(reply, &by_place).code == 0);
    CHECK(by_place == by_hash);
  }
  {
    // A peer of version 3: mode 3 is malformed there, and the server goes on.
    test::RawConn conn(test::PortOf(sa));
    conn.Send(xdr::EncodeHello({1, 3, "client", "old"}, 1));
    REQUIRE(!conn.Receive().empty());
    conn.Send(xdr::EncodeCellRequest(ByPlace(volume, source, q.hashes), 2, 3));
    const auto reply = conn.Receive();
    REQUIRE(!reply.empty());
    std::vector<uint8_t> rgba;
    CHECK(test::ErrorOf(reply, &rgba).code == static_cast<uint32_t>(xdr::WireError::kMalformed));
  }
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("name='old' version=3"));
  // Served on: a new connection names the volume by place (it outlives the connections).
  Peer peer(test::PortOf(sa));
  std::vector<uint8_t> reply, rgba;
  peer.Ask(ByPlace(volume, source, q.hashes), 2, &reply);
  CHECK(test::ErrorOf(reply, &rgba).code == 0);
}

TEST_CASE("Data by reference: servers that took the file are named each cell's blocks by place; when the file is "
          "replaced under them mid-session, every frame still equals the local render of the client's voxels",
          "[reference][renderd][integration]") {
  const OnDisk file;
  const TempDir& dir = file.dir;
  Process a;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  auto mapped = MappedVolume::Open(file.path);
  REQUIRE(mapped.ok());
  DistributedOptions opt;
  opt.servers = {sa};
  opt.cell_size = 32;
  Coordinator coordinator(opt);
  for (int f = 0; f < 2; ++f) {
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), file.volume, Scene(20 + 3 * f), &stats);
    CHECK(stats.servers_mapped == 1);
    CHECK(stats.blocks_referenced > 0);
    CHECK(stats.blocks_by_place == stats.blocks_referenced);
    CHECK(stats.raw_bytes == 0);
  }
  // Another volume renamed over the file: the server drops the volume it mapped (the file
  // changed) and answers the cells named by place with ERROR 11; asked again, it maps the new file
  // and finds its blocks differ from the client's (ERROR 13); from then on it is sent the client's
  // voxels.
  Volume other = MakePhantom(PhantomKind::kSpheres, file.volume.dims, ScalarType::kU16).value();
  const std::string beside = dir.file("data/beside.nrrd");
  REQUIRE(WriteNrrd(other, beside, false).ok());
  std::filesystem::rename(beside, file.path);
  size_t resent = 0;
  for (int f = 2; f < 5; ++f) {
    INFO("frame " << f);
    DistributedStats stats;
    CheckRendersAsLocal(&coordinator, mapped.value(), file.volume, Scene(20 + 3 * f), &stats);
    resent += stats.resent;
    if (f == 4) {
      CHECK(stats.blocks_by_place == 0);
      CHECK(stats.servers_mapped == 0);
    }
  }
  CHECK(resent > 0);
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("holds no file's volume"));
}

TEST_CASE("shastra render --servers names a raw NRRD to servers that read it, sends a gzip one, and both equal the "
          "local render",
          "[reference][renderd][integration][cli]") {
  TempDir dir;
  Volume volume;
  const std::string raw = WriteVolume(dir, &volume);
  const std::string gz = dir.file("data/head-gz.nrrd");
  REQUIRE(WriteNrrd(volume, gz, true).ok());
  Process a, b;
  const std::string sa = StartServer(&a, dir, "a", {"--data-root", dir.file("data")});
  const std::string sb = StartServer(&b, dir, "b", {"--data-root", dir.file("data")});
  const std::vector<std::string> view = {"--size", "100x90", "--azimuth", "25", "--tf", "ct-skin"};
  const auto run = [&](std::vector<std::string> args) {
    args.insert(args.end(), view.begin(), view.end());
    return test::RunShastra(args);
  };
  auto local = run({"render", raw, "-o", dir.file("local.png")});
  REQUIRE(local.exit_code == 0);
  auto by_file = run({"render", raw, "-o", dir.file("file.png"), "--servers", sa + "," + sb, "--frames", "2", "--rotate",
                      "0", "--stats"});
  INFO(by_file.out << by_file.err);
  REQUIRE(by_file.exit_code == 0);
  CHECK_THAT(by_file.out, Catch::Contains("block hashes: computed"));
  auto again = run({"render", raw, "-o", dir.file("again.png"), "--servers", sa + "," + sb, "--stats"});
  REQUIRE(again.exit_code == 0);
  CHECK_THAT(again.out, Catch::Contains("block hashes: read from the cache"));
  CHECK(test::ReadFileBytes(dir.file("again.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK(test::ReadFileBytes(dir.file("file.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK_THAT(by_file.out, Catch::Contains("the servers read the voxels from " + std::filesystem::canonical(raw).string()));
  // A gzip file is read here and sent (what a server holds already, from the same voxels, not).
  auto sent = run({"render", gz, "-o", dir.file("gz.png"), "--servers", sa + "," + sb});
  REQUIRE(sent.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("gz.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK_THAT(sent.out, !Catch::Contains("the servers read the voxels"));
  Process c;  // a fresh server holds nothing: what --send-data sends is seen
  const std::string sc = StartServer(&c, dir, "c", {"--data-root", dir.file("data")});
  auto forced = run({"render", raw, "-o", dir.file("forced.png"), "--servers", sc, "--send-data"});
  REQUIRE(forced.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("forced.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK_THAT(forced.out, Catch::Contains("MB of voxels"));
  // A big-endian raw brick: the client and the servers swap its bytes alike (a fresh server: the
  // others hold these voxels already).
  Process d;
  const std::string sd = StartServer(&d, dir, "d", {"--data-root", dir.file("data")});
  std::vector<uint8_t> be = volume.data;
  SwapBytes(volume.type, be.data(), volume.voxel_count());
  const std::string brick = dir.file("data/head-be.raw");
  test::WriteFile(brick, std::string(be.begin(), be.end()));
  auto be_local = run({"render", brick, "--raw", "80x72x56:u16:be", "-o", dir.file("be-local.png")});
  REQUIRE(be_local.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("be-local.png")) == test::ReadFileBytes(dir.file("local.png")));
  auto be_file = run({"render", brick, "--raw", "80x72x56:u16:be", "-o", dir.file("be.png"), "--servers", sd});
  REQUIRE(be_file.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("be.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK_THAT(be_file.out, Catch::Contains("the servers read the voxels from"));
  auto misuse = run({"render", raw, "-o", dir.file("x.png"), "--send-data"});
  CHECK(misuse.exit_code == 2);
  CHECK_THAT(misuse.err, Catch::Contains("--send-data is for --servers"));
}

}  // namespace
TEST_CASE("A mapped file's grid, built slab by slab with the pages given back, is the grid of the whole",
          "[reference]") {
  TempDir dir;
  // 150 slices: two whole slabs of 64 and a short one, an odd number of blocks of 4 at the end.
  const Volume volume = MakePhantom(PhantomKind::kSheppLogan, {37, 30, 150}, ScalarType::kI16).value();
  const std::string path = dir.file("v.nrrd");
  REQUIRE(WriteNrrd(volume, path, false).ok());
  auto mapped = MappedVolume::Open(path);
  REQUIRE(mapped.ok());
  xdr::SourceQuery q;
  q.block_side = 32;
  q.scalar_type = static_cast<uint32_t>(volume.type);
  for (int a = 0; a < 3; ++a) q.dims[a] = volume.dims[a], q.spacing[a] = volume.spacing[a];
  q.source.path = mapped.value()->layout().path;
  q.source.size = mapped.value()->file().size();
  q.source.offset = mapped.value()->layout().offset;
  q.source.big_endian = mapped.value()->layout().big_endian ? 1 : 0;
  for (int threads : {1, 2}) {
    auto slabs = VolumeStore::FileGrid(q, mapped.value()->file(), threads);
    REQUIRE(slabs != nullptr);
    const auto whole = BlockGrid::Build(WholeBrick(volume), 1);
    CHECK(slabs->blocks == whole->blocks);
    CHECK(slabs->min == whole->min);
    CHECK(slabs->max == whole->max);
  }
  // The pages given back are read again as they are needed: the voxels are still there.
  CHECK(std::memcmp(mapped.value()->voxels(), volume.data.data(), volume.data.size()) == 0);
}

}  // namespace shastra
