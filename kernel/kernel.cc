// `shastra kernel`: the per-host directory, location, distribution and brokering daemon, and the
// client calls of kernel/kernel.h. See the header for the contract.
#include "kernel/kernel.h"

#include "xdr/conn.h"  // includes <utility> before Asio

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "base/env.h"
#include "base/flags.h"
#include "kernel/launch.h"
#include "xdr/handshake.h"

namespace shastra {

namespace kernel {

namespace {

Result<xdr::Client*> OpenKernel(xdr::Client* c, const std::string& kernel, const std::string& secret, int timeout_ms,
                               const std::string& role = "client") {
  Status st = c->Open(kernel, role, secret, timeout_ms);
  if (st.ok()) return c;
  // Connection errors name the address already; handshake errors (ERROR from it) do not.
  const std::string& m = st.message();
  std::string text = "kernel " + (m.rfind(kernel + ":", 0) == 0 ? m : kernel + ": " + m);
  if (m.find("connect:") != std::string::npos) text += "; is shastra kernel running there? (shastra kernel --listen " + kernel + ")";
  return IoError(text);
}

Result<std::vector<xdr::WireService>> SpawnLike(const std::string& kernel, const std::vector<uint8_t>& body,
                                                const std::string& secret, int timeout_ms) {
  xdr::Client c;
  auto open = OpenKernel(&c, kernel, secret, timeout_ms);
  if (!open.ok()) return open.status();
  auto reply = c.Call(body);
  if (!reply.ok()) return IoError("kernel " + kernel + ": " + reply.status().message());
  xdr::Decoder d(reply->data(), reply->size());
  xdr::Header h;
  xdr::SpawnReply r;
  if (!xdr::DecodeHeader(&d, &h) || h.type != static_cast<uint32_t>(xdr::MsgType::kSpawnReply) ||
      !xdr::DecodeSpawnReply(&d, &r)) {
    return Corrupt("kernel " + kernel + ": bad SPAWN_REPLY: " + d.status().message());
  }
  return r.entries;
}

}  // namespace

Result<xdr::Directory> List(const std::string& kernel, const std::string& secret, int timeout_ms) {
  xdr::Client c;
  auto open = OpenKernel(&c, kernel, secret, timeout_ms);
  if (!open.ok()) return open.status();
  auto reply = c.Call(xdr::EncodeList(c.NextId()));
  if (!reply.ok()) return IoError("kernel " + kernel + ": " + reply.status().message());
  xdr::Decoder d(reply->data(), reply->size());
  xdr::Header h;
  xdr::Directory dir;
  if (!xdr::DecodeHeader(&d, &h) || h.type != static_cast<uint32_t>(xdr::MsgType::kDirectory) ||
      !xdr::DecodeDirectory(&d, &dir)) {
    return Corrupt("kernel " + kernel + ": bad DIRECTORY: " + d.status().message());
  }
  return dir;
}

Result<std::vector<xdr::WireService>> Spawn(const std::string& kernel, const std::string& role, uint32_t count,
                                            const std::string& host, const std::string& secret, int timeout_ms) {
  return SpawnLike(kernel, xdr::EncodeSpawn({role, count, host}, 1), secret, timeout_ms);
}

Result<std::vector<xdr::WireService>> Broker(const std::string& kernel, const std::string& role, uint32_t count,
                                             const std::string& secret, int timeout_ms) {
  return SpawnLike(kernel, xdr::EncodeBroker({role, count}, 1), secret, timeout_ms);
}

Result<std::unique_ptr<xdr::Client>> Register(const std::string& kernel, const std::string& role,
                                              const xdr::WireService& entry, const std::string& secret, int timeout_ms) {
  auto link = std::make_unique<xdr::Client>();
  auto open = OpenKernel(link.get(), kernel, secret, timeout_ms, role);
  if (!open.ok()) return open.status();
  auto reply = link->Call(xdr::EncodeRegister({entry}, link->NextId()));
  if (!reply.ok()) return IoError("kernel " + kernel + ": " + reply.status().message());
  return link;
}

Result<std::vector<xdr::SessionEvent>> ReadNotices(xdr::Client* link) {
  std::vector<xdr::SessionEvent> notices;
  do {
    auto body = link->Receive();
    if (!body.ok()) return body.status();
    xdr::Decoder d(body->data(), body->size());
    xdr::Header h;
    xdr::SessionEvent e;
    if (xdr::DecodeHeader(&d, &h) && h.type == static_cast<uint32_t>(xdr::MsgType::kSessionEvent) &&
        xdr::DecodeSessionEvent(&d, &e)) {
      notices.push_back(std::move(e));
    }
  } while (link->Buffered());
  return notices;
}

std::string Location(const xdr::WireService& s) { return xdr::JoinHostPort(s.host, s.port); }

}  // namespace kernel

namespace {

namespace asio = boost::asio;
using asio::ip::tcp;

// 32 hex digits from OpenSSL's RAND_bytes: names of session files nobody can guess in advance.
std::string RandomHex() {
  const auto nonce = xdr::RandomNonce();
  return HexBytes(nonce.data(), 16);
}

// The directory for spawned managers' session files: `dir` (empty: /tmp/shastra-UID, created
// 0700), which must be a real directory of this user that nobody else may enter.
Result<std::string> PrivateStateDir(std::string dir) {
  const uid_t me = ::geteuid();
  if (dir.empty()) {
    dir = "/tmp/shastra-" + std::to_string(me);
    if (::mkdir(dir.c_str(), 0700) != 0 && errno != EEXIST) {
      return IoError("cannot create the state directory " + dir + ": " + std::strerror(errno) + "; pass --state-dir DIR");
    }
  }
  struct stat st {};
  if (::lstat(dir.c_str(), &st) != 0) {
    return IoError("--state-dir " + Quote(dir, 200) + ": " + std::strerror(errno) + "; create it with mode 0700");
  }
  if (!S_ISDIR(st.st_mode)) {
    return IoError("--state-dir " + Quote(dir, 200) +
                   " is not a directory (a symbolic link or a file); session files need a private directory of yours");
  }
  if (st.st_uid != me) {
    return IoError("--state-dir " + Quote(dir, 200) + " belongs to uid " + std::to_string(st.st_uid) +
                   ", not to this user (uid " + std::to_string(me) +
                   "); session files need a private directory of yours: pass another --state-dir");
  }
  if (st.st_mode & 077) {
    char mode[8];
    std::snprintf(mode, sizeof mode, "%04o", static_cast<unsigned>(st.st_mode & 07777));
    return IoError("--state-dir " + Quote(dir, 200) + " has mode " + mode +
                   ": others may enter it; session files need a private directory (chmod 700 it)");
  }
  return dir;
}
using Clock = std::chrono::steady_clock;
using ConnPtr = std::shared_ptr<xdr::Connection>;
using Entries = std::vector<xdr::WireService>;
using Done = std::function<void(Result<Entries>)>;

bool Is(const xdr::Header& h, xdr::MsgType t) { return h.type == static_cast<uint32_t>(t); }

std::string Describe(const xdr::WireService& s) {
  return s.service + " " + kernel::Location(s) + " (pid " + std::to_string(s.pid) + ")";
}

using KernelConfig = kernel::Config;

}  // namespace

class kernel::Daemon::Impl {
 public:
  Impl(KernelConfig config, Env* env)
      : cfg_(std::move(config)), env_(env), heartbeat_(io_), broadcast_(io_), sigchld_(io_, SIGCHLD) {}
  Status Start();
  int Run();
  void Stop(const std::string& why) {
    asio::post(io_, [this, why] {
      Log(why + ": stopping " + std::to_string(children_.size()) + " children");
      Shutdown();
    });
  }
  void StopOnSignals() {
    signals_ = std::make_unique<asio::signal_set>(io_, SIGINT, SIGTERM);
    signals_->async_wait([this](boost::system::error_code ec, int sig) {
      if (!ec) Stop("signal " + std::to_string(sig));
    });
  }
  void ReapChildren() {
    asio::post(io_, [this] {
      for (const auto& [pid, status] : env_->Reap()) ChildExited(pid, status);
    });
  }
  const std::string& name() const { return name_; }
  const std::string& listening() const { return listening_; }

 private:
  struct Local {
    xdr::WireService s;
    xdr::Connection* owner = nullptr;  // the registering connection (null: the kernel itself)
    bool on_host = false;              // registered from this host by the process of s.pid
  };
  struct Child {
    std::string role;
    xdr::Connection* requester = nullptr;  // whose quota it counts in; null once that one closed
    std::string state_file;                // a session manager's (--state): removed when the kernel stops
  };
  struct PendingSpawn {
    uint32_t wanted = 0;
    Entries got;
    std::set<pid_t> pids;
    Done done;
    std::unique_ptr<asio::steady_timer> timer;
    bool finished = false;
  };
  // A peer kernel by name. Its first connection to announce the name speaks for it: its
  // directory is the one listed, its heartbeats count and forwarded SPAWNs go there; the others
  // (two kernels that dialled each other at once) take over in turn when it closes.
  struct Peer {
    std::vector<xdr::Connection*> conns;  // never empty while the peer is in peers_
    std::map<xdr::Connection*, xdr::Directory> dirs;
    uint32_t cpus = 1, load = 0;
    xdr::Directory& dir() { return dirs[conns.front()]; }
    const xdr::Directory& dir() const { return dirs.at(conns.front()); }
  };
  struct Link {
    std::string address;
    bool configured = false;  // a --peer; otherwise learned from a peer's list
    int failures = 0;         // attempts in a row that did not come up
    ConnPtr conn;
    int backoff_ms = 250;
    std::unique_ptr<asio::steady_timer> timer;
  };
  struct Forward {
    xdr::Connection* via = nullptr;
    std::function<void(const xdr::Header&, xdr::Decoder*)> reply;
    std::function<void(const std::string&)> fail;
    std::unique_ptr<asio::steady_timer> timer;
  };

  xdr::ConnOptions Options() const;
  void Accept();
  void Serve(const ConnPtr& c);
  void OnMessage(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d);
  void OnClose(xdr::Connection* c, const std::string& why);
  void PeerReady(xdr::Connection* c);
  void AddLink(const std::string& address, bool configured);
  void DialLearned(const std::string& address, const std::string& listed_by);
  void LinkDown(xdr::Connection* c, const std::string& why);
  Status Vouch(xdr::Connection* c, xdr::WireService* s, bool* on_host);
  Status SpawnQuota(xdr::Connection* requester, uint32_t count) const;
  void ConnectLink(Link* link);
  void Refuse(xdr::Connection* c, uint32_t id, const std::string& text);
  void HandleRegister(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d);
  void HandleSpawn(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d);
  void HandleBroker(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d);
  void HandleDirectory(xdr::Connection* c, xdr::Decoder* d);
  void SpawnLocal(const std::string& role, uint32_t count, xdr::Connection* requester, Done done);
  void SpawnOn(const std::string& kernel, const std::string& role, uint32_t count, xdr::Connection* requester,
               Done done);
  void ChildExited(pid_t pid, int status);
  void FinishSpawn(const std::shared_ptr<PendingSpawn>& p, Result<Entries> r);
  void Heartbeat();
  // A changed directory goes to the peers within 50 ms (changes in that time together), or at
  // once (`soon`) at most every 20 ms: a server that turns busy, which a peer may hold for a client.
  void ScheduleBroadcast(bool soon = false);
  void Broadcast();
  Clock::time_point last_soon_{};
  xdr::Directory OwnDirectory() const;
  xdr::Directory Environment() const;
  uint32_t LocalLoad() const;
  void Reap();
  void Shutdown();
  void Log(const std::string& text) const { env_->Log("kernel", text); }

  KernelConfig cfg_;
  Env* env_;
  asio::io_context io_;
  std::unique_ptr<tcp::acceptor> acceptor_;
  asio::steady_timer heartbeat_, broadcast_;
  asio::signal_set sigchld_;
  std::unique_ptr<asio::signal_set> signals_;
  std::string listening_;     // IP:PORT
  bool broadcast_pending_ = false;
  std::string name_, host_;   // host_: the address others reach this host by (--advertise)
  std::string listen_ip_;     // the address listened on; spawned servers listen there too
  uint16_t port_ = 0;
  uint32_t cpus_ = 1;
  uint64_t started_ = 0;
  std::map<uint64_t, Local> locals_;
  uint64_t next_local_ = 1;
  std::map<xdr::Connection*, uint64_t> registered_by_;
  std::map<xdr::Connection*, ConnPtr> conns_;                // every open connection
  std::map<xdr::Connection*, Clock::time_point> last_seen_;  // peer kernels only
  std::map<xdr::Connection*, std::string> kernel_of_;        // peer connection -> kernel name
  std::map<std::string, Peer> peers_;
  std::map<std::string, std::unique_ptr<Link>> links_;       // outgoing, by address
  std::set<std::string> undialled_;                          // learned, not dialled (said once)
  // Render servers handed out by BROKER (or started while one is in flight), by location: not
  // idle for another BROKER until they report a load (their client came) or the time is up.
  std::map<std::string, Clock::time_point> reserved_;
  uint32_t brokering_ = 0;  // BROKER requests still waiting for spawns
  std::unique_ptr<Launch> launch_;  // --peers-from
  uint16_t slurm_base_port_ = 0;    // slurm by the nodelist: rank 0's port
  std::string rendezvous_file_;     // this task's, removed at the end
  Status PrepareLaunch();
  Status Rendezvous();
  void Reserve(const xdr::WireService& s);
  bool Reserved(const xdr::WireService& s);
  void NoteLoad(const xdr::WireService& s);
  std::map<pid_t, Child> children_;
  std::vector<std::shared_ptr<PendingSpawn>> spawns_;
  std::map<uint32_t, Forward> forwards_;
  uint32_t next_forward_ = 1;
};

xdr::ConnOptions kernel::Daemon::Impl::Options() const {
  xdr::ConnOptions o;
  o.role = "kernel";
  o.name = name_;
  o.secret = cfg_.secret;
  o.log = [this](const std::string& text) { Log(text); };
  o.message_deadline_ms = cfg_.limits.message_deadline_ms;
  return o;
}

uint32_t kernel::Daemon::Impl::LocalLoad() const {
  uint32_t load = 0;
  for (const auto& [id, l] : locals_) {
    if (l.s.service == "renderd") load += l.s.load;
  }
  return load;
}

xdr::Directory kernel::Daemon::Impl::OwnDirectory() const {
  xdr::Directory dir;
  dir.kernel = name_;
  dir.cpus = cpus_;
  xdr::WireService self;
  self.service = "kernel";
  self.host = host_;
  self.port = port_;
  self.pid = static_cast<uint32_t>(::getpid());
  self.load = LocalLoad();
  self.cpus = cpus_;
  self.since = started_;
  self.kernel = name_;
  dir.entries.push_back(self);
  for (const auto& [id, l] : locals_) dir.entries.push_back(l.s);
  for (const auto& [name, p] : peers_) dir.peers.push_back(name);
  return dir;
}

xdr::Directory kernel::Daemon::Impl::Environment() const {
  xdr::Directory dir = OwnDirectory();
  for (const auto& [name, p] : peers_) {
    for (const auto& e : p.dir().entries) dir.entries.push_back(e);
  }
  return dir;
}

void kernel::Daemon::Impl::ScheduleBroadcast(bool soon) {
  const auto now = Clock::now();
  if (soon && now - last_soon_ >= std::chrono::milliseconds(20)) {
    last_soon_ = now;
    return Broadcast();  // a pending one still goes: it says the same or newer
  }
  if (broadcast_pending_) return;
  broadcast_pending_ = true;
  broadcast_.expires_after(std::chrono::milliseconds(50));
  broadcast_.async_wait([this](boost::system::error_code ec) {
    broadcast_pending_ = false;
    if (!ec) Broadcast();
  });
}

void kernel::Daemon::Impl::Broadcast() {
  const auto body = xdr::EncodeDirectory(OwnDirectory(), 0);
  for (const auto& [c, name] : kernel_of_) conns_[c]->Send(body);
  // Peers whose name we do not know yet (their DIRECTORY has not arrived) get it too.
  for (const auto& [c, t] : last_seen_) {
    if (!kernel_of_.count(c)) conns_[c]->Send(body);
  }
}

void kernel::Daemon::Impl::Refuse(xdr::Connection* c, uint32_t id, const std::string& text) {
  Log("refused " + c->peer() + ": " + text);
  c->Send(xdr::EncodeError({static_cast<uint32_t>(xdr::WireError::kRefused), text}, id));
}

void kernel::Daemon::Impl::Accept() {
  xdr::AcceptLoop(
      acceptor_.get(), Options(),
      [this](const ConnPtr& c) {
        Serve(c);
        c->Start();
      },
      cfg_.limits);
}

void kernel::Daemon::Impl::Serve(const ConnPtr& c) {
  conns_[c.get()] = c;
  c->on_ready = [this](xdr::Connection* conn) {
    if (conn->peer_role() == "kernel") PeerReady(conn);
  };
  c->on_message = [this](xdr::Connection* conn, const xdr::Header& h, xdr::Decoder* d) { OnMessage(conn, h, d); };
  c->on_close = [this](xdr::Connection* conn, const std::string& why) { OnClose(conn, why); };
}

void kernel::Daemon::Impl::PeerReady(xdr::Connection* c) {
  last_seen_[c] = Clock::now();
  c->Send(xdr::EncodeDirectory(OwnDirectory(), 0));
  Log("peer link up " + c->peer());
}

void kernel::Daemon::Impl::OnMessage(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  const bool from_kernel = last_seen_.count(c) != 0;
  if (from_kernel) last_seen_[c] = Clock::now();
  using T = xdr::MsgType;
  if (Is(h, T::kRegister)) return HandleRegister(c, h, d);
  if (Is(h, T::kLoad)) {
    xdr::Load m;
    if (!xdr::DecodeLoad(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
    auto it = registered_by_.find(c);
    if (it == registered_by_.end()) return Refuse(c, h.request_id, "LOAD from a connection that has not registered");
    const bool woke = locals_[it->second].s.load == 0 && m.load > 0;
    locals_[it->second].s.load = m.load;
    NoteLoad(locals_[it->second].s);
    return ScheduleBroadcast(woke);
  }
  if (Is(h, T::kList)) {
    if (!xdr::DecodeList(d)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
    return c->Send(xdr::EncodeDirectory(Environment(), h.request_id));
  }
  if (Is(h, T::kSessionRequest)) {
    // A session manager's notice for a user's POLY (an invitation): delivered to the POLY
    // registered under that name here, and passed once to the peers for theirs.
    xdr::SessionRequest m;
    if (!xdr::DecodeSessionRequest(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
    if (m.op != "notify" && m.op != "notify-local") return Refuse(c, h.request_id, "the kernel relays only notify");
    const auto space = m.c.find(' ');
    const xdr::SessionEvent ev{0, m.b, m.c.substr(0, space), space == std::string::npos ? "" : m.c.substr(space + 1), "", ""};
    size_t delivered = 0;
    for (const auto& [id, l] : locals_) {
      if (l.s.service != "poly" || l.s.user != m.a || !l.owner) continue;
      conns_[l.owner]->Send(xdr::EncodeSessionEvent(ev, 0));
      ++delivered;
    }
    Log("notice " + m.b + " for " + Quote(m.a, 64) + ": delivered to " + std::to_string(delivered) + " POLY here");
    if (m.op == "notify") {
      for (const auto& [pc, name] : kernel_of_) {
        conns_[pc]->Send(xdr::EncodeSessionRequest({"notify-local", m.a, m.b, m.c}, 0));
      }
    }
    return;
  }
  if (Is(h, T::kSpawn)) return HandleSpawn(c, h, d);
  if (Is(h, T::kBroker)) return HandleBroker(c, h, d);
  if (from_kernel && Is(h, T::kDirectory)) return HandleDirectory(c, d);
  if (from_kernel && Is(h, T::kHeartbeat)) {
    xdr::Heartbeat m;
    if (!xdr::DecodeHeartbeat(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
    auto it = kernel_of_.find(c);
    if (it == kernel_of_.end()) return;
    Peer& p = peers_[it->second];
    if (p.conns.front() == c) p.cpus = std::max(1u, m.cpus), p.load = m.load;
    return;
  }
  if (from_kernel && (Is(h, T::kSpawnReply) || Is(h, T::kError))) {
    auto it = forwards_.find(h.request_id);
    if (it == forwards_.end()) return;  // answer to a request that timed out
    auto reply = std::move(it->second.reply);
    forwards_.erase(it);
    return reply(h, d);
  }
  c->Reject(xdr::WireError::kUnknownType, h.request_id,
            "message type " + std::to_string(h.type) + " (" + xdr::MsgTypeName(h.type) + ") is not served by the kernel");
}

// Every reference to `c` goes here: its registration, its peer name, its forwarded requests, the
// children it counts for, the outgoing link it was; conns_ last.
void kernel::Daemon::Impl::OnClose(xdr::Connection* c, const std::string& why) {
  auto reg = registered_by_.find(c);
  if (reg != registered_by_.end()) {
    auto it = locals_.find(reg->second);
    if (it != locals_.end()) {
      Log(Describe(it->second.s) + " left the directory (" + why + ")");
      locals_.erase(it);
    }
    registered_by_.erase(reg);
    ScheduleBroadcast();
  }
  for (auto& [pid, child] : children_) {
    if (child.requester == c) child.requester = nullptr;
  }
  if (last_seen_.erase(c)) {
    auto k = kernel_of_.find(c);
    if (k != kernel_of_.end()) {
      const std::string name = k->second;
      kernel_of_.erase(k);
      Peer& p = peers_[name];
      const size_t services = p.dir().entries.size();
      p.conns.erase(std::remove(p.conns.begin(), p.conns.end(), c), p.conns.end());
      p.dirs.erase(c);
      if (p.conns.empty()) {
        Log("peer " + name + " left (" + why + "); its " + std::to_string(services) + " services leave the directory");
        peers_.erase(name);
        ScheduleBroadcast();
      }
    } else {
      Log("peer link down " + c->peer() + " (" + why + ")");
    }
    for (auto it = forwards_.begin(); it != forwards_.end();) {
      if (it->second.via != c) {
        ++it;
        continue;
      }
      auto fail = std::move(it->second.fail);
      it = forwards_.erase(it);
      fail("the link to that kernel dropped (" + why + ")");
    }
  }
  LinkDown(c, why);
  // Last: this may destroy the connection.
  asio::post(io_, [this, c] { conns_.erase(c); });
}

// An outgoing link that was `c` reconnects with backoff; one learned from a peer's list is given
// up after kLearnedAttempts in a row that did not come up (a peer that lists it again revives it).
void kernel::Daemon::Impl::LinkDown(xdr::Connection* c, const std::string& why) {
  constexpr int kLearnedAttempts = 5;
  for (auto it = links_.begin(); it != links_.end(); ++it) {
    Link* l = it->second.get();
    if (l->conn.get() != c) continue;
    l->conn.reset();
    if (!l->configured && ++l->failures >= kLearnedAttempts) {
      Log("peer link to " + l->address + " given up after " + std::to_string(l->failures) +
          " attempts (" + why + "); it was learned from a peer, not given as --peer");
      links_.erase(it);
      return;
    }
    Log("peer link to " + l->address + " down (" + why + "); retrying in " + std::to_string(l->backoff_ms) + " ms");
    l->timer->expires_after(std::chrono::milliseconds(l->backoff_ms));
    l->backoff_ms = std::min(l->backoff_ms * 2, 5000);
    l->timer->async_wait([this, l](boost::system::error_code ec) {
      if (!ec) ConnectLink(l);
    });
    return;
  }
}

void kernel::Daemon::Impl::AddLink(const std::string& address, bool configured) {
  if (address == name_ || links_.count(address)) return;
  auto link = std::make_unique<Link>();
  link->address = address;
  link->configured = configured;
  link->timer = std::make_unique<asio::steady_timer>(io_);
  Link* l = link.get();
  links_[address] = std::move(link);
  ConnectLink(l);
}

void kernel::Daemon::Impl::ConnectLink(Link* l) {
  // Already peered through a connection the other side opened: nothing to do.
  auto p = peers_.find(l->address);
  if (p != peers_.end() && !p->second.conns.empty()) {
    l->timer->expires_after(std::chrono::milliseconds(cfg_.heartbeat_ms * 3));
    l->timer->async_wait([this, l](boost::system::error_code ec) {
      if (!ec && !l->conn) ConnectLink(l);
    });
    return;
  }
  auto c = xdr::Connection::Outgoing(io_, Options());
  l->conn = c;
  Serve(c);
  auto ready = c->on_ready;
  c->on_ready = [l, ready](xdr::Connection* conn) {
    if (conn->peer_role() != "kernel") {
      l->backoff_ms = 5000;  // a wrong address stays wrong: do not hammer it
      conn->Close("--peer " + l->address + " is a " + Quote(conn->peer_role(), 32) + ", not a kernel");
      return;
    }
    l->backoff_ms = 250;
    l->failures = 0;
    ready(conn);
  };
  c->Connect(l->address, std::max(1000, cfg_.heartbeat_ms * 3));
}

void kernel::Daemon::Impl::HandleDirectory(xdr::Connection* c, xdr::Decoder* d) {
  xdr::Directory dir;
  if (!xdr::DecodeDirectory(d, &dir)) return c->Reject(xdr::WireError::kMalformed, 0, d->status().message());
  if (dir.kernel.empty() || dir.kernel == name_) {
    return c->Close("peer announced itself as " + Quote(dir.kernel) + " (this kernel's own name, or none)");
  }
  auto named = kernel_of_.find(c);
  if (named != kernel_of_.end() && named->second != dir.kernel) {
    return c->Reject(xdr::WireError::kRefused, 0,
                     "this connection announced kernel " + Quote(named->second, 64) + " and now " +
                         Quote(dir.kernel, 64) + ": a peer's name is fixed by its first DIRECTORY; reconnect to use another");
  }
  // A peer speaks for its own services only.
  const auto others = std::remove_if(dir.entries.begin(), dir.entries.end(),
                                     [&](const xdr::WireService& e) { return e.kernel != dir.kernel; });
  if (others != dir.entries.end()) {
    Log("peer " + Quote(dir.kernel, 64) + " announced " + std::to_string(dir.entries.end() - others) +
        " services of other kernels; ignored (a peer announces its own only)");
    dir.entries.erase(others, dir.entries.end());
  }
  const bool is_new = !peers_.count(dir.kernel);
  Peer& p = peers_[dir.kernel];
  if (named == kernel_of_.end()) {
    kernel_of_[c] = dir.kernel;
    p.conns.push_back(c);
    if (!is_new) Log("peer " + dir.kernel + " announced again on " + c->peer() + "; its first connection is listed");
  }
  if (p.conns.front() == c) p.cpus = std::max(1u, dir.cpus);
  const std::vector<std::string> listed = dir.peers;
  const std::string name = dir.kernel;
  for (const auto& e : dir.entries) {
    if (e.service != "renderd") continue;
    NoteLoad(e);
    if (brokering_ == 0) continue;
    const auto& old = p.dirs[c].entries;  // a server new since then may have been started for it
    if (std::none_of(old.begin(), old.end(), [&](const auto& o) { return Location(o) == Location(e); })) Reserve(e);
  }
  p.dirs[c] = std::move(dir);
  if (is_new) {
    Log("peer " + name + " joined with " + std::to_string(p.dir().entries.size()) + " services");
    ScheduleBroadcast();  // our peer list changed
  }
  // The kernels our peer knows become ours too: the environment is a full mesh.
  for (const auto& other : listed) {
    if (other != name_ && !peers_.count(other)) DialLearned(other, name);
  }
}

// Only a peer that proved the shared secret may make this kernel dial out; without a secret
// anyone can claim to be a kernel, so only the --peer addresses are dialled.
void kernel::Daemon::Impl::DialLearned(const std::string& address, const std::string& listed_by) {
  if (links_.count(address)) return;
  const bool configured = std::count(cfg_.peers.begin(), cfg_.peers.end(), address) != 0;
  const size_t learned = links_.size() - std::min(links_.size(), cfg_.peers.size());
  if (!cfg_.secret.empty() && !configured && learned >= xdr::kMaxPeers) {
    if (undialled_.size() < xdr::kMaxPeers && undialled_.insert(address).second) {
      Log("not dialling " + Quote(address, 64) + " listed by peer " + Quote(listed_by, 64) + ": already " +
          std::to_string(learned) + " links learned from peers, the most kept");
    }
    return;
  }
  if (!cfg_.secret.empty() || configured) return AddLink(address, configured);
  if (undialled_.size() < xdr::kMaxPeers && undialled_.insert(address).second) {
    Log("not dialling " + Quote(address, 64) + " listed by peer " + Quote(listed_by, 64) +
        ": without --secret-file only --peer addresses are dialled; give it as --peer to join it");
  }
}

// Who may be listed as what. A registration from another host is listed at the address it comes
// from (a claimed host would let anyone point clients anywhere); one from this host must be a
// process of this kernel's uid holding the registering socket under the pid it gives.
Status kernel::Daemon::Impl::Vouch(xdr::Connection* c, xdr::WireService* s, bool* on_host) {
  boost::system::error_code ec;
  const auto from = c->socket().remote_endpoint(ec);
  if (ec) return IoError("cannot tell where the registering connection comes from: " + ec.message());
  auto peer = env_->PeerOnHost(c->socket().native_handle(), static_cast<pid_t>(s->pid));
  if (!peer.ok() && peer.status().code() != Code::kNotFound) {
    return IoError("cannot tell which process registers from " + c->peer() + ": " + peer.status().message());
  }
  *on_host = peer.ok();
  if (!peer.ok()) {
    auto address = from.address();
    if (address.is_v6() && address.to_v6().is_v4_mapped()) {
      address = boost::asio::ip::make_address_v4(boost::asio::ip::v4_mapped, address.to_v6());
    }
    if (s->host != address.to_string()) {
      Log("REGISTER from " + c->peer() + " named host " + Quote(s->host, 64) + "; listed at the address it comes from");
    }
    s->host = address.to_string();
    return Status::Ok();
  }
  const uid_t uid = ::geteuid();
  if (peer->uid != uid) {
    return InvalidArgument("the process registering from " + c->peer() + " runs as uid " + std::to_string(peer->uid) +
                           ", not as this kernel's uid " + std::to_string(uid) +
                           ": only its own user's services register with a kernel; run it as uid " +
                           std::to_string(uid));
  }
  if (!peer->held_by_pid) {
    return InvalidArgument("pid " + std::to_string(s->pid) + " is not the process registering from " + c->peer() +
                           " (it does not hold that socket); a service registers with its own pid");
  }
  // A service listening on every address (or on this kernel's own) is announced by the host name
  // this kernel advertises.
  if (s->host.empty() || s->host == "0.0.0.0" || s->host == "::" || s->host == listen_ip_) s->host = host_;
  return Status::Ok();
}

void kernel::Daemon::Impl::HandleRegister(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  xdr::Register m;
  if (!xdr::DecodeRegister(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  if (registered_by_.count(c)) return Refuse(c, h.request_id, "this connection has already registered a service");
  xdr::WireService s = m.entry;
  bool on_host = false;
  if (Status st = Vouch(c, &s, &on_host); !st.ok()) return Refuse(c, h.request_id, "REGISTER refused: " + st.message());
  s.kernel = name_;
  s.since = env_->UnixNow();
  if (s.cpus == 0) s.cpus = cpus_;
  const uint64_t id = next_local_++;
  locals_[id] = {s, c, on_host};
  registered_by_[c] = id;
  if (brokering_ > 0 && s.service == "renderd") Reserve(s);  // likely started for that BROKER
  Log(Describe(s) + (s.user.empty() ? "" : " user " + Quote(s.user, 64)) + " registered" +
      (on_host ? "" : " from another host"));
  c->Send(xdr::EncodeOk({"registered"}, h.request_id));
  ScheduleBroadcast();
  // Only the child itself, from this host, completes the SPAWN that waits for it, once.
  const auto pid = static_cast<pid_t>(s.pid);
  for (const auto& p : spawns_) {
    if (!on_host || p->finished || !p->pids.count(pid)) continue;
    const bool seen = std::any_of(p->got.begin(), p->got.end(), [&](const auto& g) { return g.pid == s.pid; });
    if (!seen) p->got.push_back(s);
    if (p->got.size() == p->wanted) FinishSpawn(p, p->got);
    break;
  }
}

void kernel::Daemon::Impl::FinishSpawn(const std::shared_ptr<PendingSpawn>& p, Result<Entries> r) {
  if (p->finished) return;
  p->finished = true;
  p->timer->cancel();
  if (!r.ok()) {
    // All or nothing: do not leave servers behind that the requester was told nothing about.
    for (pid_t pid : p->pids) {
      if (children_.count(pid)) env_->Kill(pid, SIGTERM);
    }
  }
  spawns_.erase(std::remove(spawns_.begin(), spawns_.end(), p), spawns_.end());
  p->done(std::move(r));
}

Status kernel::Daemon::Impl::SpawnQuota(xdr::Connection* requester, uint32_t count) const {
  const size_t all = children_.size();
  if (all + count > static_cast<size_t>(cfg_.max_children)) {
    return InvalidArgument("this kernel runs " + std::to_string(all) + " spawned processes of its --max-children " +
                           std::to_string(cfg_.max_children) + "; " + std::to_string(count) +
                           " more would exceed it: use idle ones (shastra ls), stop some, or raise --max-children");
  }
  const size_t mine = static_cast<size_t>(std::count_if(
      children_.begin(), children_.end(), [&](const auto& ch) { return requester && ch.second.requester == requester; }));
  if (mine + count > static_cast<size_t>(cfg_.max_children_per_connection)) {
    return InvalidArgument("this connection has " + std::to_string(mine) + " spawned processes running of the " +
                           std::to_string(cfg_.max_children_per_connection) +
                           " one connection may have (--max-children-per-connection); " + std::to_string(count) +
                           " more would exceed it");
  }
  return Status::Ok();
}

void kernel::Daemon::Impl::SpawnLocal(const std::string& role, uint32_t count, xdr::Connection* requester, Done done) {
  if (Status quota = SpawnQuota(requester, count); !quota.ok()) return done(quota);
  auto p = std::make_shared<PendingSpawn>();
  p->wanted = count;
  p->done = std::move(done);
  p->timer = std::make_unique<asio::steady_timer>(io_);
  spawns_.push_back(p);
  for (uint32_t i = 0; i < count; ++i) {
    // The child registers from the address it listens on; an unspecified one (0.0.0.0) is
    // replaced by this kernel's advertised host when it registers.
    const bool any = listen_ip_ == "0.0.0.0" || listen_ip_ == "::";
    const std::string self = xdr::JoinHostPort(any ? (listen_ip_ == "::" ? "::1" : "127.0.0.1") : listen_ip_, port_);
    std::vector<std::string> args = {cfg_.self_exe, role, "--listen", xdr::JoinHostPort(listen_ip_, 0), "--kernel", self,
                                      "--exit-with-parent"};
    if (role == "renderd" && cfg_.renderd_threads > 0) {
      args.insert(args.end(), {"--threads", std::to_string(cfg_.renderd_threads)});
    }
    std::string state_file;
    if (role == "session") {
      // Each manager keeps its session file in the private --state-dir under a random name that
      // nobody can guess in advance, and starts it new (--new-state): an existing file is never adopted.
      const std::string name = "session-" + RandomHex();
      state_file = cfg_.state_dir + "/" + name + ".state";
      args.insert(args.end(), {"--state", state_file, "--new-state", "--name", name, "--advertise", host_});
    }
    if (!cfg_.secret_file.empty()) args.insert(args.end(), {"--secret-file", cfg_.secret_file});
    if (cfg_.insecure) args.push_back("--insecure");
    // None of the kernel's sockets go with it (Spawn closes them); its readiness line goes to
    // /dev/null: the kernel waits for REGISTER instead.
    SpawnOptions options;
    options.fds = {{1, kDevNull}};
    auto spawned = env_->Spawn(args, options);
    if (!spawned.ok()) {
      FinishSpawn(p, spawned.status());
      return;
    }
    const pid_t pid = spawned.value();
    children_[pid] = {role, requester, state_file};
    p->pids.insert(pid);
    Log("spawned " + role + " pid " + std::to_string(pid));
  }
  p->timer->expires_after(std::chrono::milliseconds(cfg_.spawn_timeout_ms));
  p->timer->async_wait([this, p, role](boost::system::error_code ec) {
    if (ec) return;
    FinishSpawn(p, IoError(std::to_string(p->wanted - p->got.size()) + " of " + std::to_string(p->wanted) + " " + role +
                           " did not register within " + std::to_string(cfg_.spawn_timeout_ms) +
                           " ms; see this kernel's log"));
  });
}

void kernel::Daemon::Impl::SpawnOn(const std::string& kernel, const std::string& role, uint32_t count,
                                   xdr::Connection* requester, Done done) {
  if (kernel.empty() || kernel == name_) return SpawnLocal(role, count, requester, std::move(done));
  auto p = peers_.find(kernel);
  if (p == peers_.end() || p->second.conns.empty()) {
    std::string known = name_;
    for (const auto& [n, peer] : peers_) known += ", " + n;
    return done(NotFound("no kernel " + Quote(kernel) + " in this environment (known: " + known + ")"));
  }
  xdr::Connection* via = p->second.conns.front();
  const uint32_t id = next_forward_++;
  Forward& f = forwards_[id];
  f.via = via;
  auto shared = std::make_shared<Done>(std::move(done));
  f.reply = [this, shared, kernel](const xdr::Header& h, xdr::Decoder* d) {
    if (Is(h, xdr::MsgType::kError)) return (*shared)(IoError("kernel " + kernel + ": " + xdr::ErrorText(d)));
    xdr::SpawnReply r;
    if (!xdr::DecodeSpawnReply(d, &r)) return (*shared)(Corrupt("kernel " + kernel + ": " + d->status().message()));
    // Known here at once, before the peer's next DIRECTORY says so.
    auto p = peers_.find(kernel);
    if (p != peers_.end()) {
      for (const auto& e : r.entries) {
        auto& listed = p->second.dir().entries;
        const bool known = std::any_of(listed.begin(), listed.end(),
                                       [&](const auto& x) { return x.pid == e.pid && x.port == e.port; });
        if (!known && e.kernel == kernel) listed.push_back(e);
      }
    }
    (*shared)(r.entries);
  };
  f.fail = [shared, kernel](const std::string& why) { (*shared)(IoError("kernel " + kernel + ": " + why)); };
  f.timer = std::make_unique<asio::steady_timer>(io_);
  f.timer->expires_after(std::chrono::milliseconds(cfg_.spawn_timeout_ms + 5000));
  f.timer->async_wait([this, id](boost::system::error_code ec) {
    auto it = forwards_.find(id);
    if (ec || it == forwards_.end()) return;
    auto fail = std::move(it->second.fail);
    forwards_.erase(it);
    fail("no answer to the forwarded SPAWN");
  });
  Log("forwarding spawn of " + std::to_string(count) + " " + role + " to " + kernel);
  conns_[via]->Send(xdr::EncodeSpawn({role, count, ""}, id));
}

void kernel::Daemon::Impl::HandleSpawn(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  xdr::Spawn m;
  if (!xdr::DecodeSpawn(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  if (m.role != "renderd" && m.role != "session") {
    return Refuse(c, h.request_id, "unknown role " + Quote(m.role, 32) + "; the kernel spawns renderd and session");
  }
  auto conn = conns_[c];
  const uint32_t id = h.request_id;
  SpawnOn(m.host, m.role, m.count, c, [this, conn, id](Result<Entries> r) {
    if (conn->closed()) return;
    if (!r.ok()) return Refuse(conn.get(), id, r.status().message());
    conn->Send(xdr::EncodeSpawnReply({r.value()}, id));
  });
}

void kernel::Daemon::Impl::HandleBroker(xdr::Connection* c, const xdr::Header& h, xdr::Decoder* d) {
  xdr::Broker m;
  if (!xdr::DecodeBroker(d, &m)) return c->Reject(xdr::WireError::kMalformed, h.request_id, d->status().message());
  if (m.role != "renderd") return Refuse(c, h.request_id, "the kernel brokers renderd only, not " + Quote(m.role, 32));
  // Idle servers first, on the least loaded hosts.
  struct Host {
    std::string kernel;
    double load = 0, cpus = 1;
  };
  std::map<std::string, Host> hosts;
  hosts[name_] = {name_, static_cast<double>(LocalLoad()), static_cast<double>(cpus_)};
  for (const auto& [n, p] : peers_) {
    if (!p.conns.empty()) hosts[n] = {n, static_cast<double>(p.load), static_cast<double>(p.cpus)};
  }
  const xdr::Directory env = Environment();
  Entries idle;
  size_t held = 0;
  for (const auto& e : env.entries) {
    if (e.service != "renderd" || e.load != 0 || !hosts.count(e.kernel)) continue;
    if (Reserved(e)) ++held;
    else idle.push_back(e);
  }
  std::stable_sort(idle.begin(), idle.end(), [&](const auto& a, const auto& b) {
    return hosts[a.kernel].load / hosts[a.kernel].cpus < hosts[b.kernel].load / hosts[b.kernel].cpus;
  });
  if (idle.size() > m.count) idle.resize(m.count);
  // The rest are spawned, each on the host with the least (load + new servers) per CPU.
  std::map<std::string, uint32_t> plan;
  for (const auto& e : idle) hosts[e.kernel].load += 1;
  for (uint32_t i = static_cast<uint32_t>(idle.size()); i < m.count; ++i) {
    auto best = std::min_element(hosts.begin(), hosts.end(), [](const auto& a, const auto& b) {
      return a.second.load / a.second.cpus < b.second.load / b.second.cpus;
    });
    best->second.load += 1;
    ++plan[best->first];
  }
  auto conn = conns_[c];
  struct Job {
    Entries got;
    std::vector<std::string> errors;
    size_t outstanding = 0;
  };
  auto job = std::make_shared<Job>();
  job->got = idle;
  job->outstanding = plan.size();
  for (const auto& e : idle) Reserve(e);  // before any spawn below can let another BROKER in
  const uint32_t id = h.request_id, wanted = m.count;
  auto finish = [this, conn, id, job, wanted, held] {
    for (const auto& e : job->got) Reserve(e);
    if (conn->closed()) return;
    std::string why;
    for (const auto& e : job->errors) why += (why.empty() ? "" : "; ") + e;
    if (job->got.empty()) return Refuse(conn.get(), id, "no render server could be found or started: " + why);
    Log("brokered " + std::to_string(job->got.size()) + " of " + std::to_string(wanted) + " renderd for " + conn->peer() +
        (held ? " (" + std::to_string(held) + " idle ones held for earlier requests)" : "") +
        (why.empty() ? "" : " (" + why + ")"));
    conn->Send(xdr::EncodeSpawnReply({job->got}, id));
  };
  if (plan.empty()) return finish();
  ++brokering_;
  for (const auto& [kernel, count] : plan) {
    SpawnOn(kernel, "renderd", count, c, [this, job, finish](Result<Entries> r) {
      if (r.ok()) job->got.insert(job->got.end(), r->begin(), r->end());
      else job->errors.push_back(r.status().message());
      if (--job->outstanding > 0) return;
      --brokering_;
      finish();
    });
  }
}

// How long a brokered server waits for the requester to connect before it is idle again.
constexpr auto kReservation = std::chrono::seconds(10);

void kernel::Daemon::Impl::Reserve(const xdr::WireService& s) { reserved_[Location(s)] = Clock::now() + kReservation; }

bool kernel::Daemon::Impl::Reserved(const xdr::WireService& s) {
  const auto now = Clock::now();
  for (auto it = reserved_.begin(); it != reserved_.end();) it = it->second <= now ? reserved_.erase(it) : std::next(it);
  return reserved_.count(Location(s)) != 0;
}

// A reserved server that reports a load has been reached by its client; from then on its load says
// whether it is idle.
void kernel::Daemon::Impl::NoteLoad(const xdr::WireService& s) {
  if (s.load > 0 && reserved_.erase(Location(s))) Log("renderd " + Location(s) + " reached by its client (load " +
                                                       std::to_string(s.load) + "): no longer held");
}

void kernel::Daemon::Impl::ChildExited(pid_t pid, int status) {
  auto it = children_.find(pid);
  if (it == children_.end()) return;
  const std::string role = it->second.role;
  children_.erase(it);
  const std::string how = WIFSIGNALED(status) ? "killed by signal " + std::to_string(WTERMSIG(status))
                                              : "exited with status " + std::to_string(WEXITSTATUS(status));
  Log(role + " pid " + std::to_string(pid) + " " + how);
  for (auto l = locals_.begin(); l != locals_.end();) {
    if (!l->second.on_host || l->second.s.pid != static_cast<uint32_t>(pid)) {
      ++l;
      continue;
    }
    Log(Describe(l->second.s) + " left the directory (process gone)");
    if (l->second.owner) registered_by_.erase(l->second.owner);
    l = locals_.erase(l);
    ScheduleBroadcast();
  }
  for (const auto& p : std::vector<std::shared_ptr<PendingSpawn>>(spawns_)) {
    if (!p->pids.count(pid)) continue;
    const bool registered = std::any_of(p->got.begin(), p->got.end(), [&](const auto& s) { return s.pid == static_cast<uint32_t>(pid); });
    if (!registered) FinishSpawn(p, IoError(role + " pid " + std::to_string(pid) + " " + how + " before registering; see this kernel's log"));
  }
}

void kernel::Daemon::Impl::Reap() {
  sigchld_.async_wait([this](boost::system::error_code ec, int) {
    if (ec) return;
    for (const auto& [pid, status] : env_->Reap()) ChildExited(pid, status);
    Reap();
  });
}

void kernel::Daemon::Impl::Heartbeat() {
  heartbeat_.expires_after(std::chrono::milliseconds(cfg_.heartbeat_ms));
  heartbeat_.async_wait([this](boost::system::error_code ec) {
    if (ec) return;
    const auto now = Clock::now();
    const auto limit = std::chrono::milliseconds(3 * cfg_.heartbeat_ms);
    const auto body = xdr::EncodeHeartbeat({cpus_, LocalLoad()}, 0);
    std::vector<xdr::Connection*> silent;
    for (const auto& [c, seen] : last_seen_) {
      if (now - seen > limit) silent.push_back(c);
      else conns_[c]->Send(body);
    }
    for (auto* c : silent) {
      c->Close("no heartbeat for " + std::to_string(3 * cfg_.heartbeat_ms) + " ms");
    }
    Heartbeat();
  });
}

void kernel::Daemon::Impl::Shutdown() {
  acceptor_->close();
  // First: a launcher may kill its tasks soon after asking them to stop.
  if (!rendezvous_file_.empty()) {
    ::unlink(rendezvous_file_.c_str());
    ::rmdir(rendezvous_file_.substr(0, rendezvous_file_.rfind('/')).c_str());  // the last task's empties it
    rendezvous_file_.clear();
  }
  std::vector<std::string> state_files;  // the spawned managers' session files go with them
  for (const auto& [pid, child] : children_) {
    env_->Kill(pid, SIGTERM);
    if (!child.state_file.empty()) state_files.push_back(child.state_file);
  }
  // Give the children a moment to exit cleanly, then make sure.
  for (int round = 0; round < 2 && !children_.empty(); ++round) {
    const auto deadline = Clock::now() + std::chrono::seconds(round == 0 ? 3 : 1);
    while (!children_.empty() && Clock::now() < deadline) {
      const auto exited = env_->Reap();
      for (const auto& [pid, status] : exited) children_.erase(pid);
      if (exited.empty()) std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    for (const auto& [pid, child] : children_) env_->Kill(pid, SIGKILL);
  }
  for (const std::string& f : state_files) {
    for (const std::string& file : {f, f + ".journal", f + ".tmp"}) ::unlink(file.c_str());
  }
  if (!state_files.empty()) Log("removed the session files of " + std::to_string(state_files.size()) + " managers");
  io_.stop();
}

// --peers-from: who this task is, and (slurm by its nodelist) where it listens.
Status kernel::Daemon::Impl::PrepareLaunch() {
  auto env = cfg_.launch_env ? cfg_.launch_env : [](const char* name) -> const char* { return std::getenv(name); };
  auto l = LaunchFromEnv(cfg_.peers_from, env);
  if (!l.ok()) return Status(l.status().code(), "--peers-from " + cfg_.peers_from + ": " + l.status().message());
  launch_ = std::make_unique<Launch>(l.value());
  if (launch_->from != "slurm" || !cfg_.rendezvous.empty() || launch_->pmix) return Status::Ok();
  // By the nodelist: rank 0 on the first node at the --listen port; each task there and
  // elsewhere at that port plus its local id.
  auto split = xdr::SplitHostPort(cfg_.listen, "--listen");
  if (!split.ok()) return split.status();
  const long port = std::strtol(split->port.c_str(), nullptr, 10);
  const std::string why = " (the other tasks find rank 0 on the step's first node at that port); or give --rendezvous DIR";
  if (port == 0) return InvalidArgument("--peers-from slurm needs a fixed --listen port, e.g. --listen 0.0.0.0:7207" + why);
  if (cfg_.secret.empty()) {
    return InvalidArgument("--peers-from slurm without --rendezvous needs --secret-file: the tasks join through rank 0, "
                           "and kernels dial the peers they learn from a peer only with a shared secret" + why);
  }
  if (port + launch_->local_id > 65535) return InvalidArgument("--listen port " + split->port + " + SLURM_LOCALID is past 65535");
  slurm_base_port_ = static_cast<uint16_t>(port);
  cfg_.listen = xdr::JoinHostPort(split->host, static_cast<unsigned>(port + launch_->local_id));
  return Status::Ok();
}

// After listening: the names of the lower ranks' kernels join the peers.
Status kernel::Daemon::Impl::Rendezvous() {
  std::vector<std::string> lower;
  std::string how;
  if (!cfg_.rendezvous.empty()) {
    auto got = ExchangeFiles(*launch_, cfg_.rendezvous, name_, cfg_.rendezvous_timeout_ms,
                             [this](const std::string& text) { Log(text); });
    rendezvous_file_ = RendezvousFile(*launch_, cfg_.rendezvous);
    if (!got.ok()) {
      ::unlink(rendezvous_file_.c_str());
      return got.status();
    }
    lower = std::move(got.value());
    how = "through " + cfg_.rendezvous;
  } else if (launch_->pmix) {
    auto got = ExchangePmix(*launch_, name_, cfg_.rendezvous_timeout_ms);
    if (!got.ok()) return got.status();
    lower = std::move(got.value());
    how = "through PMIx";
  } else {
    if (launch_->rank > 0) lower.push_back(xdr::JoinHostPort(launch_->nodes.at(0), slurm_base_port_));
    how = "by the nodelist";
  }
  std::string list;
  for (const auto& p : lower) list += (list.empty() ? "" : ", ") + p;
  Log(launch_->Describe() + " " + how + ": " + (lower.empty() ? "the first; the others join it" : "peering with " + list));
  cfg_.peers.insert(cfg_.peers.end(), lower.begin(), lower.end());
  return Status::Ok();
}

Status kernel::Daemon::Impl::Start() {
  auto dir = PrivateStateDir(cfg_.state_dir);
  if (!dir.ok()) return dir.status();
  cfg_.state_dir = dir.value();
  if (!cfg_.peers_from.empty()) SHASTRA_RETURN_IF_ERROR(PrepareLaunch());
  auto acceptor = xdr::Listen(io_, cfg_.listen, !cfg_.secret.empty(), cfg_.insecure, "spawn processes as this user");
  if (!acceptor.ok()) return acceptor.status();
  acceptor_ = std::move(acceptor.value());
  const auto address = acceptor_->local_endpoint().address();
  port_ = acceptor_->local_endpoint().port();
  listen_ip_ = address.to_string();
  host_ = cfg_.advertise.empty() ? address.to_string() : cfg_.advertise;
  if (cfg_.advertise.empty() && address.is_unspecified()) {
    char hostname[256] = {};
    ::gethostname(hostname, sizeof hostname - 1);
    host_ = hostname;
  }
  name_ = xdr::JoinHostPort(host_, port_);
  cpus_ = static_cast<uint32_t>(env_->Cpus());
  started_ = env_->UnixNow();
  listening_ = xdr::JoinHostPort(address.to_string(), port_);
  Log("listening on " + listening_ + " as " + name_ + ", " +
      std::to_string(cpus_) + " cpus, protocol " + std::to_string(xdr::kMinVersion) + ".." +
      std::to_string(xdr::kMaxVersion) + (cfg_.secret.empty() ? ", no shared secret" : ", shared secret required") +
      ", heartbeat " + std::to_string(cfg_.heartbeat_ms) + " ms");
  if (launch_) SHASTRA_RETURN_IF_ERROR(Rendezvous());
  Reap();
  Accept();
  Heartbeat();
  for (const auto& p : cfg_.peers) AddLink(p, true);
  return Status::Ok();
}

int kernel::Daemon::Impl::Run() {
  io_.run();
  Log("stopped");
  return kExitOk;
}

kernel::Daemon::Daemon(Config config, Env* env) : impl_(std::make_unique<Impl>(std::move(config), env)) {}
kernel::Daemon::~Daemon() = default;
Status kernel::Daemon::Start() { return impl_->Start(); }
const std::string& kernel::Daemon::name() const { return impl_->name(); }
const std::string& kernel::Daemon::listening() const { return impl_->listening(); }
int kernel::Daemon::Run() { return impl_->Run(); }
void kernel::Daemon::Stop() { impl_->Stop("asked"); }
void kernel::Daemon::StopOnSignals() { impl_->StopOnSignals(); }
void kernel::Daemon::ReapChildren() { impl_->ReapChildren(); }

int kernel::Serve(Config config) {
  Daemon kernel(std::move(config), DefaultEnv());
  if (Status st = kernel.Start(); !st.ok()) return Fail("kernel", st);  // a bad --listen: exit 2
  std::printf("kernel listening on %s\n", kernel.listening().c_str());
  std::fflush(stdout);
  kernel.StopOnSignals();
  return kernel.Run();
}

}  // namespace shastra
