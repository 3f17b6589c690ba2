// Error type for every bad input the bpp layer can see: bin sizes, block sizes, sequence files,
// dataset names. Messages name the offending value (and the file and line where there is one) and
// what was expected, so the command-line program can print them as they are.
#pragma once

#include <stdexcept>
#include <string>

namespace grevit::bpp {

class InputError : public std::runtime_error {
 public:
  explicit InputError(const std::string& what) : std::runtime_error(what) {}
};

}  // namespace grevit::bpp
