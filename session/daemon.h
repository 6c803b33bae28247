// session/daemon.h — the session manager daemon (`shastra session`) around session::Manager
// (session/session.h).
//
// Daemon is the manager's server built from a config and an Env (base/env.h: its journal,
// snapshots, clock and log go through it, so tests fail or cut every write, sync and rename in
// process); Serve runs one with the POSIX Env until SIGTERM or SIGINT. One Asio loop thread (the
// one calling Run) owns everything. Requests are
// decided in arrival order; those that change state are appended to the journal (STATE.journal)
// and made durable with one fdatasync per batch (group commit) before anyone hears of them: the
// requester's OK and everyone's events go out after the batch is on disk. Restarted with the same
// state file it resumes where the last acknowledged change left it. A hello names a user (letters,
// digits, - _ . @) and, for a member, carries its token (SessionRequest b): a member is who holds
// the token the manager issued at create, accept or admit; a name that is connected is never taken
// over by a second connection. Session files are opened without following symbolic links, new
// ones exclusively (O_EXCL). Prints "session listening on
// IP:PORT" when ready; logs one line per event to stderr.
#ifndef SHASTRA_SESSION_DAEMON_H_
#define SHASTRA_SESSION_DAEMON_H_

#include <cstddef>
#include <memory>
#include <string>

#include "base/status.h"
#include "xdr/limits.h"

namespace shastra {
class Env;
}

namespace shastra::session {

struct DaemonConfig {
  std::string listen = "127.0.0.1:0";  // IP:PORT
  std::string state_path;              // session file; empty: nothing survives a restart
  std::string secret;                  // empty: no challenge-response
  std::string kernel;                  // HOST:PORT to register with; empty: none
  std::string name;                    // the session's name in the kernel's directory
  std::string advertise;               // the address participants reach it by; empty: the listen one
  bool insecure = false;               // allow a non-loopback listen without a secret
  int away_timeout_ms = 30000;         // how long a disconnected member keeps baton and hot spots
  size_t snapshot_every = 10000;       // rewrite the session file after this many journal records
  size_t snapshot_bytes = 4 << 20;     // ... or after the journal has grown by this many bytes
  bool new_state = false;              // state_path must not exist: a new session (the kernel's spawns)
  double changes_per_s = 500;          // per member: actions, take, release (bursts of 4 s worth)
  double says_per_s = 5;               // per member: say (bursts of 4 s worth)
  xdr::NetLimits limits = xdr::Limits();  // on the connections it accepts, and its message deadline
};

// The most a manager reads back of its session file or journal at a restart (a journal stays
// near snapshot_bytes; one over this is refused, not read).
constexpr size_t kMaxRecoveryBytes = size_t{256} << 20;
// The largest request a participant may send (a record over it closes that connection).
constexpr uint32_t kMaxRequestRecord = 256u << 10;

class Daemon {
 public:
  Daemon(DaemonConfig config, Env* env);  // env outlives the daemon
  ~Daemon();
  Daemon(const Daemon&) = delete;
  Daemon& operator=(const Daemon&) = delete;

  // Recovers the state file (kCorrupt when it is not one) and listens (an error for a listen
  // address it cannot use).
  Status Start();
  const std::string& listening() const;  // "IP:PORT", after Start
  // Serves until Stop (or SIGINT/SIGTERM after StopOnSignals); returns the exit code: kExitOk, or
  // kExitFailure when the journal could not be written — then nothing unsaved was acknowledged
  // and nothing more was done.
  int Run();
  void Stop();           // from any thread: flush the journal, write the snapshot, return from Run
  void StopOnSignals();  // SIGINT and SIGTERM call Stop

  class Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Runs the daemon; returns the process exit code (2 for a listen address it cannot use).
int Serve(DaemonConfig config);

}  // namespace shastra::session

#endif  // SHASTRA_SESSION_DAEMON_H_
