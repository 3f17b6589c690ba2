// Helpers the test programs share: the message of an expected exception, and substring search.
#pragma once

#include <gtest/gtest.h>

#include <string>

namespace grevit::test {

// Runs f, expects an exception of type E and returns its message (empty, with a test failure,
// when none is thrown).
template <typename E, typename F>
std::string error_message(F f) {
  try {
    f();
  } catch (const E& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected an exception";
  return "";
}

inline bool contains(const std::string& s, const std::string& part) { return s.find(part) != std::string::npos; }

}  // namespace grevit::test
