// poly/gui_commands.cc — POLY's GUI: the GUI-only commands of scripts and the command field (Command).
#include "poly/gui_internal.h"

namespace shastra::poly::gui {

namespace {

std::string GuiWindow(const std::string&, std::istringstream&, const std::string& name) {
  Gui& g = *g_gui;
  if (name == "collab") {
    ShowCollab();
    return "ok collaboration window";
  }
  if (name == "controls") {
    ShowControls();
    return "ok controls window";
  }
  if (name == "render") {
    ShowRenderDialog();
    return "ok render options window";
  }
  if (name == "help") {
    static Widget about = nullptr;
    if (!about) {
      about = XmCreateInformationDialog(g.top, const_cast<char*>("help"), nullptr, 0);
      XmString text = XmStringCreateLtoR(const_cast<char*>(
          "View panel: drag to turn, shift-drag or middle-drag to pan,\n"
          "right-drag or the wheel to zoom (up: closer).\n"
          "Transfer-function editor: left button adds or drags a point,\n"
          "middle button colours it, right button removes it.\n"
          "Cutaway > Controls: box, cutting plane, cross section, isosurface.\n"
          "Render > Options: local or distributed rendering.\n"
          "Session > Collaboration window: create, join, invite, baton, permissions.\n"
          "Every action is a command: Help > Commands lists them;\n"
          "shastra poly --script FILE runs them (man shastra-poly)."), const_cast<char*>(XmFONTLIST_DEFAULT_TAG));
      XtVaSetValues(about, XmNmessageString, text, nullptr);
      XmStringFree(text);
      XtUnmanageChild(XmMessageBoxGetChild(about, XmDIALOG_CANCEL_BUTTON));
      XtUnmanageChild(XmMessageBoxGetChild(about, XmDIALOG_HELP_BUTTON));
      XtVaSetValues(XtParent(about), XmNtitle, "POLY help", nullptr);
      PlaceBeside(about, 0);
    }
    XtManageChild(about);
    return "ok help window";
  }
  return "error: usage: window collab|controls|render|help";
}

std::string GuiPanel(const std::string&, std::istringstream&, const std::string& name) {
  if (name.empty()) return "error: usage: panel NAME (a view shown in its own panel)";
  return AddPanel(name);
}

std::string GuiSlider(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // slider NAME VALUE: what dragging that slider of the controls window does (for scripts).
  std::string value;
  in >> value;
  if (!g.controls) ShowControls();
  static const std::map<std::string, int> which = {{"x0", 0}, {"y0", 1}, {"z0", 2}, {"x1", 3}, {"y1", 4}, {"z1", 5}};
  char* end = nullptr;
  const long parsed = std::strtol(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0') return "error: slider " + name + ": " + Quote(value, 32) + " is not a whole number (percent)";
  const int v = static_cast<int>(std::clamp(parsed, -1000L, 1000L));
  if (name == "slice") {
    XmScaleSetValue(g.slice_index, std::clamp(v, 0, 100));
    SliceChanged(nullptr, nullptr, nullptr);
    return "ok slider slice " + value;
  }
  if (name == "iso") {
    XmScaleSetValue(g.iso_value, std::clamp(v, 0, 100));
    IsoChanged(nullptr, nullptr, nullptr);
    return "ok slider iso " + value;
  }
  if (name == "tilt1" || name == "tilt2") {
    XmScaleSetValue(g.plane_tilt[name == "tilt1" ? 0 : 1], std::clamp(v, -80, 80));
    CutawayChanged(nullptr, nullptr, nullptr);
    return "ok slider " + name + " " + value;
  }
  if (name == "plane" || name == "window" || name == "level") {
    Widget w = name == "plane" ? g.plane_at : name == "window" ? g.window_width : g.window_level;
    XmScaleSetValue(w, std::clamp(v, name == "window" ? 1 : 0, 100));
    if (name == "plane") CutawayChanged(nullptr, nullptr, nullptr); else WindowChanged(nullptr, nullptr, nullptr);
    return "ok slider " + name + " " + value;
  }
  auto it = which.find(name);
  if (it == which.end()) return "error: usage: slider x0|y0|z0|x1|y1|z1|slice|iso|plane|tilt1|tilt2|window|level VALUE";
  XmScaleSetValue(g.cut[it->second], std::clamp(v, 0, 101));
  CutawayChanged(nullptr, nullptr, nullptr);
  return "ok slider " + name + " " + value;
}

std::string GuiDirectory(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // directory: refresh the collaboration window's directory list; directory wait USER: until
  // USER's POLY is in it (10 s at most); directory invite USER: select USER there and press Invite.
  std::string user;
  in >> user;
  if (!g.collab) ShowCollab();
  if (name.empty()) return RefreshDirectory();
  if (name == "wait") {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    for (;;) {
      const std::string r = RefreshDirectory();
      if (r.rfind("error", 0) == 0) return r;  // no kernel, or it cannot be reached: waiting will not help
      std::istringstream words(r.substr(std::min(r.size(), r.find(':') + 1)));
      for (std::string u; words >> u;) {
        if (u == user) return "ok directory has " + user;
      }
      if (std::chrono::steady_clock::now() > deadline) return "error: directory wait: " + user + " is not in the directory within 10 s (" + r + ")";
      Notices(g.interp->TakeNotices(100));  // waits on the session link: not an idle sleep
      while (XtAppPending(g.app) & XtIMXEvent) XtAppProcessEvent(g.app, XtIMXEvent);
    }
  }
  if (name == "invite") {
    XmString item = XmStringCreateLocalized(const_cast<char*>(user.c_str()));
    const bool found = XmListItemExists(g.directory, item);
    if (found) XmListSelectItem(g.directory, item, False);
    XmStringFree(item);
    if (!found) return "error: directory invite: " + Quote(user, 64) + " is not in the directory list (directory wait " + user + ")";
    return InviteSelected();
  }
  return "error: usage: directory [wait USER | invite USER]";
}

std::string GuiCollab(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // collab create|join|request [HOST:PORT]: type the address and press that button of the
  // collaboration window; collab permit USER PERMS: select USER, set the permission toggles,
  // press Set for selected; collab default PERMS: the toggles, then Set as default.
  std::string a, b;
  in >> a >> b;
  if (!g.collab) ShowCollab();
  if (name == "create" || name == "join" || name == "request") {
    XmTextFieldSetString(g.session_address, const_cast<char*>(a.c_str()));
    return SessionButton(name);
  }
  if (name == "permit" || name == "default") {
    const std::string perms = name == "permit" ? b : a;
    if (name == "permit") {
      RefreshPeople();
      int found = 0;
      for (int i = 0; !found; ++i) {
        const std::string row = ListRow(g.people, i);
        if (row.empty()) break;
        if (row.substr(0, row.find(' ')) == a) found = i + 1;
      }
      if (!found) return "error: collab permit: " + Quote(a, 64) + " is not in the participant list";
      XmListSelectPos(g.people, found, True);
    }
    for (int i = 0; i < 4; ++i) XmToggleButtonSetState(g.perm[i], HasPermission(perms, kPermissions[i]), False);
    return SetPermissions(name == "default");
  }
  return "error: usage: collab create|join|request [HOST:PORT] | collab permit USER PERMS | collab default PERMS";
}

std::string GuiAnswer(const std::string&, std::istringstream&, const std::string& name) {
  Gui& g = *g_gui;
  // answer yes|no: what the last invitation's or admittance request's dialog buttons do.
  if (name != "yes" && name != "no") return "error: usage: answer yes|no";
  if (g.pending.first.empty()) return "error: answer: no invitation or request to answer";
  const std::string line = name == "yes" ? g.pending.first : g.pending.second;
  g.pending = {};
  return Command(line);
}

std::string GuiPrivacy(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // privacy camera|tf|cutaways|mode private|shared: a collaboration-window toggle.
  std::string state;
  in >> state;
  if (!g.collab) ShowCollab();
  for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
    if (name != PrivacyGroups()[i].first || (state != "private" && state != "shared")) continue;
    XmToggleButtonSetState(g.privacy[i], state == "private", True);
    return "ok privacy " + name + " " + state;
  }
  return "error: usage: privacy camera|tf|cutaways|mode private|shared";
}

std::string GuiRenderDialog(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // render-dialog [where local|servers H:P,...|kernel N] [cells equal:SIZE|adaptive:MIN,MAX]
  // [codec C] [in-flight N] [cache on|off] apply: set the Render options window's widgets as a
  // user would, then press Apply (for scripts and tests).
  ShowRenderDialog();
  auto& d = g.render;
  const std::string usage =
      "error: usage: render-dialog [where local|servers H:P,...|kernel N] [cells equal:SIZE|adaptive:MIN,MAX] "
      "[codec rle0|zstd|none] [in-flight N] [cache on|off] [apply]";
  // A whole number lo..hi, or nothing.
  auto whole = [](const std::string& text, int lo, int hi, int* out) {
    char* end = nullptr;
    const long v = std::strtol(text.c_str(), &end, 10);
    if (text.empty() || *end != '\0' || v < lo || v > hi) return false;
    *out = static_cast<int>(v);
    return true;
  };
  std::string key = name, value;
  while (!key.empty() && key != "apply") {
    if (!(in >> value)) return "error: render-dialog: " + key + " needs a value; " + usage.substr(7);
    int n = 0;
    if (key == "where") {
      if (value != "local" && value != "servers" && value != "kernel") {
        return "error: render-dialog: where " + Quote(value, 16) + " is not local, servers or kernel";
      }
      std::string arg;
      if (value != "local" && !(in >> arg)) return "error: render-dialog: where " + value + " needs " + (value == "servers" ? "H:P,H:P" : "N");
      if (value == "kernel" && !whole(arg, 1, 64, &n)) return "error: render-dialog: where kernel " + Quote(arg, 16) + " is not 1..64";
      XmToggleButtonSetState(d.local, value == "local", True);
      XmToggleButtonSetState(d.servers, value == "servers", True);
      XmToggleButtonSetState(d.kernel, value == "kernel", True);
      if (value == "servers") XmTextFieldSetString(d.server_list, const_cast<char*>(arg.c_str()));
      if (value == "kernel") XmScaleSetValue(d.kernel_count, n);
    } else if (key == "cells") {
      const bool adaptive = value.rfind("adaptive:", 0) == 0;
      if (!adaptive && !(value.rfind("equal:", 0) == 0 && whole(value.substr(6), 1, 1024, &n))) {
        return "error: render-dialog: cells " + Quote(value, 32) + " is not equal:1..1024 or adaptive:MIN_KB,MAX_KB";
      }
      XmToggleButtonSetState(d.equal, !adaptive, True);
      XmToggleButtonSetState(d.adaptive, adaptive, True);
      if (adaptive) XmTextFieldSetString(d.adaptive_kb, const_cast<char*>(value.substr(9).c_str()));
      else XmScaleSetValue(d.cell_size, n);
    } else if (key == "codec") {
      static const char* const kCodecs[3] = {"rle0", "zstd", "none"};
      if (value != kCodecs[0] && value != kCodecs[1] && value != kCodecs[2]) return "error: render-dialog: codec " + Quote(value, 16) + " is not rle0, zstd or none";
      for (int i = 0; i < 3; ++i) XmToggleButtonSetState(d.codec[i], value == kCodecs[i], True);
    } else if (key == "in-flight") {
      if (!whole(value, 1, 64, &n)) return "error: render-dialog: in-flight " + Quote(value, 16) + " is not 1..64";
      XmScaleSetValue(d.in_flight, n);
    } else if (key == "cache") {
      if (value != "on" && value != "off") return "error: render-dialog: cache " + Quote(value, 16) + " is not on or off";
      XmToggleButtonSetState(d.cache, value == "on", True);
    } else {
      return usage;
    }
    if (!(in >> key)) key.clear();
  }
  if (key != "apply") return "ok render options window (not applied)";
  return ApplyRenderDialog();
}

std::string GuiRecent(const std::string&, std::istringstream&, const std::string& name) {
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
  return Command("load " + VolumeName(path) + " " + path);
}

std::string GuiTfcolor(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // tfcolor INDEX #RRGGBB|preset: what the point-colour dialog does to point INDEX (0 = lowest
  // value) of the view's transfer-function curve; the dialog opens on that point.
  std::string colour;
  in >> colour;
  if (g.view.empty()) return "error: tfcolor: open a volume first (File > Open, or load NAME PATH)";
  LoadTfPoints();
  char* end = nullptr;
  const long index = std::strtol(name.c_str(), &end, 10);
  if (name.empty() || *end != '\0' || index < 0 || index >= static_cast<long>(g.points.size())) {
    return "error: tfcolor: " + Quote(name, 16) + " is not a point of the curve (0.." + std::to_string(g.points.size() - 1) + ")";
  }
  TfPoint& p = g.points[static_cast<size_t>(index)];
  if (colour == "preset") {
    p.has_color = false;
  } else {
    auto parsed = ParseTfPoints("0:0:" + colour);
    if (!parsed.ok() || !parsed->front().has_color) return "error: usage: tfcolor INDEX #RRGGBB|preset (e.g. tfcolor 1 #ff8040)";
    p.has_color = true, p.rgb = parsed->front().rgb;
  }
  g.selected_point = static_cast<int>(index);
  CommitTf();
  ShowColourDialog(true);
  return "ok tfcolor " + name + " " + colour + ": opacity " + g.engine.Value("view/" + g.view, "opacity");
}

std::string GuiDrag(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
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
  if (g.view.empty()) return "error: drag: open a volume first (File > Open, or load NAME PATH)";
  Status st = xs::SendDrag(XtDisplay(g.panel), XtWindow(g.panel), xy[0], xy[1], xy[2], xy[3], button, shift, 8);
  if (!st.ok()) return "error: " + st.message();
  while (XtAppPending(g.app) & XtIMXEvent) XtAppProcessEvent(g.app, XtIMXEvent);
  const std::string v = "view/" + g.view;
  return "ok drag azimuth=" + g.engine.Value(v, "azimuth", ViewDefault("azimuth")) +
         " elevation=" + g.engine.Value(v, "elevation", ViewDefault("elevation")) +
         " zoom=" + g.engine.Value(v, "zoom", ViewDefault("zoom")) + " pan=" + g.engine.Value(v, "pan", "0,0");
}

std::string GuiType(const std::string& line, std::istringstream&, const std::string&) {
  // type LINE: LINE typed into the command field and Return pressed (the field's own path).
  return RunTyped(line.size() > 5 ? line.substr(5) : "");
}

std::string GuiResize(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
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
  Widget shell = g.top, area = g.panel;
  if (!word.empty()) {
    auto p = std::find_if(g.panels.begin(), g.panels.end(), [&](const auto& q) { return q->view == view; });
    if (p == g.panels.end()) return "error: no panel shows view " + Quote(view, 64);
    shell = XtParent((*p)->dialog), area = (*p)->area;
  }
  int pw = 0, ph = 0;
  AreaSize(area, &pw, &ph);
  Dimension tw = 0, th = 0;
  XtVaGetValues(shell, XmNwidth, &tw, XmNheight, &th, nullptr);
  XtVaSetValues(shell, XmNwidth, tw + (w - pw), XmNheight, th + (h - ph), nullptr);
  xs::Sync(XtDisplay(shell));
  while (XtAppPending(g.app) & XtIMXEvent) XtAppProcessEvent(g.app, XtIMXEvent);
  AreaSize(area, &pw, &ph);
  return "ok resize " + std::to_string(pw) + "x" + std::to_string(ph);
}

std::string GuiChoose(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // choose plane none|x|y|z, choose flip on|off, choose axis x|y|z: the controls window's
  // radio buttons and toggle, pressed as a user would.
  std::string value;
  in >> value;
  if (!g.controls) ShowControls();
  static const std::vector<std::string> planes = {"none", "x", "y", "z"}, axes = {"x", "y", "z"};
  if (name == "plane" || name == "axis") {
    const auto& names = name == "plane" ? planes : axes;
    const auto at = std::find(names.begin(), names.end(), value);
    if (at == names.end()) return "error: usage: choose plane none|x|y|z | choose axis x|y|z | choose flip on|off";
    Widget* toggles = name == "plane" ? g.plane_axis : g.slice_axis;
    for (size_t i = 0; i < names.size(); ++i) XmToggleButtonSetState(toggles[i], names[i] == value, False);
    if (name == "plane") CutawayChanged(nullptr, nullptr, nullptr); else SliceChanged(nullptr, nullptr, nullptr);
    return "ok choose " + name + " " + value;
  }
  if (name == "flip" && (value == "on" || value == "off")) {
    XmToggleButtonSetState(g.plane_flip, value == "on", True);
    return "ok choose flip " + value;
  }
  return "error: usage: choose plane none|x|y|z | choose axis x|y|z | choose flip on|off";
}

std::string GuiProgress(const std::string&, std::istringstream&, const std::string&) {
  Gui& g = *g_gui;
  // What the progress bar last showed: the render in flight, or the last one finished.
  if (g.progress_total == 0) return "ok progress none";
  return "ok progress " + std::to_string(g.progress_done) + "/" + std::to_string(g.progress_total) + " " + g.progress_unit;
}

std::string GuiOverlay(const std::string&, std::istringstream&, const std::string& name) {
  Gui& g = *g_gui;
  if (name != "on" && name != "off") return "error: usage: overlay on|off";
  g.overlay = name == "on";
  Present();
  return g.overlay ? (g.engine.last_cells().empty() ? "ok overlay on (no distributed render yet: render-on servers ...)"
                                                     : "ok overlay on: " + std::to_string(g.engine.last_cells().size()) + " cells")
                   : "ok overlay off";
}

std::string GuiRenderOn(const std::string& line, std::istringstream&, const std::string&) {
  Gui& g = *g_gui;
  const std::string r = g.interp->Execute(line);
  if (r.rfind("ok", 0) == 0) {
    g.render_where = line.substr(line.find(' ') + 1);
    if (g.render.shell) LoadRenderDialog();
    Redraw(false);
  }
  SetStatus(line + "  ->  " + r);
  return r;
}

std::string GuiWait(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  // wait KIND [USER]: the GUI's own (its notices also go to the panel), 10 s at most.
  std::string user;
  in >> user;
  const std::string kind = name;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (true) {
    for (auto it = g.seen.begin(); it != g.seen.end(); ++it) {
      std::istringstream n(*it);
      std::string ev, k, u;
      n >> ev >> k >> u;
      if (k == kind && (user.empty() || u == user)) {
        g.seen.erase(g.seen.begin(), it + 1);
        return "ok " + kind + (user.empty() ? "" : " " + user);
      }
    }
    if (std::chrono::steady_clock::now() > deadline) return "error: wait: no " + kind + " event within 10 s";
    Notices(g.interp->TakeNotices(100));
    WatchSession();
    // Keep the windows drawn, and hear the kernel's invitations too, while waiting.
    while (XtAppPending(g.app) & (XtIMXEvent | XtIMAlternateInput)) {
      XtAppProcessEvent(g.app, XtIMXEvent | XtIMAlternateInput);
    }
  }
}

std::string GuiScreenshot(const std::string&, std::istringstream& in, const std::string& name) {
  Gui& g = *g_gui;
  std::string what;
  in >> what;
  if (name.empty()) return "error: usage: screenshot FILE.png [window|collab|controls|colour|render|panel NAME]";
  if (!g.surface) return "error: the view panel is not on screen yet";
  if (what == "window" || what == "collab" || what == "controls" || what == "colour" || what == "render") {
    // The whole main window (menu bar, panel, status line), or the collaboration or controls window.
    Widget shell = what == "collab" && g.collab       ? XtParent(g.collab)
                   : what == "controls" && g.controls ? XtParent(g.controls)
                   : what == "colour" && g.colour_dialog ? XtParent(g.colour_dialog)
                   : what == "render" && g.render.shell ? XtParent(g.render.shell)
                                                       : g.top;
    XmUpdateDisplay(shell);
    xs::Sync(XtDisplay(shell));
    while (XtAppPending(g.app) & XtIMXEvent) XtAppProcessEvent(g.app, XtIMXEvent);
    Dimension w = 0, h = 0;
    XtVaGetValues(shell, XmNwidth, &w, XmNheight, &h, nullptr);
    auto whole = xs::Surface::Attach(XtDisplay(shell), XtWindow(shell));
    if (!whole.ok()) return "error: " + whole.status().message();
    return SaveCapture(whole.value().get(), w, h, name);
  }
  if (what == "panel") {
    std::string view;
    in >> view;
    for (auto& p : g.panels) {
      if (p->view != view || !p->surface) continue;
      XmUpdateDisplay(p->area);
      int w = kPanel, h = kPanel;
      AreaSize(p->area, &w, &h);
      return SaveCapture(p->surface.get(), w, h, name);
    }
    return "error: no panel shows view " + Quote(view, 64);
  }
  XmUpdateDisplay(g.panel);
  return SaveCapture(g.surface.get(), g.pw, g.ph, name);
}

// Any other line goes to the Interpreter; the GUI follows what it changed (the panel's view, the
// TF editor, the other panels, the recent files) and shows the result on the status line.
std::string Interpreted(const std::string& line, std::istringstream& in, const std::string& cmd,
                        const std::string& name) {
  Gui& g = *g_gui;
  const std::string result = g.interp->Execute(line);
  if (cmd == "load" && result.rfind("ok", 0) == 0) {
    std::string path;
    in >> path;
    RememberRecent(path);
  }
  if (cmd == "load-state" && result.rfind("ok", 0) == 0) {
    // The panel keeps its view when the state has it, else shows the state's first volume.
    if (!g.engine.state().objects.count("volume/" + g.view) && !g.engine.state().objects.count("view/" + g.view)) {
      g.view.clear();
      for (const auto& [object, attrs] : g.engine.state().objects) {
        if (object.rfind("volume/", 0) == 0) {
          g.view = object.substr(7);
          break;
        }
      }
    }
    g.tf_for.clear();
    Redraw(false);
    DrawTf();
    DrawPanels();
  }
  Notices(g.interp->TakeNotices(0));
  WatchSession();
  static const std::set<std::string> view_commands = {"load", "view", "tf", "mode", "shading", "sampler", "cutaway",
                                                      "iso",  "slice", "opacity", "windowlevel"};
  if (result.rfind("ok", 0) == 0 && view_commands.count(cmd) && !name.empty()) {
    const bool extra = std::any_of(g.panels.begin(), g.panels.end(), [&](const auto& p) { return p->view == name; }) ||
                       (cmd == "view" && line.find(" of ") != std::string::npos);
    if (!extra) {
      g.view = name;
      Redraw(false);
      DrawTf();
    }
    DrawPanels();
  }
  SetStatus(line + "  ->  " + result);
  return result;
}

// The GUI's own commands (man shastra-poly(1), THE GUI): each is given the whole line and the
// stream after its first two words (the command and NAME). Their usage lines follow the
// Interpreter's in `help` (nullptr: a command of the Interpreter's that the GUI also follows).
using Handler = std::string (*)(const std::string& line, std::istringstream& in, const std::string& name);
struct GuiCommand {
  const char* name;
  const char* usage;
  Handler run;
};
std::string GuiHelp(const std::string& line, std::istringstream& in, const std::string& name);

const std::vector<GuiCommand>& GuiCommands() {
  static const std::vector<GuiCommand> k = {
      {"help", nullptr, GuiHelp},
      {"window", "window collab|controls|render|help", GuiWindow},
      {"panel", "panel NAME", GuiPanel},
      {"slider", "slider x0|y0|z0|x1|y1|z1|slice|iso|plane|tilt1|tilt2|window|level VALUE", GuiSlider},
      {"directory", "directory [wait USER|invite USER]", GuiDirectory},
      {"collab", "collab create|join|request [HOST:PORT] | collab permit USER PERMS | collab default PERMS", GuiCollab},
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
std::string GuiHelp(const std::string& line, std::istringstream&, const std::string& name) {
  Gui& g = *g_gui;
  std::string result;
  for (const GuiCommand& c : GuiCommands()) {
    if (c.usage && name == c.name) result = std::string("ok ") + c.usage;  // help WINDOW-COMMAND
  }
  if (result.empty()) result = g.interp->Execute(line);  // help, or help COMMAND of the language
  for (const GuiCommand& c : GuiCommands()) {
    if (c.usage && name.empty()) result += std::string(" | ") + c.usage;
  }
  SetStatus(line + "  ->  " + result);
  return result;
}

}  // namespace

std::string Command(const std::string& line) {
  std::istringstream in(line);
  std::string cmd, name;
  in >> cmd >> name;
  for (const GuiCommand& c : GuiCommands()) {
    if (cmd == c.name) return c.run(line, in, name);
  }
  return Interpreted(line, in, cmd, name);
}

// Script lines run one per turn of the event loop, so that the window is mapped and drawn first.

}  // namespace shastra::poly::gui
