// poly/commands.cc — POLY's command language (poly/commands.h).
#include "poly/commands.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include "base/files.h"
#include "base/flags.h"
#include "base/parallel.h"
#include "kernel/kernel.h"
#include "poly/network.h"
#include "xs/xs.h"

namespace shastra::poly {

using session::IsNumber;
using session::ValidName;

namespace {

// "usage: USAGE" unless the command has n words.
Status Need(const std::vector<std::string>& w, size_t n, const char* usage) {
  if (w.size() != n) return InvalidArgument("usage: " + std::string(usage));
  return Status::Ok();
}

Status NameOk(const std::string& name) {
  if (!ValidName(name)) return InvalidArgument(Quote(name, 64) + " is not a name (letters, digits, - _ .; 64 at most)");
  return Status::Ok();
}

// The parts of `text` between `sep`s ("a,,b" has an empty one).
std::vector<std::string> Split(const std::string& text, char sep) {
  std::vector<std::string> out(1);
  for (char c : text) {
    if (c == sep) out.emplace_back();
    else out.back() += c;
  }
  return out;
}

// "NAME WxHxD TYPE", what load and allow answer.
std::string Describe(const std::string& name, const Volume& v) {
  char info[128];
  std::snprintf(info, sizeof info, "%s %lldx%lldx%lld %s", name.c_str(), static_cast<long long>(v.dims[0]),
                static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]), ScalarTypeName(v.type));
  std::string out = info;
  if (v.time_steps > 1) {
    out += "; " + std::to_string(v.time_steps) + " time steps, showing " + std::to_string(v.time_index) + " (time " +
           name + " T picks one)";
  }
  for (const auto& note : v.notes) out += "; note: " + note;  // what the reader changed (DICOM geometry)
  return out;
}

}  // namespace

// The command language, one row per usage line, in the order `help` lists them: a command's
// first row with its name runs it.
const std::vector<Interpreter::Command>& Interpreter::Table() {
  static const std::vector<Command> k = {
      {{"help"}, "help [COMMAND]",
       "list the commands, or COMMAND's usage lines with what each does", &Interpreter::Help},
      {{"load"}, "load NAME PATH",
       "load a volume file (NIfTI, NRRD, MetaImage, DICOM directory) as NAME", &Interpreter::Load},
      {{"unload"}, "unload NAME",
       "forget volume NAME and its view", &Interpreter::Unload},
      {{"allow"}, "allow volume NAME",
       "open volume NAME at the path someone else in the session set (an event volume-refused names it); "
       "paths under poly --data-root DIR open without asking", &Interpreter::Allow},
      {{"view"}, "view NAME azimuth|elevation|roll|zoom|fov|step VALUE",
       "set a camera attribute of NAME's view", &Interpreter::View},
      {{"view"}, "view NAME pan X,Y",
       "move NAME's camera X mm right and Y mm up in its image (view NAME reset: back)", &Interpreter::View},
      {{"view"}, "view NAME from anterior|posterior|left|right|superior|inferior",
       "look at the patient from that side, superior up (the camera's turns start again from there)",
       &Interpreter::View},
      {{"view"}, "view NAME reset",
       "the default camera again", &Interpreter::View},
      {{"view"}, "view NAME of VOLUME",
       "another view of a loaded volume, with its own camera and cutaways", &Interpreter::View},
      {{"tf"}, "tf NAME preset ct-bone|ct-skin|ct-skin-bone|ct-soft|mri-head|grey",
       "the view's transfer function", &Interpreter::Tf},
      {{"time"}, "time NAME [T|next|previous]",
       "the time step a 4D volume shows (NAME: the volume or a view of it; shared, or your own after: private "
       "NAME time); without T: which step it is, of how many", &Interpreter::Time},
      {{"orient"}, "orient NAME [CODE|file]",
       "the patient direction of the volume's voxel axes (e.g. LPS, RAS, LPI), shared; file: as the file says; "
       "without CODE: which it is", &Interpreter::Orient},
      {{"remove-table"}, "remove-table NAME on|off",
       "CT: show only the largest connected body (the table and the head holder dropped), for everyone",
       &Interpreter::RemoveTable},
      {{"opacity"}, "opacity NAME V:A;V:A;... | opacity NAME preset",
       "an edited opacity curve over the preset's colours, or the preset's again", &Interpreter::Opacity},
      {{"mode"}, "mode NAME volume|iso|slice",
       "render mode of the view", &Interpreter::ViewWord},
      {{"iso"}, "iso NAME VALUE",
       "the isosurface value (iso mode; default the middle of the data range)", &Interpreter::Iso},
      {{"slice"}, "slice NAME x|y|z INDEX",
       "the cross section (slice mode; default the middle z slice)", &Interpreter::Slice},
      {{"windowlevel"}, "windowlevel NAME WIDTH LEVEL | windowlevel NAME preset brain|subdural|stroke|bone|soft|lung",
       "the cross section's window and level (default: brain for a head CT, soft tissue for another CT, else "
       "the slice's 1st..99th percentile)", &Interpreter::WindowLevel},
      {{"shading"}, "shading NAME none|zbuffer|gradient",
       "shading of the view", &Interpreter::ViewWord},
      {{"sampler"}, "sampler NAME nearest|trilinear",
       "sampler of the view", &Interpreter::ViewWord},
      {{"cutaway"}, "cutaway NAME add box:x0,y0,z0,x1,y1,z1|plane:nx,ny,nz,d|side:anterior|posterior|left|right|superior|inferior[:P%]",
       "add a cutaway (voxel coordinates, box values may be N%)", &Interpreter::Cutaway},
      {{"cutaway"}, "cutaway NAME clear",
       "remove the view's cutaways", &Interpreter::Cutaway},
      {{"render"}, "render NAME OUT.png [WxH]",
       "render the view to a PNG (default 512x512)", &Interpreter::Render},
      {{"render"}, "render NAME,NAME,... OUT.png,OUT.png,... [WxH]",
       "render several views at once: those of one volume that differ only in cutaways share their samples", &Interpreter::Render},
      {{"render-on"}, "render-on local | render-on servers H:P,... | render-on kernel N",
       "where this POLY's renders run (same image)", &Interpreter::RenderOn},
      {{"render-options"}, "render-options [partition equal:SIZE|adaptive:MIN_KB,MAX_KB] [codec rle0|zstd|none] [in-flight N] [cache on|off]",
       "how distributed renders split and code their work (no arguments: show them)", &Interpreter::RenderOptions},
      {{"private", "share"}, "private NAME ATTRIBUTE | share NAME ATTRIBUTE",
       "keep a view attribute (e.g. cutaways) or a volume's time step your own, or share it again",
       &Interpreter::PrivateOrShare},
      {{"show"}, "show NAME",
       "print the view's attributes", &Interpreter::Show},
      {{"save-state"}, "save-state FILE | load-state FILE",
       "write the shared state to a text file, or make a saved one the state", &Interpreter::SaveState},
      {{"load-state"}, nullptr, nullptr, &Interpreter::LoadState},  // listed with save-state
      {{"state"}, "state",
       "print the state's sequence number and digest", &Interpreter::State},
      {{"session"}, "session create [HOST:PORT]",
       "start a session (a manager spawned by --kernel, or the one at HOST:PORT); you lead it", &Interpreter::RunSession},
      {{"session"}, "session join HOST:PORT CODE | request HOST:PORT | rejoin HOST:PORT [TOKEN]",
       "join when invited (with the invitation code), ask to be admitted, or come back as a member",
       &Interpreter::RunSession},
      {{"session"}, "session decline HOST:PORT CODE",
       "say no to an invitation", &Interpreter::RunSession},
      {{"session"}, "session leave",
       "leave the session", &Interpreter::RunSession},
      {{"session"}, "session token",
       "this member's secret token (for session rejoin HOST:PORT TOKEN from a restarted POLY)", &Interpreter::RunSession},
      {{"session"}, "session invite|admit|refuse|remove|designee USER",
       "leader (or designee): manage participants", &Interpreter::RunSession},
      {{"session"}, "session mode regulated|unregulated",
       "leader: turn-taking with the baton, or free interaction", &Interpreter::RunSession},
      {{"session"}, "session permit USER PERMS | session default PERMS",
       "leader: access,browse,modify,copy (or all, none)", &Interpreter::RunSession},
      {{"baton"}, "baton pass USER | baton request",
       "REGULATED mode: hand over or ask for the baton", &Interpreter::RunSession},
      {{"take", "release"}, "take ITEM | release ITEM",
       "a hot spot: exclusive control of a shared item, e.g. view/head.tf", &Interpreter::RunSession},
      {{"say"}, "say TEXT",
       "a message to the session (TALK)", &Interpreter::RunSession},
      {{"pointer"}, "pointer X Y",
       "move your telepointer (sent coalesced, not logged)", &Interpreter::RunSession},
      {{"who"}, "who",
       "participants with role, permissions, baton and hot spots", &Interpreter::RunSession},
      {{"users"}, "users",
       "the users whose POLY is in the kernel directory (whom session invite can reach)", &Interpreter::RunSession},
      {{"sync"}, "sync",
       "wait until everything ordered so far is applied; print seq and digest", &Interpreter::RunSession},
      {{"wait"}, "wait EVENT [USER]",
       "wait (10 s at most) for a session event, e.g. wait joined bo", &Interpreter::RunSession},
      {{"quit"}, "quit",
       "end the session of commands", &Interpreter::Quit},
  };
  return k;
}


Interpreter::Interpreter(Engine* engine, std::string user) : engine_(engine), user_(std::move(user)) {}

Interpreter::~Interpreter() = default;

void Interpreter::SetKernel(std::string kernel, std::string secret) {
  kernel_ = std::move(kernel);
  secret_ = std::move(secret);
}

int Interpreter::session_fd() const { return link_ ? link_->fd() : -1; }

std::vector<Notice> Interpreter::TakeNotices(int wait_ms) {
  std::vector<Notice> out;
  out.swap(waiting_);
  if (link_) {
    for (auto& n : link_->Poll(wait_ms)) out.push_back(std::move(n));
  }
  // Volume paths someone else set and this POLY will not open: said once, with how to allow.
  for (const Engine::Refusal& r : engine_->TakeRefusals()) {
    out.push_back({Notice::Type::kEvent, "volume-refused", r.user.empty() ? "session" : r.user, r.name,
                   Quote(r.path, 200), "not under a data root of yours; " + Engine::HowToAllow(r.name)});
  }
  return out;
}

Status Interpreter::Change(const std::string& object, const std::string& attr, const std::string& value, bool replay) {
  Action a;
  a.user = user_, a.object = object, a.attr = attr, a.value = value;
  // A view's attribute needs the view (or a volume of that name, whose view it is): a misspelt
  // name must not make a new, empty view. `view NAME of VOLUME` (the volume attribute) makes one.
  if (!replay && object.rfind("view/", 0) == 0 && attr != "volume") {
    const std::string name = object.substr(5);
    const auto& objects = engine_->state().objects;
    if (!objects.count(object) && !objects.count("volume/" + name)) {
      {
        SharedState probe = engine_->state();  // what is wrong with the value is said first
        Action p = a;
        if (p.attr == session::kAppendCutaway) p.attr = "cutaways";
        SHASTRA_RETURN_IF_ERROR(probe.Apply(p));
      }
      std::vector<std::string> known;
      for (const auto& [o, attrs] : objects) {
        const size_t slash = o.find('/');
        if (slash == std::string::npos || (o.compare(0, slash, "view") != 0 && o.compare(0, slash, "volume") != 0)) continue;
        const std::string n = o.substr(slash + 1);
        if (std::find(known.begin(), known.end(), n) == known.end()) known.push_back(n);
      }
      std::sort(known.begin(), known.end());
      std::string list;
      for (const auto& n : known) list += (list.empty() ? "" : ", ") + n;
      const std::string hint = Closest(name, known);
      return NotFound("no view " + Quote(name, 64) + (hint.empty() ? "" : "; did you mean " + Quote(hint, 64) + "?") +
                      (known.empty() ? " (no volume is loaded: load NAME PATH)" : " (views: " + list + ")") +
                      "; to make one: view " + name + " of VOLUME");
    }
  }
  if (engine_->IsPrivate(object, attr)) {
    if (link_) {
      auto browse = link_->Call("browse");  // one's own view of the shared data needs Browse
      if (!browse.ok()) return browse.status();
    }
    return engine_->ApplyPrivate(a);
  }
  if (link_) {
    auto r = link_->Call("action", object, attr, value);
    return r.ok() ? Status::Ok() : r.status();
  }
  return engine_->Apply(a);
}

Result<std::string> Interpreter::RunSession(const Words& w) {
  const std::string& cmd = w[0];
  auto call = [&](const std::string& op, const std::string& a = "", const std::string& b = "") -> Result<std::string> {
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    return link_->Call(op, a, b);
  };
  auto argn = [&](size_t n, const char* usage) -> Status {
    if (w.size() != n) return InvalidArgument("usage: " + std::string(usage));
    return Status::Ok();
  };
  if (cmd == "session") {
    if (w.size() < 2) return InvalidArgument("usage: session create|join|request|rejoin|leave|invite|admit|...");
    const std::string& sub = w[1];
    if (sub == "create" || sub == "join" || sub == "request" || sub == "rejoin") {
      if (link_) return InvalidArgument("already in the session at " + link_->address() + "; session leave first");
      std::string address;
      const bool with_token = sub == "rejoin" && w.size() == 4;  // session rejoin HOST:PORT TOKEN
      const bool with_code = sub == "join" && w.size() == 4;     // session join HOST:PORT CODE
      if (w.size() == 3 || with_token || with_code) {
        address = w[2];
      } else if (sub == "create" && !kernel_.empty()) {
        auto got = kernel::Spawn(kernel_, "session", 1, "", secret_, 30000);
        if (!got.ok()) return got.status();
        address = kernel::Location(got.value().front());
      } else {
        return InvalidArgument("usage: session " + sub + " HOST:PORT" +
                               (sub == "create" ? " (or start poly with --kernel to have one spawned)" : ""));
      }
      auto link = std::make_unique<SessionLink>(engine_, user_, secret_);
      if (with_token) link->set_token(w[3]);
      SHASTRA_RETURN_IF_ERROR(link->Open(address));
      // What the leader has open becomes the session's starting state.
      const SharedState local = engine_->state();
      const char* op = sub == "create" ? "create" : sub == "join" ? "accept" : sub == "request" ? "request" : "rejoin";
      auto r = link->Call(op, with_code ? w[3] : "", "", "0");
      if (!r.ok()) return r.status();
      link_ = std::move(link);
      if (sub == "create") {
        for (const auto& [object, attrs] : local.objects) {
          for (const auto& [attr, value] : attrs) SHASTRA_RETURN_IF_ERROR(Change(object, attr, value, true));
        }
        return "session " + address + " created; you lead it";
      }
      if (sub == "request") return "asked to join " + address + "; waiting for the leader";
      return "joined " + address + " at seq " + std::to_string(link_->applied());
    }
    if (sub == "decline") {
      if (w.size() != 3 && w.size() != 4) return InvalidArgument("usage: session decline HOST:PORT CODE (from the invitation)");
      SessionLink link(engine_, user_, secret_);
      SHASTRA_RETURN_IF_ERROR(link.Open(w[2]));
      auto r = link.Call("decline", w.size() == 4 ? w[3] : "");
      if (!r.ok()) return r.status();
      return "declined " + w[2];
    }
    if (sub == "token") {
      // This member's secret, for a `session rejoin HOST:PORT TOKEN` from a restarted POLY.
      if (!link_ || link_->token().empty()) return InvalidArgument("session token: not a member of a session here");
      return link_->token();
    }
    if (sub == "leave") {
      auto r = call("leave");
      if (link_) {
        for (auto& n : link_->TakeNotices()) waiting_.push_back(std::move(n));
      }
      link_.reset();
      if (!r.ok()) return r.status();
      return std::string("left the session");
    }
    static const std::set<std::string> one_user = {"invite", "admit", "refuse", "remove", "designee"};
    if (one_user.count(sub)) {
      SHASTRA_RETURN_IF_ERROR(argn(3, ("session " + sub + " USER").c_str()));
      return call(sub, w[2]);
    }
    if (sub == "mode") {
      SHASTRA_RETURN_IF_ERROR(argn(3, "session mode regulated|unregulated"));
      return call("mode", w[2]);
    }
    if (sub == "permit") {
      SHASTRA_RETURN_IF_ERROR(argn(4, "session permit USER access,browse,modify,copy|all|none"));
      return call("permit", w[2], w[3]);
    }
    if (sub == "default") {
      SHASTRA_RETURN_IF_ERROR(argn(3, "session default access,browse,modify,copy|all|none"));
      return call("default", w[2]);
    }
    return InvalidArgument("session: " + Quote(sub, 32) + " is not create, join, request, rejoin, token, leave, invite, admit, "
                           "refuse, remove, designee, mode, permit or default");
  }
  if (cmd == "baton") {
    if (w.size() == 3 && w[1] == "pass") return call("baton", "pass", w[2]);
    if (w.size() == 2 && w[1] == "request") return call("baton", "request");
    return InvalidArgument("usage: baton pass USER | baton request");
  }
  if (cmd == "take" || cmd == "release") {
    SHASTRA_RETURN_IF_ERROR(argn(2, (cmd + " ITEM (e.g. view/head.tf)").c_str()));
    return call(cmd, w[1]);
  }
  if (cmd == "say") {
    std::string text;
    for (size_t i = 1; i < w.size(); ++i) text += (i > 1 ? " " : "") + w[i];
    if (text.empty()) return InvalidArgument("usage: say TEXT");
    return call("say", text);
  }
  if (cmd == "pointer") {
    SHASTRA_RETURN_IF_ERROR(argn(3, "pointer X Y"));
    if (!IsNumber(w[1]) || !IsNumber(w[2])) return InvalidArgument("pointer: X and Y are numbers");
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    SHASTRA_RETURN_IF_ERROR(link_->Post("pointer", w[1], w[2]));
    return std::string();
  }
  if (cmd == "who") {
    // The mode and the count, then each member on a line of its own, indented: names and
    // viewing positions others chose, printed escaped (a newline of theirs cannot start a line).
    auto r = call("who");
    if (!r.ok()) return r.status();
    std::vector<std::string> lines;
    std::stringstream in(r.value());
    for (std::string l; std::getline(in, l, '\n');) lines.push_back(l);
    if (lines.empty()) return IoError("who: the session manager sent an empty answer");
    const size_t n = lines.size() - 1;
    std::string out = Printable(lines[0]) + ", " + std::to_string(n) + (n == 1 ? " member" : " members");
    for (size_t i = 1; i < lines.size(); ++i) out += "\n  " + Printable(lines[i]);
    return out;
  }
  if (cmd == "users") {
    // Who could be invited: the POLYs in the kernel directory of the whole environment.
    if (kernel_.empty()) return InvalidArgument("users needs poly --kernel HOST:PORT (the directory is the kernel's)");
    auto dir = kernel::List(kernel_, secret_, 5000);
    if (!dir.ok()) return dir.status();
    std::set<std::string> users;
    for (const auto& e : dir->entries) {
      if (e.service == "poly" && !e.user.empty()) users.insert(e.user);
    }
    std::string out = "users " + std::to_string(users.size());
    for (const auto& u : users) out += (u == *users.begin() ? ": " : " ") + Printable(u);  // names others chose
    return out;
  }
  if (cmd == "sync") {
    // A round trip: everything ordered before it has been applied here when it returns.
    auto r = call("who");
    if (!r.ok()) return r.status();
    return "seq " + std::to_string(engine_->state().seq) + " digest " + engine_->state().Digest() + " order " +
           engine_->History();
  }
  if (cmd == "wait") {
    // wait KIND [USER]: until the session reports such an event (10 s at most).
    if (w.size() < 2 || w.size() > 3) return InvalidArgument("usage: wait EVENT [USER]");
    if (!link_) return InvalidArgument("not in a session; use: session create | session join HOST:PORT");
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < deadline) {
      for (auto& n : link_->Poll(100)) {
        const bool match = n.kind == w[1] && (w.size() == 2 || n.user == w[2]);
        waiting_.push_back(std::move(n));
        if (match) return w[1] + (w.size() == 3 ? " " + w[2] : "");
      }
    }
    return IoError("wait: no " + w[1] + " event within 10 s");
  }
  return InvalidArgument("unknown command " + Quote(cmd, 32) + "; 'help' lists them");
}

std::string Interpreter::Execute(const std::string& line) {
  std::vector<std::string> words;
  std::istringstream in(line);
  for (std::string w; in >> w;) words.push_back(w);
  if (words.empty() || words[0][0] == '#') return "ok";
  auto r = Run(words);
  if (!r.ok()) return "error: " + r.status().message();
  return r.value().empty() ? "ok" : "ok " + r.value();
}

Result<std::string> Interpreter::Run(const Words& w) {
  for (const Command& c : Table()) {
    if (std::find(c.names.begin(), c.names.end(), w[0]) != c.names.end()) return (this->*c.run)(w);
  }
  std::vector<std::string> names;
  for (const Command& c : Table()) names.insert(names.end(), c.names.begin(), c.names.end());
  const std::string hint = Closest(w[0], names);
  return InvalidArgument("unknown command " + Quote(w[0], 32) + (hint.empty() ? "" : "; did you mean " + hint + "?") +
                         "; 'help' lists them");
}

Result<std::string> Interpreter::Help(const Words& w) {
  // help: every usage line; help NAME: NAME's lines with what each does.
  if (w.size() > 2) return InvalidArgument("usage: help [COMMAND]");
  std::string out;
  for (const Command& c : Table()) {
    if (!c.usage) continue;
    if (w.size() == 1) {
      out += (out.empty() ? "" : " | ") + std::string(c.usage);
    } else if (std::find(c.names.begin(), c.names.end(), w[1]) != c.names.end()) {
      out += (out.empty() ? "" : " | ") + std::string(c.usage) + ": " + c.summary;
    }
  }
  if (out.empty()) {
    // A command listed with the row before it (load-state with save-state): that row.
    for (size_t i = 1; i < Table().size(); ++i) {
      const Command& c = Table()[i];
      if (!c.usage && std::find(c.names.begin(), c.names.end(), w[1]) != c.names.end()) {
        return std::string(Table()[i - 1].usage) + ": " + Table()[i - 1].summary;
      }
    }
    return InvalidArgument("help: no command " + Quote(w[1], 32) + "; 'help' lists them");
  }
  return out;
}

Result<std::string> Interpreter::Quit(const Words&) {
  done_ = true;
  return std::string("bye");
}

Result<std::string> Interpreter::State(const Words&) {
  return "seq " + std::to_string(engine_->state().seq) + " digest " + engine_->state().Digest();
}

Result<std::string> Interpreter::SaveState(const Words& w) {
  // The shared state as text, one "OBJECT ATTRIBUTE VALUE" a line (volume paths made
  // absolute, so the file loads from anywhere); written whole, then renamed over FILE.
  SHASTRA_RETURN_IF_ERROR(Need(w, 2, "save-state FILE"));
  std::string text = "# SHASTRA POLY state: OBJECT ATTRIBUTE VALUE (shastra poly: load-state FILE)\n";
  size_t lines = 0;
  for (const auto& [object, attrs] : engine_->state().objects) {
    for (const auto& [attr, value] : attrs) {
      std::string v = value;
      std::error_code ec;
      if (object.rfind("volume/", 0) == 0 && attr == "path") v = std::filesystem::absolute(value, ec).lexically_normal().string();
      text += object + " " + attr + " " + v + "\n";
      ++lines;
    }
  }
  if (Status st = ReplaceFile(w[1], text); !st.ok()) return IoError("save-state: " + st.message());
  return "saved " + std::to_string(engine_->state().objects.size()) + " objects (" + std::to_string(lines) +
         " attributes) to " + w[1];
}

Result<std::string> Interpreter::LoadState(const Words& w) {
  // A file of save-state's becomes the shared state: every line checked first (nothing is
  // changed when one is wrong), then the changes as actions (in a session, the manager's).
  SHASTRA_RETURN_IF_ERROR(Need(w, 2, "load-state FILE"));
  std::ifstream in(w[1]);
  if (!in) return NotFound("load-state: cannot open " + Quote(w[1], 200) + "; check the path");
  std::map<std::string, std::map<std::string, std::string>> wanted;
  std::string line;
  for (int number = 1; std::getline(in, line); ++number) {
    if (line.empty() || line[0] == '#') continue;
    std::istringstream words(line);
    std::string object, attr, value, extra;
    words >> object >> attr >> value;
    const std::string where = "load-state " + w[1] + ":" + std::to_string(number) + ": ";
    if (value.empty() || (words >> extra)) return InvalidArgument(where + "expected OBJECT ATTRIBUTE VALUE, got " + Quote(line, 80));
    const auto slash = object.find('/');
    const std::string kind = object.substr(0, slash);
    if (slash == std::string::npos || (kind != "volume" && kind != "view") || !ValidName(object.substr(slash + 1))) {
      return InvalidArgument(where + Quote(object, 80) + " is not volume/NAME or view/NAME");
    }
    if (attr == "*") return InvalidArgument(where + "'*' is not an attribute");
    Action a;
    a.user = user_, a.object = object, a.attr = attr, a.value = value;
    if (Status st = engine_->Check(a); !st.ok()) return InvalidArgument(where + st.message());
    wanted[object][attr] = value;
  }
  if (in.bad()) return IoError("load-state: cannot read " + Quote(w[1], 200));
  // The file is this user's choice, and so are the volume paths in it.
  for (const auto& [object, attrs] : wanted) {
    auto p = attrs.find("path");
    if (object.rfind("volume/", 0) == 0 && p != attrs.end()) engine_->Trust(p->second);
  }
  size_t changes = 0;
  // Objects and attributes the file does not have go; then what differs is set.
  const auto current = engine_->state().objects;
  for (const auto& [object, attrs] : current) {
    if (!wanted.count(object)) {
      SHASTRA_RETURN_IF_ERROR(Change(object, "*", "", true));
      ++changes;
      continue;
    }
    for (const auto& [attr, value] : attrs) {
      if (wanted[object].count(attr)) continue;
      SHASTRA_RETURN_IF_ERROR(Change(object, attr, "", true));
      ++changes;
    }
  }
  for (const auto& [object, attrs] : wanted) {
    for (const auto& [attr, value] : attrs) {
      if (engine_->state().Get(object, attr) == value) continue;
      SHASTRA_RETURN_IF_ERROR(Change(object, attr, value, true));
      ++changes;
    }
  }
  return "loaded " + std::to_string(wanted.size()) + " objects from " + w[1] + " (" + std::to_string(changes) + " changes)";
}

Result<std::string> Interpreter::Load(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 3, "load NAME PATH"));
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  // Read it here first: a bad file is this user's error, before anyone else sees the action.
  auto read = engine_->Read(w[2]);
  if (!read.ok()) return read.status();
  return Loaded(w[1], w[2], std::make_shared<const Volume>(std::move(read.value())));
}

Result<std::string> Interpreter::Loaded(const std::string& name, const std::string& path,
                                        std::shared_ptr<const Volume> volume) {
  SHASTRA_RETURN_IF_ERROR(NameOk(name));
  engine_->Trust(path);  // this user's own choice: opened as it is, also when it comes back to us
  SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "path", path));
  // A new file starts at its first time step (the one read).
  if (!engine_->Value("volume/" + name, "time").empty()) SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "time", ""));
  engine_->Adopt(name, path, volume);  // read once, not again at the first render
  return Describe(name, *volume);
}

Result<std::string> Interpreter::Allow(const Words& w) {
  // This user agrees to open the path someone else set for volume NAME (and only that path: a
  // later change of it is refused again until allowed again).
  if (w.size() != 3 || w[1] != "volume") return InvalidArgument("usage: allow volume NAME (the NAME of the volume-refused event)");
  SHASTRA_RETURN_IF_ERROR(NameOk(w[2]));
  const std::string path = engine_->state().Get("volume/" + w[2], "path");
  if (path.empty()) return NotFound("allow: no volume " + Quote(w[2], 64) + " in the shared state; 'state' and 'who' show the session");
  engine_->Trust(path);
  auto v = engine_->OpenVolume(w[2]);
  if (!v.ok()) return v.status();
  const std::string who = engine_->SetterOf(w[2]);
  return Describe(w[2], *v.value()) + " from " + Quote(path, 200) + (who.empty() ? "" : " (set by " + who + ")");
}

Result<std::string> Interpreter::Unload(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 2, "unload NAME"));
  SHASTRA_RETURN_IF_ERROR(Change("volume/" + w[1], "*", ""));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "*", ""));
  return std::string();
}

Result<std::string> Interpreter::View(const Words& w) {
  if (w.size() == 3 && w[2] == "reset") {
    for (const char* a : {"azimuth", "elevation", "roll", "zoom", "fov", "pan", "from"}) SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], a, ""));
    return std::string();
  }
  if (w.size() == 4 && w[2] == "from") {
    // A named view: the camera looks from that side, its turns (azimuth, elevation, roll) undone.
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "from", w[3]));
    for (const char* a : {"azimuth", "elevation", "roll"}) {
      if (!engine_->Value("view/" + w[1], a).empty()) SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], a, ""));
    }
    return std::string();
  }
  if (w.size() == 4 && w[2] == "of") {
    SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
    if (engine_->state().Get("volume/" + w[3], "path").empty()) return NotFound("no volume " + Quote(w[3], 64) + " is loaded; load it with: load " + w[3] + " PATH");
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "volume", w[3]));
    return "view " + w[1] + " shows " + w[3];
  }
  SHASTRA_RETURN_IF_ERROR(Need(w, 4, "view NAME azimuth|elevation|roll|zoom|fov|step VALUE | view NAME pan X,Y"));
  static const std::set<std::string> camera = {"azimuth", "elevation", "roll", "zoom", "fov", "step", "pan"};
  if (!camera.count(w[2])) return InvalidArgument("view: " + Quote(w[2], 32) + " is not azimuth, elevation, roll, zoom, fov, step or pan");
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], w[2], w[3]));
  if (link_) {
    // Presence: where this participant is looking from (coalesced by the manager, not logged).
    const std::string v = "view/" + w[1];
    std::string pos = "view " + w[1];
    for (const char* a : {"azimuth", "elevation", "roll", "zoom"}) {
      pos += std::string(" ") + a + " " + engine_->Value(v, a, ViewDefault(a));
    }
    link_->Post("viewpos", pos);
  }
  return std::string();
}

Result<std::string> Interpreter::Tf(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 4, "tf NAME preset PRESET"));
  if (w[2] != "preset") return InvalidArgument("tf: only presets for now: tf NAME preset ct-bone");
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "tf", w[3]));
  return std::string();
}

std::string Interpreter::VolumeNamed(const std::string& name) const {
  if (!engine_->state().Get("volume/" + name, "path").empty()) return name;
  const std::string shown = engine_->Value("view/" + name, "volume");
  return !shown.empty() && !engine_->state().Get("volume/" + shown, "path").empty() ? shown : "";
}

Result<std::string> Interpreter::Time(const Words& w) {
  if (w.size() != 2 && w.size() != 3) return InvalidArgument("usage: time NAME [T|next|previous]");
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  const std::string name = VolumeNamed(w[1]);
  if (name.empty()) return NotFound("no volume or view " + Quote(w[1], 64) + "; load it with: load " + w[1] + " PATH");
  auto say = [&](int64_t t, int64_t steps) {
    return "volume " + name + " at time step " + std::to_string(t) + " of " + std::to_string(steps) +
           (engine_->IsPrivate("volume/" + name, "time") ? " (private)" : "");
  };
  int64_t steps = engine_->StepsOf(name);
  const int64_t now = engine_->TimeOf(name);
  Status unread;
  if (steps == 0) {  // not read yet (or since a session began): read it to know how many
    auto v = engine_->OpenVolume(name);
    if (v.ok()) steps = engine_->StepsOf(name);
    else unread = v.status();
  }
  // (A step someone set that the file lacks fails that read: a number still mends it.)
  const bool number = w.size() == 3 && w[2] != "next" && w[2] != "previous";
  if (!unread.ok() && !number) return unread;
  if (w.size() == 2) return say(now, steps);
  int64_t t = 0;
  if (w[2] == "next" || w[2] == "previous") {
    t = ((w[2] == "next" ? now + 1 : now - 1) % steps + steps) % steps;  // wrapping round, as a player does
  } else {
    double d = 0;
    if (!IsNumber(w[2], &d) || d < 0 || d != std::floor(d) || d >= (1 << 24)) {
      return InvalidArgument("time: " + Quote(w[2], 32) + " is not a time step (0 is the first), next or previous");
    }
    t = static_cast<int64_t>(d);
    if (steps > 0 && t >= steps) {
      return InvalidArgument("volume " + name + " has " + std::to_string(steps) + " time step" +
                             (steps == 1 ? " (0)" : "s (0.." + std::to_string(steps - 1) + ")") + ", not " + w[2]);
    }
  }
  SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "time", std::to_string(t)));
  return steps > 0 ? say(t, steps) : "volume " + name + " at time step " + std::to_string(t);
}

Result<std::string> Interpreter::Orient(const Words& w) {
  if (w.size() != 2 && w.size() != 3) return InvalidArgument("usage: orient NAME [CODE|file]");
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  const std::string name = VolumeNamed(w[1]);
  if (name.empty()) return NotFound("no volume or view " + Quote(w[1], 64) + "; load it with: load " + w[1] + " PATH");
  if (w.size() == 3) {
    if (w[2] == "file") {
      SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "orient", ""));
    } else {
      auto axes = ParseOrientation(w[2]);
      if (!axes.ok()) {
        // (ParseOrientation's sentence names the flag; here it is the command.)
        std::string why = axes.status().message();
        if (why.rfind("--orient ", 0) == 0) why.erase(0, 9);
        return InvalidArgument("orient: " + why);
      }
      SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "orient", OrientationCode(axes.value())));
      // (In a session the change is applied when the manager has ordered it: say what was set.)
      return "volume " + name + " is " + OrientationCode(axes.value()) + ", " + SlicePlane(axes.value()) +
             " (set in the session)";
    }
  }
  auto v = engine_->OpenVolume(name);
  if (!v.ok()) return v.status();
  const Axes axes = engine_->AxesOf(name, *v.value());
  const bool set = w.size() == 2 && !engine_->Value("volume/" + name, "orient").empty();
  return "volume " + name + " is " + OrientationCode(axes) + ", " + SlicePlane(axes) +
         (set ? " (set in the session)" : v.value()->oriented ? " (from the file)" : " (assumed: the file does not say)");
}

Result<std::string> Interpreter::RemoveTable(const Words& w) {
  if (w.size() != 3 || (w[2] != "on" && w[2] != "off")) return InvalidArgument("usage: remove-table NAME on|off");
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  const std::string name = VolumeNamed(w[1]);
  if (name.empty()) return NotFound("no volume or view " + Quote(w[1], 64) + "; load it with: load " + w[1] + " PATH");
  SHASTRA_RETURN_IF_ERROR(Change("volume/" + name, "remove-table", w[2] == "on" ? "on" : ""));
  return "volume " + name + (w[2] == "on" ? ": only the largest body is shown" : ": every body is shown");
}

Result<std::string> Interpreter::RenderOn(const Words& w) {
  // Where renders run, for this participant only: local, these servers, or N from the kernel.
  if (w.size() == 2 && w[1] == "local") {
    SHASTRA_RETURN_IF_ERROR(engine_->RenderOn({}, ""));
    return std::string("rendering locally");
  }
  if (w.size() == 3 && w[1] == "servers") {
    auto list = ParseServerList(w[2]);
    if (!list.ok()) return list.status();
    SHASTRA_RETURN_IF_ERROR(engine_->RenderOn(list.value(), secret_));
    return "rendering on " + std::to_string(list->size()) + (list->size() == 1 ? " server" : " servers");
  }
  if (w.size() == 3 && w[1] == "kernel") {
    double n = 0;
    if (!IsNumber(w[2], &n) || n < 1 || n > 64 || n != std::floor(n)) return InvalidArgument("render-on kernel N: N is a whole number 1..64");
    if (kernel_.empty()) return InvalidArgument("render-on kernel needs poly --kernel HOST:PORT");
    auto got = kernel::Broker(kernel_, "renderd", static_cast<uint32_t>(n), secret_, 60000);
    if (!got.ok()) return got.status();
    std::vector<std::string> servers;
    for (const auto& e : got.value()) servers.push_back(kernel::Location(e));
    SHASTRA_RETURN_IF_ERROR(engine_->RenderOn(servers, secret_));
    return "rendering on " + std::to_string(servers.size()) + (servers.size() == 1 ? " server" : " servers") + " from kernel " + kernel_;
  }
  return InvalidArgument("usage: render-on local | render-on servers H:P,H:P | render-on kernel N");
}

Result<std::string> Interpreter::RenderOptions(const Words& w) {
  // How distributed renders split and code their work: this participant's, not shared.
  DistributedOptions opt = engine_->distributed_options();
  const char* usage = "usage: render-options [partition equal:SIZE|adaptive:MIN_KB,MAX_KB] [codec rle0|zstd|none] "
                      "[in-flight N] [cache on|off]";
  if (w.size() % 2 != 1) return InvalidArgument(usage);
  for (size_t i = 1; i + 1 < w.size(); i += 2) {
    const std::string &key = w[i], &value = w[i + 1];
    double n = 0;
    if (key == "partition") {
      SHASTRA_RETURN_IF_ERROR(ParsePartition(value, &opt));
    } else if (key == "codec") {
      if (!xdr::ParseCodec(value, &opt.codec)) return InvalidArgument("codec " + Quote(value, 16) + " is not rle0, zstd or none");
    } else if (key == "in-flight") {
      if (!IsNumber(value, &n) || n < 1 || n > 64 || n != std::floor(n)) return InvalidArgument("in-flight " + Quote(value, 16) + " is not a whole number 1..64");
      opt.in_flight = static_cast<int>(n);
    } else if (key == "cache") {
      if (value != "on" && value != "off") return InvalidArgument("cache " + Quote(value, 16) + " is not on or off");
      opt.cache = value == "on";
    } else {
      return InvalidArgument(std::string(usage));
    }
  }
  if (w.size() > 1) engine_->SetDistributedOptions(opt);
  return "render-options partition=" + PartitionSpec(opt) + " codec=" + xdr::CodecName(opt.codec) +
         " in-flight=" + std::to_string(opt.in_flight) + " cache=" + (opt.cache ? "on" : "off") + " servers=" +
         std::to_string(engine_->servers().size());
}

Result<std::string> Interpreter::Opacity(const Words& w) {
  if (w.size() == 3 && w[2] == "preset") {
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "opacity", ""));
    return std::string();
  }
  SHASTRA_RETURN_IF_ERROR(Need(w, 3, "opacity NAME VALUE:ALPHA;VALUE:ALPHA;... | opacity NAME preset"));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "opacity", w[2]));
  return std::string();
}

Result<std::string> Interpreter::Iso(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 3, "iso NAME VALUE"));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "iso", w[2]));
  return std::string();
}

Result<std::string> Interpreter::WindowLevel(const Words& w) {
  if (w.size() == 4 && w[2] == "preset") {
    // A radiologist's window in HU, placed in the stored values as the CT presets place theirs.
    double lo = 0, hi = 0;
    SHASTRA_RETURN_IF_ERROR(engine_->RangeOf(w[1], &lo, &hi));
    Window win;
    if (!WindowPreset(w[3], lo < -200 ? 0 : 1024, &win)) {
      return InvalidArgument("windowlevel: preset " + Quote(w[3], 16) + " is not " + kWindowPresets);
    }
    char width[32], level[32];
    std::snprintf(width, sizeof width, "%g", win.width);
    std::snprintf(level, sizeof level, "%g", win.level);
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "window", width));
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "level", level));
    return std::string("window ") + width + " level " + level + " (" + w[3] + ")";
  }
  SHASTRA_RETURN_IF_ERROR(Need(w, 4, "windowlevel NAME WIDTH LEVEL (cross sections) | windowlevel NAME preset NAME"));
  double width = 0;
  if (!IsNumber(w[2], &width) || width <= 0) return InvalidArgument("windowlevel: the width must be a positive number");
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "window", w[2]));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "level", w[3]));
  return std::string();
}

Result<std::string> Interpreter::Slice(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 4, "slice NAME x|y|z INDEX"));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "axis", w[2]));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "index", w[3]));
  return std::string();
}

Result<std::string> Interpreter::ViewWord(const Words& w) {
  const std::string& cmd = w[0];
  SHASTRA_RETURN_IF_ERROR(Need(w, 3, (cmd + " NAME VALUE").c_str()));
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], cmd, w[2]));
  return std::string();
}

Result<std::string> Interpreter::Cutaway(const Words& w) {
  if (w.size() == 3 && w[2] == "clear") {
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "cutaways", ""));
    return std::string();
  }
  SHASTRA_RETURN_IF_ERROR(Need(w, 4, "cutaway NAME add box:...|plane:..."));
  if (w[2] != "add") return InvalidArgument("cutaway: " + Quote(w[2], 32) + " is not add or clear");
  if (w[3].find(';') != std::string::npos) return InvalidArgument("cutaway: add one at a time (no ';')");
  if (link_ && !engine_->IsPrivate("view/" + w[1], "cutaways")) {
    // Shared, in a session: the manager appends to the list as it holds it (concurrent adds land).
    SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], session::kAppendCutaway, w[3]));
    return std::string();
  }
  std::string cuts = engine_->Value("view/" + w[1], "cutaways");
  cuts += (cuts.empty() ? "" : ";") + w[3];
  SHASTRA_RETURN_IF_ERROR(Change("view/" + w[1], "cutaways", cuts));
  return std::string();
}

Result<std::string> Interpreter::Show(const Words& w) {
  SHASTRA_RETURN_IF_ERROR(Need(w, 2, "show NAME"));
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  std::string out = "view " + w[1];
  for (const auto& [k, v] : engine_->Attributes("view/" + w[1])) {
    out += " " + k + "=" + v + (engine_->IsPrivate("view/" + w[1], k) ? "(private)" : "");
  }
  // The time step of its volume, when it has several (or one is chosen).
  const std::string vol = VolumeNamed(w[1]);
  if (!vol.empty() && (engine_->StepsOf(vol) > 1 || !engine_->Value("volume/" + vol, "time").empty())) {
    out += " time=" + std::to_string(engine_->TimeOf(vol)) +
           (engine_->StepsOf(vol) > 0 ? "/" + std::to_string(engine_->StepsOf(vol)) : "") +
           (engine_->IsPrivate("volume/" + vol, "time") ? "(private)" : "");
  }
  return out;
}

Result<std::string> Interpreter::Render(const Words& w) {
  if (w.size() != 3 && w.size() != 4) return InvalidArgument("usage: render NAME[,NAME...] OUT.png[,OUT.png...] [WxH]");
  int width = 512, height = 512;
  int used = 0;
  if (w.size() == 4 && (std::sscanf(w[3].c_str(), "%dx%d%n", &width, &height, &used) != 2 ||
                        used != static_cast<int>(w[3].size()) || width < 1 || height < 1 || width > 16384 ||
                        height > 16384)) {
    return InvalidArgument("render: " + Quote(w[3], 32) + " is not WxH (1..16384 each)");
  }
  // Several views: NAME,NAME,... and as many outputs, OUT,OUT,... (one path may hold commas).
  const std::vector<std::string> names = Split(w[1], ',');
  std::vector<std::string> outs = {w[2]};
  if (names.size() > 1) {
    outs = Split(w[2], ',');
    if (outs.size() != names.size()) {
      return InvalidArgument("render: " + std::to_string(names.size()) + " views need as many outputs, comma-separated (got " +
                             std::to_string(outs.size()) + ")");
    }
    for (size_t i = 0; i < names.size(); ++i) {
      SHASTRA_RETURN_IF_ERROR(NameOk(names[i]));
      if (outs[i].empty()) return InvalidArgument("render: output " + std::to_string(i + 1) + " is empty");
      for (size_t j = 0; j < i; ++j) {
        if (outs[j] == outs[i]) return InvalidArgument("render: two views would write " + Quote(outs[i], 200));
      }
    }
  }
  if (link_) {
    auto copy = link_->Call("copy");  // saving shared objects needs the Copy permission
    if (!copy.ok()) return copy.status();
  }
  if (names.size() == 1) {
    auto img = engine_->Render(w[1], width, height, HardwareThreads());
    if (!img.ok()) return img.status();
    xs::Canvas canvas(img->width, img->height);
    canvas.rgba = img->rgba;
    SHASTRA_RETURN_IF_ERROR(xs::WritePng(canvas, w[2], false));
    return "wrote " + w[2];
  }
  SharedSamples shared;
  auto imgs = engine_->RenderViews(names, width, height, HardwareThreads(), &shared);
  if (!imgs.ok()) return imgs.status();
  for (size_t i = 0; i < names.size(); ++i) {
    xs::Canvas canvas(imgs.value()[i].width, imgs.value()[i].height);
    canvas.rgba = imgs.value()[i].rgba;
    SHASTRA_RETURN_IF_ERROR(xs::WritePng(canvas, outs[i], false));
  }
  char pct[32];
  std::snprintf(pct, sizeof pct, "%.0f%%", 100.0 * shared.SharedFraction());
  std::string wrote;
  for (const auto& o : outs) wrote += (wrote.empty() ? "" : ", ") + o;
  return "rendered " + std::to_string(names.size()) + " views: " + pct + " of samples shared; wrote " + wrote;
}

Result<std::string> Interpreter::PrivateOrShare(const Words& w) {
  const std::string& cmd = w[0];
  SHASTRA_RETURN_IF_ERROR(Need(w, 3, (cmd + " NAME ATTRIBUTE (e.g. cutaways, azimuth, tf)").c_str()));
  SHASTRA_RETURN_IF_ERROR(NameOk(w[1]));
  if (w[2] == "time") {  // the volume's time step: NAME is the volume or a view of it
    const std::string vol = VolumeNamed(w[1]);
    if (vol.empty()) return NotFound(cmd + ": no volume or view " + Quote(w[1], 64));
    engine_->SetPrivate("volume/" + vol, "time", cmd == "private");
    return "time of " + vol + (cmd == "private" ? " is private: the steps you choose stay here"
                                                : " is shared again");
  }
  if (!FindViewAttribute(w[2])) {
    return InvalidArgument(cmd + ": a view has no attribute " + Quote(w[2], 32) + " (a volume's: time)");
  }
  engine_->SetPrivate("view/" + w[1], w[2], cmd == "private");
  return w[2] + (cmd == "private" ? " of " + w[1] + " is private: your changes stay here"
                                  : " of " + w[1] + " is shared again");
}

}  // namespace shastra::poly
