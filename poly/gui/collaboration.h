// poly/gui/collaboration.h — the collaboration window (Session > Collaboration window; the
// paper's Figures 7 and 8): create, join or ask to join a session at an address; the
// participants (from `who`) with baton, designee and removal buttons; the selected participant's
// permissions; the kernel directory's users to invite; per-attribute private/shared toggles of
// the view; the chat. Also the invitation and admittance questions (a dialog, or `answer` under
// a script). Owns its dialog, widgets and the pending question; the App owns it. Xt event-loop
// thread only; errors are result lines, shown in the chat and on the status line.
#ifndef SHASTRA_POLY_GUI_COLLABORATION_H_
#define SHASTRA_POLY_GUI_COLLABORATION_H_

#include "poly/gui/widgets.h"

#include <string>
#include <utility>
#include <vector>

namespace shastra::poly {
struct Notice;
}

namespace shastra::poly::gui {

class Collaboration {
 public:
  explicit Collaboration(App* app) : app_(*app) {}
  void Show();
  Widget shell() const { return dialog_ ? XtParent(dialog_) : nullptr; }  // null before Show
  // A session notice: the chat line, the participants again when membership changed, and the
  // question of an invitation or admittance request (a dialog when `ask`).
  void Hear(const Notice& n, bool ask);

  // For the GUI's commands (gui/commands.cc), each giving the result line.
  std::string Directory(const std::string& verb, const std::string& user);  // directory [wait|invite USER]
  std::string Script(const std::string& verb, const std::string& a, const std::string& b);  // collab ...
  std::string Privacy(const std::string& group, const std::string& state);  // privacy GROUP private|shared
  std::string Answer(bool yes);                                     // answer yes|no

 private:
  void ChatLine(const std::string& line);
  // The participant list from `who` ("MODE: user role perms [away] [baton] [holds ...] [at ...]; ...").
  void RefreshPeople();
  bool WhoRows(std::string* mode, std::vector<std::string>* rows);
  std::string SelectedParticipant();
  std::string InviteSelected();
  std::string RefreshDirectory();
  std::string SetPermissions(bool as_default);
  std::string TogglePermissions();
  std::string SessionButton(const std::string& verb);
  void LoadPrivacy();
  void Ask(const std::string& question, const std::string& yes_label, const std::string& yes,
           const std::string& no_label, const std::string& no);
  Widget List(const char* name, int rows, Widget above);
  Widget BuildSessionRows();
  Widget BuildPermissions(Widget above);
  static void CollabCommand(Widget w, XtPointer self, XtPointer);
  static void PrivacyChanged(Widget w, XtPointer self, XtPointer);
  static void ParticipantSelected(Widget, XtPointer self, XtPointer);
  static void TalkActivate(Widget w, XtPointer self, XtPointer);

  App& app_;
  Widget dialog_ = nullptr, people_ = nullptr, chat_ = nullptr, talk_ = nullptr;
  Widget directory_ = nullptr;        // the kernel directory's users, to invite
  Widget session_address_ = nullptr;  // HOST:PORT for Create, Join and Request
  Widget session_code_ = nullptr;     // the invitation code, for Join
  Widget perm_[4] = {};               // access, browse, modify, copy of the selected participant
  Widget privacy_[4] = {};            // per-attribute shared/private toggles
  // The commands of the last invitation or admittance question (yes, no), for `answer`.
  std::pair<std::string, std::string> pending_;
};

}  // namespace shastra::poly::gui

#endif  // SHASTRA_POLY_GUI_COLLABORATION_H_
