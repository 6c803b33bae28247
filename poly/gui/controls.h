// poly/gui/controls.h — the Controls window (Cutaway > Controls): the cutaway box (six sliders,
// percent of each axis), a cutting plane across one axis (position, two tilts, flip), the cross
// section's axis, index, window and level, and the isovalue. Every change is the command line the
// ASCII interface would type for the main panel's view. Owns its dialog and widgets, created on
// first Show; the App owns it. Xt event-loop thread only; a command's error goes to the status line.
#ifndef SHASTRA_POLY_GUI_CONTROLS_H_
#define SHASTRA_POLY_GUI_CONTROLS_H_

#include "poly/gui/widgets.h"

#include <string>

namespace shastra::poly::gui {

class Controls {
 public:
  explicit Controls(App* app) : app_(*app) {}
  void Show();
  Widget shell() const { return dialog_ ? XtParent(dialog_) : nullptr; }  // null before Show
  // slider NAME VALUE and choose plane|axis|flip VALUE: a slider dragged, a toggle pressed, as
  // a user would (the window opens first); the result line.
  std::string Slider(const std::string& name, const std::string& value);
  std::string Choose(const std::string& name, const std::string& value);

 private:
  // The box of the six sliders (when it is one) and the plane (when one is on), as the view's
  // one cutaway list.
  void CutawayChanged();
  void WindowChanged();
  void SliceChanged();
  void IsoChanged();
  static void OnCutaway(Widget, XtPointer self, XtPointer) { static_cast<Controls*>(self)->CutawayChanged(); }
  static void OnWindow(Widget, XtPointer self, XtPointer) { static_cast<Controls*>(self)->WindowChanged(); }
  static void OnSlice(Widget, XtPointer self, XtPointer) { static_cast<Controls*>(self)->SliceChanged(); }
  static void OnIso(Widget, XtPointer self, XtPointer) { static_cast<Controls*>(self)->IsoChanged(); }
  void BuildPlane(Widget column);
  void BuildSlice(Widget column);
  // The sliders' settings in the volume's own terms: millimetres along each axis, values in HU
  // (a CT, as the transfer function's presets take it) or as stored; on the line under them.
  void Readout();

  App& app_;
  Widget dialog_ = nullptr;
  Widget cut_[6] = {};  // x0, y0, z0, x1, y1, z1 (percent)
  Widget slice_index_ = nullptr, iso_value_ = nullptr;
  Widget plane_axis_[4] = {}, plane_at_ = nullptr, plane_flip_ = nullptr;  // off, x, y, z; % of the axis
  Widget plane_tilt_[2] = {};  // degrees the plane's normal leans toward the next two axes
  Widget slice_axis_[3] = {}, window_width_ = nullptr, window_level_ = nullptr;  // % of the value range
  Widget readout_ = nullptr;  // what the sliders mean in mm and HU
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_CONTROLS_H_
