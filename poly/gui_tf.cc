// poly/gui_tf.cc — POLY's GUI: the transfer-function editor (histogram, opacity curve, point colours).
#include "poly/gui_internal.h"

namespace shastra::poly::gui {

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

}  // namespace shastra::poly::gui
