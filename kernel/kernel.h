// kernel/kernel.h — the per-host kernel daemon (`shastra kernel`, paper §2.5, §3) and the calls
// tools make to it.
//
// The daemon (Serve; `shastra kernel` parses its flags in tools/) keeps the host's Directory and Location service: every
// service (renderd, session, poly) registers over a connection it keeps open, and leaves the
// directory when that connection or its process goes. It Distributes: on SPAWN it execs its own
// binary as `renderd` (with --kernel pointing back at it, the kernel's secret and
// --exit-with-parent), waits for the child to register, and answers with where to reach it. It
// Peers with the kernels named by --peer (and, transitively, with theirs: the environment becomes a
// full mesh): each kernel sends its own services to the others whenever they change and a
// heartbeat every --heartbeat-ms; a peer silent for three heartbeats, or whose connection drops,
// leaves with its services, and an outgoing peer link reconnects with backoff. It Brokers: BROKER
// picks idle render servers of the environment first and spawns the rest on the hosts with the
// least load per CPU, forwarding SPAWN to peers. With --secret-file every connection must pass the
// HMAC-SHA256 challenge-response (xdr/conn.h) before anything else.
//
// What a participant may do (every byte from the network is hostile): a peer's name is fixed by
// its first DIRECTORY on a connection (another one closes it), it announces only services of its
// own name, and the first connection to announce a name keeps it; the peers a peer lists are
// dialled only with a shared secret (without one, only --peer addresses are). A REGISTER from
// another host is listed at the connection's own address; one from this host must come from a
// process of the kernel's uid that holds the registering socket under the pid it names
// (Env::PeerOnHost), and only such a child completes a SPAWN. SPAWN and BROKER are bounded by
// max_children (in all) and max_children_per_connection, refused with ERROR 12 beyond them.
//
// Daemon is the kernel built from a Config and an Env (base/env.h: spawning, signalling and
// reaping children, the clock, the CPU count and the log go through it, so brokering and peering
// are tested in process with a fake one); Serve runs one with the POSIX Env. One Asio event-loop
// thread (the one calling Run) owns all state; children are reaped on SIGCHLD; Stop (SIGTERM and
// SIGINT after StopOnSignals) stops the children, then the kernel.
#ifndef SHASTRA_KERNEL_KERNEL_H_
#define SHASTRA_KERNEL_KERNEL_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "xdr/messages.h"
#include "xdr/limits.h"

namespace shastra {
class Env;
}
namespace shastra::xdr {
class Client;
}

namespace shastra::kernel {

// Blocking calls for tools; `secret` empty when the kernel has none. Errors name the kernel.
Result<xdr::Directory> List(const std::string& kernel, const std::string& secret, int timeout_ms);
Result<std::vector<xdr::WireService>> Spawn(const std::string& kernel, const std::string& role, uint32_t count,
                                            const std::string& host, const std::string& secret, int timeout_ms);
Result<std::vector<xdr::WireService>> Broker(const std::string& kernel, const std::string& role, uint32_t count,
                                             const std::string& secret, int timeout_ms);

// Connects to `kernel` as `role` and registers `entry` in its directory: the kernel keeps the
// entry while the returned connection stays open, and relays notices for the entry on it.
Result<std::unique_ptr<xdr::Client>> Register(const std::string& kernel, const std::string& role,
                                              const xdr::WireService& entry, const std::string& secret, int timeout_ms);
// The messages a readable registration connection has: the next one, and every further one
// already read into the client's buffer (which a poll on the fd would not announce). Each relayed
// notice (an invitation: kind "invited", the inviter as user, the session's HOST:PORT as a) is
// the event as decoded; other messages give none. An error when the connection failed.
Result<std::vector<xdr::SessionEvent>> ReadNotices(xdr::Client* link);

// "HOST:PORT" of an entry.
std::string Location(const xdr::WireService& s);

struct Config {
  std::string listen = "127.0.0.1:7207";  // HOST:PORT
  std::string advertise;               // the address other hosts use; empty: the listen host
  std::vector<std::string> peers;      // other hosts' kernels to join
  std::string secret, secret_file;     // the secret, and its file for the servers spawned
  bool insecure = false;               // allow a non-loopback listen without a secret
  int heartbeat_ms = 1000;
  int spawn_timeout_ms = 20000;
  int renderd_threads = 0;             // --threads for spawned render servers; 0: all cores
  int max_children = 64;               // spawned processes alive at once, in all
  int max_children_per_connection = 32;  // of those, asked for by one connection (a peer's included)
  xdr::NetLimits limits = xdr::Limits();  // on the connections it accepts, and its message deadline
  // Where spawned session managers keep their files: a private directory (this user's, mode
  // 0700; Start refuses any other); empty: /tmp/shastra-UID, created so.
  std::string state_dir;
  std::string self_exe;                // this binary, exec'ed to spawn servers
  // Started by a cluster launcher (kernel/launch.h): "mpi" or "slurm" adds the kernels of the
  // job's lower ranks to `peers` at Start, through the files in `rendezvous` when it is set.
  std::string peers_from, rendezvous;
  int rendezvous_timeout_ms = 60000;
  std::function<const char*(const char*)> launch_env;  // the launcher's variables; empty: getenv
};

class Daemon {
 public:
  Daemon(Config config, Env* env);  // env outlives the daemon
  ~Daemon();
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  Status Start();                         // listens (an error for an address it cannot use)
  const std::string& name() const;        // "HOST:PORT" other kernels know it by, after Start
  const std::string& listening() const;   // "IP:PORT" it listens on, after Start
  int Run();                              // serves until Stop; returns kExitOk
  void Stop();                            // from any thread: stop the children, then return from Run
  void StopOnSignals();                   // SIGINT and SIGTERM call Stop
  void ReapChildren();                    // from any thread: ask the Env for exited children now (SIGCHLD does)

  class Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Runs the daemon until SIGTERM or SIGINT: prints "kernel listening on HOST:PORT" when ready and
// returns the process exit code (2 for a listen address it cannot use).
int Serve(Config config);

}  // namespace shastra::kernel

#endif  // SHASTRA_KERNEL_KERNEL_H_
