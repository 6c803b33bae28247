// poly/gui/main_window.cc — the main window (poly/gui/main_window.h): menus, the view panel and
// its mouse, the others' glyphs, the progress bar, the command field, recent files, further panels.
#include "poly/gui/main_window.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>

#include "base/files.h"
#include "base/parallel.h"
#include "poly/gui/app.h"
#include "poly/gui/collaboration.h"
#include "poly/gui/colour_dialog.h"
#include "poly/gui/controls.h"
#include "poly/gui/render_options.h"
#include "poly/gui/tf_editor.h"
#include "poly/gui/time_bar.h"
#include "renderd/client.h"
#include "volume/view_spec.h"

namespace shastra::poly::gui {

namespace {

// One colour per participant, from the name.
void ColourOf(const std::string& user, uint8_t rgb[3]) {
  static const uint8_t k[][3] = {{255, 80, 80}, {80, 220, 80}, {90, 150, 255}, {255, 210, 60}, {230, 90, 230}, {60, 220, 220}};
  std::copy_n(k[std::hash<std::string>()(user) % 6], 3, rgb);
}

constexpr size_t kRecentMax = 10;
constexpr int kProgressHeight = 6;

// $XDG_CONFIG_HOME/shastra/recent (~/.config/shastra/recent): one absolute path a line, newest first.
std::string RecentFile() {
  const char* xdg = std::getenv("XDG_CONFIG_HOME");
  const char* home = std::getenv("HOME");
  const std::string base = xdg && *xdg ? xdg : home && *home ? std::string(home) + "/.config" : "";
  return base.empty() ? "" : base + "/shastra/recent";
}

}  // namespace

std::vector<std::string> ReadRecent() {
  std::vector<std::string> out;
  std::ifstream in(RecentFile());
  for (std::string line; std::getline(in, line) && out.size() < kRecentMax;) {
    if (!line.empty()) out.push_back(line);
  }
  return out;
}

std::string VolumeName(const std::string& path) {
  std::string name = path.substr(path.find_last_of('/') + 1);
  name = name.substr(0, name.find('.'));
  for (char& c : name) {
    if (!std::isalnum(static_cast<unsigned char>(c)) && c != '-' && c != '_') c = '_';
  }
  return name.empty() ? "volume" : name;
}

std::string SaveCapture(xs::Surface* surface, int w, int h, const std::string& path) {
  auto shot = surface->Capture(0, 0, w, h);
  if (!shot.ok()) return "error: " + shot.status().message();
  Status st = xs::WritePng(shot.value(), path, false);
  return st.ok() ? "ok wrote " + path : "error: " + st.message();
}

MainWindow::~MainWindow() = default;

bool MainWindow::ready() const { return surface_ && XtIsRealized(panel_); }

void MainWindow::SetStatus(const std::string& text) {
  // Until the view is first dragged, the status line also says what the mouse does.
  const std::string shown = dragged_ ? text : "[drag: turn | shift-drag: pan | wheel: zoom]  " + text;
  XmString s = XmStringCreateLocalized(const_cast<char*>(shown.c_str()));
  XtVaSetValues(status_, XmNlabelString, s, nullptr);
  XmStringFree(s);
}

void MainWindow::SetPointer(const std::string& user, int x, int y) {
  auto& r = remotes_[user];
  r.x = x, r.y = y;
  r.has_pointer = true;
}

void MainWindow::SetViewpos(const std::string& user, double azimuth, double elevation) {
  auto& r = remotes_[user];
  r.azimuth = azimuth, r.elevation = elevation;
  r.has_view = true;
}

void MainWindow::Forget(const std::string& user) { remotes_.erase(user); }

void MainWindow::SetOverlay(bool on) {
  overlay_ = on;
  Present();
}

void MainWindow::Present() {
  if (!surface_ || shown_.width == 0) return;
  Engine& engine = app_.engine();
  const std::string& view = app_.view();
  xs::Canvas c = shown_;
  // Our camera and the volume's geometry, for placing the others' viewing positions (only when
  // one is drawn: telepointers alone recompose many times a second).
  std::unique_ptr<ViewGeometry> mine;
  std::shared_ptr<const Volume> volume;
  double zoom = 1;
  bool mine_flipped = false;  // our image is shown flipped left to right (a left-handed grid)
  if (std::any_of(remotes_.begin(), remotes_.end(), [](const auto& r) { return r.second.has_view; })) {
    auto s = engine.ViewSettings(view, pw_, ph_);
    auto vol = engine.VolumeOf(view);
    if (s.ok() && vol.ok()) {
      volume = vol.value();
      mine = std::make_unique<ViewGeometry>(volume->dims, volume->spacing, s->camera, pw_, ph_);
      zoom = s->camera.zoom;
      mine_flipped = s->camera.mirrored;
    }
  }
  struct Label {
    int x, y;
    std::string text;
    uint8_t rgb[3];
  };
  std::vector<Label> labels;
  for (const auto& [user, r] : remotes_) {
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
      double cu = pw_ / 2.0, cv = ph_ / 2.0;
      mine->Project({0, 0, 0}, &cu, &cv);
      const double orbit = 0.42 * std::min(pw_, ph_) * zoom;
      double ox = cu + orbit * Dot(back, mine->right());
      if (mine_flipped) ox = pw_ - ox, cu = pw_ - cu;  // where the flipped image shows it
      const int cx = std::clamp(static_cast<int>(std::lround(ox)), 12, pw_ - 12);
      const int cy = std::clamp(static_cast<int>(std::lround(cv - orbit * Dot(back, mine->up()))), 12, ph_ - 12);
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
  if (overlay_) DrawCellOverlay(&c, engine.last_cells(), engine.last_cell_servers(), scale_);
  surface_->Present(c);
  for (const auto& l : labels) surface_->DrawText(l.x, l.y, l.text, l.rgb);
}

// View `view` on a width x height canvas, rendered with one ray per f x f pixels (f = 1: every
// pixel its own ray, the ray caster's image itself).
Result<xs::Canvas> MainWindow::RenderPanel(const std::string& view, int width, int height, int f) {
  const int rw = (width + f - 1) / f, rh = (height + f - 1) / f;
  auto img = app_.engine().Render(view, rw, rh, HardwareThreads());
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

void MainWindow::Redraw(bool preview) {
  if (app_.view().empty() || !surface_) return;
  const int f = preview ? 4 : 1;
  auto c = RenderPanel(app_.view(), pw_, ph_, f);
  if (!c.ok()) {
    SetStatus("error: " + c.status().message());
    return;
  }
  shown_ = std::move(c.value());
  scale_ = f;
  Present();
  app_.time().Update();  // the step shown, of how many
  if (!preview) app_.controls().Sync();  // its sliders in this volume's millimetres and values
}

// ---- The command field ---------------------------------------------------------------------------

// A line entered in the command field: run as a script line would be (its result goes to the
// status line) and kept in the history; the result.
std::string MainWindow::RunTyped(const std::string& line) {
  if (line.find_first_not_of(" \t") == std::string::npos) return "ok";
  if (history_.empty() || history_.back() != line) history_.push_back(line);
  history_at_ = history_.size();
  XmTextFieldSetString(command_, const_cast<char*>(""));
  const std::string result = app_.Command(line);
  if (line == "quit") XtAppSetExitFlag(app_.context());
  return result;
}

void MainWindow::CommandTyped(Widget w, XtPointer self, XtPointer) {
  char* text = XmTextFieldGetString(w);
  const std::string line = text ? text : "";
  if (text) XtFree(text);
  static_cast<MainWindow*>(self)->RunTyped(line);
}

// Up and Down in the command field walk its history. An Xt action gets no client data: the
// field carries its window in XmNuserData.
void MainWindow::HistoryAction(Widget w, XEvent*, String* params, Cardinal* n) {
  auto* self = static_cast<MainWindow*>(UserData(w));
  if (!self || !n || *n != 1 || self->history_.empty()) return;
  const bool up = std::string(params[0]) == "up";
  if (up && self->history_at_ > 0) --self->history_at_;
  if (!up && self->history_at_ < self->history_.size()) ++self->history_at_;
  const std::string text = self->history_at_ < self->history_.size() ? self->history_[self->history_at_] : "";
  XmTextFieldSetString(w, const_cast<char*>(text.c_str()));
  XmTextFieldSetInsertionPosition(w, static_cast<XmTextPosition>(text.size()));
}

// ---- Recent files ------------------------------------------------------------------------------

// `path` (as loaded) goes to the top of the list; the file is replaced whole (write, rename), so
// two POLYs never leave half a list. A list that cannot be written only costs the menu.
void MainWindow::RememberRecent(const std::string& path) {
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

void MainWindow::RebuildRecentMenu() {
  if (!recent_menu_) return;
  WidgetList children = nullptr;
  Cardinal n = 0;
  XtVaGetValues(recent_menu_, XmNchildren, &children, XmNnumChildren, &n, nullptr);
  std::vector<Widget> old(children, children + n);
  for (Widget w : old) XtDestroyWidget(w);
  const auto list = ReadRecent();
  if (list.empty()) {
    Widget none = XtVaCreateManagedWidget("(none yet)", xmPushButtonWidgetClass, recent_menu_, nullptr);
    XtSetSensitive(none, False);
  }
  for (size_t i = 0; i < list.size(); ++i) {
    XmString label = XmStringCreateLocalized(const_cast<char*>(list[i].c_str()));
    Widget b = XtVaCreateManagedWidget("recent", xmPushButtonWidgetClass, recent_menu_, XmNlabelString, label, XmNuserData,
                                       reinterpret_cast<XtPointer>(static_cast<intptr_t>(i + 1)), nullptr);
    XmStringFree(label);
    XtAddCallback(b, XmNactivateCallback, [](Widget w, XtPointer self, XtPointer) {
      static_cast<MainWindow*>(self)->app_.Command("recent " + std::to_string(reinterpret_cast<intptr_t>(UserData(w))));
    }, this);
  }
}

// ---- The progress bar --------------------------------------------------------------------------

// The bar filled to done/total in blue while a render is in flight, whole in grey once it is done,
// and empty before the first render.
void MainWindow::DrawProgress() {
  if (!progress_surface_) return;
  const int w = app_.tf().width();
  xs::Canvas c(w, kProgressHeight);
  const uint8_t track[3] = {60, 60, 70}, fill[3] = {80, 140, 230}, finished[3] = {120, 130, 140};
  xs::FillRect(&c, 0, 0, w, kProgressHeight, track);
  if (progress_total_ > 0) {
    const int64_t shown = std::min(progress_done_, progress_total_);
    xs::FillRect(&c, 0, 0, static_cast<int>(w * shown / progress_total_), kProgressHeight,
                 shown < progress_total_ ? fill : finished);
  }
  progress_surface_->Present(c);
}

void MainWindow::ProgressExpose(Widget, XtPointer data, XtPointer) {
  auto* self = static_cast<MainWindow*>(data);
  if (!self->progress_surface_) {
    auto s = xs::Surface::Attach(XtDisplay(self->progress_area_), XtWindow(self->progress_area_));
    if (!s.ok()) return;
    self->progress_surface_ = std::move(s.value());
  }
  self->DrawProgress();
}

void MainWindow::RenderProgress(int64_t done, int64_t total) {
  progress_done_ = done, progress_total_ = total;
  progress_detail_ = app_.engine().progress_detail();
  const size_t n = app_.engine().servers().size();
  progress_unit_ = n == 0 ? "tiles" : "cells on " + std::to_string(n) + (n == 1 ? " server" : " servers");
  const auto now = std::chrono::steady_clock::now();
  if (done < total && now - last_progress_ < std::chrono::milliseconds(100)) return;
  last_progress_ = now;
  DrawProgress();
  if (done >= total) return;
  SetStatus("rendering: " + std::to_string(done) + "/" + std::to_string(total) + " " + progress_unit_ +
            (progress_detail_.empty() ? "" : ", " + progress_detail_));
  XmUpdateDisplay(status_);
}

std::string MainWindow::Progress() const {
  if (progress_total_ == 0) return "ok progress none";
  return "ok progress " + std::to_string(progress_done_) + "/" + std::to_string(progress_total_) + " " + progress_unit_ +
         (progress_detail_.empty() ? "" : "; " + progress_detail_) + (last_pass_.empty() ? "" : "; " + last_pass_);
}

// ---- More view panels --------------------------------------------------------------------------

void MainWindow::DrawPanel(ViewPanel* p) {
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

void MainWindow::DrawPanels() {
  for (auto& p : panels_) DrawPanel(p.get());
}

void MainWindow::RedrawAll(bool main_changed) {
  std::vector<std::string> names;
  std::vector<ViewPanel*> together;
  if (!app_.view().empty() && surface_) {
    names.push_back(app_.view());
    for (auto& p : panels_) {
      int w = 0, h = 0;
      AreaSize(p->area, &w, &h);
      if (w == pw_ && h == ph_ && XtIsRealized(p->area) && p->view != app_.view()) {
        names.push_back(p->view);
        together.push_back(p.get());
      }
    }
  }
  if (names.size() < 2) {
    if (main_changed) Redraw(false);
    DrawPanels();
    return;
  }
  SharedSamples shared;
  auto imgs = app_.engine().RenderViews(names, pw_, ph_, HardwareThreads(), &shared);
  if (!imgs.ok()) {  // one by one: each panel then says what is wrong with its own view
    Redraw(false);
    DrawPanels();
    return;
  }
  auto canvas = [&](const RenderedImage& img) {
    xs::Canvas c(pw_, ph_);
    const size_t channels = img.rgba.size() / (static_cast<size_t>(pw_) * ph_);
    for (int y = 0; y < ph_; ++y)
      for (int x = 0; x < pw_; ++x) {
        const uint8_t* src = &img.rgba[(static_cast<size_t>(y) * pw_ + x) * channels];
        uint8_t* dst = c.pixel(x, y);
        dst[0] = src[0], dst[1] = src[1], dst[2] = src[2], dst[3] = 255;
      }
    return c;
  };
  shown_ = canvas(imgs.value()[0]);
  scale_ = 1;
  Present();
  for (size_t i = 0; i < together.size(); ++i) {
    ViewPanel* p = together[i];
    if (!p->surface) {
      auto sf = xs::Surface::Attach(XtDisplay(p->area), XtWindow(p->area));
      if (!sf.ok()) continue;
      p->surface = std::move(sf.value());
    }
    p->surface->Present(canvas(imgs.value()[i + 1]));
  }
  for (auto& p : panels_) {
    if (std::find(together.begin(), together.end(), p.get()) == together.end()) DrawPanel(p.get());
  }
  char text[96];
  std::snprintf(text, sizeof text, "%zu views in one pass: %.0f%% of samples shared", names.size(),
                100.0 * shared.SharedFraction());
  last_pass_ = text;
}

void MainWindow::PanelExpose(Widget, XtPointer data, XtPointer) {
  auto* p = static_cast<ViewPanel*>(data);
  p->owner->DrawPanel(p);
}

bool MainWindow::ShowsPanel(const std::string& view) const {
  return std::any_of(panels_.begin(), panels_.end(), [&](const auto& p) { return p->view == view; });
}

// A second (third, ...) panel showing view `name`, created as a view of the main panel's volume
// when it does not exist yet.
std::string MainWindow::AddPanel(const std::string& name) {
  if (app_.view().empty()) return "error: open a volume first";
  const auto& objects = app_.engine().state().objects;
  if (objects.count("view/" + name) == 0 && objects.count("volume/" + name) == 0) {
    const std::string r = app_.interp().Execute("view " + name + " of " + app_.view());
    if (r.rfind("ok", 0) != 0) return r;
  }
  auto p = std::make_unique<ViewPanel>();
  p->owner = this;
  p->view = name;
  p->dialog = XmCreateFormDialog(app_.top(), const_cast<char*>(("panel-" + name).c_str()), nullptr, 0);
  XtVaSetValues(p->dialog, XmNautoUnmanage, False, nullptr);
  XmString title = XmStringCreateLocalized(const_cast<char*>(("view " + name).c_str()));
  XtVaSetValues(p->dialog, XmNdialogTitle, title, nullptr);
  XmStringFree(title);
  app_.PlaceBeside(p->dialog, 0);
  p->area = XtVaCreateManagedWidget("panel", xmDrawingAreaWidgetClass, p->dialog, XmNwidth, kPanel, XmNheight, kPanel,
                                    XmNresizePolicy, XmNONE, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                    XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, XmNbottomAttachment, XmATTACH_FORM,
                                    nullptr);
  XtAddCallback(p->area, XmNexposeCallback, PanelExpose, p.get());
  XtAddCallback(p->area, XmNresizeCallback, PanelExpose, p.get());  // its window's border moved
  XtManageChild(p->dialog);
  XmUpdateDisplay(p->dialog);
  ViewPanel* raw = p.get();
  panels_.push_back(std::move(p));
  DrawPanel(raw);
  return "ok panel " + name;
}

// ---- The view panel ----------------------------------------------------------------------------

// The window was resized: the panel renders at its new size.
void MainWindow::PanelResized(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<MainWindow*>(data);
  int pw = 0, ph = 0;
  AreaSize(w, &pw, &ph);
  if (pw == self->pw_ && ph == self->ph_) return;
  self->pw_ = pw, self->ph_ = ph;
  self->Redraw(false);
}

void MainWindow::OnExpose(Widget, XtPointer data, XtPointer) {
  auto* self = static_cast<MainWindow*>(data);
  if (!self->surface_) {
    auto s = xs::Surface::Attach(XtDisplay(self->panel_), XtWindow(self->panel_));
    if (!s.ok()) {
      self->SetStatus("error: " + s.status().message());
      return;
    }
    self->surface_ = std::move(s.value());
  }
  if (self->shown_.width > 0) self->Present();
}

void MainWindow::OnInput(Widget, XtPointer data, XtPointer call) {
  auto* cb = static_cast<XmDrawingAreaCallbackStruct*>(call);
  static_cast<MainWindow*>(data)->Input(cb->event);
}

// A button goes down: the drag it starts and the camera it starts from.
void MainWindow::StartDrag(XEvent* ev) {
  Engine& engine = app_.engine();
  const std::string v = "view/" + app_.view();
  const unsigned b = ev->xbutton.button;
  drag_ = b == Button3 ? DragMode::kZoom : b == Button2 || (ev->xbutton.state & ShiftMask) ? DragMode::kPan : DragMode::kRotate;
  drag_x_ = ev->xbutton.x, drag_y_ = ev->xbutton.y;
  drag_azimuth_ = std::atof(engine.Value(v, "azimuth", ViewDefault("azimuth")).c_str());
  drag_elevation_ = std::atof(engine.Value(v, "elevation", ViewDefault("elevation")).c_str());
  drag_zoom_ = std::atof(engine.Value(v, "zoom", ViewDefault("zoom")).c_str());
  drag_pan_x_ = drag_pan_y_ = 0;
  std::sscanf(engine.Value(v, "pan", "0,0").c_str(), "%lf,%lf", &drag_pan_x_, &drag_pan_y_);
  drag_mm_ = 0;
  auto s = engine.ViewSettings(app_.view(), pw_, ph_);
  // A left-handed grid's image is shown flipped left to right (the patient as seen): a drag to
  // the right turns and pans what is shown to the right, so the camera moves the other way.
  drag_flip_ = s.ok() && s->camera.mirrored;
  if (drag_ == DragMode::kPan) {
    auto vol = engine.VolumeOf(app_.view());
    if (s.ok() && vol.ok()) drag_mm_ = PanPerPixel(s->camera, vol.value()->dims, vol.value()->spacing, ph_);
  }
}

// The mouse moved (or let go) in a drag: the camera follows, a preview until the release.
void MainWindow::FollowDrag(XEvent* ev) {
  const int dx = ((ev->type == MotionNotify ? ev->xmotion.x : ev->xbutton.x) - drag_x_) * (drag_flip_ ? -1 : 1);
  const int dy = (ev->type == MotionNotify ? ev->xmotion.y : ev->xbutton.y) - drag_y_;
  std::vector<std::string> changes;
  char text[96];
  if (drag_ == DragMode::kRotate) {
    const double az = drag_azimuth_ + 0.5 * dx, el = std::clamp(drag_elevation_ + 0.5 * dy, -89.0, 89.0);
    changes = {"azimuth " + std::to_string(az), "elevation " + std::to_string(el)};
  } else if (drag_ == DragMode::kPan) {
    // The volume follows the mouse: the camera moves the other way.
    std::snprintf(text, sizeof text, "pan %.6g,%.6g", drag_pan_x_ - dx * drag_mm_, drag_pan_y_ + dy * drag_mm_);
    changes = {text};
  } else {
    std::snprintf(text, sizeof text, "zoom %.6g", std::clamp(drag_zoom_ * std::exp(-dy / 150.0), 0.01, 1000.0));
    changes = {text};
  }
  const bool done = ev->type == ButtonRelease;
  for (const std::string& change : changes) {
    const std::string r = app_.interp().Execute("view " + app_.view() + " " + change);
    if (r.rfind("error", 0) == 0) {
      SetStatus(r);  // e.g. refused by the session: say so, and stop
      drag_ = DragMode::kNone;
      return;
    }
  }
  Redraw(!done);
  if (done) {
    drag_ = DragMode::kNone;
    std::string said = "view " + app_.view();
    for (const auto& c : changes) said += " " + c;
    SetStatus(said);
  }
}

// The mouse on the view panel, as in ParaView and VisIt: drag rotates (azimuth with x, elevation
// with y); shift-drag or middle-drag pans; right-drag zooms (up: closer); the wheel zooms. While
// a button is down a quarter-size preview follows the mouse; the release renders in full.
void MainWindow::Input(XEvent* ev) {
  if (app_.view().empty() || !ev) return;
  if (ev->type == ButtonPress && ev->xbutton.button >= Button1 && ev->xbutton.button <= Button3) {
    dragged_ = true;
    StartDrag(ev);
  } else if (ev->type == ButtonPress && (ev->xbutton.button == Button4 || ev->xbutton.button == Button5)) {
    const double zoom = std::atof(app_.engine().Value("view/" + app_.view(), "zoom", ViewDefault("zoom")).c_str()) *
                        (ev->xbutton.button == Button4 ? 1.1 : 1 / 1.1);
    app_.Command("view " + app_.view() + " zoom " + std::to_string(std::clamp(zoom, 0.01, 1000.0)));
  } else if (ev->type == MotionNotify && drag_ == DragMode::kNone && app_.in_session()) {
    // The telepointer: at most one update every 30 ms from here; the manager coalesces further.
    const auto now = std::chrono::steady_clock::now();
    if (now - last_pointer_ > std::chrono::milliseconds(30)) {
      last_pointer_ = now;
      app_.interp().Execute("pointer " + std::to_string(ev->xmotion.x) + " " + std::to_string(ev->xmotion.y));
    }
  } else if ((ev->type == MotionNotify || ev->type == ButtonRelease) && drag_ != DragMode::kNone) {
    FollowDrag(ev);
  }
}

// drag X0 Y0 X1 Y1: a mouse drag sent through the X server to the panel's own bindings.
std::string MainWindow::Drag(const int xy[4], int button, bool shift) {
  Status st = xs::SendDrag(XtDisplay(panel_), XtWindow(panel_), xy[0], xy[1], xy[2], xy[3], button, shift, 8);
  if (!st.ok()) return "error: " + st.message();
  app_.Flush();
  Engine& engine = app_.engine();
  const std::string v = "view/" + app_.view();
  return "ok drag azimuth=" + engine.Value(v, "azimuth", ViewDefault("azimuth")) +
         " elevation=" + engine.Value(v, "elevation", ViewDefault("elevation")) +
         " zoom=" + engine.Value(v, "zoom", ViewDefault("zoom")) + " pan=" + engine.Value(v, "pan", "0,0");
}

// The main window (or the window of the panel showing view `panel_view`) made as big as a view
// panel of w x h pixels needs, as dragging its border does; the size the panel then has.
std::string MainWindow::Resize(int w, int h, const std::string& panel_view) {
  Widget shell = app_.top(), area = panel_;
  if (!panel_view.empty()) {
    auto p = std::find_if(panels_.begin(), panels_.end(), [&](const auto& q) { return q->view == panel_view; });
    if (p == panels_.end()) return "error: no panel shows view " + Quote(panel_view, 64);
    shell = XtParent((*p)->dialog), area = (*p)->area;
  }
  int pw = 0, ph = 0;
  AreaSize(area, &pw, &ph);
  Dimension tw = 0, th = 0;
  XtVaGetValues(shell, XmNwidth, &tw, XmNheight, &th, nullptr);
  XtVaSetValues(shell, XmNwidth, tw + (w - pw), XmNheight, th + (h - ph), nullptr);
  xs::Sync(XtDisplay(shell));
  app_.Flush();
  AreaSize(area, &pw, &ph);
  return "ok resize " + std::to_string(pw) + "x" + std::to_string(ph);
}

std::string MainWindow::CaptureMain(const std::string& path) {
  XmUpdateDisplay(panel_);
  return SaveCapture(surface_.get(), pw_, ph_, path);
}

std::string MainWindow::CapturePanel(const std::string& view, const std::string& path) {
  for (auto& p : panels_) {
    if (p->view != view || !p->surface) continue;
    XmUpdateDisplay(p->area);
    int w = kPanel, h = kPanel;
    AreaSize(p->area, &w, &h);
    return SaveCapture(p->surface.get(), w, h, path);
  }
  return "error: no panel shows view " + Quote(view, 64);
}

void MainWindow::ShowHelp() {
  if (!about_) {
    about_ = XmCreateInformationDialog(app_.top(), const_cast<char*>("help"), nullptr, 0);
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
    XtVaSetValues(about_, XmNmessageString, text, nullptr);
    XmStringFree(text);
    XtUnmanageChild(XmMessageBoxGetChild(about_, XmDIALOG_CANCEL_BUTTON));
    XtUnmanageChild(XmMessageBoxGetChild(about_, XmDIALOG_HELP_BUTTON));
    XtVaSetValues(XtParent(about_), XmNtitle, "POLY help", nullptr);
    app_.PlaceBeside(about_, 0);
  }
  XtManageChild(about_);
}

// ---- Menus and file dialogs --------------------------------------------------------------------

void MainWindow::OpenChosen(Widget w, XtPointer data, XtPointer call) {
  auto* cb = static_cast<XmFileSelectionBoxCallbackStruct*>(call);
  char* path = nullptr;
  if (XmStringGetLtoR(cb->value, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &path) && path) {
    static_cast<MainWindow*>(data)->app_.Command("load " + VolumeName(path) + " " + path);
    XtFree(path);
  }
  XtUnmanageChild(w);
}

void MainWindow::FileChosen(Widget w, XtPointer data, XtPointer call) {
  const auto* purpose = static_cast<FilePurpose*>(data);
  auto* cb = static_cast<XmFileSelectionBoxCallbackStruct*>(call);
  char* path = nullptr;
  if (!XmStringGetLtoR(cb->value, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &path) || !path) return;
  std::string file = path;
  XtFree(path);
  const std::string& sfx = purpose->suffix;
  if (!sfx.empty() && (file.size() < sfx.size() || file.compare(file.size() - sfx.size(), sfx.size(), sfx) != 0)) file += sfx;
  XtUnmanageChild(w);
  App& app = purpose->owner->app_;
  XmUpdateDisplay(app.top());  // the panel drawn again where the dialog was (Save image reads it back)
  app.Command(purpose->command + " " + file);
}

// A file dialog whose OK gives `command` FILE (FILE ending in `suffix`, which is added when it
// does not), proposing `proposed` in the directory the dialog shows. One dialog per command.
void MainWindow::AskFile(const std::string& title, const std::string& command, const std::string& suffix,
                         const std::string& proposed) {
  auto& entry = file_dialogs_[command];
  if (!entry) {
    entry = std::make_unique<FilePurpose>(FilePurpose{this, command, suffix, nullptr});
    entry->dialog = XmCreateFileSelectionDialog(app_.top(), const_cast<char*>("file"), nullptr, 0);
    XtVaSetValues(XtParent(entry->dialog), XmNtitle, title.c_str(), nullptr);
    XtUnmanageChild(XmFileSelectionBoxGetChild(entry->dialog, XmDIALOG_HELP_BUTTON));
    XtAddCallback(entry->dialog, XmNokCallback, FileChosen, entry.get());
    XtAddCallback(entry->dialog, XmNcancelCallback, [](Widget w, XtPointer, XtPointer) { XtUnmanageChild(w); }, nullptr);
  }
  XmString dir = nullptr;
  XtVaGetValues(entry->dialog, XmNdirectory, &dir, nullptr);
  char* d = nullptr;
  std::string text = proposed;
  if (dir && XmStringGetLtoR(dir, const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &d) && d) text = std::string(d) + proposed;
  if (d) XtFree(d);
  if (dir) XmStringFree(dir);
  XmTextFieldSetString(XmFileSelectionBoxGetChild(entry->dialog, XmDIALOG_TEXT), const_cast<char*>(text.c_str()));
  XtManageChild(entry->dialog);
}

// A menu item's command (the button's XmNuserData); '@' in it stands for the panel's view (those
// need an open volume).
void MainWindow::MenuCommand(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<MainWindow*>(data);
  std::string line = static_cast<const char*>(UserData(w));
  const auto at = line.find('@');
  if (at != std::string::npos) {
    if (self->app_.view().empty()) {
      self->SetStatus("open a volume first (File > Open)");
      return;
    }
    line.replace(at, 1, self->app_.view());
  }
  self->app_.Command(line);
}

Widget MainWindow::Menu(Widget bar, const char* title, const std::vector<MenuItem>& items) {
  Widget pulldown = XmCreatePulldownMenu(bar, const_cast<char*>(title), nullptr, 0);
  Widget cascade = XtVaCreateManagedWidget(title, xmCascadeButtonWidgetClass, bar, XmNsubMenuId, pulldown, nullptr);
  for (const MenuItem& item : items) {
    Widget b = XtVaCreateManagedWidget(item.label, xmPushButtonWidgetClass, pulldown, XmNuserData,
                                       const_cast<char*>(item.line), nullptr);
    XtAddCallback(b, XmNactivateCallback, item.proc ? item.proc : MenuCommand, this);
  }
  return cascade;
}

// Every item's callback gets this window as client data.
void MainWindow::BuildMenus(Widget bar) {
  using W = Widget;
  using P = XtPointer;
  Widget file_menu = Menu(bar, "File", {{"Open...", [](W, P data, P) {
    MainWindow& m = *static_cast<MainWindow*>(data);
    if (!m.file_dialog_) {
      m.file_dialog_ = XmCreateFileSelectionDialog(m.app_.top(), const_cast<char*>("open"), nullptr, 0);
      XtAddCallback(m.file_dialog_, XmNokCallback, OpenChosen, &m);
      XtAddCallback(m.file_dialog_, XmNcancelCallback, [](W w, P, P) { XtUnmanageChild(w); }, nullptr);
    }
    XtManageChild(m.file_dialog_);
  }, nullptr}});
  Widget pulldown = nullptr;
  XtVaGetValues(file_menu, XmNsubMenuId, &pulldown, nullptr);
  recent_menu_ = XmCreatePulldownMenu(pulldown, const_cast<char*>("recent"), nullptr, 0);
  XtVaCreateManagedWidget("Open recent", xmCascadeButtonWidgetClass, pulldown, XmNsubMenuId, recent_menu_, nullptr);
  RebuildRecentMenu();
  const std::vector<std::pair<const char*, XtCallbackProc>> rest = {
      // File > Save image: the view panel as shown, overlays included, as a PNG.
      {"Save image...", [](W, P data, P) {
         MainWindow& m = *static_cast<MainWindow*>(data);
         if (m.app_.view().empty()) {
           m.SetStatus("open a volume first (File > Open)");
           return;
         }
         m.AskFile("Save image (PNG)", "screenshot", ".png", m.app_.view() + ".png");
       }},
      {"Save state...", [](W, P data, P) { static_cast<MainWindow*>(data)->AskFile("Save state", "save-state", "", "poly.state"); }},
      {"Load state...", [](W, P data, P) { static_cast<MainWindow*>(data)->AskFile("Load state", "load-state", "", ""); }},
      {"Quit", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.Quit(0); }}};
  for (auto [label, proc] : rest) {
    Widget b = XtVaCreateManagedWidget(label, xmPushButtonWidgetClass, pulldown, nullptr);
    XtAddCallback(b, XmNactivateCallback, proc, this);
  }
  Menu(bar, "View", {{"From anterior (face)", nullptr, "view @ from anterior"},
                     {"From posterior", nullptr, "view @ from posterior"},
                     {"From the patient's left", nullptr, "view @ from left"},
                     {"From the patient's right", nullptr, "view @ from right"},
                     {"From superior (above)", nullptr, "view @ from superior"},
                     {"From inferior (below)", nullptr, "view @ from inferior"},
                     {"Turn left", nullptr, "view @ azimuth -30"}, {"Turn right", nullptr, "view @ azimuth 30"},
                     {"Reset", nullptr, "view @ reset"},
                     {"Second view", [](W, P data, P) { auto& m = *static_cast<MainWindow*>(data); m.SetStatus(m.AddPanel("second")); }, nullptr}});
  Menu(bar, "Render", {{"Volume", nullptr, "mode @ volume"}, {"Isosurface", nullptr, "mode @ iso"},
                       {"Cross section", nullptr, "mode @ slice"}, {"Preset: CT bone", nullptr, "tf @ preset ct-bone"},
                       {"Preset: CT skin", nullptr, "tf @ preset ct-skin"}, {"Preset: CT skin over bone", nullptr, "tf @ preset ct-skin-bone"}, {"Preset: CT soft tissue", nullptr, "tf @ preset ct-soft"},
                       {"Preset: MRI head", nullptr, "tf @ preset mri-head"}, {"Preset: grey ramp", nullptr, "tf @ preset grey"},
                       {"Edited curve: back to the preset", nullptr, "opacity @ preset"},
                       {"Remove the table (CT)", nullptr, "remove-table @ on"}, {"Show every body", nullptr, "remove-table @ off"},
                       {"Point colour...", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.colour().Show(true); }, nullptr},
                       {"Options...", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.render().Show(); }, nullptr},
                       {"Show cells", nullptr, "overlay on"}, {"Hide cells", nullptr, "overlay off"}});
  Menu(bar, "Cutaway", {{"Controls", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.controls().Show(); }, nullptr},
                        {"Remove cutaways", nullptr, "cutaway @ clear"}});
  Menu(bar, "Session", {{"Collaboration window", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.collab().Show(); }, nullptr},
                        {"Request baton", nullptr, "baton request"}, {"Who", nullptr, "who"}});
  Widget help = Menu(bar, "Help", {{"Mouse and windows", [](W, P data, P) { static_cast<MainWindow*>(data)->app_.Command("window help"); }, nullptr},
                                   {"Commands", nullptr, "help"}});
  XtVaSetValues(bar, XmNmenuHelpWidget, help, nullptr);
}

// Bottom up: the status line, the command field, the progress bar, the TF editor and the time bar
// keep their heights, and the view panel takes what the window has left (it follows when it is
// resized).
void MainWindow::BuildForm(Widget form) {
  // (A long status never widens the window: the label keeps the form's width.)
  status_ = XtVaCreateManagedWidget("status", xmLabelWidgetClass, form, XmNalignment, XmALIGNMENT_BEGINNING,
                                    XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                    XmNbottomAttachment, XmATTACH_FORM, XmNrecomputeSize, False, nullptr);
  // The command field: any command line, as in a script (Up and Down: the ones typed before).
  Widget label = XtVaCreateManagedWidget("Command (help lists them):", xmLabelWidgetClass, form, XmNbottomAttachment,
                                         XmATTACH_WIDGET, XmNbottomWidget, status_, XmNleftAttachment, XmATTACH_FORM,
                                         nullptr);
  command_ = XtVaCreateManagedWidget("command", xmTextFieldWidgetClass, form, XmNbottomAttachment, XmATTACH_WIDGET,
                                     XmNbottomWidget, status_, XmNleftAttachment, XmATTACH_WIDGET, XmNleftWidget, label,
                                     XmNrightAttachment, XmATTACH_FORM, XmNuserData, this, nullptr);
  XtVaSetValues(label, XmNtopAttachment, XmATTACH_OPPOSITE_WIDGET, XmNtopWidget, command_, nullptr);
  XtAddCallback(command_, XmNactivateCallback, CommandTyped, this);
  static XtActionsRec actions[] = {{const_cast<char*>("poly-history"), HistoryAction}};
  XtAppAddActions(app_.context(), actions, 1);
  XtOverrideTranslations(command_, XtParseTranslationTable("<Key>osfUp: poly-history(up)\n<Key>osfDown: poly-history(down)"));
  progress_area_ = XtVaCreateManagedWidget("progress", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight,
                                           kProgressHeight, XmNresizePolicy, XmNONE, XmNbottomAttachment, XmATTACH_WIDGET,
                                           XmNbottomWidget, command_, XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment,
                                           XmATTACH_FORM, nullptr);
  XtAddCallback(progress_area_, XmNexposeCallback, ProgressExpose, this);
  Widget tf_area = app_.tf().Create(form, progress_area_);
  Widget time_bar = app_.time().Create(form, tf_area);
  panel_ = XtVaCreateManagedWidget("panel", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight, kPanel,
                                   XmNresizePolicy, XmNONE, XmNtopAttachment, XmATTACH_FORM, XmNleftAttachment,
                                   XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, XmNbottomAttachment,
                                   XmATTACH_WIDGET, XmNbottomWidget, time_bar, nullptr);
  XtAddCallback(panel_, XmNresizeCallback, PanelResized, this);
  XtAddCallback(panel_, XmNexposeCallback, OnExpose, this);
  XtAddCallback(panel_, XmNinputCallback, OnInput, this);
  // Motion with the button down reaches the input callback too.
  XtOverrideTranslations(panel_, XtParseTranslationTable("<Btn1Motion>: DrawingAreaInput()\n<Motion>: DrawingAreaInput()"));
}

void MainWindow::Create() {
  Widget main = XtVaCreateManagedWidget("main", xmMainWindowWidgetClass, app_.top(), nullptr);
  Widget bar = XmCreateMenuBar(main, const_cast<char*>("menubar"), nullptr, 0);
  BuildMenus(bar);
  XtManageChild(bar);
  Widget form = XtVaCreateManagedWidget("form", xmFormWidgetClass, main, nullptr);
  BuildForm(form);
  XmMainWindowSetAreas(main, bar, nullptr, nullptr, nullptr, form);
  SetStatus("File > Open a volume; drag to turn it, wheel to zoom");
}

}  // namespace shastra::poly::gui
