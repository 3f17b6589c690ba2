#include "request_json.h"

#include <set>
#include <vector>

#include "bin_service.h"

namespace grevit::service {

using nlohmann::json;

namespace {

// Checks depth and duplicate keys while nlohmann's parser walks the text; builds nothing.
class RequestChecker : public json::json_sax_t {
 public:
  explicit RequestChecker(size_t max_depth) : max_depth_(max_depth) {}
  const std::string& error() const { return error_; }

  bool null() override { return true; }
  bool boolean(bool) override { return true; }
  bool number_integer(number_integer_t) override { return true; }
  bool number_unsigned(number_unsigned_t) override { return true; }
  bool number_float(number_float_t, const string_t&) override { return true; }
  bool string(string_t&) override { return true; }
  bool binary(binary_t&) override { return true; }
  bool start_object(std::size_t) override { return open(); }
  bool key(string_t& k) override {
    if (levels_.back().insert(k).second) return true;
    error_ = "the key " + json_quoted(k) + " appears twice in one object";
    return false;
  }
  bool end_object() override { return close(); }
  bool start_array(std::size_t) override { return open(); }
  bool end_array() override { return close(); }
  bool parse_error(std::size_t, const std::string&, const nlohmann::detail::exception& e) override {
    error_ = std::string("malformed JSON body: ") + e.what();
    return false;
  }

 private:
  bool open() {
    if (levels_.size() >= max_depth_) {
      error_ = "the JSON body nests arrays and objects deeper than " + std::to_string(max_depth_) + " levels";
      return false;
    }
    levels_.emplace_back();
    return true;
  }
  bool close() {
    levels_.pop_back();
    return true;
  }

  size_t max_depth_;
  std::vector<std::set<std::string>> levels_;
  std::string error_;
};

}  // namespace

json parse_request_json(const std::string& body, size_t max_depth) {
  RequestChecker checker(max_depth);
  if (!json::sax_parse(body, &checker)) throw RequestError(400, checker.error());
  return json::parse(body);
}

std::string json_quoted(const std::string& s) {
  std::string q = json(s).dump(-1, ' ', false, json::error_handler_t::replace);
  return q.size() > 80 ? q.substr(0, 76) + "...\"" : q;
}

}  // namespace grevit::service
