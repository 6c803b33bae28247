// poly/gui/controls.h — the Controls window (Cutaway > Controls): the cutaway box (six sliders,
// millimetres along each axis), a cutting plane across one axis (position in mm, two tilts, flip),
// the cross section's axis, slice, window and level and the isovalue (in HU for a CT, else as
// stored); each axis titled with the patient direction it runs toward. Every change is the command line the
// ASCII interface would type for the main panel's view. Owns its dialog and widgets, created on
// first Show; the App owns it. Xt event-loop thread only; a command's error goes to the status line.
#ifndef SHASTRA_POLY_GUI_CONTROLS_H_
#define SHASTRA_POLY_GUI_CONTROLS_H_

#include "poly/gui/widgets.h"

#include <memory>
#include <string>

#include "volume/volume.h"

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
  // Ranges and titles the sliders in the view's units (mm from each axis' first face, HU or
  // stored values, slice numbers) when its volume, orientation or value range changed (nothing
  // before the window is first shown).
  void Sync();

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
  // What the sliders speak for the main panel's view: its volume, the patient directions of its
  // axes, its value range and whether values are shown in HU (a CT preset: stored - offset).
  struct Units {
    std::shared_ptr<const Volume> volume;
    Axes axes{};
    double lo = 0, hi = 1, offset = 0;
    bool hu = false;
  };
  bool GetUnits(Units* u) const;  // false without a volume
  void RangePlane(int axis, const Units& u);
  void RangeSlice(int axis, const Units& u);
  int PlaneAxis() const;  // -1: no plane
  int SliceAxis() const;
  // The volume's orientation, voxel size and value range, and how values are shown, on the line
  // under the sliders.
  void Readout();

  App& app_;
  Widget dialog_ = nullptr;
  Widget cut_[6] = {};  // x0, y0, z0, x1, y1, z1 (mm from each axis' first face)
  Widget slice_index_ = nullptr, iso_value_ = nullptr;
  Widget plane_axis_[4] = {}, plane_at_ = nullptr, plane_flip_ = nullptr;  // off, x, y, z; mm along the axis
  Widget plane_tilt_[2] = {};  // degrees the plane's normal leans toward the next two axes
  Widget slice_axis_[3] = {}, window_width_ = nullptr, window_level_ = nullptr;  // HU or stored values
  Widget readout_ = nullptr;  // the volume's orientation, voxels and values
  std::string synced_;        // what Sync ranged the sliders for
  int plane_axis_ranged_ = -1, slice_axis_ranged_ = -1;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_CONTROLS_H_
