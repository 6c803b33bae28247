// poly/gui_controls.cc — POLY's GUI: the Controls window (cutaway box, cross section, isovalue) and the Render > Options dialog.
#include "poly/gui_internal.h"

namespace shastra::poly::gui {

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

}  // namespace shastra::poly::gui
