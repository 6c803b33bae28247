// poly/gui/app.h — POLY's Motif GUI as one application object: it owns the engine, the command
// Interpreter, the Xt application context and the windows (MainWindow, TfEditor, ColourDialog,
// Controls, RenderOptions, Collaboration), each of which owns its own widgets and state and
// reaches the others through the App it was given. Every Xt callback gets its window through
// client_data (or, for the one Xt action, the widget's XmNuserData): there is no global pointer.
//
// Every GUI action is a command line (Command: the GUI's own commands first, then the
// Interpreter's), so a --script drives the same paths the mouse does. The session link's typed
// Notices come in through Notices(). Everything runs on the Xt event-loop thread but reading a
// volume (ReadOffThread, the engine's reader): a worker thread reads while the event loop goes
// on, with the session's and the kernel's inputs and the script paused until it is done. Errors
// are result lines ("error: ...") shown on the status line and, under a script, printed.
#ifndef SHASTRA_POLY_GUI_APP_H_
#define SHASTRA_POLY_GUI_APP_H_

#include "poly/gui/widgets.h"

#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include "poly/commands.h"
#include "poly/engine.h"
#include "poly/network.h"

namespace shastra::xdr {
class Client;
}

namespace shastra::poly::gui {

class MainWindow;
class TfEditor;
class TimeBar;
class ColourDialog;
class Controls;
class RenderOptions;
class Collaboration;

class App {
 public:
  App(const std::string& user, const std::string& kernel, const std::string& secret,
      const std::vector<std::string>& data_roots = {});
  ~App();
  App(const App&) = delete;
  App& operator=(const App&) = delete;

  // Reads the script (an error line on stderr and false when it cannot be opened).
  bool LoadScript(const std::string& path);
  // Opens the display and builds the main window at `position` ("+X+Y" or ""), runs the event
  // loop until quit; the exit status (1: no display, or a script line failed).
  int Run(char* program, const std::string& position, xdr::Client* kernel_link);

  // gui/commands.cc: a script's or the command field's line, the GUI's own commands first.
  std::string Command(const std::string& line);
  // The session's notices: telepointers and viewing positions go on the panel; the rest to the
  // status line and the collaboration window (and to stdout when a script runs).
  void Notices(const std::vector<Notice>& notices);
  // Keeps an Xt input on the session's connection (which changes when POLY joins or reconnects).
  void WatchSession();
  // Beside the main window rather than over it, each further window a step lower and right.
  void PlaceBeside(Widget dialog, int dy);
  // Processes the X events (and, with inputs, the session's and kernel's) pending now.
  void Flush(bool inputs = false);
  void Quit(int exit_code);
  // Reads a volume on a worker thread while the X event loop runs (the status line says what is
  // read and for how long); returns when it is read. One at a time: a read asked for during
  // another (an expose's render, a second Open) is refused with a sentence saying so.
  Result<Volume> ReadOffThread(const std::string& path, int64_t time);
  bool reading() const { return reading_; }

  Engine& engine() { return engine_; }
  Interpreter& interp() { return *interp_; }
  XtAppContext context() const { return context_; }
  Widget top() const { return top_; }
  bool scripted() const { return !script_.empty(); }
  bool in_session() const { return session_fd_ >= 0; }  // the session's connection is watched
  // The volume/view the main panel shows ("" before one is open).
  const std::string& view() const { return view_; }
  void set_view(std::string view) { view_ = std::move(view); }
  // Notices not yet matched by a script's `wait`.
  std::vector<Notice>& seen() { return seen_; }

  MainWindow& main() { return *main_; }
  TfEditor& tf() { return *tf_; }
  TimeBar& time() { return *time_; }
  ColourDialog& colour() { return *colour_; }
  Controls& controls() { return *controls_; }
  RenderOptions& render() { return *render_; }
  Collaboration& collab() { return *collab_; }

 private:
  static Boolean ScriptStep(XtPointer self);
  static void SessionReadable(XtPointer self, int*, XtInputId*);
  static void KernelReadable(XtPointer self, int*, XtInputId* id);
  static void ReadDone(XtPointer done, int* fd, XtInputId*);
  static void ReadTick(XtPointer self, XtIntervalId*);
  void WatchKernel();
  // The first volume of the state, when the panel shows none yet (joined a session with one).
  bool ShowFirstVolume();

  Engine engine_;
  std::unique_ptr<Interpreter> interp_;
  XtAppContext context_ = nullptr;
  Widget top_ = nullptr;
  std::string view_;
  std::vector<std::string> script_;
  size_t next_line_ = 0;
  int errors_ = 0;
  int exit_code_ = 0;
  int session_fd_ = -1;
  XtInputId session_input_ = 0;
  xdr::Client* kernel_link_ = nullptr;
  XtInputId kernel_input_ = 0;
  // The read in flight (ReadOffThread): its path, when it started, the status-line timer.
  bool reading_ = false;
  std::string reading_path_;
  std::chrono::steady_clock::time_point read_started_{};
  XtIntervalId read_timer_ = 0;
  std::vector<Notice> seen_;
  int placed_ = 0;  // windows placed beside the main one so far
  std::unique_ptr<MainWindow> main_;
  std::unique_ptr<TfEditor> tf_;
  std::unique_ptr<TimeBar> time_;
  std::unique_ptr<ColourDialog> colour_;
  std::unique_ptr<Controls> controls_;
  std::unique_ptr<RenderOptions> render_;
  std::unique_ptr<Collaboration> collab_;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_APP_H_
