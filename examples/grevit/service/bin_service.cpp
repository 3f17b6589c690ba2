#include "bin_service.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <mutex>

#include "bpp/agent/network.h"
#include "bpp/environment.h"
#include "bpp/error.h"
#include "bpp/policy.h"
#include "journal.h"
#include "policies.h"

namespace grevit::service {

namespace fs = std::filesystem;
using nlohmann::json;

namespace {

const std::vector<std::string> kCreateFields = {"id", "bin",         "orientations", "policy",      "model",
                                                "lookahead",   "futures",      "top_actions", "expansions",
                                                "q_weight",    "exploration",  "rollout_policy"};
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
      throw RequestError(400, what + ": unknown field \"" + key + "\"; valid fields: " + join(fields));
  }
}

// A value as it appears in a message: its JSON, cut at 80 characters.
std::string shown(const json& v) {
  std::string s = v.dump();
  return s.size() > 80 ? s.substr(0, 77) + "..." : s;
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

// [a, b, c]: three integers in 1..32.
std::array<int, 3> triple(const json& v, const std::string& name) {
  if (!v.is_array() || v.size() != 3)
    throw RequestError(400, "\"" + name + "\" must be an array of three integers [x, y, z], got " + shown(v));
  std::array<int, 3> t{};
  for (size_t i = 0; i < 3; ++i) t[i] = static_cast<int>(integer(v[i], name + "[" + std::to_string(i) + "]", 1, bpp::kMaxBinSide));
  return t;
}

bpp::Block block_of(const json& v, const std::string& name, const bpp::Bin& bin, int orientations) {
  const auto t = triple(v, name);
  const bpp::Block b{t[0], t[1], t[2]};
  for (int o = 0; o < orientations; ++o) {
    const bpp::Dims d = bpp::oriented(b, o);
    if (d.w <= bin.X && d.l <= bin.Y && d.h <= bin.Z) return b;
  }
  throw RequestError(422, "\"" + name + "\" " + shown(v) + " fits the empty " + bpp::to_string(bin) + " bin in none of its " +
                              std::to_string(orientations) + " orientations");
}

json triple_json(int a, int b, int c) { return json::array({a, b, c}); }

}  // namespace

// One open bin: its policy, heightmap, decisions so far and journal.
class BinSession {
 public:
  // Builds the bin from a create request (or a journal's create record): settings checked, policy
  // made. `default_model` is the model of a "grevit" bin that names none.
  BinSession(std::string id, const json& request, const std::string& default_model) : id_(std::move(id)) {
    require_object(request, kCreateFields, "POST /bins");
    if (!request.contains("bin")) throw RequestError(400, "POST /bins: missing field \"bin\": [X, Y, Z], sides 1..32");
    const auto b = triple(request["bin"], "bin");
    bin_ = bpp::Bin{b[0], b[1], b[2]};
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
      throw RequestError(400, "unknown policy \"" + policy_name_ + "\"; valid policies: " + join(names));

    // The policy settings, as the eval flags of the same names.
    std::vector<std::pair<std::string, std::string>> flag_values;
    for (const auto& [key, value] : request.items()) {
      if (key == "id" || key == "bin" || key == "orientations" || key == "policy") continue;
      if (policy_name_ != "grevit")
        throw RequestError(400, "\"" + key + "\" is a setting of the grevit policy; heuristic \"" + policy_name_ +
                                    "\" takes none");
      const bool text = key == "model" || key == "rollout_policy";
      if (text != value.is_string() || (!text && !value.is_number()))
        throw RequestError(400, "\"" + key + "\" must be " + (text ? "a string" : "a number") + ", got " + shown(value));
      // A model is recorded by its absolute path: a restart from another folder finds it again.
      options_[key] = key == "model" ? json(fs::absolute(value.get<std::string>()).lexically_normal().string()) : value;
      flag_values.emplace_back(key, options_[key].is_string() ? options_[key].get<std::string>() : value.dump());
    }
    if (policy_name_ == "grevit" && !options_.contains("model")) {
      if (default_model.empty())
        throw RequestError(400, "policy \"grevit\" needs \"model\": a model file (or start the service with --model FILE)");
      options_["model"] = fs::absolute(default_model).lexically_normal().string();
      flag_values.emplace_back("model", options_["model"].get<std::string>());
    }
    try {
      const cli::Flags flags = cli::policy_options(flag_values, "serve");
      policy_ = cli::make_policy(policy_name_, flags);
      if (policy_name_ == "grevit") {
        const auto model = cli::grevit_model(flags);
        if (bin_.X > model->config().max_side || bin_.Y > model->config().max_side)
          throw RequestError(400, "bin " + bpp::to_string(bin_) + " is larger than the model's training bin (" +
                                      std::to_string(model->config().max_side) + " cells per side)");
      }
    } catch (const cli::UsageError& e) {
      throw RequestError(400, e.what());
    } catch (const bpp::InputError& e) {
      throw RequestError(400, e.what());
    }
    state_ = bpp::State(bin_);
    mask_.resize(static_cast<size_t>(bin_.num_actions()));
    policy_->reset(bin_, orientations_);
  }

  std::mutex& mutex() { return mutex_; }
  const std::string& id() const { return id_; }
  void set_id(std::string id) { id_ = std::move(id); }
  void mark_deleted() { deleted_ = true; }

  json create_record() const {
    json r = {{"type", "create"}, {"id", id_}, {"bin", triple_json(bin_.X, bin_.Y, bin_.Z)},
              {"orientations", orientations_}, {"policy", policy_name_}};
    for (const auto& [k, v] : options_.items()) r[k] = v;
    return r;
  }

  void attach_journal(std::unique_ptr<JournalWriter> journal) { journal_ = std::move(journal); }

  // Places (or, replaying a journal, re-applies) one block. Called with mutex() held.
  json place(const json& request) {
    if (deleted_) throw RequestError(404, "no bin \"" + id_ + "\" (it was deleted)");
    require_object(request, kPlaceFields, "POST /bins/" + id_ + "/place");
    if (!request.contains("block")) throw RequestError(400, "missing field \"block\": [a, b, c]");
    const bpp::Block block = block_of(request["block"], "block", bin_, orientations_);
    const size_t steps = placements_.size() + (closed_ ? 1 : 0);
    if (request.contains("step")) {
      const size_t step = static_cast<size_t>(integer(request["step"], "step", 0, 1L << 40));
      if (step < steps) return repeat(step, block);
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
        preview.push_back(block_of(p[i], "preview[" + std::to_string(i) + "]", bin_, orientations_));
    }

    // Decide as bpp::run_episode does.
    int action = bpp::kNoPlacement;
    if (bpp::feasibility_mask(state_, block, orientations_, mask_.data()) > 0) {
      if (policy_->lookahead() > 1)
        policy_->preview(preview.data(), std::min(preview.size(), static_cast<size_t>(policy_->lookahead() - 1)));
      action = policy_->choose(state_, block, mask_.data());
      if (action != bpp::kNoPlacement && (action < 0 || action >= bin_.num_actions() || !mask_[static_cast<size_t>(action)]))
        throw std::logic_error("policy '" + policy_->name() + "' chose infeasible action " + std::to_string(action));
    }
    json record = {{"type", action == bpp::kNoPlacement ? "close" : "place"},
                   {"step", steps},
                   {"block", triple_json(block.x, block.y, block.z)}};
    if (action != bpp::kNoPlacement) record["action"] = action;
    if (journal_) journal_->append(record);  // synced before anything is applied or answered
    apply(block, action);
    return answer(steps);
  }

  // Re-applies one journalled decision (no policy decision). Throws bpp::InputError when the
  // record does not fit the bin's state (a journal from elsewhere, or damaged).
  void replay(const json& record, const std::string& where) {
    const size_t steps = placements_.size() + (closed_ ? 1 : 0);
    try {
      const std::string type = record.at("type").get<std::string>();
      if (closed_ || record.at("step").get<size_t>() != steps || (type != "place" && type != "close"))
        throw std::runtime_error("expected a place or close record of step " + std::to_string(steps));
      const bpp::Block block = block_of(record.at("block"), "block", bin_, orientations_);
      int action = bpp::kNoPlacement;
      if (type == "place") {
        action = record.at("action").get<int>();
        bpp::feasibility_mask(state_, block, orientations_, mask_.data());
        if (action < 0 || action >= bin_.num_actions() || !mask_[static_cast<size_t>(action)])
          throw std::runtime_error("action " + std::to_string(action) + " is not feasible here");
      }
      apply(block, action);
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
    d["closed"] = closed_;
    d["steps"] = placements_.size() + (closed_ ? 1 : 0);
    return d;
  }

  json summary() const {
    return {{"id", id_}, {"policy", policy_name_}, {"placed", placements_.size()}, {"ratio", ratio()}, {"closed", closed_}};
  }

  // Marks the bin deleted and removes its journal. Called with mutex() held.
  void remove_journal() {
    deleted_ = true;
    if (!journal_) return;
    const std::string path = journal_->path();
    journal_.reset();
    std::error_code ec;
    fs::remove(path, ec);
    sync_directory(fs::path(path).parent_path().string());
  }

  void set_max_preview(size_t n) { max_preview_ = n; }

 private:
  double ratio() const { return static_cast<double>(placed_volume_) / bin_.volume(); }

  void apply(const bpp::Block& block, int action) {
    if (action == bpp::kNoPlacement) {
      closed_ = true;
      closing_block_ = block;
      return;
    }
    const bpp::Placement p = bpp::apply_action(state_, block, action, orientations_);
    placements_.push_back(p);
    blocks_.push_back(block);
    placed_volume_ += block.volume();
    policy_->observe(state_, p);
  }

  json placement_json(size_t step) const {
    const bpp::Placement& p = placements_[step];
    const bpp::Block& b = blocks_[step];
    return {{"step", step},          {"block", triple_json(b.x, b.y, b.z)}, {"x", p.x},
            {"y", p.y},              {"z", p.z},                            {"extents", triple_json(p.dx, p.dy, p.dz)},
            {"orientation", p.orientation}, {"action", p.action}};
  }

  // The answer to the request of `step` (already decided).
  json answer(size_t step) const {
    if (step < placements_.size()) {
      json a = placement_json(step);
      a["placed"] = true;
      a["ratio"] = ratio();
      return a;
    }
    return {{"placed", false}, {"closed", true}, {"step", step}, {"ratio", ratio()}};
  }

  // A retried request: the recorded answer, when it is the same block.
  json repeat(size_t step, const bpp::Block& block) const {
    const bpp::Block& recorded = step < blocks_.size() ? blocks_[step] : closing_block_;
    if (!(recorded == block))
      throw RequestError(409, "step " + std::to_string(step) + " of bin \"" + id_ + "\" was block " +
                                  triple_json(recorded.x, recorded.y, recorded.z).dump() + ", not " +
                                  triple_json(block.x, block.y, block.z).dump());
    return answer(step);
  }

  std::mutex mutex_;
  std::string id_;
  bpp::Bin bin_;
  int orientations_ = 6;
  std::string policy_name_;
  json options_ = json::object();
  std::unique_ptr<bpp::PlacementPolicy> policy_;
  bpp::State state_;
  std::vector<uint8_t> mask_;
  std::vector<bpp::Block> blocks_;
  std::vector<bpp::Placement> placements_;
  long placed_volume_ = 0;
  bool closed_ = false;
  bpp::Block closing_block_;
  bool deleted_ = false;
  size_t max_preview_ = 64;
  std::unique_ptr<JournalWriter> journal_;
};

BinService::BinService(ServiceConfig config) : config_(std::move(config)), rng_(std::random_device{}()) {
  if (config_.journal_dir.empty()) return;
  std::error_code ec;
  fs::create_directories(config_.journal_dir, ec);
  if (!fs::is_directory(config_.journal_dir))
    throw bpp::InputError(config_.journal_dir + ": cannot create the journal folder");
  const std::string lock_path = (fs::path(config_.journal_dir) / "LOCK").string();
  lock_fd_ = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd_ < 0) throw bpp::InputError(lock_path + ": cannot open the journal folder's lock file");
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
    std::shared_ptr<BinSession> session;
    try {
      session = std::make_shared<BinSession>(id, request, "");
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
  if (recovery_.dropped > 0) sync_directory(config_.journal_dir);
}

BinService::~BinService() {
  bins_.clear();  // every journal closed before the folder is unlocked
  if (lock_fd_ >= 0) ::close(lock_fd_);
}

std::string BinService::new_id() {
  while (true) {
    char buf[17];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(rng_()));
    if (!bins_.count(buf)) return buf;
  }
}

json BinService::create(const json& request) {
  // Settings checked and the policy (a model, maybe) made before any lock is taken.
  auto session = std::make_shared<BinSession>("", request, config_.default_model);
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
    try {
      auto journal = std::make_unique<JournalWriter>(path);
      journal->append(session->create_record());
      sync_directory(config_.journal_dir);
      session->attach_journal(std::move(journal));
    } catch (...) {
      {
        std::unique_lock lock(mutex_);
        bins_.erase(id);
      }
      session->mark_deleted();
      std::error_code ec;
      fs::remove(path, ec);
      throw;
    }
  }
  return {{"id", id}, {"created", true}};
}

std::shared_ptr<BinSession> BinService::find(const std::string& id) const {
  std::shared_lock lock(mutex_);
  const auto it = bins_.find(id);
  if (it == bins_.end()) throw RequestError(404, "no bin \"" + id + "\"");
  return it->second;
}

json BinService::place(const std::string& id, const json& request) {
  const auto session = find(id);
  std::lock_guard lock(session->mutex());
  return session->place(request);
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
    if (it == bins_.end()) throw RequestError(404, "no bin \"" + id + "\"");
    session = it->second;
    bins_.erase(it);
  }
  std::lock_guard lock(session->mutex());
  session->remove_journal();
}

}  // namespace grevit::service
