// poly/gui/colour_dialog.cc — the point-colour dialog (poly/gui/colour_dialog.h).
#include "poly/gui/colour_dialog.h"

#include <algorithm>
#include <cmath>

#include "poly/gui/app.h"
#include "poly/gui/main_window.h"
#include "poly/gui/tf_editor.h"

namespace shastra::poly::gui {

void ColourDialog::LoadScales() {
  const TfPoint* p = app_.tf().selected_point();
  if (!dialog_ || !p) return;
  uint8_t rgb[3] = {p->rgb[0], p->rgb[1], p->rgb[2]};
  if (!p->has_color) {
    if (auto s = app_.engine().ViewSettings(app_.view(), 8, 8); s.ok()) {
      const auto c = s->tf.Color(p->value);
      for (int i = 0; i < 3; ++i) rgb[i] = static_cast<uint8_t>(std::lround(std::clamp(c[i], 0.0, 1.0) * 255));
    }
  }
  for (int i = 0; i < 3; ++i) XmScaleSetValue(scale_[i], rgb[i]);
}

void ColourDialog::Changed(bool drag) {
  TfPoint* p = app_.tf().selected_point();
  if (!p) return;
  for (int i = 0; i < 3; ++i) {
    int v = 0;
    XmScaleGetValue(scale_[i], &v);
    p->rgb[static_cast<size_t>(i)] = static_cast<uint8_t>(v);
  }
  p->has_color = true;
  if (drag) {
    app_.tf().Preview();
    return;
  }
  app_.tf().Commit();
}

void ColourDialog::Show(bool open) {
  if (!open && (!dialog_ || !XtIsManaged(dialog_))) return;
  if (app_.tf().selected() < 0) {
    app_.main().SetStatus("click a point of the transfer-function editor first (middle-click one to colour it)");
    return;
  }
  if (!dialog_) {
    dialog_ = XmCreateFormDialog(app_.top(), const_cast<char*>("pointcolour"), nullptr, 0);
    XtVaSetValues(dialog_, XmNautoUnmanage, False, nullptr);
    XtVaSetValues(XtParent(dialog_), XmNtitle, "Point colour", nullptr);
    app_.PlaceBeside(dialog_, app_.main().panel_height());  // beside the TF editor, not over the view
    Widget column = XtVaCreateManagedWidget("column", xmRowColumnWidgetClass, dialog_, XmNtopAttachment, XmATTACH_FORM,
                                            XmNleftAttachment, XmATTACH_FORM, XmNrightAttachment, XmATTACH_FORM,
                                            XmNbottomAttachment, XmATTACH_FORM, nullptr);
    const char* names[3] = {"red", "green", "blue"};
    for (int i = 0; i < 3; ++i) {
      XmString title = XmStringCreateLocalized(const_cast<char*>(names[i]));
      scale_[i] = XtVaCreateManagedWidget(names[i], xmScaleWidgetClass, column, XmNorientation, XmHORIZONTAL, XmNminimum,
                                          0, XmNmaximum, 255, XmNshowValue, True, XmNtitleString, title, XmNscaleWidth,
                                          256, nullptr);
      XmStringFree(title);
      XtAddCallback(scale_[i], XmNvalueChangedCallback,
                    [](Widget, XtPointer self, XtPointer) { static_cast<ColourDialog*>(self)->Changed(false); }, this);
      XtAddCallback(scale_[i], XmNdragCallback,
                    [](Widget, XtPointer self, XtPointer) { static_cast<ColourDialog*>(self)->Changed(true); }, this);
    }
    Widget preset = XtVaCreateManagedWidget("Preset colour", xmPushButtonWidgetClass, column, nullptr);
    XtAddCallback(preset, XmNactivateCallback, [](Widget, XtPointer data, XtPointer) {
      auto* self = static_cast<ColourDialog*>(data);
      TfPoint* p = self->app_.tf().selected_point();
      if (!p) return;
      p->has_color = false;
      self->app_.tf().Commit();
      self->LoadScales();
    }, this);
    Widget close = XtVaCreateManagedWidget("Close", xmPushButtonWidgetClass, column, nullptr);
    XtAddCallback(close, XmNactivateCallback,
                  [](Widget, XtPointer self, XtPointer) { XtUnmanageChild(static_cast<ColourDialog*>(self)->dialog_); }, this);
  }
  LoadScales();
  XtManageChild(dialog_);
}

}  // namespace shastra::poly::gui
