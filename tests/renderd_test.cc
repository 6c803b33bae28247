// Integration: real `shastra renderd` processes on 127.0.0.1, real distributed renders.
#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstring>

#include "poly/coordinator.h"
#include "tests/test_util.h"
#include "volume/render.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {
namespace {

using test::Process;
using test::TempDir;

std::string StartRenderd(Process* p, const TempDir& dir, const std::string& name, int threads = 1) {
  const std::string line =
      p->Start({"renderd", "--listen", "127.0.0.1:0", "--threads", std::to_string(threads)}, "renderd listening on ",
               dir.file(name + ".log"));
  REQUIRE(!line.empty());
  return "127.0.0.1:" + std::to_string(test::PortOf(line));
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

// A raw socket to a server: sends bytes, reads whatever comes back until the server closes.
std::string RawExchange(int port, const std::vector<uint8_t>& bytes, bool close_write) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  REQUIRE(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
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
  opt.progress = [&](size_t done, size_t, uint64_t) {
    if (!killed && done >= 3) {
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
  ::kill(b.pid(), SIGSTOP);  // alive, connected, silent
  Scene scene = MakeScene(Shading::kZBuffer);
  DistributedOptions opt;
  opt.servers = {sa, sb};
  opt.cell_size = 16;
  opt.timeout_ms = 300;
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == RenderImage(scene.volume, scene.settings, 1)->rgba);
  REQUIRE(stats.server_failures.size() == 1);
  CHECK_THAT(stats.server_failures[0], Catch::Contains(sb) && Catch::Contains("no answer for 300 ms"));
  for (int owner : stats.cell_server) CHECK(owner == 0);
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
  CHECK_THAT(ErrorIn(reply), Catch::Contains("7..9") && Catch::Contains("1..1"));
  // And a normal render through the same server still succeeds.
  Scene scene = MakeScene(Shading::kNone);
  DistributedOptions opt;
  opt.servers = {sa};
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  REQUIRE(img.ok());
  CHECK(img->rgba == RenderImage(scene.volume, scene.settings, 1)->rgba);
}

}  // namespace
}  // namespace shastra
