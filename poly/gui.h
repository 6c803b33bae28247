// poly/gui.h — POLY's Motif GUI (poly/gui.cc): the same engine and commands as the ASCII
// interface, drawn through XS. Returns the exit status (1 when a --script had errors).
#ifndef SHASTRA_POLY_GUI_H_
#define SHASTRA_POLY_GUI_H_

#include <string>

namespace shastra::poly {

int RunGui(int argc, char** argv, const std::string& user, const std::string& script_path);

}  // namespace shastra::poly

#endif  // SHASTRA_POLY_GUI_H_
