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

namespace {

double Pow10(int d) { return d == 0 ? 1 : d == 1 ? 10 : d == 2 ? 100 : 1000; }

// Decimals a scale over `span` units needs for about 200 steps or more (0..3).
int DecimalsFor(double span) {
  int d = 0;
  while (d < 3 && span * Pow10(d) < 200) ++d;
  return d;
}

// A scale over lo..hi with `dec` decimals (Motif scales hold whole numbers: the value times
// 10^dec), at `value` (clamped), titled `title`.
void Range(Widget w, double lo, double hi, double value, int dec, const std::string& title) {
  const double f = Pow10(dec);
  const int mn = static_cast<int>(std::floor(lo * f)), mx = std::max(mn + 1, static_cast<int>(std::ceil(hi * f)));
  const int v = std::clamp(static_cast<int>(std::lround(value * f)), mn, mx);
  XmString t = XmStringCreateLocalized(const_cast<char*>(title.c_str()));
  XtVaSetValues(w, XmNdecimalPoints, dec, XmNminimum, mn, XmNmaximum, mx, XmNvalue, v, XmNtitleString, t, nullptr);
  XmStringFree(t);
}

double Get(Widget w) {
  int v = 0;
  short dec = 0;
  XmScaleGetValue(w, &v);
  XtVaGetValues(w, XmNdecimalPoints, &dec, nullptr);
  return v / Pow10(dec);
}

// "x (toward L)": a voxel axis and the patient direction it runs toward.
std::string AxisName(int a, const Axes& axes) {
  return std::string(1, static_cast<char>('x' + a)) + " (toward " + OrientationCode(axes).substr(static_cast<size_t>(a), 1) +
         ")";
}

}  // namespace

bool Controls::GetUnits(Units* u) const {
  const std::string& view = app_.view();
  if (view.empty()) return false;
  auto vol = app_.engine().VolumeOf(view);
  if (!vol.ok() || !app_.engine().RangeOf(view, &u->lo, &u->hi).ok()) return false;
  u->volume = vol.value();
  u->axes = app_.engine().AxesOf(app_.engine().Value("view/" + view, "volume", view), *vol.value());
  u->hu = app_.engine().ShowsHu(view);
  u->offset = app_.engine().ShownOffset(view, u->lo);
  return true;
}

void Controls::Sync() {
  if (!dialog_) return;
  Units u;
  if (!GetUnits(&u)) return;
  const Volume& v = *u.volume;
  char key[256];
  std::snprintf(key, sizeof key, "%p %lld %lld %lld %g %g %g %s %d %g %g", static_cast<const void*>(u.volume.get()),
                static_cast<long long>(v.dims[0]), static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]),
                v.spacing[0], v.spacing[1], v.spacing[2], OrientationCode(u.axes).c_str(), u.hu ? 1 : 0, u.lo, u.hi);
  if (synced_ == key) return;
  synced_ = key;
  static const char* kEnds[2] = {"from", "to"};
  for (int i = 0; i < 6; ++i) {
    const int a = i % 3;
    const double extent = v.dims[a] * v.spacing[a];
    // Up to a millimetre past the far face, so that "to" can take the last voxel whole.
    Range(cut_[i], 0, extent + 1, 0, DecimalsFor(extent), "cut " + AxisName(a, u.axes) + " " + kEnds[i / 3] + ", mm");
  }
  const double span = u.hi - u.lo;
  const int dec = DecimalsFor(span);
  Range(window_width_, std::max(1 / Pow10(dec), span / 1000), span, span, dec, std::string("window width") + (u.hu ? ", HU" : ""));
  Range(window_level_, u.lo - u.offset, u.hi - u.offset, (u.lo + u.hi) / 2 - u.offset, dec,
        std::string("window level") + (u.hu ? ", HU" : ""));
  Range(iso_value_, u.lo - u.offset, u.hi - u.offset, (u.lo + u.hi) / 2 - u.offset, dec,
        std::string("isosurface") + (u.hu ? ", HU" : ""));
  plane_axis_ranged_ = slice_axis_ranged_ = -1;
  RangePlane(PlaneAxis() < 0 ? 0 : PlaneAxis(), u);
  RangeSlice(SliceAxis(), u);
}

int Controls::PlaneAxis() const {
  for (int a = 1; a < 4; ++a) {
    if (plane_axis_[a] && XmToggleButtonGetState(plane_axis_[a])) return a - 1;
  }
  return -1;
}

int Controls::SliceAxis() const {
  std::string axis = app_.view().empty() ? "z" : app_.engine().Value("view/" + app_.view(), "axis", "z");
  for (int a = 0; a < 3; ++a) {
    if (slice_axis_[a] && XmToggleButtonGetState(slice_axis_[a])) axis = std::string(1, static_cast<char>('x' + a));
  }
  return axis == "x" ? 0 : axis == "y" ? 1 : 2;
}

// The plane's position along `axis`, in mm from the volume's face there; the middle at first.
void Controls::RangePlane(int axis, const Units& u) {
  if (plane_axis_ranged_ == axis) return;
  plane_axis_ranged_ = axis;
  const double extent = u.volume->dims[axis] * u.volume->spacing[axis];
  Range(plane_at_, 0, extent, extent / 2, DecimalsFor(extent), "plane along " + AxisName(axis, u.axes) + ", mm");
}

// The cross section's slice number along `axis` (0 .. n-1); the view's when it has one.
void Controls::RangeSlice(int axis, const Units& u) {
  if (slice_axis_ranged_ == axis) return;
  slice_axis_ranged_ = axis;
  const int64_t n = u.volume->dims[axis];
  double index = static_cast<double>((n - 1) / 2);
  const std::string at = app_.engine().Value("view/" + app_.view(), "index");
  if (!at.empty() && app_.engine().Value("view/" + app_.view(), "axis", "z") == std::string(1, static_cast<char>('x' + axis))) {
    index = std::atof(at.c_str());
  }
  Range(slice_index_, 0, static_cast<double>(n - 1), index, 0,
        "cross section across " + AxisName(axis, u.axes) + ", slice (of " + std::to_string(n) + ")");
}

void Controls::CutawayChanged() {
  const std::string& view = app_.view();
  Units u;
  if (view.empty() || !GetUnits(&u)) return;
  const Volume& vol = *u.volume;
  // The box's corners in voxel coordinates: a millimetre from a face is spacing-many voxels in
  // from its -0.5.
  double mm[6];
  for (int i = 0; i < 6; ++i) mm[i] = Get(cut_[i]);
  std::vector<std::string> cuts;
  if (mm[0] < mm[3] && mm[1] < mm[4] && mm[2] < mm[5] && !(mm[0] == 0 && mm[1] == 0 && mm[2] == 0 && mm[3] == 0)) {
    char box[192];
    double c[6];
    for (int i = 0; i < 6; ++i) c[i] = mm[i] / vol.spacing[i % 3] - 0.5;
    std::snprintf(box, sizeof box, "box:%.6g,%.6g,%.6g,%.6g,%.6g,%.6g", c[0], c[1], c[2], c[3], c[4], c[5]);
    cuts.push_back(box);
  }
  const int axis = PlaneAxis();
  if (axis >= 0) {
    RangePlane(axis, u);
    // The plane across `axis` at that many mm from its face (voxel -0.5); it removes the part
    // beyond, or with Flip the part before.
    const double d = Get(plane_at_) / vol.spacing[axis] - 0.5;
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
      const int ua = (axis + 1) % 3, wa = (axis + 2) % 3;
      const double ta = tilt[0] * std::numbers::pi / 180, tb = tilt[1] * std::numbers::pi / 180;
      double n[3] = {0, 0, 0}, p[3] = {0, 0, 0};
      n[axis] = std::cos(ta) * std::cos(tb), n[ua] = std::sin(ta), n[wa] = std::cos(ta) * std::sin(tb);
      for (int k = 0; k < 3; ++k) {
        n[k] *= vol.spacing[k] * (flip ? -1 : 1);
        p[k] = k == axis ? d : 0.5 * (vol.dims[k] - 1);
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

// The cross section's window and level, in the volume's units (HU for a CT).
void Controls::WindowChanged() {
  const std::string& view = app_.view();
  Units u;
  if (view.empty() || !GetUnits(&u)) return;
  char line[160];
  std::snprintf(line, sizeof line, "windowlevel %s %.6g %.6g", view.c_str(), std::max(1e-6, Get(window_width_)),
                Get(window_level_) + u.offset);
  Readout();
  app_.Command(line);
}

void Controls::SliceChanged() {
  const std::string& view = app_.view();
  Units u;
  if (view.empty() || !GetUnits(&u)) return;
  const int a = SliceAxis();
  RangeSlice(a, u);
  const int64_t index = std::clamp<int64_t>(std::lround(Get(slice_index_)), 0, u.volume->dims[a] - 1);
  Readout();
  app_.Command("slice " + view + " " + std::string(1, static_cast<char>('x' + a)) + " " + std::to_string(index));
}

void Controls::IsoChanged() {
  const std::string& view = app_.view();
  Units u;
  if (view.empty() || !GetUnits(&u)) return;
  Readout();
  char line[160];
  std::snprintf(line, sizeof line, "iso %s %.6g", view.c_str(), Get(iso_value_) + u.offset);
  app_.Command(line);
}

void Controls::Readout() {
  if (!readout_) return;
  Units u;
  std::string text = "open a volume: the sliders then speak its millimetres and values";
  if (GetUnits(&u)) {
    const Volume& v = *u.volume;
    char units[96], line[512];
    if (u.hu) std::snprintf(units, sizeof units, "values in HU (stored - %g)", u.offset);
    else std::snprintf(units, sizeof units, "values as stored");
    std::snprintf(line, sizeof line,
                  "%s, %s: millimetres from each axis' first face, %s\n"
                  "voxels %lldx%lldx%lld of %.4gx%.4gx%.4g mm; values %.6g..%.6g%s",
                  OrientationCode(u.axes).c_str(), SlicePlane(u.axes).c_str(), units, static_cast<long long>(v.dims[0]),
                  static_cast<long long>(v.dims[1]), static_cast<long long>(v.dims[2]), v.spacing[0], v.spacing[1],
                  v.spacing[2], u.lo - u.offset, u.hi - u.offset, u.hu ? " HU" : "");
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
  plane_at_ = LabelledScale(column, "plane along the axis, mm", 0, 100, 50);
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
  window_width_ = LabelledScale(column, "window width", 1, 100, 100);
  window_level_ = LabelledScale(column, "window level", 0, 100, 50);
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
    // Ranged and titled in the volume's millimetres and values by Sync (here, and when the view's
    // volume changes).
    const char* names[6] = {"cut x from", "cut y from", "cut z from", "cut x to", "cut y to", "cut z to"};
    for (int i = 0; i < 6; ++i) {
      XmString title = XmStringCreateLocalized(const_cast<char*>(names[i]));
      cut_[i] = XtVaCreateManagedWidget(names[i], xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                        0, XmNmaximum, 101, XmNvalue, 0, XmNshowValue, True, XmNtitleString, title,
                                        XmNscaleWidth, 300, nullptr);
      XmStringFree(title);
      XtAddCallback(cut_[i], XmNvalueChangedCallback, OnCutaway, this);
    }
    XmString title = XmStringCreateLocalized(const_cast<char*>("cross section"));
    slice_index_ = XtVaCreateManagedWidget("slice", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                           0, XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, title,
                                           XmNscaleWidth, 300, nullptr);
    XmStringFree(title);
    XtAddCallback(slice_index_, XmNvalueChangedCallback, OnSlice, this);
    XmString iso_title = XmStringCreateLocalized(const_cast<char*>("isosurface"));
    iso_value_ = XtVaCreateManagedWidget("iso", xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum, 0,
                                         XmNmaximum, 100, XmNvalue, 50, XmNshowValue, True, XmNtitleString, iso_title,
                                         XmNscaleWidth, 300, nullptr);
    XmStringFree(iso_title);
    XtAddCallback(iso_value_, XmNvalueChangedCallback, OnIso, this);
    BuildPlane(column);
    BuildSlice(column);
    readout_ = XtVaCreateManagedWidget("readout", xmLabelWidgetClass, column, XmNalignment, XmALIGNMENT_BEGINNING, nullptr);
  }
  Sync();
  Readout();
  XtManageChild(dialog_);
}

std::string Controls::Slider(const std::string& name, const std::string& value) {
  if (!dialog_) Show();
  Sync();
  static const std::map<std::string, int> which = {{"x0", 0}, {"y0", 1}, {"z0", 2}, {"x1", 3}, {"y1", 4}, {"z1", 5}};
  char* end = nullptr;
  const double parsed = std::strtod(value.c_str(), &end);
  if (value.empty() || *end != '\0' || !std::isfinite(parsed)) {
    return "error: slider " + name + ": " + Quote(value, 32) + " is not a number (in the slider's units: mm, HU, a slice, degrees)";
  }
  // Set as a drag would leave it: within the slider's ends, to its step.
  auto set = [&](Widget w) {
    int mn = 0, mx = 0;
    short dec = 0;
    XtVaGetValues(w, XmNminimum, &mn, XmNmaximum, &mx, XmNdecimalPoints, &dec, nullptr);
    const double scaled = std::clamp(parsed * Pow10(dec), static_cast<double>(mn), static_cast<double>(mx));
    XmScaleSetValue(w, static_cast<int>(std::lround(scaled)));
  };
  if (name == "slice") {
    Units u;
    if (GetUnits(&u)) RangeSlice(SliceAxis(), u);
    set(slice_index_);
    SliceChanged();
  } else if (name == "iso") {
    set(iso_value_);
    IsoChanged();
  } else if (name == "tilt1" || name == "tilt2") {
    set(plane_tilt_[name == "tilt1" ? 0 : 1]);
    CutawayChanged();
  } else if (name == "plane") {
    Units u;
    if (GetUnits(&u) && PlaneAxis() >= 0) RangePlane(PlaneAxis(), u);
    set(plane_at_);
    CutawayChanged();
  } else if (name == "window" || name == "level") {
    set(name == "window" ? window_width_ : window_level_);
    WindowChanged();
  } else {
    auto it = which.find(name);
    if (it == which.end()) return "error: usage: slider x0|y0|z0|x1|y1|z1|slice|iso|plane|tilt1|tilt2|window|level VALUE";
    set(cut_[it->second]);
    CutawayChanged();
  }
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
