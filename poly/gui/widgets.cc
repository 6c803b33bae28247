// poly/gui/widgets.cc — the widget helpers of poly/gui/widgets.h.
#include "poly/gui/widgets.h"

#include <algorithm>

namespace shastra::poly::gui {

void AreaSize(Widget w, int* width, int* height) {
  Dimension dw = 0, dh = 0;
  XtVaGetValues(w, XmNwidth, &dw, XmNheight, &dh, nullptr);
  *width = std::max<int>(16, dw), *height = std::max<int>(16, dh);
}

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

std::string ListRow(Widget list, int i) {
  int n = 0;
  XmStringTable items = nullptr;
  if (!list) return "";
  XtVaGetValues(list, XmNitems, &items, XmNitemCount, &n, nullptr);
  if (!items || i < 0 || i >= n) return "";
  char* text = nullptr;
  std::string out;
  if (XmStringGetLtoR(items[i], const_cast<char*>(XmFONTLIST_DEFAULT_TAG), &text) && text) out = text;
  if (text) XtFree(text);
  return out;
}

std::string SelectedRow(Widget list) {
  int* pos = nullptr;
  int count = 0;
  std::string out;
  if (list && XmListGetSelectedPos(list, &pos, &count) && count > 0) out = ListRow(list, pos[0] - 1);
  if (pos) XtFree(reinterpret_cast<char*>(pos));
  return out;
}

void ListAdd(Widget list, const std::string& text) {
  XmString item = XmStringCreateLocalized(const_cast<char*>(text.c_str()));
  XmListAddItem(list, item, 0);
  XmStringFree(item);
}

XtPointer UserData(Widget w) {
  XtPointer data = nullptr;
  XtVaGetValues(w, XmNuserData, &data, nullptr);
  return data;
}

}  // namespace shastra::poly::gui
