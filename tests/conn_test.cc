// Every daemon's door (issue 13, items 11 and 12), against real daemons over TCP on 127.0.0.1:
// the record cap before the handshake, the connection caps, the accept back-off, the message
// deadline on both sides, and TLS with a secret (a relay in the middle sees no plaintext; a
// changed byte breaks the connection; the images are those of a plaintext render).
#include <catch2/catch.hpp>

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <fstream>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "kernel/kernel.h"
#include "renderd/client.h"
#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/conn.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {
namespace {

using test::Process;
using test::TempDir;

long VmRssKb(int pid) { return test::ProcStatusKb(pid, "VmRSS"); }
long VmSizeKb(int pid) { return test::ProcStatusKb(pid, "VmSize"); }

// A TCP connection from `source` (any 127.x.y.z: one more peer address) to 127.0.0.1:port.
int ConnectFrom(const char* source, int port) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  REQUIRE(fd >= 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  REQUIRE(::inet_pton(AF_INET, source, &a.sin_addr) == 1);
  REQUIRE(::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  REQUIRE(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
  return fd;
}

void SendAll(int fd, const std::vector<uint8_t>& bytes) {
  REQUIRE(::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL) == static_cast<ssize_t>(bytes.size()));
}

// Everything the peer sends until it closes (or nothing comes for wait_ms).
std::string ReadToClose(int fd, int wait_ms = 20000) {
  std::string got;
  char buf[4096];
  pollfd p{fd, POLLIN, 0};
  while (::poll(&p, 1, wait_ms) > 0) {
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) break;
    got.append(buf, static_cast<size_t>(n));
  }
  return got;
}

// The next record's body, or empty when the peer closed or sent nothing for wait_ms.
std::vector<uint8_t> ReadRecord(int fd, int wait_ms = 5000) {
  xdr::RecordReader reader;
  uint8_t c;
  while (!reader.has_record()) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, wait_ms) <= 0 || ::recv(fd, &c, 1, 0) != 1) return {};
    reader.Feed(&c, 1);
    if (!reader.status().ok()) return {};
  }
  return reader.TakeRecord();
}

// The texts of the ERROR messages in a stream of records.
std::string Errors(const std::string& stream) {
  xdr::RecordReader reader;
  std::string texts;
  size_t off = 0;
  while (off < stream.size()) {
    off += reader.Feed(reinterpret_cast<const uint8_t*>(stream.data()) + off, stream.size() - off);
    if (!reader.status().ok()) break;
    if (!reader.has_record()) continue;
    const auto body = reader.TakeRecord();
    xdr::Decoder d(body.data(), body.size());
    xdr::Header h;
    xdr::Error e;
    if (xdr::DecodeHeader(&d, &h) && h.type == static_cast<uint32_t>(xdr::MsgType::kError) && xdr::DecodeError(&d, &e)) {
      texts += e.text + "\n";
    }
  }
  return texts;
}

std::vector<uint8_t> Mark(uint32_t length) {
  const uint32_t m = 0x80000000u | length;
  return {static_cast<uint8_t>(m >> 24), static_cast<uint8_t>(m >> 16), static_cast<uint8_t>(m >> 8),
          static_cast<uint8_t>(m)};
}

struct Scene {
  Volume volume;
  RenderSettings settings;
};

Scene SmallScene() {
  Scene s;
  s.volume = MakePhantom(PhantomKind::kSheppLogan, {48, 48, 32}, ScalarType::kU16).value();
  s.settings.width = 64;
  s.settings.height = 48;
  s.settings.camera.azimuth = 25;
  TfContext ctx;
  ctx.data_max = 2500;
  s.settings.tf = ResolveTransferFunction("ct-skin-bone", ctx).value();
  return s;
}

// The image of a distributed render of `scene` through `servers` (the test fails if none comes).
std::vector<uint8_t> RenderThrough(const Scene& scene, const std::vector<std::string>& servers,
                                   const std::string& secret = "") {
  DistributedOptions opt;
  opt.servers = servers;
  opt.secret = secret;
  opt.timeout_ms = 20000;
  DistributedStats stats;
  auto img = RenderDistributed(scene.volume, scene.settings, opt, &stats);
  INFO((img.ok() ? "" : img.status().message()));
  REQUIRE(img.ok());
  return img->rgba;
}

std::string StartRenderd(Process* p, const TempDir& dir, const std::string& name,
                         const std::vector<std::string>& env = {}, const std::vector<std::string>& extra = {}) {
  std::vector<std::string> prefix;
  if (!env.empty()) {
    prefix = {"/usr/bin/env"};
    prefix.insert(prefix.end(), env.begin(), env.end());
  }
  std::vector<std::string> args = {"--threads", "1"};
  args.insert(args.end(), extra.begin(), extra.end());
  const std::string address = test::StartDaemon(p, "renderd", args, dir.file(name + ".log"), "127.0.0.1:0", prefix);
  REQUIRE(!address.empty());
  return address;
}

std::string WriteSecret(const TempDir& dir) {
  const std::string path = dir.file("secret");
  test::WriteFile(path, "a shared secret for the relay test 0123456789\n");
  ::chmod(path.c_str(), 0600);
  return path;
}

TEST_CASE("Addresses: HOST:PORT, IP:PORT and [IPv6]:PORT split and join; malformed ones are refused", "[xdr]") {
  auto ok = [](const std::string& text) {
    auto r = xdr::SplitHostPort(text, "--peer");
    REQUIRE(r.ok());
    return r.value().host + "|" + r.value().port;
  };
  CHECK(ok("127.0.0.1:7207") == "127.0.0.1|7207");
  CHECK(ok("myhost.example.org:0") == "myhost.example.org|0");
  CHECK(ok("[::1]:7207") == "::1|7207");
  CHECK(ok("[fe80::1%lo]:9") == "fe80::1%lo|9");
  for (const char* bad : {"", "host", ":7207", "[::1]", "[::1]7207", "[::1:7207", "::1:7207", "h:", "h:x1", "h:123456",
                          "[]:1", "h:-1"}) {
    auto r = xdr::SplitHostPort(bad, "--peer");
    INFO(bad);
    CHECK_FALSE(r.ok());
    if (!r.ok()) CHECK_THAT(r.status().message(), Catch::StartsWith("--peer"));
  }
  CHECK_THAT(xdr::SplitHostPort("::1:7207", "--peer").status().message(), Catch::Contains("[::1]:7207"));
  CHECK(xdr::JoinHostPort("::1", 7207) == "[::1]:7207");
  CHECK(xdr::JoinHostPort("10.0.0.2", 80) == "10.0.0.2:80");
  CHECK(xdr::JoinHostPort("node7", 0) == "node7:0");
  CHECK(ok(xdr::JoinHostPort("2001:db8::5", 65535)) == "2001:db8::5|65535");
}

TEST_CASE("Daemon refuses a 512 MiB record length before the handshake and grows only with what was sent",
          "[security][xdr]") {
  TempDir dir;
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a", {"SHASTRA_MESSAGE_DEADLINE_MS=2000"});
  const int port = test::PortOf(sa);
  const Scene scene = SmallScene();
  const auto before = RenderThrough(scene, {sa});
  const long rss0 = VmRssKb(a.pid()), vm0 = VmSizeKb(a.pid());
  // Before HELLO: refused at the mark, with the reason.
  {
    const int fd = ConnectFrom("127.0.0.1", port);
    SendAll(fd, Mark(512u << 20));
    const std::string errors = Errors(ReadToClose(fd));
    ::close(fd);
    CHECK_THAT(errors, Catch::Contains("536870912 bytes exceeds the limit of 4096") &&
                           Catch::Contains("before the handshake is done"));
  }
  // After HELLO (no secret: the handshake is done) a 512 MiB record is allowed, but memory follows
  // the bytes that came: 1 MiB of them, then silence until the message deadline drops the peer.
  {
    const int fd = ConnectFrom("127.0.0.1", port);
    SendAll(fd, xdr::FrameRecord(xdr::EncodeHello({1, 2, "client", "hostile"}, 1)));
    auto body = Mark(512u << 20);
    body.resize(4 + (1 << 20), 0x5a);
    SendAll(fd, body);
    const long rss1 = VmRssKb(a.pid()), vm1 = VmSizeKb(a.pid());
    const std::string errors = Errors(ReadToClose(fd));
    ::close(fd);
    INFO("renderd VmRSS " << rss0 << " -> " << rss1 << " kB, VmSize " << vm0 << " -> " << vm1
                          << " kB holding a 1 MiB part of a 512 MiB record");
    CHECK(rss1 - rss0 < 32 * 1024);
    CHECK(vm1 - vm0 < 128 * 1024);  // a reserve of the claimed 512 MiB would map it all
    CHECK_THAT(errors, Catch::Contains("not complete 2000 ms after its first byte"));
  }
  CHECK(VmRssKb(a.pid()) - rss0 < 32 * 1024);
  CHECK(VmSizeKb(a.pid()) - vm0 < 128 * 1024);
  CHECK(RenderThrough(scene, {sa}) == before);  // the same bytes after the hostile peers
  const std::string log = test::ReadFileBytes(dir.file("a.log"));
  CHECK_THAT(log, Catch::Contains("exceeds the limit of 4096"));
}

TEST_CASE("Daemon with a secret refuses a plaintext peer's records beyond HELLO, and big ones at once",
          "[security][xdr]") {
  TempDir dir;
  const std::string secret_file = WriteSecret(dir);
  Process a;
  const int port = test::PortOf(StartRenderd(&a, dir, "a", {}, {"--secret-file", secret_file}));
  const long rss0 = VmRssKb(a.pid()), vm0 = VmSizeKb(a.pid());
  const int fd = ConnectFrom("127.0.0.1", port);
  SendAll(fd, xdr::FrameRecord(xdr::EncodeHello({1, 2, "client", "plain"}, 1)));
  SendAll(fd, Mark(512u << 20));
  const std::string errors = Errors(ReadToClose(fd));
  ::close(fd);
  CHECK_THAT(errors, Catch::Contains("exceeds the limit of 4096"));
  CHECK(VmRssKb(a.pid()) - rss0 < 16 * 1024);
  CHECK(VmSizeKb(a.pid()) - vm0 < 128 * 1024);
}

TEST_CASE("Daemon refuses connections beyond its per-peer cap and keeps serving others", "[security][xdr]") {
  TempDir dir;
  Process a;
  const uint32_t cap = 40;  // --max-connections-per-peer (the default, 128, is tested through the flags' help)
  const std::string sa = StartRenderd(&a, dir, "a", {}, {"--max-connections-per-peer", std::to_string(cap)});
  const int port = test::PortOf(sa);
  const Scene scene = SmallScene();
  const auto before = RenderThrough(scene, {sa});
  constexpr int kIdle = 150;
  REQUIRE(cap < kIdle);
  const long rss0 = VmRssKb(a.pid());
  std::vector<int> fds;
  for (int i = 0; i < kIdle; ++i) fds.push_back(ConnectFrom("127.0.0.2", port));  // another peer
  const std::string log_path = dir.file("a.log");
  const std::string refusal = "too many connections from 127.0.0.2";
  auto refusals = [&] {
    const std::string log = test::ReadFileBytes(log_path);
    int n = 0;
    for (size_t at = log.find(refusal); at != std::string::npos; at = log.find(refusal, at + 1)) ++n;
    return n;
  };
  CHECK(test::Eventually([&] { return refusals() == kIdle - static_cast<int>(cap); }));
  // Each connection either was refused (its ERROR is waiting, then the close) or is held and
  // answers a HELLO now.
  int refused = 0, held = 0;
  for (int fd : fds) {
    const auto hello = xdr::FrameRecord(xdr::EncodeHello({1, 2, "client", "idle"}, 1));
    (void)::send(fd, hello.data(), hello.size(), MSG_NOSIGNAL);
    const auto body = ReadRecord(fd);
    xdr::Decoder d(body.data(), body.size());
    xdr::Header h;
    xdr::Error e;
    if (!xdr::DecodeHeader(&d, &h)) continue;
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kHello)) ++held;
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kError) && xdr::DecodeError(&d, &e) &&
        e.text.find(refusal) != std::string::npos) {
      ++refused;
    }
  }
  CHECK(refused == kIdle - static_cast<int>(cap));
  CHECK(held == static_cast<int>(cap));
  INFO("renderd VmRSS " << rss0 << " kB before, " << VmRssKb(a.pid()) << " kB holding " << held << " connections");
  CHECK(VmRssKb(a.pid()) - rss0 < 32 * 1024);
  // While 127.0.0.2 holds its connections, 127.0.0.1 is served, with the same image.
  CHECK(RenderThrough(scene, {sa}) == before);
  for (int fd : fds) ::close(fd);
  CHECK_THAT(test::ReadFileBytes(log_path), Catch::Contains("--max-connections-per-peer " + std::to_string(cap)));
}

TEST_CASE("Kernel at its connection cap refuses the next one, logs it, and serves once one closes",
          "[security][xdr][kernel]") {
  TempDir dir;
  Process k;
  // The limit from the environment (the per-peer test above and the session's below use the flags).
  const std::string ka = test::StartDaemon(&k, "kernel", {}, dir.file("k.log"), "127.0.0.1:0",
                                           {"/usr/bin/env", "SHASTRA_MAX_CONNECTIONS=8"});
  REQUIRE(!ka.empty());
  auto listing = [&] {
    auto d = kernel::List(ka, "", 5000);
    return d.ok() ? xdr::EncodeDirectory(d.value(), 0) : std::vector<uint8_t>{};
  };
  const auto before = listing();
  REQUIRE(!before.empty());
  std::vector<int> idle;
  for (int i = 0; i < 8; ++i) idle.push_back(ConnectFrom("127.0.0.4", test::PortOf(ka)));
  const int extra = ConnectFrom("127.0.0.5", test::PortOf(ka));
  CHECK_THAT(Errors(ReadToClose(extra)), Catch::Contains("too many connections: this kernel has 8 open") &&
                                             Catch::Contains("--max-connections 8"));
  ::close(extra);
  ::close(idle.back());  // one place comes free
  idle.pop_back();
  CHECK(test::Eventually([&] { return listing() == before; }));  // the same directory as before
  for (int fd : idle) ::close(fd);
  CHECK_THAT(test::ReadFileBytes(dir.file("k.log")), Catch::Contains("too many connections"));
}

TEST_CASE("Session manager takes its connection cap from --max-connections over the environment",
          "[security][xdr][session]") {
  TempDir dir;
  Process s;
  const std::string sa = test::StartDaemon(&s, "session", {"--max-connections", "2"}, dir.file("s.log"), "127.0.0.1:0",
                                           {"/usr/bin/env", "SHASTRA_MAX_CONNECTIONS=100"});
  REQUIRE(!sa.empty());
  std::vector<int> idle;
  for (int i = 0; i < 2; ++i) idle.push_back(ConnectFrom("127.0.0.6", test::PortOf(sa)));
  const int extra = ConnectFrom("127.0.0.7", test::PortOf(sa));
  CHECK_THAT(Errors(ReadToClose(extra)), Catch::Contains("too many connections: this session has 2 open") &&
                                             Catch::Contains("--max-connections 2"));
  ::close(extra);
  for (int fd : idle) ::close(fd);
  // Once they are closed a member is served again.
  CHECK(test::Eventually([&] {
    xdr::Client c;
    return c.Open(sa, "poly", "", 2000).ok() && c.Call(xdr::EncodeSessionRequest({"hello", "ana", "", ""}, 1)).ok();
  }));
}

TEST_CASE("Daemon out of file descriptors backs off on a timer and serves again afterwards", "[security][xdr]") {
  TempDir dir;
  Process a;
  std::vector<std::string> prefix = {"/usr/bin/prlimit", "--nofile=48:48"};
  const std::string sa = test::StartDaemon(&a, "renderd", {"--threads", "1"}, dir.file("a.log"), "127.0.0.1:0", prefix);
  REQUIRE(!sa.empty());
  const int port = test::PortOf(sa);
  std::vector<int> fds;
  for (int i = 0; i < 64; ++i) fds.push_back(ConnectFrom("127.0.0.3", port));
  const std::string log_path = dir.file("a.log");
  CHECK(test::Eventually([&] {
    return test::ReadFileBytes(log_path).find("accept failed") != std::string::npos;
  }));
  for (int fd : fds) ::close(fd);
  const Scene scene = SmallScene();
  CHECK(RenderThrough(scene, {sa}) == RenderImage(scene.volume, scene.settings, 1)->rgba);
  const std::string log = test::ReadFileBytes(log_path);
  // One line when it began failing, not one per retry.
  size_t lines = 0;
  for (size_t at = log.find("accept failed"); at != std::string::npos; at = log.find("accept failed", at + 1)) ++lines;
  CHECK(lines >= 1);
  CHECK(lines <= 2);
  CHECK_THAT(log, Catch::Contains("retrying every 100 ms"));
}

TEST_CASE("Daemon drops a peer that trickles a message after the deadline", "[security][xdr]") {
  TempDir dir;
  Process a;
  // The flag wins over the environment's 60 s.
  const std::string sa = StartRenderd(&a, dir, "a", {"SHASTRA_MESSAGE_DEADLINE_MS=60000"}, {"--message-deadline-ms", "500"});
  const int fd = ConnectFrom("127.0.0.1", test::PortOf(sa));
  SendAll(fd, xdr::FrameRecord(xdr::EncodeHello({1, 2, "client", "trickle"}, 1)));
  SendAll(fd, Mark(1000));
  // One byte each 100 ms: 1000 of them would take 100 s. The pause is the attack (a poll that also
  // sees the close), not synchronisation.
  std::string got;
  int sent = 0;
  const uint8_t byte = 0;
  for (; sent < 1000; ++sent) {
    if (::send(fd, &byte, 1, MSG_NOSIGNAL) != 1) break;
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 100) > 0) {
      char buf[4096];
      ssize_t n;
      while ((n = ::recv(fd, buf, sizeof buf, 0)) > 0) got.append(buf, static_cast<size_t>(n));
      if (got.find("after its first byte") != std::string::npos || n == 0) break;
    }
  }
  ::close(fd);
  CHECK(sent < 1000);
  CHECK_THAT(Errors(got), Catch::Contains("not complete 500 ms after its first byte"));
  const Scene scene = SmallScene();
  CHECK(RenderThrough(scene, {sa}) == RenderImage(scene.volume, scene.settings, 1)->rgba);
}

// A listening socket on 127.0.0.1 at an ephemeral port (in *port).
int ListenLoopback(int backlog, int* port) {
  const int listener = ::socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  REQUIRE(::bind(listener, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0);
  REQUIRE(::listen(listener, backlog) == 0);
  socklen_t len = sizeof a;
  REQUIRE(::getsockname(listener, reinterpret_cast<sockaddr*>(&a), &len) == 0);
  *port = ntohs(a.sin_port);
  return listener;
}

TEST_CASE("Blocking client gives up on a server that trickles its reply, within its deadline", "[security][xdr]") {
  int port = 0;
  const int listener = ListenLoopback(1, &port);
  const auto reply = xdr::FrameRecord(xdr::EncodeHello({2, 2, "renderd", "a trickling server"}, 1));
  std::atomic<size_t> sent{0};
  std::thread server([&] {
    const int fd = ::accept(listener, nullptr, nullptr);
    if (fd < 0) return;
    for (uint8_t b : reply) {
      pollfd p{fd, POLLIN, 0};
      // Waits 150 ms between bytes; a read of 0 is the client's close.
      char buf[512];
      if (::poll(&p, 1, 150) > 0 && ::recv(fd, buf, sizeof buf, 0) == 0) break;
      if (::send(fd, &b, 1, MSG_NOSIGNAL) != 1) break;
      ++sent;
    }
    ::close(fd);
  });
  Status st;
  size_t sent_when_done = 0;
  {
    xdr::Client c;
    st = c.Open("127.0.0.1:" + std::to_string(port), "client", "", 600);
    sent_when_done = sent;
  }  // closed: the server stops
  server.join();
  ::close(listener);
  INFO(st.message());
  CHECK_FALSE(st.ok());
  CHECK_THAT(st.message(), Catch::Contains("not complete 600 ms after its first byte"));
  CHECK(sent_when_done < reply.size());  // each byte came within 600 ms of the last; that did not help
}

// ---- TLS ----------------------------------------------------------------------------------------------

// A TCP relay on 127.0.0.1 in front of `target`: forwards each connection, keeps every byte it
// saw, and can change one byte of what the client sends next.
class Relay {
 public:
  explicit Relay(int target_port) : target_(target_port) {
    listener_ = ListenLoopback(8, &port_);
    REQUIRE(::pipe(stop_) == 0);
    thread_ = std::thread([this] { Run(); });
  }
  ~Relay() {
    (void)!::write(stop_[1], "x", 1);
    thread_.join();
    ::close(listener_);
    ::close(stop_[0]);
    ::close(stop_[1]);
  }
  std::string address() const { return "127.0.0.1:" + std::to_string(port_); }
  std::string seen() {
    std::lock_guard<std::mutex> lock(mu_);
    return seen_;
  }
  void TamperNext() { tamper_ = true; }

 private:
  void Run() {
    while (true) {
      pollfd p[2] = {{listener_, POLLIN, 0}, {stop_[0], POLLIN, 0}};
      if (::poll(p, 2, -1) <= 0 || (p[1].revents & POLLIN)) return;
      const int client = ::accept(listener_, nullptr, nullptr);
      const int server = ConnectTarget();
      if (client < 0 || server < 0 || !Pump(client, server)) {
        ::close(client);
        ::close(server);
        return;
      }
      ::close(client);
      ::close(server);
    }
  }
  int ConnectTarget() const {
    const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(static_cast<uint16_t>(target_));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    return ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) == 0 ? fd : -1;
  }
  // Until either side closes; false when asked to stop.
  bool Pump(int client, int server) {
    char buf[1 << 16];
    while (true) {
      pollfd p[3] = {{client, POLLIN, 0}, {server, POLLIN, 0}, {stop_[0], POLLIN, 0}};
      if (::poll(p, 3, -1) <= 0 || (p[2].revents & POLLIN)) return false;
      for (int i = 0; i < 2; ++i) {
        if (!(p[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
        const ssize_t n = ::recv(p[i].fd, buf, sizeof buf, 0);
        if (n <= 0) return true;
        {
          std::lock_guard<std::mutex> lock(mu_);
          seen_.append(buf, static_cast<size_t>(n));
        }
        if (i == 0 && tamper_.exchange(false)) buf[n - 1] ^= 0x01;  // inside the record's tag
        if (::send(i == 0 ? server : client, buf, static_cast<size_t>(n), MSG_NOSIGNAL) != n) return true;
      }
    }
  }

  int target_, port_ = 0, listener_ = -1;
  int stop_[2] = {-1, -1};
  std::thread thread_;
  std::mutex mu_;  // guards seen_: the relay thread appends, the test reads
  std::string seen_;
  std::atomic<bool> tamper_{false};
};

// A CACHE_QUERY through `c`; its answer's type, or 0 when the connection broke.
uint32_t QueryType(xdr::Client* c) {
  auto reply = c->Call(xdr::EncodeCacheQuery({32, {}}, c->NextId()));
  if (!reply.ok()) return 0;
  xdr::Decoder d(reply->data(), reply->size());
  xdr::Header h;
  return xdr::DecodeHeader(&d, &h) ? h.type : 0;
}

TEST_CASE("With a secret a relay sees no plaintext, and the image is the plaintext render's", "[security][xdr][tls]") {
  TempDir dir;
  const std::string secret_file = WriteSecret(dir);
  const std::string secret = xdr::ReadSecretFile(secret_file).value();
  Process plain, tls;
  const std::string sp = StartRenderd(&plain, dir, "plain");
  const std::string st = StartRenderd(&tls, dir, "tls", {}, {"--secret-file", secret_file});
  const Scene scene = SmallScene();
  const std::string marker = "observer-can-read-this-7f3a";
  // Through a relay to the plaintext server, the relay sees the records: the check below can fail.
  {
    Relay relay(test::PortOf(sp));
    xdr::Client c;
    REQUIRE(c.Open(relay.address(), marker, "", 10000).ok());
    CHECK(QueryType(&c) == static_cast<uint32_t>(xdr::MsgType::kCacheState));
    CHECK_THAT(relay.seen(), Catch::Contains(marker) && Catch::Contains("SHST"));
  }
  Relay relay(test::PortOf(st));
  {
    xdr::Client c;
    REQUIRE(c.Open(relay.address(), marker, secret, 10000).ok());
    CHECK(c.tls());
    CHECK(QueryType(&c) == static_cast<uint32_t>(xdr::MsgType::kCacheState));
  }
  const auto over_tls = RenderThrough(scene, {relay.address()}, secret);
  const std::string seen = relay.seen();
  CHECK(seen.size() > 10000);  // the volume's blocks went through it
  CHECK(seen.find(marker) == std::string::npos);
  CHECK(seen.find("SHST") == std::string::npos);  // no record header in the clear
  CHECK(over_tls == RenderThrough(scene, {sp}));  // byte for byte the plaintext server's image
  CHECK(over_tls == RenderImage(scene.volume, scene.settings, 1)->rgba);
}

TEST_CASE("With a secret a changed byte on the path breaks the connection and nothing is answered",
          "[security][xdr][tls]") {
  TempDir dir;
  const std::string secret_file = WriteSecret(dir);
  const std::string secret = xdr::ReadSecretFile(secret_file).value();
  Process a;
  const std::string sa = StartRenderd(&a, dir, "a", {}, {"--secret-file", secret_file});
  Relay relay(test::PortOf(sa));
  xdr::Client c;
  REQUIRE(c.Open(relay.address(), "client", secret, 10000).ok());
  CHECK(QueryType(&c) == static_cast<uint32_t>(xdr::MsgType::kCacheState));
  relay.TamperNext();
  CHECK(QueryType(&c) == 0);  // no CACHE_STATE for the altered request: the connection is gone
  CHECK(test::Eventually([&] {
    return test::ReadFileBytes(dir.file("a.log")).find("disconnect") != std::string::npos;
  }));
  // Without the secret, the TLS handshake fails naming it; the daemon goes on, the same image.
  xdr::Client wrong;
  const Status no = wrong.Open(sa, "client", "another secret, sixteen bytes or more", 10000);
  CHECK_THAT(no.message(), Catch::Contains("TLS handshake") && Catch::Contains("--secret-file"));
  const Scene scene = SmallScene();
  CHECK(RenderThrough(scene, {sa}, secret) == RenderImage(scene.volume, scene.settings, 1)->rgba);
}

}  // namespace
}  // namespace shastra
