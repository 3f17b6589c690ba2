// The service's requests without HTTP: a method, a path and a body in, a status and a JSON body
// out. cmd_serve.cpp puts it on the wire (after its transport checks: limits, Host, token,
// Content-Type); the request fuzzer (fuzz/fuzz_service.cpp) drives it directly.
#pragma once

#include <functional>
#include <string>

#include <nlohmann/json.hpp>

#include "bin_service.h"

namespace grevit::service {

struct Reply {
  int status = 200;
  nlohmann::json body;
};

// The endpoints: POST /bins, GET /bins, GET|DELETE /bins/{id}, POST /bins/{id}/place, GET /health.
// Never throws for a request: a refused one is its 4xx {"error", "status"}, a failure of the
// service (the journal's disk) a 500 naming it.
// `client_gone` (may be null) tells whether the client has left (BinService::place).
Reply respond(BinService& bins, const std::string& method, const std::string& path, const std::string& body,
              const std::function<bool()>& client_gone = nullptr);

// {"error": message, "status": status}.
Reply error_reply(int status, const std::string& message);

// The list of endpoints, for messages.
extern const char* const kEndpoints;

}  // namespace grevit::service
