// kernel/link.h — a daemon's registration with its host's kernel, on the daemon's own Asio loop.
//
// Link connects to the kernel (HELLO and the shared secret through xdr::Connection), registers
// `entry`, and keeps the connection: the kernel lists the entry while it stays open. When the
// connection drops (the kernel restarted, the network blinked) it reconnects with backoff, 500 ms
// doubling to 10 s, and registers again, so a restarted kernel lists the daemon again. SetLoad
// reports a changed load (at most one LOAD every 100 ms, always the latest value); Send passes a
// message to the kernel (the session manager's invitations). Every event is one log line.
// Loop thread only.
#ifndef SHASTRA_KERNEL_LINK_H_
#define SHASTRA_KERNEL_LINK_H_

#include "xdr/conn.h"  // first: it includes <utility> before Asio

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "xdr/messages.h"

namespace shastra::kernel {

class Link {
 public:
  // `options`: this daemon's HELLO role and name, secret and log (options.log gets the events).
  Link(boost::asio::io_context& io, xdr::ConnOptions options, std::string kernel, xdr::WireService entry);
  Link(const Link&) = delete;
  Link& operator=(const Link&) = delete;
  void Start();
  void SetLoad(uint32_t load);
  // False (and nothing sent) while the link is down.
  bool Send(std::vector<uint8_t> body);
  bool up() const { return conn_ && conn_->ready(); }
  const std::string& kernel() const { return kernel_; }

 private:
  void Connect();
  void Log(const std::string& text) const;
  boost::asio::io_context& io_;
  xdr::ConnOptions options_;
  std::string kernel_;
  xdr::WireService entry_;
  std::shared_ptr<xdr::Connection> conn_;
  uint32_t reported_ = 0;
  bool load_pending_ = false;
  int backoff_ms_ = 500;
  boost::asio::steady_timer load_timer_, retry_timer_;
};

}  // namespace shastra::kernel

#endif  // SHASTRA_KERNEL_LINK_H_
