#include "poly/network.h"

#include <poll.h>

#include <chrono>
#include <thread>

#include "xdr/conn.h"
#include "xdr/messages.h"

namespace shastra::poly {

std::string Printable(const std::string& text) {
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(text.size());
  auto escape = [&](unsigned char u) {
    out += "\\x";
    out += kHex[u >> 4];
    out += kHex[u & 15];
  };
  for (size_t i = 0; i < text.size(); ++i) {
    const auto u = static_cast<unsigned char>(text[i]);
    if (u < 0x20 || u == 0x7f) {
      escape(u);
    } else if (u == 0xc2 && i + 1 < text.size() && static_cast<unsigned char>(text[i + 1]) >= 0x80 &&
               static_cast<unsigned char>(text[i + 1]) <= 0x9f) {
      escape(u), escape(static_cast<unsigned char>(text[++i]));  // U+0080..U+009F: C1 controls
    } else {
      out += text[i];
    }
  }
  return out;
}

std::string Notice::Line() const {
  switch (type) {
    case Type::kLost:
      return "event lost " + Printable(user) + " (" + Printable(a) + "); reconnecting";
    case Type::kReconnected:
      return "event reconnected " + Printable(user) + " after seq " + Printable(a);
    case Type::kGaveUp:
      return "event gave up on " + Printable(user);
    case Type::kBadSnapshot:
      return "event error: bad snapshot from the manager: " + Printable(a);
    case Type::kEvent:
      break;
  }
  std::string line = "event " + Printable(kind) + " " + Printable(user);
  for (const std::string* f : {&a, &b, &c}) {
    if (!f->empty()) line += " " + Printable(*f);
  }
  return line;
}

Notice Notice::Of(const xdr::SessionEvent& e) { return {Type::kEvent, e.kind, e.user, e.a, e.b, e.c}; }

SessionLink::SessionLink(Engine* engine, std::string user, std::string secret)
    : engine_(engine), user_(std::move(user)), secret_(std::move(secret)) {}

SessionLink::~SessionLink() = default;

int SessionLink::fd() const { return client_ ? client_->fd() : -1; }

Status SessionLink::Connect() {
  client_ = std::make_unique<xdr::Client>();
  Status st = client_->Open(address_, "poly", secret_, 10000);
  if (!st.ok()) {
    client_.reset();
    return IoError("session " + address_ + ": " + st.message());
  }
  auto hello = Call("hello", user_, token_);
  if (!hello.ok()) {
    client_.reset();
    return hello.status();
  }
  member_ = hello.value() == "member";
  return Status::Ok();
}

Status SessionLink::Open(const std::string& host_port) {
  address_ = host_port;
  applied_ = 0;
  return Connect();
}

Status SessionLink::Reconnect(const std::string& why) {
  notices_.push_back({Notice::Type::kLost, "lost", address_, why, "", ""});
  int backoff = 100;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(backoff));  // backoff between attempts
    backoff = std::min(backoff * 2, 5000);
    if (!Connect().ok()) continue;
    if (member_) {
      auto r = Call("rejoin", "", "", std::to_string(applied_));
      if (!r.ok()) continue;
    }
    notices_.push_back({Notice::Type::kReconnected, "reconnected", address_, std::to_string(applied_), "", ""});
    return Status::Ok();
  }
  client_.reset();
  notices_.push_back({Notice::Type::kGaveUp, "gave-up", address_, "", "", ""});
  return IoError("the session manager at " + address_ + " did not come back within 60 s");
}

void SessionLink::Handle(const std::vector<uint8_t>& body) {
  xdr::Decoder d(body.data(), body.size());
  xdr::Header h;
  xdr::SessionEvent e;
  if (!xdr::DecodeHeader(&d, &h) || !xdr::DecodeSessionEvent(&d, &e)) {
    // Said, not dropped: a snapshot over this POLY's limit leaves its state behind the session's.
    notices_.push_back({Notice::Type::kBadSnapshot, "error", "",
                        d.status().message() + " (this POLY's state may be behind the session's: session leave, then join again)",
                        "", ""});
    return;
  }
  if (e.kind == "action") {
    if (e.seq <= applied_) return;  // already in our state (a snapshot or catch-up had it)
    if (e.seq != applied_ + 1) {
      // Actions decided before we joined arrive ahead of the snapshot that holds them.
      return;
    }
    Action a;
    a.seq = e.seq, a.user = e.user, a.object = e.a, a.attr = e.b, a.value = e.c;
    if (apply_actions) engine_->Apply(a);  // the manager validated it with the same rules
    applied_ = e.seq;
    if (on_action) on_action(a);
    return;
  }
  if (e.kind == "snapshot") {
    auto state = SharedState::Load(e.a);
    if (!state.ok()) {
      notices_.push_back({Notice::Type::kBadSnapshot, "error", "", state.status().message(), "", ""});
      return;
    }
    if (e.seq >= applied_) {
      engine_->Reset(std::move(state.value()));
      applied_ = e.seq;
    }
    return;
  }
  if (e.kind == "pointer" && on_pointer) {
    on_pointer(e.user);
    return;
  }
  if (e.kind == "token") {
    if (e.user == user_) token_ = e.a;  // kept for every later hello; never shown
    return;
  }
  if (e.kind == "joined" && e.user == user_) member_ = true;
  if (e.kind == "left" && e.user == user_) member_ = false;
  notices_.push_back(Notice::Of(e));
}

Result<std::string> SessionLink::Call(const std::string& op, const std::string& a, const std::string& b,
                                      const std::string& c) {
  if (!client_) return IoError("not connected to a session; use: session join HOST:PORT");
  const uint32_t id = client_->NextId();
  if (Status st = client_->Send(xdr::EncodeSessionRequest({op, a, b, c}, id)); !st.ok()) {
    (void)Reconnect(st.message());
    return IoError("the connection dropped (" + st.message() + "); reconnected: check 'state' before doing it again");
  }
  while (true) {
    auto body = client_->Receive();
    if (!body.ok()) {
      const std::string why = body.status().message();
      (void)Reconnect(why);
      return IoError("the connection dropped before the answer (" + why +
                     "); reconnected: check 'state' before doing it again");
    }
    xdr::Decoder d(body->data(), body->size());
    xdr::Header h;
    if (!xdr::DecodeHeader(&d, &h)) return Corrupt("session: " + d.status().message());
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kSessionEvent)) {
      Handle(body.value());
      continue;
    }
    if (h.request_id != id) continue;  // a late answer to something that timed out
    if (h.type == static_cast<uint32_t>(xdr::MsgType::kError)) {
      xdr::Error err;
      if (!xdr::DecodeError(&d, &err)) return Corrupt("session: malformed ERROR");
      return InvalidArgument(err.text);
    }
    xdr::Ok ok;
    if (h.type != static_cast<uint32_t>(xdr::MsgType::kOk) || !xdr::DecodeOk(&d, &ok)) {
      return Corrupt(std::string("session: unexpected ") + xdr::MsgTypeName(h.type));
    }
    return ok.text;
  }
}

Status SessionLink::Post(const std::string& op, const std::string& a, const std::string& b, const std::string& c) {
  if (!client_) return IoError("not connected to a session; use: session join HOST:PORT");
  return client_->Send(xdr::EncodeSessionRequest({op, a, b, c}, client_->NextId()));
}

std::vector<Notice> SessionLink::Poll(int wait_ms) {
  while (client_) {
    if (!client_->Buffered()) {
      pollfd p{client_->fd(), POLLIN, 0};
      if (::poll(&p, 1, wait_ms) <= 0) break;
    }
    wait_ms = 0;
    auto body = client_->Receive();
    if (!body.ok()) {
      (void)Reconnect(body.status().message());
      break;
    }
    Handle(body.value());
  }
  return TakeNotices();
}

std::vector<Notice> SessionLink::TakeNotices() {
  std::vector<Notice> out;
  out.swap(notices_);
  return out;
}

}  // namespace shastra::poly
