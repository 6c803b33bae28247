// poly/gui/widgets.h — what every window of POLY's Motif GUI builds with: the X, Xt and Motif
// headers (after ours: Xlib defines Bool and Status as macros, and Status is undone here) and the
// few widget helpers more than one window uses. Owns nothing; everything runs on the Xt
// event-loop thread; no errors (a missing widget gives "" or nothing).
#ifndef SHASTRA_POLY_GUI_WIDGETS_H_
#define SHASTRA_POLY_GUI_WIDGETS_H_

// Ours before X's: Xlib defines Bool and Status as macros (xdr::Encoder::Bool, shastra::Status).
#include "base/status.h"
#include "xdr/xdr.h"

#include <Xm/CascadeB.h>
#include <Xm/DrawingA.h>
#include <Xm/FileSB.h>
#include <Xm/Form.h>
#include <Xm/Label.h>
#include <Xm/List.h>
#include <Xm/MainW.h>
#include <Xm/MessageB.h>
#include <Xm/PushB.h>
#include <Xm/RowColumn.h>
#include <Xm/Scale.h>
#include <Xm/Separator.h>
#include <Xm/Text.h>
#include <Xm/TextF.h>
#include <Xm/ToggleB.h>
#include <Xm/Xm.h>
// Xlib defines Status as a macro; ours is a class.
#undef Status

#include <string>
#include <vector>

namespace shastra::poly::gui {

class App;

constexpr int kPanel = 512;     // the view panels' size at the start (the main one follows the window)
constexpr int kTfHeight = 128;  // the transfer-function editor under the panel

// A drawing area's size now (a window's border may have changed it), at least 16 x 16.
void AreaSize(Widget w, int* width, int* height);
// A horizontal radio box of toggles labelled `labels`, appended to `toggles`.
Widget Radio(Widget parent, const char* name, const std::vector<const char*>& labels, std::vector<Widget>* toggles);
// A horizontal scale lo..hi at `value`, titled `title`, 300 pixels long.
Widget LabelledScale(Widget parent, const char* title, int lo, int hi, int value);
// A text field's text.
std::string TextOf(Widget w);
// The text of row `i` (0 first) of a Motif list, or "".
std::string ListRow(Widget list, int i);
// The text of a list's selected row, or "".
std::string SelectedRow(Widget list);
// Appends a row to a Motif list.
void ListAdd(Widget list, const std::string& text);
// The pointer a widget carries in XmNuserData (a menu item's command line, a toggle's index).
XtPointer UserData(Widget w);

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_WIDGETS_H_
