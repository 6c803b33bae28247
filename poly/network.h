// poly/network.h — POLY's network interface to a session manager (shastra session).
//
// A SessionLink keeps one authenticated connection to the manager for one user, applies the
// manager's ordered actions and snapshots to the Engine (in sequence order: an action already
// applied is skipped, a gap asks for a catch-up), and turns the other events into typed Notices
// for the user (the ASCII interface prints Notice::Line(); the GUI acts on the fields). When the connection drops it reconnects by itself with backoff and rejoins from
// the last action it applied, and says so. The manager gives a member a secret token when it
// joins (create, accept, admit: a "token" event, never shown); the link keeps it in memory and
// presents it in every hello (SessionRequest b), which is what lets it rejoin as that member.
// Not thread-safe: one caller (the ASCII loop).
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
struct SessionEvent;
}

namespace shastra::poly {

// `text` with every control character (C0, DEL, and the C1 ones as UTF-8) written as \xHH, so that
// text another participant chose cannot drive the terminal or forge lines of a log.
std::string Printable(const std::string& text);

// One thing for the user to hear: an event the session manager sent (or the kernel relayed),
// with its fields as decoded from the wire, or news about the link itself.
struct Notice {
  enum class Type {
    kEvent,        // kind, user, a, b, c: the SESSION_EVENT's fields (joined, say, baton, invited, ...)
    kLost,         // kind "lost": the connection to user (HOST:PORT) dropped because of a; reconnecting
    kReconnected,  // kind "reconnected": back at user (HOST:PORT), rejoined after seq a
    kGaveUp,       // kind "gave-up": user (HOST:PORT) did not come back
    kBadSnapshot,  // kind "error": the manager's snapshot (or another message) a would not load
  };
  Type type = Type::kEvent;
  std::string kind, user, a, b, c;
  // The line the ASCII interface prints: "event KIND USER A B C" (empty fields left out), or the
  // link's own sentence ("event lost HOST:PORT (WHY); reconnecting", ...); fields are Printable.
  std::string Line() const;
  // An event as decoded (from the manager, or relayed by the kernel: kernel::ReadNotices).
  static Notice Of(const xdr::SessionEvent& e);
};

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
  std::vector<Notice> Poll(int wait_ms);
  std::vector<Notice> TakeNotices();
  uint64_t applied() const { return applied_; }
  // Called for each ordered action as it is applied, and for each pointer event (benchmarks, GUI).
  std::function<void(const Action&)> on_action;
  std::function<void(const std::string& user)> on_pointer;
  // Benchmarks of the manager alone: keep the sequence but do not apply actions to the engine.
  bool apply_actions = true;
  int fd() const;  // for poll() beside stdin; -1 when disconnected
  const std::string& address() const { return address_; }
  // This member's token (empty before it joins); set_token before Open to rejoin with one kept
  // from an earlier POLY (`session token`).
  const std::string& token() const { return token_; }
  void set_token(std::string token) { token_ = std::move(token); }

 private:
  Status Connect();
  Status Reconnect(const std::string& why);
  void Handle(const std::vector<uint8_t>& body);
  Engine* engine_;
  std::string user_, secret_, address_;
  std::string token_;  // this member's token from the manager; empty until it joins
  std::unique_ptr<xdr::Client> client_;
  uint64_t applied_ = 0;
  bool member_ = false;
  std::vector<Notice> notices_;
};

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_NETWORK_H_
