#include "poly/coordinator.h"

#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <map>
#include <mutex>
#include <thread>

#include "renderd/cell.h"
#include "xdr/messages.h"
#include "xdr/xdr.h"

namespace shastra {

namespace {

// A blocking TCP connection with a deadline on every read.
class Conn {
 public:
  ~Conn() {
    if (fd_ >= 0) ::close(fd_);
  }
  Status Connect(const std::string& hostport, int timeout_ms) {
    timeout_ms_ = timeout_ms;
    const auto colon = hostport.rfind(':');
    if (colon == std::string::npos) return InvalidArgument(Quote(hostport) + " is not HOST:PORT");
    addrinfo hints{}, *res = nullptr;
    hints.ai_socktype = SOCK_STREAM;
    const int rc = getaddrinfo(hostport.substr(0, colon).c_str(), hostport.substr(colon + 1).c_str(), &hints, &res);
    if (rc != 0) return NotFound(hostport + ": " + gai_strerror(rc));
    Status st = IoError(hostport + ": no address");
    for (addrinfo* a = res; a; a = a->ai_next) {
      fd_ = ::socket(a->ai_family, a->ai_socktype, a->ai_protocol);
      if (fd_ < 0) continue;
      if (::connect(fd_, a->ai_addr, a->ai_addrlen) == 0) {
        st = Status::Ok();
        break;
      }
      st = IoError(hostport + ": connect: " + std::strerror(errno));
      ::close(fd_);
      fd_ = -1;
    }
    freeaddrinfo(res);
    if (st.ok()) {
      int one = 1;
      setsockopt(fd_, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    }
    return st;
  }
  Status Send(const std::vector<uint8_t>& body) {
    const auto rec = xdr::FrameRecord(body);
    size_t off = 0;
    while (off < rec.size()) {
      const ssize_t n = ::send(fd_, rec.data() + off, rec.size() - off, MSG_NOSIGNAL);
      if (n <= 0) return IoError(std::string("send: ") + std::strerror(errno));
      off += static_cast<size_t>(n);
    }
    return Status::Ok();
  }
  Result<std::vector<uint8_t>> Receive() {
    xdr::RecordReader reader;
    uint8_t buf[1 << 16];
    while (true) {
      if (pending_off_ < pending_.size()) {
        pending_off_ += reader.Feed(pending_.data() + pending_off_, pending_.size() - pending_off_);
        if (!reader.status().ok()) return reader.status();
        if (reader.has_record()) return reader.TakeRecord();
        continue;
      }
      pollfd p{fd_, POLLIN, 0};
      const int r = ::poll(&p, 1, timeout_ms_);
      if (r == 0) return IoError("no answer for " + std::to_string(timeout_ms_) + " ms");
      if (r < 0) return IoError(std::string("poll: ") + std::strerror(errno));
      const ssize_t n = ::recv(fd_, buf, sizeof buf, 0);
      if (n == 0) return IoError("connection closed by the server");
      if (n < 0) return IoError(std::string("recv: ") + std::strerror(errno));
      pending_.assign(buf, buf + n);
      pending_off_ = 0;
    }
  }

 private:
  int fd_ = -1;
  int timeout_ms_ = 30000;
  std::vector<uint8_t> pending_;
  size_t pending_off_ = 0;
};

// Decodes an ERROR body (after its header) into a sentence.
std::string ErrorText(xdr::Decoder* d) {
  xdr::Error e;
  if (!xdr::DecodeError(d, &e)) return "malformed ERROR message";
  return "ERROR " + std::to_string(e.code) + ": " + e.text;
}

}  // namespace

Result<std::vector<std::string>> ParseServerList(const std::string& text) {
  std::vector<std::string> out;
  size_t start = 0;
  while (start <= text.size()) {
    const size_t comma = text.find(',', start);
    std::string s = text.substr(start, comma == std::string::npos ? std::string::npos : comma - start);
    if (s.empty() || s.rfind(':') == std::string::npos) {
      return InvalidArgument("--servers " + Quote(text) + ": each server must be HOST:PORT, comma-separated");
    }
    out.push_back(s);
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

Result<RenderedImage> RenderDistributed(const Volume& volume, const RenderSettings& settings,
                                        const DistributedOptions& options, DistributedStats* stats) {
  SHASTRA_RETURN_IF_ERROR(ValidateSettings(settings));
  if (options.servers.empty()) return InvalidArgument("--servers: no render server given");
  const ViewGeometry geo(volume.dims, volume.spacing, settings.camera, settings.width, settings.height);
  const int stencil = StencilRadius(settings);
  std::vector<Rect> cells = options.partition == DistributedOptions::Partition::kEqual
                                ? PartitionEqual(settings.width, settings.height, options.cell_size)
                                : PartitionAdaptive(geo, volume.dims, volume.type, settings.width, settings.height,
                                                    stencil, options.bounds);
  // Cells whose frustum misses the volume need no server: their pixels are "nothing hit".
  std::vector<Rect> work;
  std::vector<CellFootprint> footprints;
  for (const Rect& c : cells) {
    CellFootprint fp = ComputeFootprint(geo, volume.dims, c, stencil);
    if (fp.voxels() == 0) continue;
    work.push_back(c);
    footprints.push_back(std::move(fp));
  }
  stats->cells = work.size();
  stats->cell_rects = work;
  stats->cell_server.assign(work.size(), -1);

  // Shared state (guarded by mu): the queue of cell indices, the results, the live servers.
  std::mutex mu;
  std::condition_variable cv;
  std::deque<size_t> queue;
  for (size_t i = 0; i < work.size(); ++i) queue.push_back(i);
  std::vector<xdr::CellResult> results(work.size());
  std::vector<bool> done(work.size(), false);
  size_t done_count = 0, live = options.servers.size();

  auto serve = [&](size_t server_index) {
    const std::string& name = options.servers[server_index];
    std::deque<std::pair<uint32_t, size_t>> outstanding;  // request id -> cell
    auto fail = [&](const std::string& why) {
      std::lock_guard<std::mutex> lock(mu);
      for (const auto& o : outstanding) {
        if (!done[o.second]) queue.push_front(o.second), ++stats->requeued;
      }
      stats->server_failures.push_back(name + ": " + why);
      --live;
      cv.notify_all();
    };
    Conn conn;
    Status st = conn.Connect(name, options.timeout_ms);
    if (st.ok()) {
      xdr::Hello hello;
      hello.role = "client";
      hello.name = "shastra-render:" + std::to_string(::getpid());
      st = conn.Send(xdr::EncodeHello(hello, 0));
    }
    if (st.ok()) {
      auto reply = conn.Receive();
      if (!reply.ok()) {
        st = reply.status();
      } else {
        xdr::Decoder d(reply->data(), reply->size());
        xdr::Header h;
        xdr::Hello back;
        if (!xdr::DecodeHeader(&d, &h)) st = d.status();
        else if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) st = IoError(ErrorText(&d));
        else if (h.type != static_cast<uint32_t>(xdr::MsgType::kHello) || !xdr::DecodeHello(&d, &back)) st = Corrupt("bad HELLO reply");
      }
    }
    if (!st.ok()) return fail(st.message());
    uint32_t next_id = 1;
    while (true) {
      // Top up to `in_flight` outstanding cells.
      while (static_cast<int>(outstanding.size()) < std::max(1, options.in_flight)) {
        size_t cell;
        {
          std::lock_guard<std::mutex> lock(mu);
          if (queue.empty()) break;
          cell = queue.front();
          queue.pop_front();
        }
        const xdr::CellRequest req = MakeCellRequest(volume, settings, work[cell], footprints[cell], options.codec);
        const auto body = xdr::EncodeCellRequest(req, next_id);
        outstanding.emplace_back(next_id++, cell);
        {
          std::lock_guard<std::mutex> lock(mu);
          stats->bytes_sent += body.size() + 4;
          stats->raw_bytes += req.raw_size;
        }
        if (Status s = conn.Send(body); !s.ok()) return fail(s.message());
      }
      if (outstanding.empty()) {
        // Nothing to send now: wait until the queue refills (a failed server's cells) or all is done.
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return !queue.empty() || done_count == work.size() || live == 0; });
        if (queue.empty()) return;
        continue;
      }
      auto reply = conn.Receive();
      if (!reply.ok()) return fail(reply.status().message());
      xdr::Decoder d(reply->data(), reply->size());
      xdr::Header h;
      if (!xdr::DecodeHeader(&d, &h)) return fail(d.status().message());
      // Results come back in the order the server finished them, not the order they were sent.
      auto it = std::find_if(outstanding.begin(), outstanding.end(),
                             [&](const auto& o) { return o.first == h.request_id; });
      if (it == outstanding.end()) return fail("answer to unknown request " + std::to_string(h.request_id));
      const size_t cell = it->second;
      if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) return fail(ErrorText(&d));
      xdr::CellResult res;
      if (h.type != static_cast<uint32_t>(xdr::MsgType::kCellResult) || !xdr::DecodeCellResult(&d, &res)) {
        return fail("malformed CELL_RESULT: " + d.status().message());
      }
      const Rect& want = work[cell];
      if (res.x != want.x || res.y != want.y || res.w != want.w || res.h != want.h) return fail("result for the wrong cell");
      outstanding.erase(it);
      std::lock_guard<std::mutex> lock(mu);
      stats->bytes_received += reply->size() + 4;
      if (!done[cell]) {
        done[cell] = true;
        ++done_count;
        results[cell] = std::move(res);
        stats->cell_server[cell] = static_cast<int>(server_index);
        if (options.progress) options.progress(done_count, work.size(), stats->bytes_sent);
      }
      cv.notify_all();
    }
  };

  std::vector<std::thread> threads;
  for (size_t i = 0; i < options.servers.size(); ++i) threads.emplace_back(serve, i);
  for (auto& t : threads) t.join();
  if (done_count != work.size()) {
    std::string why;
    for (const auto& f : stats->server_failures) why += (why.empty() ? "" : "; ") + f;
    return IoError("distributed render failed: " + std::to_string(work.size() - done_count) + " of " +
                   std::to_string(work.size()) + " cells unrendered, no render server left (" + why + ")");
  }
  return AssembleImage(results, settings, geo);
}

}  // namespace shastra
