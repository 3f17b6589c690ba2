#include "api.h"

#include <new>

#include "request_json.h"

namespace grevit::service {

using nlohmann::json;

const char* const kEndpoints =
    "POST /bins, GET /bins, GET|DELETE /bins/{id}, POST /bins/{id}/place, GET /health";

Reply error_reply(int status, const std::string& message) { return {status, {{"error", message}, {"status", status}}}; }

namespace {

Reply route(BinService& bins, const std::string& method, const std::string& path, const std::string& body,
            const std::function<bool()>& client_gone) {
  if (path == "/health" && method == "GET") return {200, {{"status", "ok"}}};
  if (path == "/bins" && method == "POST") {
    json answer = bins.create(parse_request_json(body));
    return {answer["created"].get<bool>() ? 201 : 200, std::move(answer)};
  }
  if (path == "/bins" && method == "GET") return {200, bins.list()};
  const std::string prefix = "/bins/";
  if (path.compare(0, prefix.size(), prefix) == 0 && path.size() > prefix.size()) {
    const std::string rest = path.substr(prefix.size());
    const size_t slash = rest.find('/');
    const std::string id = rest.substr(0, slash);
    if (slash == std::string::npos && method == "GET") return {200, bins.describe(id)};
    if (slash == std::string::npos && method == "DELETE") {
      bins.remove(id);
      return {200, {{"deleted", id}}};
    }
    if (!id.empty() && rest.substr(slash + 1) == "place" && method == "POST")
      return {200, bins.place(id, parse_request_json(body), client_gone)};
  }
  return error_reply(404, "no endpoint " + method + " " + json_quoted(path) + " (endpoints: " + kEndpoints + ")");
}

}  // namespace

Reply respond(BinService& bins, const std::string& method, const std::string& path, const std::string& body,
              const std::function<bool()>& client_gone) {
  try {
    return route(bins, method, path, body, client_gone);
  } catch (const RequestError& e) {
    return error_reply(e.status(), e.what());
  } catch (const std::bad_alloc&) {
    return error_reply(503, "out of memory while handling the request");
  } catch (const std::exception& e) {
    return error_reply(500, std::string("internal error: ") + e.what());
  }
}

}  // namespace grevit::service
