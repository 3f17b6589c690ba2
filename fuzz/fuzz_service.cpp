// Fuzzes the placement service's request handling (examples/grevit/service/api.h: routing, the
// JSON reader with its depth and duplicate-key checks, every field's checks, the bins' decisions)
// without HTTP, on an in-memory service with heuristic policies. Every request must be answered
// with a JSON object: a 2xx, or a 4xx {"error": ..., "status": N}. A 500 (no journal here, so
// nothing may fail inside), a crash, a sanitizer report or an escaping exception is a finding.
//
// Input: the first byte picks what is sent, the rest is the body (or, for byte % 6 == 5, up to 16
// requests, one per line: the line's first byte picks the endpoint, the rest is its body).
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "service/api.h"
#include "service/bin_service.h"

namespace {

using grevit::service::BinService;
using grevit::service::Reply;

void check(const Reply& r) {
  if (r.status < 200 || r.status >= 500 || !r.body.is_object()) std::abort();
  if (r.status >= 400 && (!r.body.contains("error") || !r.body["error"].is_string() || r.body["status"] != r.status))
    std::abort();
  (void)r.body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

Reply send(BinService& bins, uint8_t op, const std::string& body) {
  using grevit::service::respond;
  switch (op % 5) {
    case 0: return respond(bins, "POST", "/bins", body);
    case 1: return respond(bins, "POST", "/bins/b/place", body);
    case 2: return respond(bins, "GET", "/bins/" + body, "");
    case 3: return respond(bins, "DELETE", "/bins/" + body, "");
    default: return respond(bins, "POST", "/bins/" + body + "/place", R"({"block":[1,2,1]})");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  grevit::service::ServiceConfig config;
  config.max_bins = 8;
  BinService bins(config);
  // A bin with a stateful heuristic for the requests to act on.
  check(grevit::service::respond(bins, "POST", "/bins", R"({"bin":[4,4,4],"id":"b","policy":"ems"})"));
  const std::string rest(reinterpret_cast<const char*>(data + 1), size - 1);
  if (data[0] % 6 != 5) {
    check(send(bins, data[0], rest));
  } else {
    size_t at = 0;
    for (int n = 0; n < 16 && at < rest.size(); ++n) {
      size_t end = rest.find('\n', at);
      if (end == std::string::npos) end = rest.size();
      const std::string line = rest.substr(at, end - at);
      if (!line.empty()) check(send(bins, static_cast<uint8_t>(line[0]), line.substr(1)));
      at = end + 1;
    }
  }
  check(grevit::service::respond(bins, "GET", "/bins", ""));
  return 0;
}
