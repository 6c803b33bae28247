// poly/gui/main_window.h — the GUI's main window: menu bar, the view panel (mouse rotation, pan
// and zoom with a quarter-size preview while dragging; the others' telepointers and camera
// glyphs over the render), the transfer-function editor's place, the progress bar, the command
// field with its history, the status line; File > Open, Save, Open recent; and the further view
// panels (View > Second view, `panel NAME`). Owns those widgets and their state; the App owns it.
// Xt event-loop thread only. Errors go to the status line; the calls for commands return the
// result line ("ok ..." or "error: ...").
#ifndef SHASTRA_POLY_GUI_MAIN_WINDOW_H_
#define SHASTRA_POLY_GUI_MAIN_WINDOW_H_

#include "poly/gui/widgets.h"

#include <chrono>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "xs/xs.h"

namespace shastra::poly::gui {

// The recent files ($XDG_CONFIG_HOME/shastra/recent), newest first.
std::vector<std::string> ReadRecent();
// A volume name from a path: the file name up to its first dot, letters, digits, - and _ only.
std::string VolumeName(const std::string& path);
// What the X server shows in (0, 0, w, h) of a surface, as a PNG; the result line.
std::string SaveCapture(xs::Surface* surface, int w, int h, const std::string& path);

class MainWindow {
 public:
  explicit MainWindow(App* app) : app_(*app) {}
  ~MainWindow();
  // Builds the window in the App's top shell (the TF editor's area through app.tf()).
  void Create();

  void SetStatus(const std::string& text);
  // The clean render, then the others' telepointers and camera glyphs over it.
  void Present();
  // Renders the panel's view at its size, or a quarter of it (scaled up) while dragging.
  void Redraw(bool preview);
  void DrawPanels();  // the further panels
  // The main panel and the further panels: those of the main panel's size whose views differ
  // from its view only in cutaways (Figure 2: shared camera and data, cutaways of one's own)
  // in one pass (Engine::RenderViews), the others one by one. `main_changed` false: the main
  // panel is drawn again only when it shares a pass with a panel.
  void RedrawAll(bool main_changed = true);
  bool has_surface() const { return surface_ != nullptr; }
  int panel_height() const { return ph_; }
  bool ready() const;  // on screen, with its surface: a script may start
  // The other participants: a telepointer, a viewing position, gone.
  void SetPointer(const std::string& user, int x, int y);
  void SetViewpos(const std::string& user, double azimuth, double elevation);
  void Forget(const std::string& user);
  // The bar at the TF editor's width now.
  void DrawProgress();
  // The engine's report while it renders: the bar and the status line, at most ten times a
  // second (and always the last one).
  void RenderProgress(int64_t done, int64_t total);
  // Draws the cells of distributed renders over the panel (Figure 3) or not.
  void SetOverlay(bool on);
  void RememberRecent(const std::string& path);

  // For the GUI's commands (gui/commands.cc), each giving the result line.
  std::string AddPanel(const std::string& name);                    // panel NAME
  bool ShowsPanel(const std::string& view) const;                   // a further panel shows `view`
  std::string RunTyped(const std::string& line);                    // type LINE
  std::string Drag(const int xy[4], int button, bool shift);        // drag
  std::string Resize(int w, int h, const std::string& panel_view);  // resize ("": the main window)
  std::string Progress() const;                                     // progress
  std::string CaptureMain(const std::string& path);                 // screenshot FILE
  std::string CapturePanel(const std::string& view, const std::string& path);
  void ShowHelp();  // window help

 private:
  struct MenuItem {
    const char* label;
    XtCallbackProc proc;
    const char* line;  // MenuCommand's command ('@': the panel's view)
  };
  // A further view panel in its own window.
  struct ViewPanel {
    MainWindow* owner;
    std::string view;
    Widget dialog = nullptr, area = nullptr;
    std::unique_ptr<xs::Surface> surface;
  };
  // The File dialog of one command (save-state, screenshot, ...).
  struct FilePurpose {
    MainWindow* owner;
    std::string command, suffix;
    Widget dialog = nullptr;
  };
  struct Remote {
    bool has_pointer = false, has_view = false;
    int x = 0, y = 0;
    double azimuth = 0, elevation = 0;
  };
  enum class DragMode { kNone, kRotate, kPan, kZoom };

  Widget Menu(Widget bar, const char* title, const std::vector<MenuItem>& items);
  void BuildMenus(Widget bar);
  void BuildForm(Widget form);
  Result<xs::Canvas> RenderPanel(const std::string& view, int width, int height, int f);
  void DrawPanel(ViewPanel* p);
  void RebuildRecentMenu();
  void AskFile(const std::string& title, const std::string& command, const std::string& suffix,
               const std::string& proposed);
  void StartDrag(XEvent* ev);
  void FollowDrag(XEvent* ev);
  void Input(XEvent* ev);
  static void OnInput(Widget, XtPointer self, XtPointer call);
  static void OnExpose(Widget, XtPointer self, XtPointer);
  static void PanelResized(Widget w, XtPointer self, XtPointer);
  static void ProgressExpose(Widget, XtPointer self, XtPointer);
  static void PanelExpose(Widget, XtPointer panel, XtPointer);
  static void CommandTyped(Widget w, XtPointer self, XtPointer);
  static void HistoryAction(Widget w, XEvent*, String* params, Cardinal* n);
  static void MenuCommand(Widget w, XtPointer self, XtPointer);
  static void FileChosen(Widget w, XtPointer purpose, XtPointer call);
  static void OpenChosen(Widget w, XtPointer self, XtPointer call);

  App& app_;
  Widget panel_ = nullptr, status_ = nullptr, command_ = nullptr, file_dialog_ = nullptr, recent_menu_ = nullptr;
  Widget progress_area_ = nullptr, about_ = nullptr;
  std::unique_ptr<xs::Surface> surface_, progress_surface_;
  xs::Canvas shown_;  // what the panel shows (re-presented on expose)
  int scale_ = 1;     // panel pixels per rendered pixel (4 while dragging)
  int pw_ = kPanel, ph_ = kPanel;  // the view panel's size now
  bool overlay_ = false;
  bool dragged_ = false;  // the panel was dragged once: the status line stops saying how
  // A mouse drag on the view panel and the camera it started from.
  DragMode drag_ = DragMode::kNone;
  int drag_x_ = 0, drag_y_ = 0;
  double drag_azimuth_ = 0, drag_elevation_ = 0, drag_zoom_ = 1, drag_pan_x_ = 0, drag_pan_y_ = 0;
  double drag_mm_ = 0;  // millimetres per pixel of a pan
  bool drag_flip_ = false;  // the view's image is shown mirrored: horizontal moves go the other way
  std::map<std::string, Remote> remotes_;
  std::chrono::steady_clock::time_point last_pointer_{}, last_progress_{};
  // The last progress report (the `progress` command).
  int64_t progress_done_ = 0, progress_total_ = 0;
  std::string progress_unit_;
  std::string progress_detail_;  // blocks sent, of a distributed render with the block cache
  std::vector<std::string> history_;  // the command field's lines, oldest first
  size_t history_at_ = 0;             // Up/Down position in it (history_.size(): a new line)
  std::vector<std::unique_ptr<ViewPanel>> panels_;
  std::string last_pass_;  // "2 views in one pass: 71% of samples shared", RedrawAll's last, for `progress`
  std::map<std::string, std::unique_ptr<FilePurpose>> file_dialogs_;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_MAIN_WINDOW_H_
