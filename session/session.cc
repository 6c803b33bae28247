// session/session.cc — the session manager daemon (session/daemon.h).
#include "xdr/conn.h"  // first: <utility> before Asio

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstring>
#include <map>
#include <memory>
#include <set>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "base/env.h"
#include "base/files.h"
#include "base/flags.h"
#include "base/log.h"
#include "kernel/link.h"
#include "session/daemon.h"
#include "session/session.h"

namespace shastra {

namespace {

namespace asio = boost::asio;
using asio::ip::tcp;
using ConnPtr = std::shared_ptr<xdr::Connection>;

// Requests that change durable state, and so go to the journal.
bool Durable(const std::string& op) {
  static const std::set<std::string> k = {"create", "accept", "decline", "request", "invite", "admit",
                                          "refuse", "leave",  "remove",  "designee", "mode",  "permit",
                                          "default", "take",  "release", "action",  "baton", "rejoin"};
  return k.count(op) != 0;
}

// Requests whose `b` is a secret drawn here (journaled, never logged): the new member's token
// (create, accept, admit), an invitation code (invite), an asker's token (request).
bool DrawsSecret(const std::string& op) {
  return op == "create" || op == "accept" || op == "admit" || op == "invite" || op == "request";
}

// A per-member rate: `rate` requests a second, in bursts of four seconds' worth.
struct Bucket {
  double tokens = -1;  // < 0: not used yet (full)
  std::chrono::steady_clock::time_point last;
  bool Take(double rate) {
    const auto now = std::chrono::steady_clock::now();
    const double burst = std::max(1.0, 4 * rate);
    tokens = tokens < 0 ? burst : std::min(burst, tokens + rate * std::chrono::duration<double>(now - last).count());
    last = now;
    if (tokens < 1) return false;
    tokens -= 1;
    return true;
  }
};

// Whether `path` may be read back as a session file: none yet, or a regular file (never a link:
// nobody points the manager at another file) no larger than a recovery reads.
Status CheckStateFile(const std::string& path, bool* exists) {
  struct stat st {};
  *exists = ::lstat(path.c_str(), &st) == 0;
  if (!*exists) return errno == ENOENT ? Status::Ok() : IoError(path + ": " + std::strerror(errno));
  if (S_ISLNK(st.st_mode)) {
    return IoError(Quote(path, 200) + " is a symbolic link; a session file must be a regular file (links are "
                   "refused so that nobody can point the manager at another file); remove the link");
  }
  if (!S_ISREG(st.st_mode)) return IoError(Quote(path, 200) + " is not a regular file");
  if (static_cast<size_t>(st.st_size) > session::kMaxRecoveryBytes) {
    return IoError(Quote(path, 200) + " is " + std::to_string(st.st_size) + " bytes, over the " +
                   std::to_string(session::kMaxRecoveryBytes >> 20) +
                   " MiB a manager reads back at a restart (recovery); it was not read: move it aside");
  }
  return Status::Ok();
}

struct Record {
  uint64_t number = 0;
  std::string user, op, a, b, c;
};

// Journal record: u32 length | u32 crc32 | XDR(number, user, op, a, b, c).
std::vector<uint8_t> EncodeRecord(const Record& r) {
  xdr::Encoder e;
  e.U64(r.number);
  e.String(r.user), e.String(r.op), e.String(r.a), e.String(r.b), e.String(r.c);
  const auto body = e.Take();
  std::vector<uint8_t> out(8);
  const uint32_t len = static_cast<uint32_t>(body.size());
  const uint32_t crc = static_cast<uint32_t>(crc32(0, body.data(), static_cast<uInt>(body.size())));
  for (int i = 0; i < 4; ++i) out[i] = static_cast<uint8_t>(len >> (24 - 8 * i)), out[4 + i] = static_cast<uint8_t>(crc >> (24 - 8 * i));
  out.insert(out.end(), body.begin(), body.end());
  return out;
}

// Reads records until the end or the first torn/corrupt one (never acknowledged: written last).
std::vector<Record> ReadJournal(const std::string& bytes, size_t* good_bytes) {
  std::vector<Record> out;
  *good_bytes = 0;
  const auto* all = reinterpret_cast<const uint8_t*>(bytes.data());
  const size_t size = bytes.size();
  size_t at = 0;
  while (at + 8 <= size) {
    uint32_t len = 0, crc = 0;
    for (int i = 0; i < 4; ++i) len = (len << 8) | all[at + i], crc = (crc << 8) | all[at + 4 + i];
    if (at + 8 + len > size) break;
    const uint8_t* body = all + at + 8;
    if (static_cast<uint32_t>(crc32(0, body, len)) != crc) break;
    xdr::Decoder d(body, len);
    Record r;
    const size_t max = xdr::kMaxSessionField;
    if (!(d.U64(&r.number, "n") && d.String(&r.user, max, "u") && d.String(&r.op, max, "o") && d.String(&r.a, max, "a") &&
          d.String(&r.b, max, "b") && d.String(&r.c, max, "c") && d.End("record"))) {
      break;
    }
    out.push_back(std::move(r));
    at += 8 + len;
    *good_bytes = at;
  }
  return out;
}

}  // namespace

using session::Daemon;

class Daemon::Impl {
 public:
  using Config = session::DaemonConfig;
  Impl(Config cfg, Env* env) : cfg_(std::move(cfg)), env_(env), flush_timer_(io_), pointer_timer_(io_) {}
  ~Impl() {
    if (journal_fd_ >= 0) env_->Close(journal_fd_);
  }
  Status Start();
  int Run();
  void Stop(const std::string& why);
  void StopOnSignals();
  const std::string& listening() const { return listening_; }

 private:
  struct Pending {
    std::vector<session::Event> events;
    ConnPtr reply_to;
    uint32_t id = 0;
    std::string ok_text;
    std::string joined;  // a user who became a member: send the catch-up
    uint64_t since = 0;
  };
  Status Recover();
  Status CheckRate(const std::string& user, const std::string& op);
  Status Hello(xdr::Connection* c, const xdr::SessionRequest& r);
  Status WriteSnapshot();
  void OnRequest(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d);
  void Schedule(Pending p);
  void Flush();   // the group commit: Commit once the batch stops growing
  void Commit();  // journal what is unwritten, one fdatasync, then the replies and events
  void Deliver(const session::Event& e);
  void Broadcast(const xdr::SessionEvent& m, const xdr::Connection* except);
  void SendTo(const std::string& user, const xdr::SessionEvent& e);
  void CatchUp(const std::string& user, uint64_t since);
  void OnClose(xdr::Connection* c);
  void FlushPointers();
  void Journal(const std::string& user, const std::string& op);  // a presence change, as a record
  void StartExpiry(const std::string& user);
  void Log(const std::string& text) { env_->Log("session", text); }
  void Accept();
  void Halt();

  Config cfg_;
  Env* env_;
  asio::io_context io_;
  asio::steady_timer flush_timer_, pointer_timer_;
  std::unique_ptr<tcp::acceptor> acceptor_;
  session::Manager manager_;
  int journal_fd_ = -1;
  uint64_t record_ = 0, snapshot_record_ = 0;
  size_t journal_bytes_ = 0;  // written since the last snapshot
  std::map<std::string, Bucket> change_rate_, say_rate_;  // per member
  std::vector<std::vector<uint8_t>> unwritten_;
  std::vector<Pending> pending_;
  bool flush_scheduled_ = false;
  size_t flush_seen_ = 0;                     // pending_.size() when Flush last looked
  std::chrono::steady_clock::time_point flush_first_;  // when the oldest pending request was decided
  std::map<xdr::Connection*, ConnPtr> conns_;
  std::map<xdr::Connection*, std::string> user_of_;
  std::map<std::string, xdr::Connection*> conn_of_;
  std::map<std::string, std::unique_ptr<asio::steady_timer>> away_;
  std::map<std::string, session::Event> pointers_;  // latest per user and kind: coalesced
  bool pointer_scheduled_ = false;
  std::unique_ptr<kernel::Link> kernel_link_;  // with --kernel
  std::string address_;  // where participants reach this manager
  std::string listening_;  // IP:PORT listened on
  xdr::ConnOptions options_;
  std::unique_ptr<asio::signal_set> signals_;
  bool failed_ = false;  // the journal could not be written: stopped, nothing more acknowledged
  // Who receives broadcasts (members with Access, connected); rebuilt after any change.
  std::vector<ConnPtr> recipients_;
  bool recipients_valid_ = false;
};

Status Daemon::Impl::Recover() {
  if (cfg_.state_path.empty()) return Status::Ok();
  const std::string journal = cfg_.state_path + ".journal";
  bool state_exists = false, journal_exists = false;
  SHASTRA_RETURN_IF_ERROR(CheckStateFile(cfg_.state_path, &state_exists));
  SHASTRA_RETURN_IF_ERROR(CheckStateFile(journal, &journal_exists));
  if (cfg_.new_state && (state_exists || journal_exists)) {
    return IoError("--new-state: " + Quote(state_exists ? cfg_.state_path : journal, 200) +
                   " exists; a new session never adopts an existing file (remove it, or leave out --new-state "
                   "to resume the session it holds)");
  }
  if (auto snap = env_->ReadFile(cfg_.state_path); state_exists && snap.ok()) {
    const size_t eol = snap->find('\n');
    const std::string header = snap->substr(0, eol);
    unsigned long long last = 0;
    if (std::sscanf(header.c_str(), "shastra-session 1 %llu", &last) != 1) {
      return Corrupt("--state " + Quote(cfg_.state_path) + " is not a session file (first line " + Quote(header, 40) + ")");
    }
    auto state = session::LoadState(eol == std::string::npos ? std::string() : snap->substr(eol + 1));
    if (!state.ok()) return Corrupt("--state " + cfg_.state_path + ": " + state.status().message());
    manager_ = session::Manager(std::move(state.value()));
    snapshot_record_ = record_ = last;
  }
  size_t good = 0;
  size_t replayed = 0;
  auto journal_bytes = journal_exists ? env_->ReadFile(journal) : Result<std::string>(std::string());
  if (!journal_bytes.ok()) journal_bytes = std::string();
  for (const Record& r : ReadJournal(journal_bytes.value(), &good)) {
    if (r.number <= snapshot_record_) continue;  // already in the snapshot
    // Decided once already; the same decisions again (the manager is deterministic), including
    // presence: who was away, who expired, which decides successions and releases.
    if (r.op == "away") {
      manager_.Away(r.user);
    } else if (r.op == "expire") {
      manager_.Expire(r.user);
    } else {
      (void)manager_.Handle(r.user, r.op, r.a, r.b, r.c);
    }
    record_ = r.number;
    ++replayed;
  }
  const size_t size = journal_bytes->size();
  if (size > good) {
    // A crash in the middle of a write leaves a torn last record (never acknowledged); anything
    // else means damage, and what follows the first bad record is lost: say so.
    Log(journal + ": " + std::to_string(size - good) + " bytes after offset " + std::to_string(good) +
        " are torn or corrupt and are dropped (copy the file first if they should not be)");
  }
  // Never through a link; a new journal is created, never an existing one adopted by surprise.
  auto fd = env_->Open(journal, O_WRONLY | O_NOFOLLOW | (journal_exists ? 0 : O_CREAT | O_EXCL), 0600);
  if (!fd.ok()) return IoError(journal + ": " + fd.status().message());
  journal_fd_ = fd.value();
  if (Status st = env_->Truncate(journal_fd_, good); !st.ok()) return IoError(journal + ": " + st.message());
  journal_bytes_ = good;
  // Nobody is connected after a restart: everyone is away until they reconnect (journaled, so
  // that a later recovery replays the same presence), and expires if they do not.
  std::vector<std::string> members;
  for (const auto& [user, m] : manager_.state().members) members.push_back(user);
  for (const auto& user : members) {
    if (!manager_.Away(user).empty()) Journal(user, "away");
    StartExpiry(user);
  }
  if (!unwritten_.empty()) Commit();
  if (failed_) return IoError(journal + ": cannot record who is away after the restart; see the log");
  Log("recovered " + cfg_.state_path + ": " + std::to_string(manager_.state().members.size()) + " members, action seq " +
      std::to_string(manager_.shared().seq) + ", " + std::to_string(replayed) + " journal records replayed");
  return Status::Ok();
}

Status Daemon::Impl::WriteSnapshot() {
  const std::string body = "shastra-session 1 " + std::to_string(record_) + "\n" + session::SaveState(manager_.state());
  SHASTRA_RETURN_IF_ERROR(ReplaceFile(env_, cfg_.state_path, body, 0600));
  // Records up to record_ are in the snapshot; replay skips them, so the journal may go.
  snapshot_record_ = record_;
  journal_bytes_ = 0;
  if (Status st = env_->Truncate(journal_fd_, 0); !st.ok()) {
    return IoError(cfg_.state_path + ".journal: cannot empty it after the snapshot: " + st.message());
  }
  return Status::Ok();
}

void Daemon::Impl::SendTo(const std::string& user, const xdr::SessionEvent& e) {
  auto c = conn_of_.find(user);
  if (c == conn_of_.end()) return;
  conns_[c->second]->Send(xdr::EncodeSessionEvent(e, 0));
}

void Daemon::Impl::Deliver(const session::Event& e) {
  xdr::SessionEvent m{e.seq, e.kind, e.user, e.a, e.b, e.c};
  if (e.kind == "invited") {
    // The event says where (a) and the invitation code (b), which only a connection that proved
    // the name hears: the asker still waiting here (its hello showed the request's token), or,
    // through the kernel's directory, the POLY registered as the invitee. A visitor that merely
    // said hello under the name hears of the invitation without the code.
    m.a = address_;
    const bool connected = conn_of_.count(e.to) != 0;
    const bool proven = connected && manager_.state().ask_tokens.count(e.to) != 0;
    if (connected) {
      xdr::SessionEvent told = m;
      if (!proven) told.b.clear();
      SendTo(e.to, told);
    }
    if (proven || !kernel_link_) return;
    if (kernel_link_->Send(xdr::EncodeSessionRequest({"notify", e.to, "invited", e.user + " " + address_ + " " + e.b}, 0))) {
      Log("invitation for " + e.to + " sent through kernel " + cfg_.kernel);
    } else {
      Log("kernel " + cfg_.kernel + " is not reachable now: the invitation for " + e.to +
          " reaches them only by the code the inviter was given (session join " + address_ + " CODE)");
    }
    return;
  }
  if (!e.to.empty()) return SendTo(e.to, m);
  // One framed record for everyone (all connections here agreed on version 2: the session
  // messages need it).
  Broadcast(m, nullptr);
}

// To every connected member with Access (the list kept until membership changes), but `except`.
void Daemon::Impl::Broadcast(const xdr::SessionEvent& m, const xdr::Connection* except) {
  auto body = xdr::EncodeSessionEvent(m, 0);
  xdr::StampVersion(&body, 2);
  const auto record = std::make_shared<const std::vector<uint8_t>>(xdr::FrameRecord(body));
  if (!recipients_valid_) {
    recipients_.clear();
    for (const auto& [user, member] : manager_.state().members) {
      if (!(manager_.PermsOf(user) & session::kAccess)) continue;
      auto c = conn_of_.find(user);
      if (c != conn_of_.end()) recipients_.push_back(conns_[c->second]);
    }
    recipients_valid_ = true;
  }
  for (const auto& c : recipients_) {
    if (c.get() != except) c->SendRecord(record);
  }
}

void Daemon::Impl::CatchUp(const std::string& user, uint64_t since) {
  std::vector<session::Action> tail;
  if (since > 0 && manager_.ActionsSince(since, &tail)) {
    for (const auto& a : tail) SendTo(user, {a.seq, "action", a.user, a.object, a.attr, a.value});
    Log(user + " caught up with " + std::to_string(tail.size()) + " actions after " + std::to_string(since));
    return;
  }
  SendTo(user, {manager_.shared().seq, "snapshot", "", manager_.shared().Save(), "", ""});
  Log(user + " caught up with a snapshot at seq " + std::to_string(manager_.shared().seq));
}

void Daemon::Impl::Schedule(Pending p) {
  pending_.push_back(std::move(p));
  if (flush_scheduled_) return;
  flush_scheduled_ = true;
  flush_seen_ = 0;
  flush_first_ = std::chrono::steady_clock::now();
  // After the requests already read are decided: one fdatasync for all of them.
  asio::post(io_, [this] { Flush(); });
}

// Group commit. A TLS stream hands over one record per read completion, each queued behind this
// Flush, so Flush waits one more turn of the event loop while the batch is still growing: the
// requests already received join this fdatasync instead of each paying for its own. The batch is
// closed at 1024 requests or 2 ms after its first.
void Daemon::Impl::Flush() {
  if (failed_) return;
  if (pending_.size() > flush_seen_ && pending_.size() < 1024 &&
      std::chrono::steady_clock::now() - flush_first_ < std::chrono::milliseconds(2)) {
    flush_seen_ = pending_.size();
    asio::post(io_, [this] { Flush(); });
    return;
  }
  Commit();
}

void Daemon::Impl::Commit() {
  flush_scheduled_ = false;
  if (failed_) return;
  if (!unwritten_.empty()) {
    std::vector<uint8_t> all;
    for (const auto& r : unwritten_) all.insert(all.end(), r.begin(), r.end());
    unwritten_.clear();
    // A journal that cannot be written stops the manager before anyone hears of what is not on
    // disk: no reply, no event, no snapshot; the process exits 1.
    if (Status st = env_->Write(journal_fd_, all.data(), all.size()); !st.ok()) {
      Log("journal write failed: " + st.message() + "; stopping so that nothing unsaved is acknowledged");
      failed_ = true;
    } else if (Status st = env_->SyncData(journal_fd_); !st.ok()) {
      Log("journal fdatasync failed: " + st.message() + "; stopping");
      failed_ = true;
    }
    journal_bytes_ += all.size();
    if (failed_) return Halt();
  }
  for (auto& p : pending_) {
    for (const auto& e : p.events) Deliver(e);
    if (!p.joined.empty()) CatchUp(p.joined, p.since);
    if (p.reply_to && !p.reply_to->closed()) p.reply_to->Send(xdr::EncodeOk({p.ok_text}, p.id));
  }
  pending_.clear();
  if (!cfg_.state_path.empty() &&
      (record_ - snapshot_record_ >= cfg_.snapshot_every || journal_bytes_ >= cfg_.snapshot_bytes)) {
    const size_t grown = journal_bytes_;
    if (Status st = WriteSnapshot(); !st.ok()) {
      Log("snapshot failed: " + st.message());
    } else if (grown >= cfg_.snapshot_bytes) {
      Log("snapshot at record " + std::to_string(record_) + ": the journal had grown by " + std::to_string(grown) + " bytes");
    }
  }
}

// After a failed journal write: nobody hears another word (no reply, no event, no snapshot), every
// connection closes, and Run returns kExitFailure.
void Daemon::Impl::Halt() {
  pending_.clear();
  if (acceptor_) acceptor_->close();
  for (auto& [p, c] : conns_) {
    c->on_message = nullptr;
    c->on_close = nullptr;
    c->Close("the session journal cannot be written");
  }
  io_.stop();
}

void Daemon::Impl::FlushPointers() {
  pointer_scheduled_ = false;
  for (const auto& [key, e] : pointers_) {
    // Not back to the one who moved it.
    auto sender = conn_of_.find(e.user);
    Broadcast({0, e.kind, e.user, e.a, e.b, e.c}, sender == conn_of_.end() ? nullptr : sender->second);
  }
  pointers_.clear();
}

void Daemon::Impl::OnRequest(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  if (h.type != static_cast<uint32_t>(xdr::MsgType::kSessionRequest)) {
    return c->Reject(xdr::WireError::kUnknownType, h.request_id,
                     std::string(xdr::MsgTypeName(h.type)) + " is not served by the session manager");
  }
  xdr::SessionRequest r;
  if (!xdr::DecodeSessionRequest(d, &r)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  // Membership, permissions and connections decide who hears broadcasts; actions and talk do not.
  if (r.op != "action" && r.op != "say" && r.op != "pointer" && r.op != "viewpos") recipients_valid_ = false;
  auto refuse = [&](const std::string& text) {
    c->Send(xdr::EncodeError({static_cast<uint32_t>(xdr::WireError::kRefused), text}, h.request_id));
  };
  auto who = user_of_.find(c);
  if (r.op == "hello") {
    if (who != user_of_.end()) return refuse("already said hello as " + who->second);
    Status st = Hello(c, r);
    if (!st.ok()) {
      Log("refused hello " + Quote(r.a, 64) + " from " + c->peer() + ": " + st.message());
      return refuse(st.message());
    }
    c->Send(xdr::EncodeOk({manager_.IsMember(r.a) ? "member" : "visitor"}, h.request_id));
    return;
  }
  if (who == user_of_.end()) return refuse("say hello (with your user name) first");
  const std::string user = who->second;
  if (Status st = session::CheckFieldCaps(r.op, r.a, r.b, r.c); !st.ok()) return refuse(st.message());
  if (r.op == "pointer" || r.op == "viewpos") {
    if (!manager_.IsMember(user)) return;
    // Latest wins; never logged, never journaled.
    pointers_[r.op + "/" + user] = {"", r.op, user, r.a, r.b, r.c, 0};
    if (r.op == "viewpos") manager_.SetViewpos(user, r.a);
    if (!pointer_scheduled_) {
      pointer_scheduled_ = true;
      pointer_timer_.expires_after(std::chrono::milliseconds(20));
      pointer_timer_.async_wait([this](boost::system::error_code ec) {
        if (!ec) FlushPointers();
      });
    }
    return;
  }
  if (Status st = CheckRate(user, r.op); !st.ok()) return refuse(st.message());
  // A new member's token, an invitation code or an asker's token is drawn here (what the
  // requester sent in b is not used).
  // An invitation code is 16 hex digits (64 bits), short enough to read out to someone.
  if (DrawsSecret(r.op)) r.b = r.op == "invite" ? session::NewToken().substr(0, 16) : session::NewToken();
  const bool was_member = manager_.IsMember(user);
  std::set<std::string> members_before;
  for (const auto& [u, m] : manager_.state().members) members_before.insert(u);
  auto result = manager_.Handle(user, r.op, r.a, r.b, r.c);
  if (!result.ok()) {
    if (r.op == "action" || r.op == "take") Log("refused " + r.op + " of " + user + ": " + result.status().message());
    return refuse(result.status().message());
  }
  Pending p;
  p.events = std::move(result.value());
  p.reply_to = conns_[c];
  p.id = h.request_id;
  p.ok_text = r.op == "action" ? "seq " + std::to_string(manager_.shared().seq) : r.op == "who" ? manager_.Who() : r.op;
  if (r.op == "invite") {
    const auto code = manager_.state().invite_codes.find(r.a);
    if (code != manager_.state().invite_codes.end()) {
      p.ok_text = "invited " + r.a + "; invitation code " + code->second + " (" + r.a +
                  "'s POLY gets it with the invitation through the kernel; otherwise " + r.a +
                  " joins with: session join " + address_ + " CODE)";
    }
  }
  if (r.op == "rejoin") {
    p.joined = user;
    p.since = std::strtoull(r.c.c_str(), nullptr, 10);
  }
  // Whoever became a member with this request gets the shared state first.
  for (const auto& [u, m] : manager_.state().members) {
    if (!members_before.count(u) && !(u == user && was_member)) p.joined = u;
  }
  if (Durable(r.op)) {
    Record rec{++record_, user, r.op, r.a, r.b, r.c};
    if (journal_fd_ >= 0) unwritten_.push_back(EncodeRecord(rec));
  }
  if (r.op != "action") {
    const bool show_b = !r.b.empty() && !DrawsSecret(r.op) && r.op != "say";
    // accept's and decline's a is the invitation code: never logged.
    const bool show_a = !r.a.empty() && r.op != "say" && r.op != "accept" && r.op != "decline";
    Log(user + ": " + r.op + (show_a ? " " + Quote(r.a, 64) : "") + (show_b ? " " + Quote(r.b, 64) : ""));
  }
  Schedule(std::move(p));
}

// A hello names the user and, for a member, proves it with the member's token (b). A name that is
// connected stays with its connection: a second one is refused, never allowed to evict it.
Status Daemon::Impl::Hello(xdr::Connection* c, const xdr::SessionRequest& r) {
  if (!session::ValidUserName(r.a)) {
    return InvalidArgument("hello: user name " + Quote(r.a, 64) +
                           " is not 1 to 64 letters, digits, - _ . @; start poly with --user NAME");
  }
  if (Status st = session::CheckFieldCaps("hello", r.a, r.b, r.c); !st.ok()) return st;
  if (auto other = conn_of_.find(r.a); other != conn_of_.end()) {
    return InvalidArgument("hello: " + r.a + " is already connected to this session (from " + other->second->peer() +
                           "); a second connection for a connected name is refused and the first one stays; close "
                           "the other POLY first (or wait until the manager notices it is gone)");
  }
  if (manager_.IsMember(r.a) && !manager_.Authentic(r.a, r.b)) {
    return InvalidArgument("hello: " + r.a + " is a member of this session and this connection did not present " + r.a +
                           "'s member token; only the POLY that joined as " + r.a +
                           " (it keeps the token) can rejoin; otherwise ask the leader to remove " + r.a +
                           " and invite you again");
  }
  if (!manager_.IsMember(r.a) && !manager_.MayClaim(r.a, r.b)) {
    return InvalidArgument("hello: " + r.a + " has asked to join this session and this connection did not present the "
                           "token the manager gave that request; only the POLY that asked can come back while it waits; "
                           "otherwise ask the leader to refuse the request, then ask again");
  }
  user_of_[c] = r.a;
  conn_of_[r.a] = c;
  auto timer = away_.find(r.a);
  if (timer != away_.end()) timer->second->cancel();
  Log("hello " + r.a + " from " + c->peer() + (manager_.IsMember(r.a) ? ", a member (token checked)" : ""));
  return Status::Ok();
}

// Changes and talk from one member, each at most at its rate (a token bucket per member).
Status Daemon::Impl::CheckRate(const std::string& user, const std::string& op) {
  const bool change = op == "action" || op == "take" || op == "release";
  if ((!change && op != "say") || !manager_.IsMember(user)) return Status::Ok();
  const double rate = change ? cfg_.changes_per_s : cfg_.says_per_s;
  if ((change ? change_rate_ : say_rate_)[user].Take(rate)) return Status::Ok();
  Log("refused " + op + " of " + user + ": over the rate");
  return InvalidArgument(op + ": you sent more than " + std::to_string(static_cast<long long>(rate)) + " " +
                         (change ? "changes" : "say messages") + " a second (the cap " +
                         (change ? "--max-changes-per-s" : "--max-says-per-s") +
                         "); this one was not done; slow down and send it again");
}

void Daemon::Impl::Journal(const std::string& user, const std::string& op) {
  if (journal_fd_ >= 0) unwritten_.push_back(EncodeRecord({++record_, user, op, "", "", ""}));
}

void Daemon::Impl::StartExpiry(const std::string& user) {
  auto& timer = away_[user];
  timer = std::make_unique<asio::steady_timer>(io_);
  timer->expires_after(std::chrono::milliseconds(cfg_.away_timeout_ms));
  timer->async_wait([this, user](boost::system::error_code ec) {
    if (ec || conn_of_.count(user)) return;
    auto expired = manager_.Expire(user);
    if (expired.empty()) return;
    Log(user + " did not come back: baton and hot spots released");
    Journal(user, "expire");
    Pending p;
    p.events = std::move(expired);
    Schedule(std::move(p));
  });
}

void Daemon::Impl::OnClose(xdr::Connection* c) {
  recipients_valid_ = false;
  auto it = user_of_.find(c);
  if (it != user_of_.end()) {
    const std::string user = it->second;
    user_of_.erase(it);
    auto cur = conn_of_.find(user);
    if (cur != conn_of_.end() && cur->second == c) {
      conn_of_.erase(cur);
      if (manager_.IsMember(user)) Log(user + " disconnected; away for up to " + std::to_string(cfg_.away_timeout_ms) + " ms");
      auto away = manager_.Away(user);
      if (!away.empty()) {
        Journal(user, "away");
        Pending p;
        p.events = std::move(away);
        Schedule(std::move(p));
        StartExpiry(user);
      }
    }
  }
  asio::post(io_, [this, c] { conns_.erase(c); });
}

Status Daemon::Impl::Start() {
  SHASTRA_RETURN_IF_ERROR(Recover());
  auto acceptor = xdr::Listen(io_, cfg_.listen, !cfg_.secret.empty(), cfg_.insecure, "join and change this session");
  if (!acceptor.ok()) return acceptor.status();
  acceptor_ = std::move(acceptor.value());
  const auto ep = acceptor_->local_endpoint();
  address_ = xdr::JoinHostPort(cfg_.advertise.empty() ? ep.address().to_string() : cfg_.advertise, ep.port());
  listening_ = xdr::JoinHostPort(ep.address().to_string(), ep.port());
  Log("listening on " + listening_ +
      (cfg_.state_path.empty() ? ", no --state: nothing survives a restart" : ", state in " + cfg_.state_path));
  options_.role = "session";
  options_.name = cfg_.name.empty() ? "session:" + std::to_string(::getpid()) : cfg_.name;
  options_.secret = cfg_.secret;
  options_.log = [this](const std::string& text) { Log(text); };
  options_.message_deadline_ms = cfg_.limits.message_deadline_ms;
  if (!cfg_.kernel.empty()) {
    // Registered from the loop, and again whenever the kernel comes back.
    xdr::WireService entry;
    entry.service = "session";
    entry.host = cfg_.advertise.empty() ? ep.address().to_string() : cfg_.advertise;
    entry.port = ep.port();
    entry.pid = static_cast<uint32_t>(::getpid());
    entry.user = cfg_.name;
    kernel_link_ = std::make_unique<kernel::Link>(io_, options_, cfg_.kernel, entry);
    kernel_link_->Start();
  }
  // Participants' requests are small (the caps of session.h); the kernel link above keeps its own.
  options_.max_record = session::kMaxRequestRecord;
  Accept();
  return Status::Ok();
}

void Daemon::Impl::Accept() {
  xdr::AcceptLoop(acceptor_.get(), options_, [this](const ConnPtr& c) {
    conns_[c.get()] = c;
    c->on_message = [this](xdr::Connection* conn, const xdr::Header& h, xdr::Decoder* d) { OnRequest(conn, h, d); };
    c->on_close = [this](xdr::Connection* conn, const std::string&) { OnClose(conn); };
    c->Start();
  }, cfg_.limits);
}

void Daemon::Impl::Stop(const std::string& why) {
  asio::post(io_, [this, why] {
    Log(why + ": stopping");
    Commit();
    if (!failed_ && !cfg_.state_path.empty()) (void)WriteSnapshot();
    io_.stop();
  });
}

void Daemon::Impl::StopOnSignals() {
  signals_ = std::make_unique<asio::signal_set>(io_, SIGINT, SIGTERM);
  signals_->async_wait([this](boost::system::error_code ec, int sig) {
    if (!ec) Stop("signal " + std::to_string(sig));
  });
}

int Daemon::Impl::Run() {
  io_.run();
  return failed_ ? kExitFailure : kExitOk;
}

session::Daemon::Daemon(DaemonConfig config, Env* env) : impl_(std::make_unique<Impl>(std::move(config), env)) {}
session::Daemon::~Daemon() = default;
Status session::Daemon::Start() { return impl_->Start(); }
const std::string& session::Daemon::listening() const { return impl_->listening(); }
int session::Daemon::Run() { return impl_->Run(); }
void session::Daemon::Stop() { impl_->Stop("asked"); }
void session::Daemon::StopOnSignals() { impl_->StopOnSignals(); }

int session::Serve(DaemonConfig config) {
  Daemon daemon(std::move(config), DefaultEnv());
  if (Status st = daemon.Start(); !st.ok()) return Fail("session", st);  // a bad --listen: exit 2
  std::printf("session listening on %s\n", daemon.listening().c_str());
  std::fflush(stdout);
  daemon.StopOnSignals();
  return daemon.Run();
}

}  // namespace shastra
