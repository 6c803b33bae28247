// POLY's Motif GUI: a front end on the same engine and commands as the ASCII interface (every GUI
// action is a command line given to the Interpreter), drawing only through XS. This first part
// has the main window (menu bar, one view panel, status line), mouse rotation with a fast preview
// while dragging, File > Open, and --script FILE to drive it (with the GUI-only command
// `screenshot FILE.png`, the view panel as the X server shows it).
// Ours before X's: Xlib defines Bool and Status as macros.
#include "base/parallel.h"
#include "xdr/conn.h"
#include "xdr/messages.h"

#include <unistd.h>

#include <Xm/CascadeB.h>
#include <Xm/DrawingA.h>
#include <Xm/FileSB.h>
#include <Xm/Form.h>
#include <Xm/Label.h>
#include <Xm/List.h>
#include <Xm/MessageB.h>
#include <Xm/Text.h>
#include <Xm/ToggleB.h>
#include <Xm/TextF.h>
#include <Xm/MainW.h>
#include <Xm/PushB.h>
#include <Xm/RowColumn.h>
#include <Xm/Scale.h>
#include <Xm/Separator.h>
#include <Xm/Xm.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <algorithm>
#include <chrono>
#include <cmath>
#include <map>
#include <numbers>
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <set>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "kernel/kernel.h"
#include "poly/coordinator.h"
#include "poly/commands.h"
#include "poly/engine.h"
#include "poly/gui.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra::poly {

namespace {

constexpr int kPanel = 512;     // the view panels' size at the start (the main one follows the window)
constexpr int kTfHeight = 128;  // the transfer-function editor under the panel

struct Gui {
  XtAppContext app = nullptr;
  Widget top = nullptr, panel = nullptr, status = nullptr, file_dialog = nullptr;
  Engine engine;
  std::unique_ptr<Interpreter> interp;
  std::unique_ptr<xs::Surface> surface;
  xs::Canvas shown;          // what the panel shows (re-presented on expose)
  std::string view;          // the volume/view the panel shows
  std::vector<std::string> script;
  size_t next_line = 0;
  int errors = 0;
  // A mouse drag on the view panel and the camera it started from.
  enum class Drag { kNone, kRotate, kPan, kZoom } drag = Drag::kNone;
  int drag_x = 0, drag_y = 0;
  double drag_azimuth = 0, drag_elevation = 0, drag_zoom = 1, drag_pan_x = 0, drag_pan_y = 0;
  double drag_mm = 0;  // millimetres per pixel of a pan
  int exit_code = 0;
  // The other participants of the session: telepointers and viewing positions.
  struct Remote {
    bool has_pointer = false, has_view = false;
    int x = 0, y = 0;
    double azimuth = 0, elevation = 0;
  };
  std::map<std::string, Remote> remotes;
  int session_fd = -1;
  XtInputId session_input = 0;
  std::chrono::steady_clock::time_point last_pointer{};
  std::vector<std::string> seen;  // notices not yet matched by a script's `wait`
  // The transfer-function editor: the volume's histogram with the opacity curve over it.
  Widget tf_area = nullptr;
  std::unique_ptr<xs::Surface> tf_surface;
  std::string tf_for;                    // the view whose histogram is below
  std::vector<double> histogram;         // log counts, normalised to 0..1
  double lo = 0, hi = 1;                 // the histogram's value range
  std::vector<TfPoint> points;           // the curve being edited (value, alpha, own colour)
  int dragging_point = -1;
  int selected_point = -1;               // the one the colour dialog edits
  Widget colour_dialog = nullptr, colour_scale[3] = {};
  bool overlay = false;  // draw the cells of a distributed render, tinted by server (Figure 3)
  // The collaboration window (Figures 7, 8): participants, baton and hot-spot buttons, chat.
  Widget collab = nullptr, people = nullptr, chat = nullptr, talk = nullptr;
  Widget directory = nullptr;  // the kernel directory's users, to invite
  Widget session_address = nullptr;  // HOST:PORT for Create, Join and Request
  Widget perm[4] = {};               // access, browse, modify, copy of the selected participant
  Widget privacy[4] = {};      // per-attribute shared/private toggles (kPrivacyGroups)
  // The commands of the last invitation or admittance question (yes, no), for `answer`.
  std::pair<std::string, std::string> pending;
  // The controls window: a box cutaway in percent of each axis, and the cross section.
  Widget controls = nullptr;
  Widget cut[6] = {};     // x0, y0, z0, x1, y1, z1 (percent)
  Widget slice_index = nullptr, iso_value = nullptr;
  Widget plane_axis[4] = {}, plane_at = nullptr, plane_flip = nullptr;  // off, x, y, z; % of the axis
  Widget plane_tilt[2] = {};  // degrees the plane's normal leans toward the next two axes
  Widget slice_axis[3] = {}, window_width = nullptr, window_level = nullptr;  // % of the value range
  // More view panels (Figure 2: several views of one volume with their own cutaways).
  struct Panel {
    std::string view;
    Widget dialog = nullptr, area = nullptr;
    std::unique_ptr<xs::Surface> surface;
  };
  std::vector<std::unique_ptr<Panel>> panels;
  int scale = 1;         // panel pixels per rendered pixel (4 while dragging)
  int pw = kPanel, ph = kPanel;  // the main view panel's size now
  int tf_w = kPanel;             // the TF editor's and the progress bar's width now
  // The progress bar under the TF editor: the render in flight, tiles (local) or cells (servers).
  Widget progress_area = nullptr;
  std::unique_ptr<xs::Surface> progress_surface;
  int64_t progress_done = 0, progress_total = 0;  // the last report (the `progress` command)
  std::string progress_unit;
  std::string status_text;       // what the status line says
  Widget command = nullptr;      // the command field above the status line
  std::vector<std::string> history;  // its lines, oldest first
  size_t history_at = 0;             // Up/Down position in it (history.size(): a new line)
  Widget recent_menu = nullptr;  // File > Open recent
  // Render > Options: where and how renders run.
  struct RenderDialog {
    Widget shell = nullptr;
    Widget local = nullptr, servers = nullptr, kernel = nullptr;  // where (radio)
    Widget server_list = nullptr, kernel_count = nullptr;
    Widget equal = nullptr, adaptive = nullptr, cell_size = nullptr, adaptive_kb = nullptr;
    Widget codec[3] = {};  // rle0, zstd, none
    Widget in_flight = nullptr, cache = nullptr;
  } render;
  std::string render_where = "local";  // the render-on last applied from the dialog
};

Gui* g_gui = nullptr;  // Xt callbacks carry client data, but menu callbacks share this one window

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

void WatchSession();
void DrawTf();
void DrawPanels();
void ChatLine(const std::string& line);
void RefreshPeople();
void Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
         const std::string& no_label, const std::string& no);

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

std::string Command(const std::string& line);

// ---- The transfer-function editor -----------------------------------------------------------------

int TfX(double v) { return static_cast<int>((v - g_gui->lo) / std::max(1e-9, g_gui->hi - g_gui->lo) * (g_gui->tf_w - 1)); }
constexpr int kTfStrip = 8;  // the colour ramp along the editor's top
int TfY(double a) { return static_cast<int>((1 - a) * (kTfHeight - kTfStrip - 9)) + kTfStrip + 4; }
double TfValue(int x) { return g_gui->lo + (g_gui->hi - g_gui->lo) * x / (g_gui->tf_w - 1.0); }
double TfAlpha(int y) { return std::clamp(1 - (y - kTfStrip - 4) / static_cast<double>(kTfHeight - kTfStrip - 9), 0.0, 1.0); }

// The points shown: the edited curve with its colours, else the preset's curve.
void LoadTfPoints() {
  Gui& g = *g_gui;
  g.points.clear();
  auto edited = ParseTfPoints(g.engine.Value("view/" + g.view, "opacity"));
  if (edited.ok()) {
    g.points = std::move(edited.value());
  } else if (auto s = g.engine.ViewSettings(g.view, 8, 8); s.ok()) {
    for (const auto& p : s->tf.opacity) g.points.push_back({p.value, p.alpha, false, {}});
  }
  if (g.selected_point >= static_cast<int>(g.points.size())) g.selected_point = -1;
}

void ShowColourDialog(bool open);
void PlaceBeside(Widget dialog, int dy);

void DrawTf() {
  Gui& g = *g_gui;
  if (!g.tf_surface || g.view.empty()) return;
  if (g.tf_for != g.view) {
    auto vol = g.engine.VolumeOf(g.view);
    if (!vol.ok()) return;
    const ValueStats st = ComputeStats(*vol.value(), g.tf_w);
    g.lo = st.min, g.hi = st.max > st.min ? st.max : st.min + 1;
    double top = 0;
    g.histogram.clear();
    for (uint64_t c : st.histogram) g.histogram.push_back(std::log1p(static_cast<double>(c))), top = std::max(top, g.histogram.back());
    for (double& h : g.histogram) h = top > 0 ? h / top : 0;
    g.tf_for = g.view;
  }
  if (g.dragging_point < 0) LoadTfPoints();
  // The colours as the view renders them (the preset's, or the points' own).
  TransferFunction tf;
  if (auto s = g.engine.ViewSettings(g.view, 8, 8); s.ok()) tf = s->tf;
  auto colour_at = [&](double v, uint8_t rgb[3]) {
    const auto c = tf.Color(v);
    for (int i = 0; i < 3; ++i) rgb[i] = static_cast<uint8_t>(std::lround(std::clamp(c[i], 0.0, 1.0) * 255));
  };
  xs::Canvas c(g.tf_w, kTfHeight);
  const uint8_t bg[3] = {40, 40, 48}, bar[3] = {110, 110, 120}, curve[3] = {240, 240, 240}, ring[3] = {20, 20, 20},
                selected[3] = {255, 255, 255};
  xs::FillRect(&c, 0, 0, g.tf_w, kTfHeight, bg);
  for (int x = 0; x < g.tf_w; ++x) {
    uint8_t rgb[3];
    colour_at(TfValue(x), rgb);
    xs::FillRect(&c, x, 0, 1, kTfStrip, rgb);
  }
  for (size_t x = 0; x < g.histogram.size() && x < static_cast<size_t>(g.tf_w); ++x) {
    const int h = static_cast<int>(g.histogram[x] * (kTfHeight - kTfStrip - 8));
    xs::FillRect(&c, static_cast<int>(x), kTfHeight - 4 - h, 1, h, bar);
  }
  for (size_t i = 0; i + 1 < g.points.size(); ++i) {
    xs::DrawLine(&c, TfX(g.points[i].value), TfY(g.points[i].alpha), TfX(g.points[i + 1].value),
                 TfY(g.points[i + 1].alpha), curve);
  }
  for (size_t i = 0; i < g.points.size(); ++i) {
    const TfPoint& p = g.points[i];
    uint8_t rgb[3] = {p.rgb[0], p.rgb[1], p.rgb[2]};
    if (!p.has_color) colour_at(p.value, rgb);
    const int x = TfX(p.value), y = TfY(p.alpha);
    const bool is_selected = static_cast<int>(i) == g.selected_point;
    xs::FillRect(&c, x - 4, y - 4, 9, 9, is_selected ? selected : ring);
    xs::FillRect(&c, x - 3, y - 3, 7, 7, rgb);
  }
  g.tf_surface->Present(c);
}

// The edited curve becomes the view's opacity: one command, like every other change.
void CommitTf() {
  Gui& g = *g_gui;
  if (!g.points.empty()) Command("opacity " + g.view + " " + FormatTfPoints(g.points));
}

// ---- The command field ---------------------------------------------------------------------------

std::string Command(const std::string& line);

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
  const std::string tmp = file + ".tmp" + std::to_string(::getpid());
  {
    std::ofstream out(tmp, std::ios::trunc);
    for (const auto& p : list) out << p << "\n";
    if (!out) return;
  }
  std::filesystem::rename(tmp, file, ec);
  if (ec) std::filesystem::remove(tmp, ec);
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

void TfExpose(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (!g.tf_surface) {
    auto s = xs::Surface::Attach(XtDisplay(g.tf_area), XtWindow(g.tf_area));
    if (!s.ok()) return;
    g.tf_surface = std::move(s.value());
  }
  DrawTf();
}

// Button 1 on a point drags it (between its neighbours), elsewhere adds one; button 3 removes one.
// Left button: drag a point, or add one where there is none (and select it); middle button on a
// point: its colour; right button on a point: remove it.
void TfInput(Widget, XtPointer, XtPointer call) {
  Gui& g = *g_gui;
  auto* cb = static_cast<XmDrawingAreaCallbackStruct*>(call);
  XEvent* ev = cb->event;
  if (g.view.empty() || !ev) return;
  auto nearest = [&](int x, int y) {
    for (size_t i = 0; i < g.points.size(); ++i) {
      if (std::abs(TfX(g.points[i].value) - x) <= 5 && std::abs(TfY(g.points[i].alpha) - y) <= 5) return static_cast<int>(i);
    }
    return -1;
  };
  if (ev->type == ButtonPress) {
    const int i = nearest(ev->xbutton.x, ev->xbutton.y);
    if (ev->xbutton.button == Button3) {
      if (i >= 0 && g.points.size() > 1) {
        g.points.erase(g.points.begin() + i);
        g.selected_point = -1;
        CommitTf();
      }
      return;
    }
    if (ev->xbutton.button == Button2) {
      if (i >= 0) {
        g.selected_point = i;
        ShowColourDialog(true);
        DrawTf();
      }
      return;
    }
    if (ev->xbutton.button != Button1) return;
    if (i >= 0) {
      g.dragging_point = g.selected_point = i;
      ShowColourDialog(false);  // follows the selection when it is open
      DrawTf();
      return;
    }
    const double v = TfValue(ev->xbutton.x);
    auto at = std::lower_bound(g.points.begin(), g.points.end(), v, [](const TfPoint& p, double x) { return p.value < x; });
    if (at != g.points.end() && at->value == v) return;
    g.dragging_point = g.selected_point = static_cast<int>(g.points.insert(at, {v, TfAlpha(ev->xbutton.y), false, {}}) - g.points.begin());
    DrawTf();
  } else if (ev->type == MotionNotify && g.dragging_point >= 0) {
    auto& p = g.points[static_cast<size_t>(g.dragging_point)];
    const double step = (g.hi - g.lo) / (g.tf_w - 1.0);
    const double left = g.dragging_point > 0 ? g.points[static_cast<size_t>(g.dragging_point) - 1].value + step : g.lo - 1e30;
    const double right = static_cast<size_t>(g.dragging_point) + 1 < g.points.size()
                             ? g.points[static_cast<size_t>(g.dragging_point) + 1].value - step
                             : g.hi + 1e30;
    p.value = std::clamp(TfValue(ev->xmotion.x), left, right);
    p.alpha = TfAlpha(ev->xmotion.y);
    DrawTf();
  } else if (ev->type == ButtonRelease && g.dragging_point >= 0) {
    g.dragging_point = -1;
    CommitTf();
  }
}

// ---- The point-colour dialog -------------------------------------------------------------------

// The selected point's colour as the dialog's scales show it (its own, or the preset's there).
void LoadColourScales() {
  Gui& g = *g_gui;
  if (!g.colour_dialog || g.selected_point < 0 || g.selected_point >= static_cast<int>(g.points.size())) return;
  const TfPoint& p = g.points[static_cast<size_t>(g.selected_point)];
  uint8_t rgb[3] = {p.rgb[0], p.rgb[1], p.rgb[2]};
  if (!p.has_color) {
    if (auto s = g.engine.ViewSettings(g.view, 8, 8); s.ok()) {
      const auto c = s->tf.Color(p.value);
      for (int i = 0; i < 3; ++i) rgb[i] = static_cast<uint8_t>(std::lround(std::clamp(c[i], 0.0, 1.0) * 255));
    }
  }
  for (int i = 0; i < 3; ++i) XmScaleSetValue(g.colour_scale[i], rgb[i]);
}

// A scale moved: the selected point takes that colour (dragging previews it in the editor; the
// release re-renders the view).
void ColourChanged(Widget, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  if (g.selected_point < 0 || g.selected_point >= static_cast<int>(g.points.size())) return;
  TfPoint& p = g.points[static_cast<size_t>(g.selected_point)];
  for (int i = 0; i < 3; ++i) {
    int v = 0;
    XmScaleGetValue(g.colour_scale[i], &v);
    p.rgb[static_cast<size_t>(i)] = static_cast<uint8_t>(v);
  }
  p.has_color = true;
  if (data) {  // the drag callback
    g.dragging_point = g.selected_point;  // keep the unsaved edit while drawing
    DrawTf();
    g.dragging_point = -1;
    return;
  }
  CommitTf();
}

void PresetColour(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.selected_point < 0 || g.selected_point >= static_cast<int>(g.points.size())) return;
  g.points[static_cast<size_t>(g.selected_point)].has_color = false;
  CommitTf();
  LoadColourScales();
}

// Opens the colour dialog for the selected point (open), or refreshes it when it is open; with
// no point selected it says how to select one.
void ShowColourDialog(bool open) {
  Gui& g = *g_gui;
  if (!open && (!g.colour_dialog || !XtIsManaged(g.colour_dialog))) return;
  if (g.selected_point < 0) {
    SetStatus("click a point of the transfer-function editor first (middle-click one to colour it)");
    return;
  }
  if (!g.colour_dialog) {
    g.colour_dialog = XmCreateFormDialog(g.top, const_cast<char*>("pointcolour"), nullptr, 0);
    XtVaSetValues(g.colour_dialog, XmNautoUnmanage, False, nullptr);
    XtVaSetValues(XtParent(g.colour_dialog), XmNtitle, "Point colour", nullptr);
    PlaceBeside(g.colour_dialog, g.ph);  // beside the TF editor, not over the view
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, g.colour_dialog, XmNtopAttachment,
                                            XmATTACH_FORM, XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment,
                                            XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM, nullptr);
    const char* names[3] = {"red", "green", "blue"};
    for (int i = 0; i < 3; ++i) {
      XmString title = XmStringCreateLocalized(const_cast<char*>(names[i]));
      g.colour_scale[i] = XtVaCreateManagedWidget(names[i], xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL,
                                                  XmNminimum, 0, XmNmaximum, 255, XmNshowValue, True, XmNtitleString,
                                                  title, XmNscaleWidth, 256, nullptr);
      XmStringFree(title);
      XtAddCallback(g.colour_scale[i], XmNvalueChangedCallback, ColourChanged, nullptr);
      XtAddCallback(g.colour_scale[i], XmNdragCallback, ColourChanged, reinterpret_cast<XtPointer>(1));
    }
    Widget preset = XtVaCreateManagedWidget("Preset colour", xmPushButtonWidgetClass, column, nullptr);
    XtAddCallback(preset, XmNactivateCallback, PresetColour, nullptr);
    Widget close = XtVaCreateManagedWidget("Close", xmPushButtonWidgetClass, column, nullptr);
    XtAddCallback(close, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { XtUnmanageChild(g_gui->colour_dialog); }, nullptr);
  }
  LoadColourScales();
  XtManageChild(g.colour_dialog);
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

void PlaceBeside(Widget dialog, int dy);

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

// ---- The controls window: cutaway box and cross section ----------------------------------------

Widget Radio(Widget parent, const char* name, const std::vector<const char*>& labels, std::vector<Widget>* toggles);
Widget LabelledScale(Widget parent, const char* title, int lo, int hi, int value);

// Every slider change is the command that the ASCII interface would type: the box of the six
// sliders (when it is one) and the plane (when one is on), as the view's one cutaway list.
void CutawayChanged(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) return;
  int v[6];
  for (int i = 0; i < 6; ++i) XmScaleGetValue(g.cut[i], &v[i]);
  std::vector<std::string> cuts;
  if (v[0] < v[3] && v[1] < v[4] && v[2] < v[5] && !(v[0] == 0 && v[1] == 0 && v[2] == 0 && v[3] == 0)) {
    char box[128];
    std::snprintf(box, sizeof box, "box:%d%%,%d%%,%d%%,%d%%,%d%%,%d%%", v[0], v[1], v[2], v[3], v[4], v[5]);
    cuts.push_back(box);
  }
  int axis = -1;
  for (int a = 1; a < 4; ++a) {
    if (g.plane_axis[a] && XmToggleButtonGetState(g.plane_axis[a])) axis = a - 1;
  }
  auto vol = g.engine.VolumeOf(g.view);
  if (axis >= 0 && vol.ok()) {
    // The plane across `axis` at that percent of it (0% is -0.5, 100% is n-0.5, as for boxes);
    // it removes the part beyond, or with Flip the part before.
    int at = 50;
    XmScaleGetValue(g.plane_at, &at);
    const double d = at / 100.0 * vol.value()->dims[axis] - 0.5;
    const bool flip = XmToggleButtonGetState(g.plane_flip);
    int tilt[2] = {0, 0};
    for (int i = 0; i < 2; ++i) XmScaleGetValue(g.plane_tilt[i], &tilt[i]);
    char plane[160];
    if (tilt[0] == 0 && tilt[1] == 0) {
      double n[3] = {0, 0, 0};
      n[axis] = flip ? -1 : 1;
      std::snprintf(plane, sizeof plane, "plane:%g,%g,%g,%g", n[0], n[1], n[2], flip ? -d : d);
    } else {
      // Tilted: the normal leans tilt[0] degrees toward the next axis and tilt[1] toward the one
      // after, in millimetres (so the angles are the ones seen), through the point at `at` on the
      // axis at the centre of the other two; in voxel indices n_i = n_mm * spacing.
      const int u = (axis + 1) % 3, v = (axis + 2) % 3;
      const double a = tilt[0] * std::numbers::pi / 180, b = tilt[1] * std::numbers::pi / 180;
      double n[3] = {0, 0, 0}, p[3] = {0, 0, 0};
      n[axis] = std::cos(a) * std::cos(b), n[u] = std::sin(a), n[v] = std::cos(a) * std::sin(b);
      for (int k = 0; k < 3; ++k) {
        n[k] *= vol.value()->spacing[k] * (flip ? -1 : 1);
        p[k] = k == axis ? d : 0.5 * (vol.value()->dims[k] - 1);
      }
      std::snprintf(plane, sizeof plane, "plane:%.6g,%.6g,%.6g,%.6g", n[0], n[1], n[2], n[0] * p[0] + n[1] * p[1] + n[2] * p[2]);
    }
    cuts.push_back(plane);
  }
  g.interp->Execute("cutaway " + g.view + " clear");
  for (size_t i = 0; i < cuts.size(); ++i) {
    const std::string line = "cutaway " + g.view + " add " + cuts[i];
    if (i + 1 < cuts.size()) g.interp->Execute(line); else Command(line);  // the last one renders
  }
  if (cuts.empty()) Redraw(false);
}

// The cross section's window and level, in percent of the volume's value range.
void WindowChanged(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) return;
  int width = 100, level = 50;
  XmScaleGetValue(g.window_width, &width);
  XmScaleGetValue(g.window_level, &level);
  double lo = 0, hi = 1;
  if (!g.engine.RangeOf(g.view, &lo, &hi).ok()) return;
  char line[160];
  std::snprintf(line, sizeof line, "windowlevel %s %.6g %.6g", g.view.c_str(), std::max(1e-6, (hi - lo) * width / 100.0),
                lo + (hi - lo) * level / 100.0);
  Command(line);
}

void SliceChanged(Widget, XtPointer, XtPointer);

void SliceChanged(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) return;
  int index = 0;
  XmScaleGetValue(g.slice_index, &index);
  auto vol = g.engine.VolumeOf(g.view);
  if (!vol.ok()) return;
  std::string axis = g.engine.Value("view/" + g.view, "axis", "z");
  for (int a = 0; a < 3; ++a) {
    if (g.slice_axis[a] && XmToggleButtonGetState(g.slice_axis[a])) axis = std::string(1, static_cast<char>('x' + a));
  }
  const int a = axis == "x" ? 0 : axis == "y" ? 1 : 2;
  Command("slice " + g.view + " " + axis + " " + std::to_string(index * (vol.value()->dims[a] - 1) / 100));
}

// Beside the main window rather than over it (so that neither hides the other's pixels).
void PlaceBeside(Widget dialog, int dy) {
  Gui& g = *g_gui;
  Position x = 0, y = 0;
  Dimension w = 0;
  XtVaGetValues(g.top, XmNx, &x, XmNy, &y, XmNwidth, &w, nullptr);
  // Each further window a step lower and to the right, so that none hides another entirely.
  static int placed = 0;
  const int step = 24 * placed++;
  XtVaSetValues(dialog, XmNdefaultPosition, False, XmNx, x + w + 12 + step, XmNy, y + dy + step, nullptr);
}

void IsoChanged(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) return;
  int percent = 50;
  XmScaleGetValue(g.iso_value, &percent);
  double lo = 0, hi = 1;
  if (!g.engine.RangeOf(g.view, &lo, &hi).ok()) return;
  Command("iso " + g.view + " " + std::to_string(lo + (hi - lo) * percent / 100.0));
}

void ShowControls() {
  Gui& g = *g_gui;
  if (!g.controls) {
    g.controls = XmCreateFormDialog(g.top, const_cast<char*>("controls"), nullptr, 0);
    XtVaSetValues(g.controls, XmNautoUnmanage, False, nullptr);
    PlaceBeside(g.controls, 0);
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, g.controls, XmNtopAttachment, XmATTACH_FORM,
                                            XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                            XmNbottomAttachment, XmATTACH_FORM, nullptr);
    const char* names[6] = {"cut x from %", "cut y from %", "cut z from %", "cut x to %", "cut y to %", "cut z to %"};
    for (int i = 0; i < 6; ++i) {
      XmString title = XmStringCreateLocalized(const_cast<char*>(names[i]));
      g.cut[i] = XtVaCreateManagedWidget(names[i], xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                         0, XmNmaximum, 101, XmNvalue, 0, XmNshowValue, True, XmNtitleString, title,
                                         XmNscaleWidth, 300, nullptr);
      XmStringFree(title);
      XtAddCallback(g.cut[i], XmNvalueChangedCallback, CutawayChanged, nullptr);
    }
    XmString title = XmStringCreateLocalized(const_cast<char*>("cross section, % of the axis"));
    g.slice_index = XtVaCreateManagedWidget("slice", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                            0, XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, title,
                                            XmNscaleWidth, 300, nullptr);
    XmStringFree(title);
    XtAddCallback(g.slice_index, XmNvalueChangedCallback, SliceChanged, nullptr);
    XmString iso_title = XmStringCreateLocalized(const_cast<char*>("isosurface, % of the value range"));
    g.iso_value = XtVaCreateManagedWidget("iso", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum, 0,
                                          XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, iso_title,
                                          XmNscaleWidth, 300, nullptr);
    XmStringFree(iso_title);
    XtAddCallback(g.iso_value, XmNvalueChangedCallback, IsoChanged, nullptr);
    // A cutting plane across one axis.
    std::vector<Widget> t;
    XtVaCreateManagedWidget("Cutting plane across", xmLabelWidgetClass, column, nullptr);
    Radio(column, "planeaxis", {"none", "x", "y", "z"}, &t);
    std::copy(t.begin(), t.end(), g.plane_axis);
    XmToggleButtonSetState(g.plane_axis[0], True, False);
    for (Widget w : t) XtAddCallback(w, XmNvalueChangedCallback, CutawayChanged, nullptr);
    g.plane_at = LabelledScale(column, "plane at % of the axis", 0, 100, 50);
    XtAddCallback(g.plane_at, XmNvalueChangedCallback, CutawayChanged, nullptr);
    g.plane_tilt[0] = LabelledScale(column, "tilt toward the next axis, degrees", -80, 80, 0);
    g.plane_tilt[1] = LabelledScale(column, "tilt toward the axis after, degrees", -80, 80, 0);
    for (Widget w : g.plane_tilt) XtAddCallback(w, XmNvalueChangedCallback, CutawayChanged, nullptr);
    g.plane_flip = XtVaCreateManagedWidget("Flip: remove the part before the plane", xmToggleButtonWidgetClass, column, nullptr);
    XtAddCallback(g.plane_flip, XmNvalueChangedCallback, CutawayChanged, nullptr);
    // The cross section's axis, window and level.
    t.clear();
    XtVaCreateManagedWidget("Cross section across", xmLabelWidgetClass, column, nullptr);
    Radio(column, "sliceaxis", {"x", "y", "z"}, &t);
    std::copy(t.begin(), t.end(), g.slice_axis);
    const std::string axis = g.view.empty() ? "z" : g.engine.Value("view/" + g.view, "axis", "z");
    XmToggleButtonSetState(g.slice_axis[axis == "x" ? 0 : axis == "y" ? 1 : 2], True, False);
    for (Widget w : t) XtAddCallback(w, XmNvalueChangedCallback, SliceChanged, nullptr);
    g.window_width = LabelledScale(column, "window width, % of the value range", 1, 100, 100);
    g.window_level = LabelledScale(column, "window level, % of the value range", 0, 100, 50);
    XtAddCallback(g.window_width, XmNvalueChangedCallback, WindowChanged, nullptr);
    XtAddCallback(g.window_level, XmNvalueChangedCallback, WindowChanged, nullptr);
  }
  XtManageChild(g.controls);
}

// ---- The render options dialog ----------------------------------------------------------------

Widget Radio(Widget parent, const char* name, const std::vector<const char*>& labels, std::vector<Widget>* toggles) {
  Widget box = XmCreateRadioBox(parent, const_cast<char*>(name), nullptr, 0);
  XtVaSetValues(box, XmNorientation, XmHORIZONTAL, nullptr);
  for (const char* l : labels) toggles->push_back(XtVaCreateManagedWidget(l, xmToggleButtonWidgetClass, box, nullptr));
  XtManageChild(box);
  return box;
}

Widget LabelledScale(Widget parent, const char* title, int lo, int hi, int value) {
  XmString t = XmStringCreateLocalized(const_cast<char*>(title));
  Widget w = XtVaCreateManagedWidget(title, xmScaleWidgetClass, parent, XmNorientation, XmHORIZONTAL, XmNminimum, lo,
                                     XmNmaximum, hi, XmNvalue, value, XmNshowValue, True, XmNtitleString, t,
                                     XmNscaleWidth, 300, nullptr);
  XmStringFree(t);
  return w;
}

std::string TextOf(Widget w) {
  char* t = XmTextFieldGetString(w);
  std::string out = t ? t : "";
  XtFree(t);
  return out;
}

// The dialog's widgets show the engine's options and where renders run now.
void LoadRenderDialog() {
  Gui& g = *g_gui;
  auto& d = g.render;
  const DistributedOptions& o = g.engine.distributed_options();
  const bool local = g.engine.servers().empty();
  const bool from_kernel = !local && g.render_where.rfind("kernel ", 0) == 0;
  XmToggleButtonSetState(d.local, local, False);
  XmToggleButtonSetState(d.servers, !local && !from_kernel, False);
  XmToggleButtonSetState(d.kernel, from_kernel, False);
  std::string list;
  for (const auto& s : g.engine.servers()) list += (list.empty() ? "" : ",") + s;
  if (!from_kernel) XmTextFieldSetString(d.server_list, const_cast<char*>(list.c_str()));
  if (from_kernel) XmScaleSetValue(d.kernel_count, std::clamp(static_cast<int>(g.engine.servers().size()), 1, 64));
  const bool equal = o.partition == DistributedOptions::Partition::kEqual;
  XmToggleButtonSetState(d.equal, equal, False);
  XmToggleButtonSetState(d.adaptive, !equal, False);
  XmScaleSetValue(d.cell_size, std::clamp(o.cell_size, 1, 1024));  // larger cells: render-options
  if (!equal) {
    const std::string spec = PartitionSpec(o).substr(9);
    XmTextFieldSetString(d.adaptive_kb, const_cast<char*>(spec.c_str()));
  }
  for (int i = 0; i < 3; ++i) {
    static const xdr::Codec codecs[3] = {xdr::Codec::kRle0, xdr::Codec::kZstd, xdr::Codec::kNone};
    XmToggleButtonSetState(d.codec[i], o.codec == codecs[i], False);
  }
  XmScaleSetValue(d.in_flight, std::clamp(o.in_flight, 1, 64));
  XmToggleButtonSetState(d.cache, o.cache, False);
}

// Apply: the options as one render-options command, then render-on when where changed; the
// view renders again with them. The result lines, joined.
std::string ApplyRenderDialog() {
  Gui& g = *g_gui;
  auto& d = g.render;
  int cell = 64, in_flight = 3;
  XmScaleGetValue(d.cell_size, &cell);
  XmScaleGetValue(d.in_flight, &in_flight);
  const char* codec = XmToggleButtonGetState(d.codec[1]) ? "zstd" : XmToggleButtonGetState(d.codec[2]) ? "none" : "rle0";
  const std::string partition = XmToggleButtonGetState(d.adaptive) ? "adaptive:" + TextOf(d.adaptive_kb) : "equal:" + std::to_string(cell);
  std::string out = g.interp->Execute("render-options partition " + partition + " codec " + codec + " in-flight " +
                                      std::to_string(in_flight) + " cache " + (XmToggleButtonGetState(d.cache) ? "on" : "off"));
  std::string where = "local";
  if (XmToggleButtonGetState(d.servers)) where = "servers " + TextOf(d.server_list);
  if (XmToggleButtonGetState(d.kernel)) {
    int n = 1;
    XmScaleGetValue(d.kernel_count, &n);
    where = "kernel " + std::to_string(n);
  }
  // Where renders run now (a script's or a menu's render-on included): only a change reconnects.
  std::string now = "local";
  if (!g.engine.servers().empty()) {
    now = "servers ";
    for (size_t i = 0; i < g.engine.servers().size(); ++i) now += (i ? "," : "") + g.engine.servers()[i];
    if (g.render_where.rfind("kernel ", 0) == 0) now = g.render_where;
  }
  if (out.rfind("ok", 0) == 0 && where != now) {
    const std::string r = g.interp->Execute("render-on " + where);
    if (r.rfind("ok", 0) == 0) g.render_where = where;
    out += "; " + r;
  }
  if (out.find("error") == std::string::npos) Redraw(false);
  SetStatus(out);  // after the render, whose progress was on the status line
  return out;
}

void ShowRenderDialog() {
  Gui& g = *g_gui;
  auto& d = g.render;
  if (!d.shell) {
    d.shell = XmCreateFormDialog(g.top, const_cast<char*>("renderoptions"), nullptr, 0);
    XtVaSetValues(d.shell, XmNautoUnmanage, False, nullptr);
    XtVaSetValues(XtParent(d.shell), XmNtitle, "Render options", nullptr);
    PlaceBeside(d.shell, 0);
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, d.shell, XmNtopAttachment, XmATTACH_FORM,
                                            XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                            XmNbottomAttachment, XmATTACH_FORM, nullptr);
    std::vector<Widget> t;
    XtVaCreateManagedWidget("Render on", xmLabelWidgetClass, column, nullptr);
    Radio(column, "where", {"Locally", "On servers", "From the kernel"}, &t);
    d.local = t[0], d.servers = t[1], d.kernel = t[2];
    d.server_list = XtVaCreateManagedWidget("serverlist", xmTextFieldWidgetClass, column, XmNcolumns, 40, nullptr);
    d.kernel_count = LabelledScale(column, "servers from the kernel", 1, 64, 2);
    XtVaCreateManagedWidget("Image cells", xmLabelWidgetClass, column, nullptr);
    t.clear();
    Radio(column, "partition", {"Equal", "Adaptive (KB of voxels)"}, &t);
    d.equal = t[0], d.adaptive = t[1];
    d.cell_size = LabelledScale(column, "cell size, pixels", 1, 1024, 64);
    d.adaptive_kb = XtVaCreateManagedWidget("adaptivekb", xmTextFieldWidgetClass, column, XmNcolumns, 20, XmNvalue,
                                            "64,4096", nullptr);
    XtVaCreateManagedWidget("Voxel coding on the wire", xmLabelWidgetClass, column, nullptr);
    t.clear();
    Radio(column, "codec", {"rle0", "zstd", "none"}, &t);
    std::copy(t.begin(), t.end(), d.codec);
    d.in_flight = LabelledScale(column, "cells in flight per server", 1, 64, 3);
    d.cache = XtVaCreateManagedWidget("Servers cache volume blocks", xmToggleButtonWidgetClass, column, nullptr);
    Widget row = XtVaCreateManagedWidget("buttons", xmRowColumnWidgetClass, column, XmNorientation, XmHORIZONTAL, nullptr);
    Widget apply = XtVaCreateManagedWidget("Apply", xmPushButtonWidgetClass, row, nullptr);
    XtAddCallback(apply, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { ApplyRenderDialog(); }, nullptr);
    Widget close = XtVaCreateManagedWidget("Close", xmPushButtonWidgetClass, row, nullptr);
    XtAddCallback(close, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { XtUnmanageChild(g_gui->render.shell); }, nullptr);
  }
  LoadRenderDialog();
  XtManageChild(d.shell);
}

// ---- The collaboration window --------------------------------------------------------------------

// Appends a row to a Motif list.
void ListAdd(Widget list, const std::string& text) {
  XmString item = XmStringCreateLocalized(const_cast<char*>(text.c_str()));
  XmListAddItem(list, item, 0);
  XmStringFree(item);
}

// Whether a permission list ("access,browse", "all") has `permission`.
bool HasPermission(const std::string& list, const std::string& permission) {
  return list == "all" || ("," + list + ",").find("," + permission + ",") != std::string::npos;
}

// The session's mode and one row per participant ("ana leader access,... baton"), from `who`;
// false outside a session.
bool WhoRows(std::string* mode, std::vector<std::string>* rows) {
  Gui& g = *g_gui;
  if (g.interp->session_fd() < 0) return false;
  std::string who = g.interp->Execute("who");
  if (who.rfind("ok ", 0) != 0) return false;
  who = who.substr(3);
  const auto colon = who.find(": ");
  *mode = who.substr(0, colon);
  std::stringstream in(colon == std::string::npos ? "" : who.substr(colon + 2));
  for (std::string row; std::getline(in, row, ';');) rows->push_back(row.substr(row.find_first_not_of(' ')));
  return true;
}

// The text of row `i` (0 first) of a Motif list, or "".
std::string ListRow(Widget list, int i) {
  int n = 0;
  XmStringTable items = nullptr;
  if (!list) return "";
  XtVaGetValues(list, XmNitems, &items, XmNitemCount, &n, nullptr);
  if (!items || i < 0 || i >= n) return "";
  char* text = nullptr;
  std::string out;
  if (XmStringGetLtoR(items[i], const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &text) && text) out = text;
  if (text) XtFree(text);
  return out;
}

// The text of a list's selected row, or "".
std::string SelectedRow(Widget list) {
  int* pos = nullptr;
  int count = 0;
  std::string out;
  if (list && XmListGetSelectedPos(list, &pos, &count) && count > 0) out = ListRow(list, pos[0] - 1);
  if (pos) XtFree(reinterpret_cast<char*>(pos));
  return out;
}

// The name of the participant selected in the collaboration window's list.
std::string SelectedParticipant() {
  const std::string row = SelectedRow(g_gui->people);
  return row.substr(0, row.find(' '));
}

void ChatLine(const std::string& line) {
  Gui& g = *g_gui;
  if (!g.chat) return;
  XmTextPosition end = XmTextGetLastPosition(g.chat);
  XmTextInsert(g.chat, end, const_cast<char*>((line + "\n").c_str()));
  XmTextShowPosition(g.chat, XmTextGetLastPosition(g.chat));
}

// The participant list from `who` ("MODE: user role perms [away] [baton] [holds ...] [at ...]; ...").
void RefreshPeople() {
  Gui& g = *g_gui;
  std::string mode;
  std::vector<std::string> rows;
  if (!g.people || !WhoRows(&mode, &rows)) return;
  XmListDeleteAllItems(g.people);
  for (const auto& r : rows) ListAdd(g.people, r);
  XtVaSetValues(g.collab, XmNdialogTitle, nullptr, nullptr);
  XmString title = XmStringCreateLocalized(const_cast<char*>(("Session: " + mode).c_str()));
  XtVaSetValues(g.collab, XmNdialogTitle, title, nullptr);
  XmStringFree(title);
}

void CollabCommand(Widget, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  std::string line = static_cast<const char*>(data);
  const auto at = line.find('@');
  if (at != std::string::npos) line.replace(at, 1, g.view.empty() ? "volume" : g.view);
  const auto who = line.find('%');
  if (who != std::string::npos) {
    const std::string user = SelectedParticipant();
    if (user.empty()) {
      SetStatus("select a participant in the list first");
      return;
    }
    line.replace(who, 1, user);
  }
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
}

// The users of the kernel directory not in the session (nor this one), to invite.
std::string RefreshDirectory() {
  Gui& g = *g_gui;
  const std::string r = g.interp->Execute("users");
  if (!g.directory) return r;
  XmListDeleteAllItems(g.directory);
  if (r.rfind("ok users", 0) != 0) {
    ListAdd(g.directory, r);
    return r;
  }
  std::string mode;
  std::vector<std::string> rows;
  std::set<std::string> members = {g.interp->user()};
  WhoRows(&mode, &rows);
  for (const auto& row : rows) members.insert(row.substr(0, row.find(' ')));
  std::istringstream in(r.substr(r.find(':') == std::string::npos ? r.size() : r.find(':') + 1));
  for (std::string u; in >> u;) {
    if (!members.count(u)) ListAdd(g.directory, u);
  }
  return r;
}

// Invite: the user selected in the directory list; the result line.
std::string InviteSelected() {
  Gui& g = *g_gui;
  const std::string user = SelectedRow(g.directory);
  if (user.empty() || user.find(' ') != std::string::npos) {
    const std::string e = "error: select a user in the directory list first (Refresh directory lists the kernel's)";
    SetStatus(e);
    return e;
  }
  const std::string r = Command("session invite " + user);
  ChatLine("> session invite " + user + "  ->  " + r);
  return r;
}

// Which view attributes each shared/private toggle covers.
const std::vector<std::pair<const char*, std::vector<const char*>>>& PrivacyGroups() {
  static const std::vector<std::pair<const char*, std::vector<const char*>>> k = {
      {"camera", {"azimuth", "elevation", "roll", "zoom", "fov", "pan"}},
      {"tf", {"tf", "opacity"}},
      {"cutaways", {"cutaways"}},
      {"mode", {"mode", "iso", "axis", "index", "window", "level", "shading", "sampler", "step"}},
  };
  return k;
}

void LoadPrivacy() {
  Gui& g = *g_gui;
  for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
    if (!g.privacy[i]) continue;
    const bool is_private = !g.view.empty() && g.engine.IsPrivate("view/" + g.view, PrivacyGroups()[i].second.front());
    XmToggleButtonSetState(g.privacy[i], is_private, False);
  }
}

// A toggle changed: its attributes become private (kept here, not sent) or shared again.
void PrivacyChanged(Widget w, XtPointer data, XtPointer) {
  Gui& g = *g_gui;
  if (g.view.empty()) {
    SetStatus("open a volume first");
    XmToggleButtonSetState(w, False, False);
    return;
  }
  const auto& group = PrivacyGroups()[static_cast<size_t>(reinterpret_cast<intptr_t>(data))];
  const bool on = XmToggleButtonGetState(w);
  for (const char* attr : group.second) g.interp->Execute(std::string(on ? "private " : "share ") + g.view + " " + attr);
  SetStatus(std::string(group.first) + " of " + g.view + (on ? " is private: your changes stay here" : " is shared again"));
}

std::string TextOf(Widget w);
std::string RefreshDirectory();
const char* const kPermissions[4] = {"access", "browse", "modify", "copy"};

// The selected participant's permissions on the toggles (from the participant list's row).
void ParticipantSelected(Widget, XtPointer, XtPointer) {
  Gui& g = *g_gui;
  const std::string row = SelectedRow(g.people);
  if (row.empty()) return;
  std::istringstream words(row);
  std::string who, role, perms;
  words >> who >> role >> perms;
  for (int i = 0; i < 4; ++i) XmToggleButtonSetState(g.perm[i], HasPermission(perms, kPermissions[i]), False);
}

// The toggles as a permission list ("none" when all are off).
std::string TogglePermissions() {
  Gui& g = *g_gui;
  std::string perms;
  for (int i = 0; i < 4; ++i) {
    if (XmToggleButtonGetState(g.perm[i])) perms += (perms.empty() ? "" : ",") + std::string(kPermissions[i]);
  }
  return perms.empty() ? "none" : perms;
}

// Set for selected (or Set as default): the toggles as the participant's permissions; the result.
std::string SetPermissions(bool as_default) {
  std::string line;
  if (as_default) {
    line = "session default " + TogglePermissions();
  } else {
    const std::string user = SelectedParticipant();
    if (user.empty()) {
      const std::string e = "error: select a participant in the list first";
      SetStatus(e);
      return e;
    }
    line = "session permit " + user + " " + TogglePermissions();
  }
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  return r;
}

// Create, Join or Request with the address typed (Create without one: the kernel spawns a
// manager); the result line.
std::string SessionButton(const std::string& verb) {
  Gui& g = *g_gui;
  const std::string address = TextOf(g.session_address);
  const std::string line = "session " + verb + (address.empty() ? "" : " " + address);
  const std::string r = Command(line);
  ChatLine("> " + line + "  ->  " + r);
  RefreshPeople();
  if (!g.interp->kernel().empty()) RefreshDirectory();
  return r;
}

void TalkActivate(Widget w, XtPointer, XtPointer) {
  char* text = XmTextFieldGetString(w);
  if (text && *text) {
    const std::string r = Command(std::string("say ") + text);
    if (r.rfind("error", 0) == 0) ChatLine(r);
  }
  if (text) XtFree(text);
  XmTextFieldSetString(w, const_cast<char*>(""));
}

void ShowCollab() {
  Gui& g = *g_gui;
  if (!g.collab) {
    g.collab = XmCreateFormDialog(g.top, const_cast<char*>("collab"), nullptr, 0);
    XtVaSetValues(g.collab, XmNautoUnmanage, False, XmNwidth, 560, XmNheight, 600, nullptr);
    PlaceBeside(g.collab, 420);
    // Create, join or ask to join a session at an address (Create without one: the kernel's).
    Widget session_row = XtVaCreateManagedWidget("sessionrow", xmRowColumnWidgetClass, g.collab, XmNorientation,
                                                 XmHORIZONTAL, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                                 XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Session at", xmLabelWidgetClass, session_row, nullptr);
    g.session_address = XtVaCreateManagedWidget("address", xmTextFieldWidgetClass, session_row, XmNcolumns, 21, nullptr);
    for (const char* verb : {"create", "join", "request"}) {
      static const std::map<std::string, const char*> labels = {{"create", "Create"}, {"join", "Join"}, {"request", "Ask to join"}};
      Widget b = XtVaCreateManagedWidget(labels.at(verb), xmPushButtonWidgetClass, session_row, nullptr);
      XtAddCallback(b, XmNactivateCallback, [](Widget, XtPointer v, XtPointer) { SessionButton(static_cast<const char*>(v)); },
                    const_cast<char*>(verb));
    }
    Widget buttons = XtVaCreateManagedWidget("buttons", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                             XmNpacking, XmPACK_COLUMN, XmNnumColumns, 2, XmNtopAttachment,
                                             XmATTACH_WIDGET, XmNtopWidget, session_row, XmNleftAttachment, XmATTACH_FORM,
                                             XmNrightAttachment, XmATTACH_FORM, nullptr);
    const std::vector<std::pair<const char*, const char*>> actions = {
        {"Request baton", "baton request"},     {"Pass baton", "baton pass %"},
        {"Take TF", "take view/@.tf"},          {"Release TF", "release view/@.tf"},
        {"Regulated", "session mode regulated"}, {"Unregulated", "session mode unregulated"},
        {"Make designee", "session designee %"}, {"Remove", "session remove %"},
        {"Leave", "session leave"},
    };
    for (const auto& [label, command] : actions) {
      Widget b = XtVaCreateManagedWidget(label, xmPushButtonWidgetClass, buttons, nullptr);
      XtAddCallback(b, XmNactivateCallback, CollabCommand, const_cast<char*>(command));
    }
    // A single-selection list of `rows` rows under `above`, as wide as the window.
    auto list = [](const char* name, int rows, Widget above) {
      Arg a[2];
      XtSetArg(a[0], XmNvisibleItemCount, rows);
      XtSetArg(a[1], XmNselectionPolicy, XmSINGLE_SELECT);
      Widget l = XmCreateScrolledList(g_gui->collab, const_cast<char*>(name), a, 2);
      XtVaSetValues(XtParent(l), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, above, XmNleftAttachment, XmATTACH_FORM,
                    XmNrightAttachment, XmATTACH_FORM, nullptr);
      XtManageChild(l);
      return l;
    };
    g.people = list("participants", 5, buttons);
    XtAddCallback(g.people, XmNsingleSelectionCallback, ParticipantSelected, nullptr);
    // The leader edits the selected participant's permissions, or the session's default.
    Widget perm_row = XtVaCreateManagedWidget("permissions", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                              XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(g.people),
                                              XmNleftAttachment, XmATTACH_FORM, nullptr);
    for (int i = 0; i < 4; ++i) g.perm[i] = XtVaCreateManagedWidget(kPermissions[i], xmToggleButtonWidgetClass, perm_row, nullptr);
    Widget set = XtVaCreateManagedWidget("Set for selected", xmPushButtonWidgetClass, perm_row, nullptr);
    XtAddCallback(set, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { SetPermissions(false); }, nullptr);
    Widget as_default = XtVaCreateManagedWidget("Set as default", xmPushButtonWidgetClass, perm_row, nullptr);
    XtAddCallback(as_default, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { SetPermissions(true); }, nullptr);
    // Invite from the kernel's directory.
    Widget invite_row = XtVaCreateManagedWidget("inviterow", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                                XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, perm_row,
                                                XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Kernel directory:", xmLabelWidgetClass, invite_row, nullptr);
    Widget invite = XtVaCreateManagedWidget("Invite", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(invite, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { InviteSelected(); }, nullptr);
    Widget refresh = XtVaCreateManagedWidget("Refresh directory", xmPushButtonWidgetClass, invite_row, nullptr);
    XtAddCallback(refresh, XmNactivateCallback, [](Widget, XtPointer, XtPointer) { RefreshDirectory(); }, nullptr);
    g.directory = list("directory", 3, invite_row);
    // Per-attribute shared/private toggles of the view.
    Widget privacy_row = XtVaCreateManagedWidget("privacy", xmRowColumnWidgetClass, g.collab, XmNorientation, XmHORIZONTAL,
                                                 XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, XtParent(g.directory),
                                                 XmNleftAttachment, XmATTACH_FORM, nullptr);
    XtVaCreateManagedWidget("Private:", xmLabelWidgetClass, privacy_row, nullptr);
    for (size_t i = 0; i < PrivacyGroups().size(); ++i) {
      g.privacy[i] = XtVaCreateManagedWidget(PrivacyGroups()[i].first, xmToggleButtonWidgetClass, privacy_row, nullptr);
      XtAddCallback(g.privacy[i], XmNvalueChangedCallback, PrivacyChanged, reinterpret_cast<XtPointer>(static_cast<intptr_t>(i)));
    }
    g.talk = XtVaCreateManagedWidget("talk", xmTextFieldWidgetClass, g.collab, XmNbottomAttachment, XmATTACH_FORM,
                                     XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtAddCallback(g.talk, XmNactivateCallback, TalkActivate, nullptr);
    Arg ta[3];
    XtSetArg(ta[0], XmNeditMode, XmMULTI_LINE_EDIT);
    XtSetArg(ta[1], XmNeditable, False);
    XtSetArg(ta[2], XmNrows, 8);
    g.chat = XmCreateScrolledText(g.collab, const_cast<char*>("chat"), ta, 3);
    XtVaSetValues(XtParent(g.chat), XmNtopAttachment, XmATTACH_WIDGET, XmNtopWidget, privacy_row,
                  XmNbottomAttachment, XmATTACH_WIDGET, XmNbottomWidget, g.talk, XmNleftAttachment, XmATTACH_FORM,
                  XmNrightAttachment, XmATTACH_FORM, nullptr);
    XtManageChild(g.chat);
  }
  XtManageChild(g.collab);
  RefreshPeople();
  LoadPrivacy();
  if (!g.interp->kernel().empty()) RefreshDirectory();
}

// An invitation or an admittance request: a question with two answers, each a command.
void Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
         const std::string& no_label, const std::string& no) {
  Gui& g = *g_gui;
  Widget d = XmCreateQuestionDialog(g.top, const_cast<char*>("question"), nullptr, 0);
  XmString msg = XmStringCreateLocalized(const_cast<char*>(question.c_str()));
  XmString ok = XmStringCreateLocalized(const_cast<char*>(yes_label.c_str()));
  XmString cancel = XmStringCreateLocalized(const_cast<char*>(no_label.c_str()));
  XtVaSetValues(d, XmNmessageString, msg, XmNokLabelString, ok, XmNcancelLabelString, cancel, nullptr);
  XmStringFree(msg), XmStringFree(ok), XmStringFree(cancel);
  XtUnmanageChild(XmMessageBoxGetChild(d, XmDIALOG_HELP_BUTTON));
  // The commands live as long as the dialog (destroyed after the answer).
  auto* answers = new std::pair<std::string, std::string>(yes, no);
  XtAddCallback(d, XmNokCallback, [](Widget w, XtPointer p, XtPointer) {
    Command(static_cast<std::pair<std::string, std::string>*>(p)->first);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNcancelCallback, [](Widget w, XtPointer p, XtPointer) {
    Command(static_cast<std::pair<std::string, std::string>*>(p)->second);
    XtDestroyWidget(w);
  }, answers);
  XtAddCallback(d, XmNdestroyCallback, [](Widget, XtPointer p, XtPointer) {
    delete static_cast<std::pair<std::string, std::string>*>(p);
  }, answers);
  XtManageChild(d);
}

// What the X server shows in (0, 0, w, h) of a surface, as a PNG; the result line.
std::string SaveCapture(xs::Surface* surface, int w, int h, const std::string& path) {
  auto shot = surface->Capture(0, 0, w, h);
  if (!shot.ok()) return "error: " + shot.status().message();
  Status st = xs::WritePng(shot.value(), path, false);
  return st.ok() ? "ok wrote " + path : "error: " + st.message();
}

// Runs one command line as the ASCII interface would, and shows its result.
std::string Command(const std::string& line) {
  Gui& g = *g_gui;
  std::istringstream in(line);
  std::string cmd, name;
  in >> cmd >> name;
  if (cmd == "window") {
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
  if (cmd == "panel") {
    if (name.empty()) return "error: usage: panel NAME (a view shown in its own panel)";
    return AddPanel(name);
  }
  if (cmd == "slider") {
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
  if (cmd == "directory") {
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
  if (cmd == "collab") {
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
  if (cmd == "answer") {
    // answer yes|no: what the last invitation's or admittance request's dialog buttons do.
    if (name != "yes" && name != "no") return "error: usage: answer yes|no";
    if (g.pending.first.empty()) return "error: answer: no invitation or request to answer";
    const std::string line = name == "yes" ? g.pending.first : g.pending.second;
    g.pending = {};
    return Command(line);
  }
  if (cmd == "privacy") {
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
  if (cmd == "render-dialog") {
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
  if (cmd == "recent") {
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
  if (cmd == "tfcolor") {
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
  if (cmd == "drag") {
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
    return "ok drag azimuth=" + g.engine.Value(v, "azimuth", "0") + " elevation=" + g.engine.Value(v, "elevation", "0") +
           " zoom=" + g.engine.Value(v, "zoom", "1") + " pan=" + g.engine.Value(v, "pan", "0,0");
  }
  if (cmd == "type") {
    // type LINE: LINE typed into the command field and Return pressed (the field's own path).
    return RunTyped(line.size() > 5 ? line.substr(5) : "");
  }
  if (cmd == "resize") {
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
  if (cmd == "choose") {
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
  if (cmd == "progress") {
    // What the progress bar last showed: the render in flight, or the last one finished.
    if (g.progress_total == 0) return "ok progress none";
    return "ok progress " + std::to_string(g.progress_done) + "/" + std::to_string(g.progress_total) + " " + g.progress_unit;
  }
  if (cmd == "overlay") {
    if (name != "on" && name != "off") return "error: usage: overlay on|off";
    g.overlay = name == "on";
    Present();
    return g.overlay ? (g.engine.last_cells().empty() ? "ok overlay on (no distributed render yet: render-on servers ...)"
                                                       : "ok overlay on: " + std::to_string(g.engine.last_cells().size()) + " cells")
                     : "ok overlay off";
  }
  if (cmd == "render-on") {
    const std::string r = g.interp->Execute(line);
    if (r.rfind("ok", 0) == 0) {
      g.render_where = line.substr(line.find(' ') + 1);
      if (g.render.shell) LoadRenderDialog();
      Redraw(false);
    }
    SetStatus(line + "  ->  " + r);
    return r;
  }
  if (cmd == "wait") {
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
  if (cmd == "screenshot") {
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

// Script lines run one per turn of the event loop, so that the window is mapped and drawn first.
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
    g.drag_azimuth = std::atof(g.engine.Value(v, "azimuth", "0").c_str());
    g.drag_elevation = std::atof(g.engine.Value(v, "elevation", "0").c_str());
    g.drag_zoom = std::atof(g.engine.Value(v, "zoom", "1").c_str());
    g.drag_pan_x = g.drag_pan_y = 0;
    std::sscanf(g.engine.Value(v, "pan", "0,0").c_str(), "%lf,%lf", &g.drag_pan_x, &g.drag_pan_y);
    g.drag_mm = 0;
    if (g.drag == Gui::Drag::kPan) {
      auto s = g.engine.ViewSettings(g.view, g.pw, g.ph);
      auto vol = g.engine.VolumeOf(g.view);
      if (s.ok() && vol.ok()) g.drag_mm = PanPerPixel(s->camera, vol.value()->dims, vol.value()->spacing, g.ph);
    }
  } else if (ev->type == ButtonPress && (ev->xbutton.button == Button4 || ev->xbutton.button == Button5)) {
    const double zoom = std::atof(g.engine.Value(v, "zoom", "1").c_str()) * (ev->xbutton.button == Button4 ? 1.1 : 1 / 1.1);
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

}  // namespace

int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path, const std::string& position,
           const std::string& kernel, const std::string& secret, xdr::Client* kernel_link) {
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
