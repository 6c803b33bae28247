// poly/gui/controls.cc — the Controls window (poly/gui/controls.h).
#include "poly/gui/controls.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <map>
#include <numbers>
#include <vector>

#include "poly/gui/app.h"
#include "poly/gui/main_window.h"

namespace shastra::poly::gui {

void Controls::CutawayChanged() {
  const std::string& view = app_.view();
  if (view.empty()) return;
  int v[6];
  for (int i = 0; i < 6; ++i) XmScaleGetValue(cut_[i], &v[i]);
  std::vector<std::string> cuts;
  if (v[0] < v[3] && v[1] < v[4] && v[2] < v[5] && !(v[0] == 0 && v[1] == 0 && v[2] == 0 && v[3] == 0)) {
    char box[128];
    std::snprintf(box, sizeof box, "box:%d%%,%d%%,%d%%,%d%%,%d%%,%d%%", v[0], v[1], v[2], v[3], v[4], v[5]);
    cuts.push_back(box);
  }
  int axis = -1;
  for (int a = 1; a < 4; ++a) {
    if (plane_axis_[a] && XmToggleButtonGetState(plane_axis_[a])) axis = a - 1;
  }
  auto vol = app_.engine().VolumeOf(view);
  if (axis >= 0 && vol.ok()) {
    // The plane across `axis` at that percent of it (0% is -0.5, 100% is n-0.5, as for boxes);
    // it removes the part beyond, or with Flip the part before.
    int at = 50;
    XmScaleGetValue(plane_at_, &at);
    const double d = at / 100.0 * vol.value()->dims[axis] - 0.5;
    const bool flip = XmToggleButtonGetState(plane_flip_);
    int tilt[2] = {0, 0};
    for (int i = 0; i < 2; ++i) XmScaleGetValue(plane_tilt_[i], &tilt[i]);
    char plane[160];
    if (tilt[0] == 0 && tilt[1] == 0) {
      double n[3] = {0, 0, 0};
      n[axis] = flip ? -1 : 1;
      std::snprintf(plane, sizeof plane, "plane:%g,%g,%g,%g", n[0], n[1], n[2], flip ? -d : d);
    } else {
      // Tilted: the normal leans tilt[0] degrees toward the next axis and tilt[1] toward the one
      // after, in millimetres (so the angles are the ones seen), through the point at `at` on the
      // axis at the centre of the other two; in voxel indices n_i = n_mm * spacing.
      const int u = (axis + 1) % 3, w = (axis + 2) % 3;
      const double a = tilt[0] * std::numbers::pi / 180, b = tilt[1] * std::numbers::pi / 180;
      double n[3] = {0, 0, 0}, p[3] = {0, 0, 0};
      n[axis] = std::cos(a) * std::cos(b), n[u] = std::sin(a), n[w] = std::cos(a) * std::sin(b);
      for (int k = 0; k < 3; ++k) {
        n[k] *= vol.value()->spacing[k] * (flip ? -1 : 1);
        p[k] = k == axis ? d : 0.5 * (vol.value()->dims[k] - 1);
      }
      std::snprintf(plane, sizeof plane, "plane:%.6g,%.6g,%.6g,%.6g", n[0], n[1], n[2], n[0] * p[0] + n[1] * p[1] + n[2] * p[2]);
    }
    cuts.push_back(plane);
  }
  Readout();
  app_.interp().Execute("cutaway " + view + " clear");
  for (size_t i = 0; i < cuts.size(); ++i) {
    const std::string line = "cutaway " + view + " add " + cuts[i];
    if (i + 1 < cuts.size()) app_.interp().Execute(line); else app_.Command(line);  // the last one renders
  }
  if (cuts.empty()) app_.main().Redraw(false);
}

// The cross section's window and level, in percent of the volume's value range.
void Controls::WindowChanged() {
  const std::string& view = app_.view();
  if (view.empty()) return;
  int width = 100, level = 50;
  XmScaleGetValue(window_width_, &width);
  XmScaleGetValue(window_level_, &level);
  double lo = 0, hi = 1;
  if (!app_.engine().RangeOf(view, &lo, &hi).ok()) return;
  char line[160];
  std::snprintf(line, sizeof line, "windowlevel %s %.6g %.6g", view.c_str(), std::max(1e-6, (hi - lo) * width / 100.0),
                lo + (hi - lo) * level / 100.0);
  Readout();
  app_.Command(line);
}

void Controls::SliceChanged() {
  const std::string& view = app_.view();
  if (view.empty()) return;
  int index = 0;
  XmScaleGetValue(slice_index_, &index);
  auto vol = app_.engine().VolumeOf(view);
  if (!vol.ok()) return;
  std::string axis = app_.engine().Value("view/" + view, "axis", "z");
  for (int a = 0; a < 3; ++a) {
    if (slice_axis_[a] && XmToggleButtonGetState(slice_axis_[a])) axis = std::string(1, static_cast<char>('x' + a));
  }
  const int a = axis == "x" ? 0 : axis == "y" ? 1 : 2;
  Readout();
  app_.Command("slice " + view + " " + axis + " " + std::to_string(index * (vol.value()->dims[a] - 1) / 100));
}

void Controls::IsoChanged() {
  const std::string& view = app_.view();
  if (view.empty()) return;
  int percent = 50;
  XmScaleGetValue(iso_value_, &percent);
  double lo = 0, hi = 1;
  if (!app_.engine().RangeOf(view, &lo, &hi).ok()) return;
  Readout();
  app_.Command("iso " + view + " " + std::to_string(lo + (hi - lo) * percent / 100.0));
}

void Controls::Readout() {
  if (!readout_) return;
  const std::string& view = app_.view();
  auto vol = view.empty() ? Result<std::shared_ptr<const Volume>>(NotFound("")) : app_.engine().VolumeOf(view);
  std::string text = "open a volume: the sliders are then shown in mm and HU here";
  double lo = 0, hi = 1;
  if (vol.ok() && app_.engine().RangeOf(view, &lo, &hi).ok()) {
    const Volume& v = *vol.value();
    const bool hu = app_.engine().Value("view/" + view, "tf", ViewDefault("tf")).rfind("ct-", 0) == 0;
    TfContext ctx;
    ctx.data_min = lo, ctx.data_max = hi;
    const double offset = hu ? HuOffset(ctx) : 0;
    const char* unit = hu ? " HU" : "";
    int c[6], plane = 50, width = 100, level = 50, iso = 50, index = 50;
    for (int i = 0; i < 6; ++i) XmScaleGetValue(cut_[i], &c[i]);
    XmScaleGetValue(plane_at_, &plane);
    XmScaleGetValue(window_width_, &width);
    XmScaleGetValue(window_level_, &level);
    XmScaleGetValue(iso_value_, &iso);
    XmScaleGetValue(slice_index_, &index);
    char line[512];
    auto mm = [&](int a, int percent) { return percent / 100.0 * v.dims[a] * v.spacing[a]; };
    std::snprintf(line, sizeof line,
                  "box x %.0f..%.0f mm, y %.0f..%.0f mm, z %.0f..%.0f mm; plane at %.0f%% of the axis; cross section "
                  "at %.0f mm of z\nwindow %.0f%s, level %.0f%s; isosurface at %.0f%s",
                  mm(0, c[0]), mm(0, c[3]), mm(1, c[1]), mm(1, c[4]), mm(2, c[2]), mm(2, c[5]), static_cast<double>(plane),
                  mm(2, index), (hi - lo) * width / 100.0, unit, lo + (hi - lo) * level / 100.0 - offset, unit,
                  lo + (hi - lo) * iso / 100.0 - offset, unit);
    text = line;
  }
  XmString s = XmStringCreateLtoR(const_cast<char*>(text.c_str()), const_cast<char*>(XmFONTLIST_DEFAULT_TAG));
  XtVaSetValues(readout_, XmNlabelString, s, nullptr);
  XmStringFree(s);
}

// A cutting plane across one axis: which, where, tilted how, and flipped or not.
void Controls::BuildPlane(Widget column) {
  std::vector<Widget> t;
  XtVaCreateManagedWidget("Cutting plane across", xmLabelWidgetClass, column, nullptr);
  Radio(column, "planeaxis", {"none", "x", "y", "z"}, &t);
  std::copy(t.begin(), t.end(), plane_axis_);
  XmToggleButtonSetState(plane_axis_[0], True, False);
  for (Widget w : t) XtAddCallback(w, XmNvalueChangedCallback, OnCutaway, this);
  plane_at_ = LabelledScale(column, "plane at % of the axis", 0, 100, 50);
  XtAddCallback(plane_at_, XmNvalueChangedCallback, OnCutaway, this);
  plane_tilt_[0] = LabelledScale(column, "tilt toward the next axis, degrees", -80, 80, 0);
  plane_tilt_[1] = LabelledScale(column, "tilt toward the axis after, degrees", -80, 80, 0);
  for (Widget w : plane_tilt_) XtAddCallback(w, XmNvalueChangedCallback, OnCutaway, this);
  plane_flip_ = XtVaCreateManagedWidget("Flip: remove the part before the plane", xmToggleButtonWidgetClass, column, nullptr);
  XtAddCallback(plane_flip_, XmNvalueChangedCallback, OnCutaway, this);
}

// The cross section's axis, window and level.
void Controls::BuildSlice(Widget column) {
  std::vector<Widget> t;
  XtVaCreateManagedWidget("Cross section across", xmLabelWidgetClass, column, nullptr);
  Radio(column, "sliceaxis", {"x", "y", "z"}, &t);
  std::copy(t.begin(), t.end(), slice_axis_);
  const std::string axis = app_.view().empty() ? "z" : app_.engine().Value("view/" + app_.view(), "axis", "z");
  XmToggleButtonSetState(slice_axis_[axis == "x" ? 0 : axis == "y" ? 1 : 2], True, False);
  for (Widget w : t) XtAddCallback(w, XmNvalueChangedCallback, OnSlice, this);
  window_width_ = LabelledScale(column, "window width, % of the value range", 1, 100, 100);
  window_level_ = LabelledScale(column, "window level, % of the value range", 0, 100, 50);
  XtAddCallback(window_width_, XmNvalueChangedCallback, OnWindow, this);
  XtAddCallback(window_level_, XmNvalueChangedCallback, OnWindow, this);
}

void Controls::Show() {
  if (!dialog_) {
    dialog_ = XmCreateFormDialog(app_.top(), const_cast<char*>("controls"), nullptr, 0);
    XtVaSetValues(dialog_, XmNautoUnmanage, False, nullptr);
    app_.PlaceBeside(dialog_, 0);
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, dialog_, XmNtopAttachment, XmATTACH_FORM,
                                            XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                            XmNbottomAttachment, XmATTACH_FORM, nullptr);
    const char* names[6] = {"cut x from %", "cut y from %", "cut z from %", "cut x to %", "cut y to %", "cut z to %"};
    for (int i = 0; i < 6; ++i) {
      XmString title = XmStringCreateLocalized(const_cast<char*>(names[i]));
      cut_[i] = XtVaCreateManagedWidget(names[i], xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                        0, XmNmaximum, 101, XmNvalue, 0, XmNshowValue, True, XmNtitleString, title,
                                        XmNscaleWidth, 300, nullptr);
      XmStringFree(title);
      XtAddCallback(cut_[i], XmNvalueChangedCallback, OnCutaway, this);
    }
    XmString title = XmStringCreateLocalized(const_cast<char*>("cross section, % of the axis"));
    slice_index_ = XtVaCreateManagedWidget("slice", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                           0, XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, title,
                                           XmNscaleWidth, 300, nullptr);
    XmStringFree(title);
    XtAddCallback(slice_index_, XmNvalueChangedCallback, OnSlice, this);
    XmString iso_title = XmStringCreateLocalized(const_cast<char*>("isosurface, % of the value range"));
    iso_value_ = XtVaCreateManagedWidget("iso", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum, 0,
                                         XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, iso_title,
                                         XmNscaleWidth, 300, nullptr);
    XmStringFree(iso_title);
    XtAddCallback(iso_value_, XmNvalueChangedCallback, OnIso, this);
    BuildPlane(column);
    BuildSlice(column);
    readout_ = XtVaCreateManagedWidget("readout", xmLabelWidgetClass, column, XmNalignment, XmALIGNMENT_BEGINNING, nullptr);
    Readout();
  }
  XtManageChild(dialog_);
}

std::string Controls::Slider(const std::string& name, const std::string& value) {
  if (!dialog_) Show();
  static const std::map<std::string, int> which = {{"x0", 0}, {"y0", 1}, {"z0", 2}, {"x1", 3}, {"y1", 4}, {"z1", 5}};
  char* end = nullptr;
  const long parsed = std::strtol(value.c_str(), &end, 10);
  if (value.empty() || *end != '\0') return "error: slider " + name + ": " + Quote(value, 32) + " is not a whole number (percent)";
  const int v = static_cast<int>(std::clamp(parsed, -1000L, 1000L));
  if (name == "slice") {
    XmScaleSetValue(slice_index_, std::clamp(v, 0, 100));
    SliceChanged();
    return "ok slider slice " + value;
  }
  if (name == "iso") {
    XmScaleSetValue(iso_value_, std::clamp(v, 0, 100));
    IsoChanged();
    return "ok slider iso " + value;
  }
  if (name == "tilt1" || name == "tilt2") {
    XmScaleSetValue(plane_tilt_[name == "tilt1" ? 0 : 1], std::clamp(v, -80, 80));
    CutawayChanged();
    return "ok slider " + name + " " + value;
  }
  if (name == "plane" || name == "window" || name == "level") {
    Widget w = name == "plane" ? plane_at_ : name == "window" ? window_width_ : window_level_;
    XmScaleSetValue(w, std::clamp(v, name == "window" ? 1 : 0, 100));
    if (name == "plane") CutawayChanged(); else WindowChanged();
    return "ok slider " + name + " " + value;
  }
  auto it = which.find(name);
  if (it == which.end()) return "error: usage: slider x0|y0|z0|x1|y1|z1|slice|iso|plane|tilt1|tilt2|window|level VALUE";
  XmScaleSetValue(cut_[it->second], std::clamp(v, 0, 101));
  CutawayChanged();
  return "ok slider " + name + " " + value;
}

std::string Controls::Choose(const std::string& name, const std::string& value) {
  if (!dialog_) Show();
  static const std::vector<std::string> planes = {"none", "x", "y", "z"}, axes = {"x", "y", "z"};
  if (name == "plane" || name == "axis") {
    const auto& names = name == "plane" ? planes : axes;
    const auto at = std::find(names.begin(), names.end(), value);
    if (at == names.end()) return "error: usage: choose plane none|x|y|z | choose axis x|y|z | choose flip on|off";
    Widget* toggles = name == "plane" ? plane_axis_ : slice_axis_;
    for (size_t i = 0; i < names.size(); ++i) XmToggleButtonSetState(toggles[i], names[i] == value, False);
    if (name == "plane") CutawayChanged(); else SliceChanged();
    return "ok choose " + name + " " + value;
  }
  if (name == "flip" && (value == "on" || value == "off")) {
    XmToggleButtonSetState(plane_flip_, value == "on", True);
    return "ok choose flip " + value;
  }
  return "error: usage: choose plane none|x|y|z | choose axis x|y|z | choose flip on|off";
}

}  // namespace shastra::poly::gui
