// poly/network.h — POLY's network interface to a session manager (shastra session).
//
// A SessionLink keeps one authenticated connection to the manager for one user, applies the
// manager's ordered actions and snapshots to the Engine (in sequence order: an action already
// applied is skipped, a gap asks for a catch-up), and turns the other events into notice lines
// for the user. When the connection drops it reconnects by itself with backoff and rejoins from
// the last action it applied, and says so. Not thread-safe: one caller (the ASCII loop).
#ifndef SHASTRA_POLY_NETWORK_H_
#define SHASTRA_POLY_NETWORK_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "poly/engine.h"

namespace shastra::xdr {
class Client;
}

namespace shastra::poly {

class SessionLink {
 public:
  SessionLink(Engine* engine, std::string user, std::string secret);
  ~SessionLink();
  // Connects and says hello. Then Call("create"), Call("accept"), Call("request") or rejoin.
  Status Open(const std::string& host_port);
  // Sends a request, applies the events that arrive until its answer, returns the answer's text.
  Result<std::string> Call(const std::string& op, const std::string& a = "", const std::string& b = "",
                           const std::string& c = "");
  // No answer expected (pointer, viewpos).
  Status Post(const std::string& op, const std::string& a = "", const std::string& b = "", const std::string& c = "");
  // Applies what has arrived, waiting up to wait_ms for the first message; returns new notices.
  std::vector<std::string> Poll(int wait_ms);
  std::vector<std::string> TakeNotices();
  uint64_t applied() const { return applied_; }
  // Called for each ordered action as it is applied, and for each pointer event (benchmarks, GUI).
  std::function<void(const Action&)> on_action;
  std::function<void(const std::string& user)> on_pointer;
  // Benchmarks of the manager alone: keep the sequence but do not apply actions to the engine.
  bool apply_actions = true;
  int fd() const;  // for poll() beside stdin; -1 when disconnected
  const std::string& address() const { return address_; }

 private:
  Status Connect();
  Status Reconnect(const std::string& why);
  void Handle(const std::vector<uint8_t>& body);
  Engine* engine_;
  std::string user_, secret_, address_;
  std::unique_ptr<xdr::Client> client_;
  uint64_t applied_ = 0;
  bool member_ = false;
  std::vector<std::string> notices_;
};

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_NETWORK_H_
