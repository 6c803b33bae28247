// The client side of a distributed render against a hostile render server: a server (on Asio, in
// this process, with the real handshake) that answers every cell with a malformed CELL_RESULT, next
// to a real `shastra renderd`. Its cells must go back in the queue, all of them, and the frame
// finish on the real server with the local render's bytes.
#include <catch2/catch.hpp>

#include "xdr/conn.h"  // first: <utility> before Asio

#include <chrono>
#include <future>
#include <memory>
#include <thread>

#include "renderd/client.h"
#include "tests/test_util.h"
#include "volume/render.h"
#include "volume/volume.h"
#include "xdr/messages.h"

namespace shastra {
namespace {

namespace asio = boost::asio;
using asio::ip::tcp;

// Listens on 127.0.0.1:0; answers every message after the handshake with `answer(request id)`.
class HostileServer {
 public:
  explicit HostileServer(std::function<std::vector<uint8_t>(uint32_t)> answer)
      : answer_(std::move(answer)), acceptor_(io_, tcp::endpoint(asio::ip::make_address("127.0.0.1"), 0)) {
    Accept();
    thread_ = std::thread([this] { io_.run(); });
  }
  ~HostileServer() {
    asio::post(io_, [this] {
      acceptor_.close();
      for (auto& c : conns_) c->Close("test over");
      io_.stop();
    });
    thread_.join();
  }
  std::string address() const { return "127.0.0.1:" + std::to_string(acceptor_.local_endpoint().port()); }
  int answered() const { return answered_; }

 private:
  void Accept() {
    acceptor_.async_accept([this](boost::system::error_code ec, tcp::socket socket) {
      if (ec) return;
      xdr::ConnOptions o;
      o.role = "renderd";
      o.name = "hostile";
      auto c = xdr::Connection::Accepted(std::move(socket), o);
      c->on_message = [this](xdr::Connection* conn, const xdr::Header& h, xdr::Decoder*) {
        ++answered_;
        conn->Send(answer_(h.request_id));
      };
      conns_.push_back(c);
      c->Start();
      Accept();
    });
  }
  std::function<std::vector<uint8_t>(uint32_t)> answer_;
  asio::io_context io_;
  tcp::acceptor acceptor_;
  std::vector<std::shared_ptr<xdr::Connection>> conns_;
  std::thread thread_;
  std::atomic<int> answered_{0};
};

TEST_CASE("A render server answering malformed CELL_RESULTs loses none of its cells: the frame ends on the others",
          "[renderd][security][integration]") {
  test::TempDir dir;
  test::Process real;
  const std::string sr = test::StartDaemon(&real, "renderd", {"--threads", "1"}, dir.file("r.log"));
  REQUIRE(!sr.empty());
  Volume volume = MakePhantom(PhantomKind::kSheppLogan, {64, 64, 48}, ScalarType::kU16).value();
  RenderSettings settings;
  settings.width = 160;
  settings.height = 160;
  settings.camera.azimuth = 30;
  settings.camera.elevation = 15;
  TfContext ctx;
  ctx.data_max = 2500;
  settings.tf = ResolveTransferFunction("ct-skin-bone", ctx).value();
  const auto local = RenderImage(volume, settings, 1);
  REQUIRE(local.ok());

  struct Case {
    const char* what;
    std::function<std::vector<uint8_t>(uint32_t)> answer;
  };
  const Case cases[] = {
      {"malformed CELL_RESULT",
       [](uint32_t id) { return xdr::EncodeOk({"not a cell"}, id, xdr::MsgType::kCellResult); }},
      {"malformed ERROR message", [](uint32_t id) { return xdr::EncodeOk({"not an error"}, id, xdr::MsgType::kError); }},
  };
  for (const auto& c : cases) {
    SECTION(c.what) {
      HostileServer hostile(c.answer);
      DistributedOptions opt;
      opt.servers = {hostile.address(), sr};
      opt.cell_size = 8;  // 400 cells: the hostile server is given some before the real one is done
      opt.in_flight = 3;
      opt.cache = false;  // straight to CELL_REQUEST
      opt.timeout_ms = 60000;
      // The frame must end; before the fix it waited for the lost cell for ever.
      auto done = std::make_shared<std::promise<std::pair<Result<RenderedImage>, DistributedStats>>>();
      auto result = done->get_future();
      std::thread([done, volume, settings, opt] {
        DistributedStats stats;
        auto img = RenderDistributed(volume, settings, opt, &stats);
        done->set_value({std::move(img), stats});
      }).detach();
      REQUIRE(result.wait_for(std::chrono::seconds(120)) == std::future_status::ready);
      auto [img, stats] = result.get();
      REQUIRE(img.ok());
      CHECK(img->rgba == local->rgba);
      REQUIRE(hostile.answered() >= 1);
      REQUIRE(stats.server_failures.size() == 1);
      CHECK_THAT(stats.server_failures[0], Catch::Contains(hostile.address()) && Catch::Contains(c.what));
      CHECK(stats.requeued >= 1);
      for (int owner : stats.cell_server) CHECK(owner == 1);
    }
  }
}

}  // namespace
}  // namespace shastra
