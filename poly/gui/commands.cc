// poly/gui/commands.cc — the GUI's own commands of scripts and the command field (App::Command):
// one table (name, usage, handler) drives their dispatch and their lines in `help`; each handler
// parses its words and hands the work to the window that owns the widgets.
#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <set>
#include <sstream>

#include "poly/gui/app.h"
#include "poly/gui/collaboration.h"
#include "poly/gui/colour_dialog.h"
#include "poly/gui/controls.h"
#include "poly/gui/main_window.h"
#include "poly/gui/render_options.h"
#include "poly/gui/tf_editor.h"
#include "poly/gui/time_bar.h"

namespace shastra::poly::gui {

namespace {

// Each handler is given the App, the whole line and the stream after its first two words (the
// command and NAME).
using Handler = std::string (*)(App& app, const std::string& line, std::istringstream& in, const std::string& name);

std::string GuiWindow(App& app, const std::string&, std::istringstream&, const std::string& name) {
  if (name == "collab") {
    app.collab().Show();
    return "ok collaboration window";
  }
  if (name == "controls") {
    app.controls().Show();
    return "ok controls window";
  }
  if (name == "render") {
    app.render().Show();
    return "ok render options window";
  }
  if (name == "help") {
    app.main().ShowHelp();
    return "ok help window";
  }
  return "error: usage: window collab|controls|render|help";
}

std::string GuiPanel(App& app, const std::string&, std::istringstream&, const std::string& name) {
  if (name.empty()) return "error: usage: panel NAME (a view shown in its own panel)";
  return app.main().AddPanel(name);
}

std::string GuiSlider(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // slider NAME VALUE: what dragging that slider of the controls window does (for scripts).
  std::string value;
  in >> value;
  return app.controls().Slider(name, value);
}

std::string GuiTimeSlider(App& app, const std::string&, std::istringstream&, const std::string& name) {
  // timeslider STEP: the main window's time slider dragged to STEP.
  return app.time().Slider(name);
}

std::string GuiPlay(App& app, const std::string&, std::istringstream&, const std::string& name) {
  // play on|off: the time bar's Play toggle; play N: N steps now, one render each.
  return app.time().Play(name);
}

std::string GuiDirectory(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // directory: refresh the collaboration window's directory list; directory wait USER: until
  // USER's POLY is in it (10 s at most); directory invite USER: select USER there and press Invite.
  std::string user;
  in >> user;
  return app.collab().Directory(name, user);
}

std::string GuiCollab(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  std::string a, b;
  in >> a >> b;
  return app.collab().Script(name, a, b);
}

std::string GuiAnswer(App& app, const std::string&, std::istringstream&, const std::string& name) {
  // answer yes|no: what the last invitation's, admittance request's or refused volume's dialog
  // buttons do.
  if (name != "yes" && name != "no") return "error: usage: answer yes|no";
  return app.collab().Answer(name == "yes");
}

std::string GuiPrivacy(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // privacy camera|tf|cutaways|mode private|shared: a collaboration-window toggle.
  std::string state;
  in >> state;
  return app.collab().Privacy(name, state);
}

std::string GuiRenderDialog(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // render-dialog [where local|servers H:P,...|kernel N] [cells equal:SIZE|adaptive:MIN,MAX]
  // [codec C] [in-flight N] [cache on|off] apply: set the Render options window's widgets as a
  // user would, then press Apply (for scripts and tests).
  return app.render().Script(name, in);
}

std::string GuiRecent(App& app, const std::string&, std::istringstream&, const std::string& name) {
  // recent: the list File > Open recent shows; recent N: open its N-th entry (1 = newest).
  const auto list = ReadRecent();
  if (name.empty()) {
    std::string out = "ok recent " + std::to_string(list.size());
    for (size_t i = 0; i < list.size(); ++i) out += (i ? "; " : ": ") + std::to_string(i + 1) + " " + list[i];
    return out;
  }
  char* end = nullptr;
  const long n = std::strtol(name.c_str(), &end, 10);
  if (*end != '\0' || n < 1 || n > static_cast<long>(list.size())) {
    return "error: recent: " + Quote(name, 16) + " is not 1.." + std::to_string(list.size()) + " (see: recent)";
  }
  const std::string& path = list[static_cast<size_t>(n - 1)];
  return app.Command("load " + VolumeName(path) + " " + path);
}

std::string GuiTfcolor(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // tfcolor INDEX #RRGGBB|preset: what the point-colour dialog does to point INDEX (0 = lowest
  // value) of the view's transfer-function curve; the dialog opens on that point.
  std::string colour;
  in >> colour;
  return app.tf().SetColour(name, colour);
}

std::string GuiDrag(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // drag X0 Y0 X1 Y1 [left|middle|right] [shift]: a mouse drag on the view panel, sent through
  // the X server to the panel's own bindings (for scripts and tests).
  int xy[4] = {};
  std::string word;
  xy[0] = std::atoi(name.c_str());
  bool ok = !name.empty();
  for (int i = 1; i < 4 && ok; ++i) ok = static_cast<bool>(in >> xy[i]);
  int button = 1;
  bool shift = false;
  while (ok && in >> word) {
    if (word == "left" || word == "middle" || word == "right") button = word == "left" ? 1 : word == "middle" ? 2 : 3;
    else if (word == "shift") shift = true;
    else ok = false;
  }
  if (!ok) return "error: usage: drag X0 Y0 X1 Y1 [left|middle|right] [shift]";
  if (app.view().empty()) return "error: drag: open a volume first (File > Open, or load NAME PATH)";
  return app.main().Drag(xy, button, shift);
}

std::string GuiType(App& app, const std::string& line, std::istringstream&, const std::string&) {
  // type LINE: LINE typed into the command field and Return pressed (the field's own path).
  return app.main().RunTyped(line.size() > 5 ? line.substr(5) : "");
}

std::string GuiResize(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // resize W H [panel NAME]: the main window (or the window of the panel showing view NAME)
  // made as big as a view panel of W x H pixels needs, as dragging its border does; the size
  // the panel then has.
  int w = 0, h = 0;
  std::string word, view;
  in >> h >> word >> view;
  w = std::atoi(name.c_str());
  if (w < 64 || h < 64 || w > 4096 || h > 4096 || (!word.empty() && (word != "panel" || view.empty()))) {
    return "error: usage: resize WIDTH HEIGHT [panel NAME] (64..4096 pixels of view panel)";
  }
  return app.main().Resize(w, h, view);
}

std::string GuiChoose(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // choose plane none|x|y|z, choose flip on|off, choose axis x|y|z: the controls window's
  // radio buttons and toggle, pressed as a user would.
  std::string value;
  in >> value;
  return app.controls().Choose(name, value);
}

std::string GuiProgress(App& app, const std::string&, std::istringstream&, const std::string&) {
  // What the progress bar last showed: the render in flight, or the last one finished.
  return app.main().Progress();
}

std::string GuiOverlay(App& app, const std::string&, std::istringstream&, const std::string& name) {
  if (name != "on" && name != "off") return "error: usage: overlay on|off";
  app.main().SetOverlay(name == "on");
  const auto& cells = app.engine().last_cells();
  return name == "on" ? (cells.empty() ? "ok overlay on (no distributed render yet: render-on servers ...)"
                                       : "ok overlay on: " + std::to_string(cells.size()) + " cells")
                      : "ok overlay off";
}

std::string GuiRenderOn(App& app, const std::string& line, std::istringstream&, const std::string&) {
  const std::string r = app.interp().Execute(line);
  if (r.rfind("ok", 0) == 0) {
    app.render().RenderedOn(line.substr(line.find(' ') + 1));
    app.main().Redraw(false);
  }
  app.main().SetStatus(line + "  ->  " + r);
  return r;
}

std::string GuiWait(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  // wait KIND [USER]: the GUI's own (its notices also go to the panel), 10 s at most.
  std::string user;
  in >> user;
  const std::string kind = name;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  std::vector<Notice>& seen = app.seen();
  while (true) {
    for (auto it = seen.begin(); it != seen.end(); ++it) {
      if (it->kind == kind && (user.empty() || it->user == user)) {
        seen.erase(seen.begin(), it + 1);
        return "ok " + kind + (user.empty() ? "" : " " + user);
      }
    }
    if (std::chrono::steady_clock::now() > deadline) return "error: wait: no " + kind + " event within 10 s";
    app.Notices(app.interp().TakeNotices(100));
    app.WatchSession();
    app.Flush(true);  // keep the windows drawn, and hear the kernel's invitations too, while waiting
  }
}

std::string GuiScreenshot(App& app, const std::string&, std::istringstream& in, const std::string& name) {
  std::string what;
  in >> what;
  if (name.empty()) return "error: usage: screenshot FILE.png [window|collab|controls|colour|render|panel NAME]";
  if (!app.main().has_surface()) return "error: the view panel is not on screen yet";
  if (what == "window" || what == "collab" || what == "controls" || what == "colour" || what == "render") {
    // The whole main window (menu bar, panel, status line), or one of the other windows.
    Widget shell = what == "collab"     ? app.collab().shell()
                   : what == "controls" ? app.controls().shell()
                   : what == "colour"   ? app.colour().shell()
                   : what == "render"   ? app.render().shell()
                                        : nullptr;
    if (!shell) shell = app.top();
    XmUpdateDisplay(shell);
    xs::Sync(XtDisplay(shell));
    app.Flush();
    Dimension w = 0, h = 0;
    XtVaGetValues(shell, XmNwidth, &w, XmNheight, &h, nullptr);
    auto whole = xs::Surface::Attach(XtDisplay(shell), XtWindow(shell));
    if (!whole.ok()) return "error: " + whole.status().message();
    return SaveCapture(whole.value().get(), w, h, name);
  }
  if (what == "panel") {
    std::string view;
    in >> view;
    return app.main().CapturePanel(view, name);
  }
  return app.main().CaptureMain(name);
}

// Any other line goes to the Interpreter; the GUI follows what it changed (the panel's view, the
// TF editor, the other panels, the recent files) and shows the result on the status line.
std::string Interpreted(App& app, const std::string& line, std::istringstream& in, const std::string& cmd,
                        const std::string& name) {
  const std::string result = app.interp().Execute(line);
  const auto& objects = app.engine().state().objects;
  if (cmd == "load" && result.rfind("ok", 0) == 0) {
    std::string path;
    in >> path;
    app.main().RememberRecent(path);
  }
  if (cmd == "load-state" && result.rfind("ok", 0) == 0) {
    // The panel keeps its view when the state has it, else shows the state's first volume.
    if (!objects.count("volume/" + app.view()) && !objects.count("view/" + app.view())) {
      app.set_view("");
      for (const auto& [object, attrs] : objects) {
        if (object.rfind("volume/", 0) == 0) {
          app.set_view(object.substr(7));
          break;
        }
      }
    }
    app.tf().Forget();
    app.main().RedrawAll();
    app.tf().Draw();
  }
  app.Notices(app.interp().TakeNotices(0));
  app.WatchSession();
  static const std::set<std::string> view_commands = {"load", "allow", "view", "tf", "mode", "shading", "sampler", "cutaway",
                                                      "iso",  "slice", "opacity", "windowlevel", "time", "orient", "remove-table"};
  std::string shown = name;
  if (cmd == "allow") in >> shown;  // allow volume NAME
  if (result.rfind("ok", 0) == 0 && view_commands.count(cmd) && !shown.empty()) {
    const bool extra = app.main().ShowsPanel(shown) || (cmd == "view" && line.find(" of ") != std::string::npos);
    if (!extra) {
      app.set_view(shown);
      app.tf().Draw();
    }
    app.main().RedrawAll(!extra);
  }
  app.main().SetStatus(line + "  ->  " + result);
  return result;
}

// The GUI's own commands (man shastra-poly(1), THE GUI). Their usage lines follow the
// Interpreter's in `help` (nullptr: a command of the Interpreter's that the GUI also follows).
struct GuiCommand {
  const char* name;
  const char* usage;
  Handler run;
};
std::string GuiHelp(App& app, const std::string& line, std::istringstream& in, const std::string& name);

const std::vector<GuiCommand>& GuiCommands() {
  static const std::vector<GuiCommand> k = {
      {"help", nullptr, GuiHelp},
      {"window", "window collab|controls|render|help", GuiWindow},
      {"panel", "panel NAME", GuiPanel},
      {"slider", "slider x0|y0|z0|x1|y1|z1|slice|iso|plane|tilt1|tilt2|window|level VALUE", GuiSlider},
      {"timeslider", "timeslider STEP", GuiTimeSlider},
      {"play", "play on|off|N", GuiPlay},
      {"directory", "directory [wait USER|invite USER]", GuiDirectory},
      {"collab", "collab create|join|request [HOST:PORT [CODE]] | collab permit USER PERMS | collab default PERMS", GuiCollab},
      {"answer", "answer yes|no", GuiAnswer},
      {"privacy", "privacy camera|tf|cutaways|mode private|shared", GuiPrivacy},
      {"render-dialog", "render-dialog [where local|servers H:P,...|kernel N] [cells equal:SIZE|adaptive:MIN,MAX] [codec C] [in-flight N] [cache on|off] apply", GuiRenderDialog},
      {"recent", "recent [N]", GuiRecent},
      {"tfcolor", "tfcolor INDEX #RRGGBB|preset", GuiTfcolor},
      {"drag", "drag X0 Y0 X1 Y1 [left|middle|right] [shift]", GuiDrag},
      {"type", "type LINE", GuiType},
      {"resize", "resize W H [panel NAME]", GuiResize},
      {"choose", "choose plane none|x|y|z | choose axis x|y|z | choose flip on|off", GuiChoose},
      {"progress", "progress", GuiProgress},
      {"overlay", "overlay on|off", GuiOverlay},
      {"render-on", nullptr, GuiRenderOn},
      {"wait", nullptr, GuiWait},
      {"screenshot", "screenshot FILE.png [window|collab|controls|colour|render|panel NAME]", GuiScreenshot},
  };
  return k;
}

// help: the command language's usage lines, then the GUI's own; help COMMAND: its usage.
std::string GuiHelp(App& app, const std::string& line, std::istringstream&, const std::string& name) {
  std::string result;
  for (const GuiCommand& c : GuiCommands()) {
    if (c.usage && name == c.name) result = std::string("ok ") + c.usage;  // help WINDOW-COMMAND
  }
  if (result.empty()) result = app.interp().Execute(line);  // help, or help COMMAND of the language
  for (const GuiCommand& c : GuiCommands()) {
    if (c.usage && name.empty()) result += std::string(" | ") + c.usage;
  }
  app.main().SetStatus(line + "  ->  " + result);
  return result;
}

}  // namespace

std::string App::Command(const std::string& line) {
  std::istringstream in(line);
  std::string cmd, name;
  in >> cmd >> name;
  for (const GuiCommand& c : GuiCommands()) {
    if (cmd == c.name) return c.run(*this, line, in, name);
  }
  return Interpreted(*this, line, in, cmd, name);
}

}  // namespace shastra::poly::gui
