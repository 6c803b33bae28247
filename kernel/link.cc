#include "kernel/link.h"

#include <algorithm>
#include <chrono>

namespace shastra::kernel {

Link::Link(boost::asio::io_context& io, xdr::ConnOptions options, std::string kernel, xdr::WireService entry)
    : io_(io),
      options_(std::move(options)),
      kernel_(std::move(kernel)),
      entry_(std::move(entry)),
      load_timer_(io),
      retry_timer_(io) {}

void Link::Log(const std::string& text) const {
  if (options_.log) options_.log(text);
}

void Link::Start() { Connect(); }

void Link::Connect() {
  conn_ = xdr::Connection::Outgoing(io_, options_);
  conn_->on_ready = [this](xdr::Connection* c) {
    backoff_ms_ = 500;
    reported_ = entry_.load;
    c->Send(xdr::EncodeRegister({entry_}, 1));
  };
  conn_->on_message = [this](xdr::Connection*, const xdr::Header& h, xdr::Decoder* d) {
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kOk)) {
      Log("registered with kernel " + kernel_);
    } else if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
      Log("kernel " + kernel_ + " refused: " + xdr::ErrorText(d));
    }
  };
  conn_->on_close = [this](xdr::Connection*, const std::string& why) {
    Log("kernel " + kernel_ + " link lost (" + why + "); retrying in " + std::to_string(backoff_ms_) + " ms");
    retry_timer_.expires_after(std::chrono::milliseconds(backoff_ms_));
    backoff_ms_ = std::min(backoff_ms_ * 2, 10000);
    retry_timer_.async_wait([this](boost::system::error_code ec) {
      if (!ec) Connect();
    });
  };
  conn_->Connect(kernel_, 10000);
}

void Link::SetLoad(uint32_t load) {
  entry_.load = load;  // what the next registration says, too
  // Busy after idle is said at once: a kernel that holds this server for the client it brokered it
  // to learns that the client came. Other changes are coalesced over 100 ms.
  if (reported_ == 0 && load > 0 && up()) {
    reported_ = load;
    conn_->Send(xdr::EncodeLoad({load}, 0));
    return;
  }
  if (load_pending_) return;
  load_pending_ = true;
  load_timer_.expires_after(std::chrono::milliseconds(100));
  load_timer_.async_wait([this](boost::system::error_code) {
    load_pending_ = false;
    if (up() && entry_.load != reported_) {
      reported_ = entry_.load;
      conn_->Send(xdr::EncodeLoad({entry_.load}, 0));
    }
  });
}

bool Link::Send(std::vector<uint8_t> body) {
  if (!up()) return false;
  conn_->Send(std::move(body));
  return true;
}

}  // namespace shastra::kernel
