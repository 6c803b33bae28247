// Integration: real `shastra renderd` processes on 127.0.0.1, real distributed renders.
#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <zstd.h>

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>
#include <sstream>

#include "renderd/client.h"
#include "renderd/protocol.h"
#include "volume/partition.h"
#include "tests/test_util.h"
#include "tests/wire_peer.h"
#include "volume/render.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {
namespace {

using test::ConnectLoopback;
using test::HeaderOf;
using test::Peer;
using test::Process;
using test::RawConn;
using test::TempDir;

std::string StartRenderd(Process* p, const TempDir& dir, const std::string& name, int threads = 1,
                         const std::vector<std::string>& extra = {}) {
  std::vector<std::string> args = {"--threads", std::to_string(threads)};
  args.insert(args.end(), extra.begin(), extra.end());
  args.insert(args.end(), {"--log-level", "debug"});  // (the tests read its per-cell lines)
  const std::string address = test::StartDaemon(p, "renderd", args, dir.file(name + ".log"));
  REQUIRE(!address.empty());
  return address;
}

struct Scene {
  Volume volume;
  RenderSettings settings;
};

Scene MakeScene(Shading shading) {
  Scene s;
  s.volume = MakePhantom(PhantomKind::kSheppLogan, {64, 64, 48}, ScalarType::kU16).value();
  s.settings.width = 96;
  s.settings.height = 80;
  s.settings.camera.azimuth = 30;
  s.settings.camera.elevation = 15;
  s.settings.shading = shading;
  TfContext ctx;
  ctx.data_max = 2500;
  s.settings.tf = ResolveTransferFunction("ct-skin", ctx).value();
  return s;
}

// A normal distributed render of the test scene through `server`.
std::vector<uint8_t> NormalRender(const std::string& server) {
  Scene scene = MakeScene(Shading::kZBuffer);
  DistributedOptions opt;
  opt.servers = {server};
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  return img->rgba;
}

// A raw socket to a server: sends bytes, reads whatever comes back until the server closes.
std::string RawExchange(int port, const std::vector<uint8_t>& bytes, bool close_write) {
  const int fd = ConnectLoopback(port);
  ::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL);
  if (close_write) ::shutdown(fd, SHUT_WR);
  std::string got;
  char buf[4096];
  while (true) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 10000) <= 0) break;
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    got.append(buf, static_cast<size_t>(n));
  }
  ::close(fd);
  return got;
}

// The text of the ERROR message inside a framed reply, or "" when there is none.
std::string ErrorIn(const std::string& reply) {
  if (reply.size() < 8) return "";
  std::vector<uint8_t> body(reply.begin() + 4, reply.end());
  xdr::Decoder d(body.data(), body.size());
  xdr::Header h;
  xdr::Error e;
  if (!xdr::DecodeHeader(&d, &h) || h.type != static_cast<uint32_t>(xdr::MsgType::kError) || !xdr::DecodeError(&d, &e)) return "";
  return e.text;
}

TEST_CASE("Distributed render through real renderd processes equals the local render", "[renderd][integration]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  for (Shading shading : {Shading::kZBuffer, Shading::kGradient}) {
    Scene scene = MakeScene(shading);
    auto local = RenderImage(scene.volume, scene.settings, 1);
    REQUIRE(local.ok());
    for (int variant = 0; variant < 4; ++variant) {
      DistributedOptions opt;
      opt.servers = variant == 0 ? std::vector<std::string>{sa} : std::vector<std::string>{sa, sb};
      opt.cell_size = variant == 3 ? 13 : 32;
      opt.codec = static_cast<xdr::Codec>(variant % 3);
      if (variant == 2) {
        opt.partition = DistributedOptions::Partition::kAdaptive;
        opt.bounds.min_bytes = 2 << 10, opt.bounds.max_bytes = 32 << 10, opt.bounds.min_side = 4;
      }
      DistributedStats stats;
      auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
      INFO("variant " << variant << " " << ShadingName(shading));
      REQUIRE(img.ok());
      CHECK(img->rgba == local->rgba);
      CHECK(stats.requeued == 0);
      CHECK(stats.cells > 4);
    }
  }
  // The servers log one line per event.
  const std::string log = test::ReadFileBytes(dir.file("a.log"));
  CHECK_THAT(log, Catch::Contains("renderd: connect") && Catch::Contains("renderd: cell ") && Catch::Contains("ms,"));
}

TEST_CASE("renderd logs events by default, every cell at --log-level debug, only errors at error, to --log FILE",
          "[renderd][integration][log]") {
  TempDir dir;
  const std::string file = test::WritePhantom(dir.file("p.nrrd"), 48, 48, 32);
  auto render = [&](const std::string& server) {
    auto r = test::RunShastra({"render", file, "--servers", server, "--frames", "5", "--size", "64x64", "-o",
                               dir.file("f-%d.png")});
    REQUIRE(r.exit_code == 0);
  };
  auto lines = [](const std::string& text, const std::string& part) {
    size_t n = 0;
    for (size_t at = text.find(part); at != std::string::npos; at = text.find(part, at + 1)) ++n;
    return n;
  };
  {
    Process p;  // the default: a start, a connection, its end; no line per cell
    const std::string s = test::StartDaemon(&p, "renderd", {"--threads", "1"}, dir.file("info.log"));
    REQUIRE(!s.empty());
    render(s);
    const std::string log = test::ReadFileBytes(dir.file("info.log"));
    CHECK(lines(log, "renderd: listening on") == 1);
    CHECK(lines(log, "renderd: connect ") >= 1);
    CHECK(lines(log, "renderd: cell ") == 0);
    CHECK(lines(log, "\n") < 10);
  }
  {
    Process p;  // debug, into a file: every cell there, nothing on stderr
    const std::string s = test::StartDaemon(&p, "renderd", {"--threads", "1", "--log-level", "debug", "--log",
                                                            dir.file("debug.log")}, dir.file("stderr.log"));
    REQUIRE(!s.empty());
    render(s);
    CHECK(test::Eventually([&] { return lines(test::ReadFileBytes(dir.file("debug.log")), "renderd: cell ") >= 5; }));
    CHECK(lines(test::ReadFileBytes(dir.file("debug.log")), "renderd: listening on") == 1);
    CHECK(test::ReadFileBytes(dir.file("stderr.log")).find("renderd: ") == std::string::npos);
  }
  {
    Process p;  // errors only: not even the start
    const std::string s = test::StartDaemon(&p, "renderd", {"--threads", "1", "--log-level", "error"}, dir.file("error.log"));
    REQUIRE(!s.empty());
    render(s);
    CHECK(test::ReadFileBytes(dir.file("error.log")).find("renderd: ") == std::string::npos);
  }
  auto bad = test::RunShastra({"renderd", "--listen", "127.0.0.1:0", "--log-level", "loud"});
  CHECK(bad.exit_code == 2);
  CHECK_THAT(bad.err, Catch::Contains("--log-level 'loud' is not error, info or debug"));
  auto nowhere = test::RunShastra({"renderd", "--listen", "127.0.0.1:0", "--log", dir.file("no/such/dir/r.log")});
  CHECK(nowhere.exit_code != 0);
  CHECK_THAT(nowhere.err, Catch::Contains(dir.file("no/such/dir/r.log")) && Catch::Contains("cannot open it"));
}

TEST_CASE("Views differing only in cutaways render in one pass per cell on real renderd, each as alone", "[renderd][integration][views]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  Cutaway box, plane;
  box.kind = Cutaway::Kind::kBox;
  box.v = {31.5, -1, 23.5, 64, 32, 48};
  plane.kind = Cutaway::Kind::kPlane;
  plane.v = {0.2, -0.9, 0.3, -8};
  const ViewCuts views = {{}, {box}, {plane}, {box, plane}};
  for (Shading shading : {Shading::kZBuffer, Shading::kGradient}) {
    Scene scene = MakeScene(shading);
    auto volume = std::make_shared<const Volume>(scene.volume);
    for (const bool cache : {true, false}) {
      DistributedOptions opt;
      opt.servers = {sa, sb};
      opt.cell_size = 24;
      opt.cache = cache;
      Coordinator coordinator(opt);
      DistributedStats stats;
      SharedSamples shared;
      auto imgs = coordinator.RenderViews(volume, scene.settings, views, &stats, &shared);
      INFO(ShadingName(shading) << (cache ? " blocks" : " footprints"));
      REQUIRE(imgs.ok());
      REQUIRE(imgs->size() == views.size());
      for (size_t v = 0; v < views.size(); ++v) {
        INFO("view " << v);
        RenderSettings one = scene.settings;
        one.cutaways = views[v];
        auto local = RenderImage(scene.volume, one, 1);
        REQUIRE(local.ok());
        CHECK(imgs.value()[v].rgba == local->rgba);
        CHECK(imgs.value()[v].depth == local->depth);
        // (A footprint brick has its own grid, so it skips differently: the same pixels, other counts.)
        if (cache) CHECK(imgs.value()[v].stats.samples == local->stats.samples);
      }
      CHECK(shared.shared > 0);
      CHECK(shared.evaluated < shared.wanted);
      CHECK(stats.requeued == 0);
    }
  }
  // One view is not "several": refused before anything is sent.
  Scene scene = MakeScene(Shading::kGradient);
  DistributedOptions opt;
  opt.servers = {sa};
  Coordinator one(opt);
  DistributedStats stats;
  auto lone = one.RenderViews(std::make_shared<const Volume>(scene.volume), scene.settings, {{}}, &stats);
  CHECK_THAT(lone.status().message(), Catch::Contains("several views at once: 2..16, not 1"));
}

TEST_CASE("Two renderd split a turning view by cache affinity: progress counts blocks, later frames send few",
          "[renderd][integration]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  // Big enough for the servers' parts to differ: 6 x 6 x 4 blocks of 32^3.
  Scene scene = MakeScene(Shading::kGradient);
  scene.volume = MakePhantom(PhantomKind::kSheppLogan, {192, 192, 128}, ScalarType::kU16).value();
  scene.settings.width = scene.settings.height = 128;
  scene.settings.camera.elevation = 0;
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 16;
  std::vector<FrameProgress> seen;
  opt.progress = [&](const FrameProgress& p) { seen.push_back(p); };
  Coordinator coordinator(opt);
  const auto volume = std::make_shared<const Volume>(scene.volume);
  std::vector<DistributedStats> frames;
  for (int f = 0; f < 3; ++f) {
    RenderSettings s = scene.settings;
    s.camera.azimuth += 3 * f;
    DistributedStats stats;
    seen.clear();
    auto img = coordinator.Render(volume, s, &stats);
    REQUIRE(img.ok());
    auto local = RenderImage(scene.volume, s, 1);
    REQUIRE(local.ok());
    CHECK(img->rgba == local->rgba);
    // Progress: every cell, the blocks sent as they went, the blocks in view.
    REQUIRE_FALSE(seen.empty());
    CHECK(seen.back().cells_done == stats.cells);
    CHECK(seen.back().cells == stats.cells);
    CHECK(seen.back().blocks_sent <= stats.blocks_sent);
    CHECK(seen.back().blocks_in_view > 0);
    for (size_t i = 1; i < seen.size(); ++i) CHECK(seen[i].cells_done > seen[i - 1].cells_done);
    // Both servers render (each its own band, or by stealing).
    CHECK(std::count(stats.cell_server.begin(), stats.cell_server.end(), 0) > 0);
    CHECK(std::count(stats.cell_server.begin(), stats.cell_server.end(), 1) > 0);
    frames.push_back(stats);
  }
  // Frame 0 sends the blocks in view to one server each, mostly (not to both); a 3 degree turn, few.
  INFO("blocks sent per frame " << frames[0].blocks_sent << ", " << frames[1].blocks_sent << ", " << frames[2].blocks_sent
                                << "; in view " << seen.back().blocks_in_view << "; frame 0 resent "
                                << frames[0].resent << " cells, stole " << frames[0].stolen);
  // (Without affinity each server fetches nearly all: twice the blocks in view. Stealing, which
  // depends on timing, adds some.)
  CHECK(frames[0].blocks_sent * 4 < 7 * seen.back().blocks_in_view);
  CHECK(frames[2].blocks_sent * 3 < frames[0].blocks_sent);
}

TEST_CASE("A renderd killed mid-frame has its cells re-queued and the image is unchanged", "[renderd][integration]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  Scene scene = MakeScene(Shading::kGradient);
  auto local = RenderImage(scene.volume, scene.settings, 1);
  REQUIRE(local.ok());
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 8;
  opt.in_flight = 1;
  bool killed = false;
  opt.progress = [&](const FrameProgress& p) {
    if (!killed && p.cells_done >= 3) {
      killed = true;
      b.Kill(SIGKILL);  // the second server dies while it holds a cell
    }
  };
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  CHECK(killed);
  CHECK(img->rgba == local->rgba);
  REQUIRE(stats.server_failures.size() == 1);
  CHECK_THAT(stats.server_failures[0], Catch::Contains(sb));
}

TEST_CASE("A renderd that stops answering times out and its cells go to the other server", "[renderd][integration]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  Scene scene = MakeScene(Shading::kZBuffer);
  const auto local = RenderImage(scene.volume, scene.settings, 1);
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 8;
  opt.in_flight = 1;
  opt.timeout_ms = 1500;  // far above a healthy 8x8 cell even on a loaded machine
  // A first frame with both, so that both are connected; then b stops (alive, connected, silent)
  // and the next frame begins by giving it a cell, which it never answers.
  Coordinator coordinator(opt);
  auto volume = std::make_shared<const Volume>(scene.volume);
  DistributedStats stats;
  REQUIRE(coordinator.Render(volume, scene.settings, &stats).ok());
  REQUIRE(stats.server_failures.empty());
  ::kill(b.pid(), SIGSTOP);
  auto img = coordinator.Render(volume, scene.settings, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == local->rgba);
  REQUIRE(stats.server_failures.size() == 1);
  CHECK_THAT(stats.server_failures[0], Catch::Contains(sb) && Catch::Contains("no answer for 1500 ms"));
  CHECK(stats.requeued >= 1);
  // Still stopped: the next frame does not wait for it — the other server does the work and the
  // frame ends as soon as its cells are in, with a note about the silent one.
  opt.timeout_ms = 60000;
  img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == local->rgba);
  for (int owner : stats.cell_server) CHECK(owner == 0);
  REQUIRE(stats.server_failures.size() == 1);
  CHECK_THAT(stats.server_failures[0], Catch::Contains(sb) && Catch::Contains("before the frame was done"));
  ::kill(b.pid(), SIGCONT);
}

TEST_CASE("With no render server left the render fails naming every server", "[renderd][integration]") {
  Scene scene = MakeScene(Shading::kNone);
  DistributedOptions opt;
  opt.servers = {"127.0.0.1:1", "127.0.0.1:2"};  // nothing listens there
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE_FALSE(img.ok());
  CHECK_THAT(img.status().message(),
             Catch::Contains("no render server left") && Catch::Contains("127.0.0.1:1") && Catch::Contains("127.0.0.1:2"));
}

TEST_CASE("renderd answers garbage, oversized and truncated frames with ERROR and keeps serving", "[renderd][integration]") {
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a");
  const int port = test::PortOf(sa);
  // Garbage that happens to frame as a record: bad magic.
  const std::string text = "GET / HTTP/1.0\r\n";
  std::vector<uint8_t> garbage = {0x80, 0x00, 0x00, static_cast<uint8_t>(text.size())};
  garbage.insert(garbage.end(), text.begin(), text.end());
  std::string reply = RawExchange(port, garbage, false);
  CHECK_THAT(ErrorIn(reply), Catch::Contains("not a SHASTRA peer"));
  // A length header far above the limit: refused before anything is allocated.
  reply = RawExchange(port, {0xff, 0xff, 0xff, 0xff, 1, 2, 3}, false);
  CHECK_THAT(ErrorIn(reply), Catch::Contains("exceeds the limit"));
  // A valid HELLO, then a truncated CELL_REQUEST: the connection is closed; no crash.
  auto hello = xdr::FrameRecord(xdr::EncodeHello({1, 1, "client", "test"}, 1));
  auto partial = hello;
  const auto req = xdr::FrameRecord(std::vector<uint8_t>(100, 0));
  partial.insert(partial.end(), req.begin(), req.begin() + 50);  // mark says 100, only 46 follow
  reply = RawExchange(port, partial, true);
  CHECK(reply.size() >= 8);  // the HELLO reply arrived
  // A HELLO with no common version gets an ERROR naming both ranges.
  reply = RawExchange(port, xdr::FrameRecord(xdr::EncodeHello({7, 9, "client", "future"}, 1)), false);
  const std::string ours = std::to_string(xdr::kMinVersion) + ".." + std::to_string(xdr::kMaxVersion);
  CHECK_THAT(ErrorIn(reply), Catch::Contains("7..9") && Catch::Contains(ours));
  // And a normal render through the same server still succeeds.
  const Scene scene = MakeScene(Shading::kZBuffer);
  CHECK(NormalRender(sa) == RenderImage(scene.volume, scene.settings, 1)->rgba);
}

TEST_CASE("renderd refuses a cell request for too many views or for one view, naming the field, and serves on",
          "[renderd][integration][security][views]") {
  TempDir dir;
  Process a;
  const std::string server = StartRenderd(&a, dir, "a");
  const int port = test::PortOf(server);
  Scene scene = MakeScene(Shading::kGradient);
  const ViewGeometry geo(scene.volume.dims, scene.volume.spacing, scene.settings.camera, scene.settings.width,
                         scene.settings.height);
  const Rect cell{32, 24, 32, 32};
  auto req = MakeCellRequest(scene.volume, scene.settings, cell, ComputeFootprint(geo, scene.volume.dims, cell, 1),
                             xdr::Codec::kRle0);
  for (const size_t n : {size_t{xdr::kMaxCellViews + 1}, size_t{1}, size_t{100000}}) {
    INFO(n << " views");
    req.views.assign(n, {});
    RawConn c(port);
    c.Send(xdr::EncodeHello({1, 3, "client", "hostile"}, 1));
    auto hello = c.Receive();
    REQUIRE(!hello.empty());
    CHECK(HeaderOf(hello).version == 3);
    c.Send(xdr::EncodeCellRequest(req, 2, 3));
    const auto reply = c.Receive();
    std::string framed(4, '\0');
    framed.append(reply.begin(), reply.end());
    CHECK_THAT(ErrorIn(framed), Catch::Contains("cell.views"));
  }
  // Two views on a version-3 connection: one result carrying both.
  req.views.assign(2, {});
  Cutaway box;
  box.kind = Cutaway::Kind::kBox;
  box.v = {31.5, -1, 23.5, 64, 32, 48};
  ViewsToWire({{}, {box}}, &req);
  RawConn c(port);
  c.Send(xdr::EncodeHello({1, 3, "client", "views"}, 1));
  REQUIRE(!c.Receive().empty());
  c.Send(xdr::EncodeCellRequest(req, 5, 3));
  const auto result = c.Receive();
  REQUIRE(!result.empty());
  xdr::Decoder d(result.data(), result.size());
  xdr::Header h;
  REQUIRE(xdr::DecodeHeader(&d, &h));
  REQUIRE(h.type == static_cast<uint32_t>(xdr::MsgType::kCellResult));
  xdr::CellResult res;
  REQUIRE(xdr::DecodeCellResult(&d, &res, 3));
  CHECK(res.more.size() == 1);
  CHECK(res.wanted > res.evaluated);
  // The daemon is still up and renders as before.
  CHECK(NormalRender(server) == NormalRender(server));
}

TEST_CASE("A version-1 client is served at version 1; version-2 messages are refused to it", "[renderd][integration]") {
  TempDir dir;
  Process a;
  const int port = test::PortOf(StartRenderd(&a, dir, "a"));
  Scene scene = MakeScene(Shading::kZBuffer);
  const ViewGeometry geo(scene.volume.dims, scene.volume.spacing, scene.settings.camera, scene.settings.width,
                         scene.settings.height);
  const Rect cell{32, 24, 32, 32};
  const auto req = MakeCellRequest(scene.volume, scene.settings, cell, ComputeFootprint(geo, scene.volume.dims, cell, 1),
                                   xdr::Codec::kRle0);
  {
    RawConn c(port);
    c.Send(xdr::EncodeHello({1, 1, "client", "old"}, 1));
    auto hello = c.Receive();
    REQUIRE(!hello.empty());
    CHECK(HeaderOf(hello).version == 1);
    c.Send(xdr::EncodeCellRequest(req, 2, 1));
    const auto result = c.Receive();
    REQUIRE(!result.empty());
    const xdr::Header h = HeaderOf(result);
    CHECK(h.version == 1);
    CHECK(h.type == static_cast<uint32_t>(xdr::MsgType::kCellResult));
    CHECK(h.request_id == 2);
  }
  {
    RawConn c(port);
    c.Send(xdr::EncodeHello({1, 1, "client", "old"}, 1));
    REQUIRE(!c.Receive().empty());
    auto query = xdr::EncodeCacheQuery({32, {}}, 3);
    xdr::StampVersion(&query, 1);
    c.Send(query);
    const auto reply = c.Receive();
    std::string framed(4, '\0');
    framed.append(reply.begin(), reply.end());
    CHECK_THAT(ErrorIn(framed), Catch::Contains("CACHE_QUERY") && Catch::Contains("protocol version 1"));
    CHECK(c.Receive().empty());  // and the connection is closed
  }
}

TEST_CASE("The block cache: later frames of a rotating view send a fraction of the first", "[renderd][integration]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  Scene scene = MakeScene(Shading::kGradient);
  auto volume = std::make_shared<const Volume>(scene.volume);
  std::vector<uint64_t> bytes[2];
  for (int cache = 0; cache < 2; ++cache) {
    DistributedOptions opt;
    opt.servers = {sa, sb};
    opt.cell_size = 24;
    opt.cache = cache == 1;
    Coordinator coordinator(opt);
    RenderSettings s = scene.settings;
    for (int frame = 0; frame < 4; ++frame) {
      s.camera.azimuth = 30 + 4 * frame;
      DistributedStats stats;
      auto img = coordinator.Render(volume, s, &stats);
      REQUIRE(img.ok());
      INFO("cache " << cache << " frame " << frame);
      CHECK(img->rgba == RenderImage(scene.volume, s, 1)->rgba);
      CHECK(stats.server_failures.empty());
      bytes[cache].push_back(stats.bytes_sent);
      if (cache == 1 && frame > 0) CHECK(stats.blocks_referenced > 0);
    }
  }
  // Which server gets which cell changes from frame to frame (whoever is free), so a server may
  // still need a few blocks it has not seen: compare the later frames together.
  uint64_t with = 0, without = 0;
  for (int frame = 1; frame < 4; ++frame) {
    INFO("frame " << frame << ": " << bytes[1][frame] << " bytes with the cache, " << bytes[0][frame] << " without");
    with += bytes[1][frame];
    without += bytes[0][frame];
    CHECK(bytes[1][frame] * 2 < bytes[0][frame]);
    CHECK(bytes[0][frame] * 2 > bytes[0][0]);  // without the cache every frame costs about the same
  }
  CHECK(with * 4 < without);
  // A new client of the same data (a second `shastra render`) learns what the servers hold.
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 24;
  DistributedStats stats;
  RenderSettings s = scene.settings;
  s.camera.azimuth = 30;
  auto img = RenderDistributed(*volume, s, opt, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == RenderImage(scene.volume, s, 1)->rgba);
  // Each cell goes to a server that holds its blocks; only a cell a free server steals from
  // a busy one (timing) may need a few it lacks. Without the query it would send them all.
  CHECK(stats.blocks_sent * 20 <= stats.blocks_referenced);
  CHECK(stats.bytes_sent * 5 < bytes[0][0]);
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("cache query") && Catch::Contains("blocks held"));
}

TEST_CASE("The client's picture of a server's cache evicts as the server does: a cache smaller than the volume, "
          "frames turning, no cell sent twice", "[renderd][integration]") {
  // The Coordinator names blocks it believes the server holds (its mirror of the server's LRU);
  // a wrong belief costs an ERROR (missing data) and the cell sent again: `resent`.
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a", 1, {"--cache-mb", "1"});
  auto volume = std::make_shared<const Volume>(MakePhantom(PhantomKind::kSheppLogan, {176, 176, 64}, ScalarType::kU8).value());
  RenderSettings s;
  s.width = 96, s.height = 96;
  s.camera.elevation = 20;
  TfContext ctx;
  ctx.data_max = 255;
  s.tf = ResolveTransferFunction("ct-soft", ctx).value();
  s.shading = Shading::kZBuffer;
  DistributedOptions opt;
  opt.servers = {sa};
  opt.cell_size = 24;
  Coordinator coordinator(opt);
  size_t sent = 0, referenced = 0;
  for (int frame = 0; frame < 6; ++frame) {
    s.camera.azimuth = 20 + 25 * frame;
    DistributedStats stats;
    auto img = coordinator.Render(volume, s, &stats);
    REQUIRE(img.ok());
    INFO("frame " << frame << ": " << stats.blocks_sent << " blocks sent, " << stats.blocks_referenced << " named");
    CHECK(stats.resent == 0);
    CHECK(img->rgba == RenderImage(*volume, s, 1)->rgba);
    if (frame > 0) sent += stats.blocks_sent, referenced += stats.blocks_referenced;
  }
  CHECK(sent > 0);        // the 1.9 MB volume does not fit: blocks were evicted and sent again
  CHECK(referenced > 0);  // and some stayed, named without their data
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), !Catch::Contains("missing data"));
}

TEST_CASE("A server that evicted blocks asks for them and the cell is sent again", "[renderd][integration]") {
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a", 1, {"--cache-mb", "1"});
  Scene scene = MakeScene(Shading::kZBuffer);  // 64x64x48 u16: 384 KiB
  auto first = std::make_shared<const Volume>(scene.volume);
  auto other = std::make_shared<Volume>(MakePhantom(PhantomKind::kSpheres, {128, 128, 64}, ScalarType::kU8).value());
  DistributedOptions opt;
  opt.servers = {sa};
  opt.cell_size = 32;
  Coordinator one(opt), two(opt);
  DistributedStats stats;
  REQUIRE(one.Render(first, scene.settings, &stats).ok());
  CHECK(stats.resent == 0);
  // Another client's 1 MiB volume pushes the first one's blocks out of the 1 MiB cache.
  RenderSettings wide = scene.settings;
  wide.camera.zoom = 1.5;
  REQUIRE(two.Render(other, wide, &stats).ok());
  auto img = one.Render(first, scene.settings, &stats);
  REQUIRE(img.ok());
  CHECK(stats.resent > 0);
  CHECK(img->rgba == RenderImage(scene.volume, scene.settings, 1)->rgba);
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("missing data"));
}

TEST_CASE("A cell one server refuses (ERROR) goes to another; a cell every server refuses fails the render", "[renderd][integration]") {
  TempDir dir;
  Process a, b, c;
  // a refuses cells whose brick needs more than 1 MiB; b takes anything.
  const std::string sa = StartRenderd(&a, dir, "a", 1, {"--max-cell-mb", "1"}), sb = StartRenderd(&b, dir, "b");
  Scene scene = MakeScene(Shading::kGradient);
  scene.volume = MakePhantom(PhantomKind::kSheppLogan, {128, 128, 96}, ScalarType::kU16).value();  // 3 MiB
  scene.settings.width = scene.settings.height = 128;
  auto local = RenderImage(scene.volume, scene.settings, 1);
  REQUIRE(local.ok());
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.partition = DistributedOptions::Partition::kAdaptive;
  opt.bounds.min_bytes = 1 << 10, opt.bounds.max_bytes = 1 << 20, opt.bounds.min_side = 8;
  opt.in_flight = 1;
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == local->rgba);
  CHECK(stats.server_failures.empty());  // a refused cell does not drop the server
  REQUIRE_FALSE(stats.cell_errors.empty());
  CHECK_THAT(stats.cell_errors[0], Catch::Contains(sa) && Catch::Contains("--max-cell-mb"));
  CHECK(std::count(stats.cell_server.begin(), stats.cell_server.end(), 0) > 0);  // a still rendered the small ones
  CHECK(std::count(stats.cell_server.begin(), stats.cell_server.end(), 1) > 0);
  // With only refusing servers, the render stops with the reason: no hang.
  const std::string sc = StartRenderd(&c, dir, "c", 1, {"--max-cell-mb", "1"});
  opt.servers = {sa, sc};
  img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE_FALSE(img.ok());
  CHECK_THAT(img.status().message(), Catch::Contains("refused by every render server") && Catch::Contains(sa) &&
                                         Catch::Contains(sc) && Catch::Contains("--max-cell-mb"));
}

// ---- Hostile clients (issue 13, items 1-3) --------------------------------------------------------

// The daemon's resident memory (VmRSS) in MiB; -1 when it is gone.
long RssMiB(int pid) {
  const long kb = test::ProcStatusKb(pid, "VmRSS");
  return kb < 0 ? -1 : kb / 1024;
}

// What runs before ./shastra renderd in these tests: SHASTRA_RENDERD_PREFIX (e.g. "valgrind -q
// --error-exitcode=99") to run the hostile sequences under a memory checker by hand.
std::vector<std::string> RenderdPrefix() {
  std::vector<std::string> out;
  const char* env = std::getenv("SHASTRA_RENDERD_PREFIX");
  std::istringstream words(env ? env : "");
  for (std::string w; words >> w;) out.push_back(w);
  return out;
}

// A one-cell request for a volume of `dims` without voxels yet: the view of a 4x4 image.
xdr::CellRequest HostileBase(int64_t dx, int64_t dy, int64_t dz, ScalarType type = ScalarType::kU8) {
  RenderSettings s;
  s.width = s.height = 4;
  TfContext ctx;
  ctx.data_max = 255;
  s.tf = ResolveTransferFunction("grey", ctx).value();
  xdr::CellRequest m;
  SettingsToWire(s, &m);
  m.scalar_type = static_cast<uint32_t>(type);
  m.dims[0] = dx, m.dims[1] = dy, m.dims[2] = dz;
  for (double& v : m.spacing) v = 1;
  m.x = m.y = 0, m.w = m.h = 4;
  m.codec = static_cast<uint32_t>(xdr::Codec::kNone);
  return m;
}

// A zstd frame of `raw` zero bytes that does not say its content size (a streaming encoder's).
std::vector<uint8_t> ZstdWithoutSize(size_t raw) {
  std::vector<uint8_t> zeros(raw, 0), out(ZSTD_compressBound(raw) + 64);
  ZSTD_CCtx* cctx = ZSTD_createCCtx();
  ZSTD_CCtx_setParameter(cctx, ZSTD_c_contentSizeFlag, 0);
  ZSTD_inBuffer in{zeros.data(), zeros.size(), 0};
  ZSTD_outBuffer o{out.data(), out.size(), 0};
  REQUIRE(ZSTD_compressStream2(cctx, &o, &in, ZSTD_e_end) == 0);
  ZSTD_freeCCtx(cctx);
  out.resize(o.pos);
  REQUIRE(ZSTD_getFrameContentSize(out.data(), out.size()) == ZSTD_CONTENTSIZE_UNKNOWN);
  return out;
}

TEST_CASE("Decode refuses a size its coded bytes cannot hold before allocating; a zstd stream cannot outgrow "
          "its declared size", "[xdr][security]") {
  const std::vector<uint8_t> frame = ZstdWithoutSize(1 << 20);
  {
    test::AddressSpaceLimit limit(256);  // 4 GiB could not be allocated here
    auto r = xdr::Decode(xdr::Codec::kZstd, frame.data(), frame.size(), uint64_t{4} << 30, 1);
    REQUIRE_FALSE(r.ok());
    CHECK(r.status().code() == Code::kTooLarge);
    CHECK_THAT(r.status().message(), Catch::Contains("cannot hold") && Catch::Contains("4294967296"));
    for (xdr::Codec c : {xdr::Codec::kRle0, xdr::Codec::kNone}) {
      CHECK(xdr::Decode(c, frame.data(), frame.size(), uint64_t{4} << 30, 4).status().code() == Code::kTooLarge);
    }
  }
  auto ok = xdr::Decode(xdr::Codec::kZstd, frame.data(), frame.size(), 1 << 20, 1);
  REQUIRE(ok.ok());
  CHECK(ok->size() == size_t{1} << 20);
  auto shorter = xdr::Decode(xdr::Codec::kZstd, frame.data(), frame.size(), (1 << 20) - 1, 1);
  REQUIRE_FALSE(shorter.ok());
  CHECK_THAT(shorter.status().message(), Catch::Contains("more than"));
  auto longer = xdr::Decode(xdr::Codec::kZstd, frame.data(), frame.size(), (1 << 20) + 100, 1);
  REQUIRE_FALSE(longer.ok());
  CHECK_THAT(longer.status().message(), Catch::Contains("decodes to 1048576 bytes"));
  auto cut = xdr::Decode(xdr::Codec::kZstd, frame.data(), frame.size() - 2, 1 << 20, 1);
  CHECK_FALSE(cut.ok());
  // What the encoders write stays within the ratio: 16 MiB of zero floats, and of zero bytes.
  const std::vector<uint8_t> zeros(16 << 20, 0);
  for (xdr::Codec c : {xdr::Codec::kRle0, xdr::Codec::kZstd}) {
    for (int vs : {1, 2, 4}) {
      const auto enc = xdr::Encode(c, zeros.data(), zeros.size(), vs);
      CHECK(enc.size() * xdr::kMaxCodecRatio >= zeros.size());
      auto dec = xdr::Decode(c, enc.data(), enc.size(), zeros.size(), vs);
      REQUIRE(dec.ok());
      CHECK(dec.value() == zeros);
    }
  }
}


TEST_CASE("renderd refuses bricks its request cannot fill and zstd sizes its bytes cannot hold, with ERROR 10, "
          "in bounded memory", "[renderd][security]") {
  TempDir dir;
  Process a;
  const std::string sa = test::StartDaemon(&a, "renderd", {"--threads", "2"}, dir.file("a.log"), "127.0.0.1:0",
                                           RenderdPrefix());
  REQUIRE(!sa.empty());
  const std::vector<uint8_t> before = NormalRender(sa);
  const long rss_before = RssMiB(a.pid());
  Peer peer(test::PortOf(sa));
  const uint32_t too_large = static_cast<uint32_t>(xdr::WireError::kTooLarge);
  constexpr int64_t kSide = int64_t{1} << 20;
  // Mode 0: two one-voxel rectangles at opposite corners of a 2^20 x 2^20 x 2 volume (468 bytes).
  xdr::CellRequest corners = HostileBase(kSide, kSide, 2);
  corners.slices = {{0, 0, 1, 1}, {kSide - 1, kSide - 1, kSide, kSide}};
  corners.raw_size = 2;
  corners.data = {7, 9};
  xdr::Error e = peer.Ask(corners, 2);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("--max-cell-mb"));
  // The same corners in a volume whose box fits the cap: refused as far larger than its voxels.
  xdr::CellRequest sparse = HostileBase(8192, 8192, 2);
  sparse.slices = {{0, 0, 1, 1}, {8191, 8191, 8192, 8192}};
  sparse.raw_size = 2;
  sparse.data = {7, 9};
  e = peer.Ask(sparse, 3);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("fill only 2 of them") && Catch::Contains("bounding box"));
  // Mode 1: a 2^20-cube box with no blocks at all.
  xdr::CellRequest empty = HostileBase(kSide, kSide, kSide);
  empty.mode = 1;
  empty.block_side = 32;
  empty.box[3] = empty.box[4] = empty.box[5] = kSide;
  e = peer.Ask(empty, 4);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("--max-cell-mb"));
  // A 17-byte-class zstd frame without a content size that declares 4 GiB, then 1 GiB.
  const std::vector<uint8_t> bomb = ZstdWithoutSize(1 << 16);
  xdr::CellRequest full = HostileBase(1024, 1024, 1024);
  full.codec = static_cast<uint32_t>(xdr::Codec::kZstd);
  for (int64_t z = 0; z < 1024; ++z) full.slices.push_back({0, 0, 1024, 1024});
  full.raw_size = uint64_t{1} << 30;
  full.data = bomb;
  e = peer.Ask(full, 5);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("cell.data: zstd: " + std::to_string(bomb.size()) + " coded bytes cannot hold"));
  xdr::CellRequest wide = HostileBase(65536, 65536, 1);
  wide.codec = static_cast<uint32_t>(xdr::Codec::kZstd);
  wide.slices = {{0, 0, 65536, 65536}};
  wide.raw_size = uint64_t{4} << 30;
  wide.data = bomb;
  e = peer.Ask(wide, 6);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("--max-cell-mb"));
  // Mode 1 blocks of 256^3 declared by the same small frame.
  xdr::CellRequest blocks = HostileBase(512, 512, 512);
  blocks.mode = 1;
  blocks.codec = static_cast<uint32_t>(xdr::Codec::kZstd);
  blocks.block_side = 256;
  blocks.box[3] = blocks.box[4] = blocks.box[5] = 512;
  for (uint32_t k = 0; k < 8; ++k) {
    xdr::WireBlock b;
    b.bx = k & 1, b.by = k >> 1 & 1, b.bz = k >> 2;
    b.has_data = 1;
    b.raw_size = 256 * 256 * 256;
    b.data = bomb;
    blocks.blocks.push_back(b);
  }
  e = peer.Ask(blocks, 7);
  CHECK(e.code == too_large);
  CHECK_THAT(e.text, Catch::Contains("cell.blocks.data: zstd:") && Catch::Contains("cannot hold"));
  // The same connection and the server go on; nothing above was allocated.
  CHECK(peer.Ask(HostileBase(4, 4, 4), 8).code == 0);  // a cell that sees no voxels: its (empty) result
  const long rss = RssMiB(a.pid());
  INFO("renderd VmRSS " << rss_before << " MiB before the hostile requests, " << rss << " MiB after");
  CHECK(rss_before > 0);
  CHECK(rss > 0);  // still running
  CHECK(rss < rss_before + 64);  // what they declared: 1, 4, 128 MiB and 2^60 voxels
  CHECK(NormalRender(sa) == before);
  const std::string log = test::ReadFileBytes(dir.file("a.log"));
  CHECK_THAT(log, Catch::Contains("cells up to 1024 MiB") && Catch::Contains("refused (error)"));
}

// Mode 1: the blocks of `box` of a volume of `dims`, block side `side`, each with its data (zeros).
xdr::CellRequest ZeroBlocks(const int64_t dims[3], uint32_t side, const int64_t box[6], ScalarType type = ScalarType::kU8) {
  xdr::CellRequest m = HostileBase(dims[0], dims[1], dims[2], type);
  m.mode = 1;
  m.block_side = side;
  std::copy(box, box + 6, m.box);
  for (int64_t bz = box[2] / side; bz <= (box[5] - 1) / side; ++bz)
    for (int64_t by = box[1] / side; by <= (box[4] - 1) / side; ++by)
      for (int64_t bx = box[0] / side; bx <= (box[3] - 1) / side; ++bx) {
        xdr::WireBlock b;
        b.bx = static_cast<uint32_t>(bx), b.by = static_cast<uint32_t>(by), b.bz = static_cast<uint32_t>(bz);
        const auto ext = xdr::BlockExtent(m.dims, side, b.bx, b.by, b.bz);
        const std::vector<uint8_t> raw(static_cast<size_t>(ext[0] * ext[1] * ext[2]) * ScalarSize(type), 0);
        b.hash = HashBlock(type, ext, raw.data(), raw.size());
        b.has_data = 1;
        b.raw_size = raw.size();
        b.data = xdr::Encode(xdr::Codec::kNone, raw.data(), raw.size(), static_cast<int>(ScalarSize(type)));
        m.blocks.push_back(std::move(b));
      }
  return m;
}

TEST_CASE("renderd answers a brick it cannot allocate with ERROR 10 and does not abort", "[renderd][security]") {
  TempDir dir;
  Process a;
  // Started under an address-space limit 400 MiB above what it maps when idle.
  Process probe;
  const std::string sp = StartRenderd(&probe, dir, "probe");
  std::ifstream statm("/proc/" + std::to_string(probe.pid()) + "/statm");
  unsigned long long pages = 0;
  REQUIRE(statm >> pages);
  const unsigned long long limit = pages * static_cast<unsigned long long>(::sysconf(_SC_PAGESIZE)) + (400ull << 20);
  const std::string sa = test::StartDaemon(&a, "renderd", {"--threads", "1"}, dir.file("a.log"), "127.0.0.1:0",
                                           {"/usr/bin/prlimit", "--as=" + std::to_string(limit)});
  REQUIRE(!sa.empty());
  const std::vector<uint8_t> before = NormalRender(sa);
  Peer peer(test::PortOf(sa));
  // A 1024 x 1024 x 960 u8 brick (960 MiB, within --max-cell-mb 1024) whose corner blocks carry
  // enough voxels to be served: it cannot be allocated under the limit.
  const int64_t dims[3] = {1024, 1024, 960}, corner[6] = {0, 0, 0, 128, 64, 32};
  xdr::CellRequest big = ZeroBlocks(dims, 32, corner);
  for (int a2 = 0; a2 < 3; ++a2) big.box[a2 + 3] = dims[a2];
  const xdr::Error e = peer.Ask(big, 2);
  CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kTooLarge));
  CHECK_THAT(e.text, Catch::Contains("could not allocate") && Catch::Contains("960 MiB"));
  CHECK(NormalRender(sa) == before);
  CHECK_THAT(test::ReadFileBytes(dir.file("a.log")), Catch::Contains("could not allocate"));
}

TEST_CASE("renderd refuses cells beyond --max-queued per connection with ERROR 12 and answers every request",
          "[renderd][security]") {
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a", 1, {"--max-queued", "2"});
  Scene scene = MakeScene(Shading::kGradient);
  scene.settings.width = scene.settings.height = 256;
  const ViewGeometry geo(scene.volume.dims, scene.volume.spacing, scene.settings.camera, scene.settings.width,
                         scene.settings.height);
  const Rect cell{0, 0, 256, 256};
  const auto req = MakeCellRequest(scene.volume, scene.settings, cell, ComputeFootprint(geo, scene.volume.dims, cell, 2),
                                   xdr::Codec::kRle0);
  Peer peer(test::PortOf(sa));
  std::vector<uint8_t> first;
  REQUIRE(peer.Ask(req, 2, &first).code == 0);
  // 24 requests in one write: the loop reads them before the one worker finishes the first two.
  std::vector<uint8_t> burst;
  for (uint32_t id = 10; id < 34; ++id) {
    const auto rec = xdr::FrameRecord(xdr::EncodeCellRequest(req, id));
    burst.insert(burst.end(), rec.begin(), rec.end());
  }
  peer.conn.SendRaw(burst);
  int results = 0, refused = 0;
  for (int k = 0; k < 24; ++k) {
    const auto reply = peer.conn.Receive();
    REQUIRE(!reply.empty());
    if (const xdr::Error e = test::ErrorOf(reply); e.code != 0) {
      CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kRefused));
      CHECK_THAT(e.text, Catch::Contains("--max-queued 2") && Catch::Contains("wait for their results"));
      ++refused;
    } else {
      ++results;
    }
  }
  CHECK(results >= 2);
  CHECK(refused > 0);
  CHECK(results + refused == 24);
  // Afterwards the same request gets the same bytes.
  std::vector<uint8_t> again;
  REQUIRE(peer.Ask(req, 40, &again).code == 0);
  // The result carries the request id and the render's timing: compare the pixels.
  xdr::CellResult r1, r2;
  xdr::Decoder d1(first.data(), first.size()), d2(again.data(), again.size());
  xdr::Header h1, h2;
  REQUIRE((xdr::DecodeHeader(&d1, &h1) && xdr::DecodeCellResult(&d1, &r1)));
  REQUIRE((xdr::DecodeHeader(&d2, &h2) && xdr::DecodeCellResult(&d2, &r2)));
  CHECK(r1.rgba == r2.rgba);
  CHECK(r1.depth == r2.depth);
}

TEST_CASE("renderd answers a cached hash named at another position, extent or type with ERROR and copies nothing",
          "[renderd][security]") {
  TempDir dir;
  Process a;
  // --cache-mb 64: the 257^3 volume has no assembled slot (the mode-1 copy path); the 33^3 one has.
  const std::string sa = test::StartDaemon(&a, "renderd", {"--threads", "1", "--cache-mb", "64"}, dir.file("a.log"),
                                           "127.0.0.1:0", RenderdPrefix());
  REQUIRE(!sa.empty());
  const std::vector<uint8_t> before = NormalRender(sa);
  Peer peer(test::PortOf(sa));
  uint32_t id = 2;
  for (uint32_t side : {32u, 256u}) {
    INFO("block side " << side);
    const int64_t n = side + 1, dims[3] = {n, n, n};
    // The one-voxel edge block (1,1,1), with its data: served.
    const int64_t edge_box[6] = {side, side, side, n, n, n};
    const xdr::CellRequest edge = ZeroBlocks(dims, side, edge_box);
    REQUIRE(edge.blocks.size() == 1);
    CHECK(peer.Ask(edge, id++).code == 0);
    // The same hash named for the inner block (0,0,0), without data.
    const int64_t inner_box[6] = {0, 0, 0, side, side, side};
    xdr::CellRequest inner = ZeroBlocks(dims, side, inner_box);
    inner.blocks[0].hash = edge.blocks[0].hash;
    inner.blocks[0].has_data = 0, inner.blocks[0].raw_size = 0, inner.blocks[0].data.clear();
    xdr::Error e = peer.Ask(inner, id++);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kRenderFailed));
    CHECK_THAT(e.text, Catch::Contains("block 0,0,0") && Catch::Contains("sent as u8 1x1x1") &&
                           Catch::Contains("not u8 " + std::to_string(side) + "x"));
    // The same position, named as another scalar type.
    xdr::CellRequest typed = edge;
    typed.scalar_type = static_cast<uint32_t>(ScalarType::kF32);
    typed.blocks[0].has_data = 0, typed.blocks[0].raw_size = 0, typed.blocks[0].data.clear();
    e = peer.Ask(typed, id++);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kRenderFailed));
    CHECK_THAT(e.text, Catch::Contains("sent as u8 1x1x1, not f32 1x1x1"));
    // A block of the same request named again, at another place and of another extent: the
    // whole volume's blocks, the edge block first with its data, the inner one by its hash.
    const int64_t all_box[6] = {0, 0, 0, n, n, n};
    xdr::CellRequest mixed = ZeroBlocks(dims, side, all_box);
    REQUIRE(mixed.blocks.size() == 8);
    std::swap(mixed.blocks[0], mixed.blocks[7]);  // (1,1,1), 1x1x1, first
    mixed.blocks[7].hash = mixed.blocks[0].hash;  // (0,0,0) named as the edge block
    mixed.blocks[7].has_data = 0, mixed.blocks[7].raw_size = 0, mixed.blocks[7].data.clear();
    e = peer.Ask(mixed, id++);
    CHECK(e.code == static_cast<uint32_t>(xdr::WireError::kRenderFailed));
    CHECK_THAT(e.text, Catch::Contains("block 0,0,0") && Catch::Contains("was sent as u8 1x1x1, not u8 " + std::to_string(side)));
    // The block named twice in one request.
    xdr::CellRequest twice = edge;
    twice.blocks.push_back(twice.blocks[0]);
    e = peer.Ask(twice, id++);
    CHECK_THAT(e.text, Catch::Contains("listed twice"));
    // And the right reference still works.
    xdr::CellRequest ref = edge;
    ref.blocks[0].has_data = 0, ref.blocks[0].raw_size = 0, ref.blocks[0].data.clear();
    CHECK(peer.Ask(ref, id++).code == 0);
  }
  CHECK(NormalRender(sa) == before);
}

TEST_CASE("shastra render --servers writes the local render's PNG, the partition image and a summary", "[renderd][integration][cli]") {
  TempDir dir;
  Process a, b;
  const std::string sa = StartRenderd(&a, dir, "a"), sb = StartRenderd(&b, dir, "b");
  auto ph = test::RunShastra({"phantom", "--size", "64x64x40", "-o", dir.file("p.nrrd")});
  REQUIRE(ph.exit_code == 0);
  const std::vector<std::string> view = {"--size", "120x100", "--azimuth", "20", "--shading", "zbuffer"};
  auto args = [&](std::vector<std::string> a) {
    a.insert(a.end(), view.begin(), view.end());
    return a;
  };
  auto local = test::RunShastra(args({"render", dir.file("p.nrrd"), "-o", dir.file("local.png")}));
  REQUIRE(local.exit_code == 0);
  auto dist = test::RunShastra(args({"render", dir.file("p.nrrd"), "-o", dir.file("dist-%d.png"), "--servers", sa + "," + sb,
                                     "--partition", "adaptive:4,64", "--codec", "zstd", "--frames", "3", "--rotate", "0",
                                     "--stats", "--show-partition", dir.file("cells.png")}));
  INFO(dist.err);
  REQUIRE(dist.exit_code == 0);
  CHECK(test::ReadFileBytes(dir.file("dist-2.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK(test::ReadFileBytes(dir.file("dist-0.png")) == test::ReadFileBytes(dir.file("local.png")));
  CHECK(test::DrawnOver(dir.file("cells.png"), dir.file("local.png")));
  CHECK_THAT(dist.out, Catch::Contains("on 2 servers") && Catch::Contains("frame 1:") &&
                           Catch::Contains("later median") && Catch::Contains("block cache on"));
  auto bad = test::RunShastra({"render", dir.file("p.nrrd"), "-o", dir.file("x.png"), "--servers", "127.0.0.1:1"});
  CHECK(bad.exit_code == 1);
  CHECK_THAT(bad.err, Catch::Contains("127.0.0.1:1") && Catch::Contains("no render server left"));
}

TEST_CASE("shastra render --show-partition on a mirrored grid tints the cells where the image shows them", "[renderd][integration][cli]") {
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a");
  auto ph = test::RunShastra({"phantom", "--size", "48x48x32", "-o", dir.file("p.nrrd")});
  REQUIRE(ph.exit_code == 0);
  // Panned so that the volume lies in one side of the image: its cells are on that side of the
  // cast, and on the other side of the image a left-handed grid (RPS) is shown flipped.
  const std::vector<std::string> view = {"--size", "160x100", "--pan", "-40,0", "--orient", "RPS"};
  std::vector<std::string> args = {"render", dir.file("p.nrrd"), "-o", dir.file("d.png"), "--servers", sa,
                                   "--show-partition", dir.file("cells.png")};
  args.insert(args.end(), view.begin(), view.end());
  auto dist = test::RunShastra(args);
  INFO(dist.err);
  REQUIRE(dist.exit_code == 0);
  auto shown = xs::ReadPng(dir.file("d.png")), cells = xs::ReadPng(dir.file("cells.png"));
  REQUIRE((shown.ok() && cells.ok()));
  // Every pixel where the volume is shown lies in a tinted cell; the lit part is to one side.
  size_t lit = 0, untinted = 0;
  double sum_x = 0;
  for (int y = 0; y < shown->height; ++y)
    for (int x = 0; x < shown->width; ++x) {
      const uint8_t* p = shown->pixel(x, y);
      if (p[0] + p[1] + p[2] < 30) continue;
      ++lit, sum_x += x;
      if (std::memcmp(p, cells->pixel(x, y), 3) == 0) ++untinted;
    }
  REQUIRE(lit > 100);
  CHECK(std::abs(sum_x / static_cast<double>(lit) - shown->width / 2.0) > 20);
  CHECK(untinted == 0);
}

}  // namespace
}  // namespace shastra
