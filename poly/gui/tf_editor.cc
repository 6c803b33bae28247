// poly/gui/tf_editor.cc — the transfer-function editor (poly/gui/tf_editor.h).
#include "poly/gui/tf_editor.h"

#include <algorithm>
#include <cmath>
#include <cstdlib>

#include "poly/gui/app.h"
#include "poly/gui/colour_dialog.h"
#include "poly/gui/main_window.h"
#include "volume/volume.h"

namespace shastra::poly::gui {

namespace {

constexpr int kTfStrip = 8;  // the colour ramp along the editor's top
int Y(double a) { return static_cast<int>((1 - a) * (kTfHeight - kTfStrip - 9)) + kTfStrip + 4; }
double Alpha(int y) { return std::clamp(1 - (y - kTfStrip - 4) / static_cast<double>(kTfHeight - kTfStrip - 9), 0.0, 1.0); }

}  // namespace

int TfEditor::X(double v) const { return static_cast<int>((v - lo_) / std::max(1e-9, hi_ - lo_) * (width_ - 1)); }
double TfEditor::Value(int x) const { return lo_ + (hi_ - lo_) * x / (width_ - 1.0); }

Widget TfEditor::Create(Widget form, Widget below) {
  area_ = XtVaCreateManagedWidget("tfeditor", xmDrawingAreaWidgetClass, form, XmNwidth, kPanel, XmNheight, kTfHeight,
                                  XmNresizePolicy, XmNONE, XmNbottomAttachment, XmATTACH_WIDGET, XmNbottomWidget, below,
                                  XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM, nullptr);
  XtAddCallback(area_, XmNexposeCallback, OnExpose, this);
  XtAddCallback(area_, XmNinputCallback, OnInput, this);
  XtAddCallback(area_, XmNresizeCallback, OnResize, this);
  XtOverrideTranslations(area_, XtParseTranslationTable("<Btn1Motion>: DrawingAreaInput()\n<Motion>: DrawingAreaInput()"));
  return area_;
}

void TfEditor::Load() {
  Engine& engine = app_.engine();
  points_.clear();
  auto edited = ParseTfPoints(engine.Value("view/" + app_.view(), "opacity"));
  if (edited.ok()) {
    points_ = std::move(edited.value());
  } else if (auto s = engine.ViewSettings(app_.view(), 8, 8); s.ok()) {
    for (const auto& p : s->tf.opacity) points_.push_back({p.value, p.alpha, false, {}});
  }
  if (selected_ >= static_cast<int>(points_.size())) selected_ = -1;
}

TfPoint* TfEditor::selected_point() {
  if (selected_ < 0 || selected_ >= static_cast<int>(points_.size())) return nullptr;
  return &points_[static_cast<size_t>(selected_)];
}

void TfEditor::Draw() {
  Engine& engine = app_.engine();
  const std::string& view = app_.view();
  if (!surface_ || view.empty()) return;
  if (tf_for_ != view) {
    auto vol = engine.VolumeOf(view);
    if (!vol.ok()) return;
    const ValueStats st = ComputeStats(*vol.value(), width_);
    lo_ = st.min, hi_ = st.max > st.min ? st.max : st.min + 1;
    double top = 0;
    histogram_.clear();
    for (uint64_t c : st.histogram) histogram_.push_back(std::log1p(static_cast<double>(c))), top = std::max(top, histogram_.back());
    for (double& h : histogram_) h = top > 0 ? h / top : 0;
    tf_for_ = view;
  }
  if (dragging_ < 0) Load();
  // The colours as the view renders them (the preset's, or the points' own).
  TransferFunction tf;
  if (auto s = engine.ViewSettings(view, 8, 8); s.ok()) tf = s->tf;
  auto colour_at = [&](double v, uint8_t rgb[3]) {
    const auto c = tf.Color(v);
    for (int i = 0; i < 3; ++i) rgb[i] = static_cast<uint8_t>(std::lround(std::clamp(c[i], 0.0, 1.0) * 255));
  };
  xs::Canvas c(width_, kTfHeight);
  const uint8_t bg[3] = {40, 40, 48}, bar[3] = {110, 110, 120}, curve[3] = {240, 240, 240}, ring[3] = {20, 20, 20},
                selected[3] = {255, 255, 255};
  xs::FillRect(&c, 0, 0, width_, kTfHeight, bg);
  for (int x = 0; x < width_; ++x) {
    uint8_t rgb[3];
    colour_at(Value(x), rgb);
    xs::FillRect(&c, x, 0, 1, kTfStrip, rgb);
  }
  for (size_t x = 0; x < histogram_.size() && x < static_cast<size_t>(width_); ++x) {
    const int h = static_cast<int>(histogram_[x] * (kTfHeight - kTfStrip - 8));
    xs::FillRect(&c, static_cast<int>(x), kTfHeight - 4 - h, 1, h, bar);
  }
  for (size_t i = 0; i + 1 < points_.size(); ++i) {
    xs::DrawLine(&c, X(points_[i].value), Y(points_[i].alpha), X(points_[i + 1].value), Y(points_[i + 1].alpha), curve);
  }
  for (size_t i = 0; i < points_.size(); ++i) {
    const TfPoint& p = points_[i];
    uint8_t rgb[3] = {p.rgb[0], p.rgb[1], p.rgb[2]};
    if (!p.has_color) colour_at(p.value, rgb);
    const int x = X(p.value), y = Y(p.alpha);
    const bool is_selected = static_cast<int>(i) == selected_;
    xs::FillRect(&c, x - 4, y - 4, 9, 9, is_selected ? selected : ring);
    xs::FillRect(&c, x - 3, y - 3, 7, 7, rgb);
  }
  // The value axis, in the data's units (HU for a CT preset): ticks at round values, labelled.
  const std::vector<double> ticks = Ticks();
  const uint8_t tick[3] = {200, 200, 210};
  for (double t : ticks) xs::FillRect(&c, X(t), kTfHeight - 5, 1, 5, tick);
  surface_->Present(c);
  const double offset = Offset();
  for (size_t i = 0; i < ticks.size(); ++i) {
    char label[32];
    std::snprintf(label, sizeof label, "%g%s", ticks[i] - offset, i + 1 == ticks.size() ? (Hu() ? " HU" : "") : "");
    surface_->DrawText(std::min(X(ticks[i]) + 2, width_ - 48), kTfHeight - 7, label, tick);
  }
}

bool TfEditor::Hu() const { return app_.engine().ShowsHu(app_.view()); }

double TfEditor::Offset() const {
  return app_.engine().ShownOffset(app_.view(), lo_);
}

std::vector<double> TfEditor::Ticks() const {
  // About one tick per 90 pixels, at 1, 2 or 5 times a power of ten (in the units shown).
  const double span = hi_ - lo_, want = std::max(2.0, width_ / 90.0);
  double step = std::pow(10.0, std::floor(std::log10(span / want)));
  for (double m : {2.0, 5.0, 10.0}) {
    if (span / step <= want) break;
    step = std::pow(10.0, std::floor(std::log10(span / want))) * m;
  }
  const double offset = Offset();
  std::vector<double> out;
  for (double t = std::ceil((lo_ - offset) / step) * step; t <= hi_ - offset + 1e-9 && out.size() < 64; t += step) {
    out.push_back(t + offset);
  }
  return out;
}

void TfEditor::Preview() {
  dragging_ = selected_;  // keep the unsaved edit while drawing
  Draw();
  dragging_ = -1;
}

void TfEditor::Commit() {
  if (!points_.empty()) app_.Command("opacity " + app_.view() + " " + FormatTfPoints(points_));
}

void TfEditor::OnExpose(Widget, XtPointer data, XtPointer) {
  auto* self = static_cast<TfEditor*>(data);
  if (!self->surface_) {
    auto s = xs::Surface::Attach(XtDisplay(self->area_), XtWindow(self->area_));
    if (!s.ok()) return;
    self->surface_ = std::move(s.value());
  }
  self->Draw();
}

// The window was resized: the histogram again, one bin per pixel, and the bar below at the new width.
void TfEditor::OnResize(Widget w, XtPointer data, XtPointer) {
  auto* self = static_cast<TfEditor*>(data);
  int tf_w = 0, unused = 0;
  AreaSize(w, &tf_w, &unused);
  if (tf_w == self->width_) return;
  self->width_ = tf_w;
  self->Forget();
  self->Draw();
  self->app_.main().DrawProgress();
}

void TfEditor::OnInput(Widget, XtPointer data, XtPointer call) {
  static_cast<TfEditor*>(data)->Input(static_cast<XmDrawingAreaCallbackStruct*>(call)->event);
}

// Left button: drag a point, or add one where there is none (and select it); middle button on a
// point: its colour; right button on a point: remove it.
void TfEditor::Input(XEvent* ev) {
  if (app_.view().empty() || !ev) return;
  auto nearest = [&](int x, int y) {
    for (size_t i = 0; i < points_.size(); ++i) {
      if (std::abs(X(points_[i].value) - x) <= 5 && std::abs(Y(points_[i].alpha) - y) <= 5) return static_cast<int>(i);
    }
    return -1;
  };
  if (ev->type == ButtonPress) {
    const int i = nearest(ev->xbutton.x, ev->xbutton.y);
    if (ev->xbutton.button == Button3) {
      if (i >= 0 && points_.size() > 1) {
        points_.erase(points_.begin() + i);
        selected_ = -1;
        Commit();
      }
      return;
    }
    if (ev->xbutton.button == Button2) {
      if (i >= 0) {
        selected_ = i;
        app_.colour().Show(true);
        Draw();
      }
      return;
    }
    if (ev->xbutton.button != Button1) return;
    if (i >= 0) {
      dragging_ = selected_ = i;
      app_.colour().Show(false);  // follows the selection when it is open
      Draw();
      return;
    }
    const double v = Value(ev->xbutton.x);
    auto at = std::lower_bound(points_.begin(), points_.end(), v, [](const TfPoint& p, double x) { return p.value < x; });
    if (at != points_.end() && at->value == v) return;
    dragging_ = selected_ = static_cast<int>(points_.insert(at, {v, Alpha(ev->xbutton.y), false, {}}) - points_.begin());
    Draw();
  } else if (ev->type == MotionNotify && dragging_ < 0) {
    // Where the mouse is: the value (HU for a CT preset) and the curve's opacity there.
    const double v = Value(ev->xmotion.x);
    double alpha = 0;
    for (size_t i = 0; i + 1 < points_.size(); ++i) {
      if (v >= points_[i].value && v <= points_[i + 1].value) {
        const double f = (v - points_[i].value) / std::max(1e-12, points_[i + 1].value - points_[i].value);
        alpha = points_[i].alpha + f * (points_[i + 1].alpha - points_[i].alpha);
      }
    }
    if (!points_.empty() && v > points_.back().value) alpha = points_.back().alpha;
    if (!points_.empty() && v < points_.front().value) alpha = points_.front().alpha;
    char text[128];
    std::snprintf(text, sizeof text, "transfer function: value %.0f%s, opacity %.2f (drag a point; click adds one, "
                  "right-click removes it)", v - Offset(), Hu() ? " HU" : "", alpha);
    app_.main().SetStatus(text);
  } else if (ev->type == MotionNotify && dragging_ >= 0) {
    const size_t d = static_cast<size_t>(dragging_);
    auto& p = points_[d];
    const double step = (hi_ - lo_) / (width_ - 1.0);
    const double left = dragging_ > 0 ? points_[d - 1].value + step : lo_ - 1e30;
    const double right = d + 1 < points_.size() ? points_[d + 1].value - step : hi_ + 1e30;
    p.value = std::clamp(Value(ev->xmotion.x), left, right);
    p.alpha = Alpha(ev->xmotion.y);
    Draw();
  } else if (ev->type == ButtonRelease && dragging_ >= 0) {
    dragging_ = -1;
    Commit();
  }
}

std::string TfEditor::SetColour(const std::string& name, const std::string& colour) {
  if (app_.view().empty()) return "error: tfcolor: open a volume first (File > Open, or load NAME PATH)";
  Load();
  char* end = nullptr;
  const long index = std::strtol(name.c_str(), &end, 10);
  if (name.empty() || *end != '\0' || index < 0 || index >= static_cast<long>(points_.size())) {
    return "error: tfcolor: " + Quote(name, 16) + " is not a point of the curve (0.." + std::to_string(points_.size() - 1) + ")";
  }
  TfPoint& p = points_[static_cast<size_t>(index)];
  if (colour == "preset") {
    p.has_color = false;
  } else {
    auto parsed = ParseTfPoints("0:0:" + colour);
    if (!parsed.ok() || !parsed->front().has_color) return "error: usage: tfcolor INDEX #RRGGBB|preset (e.g. tfcolor 1 #ff8040)";
    p.has_color = true, p.rgb = parsed->front().rgb;
  }
  selected_ = static_cast<int>(index);
  Commit();
  app_.colour().Show(true);
  return "ok tfcolor " + name + " " + colour + ": opacity " + app_.engine().Value("view/" + app_.view(), "opacity");
}

}  // namespace shastra::poly::gui
