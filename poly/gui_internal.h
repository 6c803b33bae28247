// poly/gui_internal.h — what the files of POLY's Motif GUI (poly/gui*.cc) share: the one
// window's state (Gui, reached through g_gui from Xt callbacks) and the functions one file calls
// in another. Internal to poly/; the GUI's entry point is poly/gui.h. Everything runs on the Xt
// event-loop thread.
#ifndef SHASTRA_POLY_GUI_INTERNAL_H_
#define SHASTRA_POLY_GUI_INTERNAL_H_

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
#include "poly/commands.h"
#include "poly/engine.h"
#include "poly/gui.h"
#include "renderd/client.h"
#include "volume/volume.h"
#include "xs/xs.h"

namespace shastra::poly::gui {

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

extern Gui* g_gui;  // Xt callbacks carry client data, but menu callbacks share this one window

// gui.cc: the main window.
void SetStatus(const std::string& text);
void Present();
void Redraw(bool preview);  // preview: the quarter-size render of a drag
void Notices(const std::vector<std::string>& notices);
void WatchSession();
std::string RunTyped(const std::string& line);
std::vector<std::string> ReadRecent();
void RememberRecent(const std::string& path);
std::string VolumeName(const std::string& path);
void AreaSize(Widget w, int* width, int* height);
void DrawPanels();
std::string AddPanel(const std::string& name);
std::string SaveCapture(xs::Surface* surface, int w, int h, const std::string& path);

// gui_commands.cc: a script's or the command field's line, the GUI's own commands first.
std::string Command(const std::string& line);

// gui_tf.cc: the transfer-function editor and the point-colour dialog.
void LoadTfPoints();
void DrawTf();
void CommitTf();
void TfExpose(Widget, XtPointer, XtPointer);
void TfInput(Widget, XtPointer, XtPointer call);
void ShowColourDialog(bool open);

// gui_controls.cc: the Controls window and the Render > Options dialog.
void CutawayChanged(Widget, XtPointer, XtPointer);
void WindowChanged(Widget, XtPointer, XtPointer);
void SliceChanged(Widget, XtPointer, XtPointer);
void IsoChanged(Widget, XtPointer, XtPointer);
void PlaceBeside(Widget dialog, int dy);
void ShowControls();
void LoadRenderDialog();
std::string ApplyRenderDialog();
void ShowRenderDialog();

// gui_collab.cc: the collaboration window.
extern const char* const kPermissions[4];  // access, browse, modify, copy
bool HasPermission(const std::string& list, const std::string& permission);
std::string ListRow(Widget list, int i);
void ChatLine(const std::string& line);
void RefreshPeople();
std::string RefreshDirectory();
std::string InviteSelected();
const std::vector<std::pair<const char*, std::vector<const char*>>>& PrivacyGroups();
std::string SetPermissions(bool as_default);
std::string SessionButton(const std::string& verb);
void Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
         const std::string& no_label, const std::string& no);
void ShowCollab();

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_INTERNAL_H_
