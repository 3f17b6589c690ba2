// Reading a request's JSON body, and quoting what a request sent inside the service's messages.
#pragma once

#include <cstddef>
#include <string>

#include <nlohmann/json.hpp>

namespace grevit::service {

// Arrays and objects nested deeper than this are refused: no request field needs more than 3,
// and deep values would cost recursion (nlohmann's dump) wherever they are shown.
constexpr size_t kMaxRequestDepth = 16;

// Parses a request body. Throws RequestError(400) naming what is wrong for malformed JSON, a
// number out of range (1e400), nesting deeper than `max_depth`, or a key repeated in one object
// (which of the two a reader keeps is not defined by JSON; the service takes neither). Linear in
// the body's size: a first pass checks (nlohmann's SAX parser, which does not recurse), the
// second builds the value.
nlohmann::json parse_request_json(const std::string& body, size_t max_depth = kMaxRequestDepth);

// A string as a JSON string literal, control characters (NUL included) escaped and invalid
// UTF-8 replaced, cut at 80 characters: how request text appears in messages.
std::string json_quoted(const std::string& s);

}  // namespace grevit::service
