// poly/commands.h — POLY's interface mapper (paper §2.5): the command language (man
// shastra-poly(1)) over an Engine.
//
// One command line in, one result line out ("ok ..." or "error: ..."), for the ASCII interface
// (`shastra poly --ascii`), scripts, the GUI and the network interface, which issue the same
// commands. One table (Interpreter::Table) lists every command with its usage, its summary and
// what runs it: `help` prints it, so the two cannot drift. Modifying commands become Actions:
// locally applied at once; in a session (after "session create|join|request") sent to the
// manager and applied when it has ordered them, like everyone else's. Not thread-safe: one caller.
#ifndef SHASTRA_POLY_COMMANDS_H_
#define SHASTRA_POLY_COMMANDS_H_

#include <memory>
#include <string>
#include <vector>

#include "base/status.h"
#include "poly/engine.h"

namespace shastra::poly {

class SessionLink;  // poly/network.h
struct Notice;      // poly/network.h

class Interpreter {
 public:
  Interpreter(Engine* engine, std::string user);
  ~Interpreter();
  // For "session create" without an address: the kernel that spawns the manager, and the secret.
  void SetKernel(std::string kernel, std::string secret);
  // One line in; the result line out (without a newline). Sets done() after "quit".
  std::string Execute(const std::string& line);
  bool done() const { return done_; }
  // Notices from the session (joined, invited, baton, say, ...), typed, to show the user.
  std::vector<Notice> TakeNotices(int wait_ms = 0);
  int session_fd() const;  // -1 outside a session
  const std::string& user() const { return user_; }
  const std::string& kernel() const { return kernel_; }  // empty without --kernel

 private:
  using Words = std::vector<std::string>;
  // One usage line of the language: the command names it covers, its usage for `help` and its
  // summary for `help NAME` (nullptr: listed with the row before), and what runs it.
  struct Command {
    std::vector<std::string> names;
    const char* usage;
    const char* summary;
    Result<std::string> (Interpreter::*run)(const Words& words);
  };
  static const std::vector<Command>& Table();
  Result<std::string> Run(const Words& words);
  // The commands, one each (Table says which runs which).
  Result<std::string> Help(const Words& w);
  Result<std::string> Quit(const Words& w);
  Result<std::string> State(const Words& w);
  Result<std::string> SaveState(const Words& w);
  Result<std::string> LoadState(const Words& w);
  Result<std::string> Load(const Words& w);
  Result<std::string> Unload(const Words& w);
  Result<std::string> Allow(const Words& w);
  // What `load NAME PATH` does once the volume is read: PATH is this user's choice
  // (Engine::Trust), set as volume NAME's path, the volume kept.
  Result<std::string> Loaded(const std::string& name, const std::string& path, std::shared_ptr<const Volume> volume);
  Result<std::string> View(const Words& w);
  Result<std::string> Tf(const Words& w);
  Result<std::string> Time(const Words& w);
  Result<std::string> Orient(const Words& w);
  Result<std::string> RemoveTable(const Words& w);
  // The volume NAME names: volume NAME, else the volume view NAME shows ("" when neither is).
  std::string VolumeNamed(const std::string& name) const;
  Result<std::string> RenderOn(const Words& w);
  Result<std::string> RenderOptions(const Words& w);
  Result<std::string> Opacity(const Words& w);
  Result<std::string> Iso(const Words& w);
  Result<std::string> WindowLevel(const Words& w);
  Result<std::string> Slice(const Words& w);
  Result<std::string> ViewWord(const Words& w);  // mode, shading, sampler
  Result<std::string> Cutaway(const Words& w);
  Result<std::string> Show(const Words& w);
  Result<std::string> Render(const Words& w);
  Result<std::string> PrivateOrShare(const Words& w);
  Result<std::string> RunSession(const Words& w);  // session, baton, take, release, say, pointer, who, ...
  // Applies (or, in a session, sends) one attribute change. A view's attribute is refused when
  // there is no such view (a typo must not make one) unless `replay` (load-state, session
  // create: whole states, whose views may come before their volumes).
  Status Change(const std::string& object, const std::string& attr, const std::string& value, bool replay = false);
  Engine* engine_;
  std::string user_, kernel_, secret_;
  std::unique_ptr<SessionLink> link_;
  std::vector<Notice> waiting_;  // notices kept while "wait" looks for one
  bool done_ = false;
};

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_COMMANDS_H_
