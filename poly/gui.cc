// POLY's Motif GUI: a front end on the same engine and commands as the ASCII interface (every GUI
// action is a command line given to the Interpreter), drawing only through XS. This file has the
// main window (menu bar, view panels, status line, command field, progress bar, recent files),
// mouse rotation with a fast preview while dragging, session notices, File > Open, and --script
// FILE to drive it; the other windows and the GUI-only commands are in poly/gui_*.cc.
#include "base/files.h"
#include "poly/gui.h"
#include "poly/gui_internal.h"

namespace shastra::poly {

namespace gui {

Gui* g_gui = nullptr;

void SetStatus(const std::string& text) {
  g_gui->status_text = text;
  XmString s = XmStringCreateLocalized(const_cast<char*>(text.c_str()));
  XtVaSetValues(g_gui->status, XmNlabelString, s, nullptr);
  XmStringFree(s);
}

// One colour per participant, from the name.
void ColourOf(const std::string& user, uint8_t rgb[3]) {
  static const uint8_t k[][3] = {{255, 80, 80}, {80, 220, 80}, {90, 150, 255}, {255, 210, 60}, {230, 90, 230}, {60, 220, 220}};
  std::copy_n(k[std::hash<std::string>()(user) % 6], 3, rgb);
}

// The clean render, then the others' telepointers and camera glyphs over it, with their names.
void Present() {
  Gui& g = *g_gui;
  if (!g.surface || g.shown.width == 0) return;
  xs::Canvas c = g.shown;
  // Our camera and the volume's geometry, for placing the others' viewing positions (only when
  // one is drawn: telepointers alone recompose many times a second).
  std::unique_ptr<ViewGeometry> mine;
  std::shared_ptr<const Volume> volume;
  double zoom = 1;
  if (std::any_of(g.remotes.begin(), g.remotes.end(), [](const auto& r) { return r.second.has_view; })) {
    auto s = g.engine.ViewSettings(g.view, g.pw, g.ph);
    auto vol = g.engine.VolumeOf(g.view);
    if (s.ok() && vol.ok()) {
      volume = vol.value();
      mine = std::make_unique<ViewGeometry>(volume->dims, volume->spacing, s->camera, g.pw, g.ph);
      zoom = s->camera.zoom;
    }
  }
  struct Label {
    int x, y;
    std::string text;
    uint8_t rgb[3];
  };
  std::vector<Label> labels;
  for (const auto& [user, r] : g.remotes) {
    uint8_t rgb[3];
    ColourOf(user, rgb);
    if (r.has_pointer) {
      xs::DrawMarker(&c, r.x, r.y, 7, rgb);
      labels.push_back({r.x + 10, r.y - 8, user, {rgb[0], rgb[1], rgb[2]}});
    }
    if (r.has_view && mine) {
      // That participant's eye direction from the volume's centre, projected on our image plane
      // (through our own rotation, roll and pan) onto an orbit around the volume: filled when
      // their camera is on our side of the volume, an outline when it is behind it.
      Camera theirs;
      theirs.azimuth = r.azimuth, theirs.elevation = r.elevation;
      const Vec3 back = Scale(ViewGeometry(volume->dims, volume->spacing, theirs, 1, 1).forward(), -1);
      double cu = g.pw / 2.0, cv = g.ph / 2.0;
      mine->Project({0, 0, 0}, &cu, &cv);
      const double orbit = 0.42 * std::min(g.pw, g.ph) * zoom;
      const int cx = std::clamp(static_cast<int>(std::lround(cu + orbit * Dot(back, mine->right()))), 12, g.pw - 12);
      const int cy = std::clamp(static_cast<int>(std::lround(cv - orbit * Dot(back, mine->up()))), 12, g.ph - 12);
      const bool in_front = Dot(back, mine->forward()) <= 0;
      if (in_front) {
        xs::FillRect(&c, cx - 7, cy - 5, 14, 10, rgb);  // the body
      } else {
        xs::DrawRectOutline(&c, cx - 7, cy - 5, 14, 10, rgb);
      }
      // The lens, pointing at the volume's centre.
      double dx = cu - cx, dy = cv - cy;
      const double len = std::hypot(dx, dy);
      if (len < 1) dx = 1, dy = 0; else dx /= len, dy /= len;
      const int lx = cx + static_cast<int>(std::lround(9 * dx)), ly = cy + static_cast<int>(std::lround(9 * dy));
      const int tx = cx + static_cast<int>(std::lround(15 * dx)), ty = cy + static_cast<int>(std::lround(15 * dy));
      const int px = static_cast<int>(std::lround(5 * -dy)), py = static_cast<int>(std::lround(5 * dx));
      xs::DrawLine(&c, lx, ly, tx + px, ty + py, rgb);
      xs::DrawLine(&c, lx, ly, tx - px, ty - py, rgb);
      xs::DrawLine(&c, tx + px, ty + py, tx - px, ty - py, rgb);
      labels.push_back({cx - 7, cy + 18, user, {rgb[0], rgb[1], rgb[2]}});
    }
  }
  if (g.overlay) DrawCellOverlay(&c, g.engine.last_cells(), g.engine.last_cell_servers(), g.scale);
  g.surface->Present(c);
  for (const auto& l : labels) g.surface->DrawText(l.x, l.y, l.text, l.rgb);
}

// View `view` on a width x height canvas, rendered with one ray per f x f pixels (f = 1: every
// pixel its own ray, the ray caster's image itself).
Result<xs::Canvas> RenderPanel(const std::string& view, int width, int height, int f) {
  Gui& g = *g_gui;
  const int rw = (width + f - 1) / f, rh = (height + f - 1) / f;
  auto img = g.engine.Render(view, rw, rh, HardwareThreads());
  if (!img.ok()) return img.status();
  xs::Canvas c(width, height);
  const size_t channels = img->rgba.size() / (static_cast<size_t>(rw) * rh);
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) {
      const uint8_t* src = &img->rgba[(static_cast<size_t>(y / f) * rw + x / f) * channels];
      uint8_t* dst = c.pixel(x, y);
      dst[0] = src[0], dst[1] = src[1], dst[2] = src[2], dst[3] = 255;
    }
  return c;
}

// Renders the panel's view at its size, or a quarter of it (scaled up) while dragging.
void Redraw(bool preview) {
  Gui& g = *g_gui;
  if (g.view.empty() || !g.surface) return;
  const int f = preview ? 4 : 1;
  auto c = RenderPanel(g.view, g.pw, g.ph, f);
  if (!c.ok()) {
    SetStatus("error: " + c.status().message());
    return;
  }
  g.shown = std::move(c.value());
  g.scale = f;
  Present();
}

// The session's notices: telepointers and viewing positions go on the panel; the rest to the
// status line (and to stdout when a script runs, like the ASCII interface).
void Notices(const std::vector<std::string>& notices) {
  Gui& g = *g_gui;
  bool redraw = false, recompose = false;
  for (const auto& n : notices) {
    g.seen.push_back(n);
    std::istringstream in(n);
    std::string ev, kind, user;
    in >> ev >> kind >> user;
    if (kind == "pointer") {
      auto& r = g.remotes[user];
      in >> r.x >> r.y;
      r.has_pointer = true;
      recompose = true;  // only the overlay moves: no new render
      continue;
    }
    if (kind == "viewpos") {
      std::string word, name;
      auto& r = g.remotes[user];
      in >> word >> name;  // "view NAME"
      while (in >> word) {
        double v = 0;
        in >> v;
        if (word == "azimuth") r.azimuth = v;
        if (word == "elevation") r.elevation = v;
      }
      r.has_view = true;
      recompose = true;
      continue;
    }
    if (kind == "left") g.remotes.erase(user);
    if (kind == "action") redraw = true;
    if (kind == "say") {
      std::string text;
      std::getline(in, text);
      ChatLine(user + ":" + text);
    } else {
      ChatLine(n.substr(6));
    }
    static const std::set<std::string> membership = {"joined", "left", "baton", "mode", "perms", "away", "back",
                                                     "expired", "hotspot", "leader", "designee"};
    if (membership.count(kind)) RefreshPeople();
    {
      std::string rest;
      std::getline(in, rest);
      rest = rest.empty() ? rest : rest.substr(1);
      if (kind == "invited") g.pending = {"session join " + rest, "session decline " + rest};
      if (kind == "asks") g.pending = {"session admit " + user, "session refuse " + user};
    }
    if (g.script.empty()) {
      // Interactive: the paper's dialogs. (A script answers them with `answer yes|no`.)
      std::string rest;
      std::istringstream again(n);
      again >> ev >> kind >> user;
      std::getline(again, rest);
      rest = rest.empty() ? rest : rest.substr(1);
      if (kind == "invited") Ask(user + " invites you to the session at " + rest, "Accept", "session join " + rest, "Decline",
                                 "session decline " + rest);
      if (kind == "asks") Ask(user + " asks to join the session", "Admit", "session admit " + user, "Refuse",
                              "session refuse " + user);
    }
    SetStatus(n);
    if (!g.script.empty()) {
      std::printf("%s\n", n.c_str());
      std::fflush(stdout);
    }
  }
  // Joined a session with a volume open in it: show it.
  if (g.view.empty()) {
    for (const auto& [object, attrs] : g.engine.state().objects) {
      if (object.rfind("volume/", 0) == 0) {
        g.view = object.substr(7);
        redraw = true;
        break;
      }
    }
  }
  if (redraw && !g.view.empty()) {
    Redraw(false);
  } else if (recompose) {
    Present();
  }
}

void SessionReadable(XtPointer, int*, XtInputId*) {
  Gui& g = *g_gui;
  const uint64_t before = g.engine.state().seq;
  Notices(g.interp->TakeNotices(0));
  // Someone else's change to the shared state: render it.
  if (g.engine.state().seq != before && !g.view.empty()) {
    Redraw(false);
    DrawTf();
    DrawPanels();
  }
  WatchSession();
}

// Keeps an Xt input on the session's connection (which changes when POLY joins or reconnects).
void WatchSession() {
  Gui& g = *g_gui;
  const int fd = g.interp->session_fd();
  if (fd == g.session_fd) return;
  if (g.session_input) XtRemoveInput(g.session_input);
  g.session_input = 0;
  g.session_fd = fd;
  if (fd >= 0) {
    g.session_input = XtAppAddInput(g.app, fd, reinterpret_cast<XtPointer>(XtInputReadMask), SessionReadable, nullptr);
  }
}

// ---- The command field ---------------------------------------------------------------------------

// A line entered in the command field: run as a script line would be (its result goes to the
// status line) and kept in the history; the result.
std::string RunTyped(const std::string& line) {
  Gui& g = *g_gui;
  if (line.find_first_not_of(" \t") == std::string::npos) return "ok";
  if (g.history.empty() || g.history.back() != line) g.history.push_back(line);
  g.history_at = g.history.size();
  XmTextFieldSetString(g.command, const_cast<char*>(""));
  const std::string result = Command(line);
  if (line == "quit") XtAppSetExitFlag(g.app);
  return result;
}

void CommandTyped(Widget w, XtPointer, XtPointer) {
  char* text = XmTextFieldGetString(w);
  const std::string line = text ? text : "";
  if (text) XtFree(text);
  RunTyped(line);
}

// Up and Down in the command field walk its history.
void HistoryAction(Widget w, XEvent*, String* params, Cardinal* n) {
  Gui& g = *g_gui;
  if (!n || *n != 1 || g.history.empty()) return;
  const bool up = std::string(params[0]) == "up";
  if (up && g.history_at > 0) --g.history_at;
  if (!up && g.history_at < g.history.size()) ++g.history_at;
  const std::string text = g.history_at < g.history.size() ? g.history[g.history_at] : "";
  XmTextFieldSetString(w, const_cast<char*>(text.c_str()));
  XmTextFieldSetInsertionPosition(w, static_cast<XmTextPosition>(text.size()));
}

// ---- Recent files ------------------------------------------------------------------------------

constexpr size_t kRecentMax = 10;

// $XDG_CONFIG_HOME/shastra/recent (~/.config/shastra/recent): one absolute path a line, newest first.
std::string RecentFile() {
  const char* xdg = std::getenv("XDG_CONFIG_HOME");
  const char* home = std::getenv("HOME");
  const std::string base = xdg && *xdg ? xdg : home && *home ? std::string(home) + "/.config" : "";
  return base.empty() ? "" : base + "/shastra/recent";
}

std::vector<std::string> ReadRecent() {
  std::vector<std::string> out;
  std::ifstream in(RecentFile());
  for (std::string line; std::getline(in, line) && out.size() < kRecentMax;) {
    if (!line.empty()) out.push_back(line);
  }
  return out;
}

void RebuildRecentMenu();

// `path` (as loaded) goes to the top of the list; the file is replaced whole (write, rename), so
// two POLYs never leave half a list. A list that cannot be written only costs the menu.
void RememberRecent(const std::string& path) {
  std::error_code ec;
  const std::string abs = std::filesystem::absolute(path, ec).lexically_normal().string();
  const std::string file = RecentFile();
  if (ec || file.empty()) return;
  std::vector<std::string> list = ReadRecent();
  list.erase(std::remove(list.begin(), list.end(), abs), list.end());
  list.insert(list.begin(), abs);
  if (list.size() > kRecentMax) list.resize(kRecentMax);
  std::filesystem::create_directories(std::filesystem::path(file).parent_path(), ec);
  std::string text;
  for (const auto& p : list) text += p + "\n";
  (void)ReplaceFile(file, text);  // when it cannot be written, the menu keeps the list it had
  RebuildRecentMenu();
}

// A volume name from a path: the file name up to its first dot, letters, digits, - and _ only.
std::string VolumeName(const std::string& path) {
  std::string name = path.substr(path.find_last_of('/') + 1);
  name = name.substr(0, name.find('.'));
  for (char& c : name) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_') c = '_';
  }
  return name.empty() ? "volume" : name;
}

void RebuildRecentMenu() {
  Gui& g = *g_gui;
  if (!g.recent_menu) return;
  WidgetList children = nullptr;
  Cardinal n = 0;
  XtVaGetValues(g.recent_menu, XmNchildren, &children, XmNnumChildren, &n, nullptr);
  std::vector<Widget> old(children, children + n);
  for (Widget w : old) XtDestroyWidget(w);
  const auto list = ReadRecent();
  if (list.empty()) {
    Widget none = XtVaCreateManagedWidget("(none yet)", xmPushButtonWidgetClass, g.recent_menu, nullptr);
    XtSetSensitive(none, False);
  }
  for (size_t i = 0; i < list.size(); ++i) {
    XmString label = XmStringCreateLocalized(const_cast<char*>(list[i].c_str()));
    Widget b = XtVaCreateManagedWidget("recent", xmPushButtonWidgetClass, g.recent_menu, XmNlabelString, label, nullptr);
    XmStringFree(label);
    XtAddCallback(b, XmNactivateCallback, [](Widget, XtPointer data, XtPointer) {
      Command("recent " + std::to_string(reinterpret_cast<intptr_t>(data)));
    }, reinterpret_cast<XtPointer>(static_cast<intptr_t>(i + 1)));
  }
}

// ---- The progress bar --------------------------------------------------------------------------

constexpr int kProgressHeight = 6;

// The bar filled to done/total in blue while a render is in flight, whole in grey once it is done,
// and empty before the first render.
void DrawProgress(int64_t done, int64_t total) {
  Gui& g = *g_gui;
  if (!g.progress_surface) return;
  xs::Canvas c(g.tf_w, kProgressHeight);
  const uint8_t track[3] = {60, 60, 70}, fill[3] = {80, 140, 230}, finished[3] = {120, 130, 140};
  xs::FillRect(&c, 0, 0, g.tf_w, kProgressHeight, track);
  if (total > 0) {
    const int64_t shown = std::min(done, total);
    xs::FillRect(&c, 0, 0, static_cast<int>(g.tf_w * shown / total), kProgressHeight, shown < total ? fill : finished);
  }
  g.progress_surface->Present(c);
}

void ProgressExpose(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (!g.progress_surface) {
    auto s = xs::Surface::Attach(XtDisplay(g.progress_area), XtWindow(g.progress_area));
    if (!s.ok()) return;
    g.progress_surface = std::move(s.value());
  }
  DrawProgress(g.progress_done, g.progress_total);
}

// The engine's report, on the GUI thread while it renders: the bar and the status line, at most
// ten times a second (and always the last one).
void RenderProgress(int64_t done, int64_t total) {
  Gui& g = *g_gui;
  g.progress_done = done, g.progress_total = total;
  const size_t n = g.engine.servers().size();
  g.progress_unit = n == 0 ? "tiles" : "cells on " + std::to_string(n) + (n == 1 ? " server" : " servers");
  static auto last = std::chrono::steady_clock::time_point();
  const auto now = std::chrono::steady_clock::now();
  if (done < total && now - last < std::chrono::milliseconds(100)) return;
  last = now;
  DrawProgress(done, total);
  if (done >= total) return;
  SetStatus("rendering: " + std::to_string(done) + "/" + std::to_string(total) + " " + g.progress_unit);
  XmUpdateDisplay(g.status);
}

// ---- More view panels --------------------------------------------------------------------------

// A drawing area's size now (a window's border may have changed it), at least 16 x 16.
void AreaSize(Widget w, int* width, int* height) {
  Dimension dw = 0, dh = 0;
  XtVaGetValues(w, XmNwidth, &dw, XmNheight, &dh, nullptr);
  *width = std::max<int>(16, dw), *height = std::max<int>(16, dh);
}

void DrawPanel(Gui::Panel* p) {
  if (!p->surface) {
    if (!XtIsRealized(p->area)) return;
    auto s = xs::Surface::Attach(XtDisplay(p->area), XtWindow(p->area));
    if (!s.ok()) return;
    p->surface = std::move(s.value());
  }
  int w = kPanel, h = kPanel;
  AreaSize(p->area, &w, &h);
  auto c = RenderPanel(p->view, w, h, 1);
  if (!c.ok()) {
    SetStatus("view " + p->view + ": " + c.status().message());
    return;
  }
  p->surface->Present(c.value());
}

void DrawPanels() {
  for (auto& p : g_gui->panels) DrawPanel(p.get());
}

void PanelExpose(Widget, XtPointer data, XtPointer) { DrawPanel(static_cast<Gui::Panel*>(data)); }

// A second (third, ...) panel showing view `name`, created as a view of the main panel's volume
// when it does not exist yet.
std::string AddPanel(const std::string& name) {
  Gui& g = *g_gui;
  if (g.view.empty()) return "error: open a volume first";
  if (g.engine.state().objects.count("view/" + name) == 0 && g.engine.state().objects.count("volume/" + name) == 0) {
    const std::string r = g.interp->Execute("view " + name + " of " + g.view);
    if (r.rfind("ok", 0) != 0) return r;
  }
  auto p = std::make_unique<Gui::Panel>();
  p->view = name;
  p->dialog = XmCreateFormDialog(g.top, const_cast<char*>(("panel-" + name).c_str()), nullptr, 0);
  XtVaSetValues(p->dialog, XmNautoUnmanage, False, nullptr);
  XmString title = XmStringCreateLocalized(const_cast<char*>(("view " + name).c_str()));
  XtVaSetValues(p->dialog, XmNdialogTitle, title, nullptr);
  XmStringFree(title);
  PlaceBeside(p->dialog, 0);
  p->area = XtVaCreateManagedWidget("panel", xmDrawingAreaWidgetClass, p->dialog, XmNwidth, kPanel, XmNheight, kPanel,
                                    XmNresizePolicy, XmNONE, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                    XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM,
                                    nullptr);
  XtAddCallback(p->area, XmNexposeCallback, PanelExpose, p.get());
  XtAddCallback(p->area, XmNresizeCallback, PanelExpose, p.get());  // its window's border moved
  XtManageChild(p->dialog);
  XmUpdateDisplay(p->dialog);
  Gui::Panel* raw = p.get();
  g.panels.push_back(std::move(p));
  DrawPanel(raw);
  return "ok panel " + name;
}

std::string SaveCapture(xs::Surface* surface, int w, int h, const std::string& path) {
  auto shot = surface->Capture(0, 0, w, h);
  if (!shot.ok()) return "error: " + shot.status().message();
  Status st = xs::WritePng(shot.value(), path, false);
  return st.ok() ? "ok wrote " + path : "error: " + st.message();
}

// Runs one command line as the ASCII interface would, and shows its result.
Boolean ScriptStep(XtPointer) {
  Gui& g = *g_gui;
  if (!g.surface || !XtIsRealized(g.panel)) return False;
  if (g.next_line >= g.script.size()) return True;  // done: stop calling
  const std::string line = g.script[g.next_line++];
  const std::string result = Command(line);
  std::printf("%s\n", result.c_str());
  std::fflush(stdout);
  if (result.rfind("error:", 0) == 0) ++g.errors;
  if (g.interp->done()) {
    g.exit_code = g.errors > 0 ? 1 : 0;
    XtAppSetExitFlag(g.app);
    return True;
  }
  return False;
}

// The window was resized: the panel renders at its new size (the TF editor and the bar redraw at
// their new width).
void PanelResized(Widget w, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  int pw = 0, ph = 0;
  AreaSize(w, &pw, &ph);
  if (pw == g.pw && ph == g.ph) return;
  g.pw = pw, g.ph = ph;
  Redraw(false);
}

void TfResized(Widget w, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  int tf_w = 0, unused = 0;
  AreaSize(w, &tf_w, &unused);
  if (tf_w == g.tf_w) return;
  g.tf_w = tf_w;
  g.tf_for.clear();  // the histogram again, one bin per pixel
  DrawTf();
  DrawProgress(g.progress_done, g.progress_total);
}

void OnExpose(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (!g.surface) {
    auto s = xs::Surface::Attach(XtDisplay(g.panel), XtWindow(g.panel));
    if (!s.ok()) {
      SetStatus("error: " + s.status().message());
      return;
    }
    g.surface = std::move(s.value());
  }
  if (g.shown.width > 0) Present();
}

// The mouse on the view panel, as in ParaView and VisIt: drag rotates (azimuth with x, elevation
// with y); shift-drag or middle-drag pans; right-drag zooms (up: closer); the wheel zooms. While
// a button is down a quarter-size preview follows the mouse; the release renders in full.
void Input(Widget, XtPointer, XtPointer call) {
  Gui& g = *g_gui;
  auto* cb = static_cast<XmDrawingAreaCallbackStruct*>(call);
  XEvent* ev = cb->event;
  if (g.view.empty() || !ev) return;
  const std::string v = "view/" + g.view;
  if (ev->type == ButtonPress && ev->xbutton.button >= Button1 && ev->xbutton.button <= Button3) {
    const unsigned b = ev->xbutton.button;
    g.drag = b == Button3 ? Gui::Drag::kZoom : b == Button2 || (ev->xbutton.state & ShiftMask) ? Gui::Drag::kPan : Gui::Drag::kRotate;
    g.drag_x = ev->xbutton.x, g.drag_y = ev->xbutton.y;
    g.drag_azimuth = std::atof(g.engine.Value(v, "azimuth", ViewDefault("azimuth")).c_str());
    g.drag_elevation = std::atof(g.engine.Value(v, "elevation", ViewDefault("elevation")).c_str());
    g.drag_zoom = std::atof(g.engine.Value(v, "zoom", ViewDefault("zoom")).c_str());
    g.drag_pan_x = g.drag_pan_y = 0;
    std::sscanf(g.engine.Value(v, "pan", "0,0").c_str(), "%lf,%lf", &g.drag_pan_x, &g.drag_pan_y);
    g.drag_mm = 0;
    if (g.drag == Gui::Drag::kPan) {
      auto s = g.engine.ViewSettings(g.view, g.pw, g.ph);
      auto vol = g.engine.VolumeOf(g.view);
      if (s.ok() && vol.ok()) g.drag_mm = PanPerPixel(s->camera, vol.value()->dims, vol.value()->spacing, g.ph);
    }
  } else if (ev->type == ButtonPress && (ev->xbutton.button == Button4 || ev->xbutton.button == Button5)) {
    const double zoom =
        std::atof(g.engine.Value(v, "zoom", ViewDefault("zoom")).c_str()) * (ev->xbutton.button == Button4 ? 1.1 : 1 / 1.1);
    Command("view " + g.view + " zoom " + std::to_string(std::clamp(zoom, 0.01, 1000.0)));
  } else if (ev->type == MotionNotify && g.drag == Gui::Drag::kNone && g.session_fd >= 0) {
    // The telepointer: at most one update every 30 ms from here; the manager coalesces further.
    const auto now = std::chrono::steady_clock::now();
    if (now - g.last_pointer > std::chrono::milliseconds(30)) {
      g.last_pointer = now;
      g.interp->Execute("pointer " + std::to_string(ev->xmotion.x) + " " + std::to_string(ev->xmotion.y));
    }
  } else if ((ev->type == MotionNotify || ev->type == ButtonRelease) && g.drag != Gui::Drag::kNone) {
    const int dx = (ev->type == MotionNotify ? ev->xmotion.x : ev->xbutton.x) - g.drag_x;
    const int dy = (ev->type == MotionNotify ? ev->xmotion.y : ev->xbutton.y) - g.drag_y;
    std::vector<std::string> changes;
    char text[96];
    if (g.drag == Gui::Drag::kRotate) {
      const double az = g.drag_azimuth + 0.5 * dx, el = std::clamp(g.drag_elevation + 0.5 * dy, -89.0, 89.0);
      changes = {"azimuth " + std::to_string(az), "elevation " + std::to_string(el)};
    } else if (g.drag == Gui::Drag::kPan) {
      // The volume follows the mouse: the camera moves the other way.
      std::snprintf(text, sizeof text, "pan %.6g,%.6g", g.drag_pan_x - dx * g.drag_mm, g.drag_pan_y + dy * g.drag_mm);
      changes = {text};
    } else {
      std::snprintf(text, sizeof text, "zoom %.6g", std::clamp(g.drag_zoom * std::exp(-dy / 150.0), 0.01, 1000.0));
      changes = {text};
    }
    const bool done = ev->type == ButtonRelease;
    for (const std::string& change : changes) {
      const std::string r = g.interp->Execute("view " + g.view + " " + change);
      if (r.rfind("error", 0) == 0) {
        SetStatus(r);  // e.g. refused by the session: say so, and stop
        g.drag = Gui::Drag::kNone;
        return;
      }
    }
    Redraw(!done);
    if (done) {
      g.drag = Gui::Drag::kNone;
      std::string said = "view " + g.view;
      for (const auto& c : changes) said += " " + c;
      SetStatus(said);
    }
  }
}

void OpenChosen(Widget w, XtPointer, XtPointer call) {
  auto* cb = static_cast<XmFileSelectionBoxCallbackStruct*>(call);
  char* path = nullptr;
  if (XmStringGetLtoR(cb->value, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &path) && path) {
    Command("load " + VolumeName(path) + " " + path);
    XtFree(path);
  }
  XtUnmanageChild(w);
}

void MenuOpen(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (!g.file_dialog) {
    g.file_dialog = XmCreateFileSelectionDialog(g.top, const_cast<char*>("open"), nullptr, 0);
    XtAddCallback(g.file_dialog, XmNokCallback, OpenChosen, nullptr);
    XtAddCallback(g.file_dialog, XmNcancelCallback, [](Widget w, XtPointer, XtPointer) { XtUnmanageChild(w); }, nullptr);
  }
  XtManageChild(g.file_dialog);
}

// A file dialog whose OK gives `command` FILE (FILE ending in `suffix`, which is added when it
// does not), proposing `proposed` in the directory the dialog shows. One dialog per command.
void AskFile(const std::string& title, const std::string& command, const std::string& suffix, const std::string& proposed) {
  Gui& g = *g_gui;
  struct Purpose {
    std::string command, suffix;
  };
  static std::map<std::string, std::pair<Widget, Purpose*>> dialogs;
  auto& entry = dialogs[command];
  if (!entry.first) {
    entry.second = new Purpose{command, suffix};  // lives as long as the dialog: the process
    entry.first = XmCreateFileSelectionDialog(g.top, const_cast<char*>("file"), nullptr, 0);
    XtVaSetValues(XtParent(entry.first), XmNtitle, title.c_str(), nullptr);
    XtUnmanageChild(XmFileSelectionBoxGetChild(entry.first, XmDIALOG_HELP_BUTTON));
    XtAddCallback(entry.first, XmNokCallback, [](Widget w, XtPointer data, XtPointer call) {
      const auto* purpose = static_cast<Purpose*>(data);
      auto* cb = static_cast<XmFileSelectionBoxCallbackStruct*>(call);
      char* path = nullptr;
      if (!XmStringGetLtoR(cb->value, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &path) || !path) return;
      std::string file = path;
      XtFree(path);
      const std::string& sfx = purpose->suffix;
      if (!sfx.empty() && (file.size() < sfx.size() || file.compare(file.size() - sfx.size(), sfx.size(), sfx) != 0)) file += sfx;
      XtUnmanageChild(w);
      XmUpdateDisplay(g_gui->top);  // the panel drawn again where the dialog was (Save image reads it back)
      Command(purpose->command + " " + file);
    }, entry.second);
    XtAddCallback(entry.first, XmNcancelCallback, [](Widget w, XtPointer, XtPointer) { XtUnmanageChild(w); }, nullptr);
  }
  XmString dir = nullptr;
  XtVaGetValues(entry.first, XmNdirectory, &dir, nullptr);
  char* d = nullptr;
  std::string text = proposed;
  if (dir && XmStringGetLtoR(dir, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &d) && d) text = std::string(d) + proposed;
  if (d) XtFree(d);
  if (dir) XmStringFree(dir);
  XmTextFieldSetString(XmFileSelectionBoxGetChild(entry.first, XmDIALOG_TEXT), const_cast<char*>(text.c_str()));
  XtManageChild(entry.first);
}

// File > Save image: the view panel as shown, overlays included, as a PNG.
void MenuSave(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) {
    SetStatus("open a volume first (File > Open)");
    return;
  }
  AskFile("Save image (PNG)", "screenshot", ".png", g.view + ".png");
}

void MenuQuit(Widget, XtPointer, XtPointer) {
  g_gui->exit_code = 0;
  XtAppSetExitFlag(g_gui->app);
}

// A menu item's command; '@' in it stands for the panel's view (those need an open volume).
void MenuCommand(Widget, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  std::string line = static_cast<const char*>(data);
  const auto at = line.find('@');
  if (at != std::string::npos) {
    if (g.view.empty()) {
      SetStatus("open a volume first (File > Open)");
      return;
    }
    line.replace(at, 1, g.view);
  }
  Command(line);
}

Widget Menu(Widget bar, const char* title, const std::vector<std::pair<const char*, XtCallbackProc>>& items,
            const std::vector<const char*>& data = {}) {
  Widget pulldown = XmCreatePulldownMenu(bar, const_cast<char*>(title), nullptr, 0);
  Widget cascade = XtVaCreateManagedWidget(title, xmCascadeButtonWidgetClass, bar, XmNsubMenuId, pulldown, nullptr);
  for (size_t i = 0; i < items.size(); ++i) {
    Widget b = XtVaCreateManagedWidget(items[i].first, xmPushButtonWidgetClass, pulldown, nullptr);
    XtAddCallback(b, XmNactivateCallback, items[i].second,
                  i < data.size() ? const_cast<char*>(data[i]) : nullptr);
  }
  return cascade;
}

}  // namespace gui

int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path, const std::string& position,
           const std::string& kernel, const std::string& secret, xdr::Client* kernel_link) {
  using namespace gui;  // the GUI's pieces (poly/gui_internal.h)
  Gui g;
  g_gui = &g;
  g.interp = std::make_unique<Interpreter>(&g.engine, user);
  if (!kernel.empty()) g.interp->SetKernel(kernel, secret);
  if (!script_path.empty()) {
    std::ifstream in(script_path);
    if (!in) {
      std::fprintf(stderr, "shastra poly: error: --script '%s': cannot open it\n", script_path.c_str());
      return 1;
    }
    for (std::string line; std::getline(in, line);) g.script.push_back(line);
  }
  static String fallback[] = {const_cast<char*>("*fontList: fixed"), const_cast<char*>("*background: grey80"),
                              const_cast<char*>("*panel.background: black"), nullptr};
  int xt_argc = 1;
  char* xt_argv[] = {argv[0], nullptr};
  (void)argc;
  g.top = XtVaAppInitialize(&g.app, "Poly", nullptr, 0, &xt_argc, xt_argv, fallback, XmNtitle, "SHASTRA POLY",
                            nullptr);
  if (!g.top) {
    std::fprintf(stderr, "shastra poly: error: cannot open the X display; set DISPLAY or use --ascii\n");
    return 1;
  }
  int px = 0, py = 0;
  if (!position.empty() && std::sscanf(position.c_str(), "+%d+%d", &px, &py) == 2) {
    XtVaSetValues(g.top, XmNx, px, XmNy, py, nullptr);
  }
  Widget main = XtVaCreateManagedWidget("main", xmMainWindowWidgetClass, g.top, nullptr);
  Widget bar = XmCreateMenuBar(main, const_cast<char*>("menubar"), nullptr, 0);
  Widget file_menu = Menu(bar, "File", {{"Open...", MenuOpen}});
  {
    Widget pulldown = nullptr;
    XtVaGetValues(file_menu, XmNsubMenuId, &pulldown, nullptr);
    g.recent_menu = XmCreatePulldownMenu(pulldown, const_cast<char*>("recent"), nullptr, 0);
    XtVaCreateManagedWidget("Open recent", xmCascadeButtonWidgetClass, pulldown, XmNsubMenuId, g.recent_menu, nullptr);
    RebuildRecentMenu();
    const std::vector<std::pair<const char*, XtCallbackProc>> rest = {
        {"Save image...", MenuSave},
        {"Save state...", [](Widget, XtPointer, XtPointer) { AskFile("Save state", "save-state", "", "poly.state"); }},
        {"Load state...", [](Widget, XtPointer, XtPointer) { AskFile("Load state", "load-state", "", ""); }},
        {"Quit", MenuQuit}};
    for (auto [label, proc] : rest) {
      Widget b = XtVaCreateManagedWidget(label, xmPushButtonWidgetClass, pulldown, nullptr);
      XtAddCallback(b, XmNactivateCallback, proc, nullptr);
    }
  }
  Menu(bar, "View", {{"Turn left", MenuCommand}, {"Turn right", MenuCommand}, {"Reset", MenuCommand},
                     {"Second view", [](Widget, XtPointer, XtPointer) { SetStatus(AddPanel("second")); }}},
       {"view @ azimuth -30", "view @ azimuth 30", "view @ reset"});
  Menu(bar, "Render", {{"Volume", MenuCommand}, {"Isosurface", MenuCommand}, {"Cross section", MenuCommand},
                       {"Preset: CT bone", MenuCommand}, {"Preset: CT skin", MenuCommand}, {"Preset: CT soft tissue", MenuCommand},
                       {"Preset: MRI head", MenuCommand}, {"Preset: grey ramp", MenuCommand}, {"Edited curve: back to the preset", MenuCommand},
                       {"Point colour...", [](Widget, XtPointer, XtPointer) { ShowColourDialog(true); }},
                       {"Options...", [](Widget, XtPointer, XtPointer) { ShowRenderDialog(); }},
                       {"Show cells", MenuCommand}, {"Hide cells", MenuCommand}},
       {"mode @ volume", "mode @ iso", "mode @ slice", "tf @ preset ct-bone", "tf @ preset ct-skin", "tf @ preset ct-soft",
        "tf @ preset mri-head", "tf @ preset grey", "opacity @ preset", nullptr, nullptr, "overlay on", "overlay off"});
  Menu(bar, "Cutaway", {{"Controls", [](Widget, XtPointer, XtPointer) { ShowControls(); }}, {"Remove cutaways", MenuCommand}},
       {nullptr, "cutaway @ clear"});
  Menu(bar, "Session", {{"Collaboration window", [](Widget, XtPointer, XtPointer) { ShowCollab(); }},
                        {"Request baton", MenuCommand}, {"Who", MenuCommand}},
       {nullptr, "baton request", "who"});
  Widget help = Menu(bar, "Help", {{"Mouse and windows", [](Widget, XtPointer, XtPointer) { Command("window help"); }},
                                   {"Commands", MenuCommand}}, {nullptr, "help"});
  XtVaSetValues(bar, XmNmenuHelpWidget, help, nullptr);
  XtManageChild(bar);
  Widget form = XtVaCreateManagedWidget("form", xmFormWidgetClass, main, nullptr);
  // Bottom up: the status line, the progress bar and the TF editor keep their heights, and the
  // view panel takes what the window has left (it follows when the window is resized).
  g.status = XtVaCreateManagedWidget("status", xmLabelWidgetClass, form, XmNalignment, XmALIGNMENT_BEGINNING,
                                     XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                     XmNbottomAttachment, XmATTACH_FORM, nullptr);
  // The command field: any command line, as in a script (Up and Down: the ones typed before).
  g.command = XtVaCreateManagedWidget("command", xmTextFieldWidgetClass, form, XmNbottomAttachment, XmATTACH_WIDGET,
                                      XmNbottomWidget, g.status, XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment,
                                      XmATTACH_FORM, nullptr);
  XtAddCallback(g.command, XmNactivateCallback, CommandTyped, nullptr);
  static XtActionsRec actions[] = {{const_cast<char*>("poly-history"), HistoryAction}};
  XtAppAddActions(g.app, actions, 1);
  XtOverrideTranslations(g.command, XtParseTranslationTable("<Key>osfUp: poly-history(up)\n<Key>osfDown: poly-history(down)"));
  g.progress_area = XtVaCreateManagedWidget("progress", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight,
                                            kProgressHeight, XmNresizePolicy, XmNONE, XmNbottomAttachment, XmATTACH_WIDGET,
                                            XmNbottomWidget, g.command, XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment,
                                            XmATTACH_FORM, nullptr);
  XtAddCallback(g.progress_area, XmNexposeCallback, ProgressExpose, nullptr);
  g.tf_area = XtVaCreateManagedWidget("tfeditor", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight,
                                      kTfHeight, XmNresizePolicy, XmNONE, XmNbottomAttachment, XmATTACH_WIDGET,
                                      XmNbottomWidget, g.progress_area, XmNleftAttachment, XmATTACH_FORM,
                                      XmNrightAttachment, XmATTACH_FORM, nullptr);
  XtAddCallback(g.tf_area, XmNexposeCallback, TfExpose, nullptr);
  XtAddCallback(g.tf_area, XmNinputCallback, TfInput, nullptr);
  XtAddCallback(g.tf_area, XmNresizeCallback, TfResized, nullptr);
  XtOverrideTranslations(g.tf_area, XtParseTranslationTable("<Btn1Motion>: DrawingAreaInput()"));
  g.panel = XtVaCreateManagedWidget("panel", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight, kPanel,
                                    XmNresizePolicy, XmNONE, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                    XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, XmNbottomAttachment,
                                    XmATTACH_WIDGET, XmNbottomWidget, g.tf_area, nullptr);
  XtAddCallback(g.panel, XmNresizeCallback, PanelResized, nullptr);
  XtAddCallback(g.panel, XmNexposeCallback, OnExpose, nullptr);
  XtAddCallback(g.panel, XmNinputCallback, Input, nullptr);
  // Motion with the button down reaches the input callback too.
  XtOverrideTranslations(g.panel, XtParseTranslationTable("<Btn1Motion>: DrawingAreaInput()\n<Motion>: DrawingAreaInput()"));
  XmMainWindowSetAreas(main, bar, nullptr, nullptr, nullptr, form);
  SetStatus("File > Open a volume; drag to turn it, wheel to zoom");
  // Renders in flight show their progress (tiles or cells done / total) on the bar and status line.
  g.engine.progress = RenderProgress;
  XtRealizeWidget(g.top);
  if (!g.script.empty()) XtAppAddWorkProc(g.app, ScriptStep, nullptr);
  if (kernel_link) {
    // Invitations relayed by the kernel ("event invited USER SESSION-ADDRESS").
    static xdr::Client* link = kernel_link;
    XtAppAddInput(g.app, kernel_link->fd(), reinterpret_cast<XtPointer>(XtInputReadMask),
                  [](XtPointer, int*, XtInputId* id) {
                    auto notices = kernel::ReadNotices(link);
                    if (!notices.ok()) {
                      SetStatus("lost the kernel: " + notices.status().message());
                      XtRemoveInput(*id);
                      return;
                    }
                    if (!notices->empty()) Notices(notices.value());
                  },
                  nullptr);
  }
  XtAppMainLoop(g.app);
  g.surface.reset();
  return g.exit_code;
}

}  // namespace shastra::poly
