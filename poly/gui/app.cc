// poly/gui/app.cc — the GUI's application object (poly/gui/app.h): the windows, the event loop,
// --script, the session's and the kernel's notices; and RunGui (poly/gui/gui.h).
#include "poly/gui/app.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <fstream>
#include <sstream>
#include <thread>

#include "kernel/kernel.h"
#include "poly/gui/collaboration.h"
#include "poly/gui/colour_dialog.h"
#include "poly/gui/controls.h"
#include "poly/gui/gui.h"
#include "poly/gui/main_window.h"
#include "poly/gui/render_options.h"
#include "poly/gui/tf_editor.h"
#include "poly/gui/time_bar.h"
#include "xdr/conn.h"

namespace shastra::poly {

namespace gui {

App::App(const std::string& user, const std::string& kernel, const std::string& secret,
         const std::vector<std::string>& data_roots)
    : interp_(std::make_unique<Interpreter>(&engine_, user)),
      main_(std::make_unique<MainWindow>(this)),
      tf_(std::make_unique<TfEditor>(this)),
      time_(std::make_unique<TimeBar>(this)),
      colour_(std::make_unique<ColourDialog>(this)),
      controls_(std::make_unique<Controls>(this)),
      render_(std::make_unique<RenderOptions>(this)),
      collab_(std::make_unique<Collaboration>(this)) {
  if (!kernel.empty()) interp_->SetKernel(kernel, secret);
  (void)engine_.SetDataRoots(data_roots);  // checked by poly_tool before the GUI starts
}

App::~App() = default;

bool App::LoadScript(const std::string& path) {
  std::ifstream in(path);
  if (!in) {
    std::fprintf(stderr, "shastra poly: error: --script '%s': cannot open it\n", path.c_str());
    return false;
  }
  for (std::string line; std::getline(in, line);) script_.push_back(line);
  return true;
}

void App::PlaceBeside(Widget dialog, int dy) {
  Position x = 0, y = 0;
  Dimension w = 0;
  XtVaGetValues(top_, XmNx, &x, XmNy, &y, XmNwidth, &w, nullptr);
  // Each further window a step lower and to the right, so that none hides another entirely.
  const int step = 24 * placed_++;
  XtVaSetValues(dialog, XmNdefaultPosition, False, XmNx, x + w + 12 + step, XmNy, y + dy + step, nullptr);
}

void App::Flush(bool inputs) {
  const XtInputMask mask = inputs ? (XtIMXEvent | XtIMAlternateInput) : XtIMXEvent;
  while (XtAppPending(context_) & mask) XtAppProcessEvent(context_, mask);
}

void App::Quit(int exit_code) {
  exit_code_ = exit_code;
  XtAppSetExitFlag(context_);
}

bool App::ShowFirstVolume() {
  for (const auto& [object, attrs] : engine_.state().objects) {
    if (object.rfind("volume/", 0) == 0) {
      view_ = object.substr(7);
      return true;
    }
  }
  return false;
}

void App::Notices(const std::vector<Notice>& notices) {
  bool redraw = false, recompose = false;
  for (const Notice& n : notices) {
    seen_.push_back(n);
    const bool event = n.type == Notice::Type::kEvent;
    if (event && n.kind == "pointer") {
      main_->SetPointer(n.user, std::atoi(n.a.c_str()), std::atoi(n.b.c_str()));
      recompose = true;  // only the overlay moves: no new render
      continue;
    }
    if (event && n.kind == "viewpos") {
      // What `view` posts: "view NAME azimuth A elevation E".
      std::istringstream in(n.a + " " + n.b + " " + n.c);
      std::string word, name;
      double azimuth = 0, elevation = 0;
      in >> word >> name;
      while (in >> word) {
        double v = 0;
        in >> v;
        if (word == "azimuth") azimuth = v;
        if (word == "elevation") elevation = v;
      }
      main_->SetViewpos(n.user, azimuth, elevation);
      recompose = true;
      continue;
    }
    if (event && n.kind == "left") main_->Forget(n.user);
    if (event && n.kind == "action") redraw = true;
    collab_->Hear(n, !scripted());
    const std::string line = n.Line();
    main_->SetStatus(line);
    if (scripted()) {
      std::printf("%s\n", line.c_str());
      std::fflush(stdout);
    }
  }
  // Joined a session with a volume open in it: show it.
  if (view_.empty() && ShowFirstVolume()) redraw = true;
  if (redraw && !view_.empty()) {
    main_->Redraw(false);
  } else if (recompose) {
    main_->Present();
  }
}

// ---- Reading a volume off the event loop's thread -------------------------------------------

void App::ReadDone(XtPointer done, int* fd, XtInputId*) {
  char byte = 0;
  if (::read(*fd, &byte, 1) == 1) *static_cast<bool*>(done) = true;  // the worker's byte: it is done
}

void App::ReadTick(XtPointer data, XtIntervalId*) {
  auto* self = static_cast<App*>(data);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - self->read_started_).count();
  char elapsed[32];
  std::snprintf(elapsed, sizeof elapsed, " (%.1f s)", s);
  self->main_->SetStatus("reading " + Quote(self->reading_path_, 200) + elapsed);
  self->read_timer_ = XtAppAddTimeOut(self->context_, 250, ReadTick, self);
}

Result<Volume> App::ReadOffThread(const std::string& path, int64_t time) {
  if (reading_) {
    return InvalidArgument("still reading " + Quote(reading_path_, 200) + "; try again when it is open");
  }
  int fds[2];
  if (::pipe2(fds, O_CLOEXEC) != 0) return IoError(std::string("cannot make a pipe for the reader: ") + std::strerror(errno));
  // While the worker reads, only X events, timers and its pipe are served: the session's and the
  // kernel's messages wait (the engine and interpreter are in the middle of a command), and so
  // does the script (ScriptStep).
  reading_ = true, reading_path_ = path, read_started_ = std::chrono::steady_clock::now();
  if (session_input_) XtRemoveInput(session_input_);
  session_input_ = 0, session_fd_ = -1;
  if (kernel_input_) XtRemoveInput(kernel_input_);
  kernel_input_ = 0;
  Result<Volume> result = Internal("the reader thread did not report");
  std::thread worker([&result, path, time, out = fds[1]] {
    try {
      ReadOptions options;
      options.time = time;
      result = ReadVolume(path, options);
    } catch (const std::exception& e) {  // bad_alloc of a volume too big for this machine
      result = Internal(Quote(path, 200) + ": reading it failed: " + e.what());
    }
    const char byte = 1;
    (void)!::write(out, &byte, 1);
  });
  bool done = false;
  const XtInputId input = XtAppAddInput(context_, fds[0], reinterpret_cast<XtPointer>(XtInputReadMask), ReadDone, &done);
  main_->SetStatus("reading " + Quote(path, 200));
  read_timer_ = XtAppAddTimeOut(context_, 250, ReadTick, this);
  while (!done) XtAppProcessEvent(context_, XtIMXEvent | XtIMTimer | XtIMAlternateInput);
  XtRemoveInput(input);
  XtRemoveTimeOut(read_timer_);
  read_timer_ = 0;
  worker.join();
  ::close(fds[0]), ::close(fds[1]);
  reading_ = false;
  WatchSession();
  WatchKernel();
  main_->SetStatus(result.ok() ? "read " + Quote(path, 200) : "error: " + result.status().message());
  return result;
}

void App::WatchKernel() {
  if (kernel_link_ && !kernel_input_) {
    kernel_input_ = XtAppAddInput(context_, kernel_link_->fd(), reinterpret_cast<XtPointer>(XtInputReadMask), KernelReadable, this);
  }
}

void App::SessionReadable(XtPointer data, int*, XtInputId*) {
  auto* self = static_cast<App*>(data);
  const uint64_t before = self->engine_.state().seq;
  self->Notices(self->interp_->TakeNotices(0));
  // Someone else's change to the shared state: render it.
  if (self->engine_.state().seq != before && !self->view_.empty()) {
    self->main_->RedrawAll();
    self->tf_->Draw();
  }
  self->WatchSession();
}

void App::WatchSession() {
  const int fd = interp_->session_fd();
  if (fd == session_fd_) return;
  if (session_input_) XtRemoveInput(session_input_);
  session_input_ = 0;
  session_fd_ = fd;
  if (fd >= 0) {
    session_input_ = XtAppAddInput(context_, fd, reinterpret_cast<XtPointer>(XtInputReadMask), SessionReadable, this);
  }
}

// Invitations relayed by the kernel (kind "invited", the inviter, the session's address).
void App::KernelReadable(XtPointer data, int*, XtInputId* id) {
  auto* self = static_cast<App*>(data);
  auto events = kernel::ReadNotices(self->kernel_link_);
  if (!events.ok()) {
    self->main_->SetStatus("lost the kernel: " + events.status().message());
    XtRemoveInput(*id);
    self->kernel_input_ = 0;
    self->kernel_link_ = nullptr;
    return;
  }
  std::vector<Notice> notices;
  for (const auto& e : events.value()) notices.push_back(Notice::Of(e));
  if (!notices.empty()) self->Notices(notices);
}

// Runs one command line as the ASCII interface would, and shows its result; script lines run
// one per turn of the event loop, so that the window is mapped and drawn first.
Boolean App::ScriptStep(XtPointer data) {
  auto* self = static_cast<App*>(data);
  if (!self->main_->ready() || self->reading_) return False;  // a line's read is in flight: after it
  if (self->next_line_ >= self->script_.size()) return True;  // done: stop calling
  const std::string line = self->script_[self->next_line_++];
  const std::string result = self->Command(line);
  std::printf("%s\n", result.c_str());
  std::fflush(stdout);
  if (result.rfind("error:", 0) == 0) ++self->errors_;
  if (self->interp_->done()) {
    self->Quit(self->errors_ > 0 ? 1 : 0);
    return True;
  }
  return False;
}

int App::Run(char* program, const std::string& position, xdr::Client* kernel_link) {
  static String fallback[] = {const_cast<char*>("*fontList: fixed"), const_cast<char*>("*background: grey80"),
                              const_cast<char*>("*panel.background: black"), nullptr};
  int xt_argc = 1;
  char* xt_argv[] = {program, nullptr};
  top_ = XtVaAppInitialize(&context_, "Poly", nullptr, 0, &xt_argc, xt_argv, fallback, XmNtitle, "SHASTRA POLY", nullptr);
  if (!top_) {
    std::fprintf(stderr, "shastra poly: error: cannot open the X display; set DISPLAY or use --ascii\n");
    return 1;
  }
  int px = 0, py = 0;
  if (!position.empty() && std::sscanf(position.c_str(), "+%d+%d", &px, &py) == 2) {
    XtVaSetValues(top_, XmNx, px, XmNy, py, nullptr);
  }
  main_->Create();
  // Renders in flight show their progress (tiles or cells done / total) on the bar and status line.
  engine_.progress = [this](int64_t done, int64_t total) { main_->RenderProgress(done, total); };
  // Every volume read (load, allow, a view's first render, local or someone else's path) runs
  // on a worker thread: a slow file or a series never freezes the window.
  engine_.reader = [this](const std::string& path, int64_t time) { return ReadOffThread(path, time); };
  XtRealizeWidget(top_);
  if (!script_.empty()) XtAppAddWorkProc(context_, ScriptStep, this);
  kernel_link_ = kernel_link;
  WatchKernel();
  XtAppMainLoop(context_);
  return exit_code_;
}

}  // namespace gui

int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path, const std::string& position,
           const std::string& kernel, const std::string& secret, xdr::Client* kernel_link,
           const std::vector<std::string>& data_roots) {
  (void)argc;
  gui::App app(user, kernel, secret, data_roots);
  if (!script_path.empty() && !app.LoadScript(script_path)) return 1;
  return app.Run(argv[0], position, kernel_link);
}

}  // namespace shastra::poly
