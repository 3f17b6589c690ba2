#include "bin_service.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <mutex>

#include "bpp/agent/network.h"
#include "bpp/environment.h"
#include "bpp/error.h"
#include "bpp/policy.h"
#include "bpp/agent/agent.h"
#include "bpp/agent/expectimax_planner.h"
#include "bpp/agent/planner.h"
#include "bpp/agent/rollout_planner.h"
#include "journal.h"
#include "millimetres.h"
#include "policies.h"
#include "request_json.h"

namespace grevit::service {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::vector<std::string> kCreateFields = {"id",          "bin",         "orientations", "stability",
                                                "policy",      "model",       "any_stability", "lookahead",
                                                "futures",     "top_actions", "expansions",   "q_weight",
                                                "exploration", "rollout_policy", "resolution_mm", "depth",
                                                "q_mix",       "symmetries",  "leaf_symmetries", "search",
                                                "lazy_nodes",  "lazy_group",  "leaves_per_call", "tree_symmetries", "beam"};

// The policies that play a model: the critic greedily or in its planners, and grevit-plan.
bool plays_a_model(const std::string& policy) { return policy == "grevit" || policy == "grevit-plan"; }
const std::vector<std::string> kPlaceFields = {"block", "preview", "step"};

std::string join(const std::vector<std::string>& items) {
  std::string s;
  for (const auto& i : items) s += (s.empty() ? "" : ", ") + i;
  return s;
}

void require_object(const json& request, const std::vector<std::string>& fields, const std::string& what) {
  if (!request.is_object()) throw RequestError(400, what + ": the body must be a JSON object");
  for (const auto& [key, value] : request.items()) {
    (void)value;
    if (std::find(fields.begin(), fields.end(), key) == fields.end())
      throw RequestError(400, what + ": unknown field " + json_quoted(key) + "; valid fields: " + join(fields));
  }
}

// A value as it appears in a message: its JSON (control characters escaped, so no NUL cuts the
// message short), cut at 80 characters.
std::string shown(const json& v) {
  std::string s = v.dump(-1, ' ', false, json::error_handler_t::replace);
  return s.size() > 80 ? s.substr(0, 77) + "..." : s;
}

using Models = std::map<std::string, BinService::Model>;

std::string model_names(const Models& models) {
  std::string s;
  for (const auto& [name, m] : models) s += (s.empty() ? "" : ", ") + name;
  return s;
}

// An integer field in [lo, hi] (a JSON number without a fraction).
long integer(const json& v, const std::string& name, long lo, long hi) {
  if (!v.is_number_integer())
    throw RequestError(400, "\"" + name + "\" must be an integer, got " + std::string(v.type_name()) + " " + shown(v));
  const long x = v.is_number_unsigned() ? static_cast<long>(std::min<uint64_t>(v.get<uint64_t>(), 1UL << 62))
                                        : v.get<long>();
  if (x < lo || x > hi)
    throw RequestError(400, "\"" + name + "\" " + shown(v) + " is out of range: expected " + std::to_string(lo) +
                                ".." + std::to_string(hi));
  return x;
}

// [x, y, z]: a bin's sides (x and y 1..100, z 1..255).
std::array<int, 3> triple(const json& v, const std::string& name) {
  if (!v.is_array() || v.size() != 3)
    throw RequestError(400, "\"" + name + "\" must be an array of three integers [x, y, z], got " + shown(v));
  std::array<int, 3> t{};
  const long hi[3] = {bpp::kMaxBinSide, bpp::kMaxBinSide, bpp::kMaxBinHeight};
  for (size_t i = 0; i < 3; ++i) t[i] = static_cast<int>(integer(v[i], name + "[" + std::to_string(i) + "]", 1, hi[i]));
  return t;
}

// [a, b, c] or [a, b, c, density]: a block's sides (1..255) and its density (a positive number, 1
// when left out; the pct stability rule weighs it).
bpp::Block block_of(const json& v, const std::string& name, const bpp::Bin& bin, int orientations) {
  if (!v.is_array() || (v.size() != 3 && v.size() != 4))
    throw RequestError(400, "\"" + name + "\" must be a block [a, b, c] or [a, b, c, density], got " + shown(v));
  bpp::Block b;
  int* sides[3] = {&b.x, &b.y, &b.z};
  for (size_t i = 0; i < 3; ++i)
    *sides[i] = static_cast<int>(integer(v[i], name + "[" + std::to_string(i) + "]", 1, bpp::kMaxBlockSide));
  if (v.size() == 4) {
    if (!v[3].is_number() || !std::isfinite(v[3].get<double>()) || !(v[3].get<double>() > 0))
      throw RequestError(400, "\"" + name + "[3]\", the density, must be a positive number, got " + shown(v[3]));
    b.density = v[3].get<double>();
  }
  for (int o = 0; o < orientations; ++o) {
    const bpp::Dims d = bpp::oriented(b, o);
    if (d.w <= bin.X && d.l <= bin.Y && d.h <= bin.Z) return b;
  }
  throw RequestError(422, "\"" + name + "\" " + shown(v) + " fits the empty " + bpp::to_string(bin) + " bin in none of its " +
                              std::to_string(orientations) + " orientations");
}

// [x, y, z] in millimetres: three numbers (positive and finite: bin_cells and box_cells check).
std::array<double, 3> mm_triple(const json& v, const std::string& name, size_t extra_allowed = 0) {
  if (!v.is_array() || v.size() < 3 || v.size() > 3 + extra_allowed)
    throw RequestError(400, "\"" + name + "\" must be an array of three numbers of millimetres [x, y, z]" +
                                (extra_allowed ? std::string(" (and a density)") : std::string()) + ", got " + shown(v));
  std::array<double, 3> t{};
  for (size_t i = 0; i < 3; ++i) {
    if (!v[i].is_number())
      throw RequestError(400, "\"" + name + "[" + std::to_string(i) + "]\" must be a positive number of millimetres, got " +
                                  shown(v[i]));
    t[i] = v[i].get<double>();
  }
  return t;
}

json triple_json(int a, int b, int c) { return json::array({a, b, c}); }
// A block as requests give it: [a, b, c], and its density when it is not 1.
json block_json(const bpp::Block& b) {
  json j = json::array({b.x, b.y, b.z});
  if (b.density != 1.0) j.push_back(b.density);
  return j;
}

}  // namespace

// One open bin: its policy, heightmap, decisions so far and journal.
class BinSession {
 public:
  // Builds the bin from a create request (or a journal's create record): settings checked, policy
  // made. `default_model` names the model of a "grevit" bin that names none (empty: it must);
  // `max_budget` bounds the planner settings' product.
  BinSession(std::string id, const json& request, const Models& models, const std::string& default_model,
             long max_budget, double decision_timeout_s)
      : id_(std::move(id)), decision_timeout_(std::chrono::duration<double>(decision_timeout_s)) {
    require_object(request, kCreateFields, "POST /bins");
    if (!request.contains("bin")) throw RequestError(400, "POST /bins: missing field \"bin\": [X, Y, Z] (X and Y 1..100, Z 1..255)");
    if (request.contains("resolution_mm")) {
      // A bin and boxes in millimetres on a grid of resolution_mm (millimetres.h).
      const json& r = request["resolution_mm"];
      if (!r.is_number())
        throw RequestError(400, "\"resolution_mm\" must be a positive number of millimetres per cell, got " + shown(r));
      resolution_mm_ = r.get<double>();
      try {
        cli::check_resolution_mm(resolution_mm_, "resolution_mm");
        bin_mm_ = mm_triple(request["bin"], "bin");
        bin_ = cli::bin_cells(bin_mm_, resolution_mm_, "bin");
      } catch (const bpp::InputError& e) {
        throw RequestError(400, e.what());
      }
    } else {
      const auto b = triple(request["bin"], "bin");
      bin_ = bpp::Bin{b[0], b[1], b[2]};
    }
    if (request.contains("stability")) {
      const json& r = request["stability"];
      if (!r.is_string()) throw RequestError(400, "\"stability\" must be a string (zhao, pct or none), got " + shown(r));
      try {
        bin_.stability = bpp::parse_stability(r.get<std::string>());
      } catch (const bpp::InputError& e) {
        throw RequestError(400, std::string("\"stability\": ") + e.what());
      }
    }
    bool any_stability = false;
    if (request.contains("any_stability")) {
      if (!request["any_stability"].is_boolean())
        throw RequestError(400, "\"any_stability\" must be true or false, got " + shown(request["any_stability"]));
      any_stability = request["any_stability"].get<bool>();
    }
    orientations_ = 6;
    if (request.contains("orientations")) {
      orientations_ = static_cast<int>(integer(request["orientations"], "orientations", 2, 6));
      if (orientations_ != 2 && orientations_ != 6)
        throw RequestError(400, "\"orientations\" " + std::to_string(orientations_) + ": expected 6 or 2");
    }
    policy_name_ = "hm-full";
    if (request.contains("policy")) {
      if (!request["policy"].is_string()) throw RequestError(400, "\"policy\" must be a string, got " + shown(request["policy"]));
      policy_name_ = request["policy"].get<std::string>();
    }
    const auto names = cli::policy_names();
    if (std::find(names.begin(), names.end(), policy_name_) == names.end())
      throw RequestError(400, "unknown policy " + json_quoted(policy_name_) + "; valid policies: " + join(names));

    // The policy settings, as the eval flags of the same names.
    std::vector<std::pair<std::string, std::string>> flag_values;
    for (const auto& [key, value] : request.items()) {
      if (key == "id" || key == "bin" || key == "orientations" || key == "policy" || key == "stability" ||
          key == "any_stability" || key == "resolution_mm")
        continue;
      if (!plays_a_model(policy_name_))
        throw RequestError(400, json_quoted(key) + " is a setting of the grevit and grevit-plan policies; heuristic " +
                                    json_quoted(policy_name_) + " takes none");
      const bool text = key == "model" || key == "rollout_policy";
      if (text != value.is_string() || (!text && !value.is_number()))
        throw RequestError(400, json_quoted(key) + " must be " + (text ? "a string" : "a number") + ", got " + shown(value));
      options_[key] = value;
      // The model is chosen by name, never read from a path here: it is passed to the policy.
      if (key != "model") flag_values.emplace_back(key, value.is_string() ? value.get<std::string>() : value.dump());
    }
    const BinService::Model* model = nullptr;
    if (plays_a_model(policy_name_)) {
      if (!options_.contains("model")) {
        if (default_model.empty())
          throw RequestError(400, "policy " + json_quoted(policy_name_) + " needs \"model\", the name of a model of "
                                  "this service, but it was started without --model NAME=FILE");
        options_["model"] = default_model;
      }
      const std::string name = options_["model"].get<std::string>();
      const auto it = models.find(name);
      if (it == models.end())
        throw RequestError(400, "unknown model " + json_quoted(name) + "; " +
                                    (models.empty() ? "this service has no models (start it with --model NAME=FILE)"
                                                    : "models of this service: " + model_names(models)));
      model = &it->second;
      if (model->stability != bin_.stability && !any_stability)
        throw RequestError(400, "model " + json_quoted(name) + " was trained under the " +
                                    bpp::stability_name(model->stability) + " stability rule, not " +
                                    bpp::stability_name(bin_.stability) + "; send \"any_stability\": true to use it anyway");
      if (any_stability) options_["any_stability"] = true;
    }
    try {
      const cli::Flags flags = cli::policy_options(flag_values, "serve");
      if (model) check_budget(policy_name_, flags, max_budget);
      policy_ = model ? cli::make_policy(policy_name_, flags, model->network, model->items)
                      : cli::make_policy(policy_name_, flags);
      if (const std::string why = model ? model->network->config().cannot_read(bin_) : ""; !why.empty())
        throw RequestError(400, "model " + json_quoted(options_["model"].get<std::string>()) + ": " + why);
    } catch (const cli::UsageError& e) {
      throw RequestError(400, e.what());
    } catch (const bpp::InputError& e) {
      throw RequestError(400, e.what());
    }
    state_ = bpp::State(bin_);
    mask_.resize(static_cast<size_t>(bin_.num_actions()));
    policy_->reset(bin_, orientations_);
    // The planners stop a decision on request; the session stays at one address (shared_ptr).
    if (auto* p = dynamic_cast<bpp::agent::RolloutPlanner*>(policy_.get())) p->set_stop([this] { return should_stop(); });
    if (auto* p = dynamic_cast<bpp::agent::MctsPlanner*>(policy_.get())) p->set_stop([this] { return should_stop(); });
    if (auto* p = dynamic_cast<bpp::agent::ExpectimaxPlanner*>(policy_.get())) p->set_stop([this] { return should_stop(); });
  }

  std::mutex& mutex() { return mutex_; }
  const std::string& id() const { return id_; }
  void set_id(std::string id) { id_ = std::move(id); }
  void mark_deleted() { deleted_ = true; }

  json create_record() const {
    json r = {{"type", "create"}, {"id", id_}, {"bin", triple_json(bin_.X, bin_.Y, bin_.Z)},
              {"orientations", orientations_}, {"policy", policy_name_}};
    if (millimetres()) {  // as given: the replay converts them again, to the same cells
      r["bin"] = json::array({bin_mm_[0], bin_mm_[1], bin_mm_[2]});
      r["resolution_mm"] = resolution_mm_;
    }
    if (bin_.stability != bpp::Stability::Zhao) r["stability"] = bpp::stability_name(bin_.stability);  // absent: zhao
    for (const auto& [k, v] : options_.items()) r[k] = v;
    return r;
  }

  void attach_journal(std::unique_ptr<JournalWriter> journal) { journal_ = std::move(journal); }

  // Places one block. Called with mutex() held.
  json place(const json& request, const std::function<bool()>& client_gone) {
    if (deleted_) throw RequestError(404, "no bin \"" + id_ + "\" (it was deleted)");
    require_object(request, kPlaceFields, "POST /bins/" + id_ + "/place");
    if (!request.contains("block")) throw RequestError(400, "missing field \"block\": [a, b, c]");
    const Box box = box_of(request["block"], "block");
    const bpp::Block& block = box.cells;
    const size_t steps = placements_.size() + (closed_ ? 1 : 0);
    if (request.contains("step")) {
      const size_t step = static_cast<size_t>(integer(request["step"], "step", 0, 1L << 40));
      if (step < steps) return repeat(step, box);
      if (step > steps)
        throw RequestError(409, "\"step\" " + std::to_string(step) + " is ahead of bin \"" + id_ + "\", which has had " +
                                    std::to_string(steps) + " block(s): expected step " + std::to_string(steps));
    }
    if (closed_) throw RequestError(409, "bin \"" + id_ + "\" is closed (a block fitted nowhere); create a new bin");
    std::vector<bpp::Block> preview;
    if (request.contains("preview")) {
      const json& p = request["preview"];
      if (!p.is_array()) throw RequestError(400, "\"preview\" must be an array of blocks [[a, b, c], ...], got " + shown(p));
      if (p.size() > max_preview_)
        throw RequestError(400, "\"preview\" has " + std::to_string(p.size()) + " blocks; at most " +
                                    std::to_string(max_preview_) + " are accepted");
      for (size_t i = 0; i < p.size(); ++i)
        preview.push_back(box_of(p[i], "preview[" + std::to_string(i) + "]").cells);
    }

    // Decide as bpp::run_episode does.
    int action = bpp::kNoPlacement;
    if (bpp::feasibility_mask(state_, block, orientations_, mask_.data()) > 0) {
      if (policy_->lookahead() > 1)
        policy_->preview(preview.data(), std::min(preview.size(), static_cast<size_t>(policy_->lookahead() - 1)));
      deadline_ = std::chrono::steady_clock::now() +
                  std::chrono::duration_cast<std::chrono::steady_clock::duration>(decision_timeout_);
      client_gone_ = client_gone;
      stopped_ = Stop::No;
      action = policy_->choose(state_, block, mask_.data());
      client_gone_ = nullptr;
      if (stopped_ == Stop::Timeout)
        throw RequestError(503, "the decision was stopped after " + json(decision_timeout_.count()).dump() +
                                    " s (the service's --decision-timeout); nothing was placed: lower the planner "
                                    "settings of bin " + json_quoted(id_));
      if (stopped_ == Stop::ClientGone)
        throw RequestError(408, "the client left during the decision; it was stopped and nothing was placed");
      if (action != bpp::kNoPlacement && (action < 0 || action >= bin_.num_actions() || !mask_[static_cast<size_t>(action)]))
        throw std::logic_error("policy '" + policy_->name() + "' chose infeasible action " + std::to_string(action));
    }
    json record = {{"type", action == bpp::kNoPlacement ? "close" : "place"},
                   {"step", steps},
                   {"block", box_json(box)}};
    if (action != bpp::kNoPlacement) record["action"] = action;
    if (journal_) journal_->append(record);  // synced before anything is applied or answered
    apply(box, action);
    return answer(steps);
  }

  // Re-applies one journalled decision (no policy decision). Throws bpp::InputError when the
  // record does not fit the bin's state (a journal from elsewhere, or damaged).
  void replay(const json& record, const std::string& where) {
    const size_t steps = placements_.size() + (closed_ ? 1 : 0);
    try {
      const std::string type = record.at("type").get<std::string>();
      if (closed_ || (type != "place" && type != "close") || record.at("step").get<size_t>() != steps)
        throw std::runtime_error("expected a place or close record of step " + std::to_string(steps));
      const Box box = box_of(record.at("block"), "block");
      const bpp::Block& block = box.cells;
      int action = bpp::kNoPlacement;
      if (type == "place") {
        action = record.at("action").get<int>();
        bpp::feasibility_mask(state_, block, orientations_, mask_.data());
        if (action < 0 || action >= bin_.num_actions() || !mask_[static_cast<size_t>(action)])
          throw std::runtime_error("action " + std::to_string(action) + " is not feasible here");
      }
      apply(box, action);
    } catch (const std::exception& e) {
      throw bpp::InputError(where + ": journal record " + record.dump() + " cannot be replayed: " + e.what());
    }
  }

  size_t placed() const { return placements_.size(); }

  json describe() const {
    json heightmap = json::array();
    for (int x = 0; x < bin_.X; ++x) {
      json row = json::array();
      for (int y = 0; y < bin_.Y; ++y) row.push_back(state_.height(x, y));
      heightmap.push_back(std::move(row));
    }
    json placements = json::array();
    for (size_t s = 0; s < placements_.size(); ++s) placements.push_back(placement_json(s));
    json d = create_record();
    d.erase("type");
    d["heightmap"] = std::move(heightmap);
    d["placements"] = std::move(placements);
    d["ratio"] = ratio();
    if (millimetres()) {
      d["bin_cells"] = triple_json(bin_.X, bin_.Y, bin_.Z);
      d["ratio_mm"] = ratio_mm();
    }
    d["closed"] = closed_;
    d["steps"] = placements_.size() + (closed_ ? 1 : 0);
    return d;
  }

  json summary() const {
    return {{"id", id_}, {"policy", policy_name_}, {"placed", placements_.size()}, {"ratio", ratio()}, {"closed", closed_}};
  }

  bool deleted() const { return deleted_; }

  // Removes the bin's journal and marks the bin deleted; `dir_fd` is the journal folder. When the
  // file cannot be removed the bin is left as it was and std::runtime_error says why (the bin
  // would come back on a restart). Called with mutex() held.
  void remove_journal(int dir_fd) {
    if (journal_) {
      const std::string name = fs::path(journal_->path()).filename().string();
      if (::unlinkat(dir_fd, name.c_str(), 0) != 0 && errno != ENOENT)
        throw std::runtime_error("cannot remove the journal of bin " + json_quoted(id_) + " (" + name +
                                 "): " + std::strerror(errno) + "; the bin is kept");
      journal_.reset();
    }
    deleted_ = true;
  }

  void set_max_preview(size_t n) { max_preview_ = n; }

 private:
  enum class Stop { No, Timeout, ClientGone };

  // The planner's question, from its threads, during a decision.
  bool should_stop() {
    if (stopped_ != Stop::No) return true;
    if (std::chrono::steady_clock::now() >= deadline_) stopped_ = Stop::Timeout;
    else if (client_gone_ && client_gone_()) stopped_ = Stop::ClientGone;
    return stopped_ != Stop::No;
  }

  // The planner's work per decision is about the product of its settings (each range-checked
  // alone by the flags): refused above `max_budget`.
  static void check_budget(const std::string& policy, const cli::Flags& flags, long max_budget) {
    long budget = 1;
    std::string what;
    if (policy == "grevit-plan") {
      const auto c = cli::expectimax_planner_config(flags);
      budget = static_cast<long>(c.candidates) * c.futures * c.depth * c.leaf_symmetries * c.beam;
      what = "top_actions " + std::to_string(c.candidates) + " x futures " + std::to_string(c.futures) + " x depth " +
             std::to_string(c.depth) + " x leaf_symmetries " + std::to_string(c.leaf_symmetries) + " x beam " +
             std::to_string(c.beam);
    } else if (cli::uses_rollout_planner(flags)) {
      const auto c = cli::rollout_planner_config(flags);
      budget = static_cast<long>(c.lookahead) * c.candidates * c.futures;
      what = "lookahead " + std::to_string(c.lookahead) + " x top_actions " + std::to_string(c.candidates) +
             " x futures " + std::to_string(c.futures);
    } else {
      // Eager: each expansion evaluates top_actions children; lazy: each new node up to lazy_group
      // states; either at tree_symmetries times the critic's work.
      const auto c = cli::planner_config(flags);
      const bool lazy = c.lazy_nodes > 0;
      const long per_node = lazy ? static_cast<long>(c.lazy_nodes) * c.lazy_group : static_cast<long>(c.expansions) * c.top_actions;
      if (c.lookahead > 1) budget = static_cast<long>(c.lookahead) * per_node * c.symmetries;
      what = "lookahead " + std::to_string(c.lookahead) +
             (lazy ? " x lazy_nodes " + std::to_string(c.lazy_nodes) + " x lazy_group " + std::to_string(c.lazy_group)
                   : " x expansions " + std::to_string(c.expansions) + " x top_actions " + std::to_string(c.top_actions)) +
             " x tree_symmetries " + std::to_string(c.symmetries);
    }
    if (budget > max_budget)
      throw RequestError(400, "the planner settings cost " + what + " = " + std::to_string(budget) +
                                  " per decision; this service allows at most " + std::to_string(max_budget) +
                                  " (--max-decision-budget)");
  }

  // A block as a request gives it: its cells, and in a millimetre bin its sides in millimetres
  // (what the journal records and a retry is compared by).
  struct Box {
    bpp::Block cells;
    std::array<double, 3> mm{};
    bool operator==(const Box&) const = default;
  };

  bool millimetres() const { return resolution_mm_ > 0; }

  // [a, b, c] or [a, b, c, density]: in cells, or in millimetres rounded up to cells
  // (millimetres.h); either way it must fit the empty bin in an allowed orientation (422).
  Box box_of(const json& v, const std::string& name) const {
    if (!millimetres()) return Box{block_of(v, name, bin_, orientations_), {}};
    Box box;
    box.mm = mm_triple(v, name, 1);
    std::array<int, 3> cells{};
    try {
      cells = cli::box_cells(box.mm, resolution_mm_, name);
    } catch (const bpp::InputError& e) {
      throw RequestError(400, e.what());
    }
    json in_cells = triple_json(cells[0], cells[1], cells[2]);
    if (v.size() == 4) in_cells.push_back(v[3]);
    try {
      box.cells = block_of(in_cells, name, bin_, orientations_);
    } catch (const RequestError& e) {
      if (e.status() != 422) throw RequestError(e.status(), std::string(e.what()) + " (in millimetres)");
      throw RequestError(422, "\"" + name + "\" " + cli::mm_text(box.mm) + " (" + std::to_string(cells[0]) + "x" +
                                  std::to_string(cells[1]) + "x" + std::to_string(cells[2]) + " cells of " +
                                  json(resolution_mm_).dump() + " mm, rounded up) fits the empty bin " +
                                  cli::mm_text(bin_mm_) + " (" + bpp::to_string(bin_) + " cells) in none of its " +
                                  std::to_string(orientations_) + " orientations");
    }
    return box;
  }

  json box_json(const Box& box) const {
    if (!millimetres()) return block_json(box.cells);
    json j = json::array({box.mm[0], box.mm[1], box.mm[2]});
    if (box.cells.density != 1.0) j.push_back(box.cells.density);
    return j;
  }

  double ratio() const { return static_cast<double>(placed_volume_) / bin_.volume(); }
  // The boxes' own volume over the real bin's (below ratio(): the boxes' rounding and the strip
  // of the bin beyond the grid are empty).
  double ratio_mm() const { return placed_volume_mm_ / (bin_mm_[0] * bin_mm_[1] * bin_mm_[2]); }

  void apply(const Box& box, int action) {
    if (action == bpp::kNoPlacement) {
      closed_ = true;
      closing_box_ = box;
      return;
    }
    const bpp::Placement p = bpp::apply_action(state_, box.cells, action, orientations_);
    placements_.push_back(p);
    boxes_.push_back(box);
    placed_volume_ += box.cells.volume();
    placed_volume_mm_ += box.mm[0] * box.mm[1] * box.mm[2];
    policy_->observe(state_, p);
  }

  // In a millimetre bin, positions and extents in millimetres (cell index * resolution_mm; the
  // extents are the cells the box was given), and the same in cells under "cells".
  json placement_json(size_t step) const {
    const bpp::Placement& p = placements_[step];
    json j = {{"step", step},          {"block", box_json(boxes_[step])}, {"x", p.x},
              {"y", p.y},              {"z", p.z},                            {"extents", triple_json(p.dx, p.dy, p.dz)},
              {"orientation", p.orientation}, {"action", p.action}};
    if (millimetres()) {
      j["cells"] = {{"x", p.x}, {"y", p.y}, {"z", p.z}, {"extents", j["extents"]}};
      const double r = resolution_mm_;
      j["x"] = cli::cells_to_mm(p.x, r);
      j["y"] = cli::cells_to_mm(p.y, r);
      j["z"] = cli::cells_to_mm(p.z, r);
      j["extents"] = json::array({cli::cells_to_mm(p.dx, r), cli::cells_to_mm(p.dy, r), cli::cells_to_mm(p.dz, r)});
    }
    return j;
  }

  // The answer to the request of `step` (already decided).
  json answer(size_t step) const {
    if (step < placements_.size()) {
      json a = placement_json(step);
      a["placed"] = true;
      a["ratio"] = ratio();
      if (millimetres()) a["ratio_mm"] = ratio_mm();
      return a;
    }
    json a = {{"placed", false}, {"closed", true}, {"step", step}, {"ratio", ratio()}};
    if (millimetres()) a["ratio_mm"] = ratio_mm();
    return a;
  }

  // A retried request: the recorded answer, when it is the same block.
  json repeat(size_t step, const Box& box) const {
    const Box& recorded = step < boxes_.size() ? boxes_[step] : closing_box_;
    if (!(recorded == box))
      throw RequestError(409, "step " + std::to_string(step) + " of bin \"" + id_ + "\" was block " +
                                  box_json(recorded).dump() + ", not " + box_json(box).dump());
    return answer(step);
  }

  std::mutex mutex_;
  std::string id_;
  bpp::Bin bin_;
  double resolution_mm_ = 0;       // > 0: the bin and boxes are in millimetres on this grid
  std::array<double, 3> bin_mm_{};  // the bin as given, in millimetres
  int orientations_ = 6;
  std::string policy_name_;
  json options_ = json::object();
  std::unique_ptr<bpp::PlacementPolicy> policy_;
  bpp::State state_;
  std::vector<uint8_t> mask_;
  std::vector<Box> boxes_;
  std::vector<bpp::Placement> placements_;
  long placed_volume_ = 0;
  double placed_volume_mm_ = 0;
  bool closed_ = false;
  Box closing_box_;
  bool deleted_ = false;
  size_t max_preview_ = 64;
  std::unique_ptr<JournalWriter> journal_;
  std::chrono::duration<double> decision_timeout_;
  std::chrono::steady_clock::time_point deadline_;  // of the decision in progress
  std::function<bool()> client_gone_;               // of the request in progress (may be null)
  std::atomic<Stop> stopped_{Stop::No};
};

namespace {

bool valid_model_name(const std::string& name) {
  static const std::string allowed = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789.-_";
  return !name.empty() && name.size() <= 64 && name.find_first_not_of(allowed) == std::string::npos;
}

}  // namespace

BinService::BinService(ServiceConfig config) : config_(std::move(config)), rng_(std::random_device{}()) {
  for (const auto& spec : config_.models) {
    const std::string where = "--model " + spec.name + "=" + spec.path;
    if (!valid_model_name(spec.name))
      throw bpp::InputError(where + ": the name must be 1 to 64 letters, digits, '.', '-' or '_'");
    if (models_.count(spec.name)) throw bpp::InputError(where + ": a model named " + json_quoted(spec.name) + " was given before");
    // A FIFO or a device would block the start in open() (or never end): only regular files.
    struct stat st {};
    if (::stat(spec.path.c_str(), &st) != 0)
      throw bpp::InputError(where + ": cannot read the model file: " + std::strerror(errno));
    if (!S_ISREG(st.st_mode)) throw bpp::InputError(where + ": not a regular file (a model is a file written by grevit train)");
    Model m;
    std::map<std::string, std::string> metadata;
    try {
      m.network = bpp::agent::load_model(spec.path, &metadata);
    } catch (const std::runtime_error& e) {
      throw bpp::InputError(where + ": " + e.what());
    }
    if (const auto it = metadata.find("items"); it != metadata.end())
      m.items = std::make_shared<const bpp::ItemDistribution>(
          bpp::ItemDistribution::parse(it->second, spec.path + " (metadata 'items')"));
    m.stability = cli::model_stability(metadata, spec.path);
    m.path = fs::absolute(spec.path).lexically_normal().string();
    models_[spec.name] = std::move(m);
  }
  if (config_.journal_dir.empty()) return;
  std::error_code ec;
  fs::create_directories(config_.journal_dir, ec);
  if (!fs::is_directory(config_.journal_dir))
    throw bpp::InputError(config_.journal_dir + ": cannot create the journal folder");
  // The lock is the folder itself: a lock file could be removed (rm -r of its contents) while
  // held, and a second service would then lock a new one beside the first.
  lock_fd_ = ::open(config_.journal_dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (lock_fd_ < 0)
    throw bpp::InputError(config_.journal_dir + ": cannot open the journal folder: " + std::strerror(errno));
  if (::flock(lock_fd_, LOCK_EX | LOCK_NB) != 0) {
    ::close(lock_fd_);
    lock_fd_ = -1;
    throw bpp::InputError(config_.journal_dir + ": the journal folder is in use by another grevit serve");
  }
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(config_.journal_dir))
    if (e.is_regular_file() && e.path().extension() == ".journal") files.push_back(e.path());
  std::sort(files.begin(), files.end());
  for (const auto& path : files) {
    const JournalContents contents = read_journal(path.string());
    if (contents.records.empty()) {
      // The create record never reached the disk whole, so its 201 was never sent.
      fs::remove(path);
      ++recovery_.dropped;
      continue;
    }
    const json& create = contents.records.front();
    const std::string id = path.stem().string();
    if (create.value("type", "") != "create" || create.value("id", "") != id)
      throw bpp::InputError(path.string() + ":1: expected the create record of bin \"" + id + "\", got " + create.dump());
    json request = create;
    request.erase("type");
    request.erase("id");
    // Journals written before models had names record the model's absolute path.
    if (request.contains("model") && request["model"].is_string() && !models_.count(request["model"].get<std::string>()))
      for (const auto& [name, m] : models_)
        if (m.path == request["model"].get<std::string>()) request["model"] = name;
    std::shared_ptr<BinSession> session;
    try {
      // Admitted when it was created: no budget is applied again.
      session = std::make_shared<BinSession>(id, request, models_, "", std::numeric_limits<long>::max(),
                                             config_.decision_timeout_s);
    } catch (const RequestError& e) {
      throw bpp::InputError(path.string() + ":1: cannot restore bin \"" + id + "\": " + e.what());
    }
    session->set_max_preview(config_.max_preview);
    for (size_t i = 1; i < contents.records.size(); ++i)
      session->replay(contents.records[i], path.string() + ":" + std::to_string(i + 1));
    recovery_.placements += contents.records.size() - 1;
    if (contents.torn_tail) ++recovery_.torn_tails;
    session->attach_journal(std::make_unique<JournalWriter>(path.string(), contents.valid_bytes));
    bins_[id] = std::move(session);
    ++recovery_.bins;
  }
  if (recovery_.dropped > 0) sync_directory(lock_fd_);
}

BinService::~BinService() {
  bins_.clear();  // every journal closed before the folder is unlocked
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

std::string BinService::new_id() {
  while (true) {
    char buf[17];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(rng_()));
    if (!bins_.count(buf) && !deleting_.count(buf)) return buf;
  }
}

json BinService::create(const json& request) {
  // Settings checked and the policy (a model, maybe) made before any lock is taken.
  const std::string default_model = config_.models.empty() ? "" : config_.models.front().name;
  auto session = std::make_shared<BinSession>("", request, models_, default_model, config_.max_decision_budget,
                                              config_.decision_timeout_s);
  session->set_max_preview(config_.max_preview);
  std::string wanted_id;
  if (request.contains("id")) {
    const json& v = request["id"];
    static const std::string allowed = "abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_";
    if (!v.is_string() || v.get<std::string>().empty() || v.get<std::string>().size() > 64 ||
        v.get<std::string>().find_first_not_of(allowed) != std::string::npos)
      throw RequestError(400, "\"id\" must be a string of 1 to 64 letters, digits, '-' or '_', got " + shown(v));
    wanted_id = v.get<std::string>();
  }
  // Held until the bin is journalled: no request reaches it before.
  std::lock_guard session_lock(session->mutex());
  std::string id;
  {
    std::unique_lock lock(mutex_);
    if (deleting_.count(wanted_id))
      throw RequestError(409, "bin " + json_quoted(wanted_id) + " is being deleted; repeat the create once its DELETE is answered");
    if (!wanted_id.empty()) {
      if (const auto it = bins_.find(wanted_id); it != bins_.end()) {
        // A retried create (its answer lost): the same bin when the settings are the same.
        session->set_id(wanted_id);
        const auto existing = it->second;
        lock.unlock();
        std::lock_guard existing_lock(existing->mutex());
        if (existing->create_record() != session->create_record())
          throw RequestError(409, "bin \"" + wanted_id + "\" exists with other settings: " + shown(existing->create_record()));
        return {{"id", wanted_id}, {"created", false}};
      }
    }
    if (bins_.size() >= config_.max_bins)
      throw RequestError(429, "too many open bins (" + std::to_string(bins_.size()) + "); delete some first");
    id = wanted_id.empty() ? new_id() : wanted_id;
    session->set_id(id);
    bins_[id] = session;
  }
  if (!config_.journal_dir.empty()) {
    const std::string path = (fs::path(config_.journal_dir) / (id + ".journal")).string();
    bool made = false;
    try {
      // A new file or none: appending to a journal left behind would put two bins in one file.
      auto journal = std::make_unique<JournalWriter>(path, JournalWriter::kCreateNew);
      made = true;
      journal->append(session->create_record());
      sync_directory(lock_fd_);
      session->attach_journal(std::move(journal));
    } catch (...) {
      {
        std::unique_lock lock(mutex_);
        bins_.erase(id);
      }
      session->mark_deleted();
      if (made) ::unlinkat(lock_fd_, (id + ".journal").c_str(), 0);
      throw;
    }
  }
  return {{"id", id}, {"created", true}};
}

std::shared_ptr<BinSession> BinService::find(const std::string& id) const {
  std::shared_lock lock(mutex_);
  const auto it = bins_.find(id);
  if (it == bins_.end()) throw RequestError(404, "no bin " + json_quoted(id));
  return it->second;
}

json BinService::place(const std::string& id, const json& request, const std::function<bool()>& client_gone) {
  const auto session = find(id);
  std::lock_guard lock(session->mutex());
  return session->place(request, client_gone);
}

json BinService::describe(const std::string& id) const {
  const auto session = find(id);
  std::lock_guard lock(session->mutex());
  return session->describe();
}

json BinService::list() const {
  std::vector<std::shared_ptr<BinSession>> all;
  {
    std::shared_lock lock(mutex_);
    for (const auto& [id, s] : bins_) all.push_back(s);
  }
  json bins = json::array();
  for (const auto& s : all) {
    std::lock_guard lock(s->mutex());
    bins.push_back(s->summary());
  }
  return {{"bins", std::move(bins)}};
}

void BinService::remove(const std::string& id) {
  std::shared_ptr<BinSession> session;
  {
    std::unique_lock lock(mutex_);
    const auto it = bins_.find(id);
    if (it == bins_.end()) throw RequestError(404, "no bin " + json_quoted(id));
    if (deleting_.count(id)) throw RequestError(409, "bin " + json_quoted(id) + " is being deleted by another request");
    session = it->second;
    deleting_.insert(id);
  }
  // The bin stays listed (and its id taken) until its journal is gone: a create of the same id
  // meanwhile is refused, never given the file this DELETE is about to remove.
  struct Done {
    BinService& s;
    const std::string& id;
    ~Done() {
      std::unique_lock lock(s.mutex_);
      s.deleting_.erase(id);
    }
  } done{*this, id};
  std::lock_guard session_lock(session->mutex());
  if (session->deleted()) throw RequestError(404, "no bin " + json_quoted(id) + " (it was deleted)");
  session->remove_journal(lock_fd_);
  {
    std::unique_lock lock(mutex_);
    bins_.erase(id);
  }
  if (lock_fd_ >= 0) sync_directory(lock_fd_);
}

}  // namespace grevit::service
