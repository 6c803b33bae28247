// poly/gui.h — POLY's Motif GUI (poly/gui.cc): the same engine and commands as the ASCII
// interface, drawn through XS. Returns the exit status (1 when a --script had errors).
#ifndef SHASTRA_POLY_GUI_H_
#define SHASTRA_POLY_GUI_H_

#include <string>

namespace shastra::xdr {
class Client;
}

namespace shastra::poly {

// `position`: "+X+Y" of the main window on the screen ("" lets the window manager choose).
// `kernel_link`: this POLY's registration with its kernel (may be null), watched for the
// invitations the kernel relays.
int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path,
           const std::string& position = "", const std::string& kernel = "", const std::string& secret = "",
           xdr::Client* kernel_link = nullptr);

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_GUI_H_
