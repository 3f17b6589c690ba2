#include "bpp/agent/trainer.h"

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <deque>
#include <filesystem>
#include <functional>
#include <fstream>
#include <iomanip>
#include <limits>
#include <ostream>
#include <random>
#include <set>
#include <sstream>
#include <stdexcept>

#include "bpp/agent/data_parallel.h"
#include "bpp/agent/training_targets.h"
#include "bpp/heuristics.h"
#include "nn/durable_file.h"
#include "nn/safetensors.h"
#include "rl/tsallis.h"

namespace grevit::bpp::agent {

namespace fs = std::filesystem;
using tensor::Tensor;

namespace {

constexpr uint64_t kValidationSeed = 900;
constexpr int64_t kMaxCheckpointCount = int64_t{1} << 62;  // steps, episodes, updates read from files  // below the shipped test sets' seeds (1000+)
const char* kLogHeader =
    "step,episodes,updates,critic_loss,actor_loss,entropy,alpha,mean_q,mean_target,train_ratio,validation_ratio,"
    "elapsed_s,validation_q0";

// A running episode: its sequence and the actions taken so far (enough to rebuild it on resume).
struct Episode {
  Environment env;
  std::vector<int> actions;
  std::unique_ptr<PlacementPolicy> warmup;  // the warm-up heuristic (null for random warm-up)
};

std::string join_blocks(const std::vector<Block>& seq) {
  std::ostringstream os;
  for (size_t i = 0; i < seq.size(); ++i) os << (i ? ";" : "") << seq[i].x << ',' << seq[i].y << ',' << seq[i].z;
  return os.str();
}

// The exact text of a double (it reads back bit for bit): the running values a checkpoint keeps
// must resume to what an uninterrupted run holds.
std::string exact(double v) {
  char buf[40];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// At most the start of a field's text: a message names the field, it need not repeat a megabyte.
std::string clipped(const std::string& text) { return text.size() <= 80 ? text : text.substr(0, 80) + "..."; }

// Strict readers of checkpoint and log fields: the whole text, in range, or an error naming
// `what` (the file and the field) and the text.
int64_t parse_int(const std::string& text, int64_t lo, int64_t hi, const std::string& what) {
  const bool negative = !text.empty() && text[0] == '-';
  const std::string digits = negative ? text.substr(1) : text;
  int64_t v = 0;
  bool ok = !digits.empty() && digits.size() <= 18 && digits.find_first_not_of("0123456789") == std::string::npos;
  if (ok) {
    v = std::stoll(digits);
    v = negative ? -v : v;
    ok = v >= lo && v <= hi;
  }
  if (!ok)
    throw std::runtime_error(what + " = '" + clipped(text) + "': expected an integer in " + std::to_string(lo) + ".." +
                             std::to_string(hi));
  return v;
}

double parse_double(const std::string& text, const std::string& what) {
  char* end = nullptr;
  const double v = text.empty() ? 0.0 : std::strtod(text.c_str(), &end);
  if (text.empty() || end != text.c_str() + text.size())
    throw std::runtime_error(what + " = '" + clipped(text) + "': expected a number");
  return v;
}

std::vector<Block> split_blocks(const std::string& text, const std::string& what) {
  std::vector<Block> out;
  std::istringstream is(text);
  std::string item;
  while (std::getline(is, item, ';')) {
    const size_t c1 = item.find(','), c2 = c1 == std::string::npos ? c1 : item.find(',', c1 + 1);
    if (c2 == std::string::npos) throw std::runtime_error(what + ": malformed block '" + clipped(item) + "': expected x,y,z");
    const std::string side = what + ": block '" + clipped(item) + "' side";
    out.push_back(Block{static_cast<int>(parse_int(item.substr(0, c1), 1, kMaxBinSide, side)),
                        static_cast<int>(parse_int(item.substr(c1 + 1, c2 - c1 - 1), 1, kMaxBinSide, side)),
                        static_cast<int>(parse_int(item.substr(c2 + 1), 1, kMaxBinSide, side))});
  }
  return out;
}

std::string join_ints(const std::vector<int>& v) {
  std::ostringstream os;
  for (size_t i = 0; i < v.size(); ++i) os << (i ? "," : "") << v[i];
  return os.str();
}

std::vector<int> split_actions(const std::string& text, int num_actions, const std::string& what) {
  std::vector<int> out;
  std::istringstream is(text);
  std::string item;
  while (std::getline(is, item, ',')) out.push_back(static_cast<int>(parse_int(item, 0, num_actions - 1, what)));
  return out;
}

std::string hex(uint64_t v) {
  char buf[20];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

// ---- Run identity and checksums. A checkpoint records its run's identity, a checksum of itself
// (its metadata and tensors) and the checksums of the replay file and the log as they were when it
// was written, so a resume refuses a damaged file, or another run's replay or log put in its place,
// by name. Checkpoints written before these fields existed have none of them: they resume as
// "unknown identity", their replay and log unchecked (the files they were written with are
// gone or are the ones shipped: models/*-run/).

// A 64-bit checksum of bytes, 8 at a time. Each step is a bijection of the running value for a
// given word, so a change in any one word always changes the result; it guards against damage
// and mix-ups, not against someone forging a file.
class Checksum {
 public:
  void add(const void* data, size_t n) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (; n >= 8; p += 8, n -= 8) {
      uint64_t w;
      std::memcpy(&w, p, 8);
      mix(w);
    }
    uint64_t tail = 0;
    std::memcpy(&tail, p, n);
    mix(tail ^ (uint64_t{n} << 56));
  }
  void add(const std::string& text) { add(text.data(), text.size()); }
  std::string hex() const {
    char buf[20];
    std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h_));
    return buf;
  }

 private:
  void mix(uint64_t w) {
    h_ ^= w;
    h_ = ((h_ << 31) | (h_ >> 33)) * 0x9E3779B97F4A7C15ull;
  }
  uint64_t h_ = 0x6a09e667f3bcc908ull;
};

// A folder's own file of the run must be a plain file: a FIFO put in its place would block the
// open (and a SIGTERM, which only sets the stop flag) forever.
void require_regular_file(const fs::path& path, const std::string& what) {
  std::error_code ec;
  const fs::file_status st = fs::status(path, ec);
  if (fs::exists(st) && !fs::is_regular_file(st))
    throw InputError(path.string() + ": not a regular file (a FIFO, device or folder), expected " + what);
}

std::string file_checksum(const fs::path& path, const std::string& what) {
  require_regular_file(path, what);
  std::ifstream in(path, std::ios::binary);
  if (!in) throw InputError(path.string() + ": cannot open " + what);
  Checksum c;
  std::vector<char> buf(size_t{1} << 20);
  while (in.read(buf.data(), static_cast<std::streamsize>(buf.size())) || in.gcount() > 0)
    c.add(buf.data(), static_cast<size_t>(in.gcount()));
  if (in.bad()) throw InputError(path.string() + ": read error in " + what);
  return c.hex();
}

// Over every metadata entry but "checksum" itself and every tensor (name, shape, bytes), in name order.
template <class Tensors>
std::string checkpoint_checksum(const std::map<std::string, std::string>& meta, const Tensors& tensors) {
  Checksum c;
  for (const auto& [k, v] : meta)
    if (k != "checksum") {
      c.add(k);
      c.add(v);
    }
  std::map<std::string, const Tensor*> sorted;
  for (const auto& [name, t] : tensors) sorted[name] = &t;
  for (const auto& [name, t] : sorted) {
    c.add(name);
    c.add(tensor::shape_string(t->shape()));
    c.add(t->data(), static_cast<size_t>(t->numel()) * sizeof(float));
  }
  return c.hex();
}

// A new run's identity: 128 random bits.
std::string new_run_id() {
  std::random_device rd;
  std::string id;
  for (int i = 0; i < 4; ++i) {
    char buf[12];
    std::snprintf(buf, sizeof buf, "%08x", static_cast<unsigned>(rd()));
    id += buf;
  }
  return id;
}

// The settings a checkpoint must agree with to be resumed, the kind's own ones included.
std::map<std::string, std::string> fingerprint(const TrainOptions& o, const TrainingTargets& targets) {
  auto m = o.agent.to_metadata();
  m["bin"] = to_string(o.bin);
  if (o.bin.stability != Stability::Zhao) m["stability"] = stability_name(o.bin.stability);  // absent: zhao (older runs)
  m["data"] = o.data;
  if (o.linear_precision != tensor::LinearPrecision::fp32)  // absent: fp32 (older runs)
    m["linear_precision"] = tensor::linear_precision_name(o.linear_precision);
  if (o.items) m["items"] = o.items->to_json();
  m["seed"] = std::to_string(o.seed);
  m["envs"] = std::to_string(o.envs);
  m["batch"] = std::to_string(o.batch);
  m["updates_per_step"] = std::to_string(o.updates_per_step);
  m["warmup_steps"] = std::to_string(o.warmup_steps);
  m["warmup_policy"] = o.warmup_policy;
  m["replay_capacity"] = std::to_string(o.replay_capacity);
  m["augment.symmetries"] = std::to_string(o.augment.symmetries ? 1 : 0);
  m["augment.extraction_probability"] = std::to_string(o.augment.extraction_probability);
  m["augment.min_crop_side"] = std::to_string(o.augment.min_crop_side);
  if (!o.episode_bins.empty()) {  // absent otherwise: single-bin runs from before resume
    std::string bins;
    for (const Bin& b : o.episode_bins) bins += (bins.empty() ? "" : ",") + to_string(b);
    m["episode_bins"] = bins;
  }
  if (o.lr_final_fraction != 1.0) {  // the schedule runs over --steps: a resume must keep both
    m["lr_final_fraction"] = std::to_string(o.lr_final_fraction);
    m["steps"] = std::to_string(o.steps);
  }
  targets.add_fingerprint(m);
  return m;
}

// ---- Data-parallel runs (mpirun -np N grevit train, data_parallel.h). One process is rank 0 of
// 1 and none of this changes what it does.

// Rank 0 keeps the one-process random stream; every other rank its own, so that its environments
// play other sequences.
uint64_t rank_seed(uint64_t seed, int rank) {
  uint64_t s = seed ^ 0x5eed5eedull;
  if (rank > 0) s ^= static_cast<uint64_t>(rank) * 0x9E3779B97F4A7C15ull;
  return s;
}

// This rank's share of a run over `ranks` processes: --envs and --batch are the whole job's, and
// each rank runs envs / N environments, fits batch / N samples of every update and keeps its share
// of the replay capacity.
TrainOptions this_ranks_share(const TrainOptions& o, int ranks) {
  if (ranks == 1) return o;
  if (o.envs % ranks != 0 || o.batch % ranks != 0)
    throw InputError("train: --envs " + std::to_string(o.envs) + " and --batch " + std::to_string(o.batch) +
                     " must both split evenly over the " + std::to_string(ranks) +
                     " ranks of the job (mpirun -np): give multiples of " + std::to_string(ranks));
  TrainOptions s = o;
  s.envs = o.envs / ranks;
  s.batch = o.batch / ranks;
  s.replay_capacity = std::max<int64_t>((o.replay_capacity + ranks - 1) / ranks, s.batch);
  return s;
}

// A rank's replay file: rank 0's has the one-process name.
std::string replay_file_name(int64_t step, int rank) {
  return "replay-" + std::to_string(step) + (rank == 0 ? std::string() : ".rank" + std::to_string(rank)) + ".bin";
}

// A small map as text (values hold no tab or newline: block lists, action lists, hex digits).
std::string encode_fields(const std::map<std::string, std::string>& m) {
  std::string out;
  for (const auto& [k, v] : m) out += k + '\t' + v + '\n';
  return out;
}
std::map<std::string, std::string> decode_fields(const std::string& text) {
  std::map<std::string, std::string> m;
  std::istringstream is(text);
  std::string line;
  while (std::getline(is, line)) {
    const size_t tab = line.find('\t');
    if (tab != std::string::npos) m[line.substr(0, tab)] = line.substr(tab + 1);
  }
  return m;
}

// A rank's own checkpoint tensors (the TD kind's replay returns) as bytes for the gather to rank 0:
// per tensor its name's length and name, its rank, its dimensions and its floats (this machine's
// byte order: the ranks of one job run the same build).
std::string encode_tensors(const nn::NamedTensors& tensors) {
  std::string out;
  auto put = [&out](const void* p, size_t n) { out.append(static_cast<const char*>(p), n); };
  for (const auto& [name, t] : tensors) {
    const uint64_t name_size = name.size(), ndim = t.shape().size();
    put(&name_size, sizeof name_size);
    put(name.data(), name.size());
    put(&ndim, sizeof ndim);
    for (const int64_t d : t.shape()) put(&d, sizeof d);
    put(t.data(), static_cast<size_t>(t.numel()) * sizeof(float));
  }
  return out;
}
nn::NamedTensors decode_tensors(const std::string& bytes) {
  nn::NamedTensors out;
  size_t at = 0;
  auto get = [&](void* p, size_t n) {
    if (bytes.size() - at < n) throw std::runtime_error("train: a rank sent a truncated checkpoint tensor");
    std::memcpy(p, bytes.data() + at, n);
    at += n;
  };
  while (at < bytes.size()) {
    uint64_t name_size = 0, ndim = 0;
    get(&name_size, sizeof name_size);
    if (name_size > bytes.size() - at) throw std::runtime_error("train: a rank sent a truncated checkpoint tensor");
    std::string name(bytes.data() + at, name_size);
    at += name_size;
    get(&ndim, sizeof ndim);
    if (ndim > 8) throw std::runtime_error("train: a rank sent a checkpoint tensor of rank " + std::to_string(ndim));
    tensor::Shape shape(ndim);
    for (auto& d : shape) get(&d, sizeof d);
    Tensor t = Tensor::empty(shape);
    get(t.data(), static_cast<size_t>(t.numel()) * sizeof(float));
    out.emplace_back(std::move(name), std::move(t));
  }
  return out;
}

class Trainer {
 public:
  Trainer(const TrainOptions& o, std::ostream& progress)
      : o_(o),
        progress_(progress),
        agent_(o.agent, o.seed),
        rng_(rank_seed(o.seed, parallel::world().rank)) {
    if (!(o.lr_final_fraction >= 0 && o.lr_final_fraction <= 1))
      throw std::invalid_argument("train: lr_final_fraction must be in [0, 1]");
    if (o.envs < 1 || o.batch < 1 || o.steps < 1 || o.updates_per_step < 0 || o.warmup_steps < 0 ||
        o.replay_capacity < o.batch)
      throw std::invalid_argument("train: envs, batch and steps must be >= 1, updates-per-step and warmup >= 0, "
                                  "replay capacity >= batch");
    // Warm-up needs a policy that places every block that fits somewhere: CP, EP and EMS close the
    // bin when their candidates fail, which would cut the warm-up episodes short.
    static const std::vector<std::string> warmup_names{"random", "hm", "dbl", "hm-full", "dbl-full"};
    if (std::find(warmup_names.begin(), warmup_names.end(), o.warmup_policy) == warmup_names.end())
      throw InputError("train: warm-up policy '" + o.warmup_policy +
                       "': expected one of random, hm, dbl, hm-full, dbl-full (a policy that places every "
                       "block that fits; cp, ep and ems close the bin when their candidates fail)");
    // Rollout targets check placements only on the environments' own states; TD targets rebuild
    // states from the replay's heightmaps and recompute masks on augmented ones, which the pct rule
    // cannot judge without the placed boxes and their loads.
    if (o.bin.stability == Stability::Pct && o.rollout_policy.empty())
      throw InputError("train: --stability pct trains with rollout targets only (--targets rollout): TD targets "
                       "recompute masks on states rebuilt from heightmaps, without the boxes and loads the rule weighs");
    for (const Bin& b : o.episode_bins) {
      validate_bin(b);
      if (b.stability != o.bin.stability)
        throw InputError("train: episode bin " + to_string(b) + " is under the " + stability_name(b.stability) +
                         " rule, the training bin under " + stability_name(o.bin.stability));
      if (b.X > o.bin.X || b.Y > o.bin.Y || b.Z > o.bin.Z)
        throw InputError("train: episode bin " + to_string(b) + " does not fit inside the training bin " +
                         to_string(o.bin) + " (--episode-bins lists the training bin and smaller ones)");
    }
    shard_ = this_ranks_share(o, dp_.ranks());
    targets_ = make_training_targets(shard_);  // checks the options its kind cannot train with
    if (dp_.ranks() > 1) agent_.set_gradient_reducer(dp_.reducer());
    if (o.data != "items" && o.data != "random" && o.data != "cut1" && o.data != "cut2" && o.data != "mixed")
      throw InputError("train: --data must be random, cut1, cut2 or mixed, got '" + o.data + "'");
    if (o.data == "items" && !o.items) throw std::invalid_argument("train: data 'items' needs an item distribution");
    for (const Bin& bin : played_bins(o)) {
      if (o.items) {
        o.items->validate_for(bin, o.agent.num_orientations);
        validation_.push_back({bin, o.items->sequences(bin, o.validation_sequences, kValidationSeed)});
      } else {
        validation_.push_back({bin, generate_sequences(o.data == "mixed" ? Dataset::Random : parse_dataset(o.data),
                                                       bin, o.validation_sequences, kValidationSeed)});
      }
    }
    std::error_code ec;
    if (fs::exists(o.out_dir, ec) && !fs::is_directory(o.out_dir, ec))
      throw InputError(o.out_dir + ": exists and is not a folder (--out names the run's folder)");
    fs::create_directories(o.out_dir, ec);
    if (ec) throw InputError(o.out_dir + ": cannot create the output folder: " + ec.message());
  }

  void run(const std::atomic<bool>* stop) {
    require_regular_file(checkpoint_path(), "the run's training checkpoint");
    if (o_.resume) {
      // A resume without its checkpoint must not turn into a new run: that deletes the replay
      // files and overwrites the models and the log of the run that was meant.
      if (!fs::exists(checkpoint_path()))
        throw InputError(checkpoint_path() + ": no such checkpoint, nothing to resume (--resume continues the run "
                         "whose checkpoint is in --out; without --resume a new run starts there)");
      restore();
    } else {
      // Never overwrite a run's work by accident.
      if (fs::exists(checkpoint_path()))
        throw std::runtime_error(o_.out_dir + " already holds a training checkpoint; pass --resume to continue it, "
                                 "or choose another --out folder");
      start_fresh();
    }
    auto last_progress = clock::now();
    const double elapsed_before = elapsed_s_;
    const auto started = clock::now();
    auto elapsed = [&] { return elapsed_before + std::chrono::duration<double>(clock::now() - started).count(); };
    while (step_ < o_.steps) {
      if (stop_requested(stop)) {
        elapsed_s_ = elapsed();
        save_checkpoint();
        progress_ << "interrupted at step " << step_ << "; checkpoint written, resume with --resume\n";
        return;
      }
      const auto act_started = clock::now();
      act();
      act_seconds_ += std::chrono::duration<double>(clock::now() - act_started).count();
      learn();
      if (step_ >= next_log_) {
        elapsed_s_ = elapsed();
        write_log_row();
        next_log_ += o_.log_every;
      }
      if (step_ >= next_validation_) {
        validate();
        next_validation_ += o_.validate_every;
      }
      if (step_ >= next_checkpoint_) {
        elapsed_s_ = elapsed();
        save_checkpoint();
        next_checkpoint_ += o_.checkpoint_every;
      }
      if (std::chrono::duration<double>(clock::now() - last_progress).count() >= o_.progress_seconds) {
        last_progress = clock::now();
        print_progress(elapsed(), elapsed_before);
      }
    }
    elapsed_s_ = elapsed();
    if (last_logged_step_ != step_) write_log_row();
    if (last_validated_step_ != step_) validate();  // the final model (unless the loop just validated it)
    save_checkpoint();
    print_progress(elapsed(), elapsed_before);
    progress_ << "done: " << step_ << " steps, " << episodes_ << " episodes, " << updates_ << " updates, best validation "
              << std::fixed << std::setprecision(4) << best_validation_ << "\n";
    if (parallel::world().launched) print_parallel_timing(elapsed() - elapsed_before);
  }

 private:
  using clock = std::chrono::steady_clock;

  // Whether any rank was asked to stop (SIGINT, SIGTERM): all stop at the same step.
  bool stop_requested(const std::atomic<bool>* stop) const {
    const bool mine = stop && stop->load();
    return dp_.ranks() == 1 ? mine : parallel::allreduce_max(mine ? 1 : 0) > 0;
  }

  // Under an MPI launcher: where this run's time went, for bench/mpi_scaling.sh (rank 0's view).
  void print_parallel_timing(double run_seconds) {
    const parallel::ReduceStats& r = dp_.reduce_stats();
    const double updates = static_cast<double>(std::max<int64_t>(updates_in_run_, 1));
    char buf[512];
    std::snprintf(buf, sizeof buf,
                  "parallel: %d rank(s); %.1f environment steps/s; acting %.3f s in all; %lld updates, %.3f ms "
                  "each; all-reduce %.3f ms and %.0f bytes sent per update and rank\n",
                  dp_.ranks(), run_seconds > 0 ? static_cast<double>(step_ - start_step_) / run_seconds : 0.0,
                  act_seconds_, static_cast<long long>(updates_in_run_), 1000.0 * update_seconds_ / updates,
                  1000.0 * r.seconds / updates, static_cast<double>(r.bytes_sent) / updates);
    progress_ << buf << std::flush;
  }

  // This rank's own checkpoint fields: rank 0's under their one-process names, rank r's under
  // "rank.<r>.".
  std::string own_key(const std::string& key) const {
    return dp_.rank() == 0 ? key : "rank." + std::to_string(dp_.rank()) + "." + key;
  }

  std::string checkpoint_path() const { return (fs::path(o_.out_dir) / "checkpoint.safetensors").string(); }
  std::string log_path() const { return (fs::path(o_.out_dir) / "log.csv").string(); }

  std::vector<Block> new_sequence(const Bin& bin) {
    if (o_.items) return o_.items->sequence(bin, rng_.next_u64() % 1000000000ull);
    Dataset d;
    if (o_.data == "mixed")
      d = static_cast<Dataset>(rng_.below(3));
    else
      d = parse_dataset(o_.data);
    return generate_sequence(d, bin, rng_.next_u64() % 1000000000ull);
  }

  void start_fresh() {
    run_id_ = new_run_id();
    if (dp_.rank() == 0) remove_stale_files({});
    if (!o_.init_from.empty()) init_from_file(o_.init_from);
    episodes_list_.clear();
    for (int i = 0; i < shard_.envs; ++i) {
      Episode e = make_episode(slot_bin(shard_, static_cast<size_t>(i)));
      start_episode(e);
      episodes_list_.push_back(std::move(e));
    }
    if (dp_.rank() == 0) {
      std::ofstream log(log_path(), std::ios::trunc);
      if (!log) throw std::runtime_error(log_path() + ": cannot write the training log");
      log << kLogHeader << "\n";
      log.close();
      nn::sync_file(log_path());
    }
    next_log_ = o_.log_every;
    next_validation_ = o_.validate_every;
    next_checkpoint_ = o_.checkpoint_every;
  }

  // A model file starts the critic (and its target); another run's training checkpoint starts
  // every network and optimiser moment, so a run can go on with changed settings (another item
  // distribution, learning rate, ...) where --resume would refuse them. Its replay, step count
  // and running episodes stay behind: this is a new run.
  void init_from_file(const std::string& path) {
    const nn::SafetensorsFile f = nn::load_safetensors(path);
    auto fmt = f.metadata.find("format");
    if (fmt == f.metadata.end() || fmt->second != "grevit-checkpoint-1") {
      agent_.init_critic_from(*load_model(f.tensors, f.metadata, path), path);
      progress_ << "critic initialised from " << path << "\n";
      return;
    }
    if (f.metadata.count("checksum") && checkpoint_checksum(f.metadata, f.tensors) != f.metadata.at("checksum"))
      throw InputError(path + ": damaged checkpoint: its checksum does not match its contents (--init-from)");
    agent_.init_from_checkpoint(f.metadata, f.tensors, path);
    auto step = f.metadata.find("step");
    progress_ << "networks and optimiser moments initialised from the checkpoint " << path << " (its step "
              << (step == f.metadata.end() ? std::string("unknown") : step->second) << ")\n";
  }

  Episode make_episode(const Bin& bin) const {
    Episode e{Environment(bin, o_.agent.num_orientations), {}, nullptr};
    if (o_.warmup_policy != "random") e.warmup = make_heuristic(o_.warmup_policy);
    return e;
  }

  void start_episode(Episode& e) {
    // A sequence whose first block cannot be placed at all gives no transition: draw again.
    do {
      e.env.reset(new_sequence(e.env.bin()));
    } while (e.env.done());
    e.actions.clear();
    if (e.warmup) e.warmup->reset(e.env.bin(), o_.agent.num_orientations);
  }

  // Steps episode i, telling the targets and the warm-up heuristic (stateful heuristics track
  // placements). Returns true when the episode ended.
  bool step_episode(size_t i, int action) {
    Episode& e = episodes_list_[i];
    targets_->before_step(i, e.env, action);
    const float reward = static_cast<float>(e.env.step(action));
    targets_->after_step(i, e.env, reward);
    e.actions.push_back(action);
    if (e.warmup) e.warmup->observe(e.env.state(), e.env.placements().back());
    return e.env.done();
  }

  void act() {
    DecisionBatch d;
    for (const auto& e : episodes_list_) {
      d.envs.push_back(&e.env);
      d.states.push_back(&e.env.state());
      d.blocks.push_back(e.env.current_block());
      d.masks.push_back(e.env.mask().data());
    }
    targets_->before_acting(agent_, d, rng_);
    const std::vector<int64_t> actions =
        step_ < o_.warmup_steps ? warmup_actions(d) : targets_->behaviour(agent_, d, rng_);
    std::vector<double> finished;  // the ratios of the episodes that ended, in environment order
    for (size_t i = 0; i < episodes_list_.size(); ++i) {
      const bool done = step_episode(i, static_cast<int>(actions[i]));
      step_ += dp_.ranks();  // the job's steps: every rank steps as many environments
      if (done) {
        Episode& e = episodes_list_[i];
        targets_->episode_ended(i);
        finished.push_back(e.env.ratio());
        start_episode(e);
      }
    }
    for (double ratio : every_ranks_ratios(finished)) {
      recent_ratios_.push_back(ratio);
      if (recent_ratios_.size() > 100) recent_ratios_.pop_front();
      ++episodes_;
    }
  }

  // The ratios of the episodes every rank finished this step, in rank order (one process: its own).
  std::vector<double> every_ranks_ratios(const std::vector<double>& mine) const {
    if (dp_.ranks() == 1) return mine;
    const std::string bytes(reinterpret_cast<const char*>(mine.data()), mine.size() * sizeof(double));
    std::vector<double> all;
    for (const std::string& part : parallel::all_gather(bytes)) {
      const size_t at = all.size();
      all.resize(at + part.size() / sizeof(double));
      std::memcpy(all.data() + at, part.data(), part.size() / sizeof(double) * sizeof(double));
    }
    return all;
  }

  // The warm-up heuristic's actions, or uniformly random feasible ones.
  std::vector<int64_t> warmup_actions(const DecisionBatch& d) {
    std::vector<int64_t> actions;
    for (size_t i = 0; i < episodes_list_.size(); ++i) {
      const Episode& e = episodes_list_[i];
      actions.push_back(e.warmup ? e.warmup->choose(*d.states[i], d.blocks[i], d.masks[i])
                                 : random_feasible(d.masks[i], e.env.num_actions(), rng_));
    }
    return actions;
  }

  void learn() {
    const double progress = std::min(1.0, static_cast<double>(step_) / static_cast<double>(o_.steps));
    agent_.set_learning_rate_fraction(static_cast<float>(1.0 - (1.0 - o_.lr_final_fraction) * progress));
    if (step_ < o_.warmup_steps || step_ < learn_after_step_ || targets_->stored() < shard_.batch) return;
    update_credit_ += o_.updates_per_step * o_.envs;
    while (update_credit_ >= 1.0) {
      update_credit_ -= 1.0;
      const auto started = clock::now();
      // Several ranks: this rank's share of the batch, its gradients summed with the others'
      // before the step (data_parallel.h), the statistics those of the whole batch.
      const UpdateStats s = dp_.ranks() == 1 ? targets_->learn(agent_, rng_) : dp_.combine(targets_->learn(agent_, rng_));
      update_seconds_ += std::chrono::duration<double>(clock::now() - started).count();
      ++updates_in_run_;
      ++updates_;
      sum_.critic_loss += s.critic_loss;
      sum_.actor_loss += s.actor_loss;
      sum_.entropy += s.entropy;
      sum_.mean_q += s.mean_q;
      sum_.mean_target += s.mean_target;
      ++sum_count_;
    }
  }

  double train_ratio() const {
    if (recent_ratios_.empty()) return std::numeric_limits<double>::quiet_NaN();
    double s = 0;
    for (double r : recent_ratios_) s += r;
    return s / static_cast<double>(recent_ratios_.size());
  }

  void write_log_row() {
    if (dp_.rank() == 0) {  // rank 0 writes the job's log
      std::ofstream log(log_path(), std::ios::app);
      if (!log) throw std::runtime_error(log_path() + ": cannot append to the training log");
      const double n = std::max<int64_t>(sum_count_, 1);
      log << step_ << ',' << episodes_ << ',' << updates_ << ',' << sum_.critic_loss / n << ',' << sum_.actor_loss / n
          << ',' << sum_.entropy / n << ',' << o_.agent.alpha << ',' << sum_.mean_q / n << ',' << sum_.mean_target / n
          << ',' << train_ratio() << ',' << last_validation_ << ',' << std::fixed << std::setprecision(1) << elapsed_s_
          << ',' << std::defaultfloat << std::setprecision(6) << last_validation_q0_ << "\n";
      log.close();
      if (!log) throw std::runtime_error(log_path() + ": write failed");
      nn::sync_file(log_path());
    }
    sum_ = {};
    sum_count_ = 0;
    last_logged_step_ = step_;
  }

  void validate() {
    last_validated_step_ = step_;
    if (dp_.rank() != 0) return;  // every rank holds the same critic: rank 0 validates it and writes the models
    // The mean over the played bins (one bin: its ratio).
    double sum = 0;
    std::string per_bin;
    for (const auto& [bin, sequences] : validation_) {
      const double r = evaluate_greedy(agent_.critic(), bin, sequences, o_.agent.num_orientations);
      sum += r;
      char buf[64];
      std::snprintf(buf, sizeof buf, "%s%s %.4f", per_bin.empty() ? "" : ", ", to_string(bin).c_str(), r);
      per_bin += buf;
    }
    last_validation_ = sum / static_cast<double>(validation_.size());
    if (validation_.size() > 1) progress_ << "validation at step " << step_ << ": " << per_bin << "\n";
    last_validation_q0_ = mean_first_state_value();
    std::map<std::string, std::string> meta{{"step", std::to_string(step_)},
                                            {"validation_ratio", std::to_string(last_validation_)},
                                            {"train_bin", to_string(o_.bin)},
                                            {"stability", stability_name(o_.bin.stability)},
                                            {"train_data", o_.data},
                                            {"num_orientations", std::to_string(o_.agent.num_orientations)}};
    // The planners draw a model's futures from its distribution (policies.cpp). A model trained on
    // the built-in data records none and keeps the built-in Random futures the planners were tuned on.
    if (o_.items) meta["items"] = o_.items->to_json();
    save_model((fs::path(o_.out_dir) / "model.safetensors").string(), agent_, meta);
    if (last_validation_ > best_validation_) {
      best_validation_ = last_validation_;
      save_model((fs::path(o_.out_dir) / "best_model.safetensors").string(), agent_, meta);
    }
  }

  // The critic's own forecast of the greedy validation ratio: the mean over the validation
  // sequences of max_a Q(s_0, a) at their first state. Above the ratio the greedy policy then
  // reaches, the critic overestimates (for TD targets: the bias bootstrapping compounds).
  double mean_first_state_value() const {
    std::vector<State> states;
    std::vector<Block> blocks;
    std::vector<std::vector<uint8_t>> masks;
    // On the first played bin's sequences (the training bin's when it is played).
    const Bin& bin = validation_.front().first;
    for (const auto& seq : validation_.front().second) {
      if (seq.empty()) continue;
      states.emplace_back(bin);
      blocks.push_back(seq.front());
      masks.push_back(feasibility_mask(states.back(), seq.front(), o_.agent.num_orientations));
    }
    std::vector<const State*> sp;
    std::vector<const uint8_t*> mp;
    for (size_t i = 0; i < states.size(); ++i) {
      sp.push_back(&states[i]);
      mp.push_back(masks[i].data());
    }
    if (sp.empty()) return std::numeric_limits<double>::quiet_NaN();
    const Tensor q = evaluate_all_actions(agent_.critic(), sp, blocks, mp, -std::numeric_limits<float>::infinity());
    const int A = bin.num_actions();
    double sum = 0;
    for (size_t i = 0; i < sp.size(); ++i) {
      const float* row = q.data() + i * static_cast<size_t>(A);
      const std::vector<int> best = highest_q_actions(row, mp[i], A, 1);  // the greedy choice
      sum += best.empty() ? -std::numeric_limits<double>::infinity() : row[best.front()];
    }
    return sum / static_cast<double>(sp.size());
  }

  void print_progress(double elapsed, double elapsed_before) {
    const double run_time = elapsed - elapsed_before;
    const double rate = run_time > 0 ? static_cast<double>(step_ - start_step_) / run_time : 0.0;
    const double eta = rate > 0 ? static_cast<double>(o_.steps - step_) / rate : 0.0;
    char buf[256];
    std::snprintf(buf, sizeof buf,
                  "step %lld/%lld | %.1f steps/s | %lld updates | ETA %02d:%02d:%02d | ratio(last %zu ep) %.3f | "
                  "validation %.3f\n",
                  static_cast<long long>(step_), static_cast<long long>(o_.steps), rate,
                  static_cast<long long>(updates_), static_cast<int>(eta / 3600), static_cast<int>(eta / 60) % 60,
                  static_cast<int>(eta) % 60, recent_ratios_.size(), train_ratio(), last_validation_);
    progress_ << buf << std::flush;
  }

  // ---- Checkpoints.

  void save_checkpoint() {
    const std::string replay_name = replay_file_name(step_, dp_.rank());
    const fs::path replay = fs::path(o_.out_dir) / replay_name;
    targets_->save_buffer(replay.string());
    const std::string replay_checksum = file_checksum(replay, "the replay file just written");
    // Several ranks: each writes its own replay file; rank 0 receives every other rank's random
    // state, replay file and running episodes (after they were written) and keeps them in the one
    // checkpoint, under "rank.<r>.".
    std::vector<std::map<std::string, std::string>> other_ranks;
    nn::NamedTensors other_rank_tensors;
    if (dp_.ranks() > 1) {
      std::map<std::string, std::string> mine{{"replay_file", replay_name}, {"replay_checksum", replay_checksum}};
      const auto st = rng_.state();
      mine["rng"] = hex(st.s[0]) + hex(st.s[1]) + hex(st.s[2]) + hex(st.s[3]);
      for (size_t i = 0; i < episodes_list_.size(); ++i) {
        mine["episode." + std::to_string(i) + ".sequence"] = join_blocks(episodes_list_[i].env.sequence());
        mine["episode." + std::to_string(i) + ".actions"] = join_ints(episodes_list_[i].actions);
      }
      const std::vector<std::string> parts = parallel::gather_to_root(encode_fields(mine));
      // The training targets' own tensors differ by rank too (each rank's replay returns).
      nn::NamedTensors own_tensors;
      targets_->add_checkpoint_tensors(own_tensors);
      const std::vector<std::string> tensor_parts = parallel::gather_to_root(encode_tensors(own_tensors));
      if (dp_.rank() != 0) return;
      for (size_t r = 1; r < parts.size(); ++r) other_ranks.push_back(decode_fields(parts[r]));
      for (size_t r = 1; r < tensor_parts.size(); ++r)
        for (auto& [name, t] : decode_tensors(tensor_parts[r]))
          other_rank_tensors.emplace_back("rank." + std::to_string(r) + "." + name, std::move(t));
    }
    std::set<std::string> keep{replay_name};
    auto meta = run_fingerprint();
    for (size_t r = 0; r < other_ranks.size(); ++r) {
      for (const auto& [k, v] : other_ranks[r]) meta["rank." + std::to_string(r + 1) + "." + k] = v;
      keep.insert(other_ranks[r]["replay_file"]);
    }
    meta["run_id"] = run_id_;
    meta["replay_checksum"] = replay_checksum;
    if (fs::exists(log_path())) {  // a log removed during the run is not checked on resume
      meta["log_checksum"] = file_checksum(log_path(), "the training log");
      meta["log_bytes"] = std::to_string(fs::file_size(log_path()));
    }
    meta["format"] = "grevit-checkpoint-1";
    meta["step"] = std::to_string(step_);
    meta["episodes"] = std::to_string(episodes_);
    meta["updates"] = std::to_string(updates_);
    meta["update_credit"] = exact(update_credit_);
    meta["elapsed_s"] = exact(elapsed_s_);
    meta["best_validation"] = exact(best_validation_);
    meta["last_validation"] = exact(last_validation_);
    meta["last_validation_q0"] = exact(last_validation_q0_);
    meta["log.sum_count"] = std::to_string(sum_count_);
    meta["log.critic_loss"] = exact(sum_.critic_loss);
    meta["log.actor_loss"] = exact(sum_.actor_loss);
    meta["log.entropy"] = exact(sum_.entropy);
    meta["log.mean_q"] = exact(sum_.mean_q);
    meta["log.mean_target"] = exact(sum_.mean_target);
    meta["next_log"] = std::to_string(next_log_);
    meta["next_validation"] = std::to_string(next_validation_);
    meta["next_checkpoint"] = std::to_string(next_checkpoint_ > step_ ? next_checkpoint_ : step_ + o_.checkpoint_every);
    meta["replay_file"] = replay_name;
    if (learn_after_step_ > 0) meta["learn_after_step"] = std::to_string(learn_after_step_);
    const auto st = rng_.state();
    meta["rng"] = hex(st.s[0]) + hex(st.s[1]) + hex(st.s[2]) + hex(st.s[3]);
    std::string ratios;
    for (double r : recent_ratios_) ratios += (ratios.empty() ? "" : ",") + exact(r);
    meta["recent_ratios"] = ratios;
    for (size_t i = 0; i < episodes_list_.size(); ++i) {
      meta["episode." + std::to_string(i) + ".sequence"] = join_blocks(episodes_list_[i].env.sequence());
      meta["episode." + std::to_string(i) + ".actions"] = join_ints(episodes_list_[i].actions);
    }
    auto tensors = agent_.state();
    targets_->add_checkpoint_tensors(tensors);
    for (auto& named : other_rank_tensors) tensors.push_back(std::move(named));
    meta["checksum"] = checkpoint_checksum(meta, tensors);
    nn::save_safetensors(checkpoint_path(), tensors, meta);
    // Older replay files are no longer referenced.
    for (const auto& entry : fs::directory_iterator(o_.out_dir)) {
      const std::string name = entry.path().filename().string();
      if (name.rfind("replay-", 0) == 0 && !keep.count(name) && name.size() > 4 &&
          name.substr(name.size() - 4) == ".bin")
        fs::remove(entry.path());
    }
  }

  void restore() {
    const std::string path = checkpoint_path();
    nn::SafetensorsFile f = nn::load_safetensors(path);
    auto get = [&](const std::string& key) -> const std::string& {
      auto it = f.metadata.find(key);
      if (it == f.metadata.end()) throw std::runtime_error(path + ": checkpoint metadata lacks '" + key + "'");
      return it->second;
    };
    if (get("format") != "grevit-checkpoint-1") throw std::runtime_error(path + ": not a grevit training checkpoint");
    const bool has_id = f.metadata.count("run_id") > 0, has_sum = f.metadata.count("checksum") > 0;
    if (has_id != has_sum)
      throw InputError(path + ": damaged checkpoint: it has " +
                       (has_id ? "a run identity but no checksum" : "a checksum but no run identity"));
    if (has_sum) {
      const std::string computed = checkpoint_checksum(f.metadata, f.tensors);
      if (computed != get("checksum"))
        throw InputError(path + ": damaged checkpoint: its checksum is " + computed + ", it was written with " +
                         get("checksum") + " (restore the file, or start a new run in another --out folder)");
      run_id_ = get("run_id");
    } else {
      // Written before checkpoints carried an identity: nothing to check its replay and log against.
      run_id_ = new_run_id();
      progress_ << path << " has no run identity (written by an older grevit): its replay file and log are "
                << "taken unchecked; the run goes on as " << run_id_ << "\n";
    }
    if (f.metadata.count("ranks") && dp_.ranks() == 1)
      throw InputError(path + ": checkpoint was made by a job of ranks = '" + f.metadata.at("ranks") +
                       "' (mpirun -np), this run is one process; resume it with the same number of ranks");
    for (const auto& [key, value] : run_fingerprint()) {
      auto it = f.metadata.find(key);
      if (it == f.metadata.end() || it->second != value)
        throw std::runtime_error(path + ": checkpoint was made with " + key + " = '" +
                                 (it == f.metadata.end() ? std::string("(absent)") : it->second) + "', this run has '" +
                                 value + "'; use the same settings or another --out folder");
    }
    {  // A key written only when not fp32: the loop above cannot see a bf16 checkpoint resumed in fp32.
      auto it = f.metadata.find("linear_precision");
      const std::string made = it == f.metadata.end() ? "fp32" : it->second;
      const std::string asked = tensor::linear_precision_name(o_.linear_precision);
      if (made != asked)
        throw std::runtime_error(path + ": checkpoint was made with linear_precision = '" + made + "', this run has '" +
                                 asked + "'; resume with --precision " + made + " or use another --out folder");
    }
    // Rank r's own training-target tensors are kept as "rank.<r>.<name>": each rank takes its own
    // under the plain names, and no rank passes another's on.
    if (dp_.rank() > 0) {
      const std::string prefix = "rank." + std::to_string(dp_.rank()) + ".";
      std::vector<std::pair<std::string, Tensor>> own;
      for (const auto& [name, t] : f.tensors)
        if (name.rfind(prefix, 0) == 0) own.emplace_back(name.substr(prefix.size()), t);
      for (auto& [name, t] : own) f.tensors[name] = t;
    }
    for (auto it = f.tensors.begin(); it != f.tensors.end();)
      it = it->first.rfind("rank.", 0) == 0 ? f.tensors.erase(it) : std::next(it);
    targets_->take_checkpoint_tensors(f.tensors, path);
    agent_.load_state(f.tensors, path);
    auto integer = [&](const std::string& key, int64_t lo = 0, int64_t hi = kMaxCheckpointCount) {
      return parse_int(get(key), lo, hi, path + ": checkpoint metadata '" + key + "'");
    };
    auto number = [&](const std::string& key) { return parse_double(get(key), path + ": checkpoint metadata '" + key + "'"); };
    step_ = integer("step");
    start_step_ = step_;
    episodes_ = integer("episodes");
    updates_ = integer("updates");
    update_credit_ = number("update_credit");
    elapsed_s_ = number("elapsed_s");
    best_validation_ = number("best_validation");
    last_validation_ = number("last_validation");
    // Absent in checkpoints written before the column existed.
    last_validation_q0_ = f.metadata.count("last_validation_q0") ? number("last_validation_q0")
                                                                 : std::numeric_limits<double>::quiet_NaN();
    next_log_ = integer("next_log");
    next_validation_ = integer("next_validation");
    next_checkpoint_ = integer("next_checkpoint");
    // Absent in checkpoints written before a refill could happen.
    learn_after_step_ = f.metadata.count("learn_after_step") ? integer("learn_after_step") : 0;
    // The log's running sums since its last row (absent in checkpoints written before they were
    // kept: those resume with empty sums, and the first row after the resume differs).
    sum_ = {};
    sum_count_ = 0;
    if (f.metadata.count("log.sum_count")) {
      sum_count_ = integer("log.sum_count");
      sum_.critic_loss = static_cast<float>(number("log.critic_loss"));
      sum_.actor_loss = static_cast<float>(number("log.actor_loss"));
      sum_.entropy = static_cast<float>(number("log.entropy"));
      sum_.mean_q = static_cast<float>(number("log.mean_q"));
      sum_.mean_target = static_cast<float>(number("log.mean_target"));
    }
    const std::string replay_name = get(own_key("replay_file"));
    if (replay_name.rfind("replay-", 0) != 0 || replay_name.find('/') != std::string::npos)
      throw std::runtime_error(path + ": checkpoint metadata 'replay_file' = '" + replay_name +
                               "': expected a file name replay-<step>.bin");
    if (dp_.rank() == 0) {
      std::set<std::string> keep{replay_name};
      for (int r = 1; r < dp_.ranks(); ++r) keep.insert(get("rank." + std::to_string(r) + ".replay_file"));
      remove_stale_files(keep);
    }
    const fs::path buffer = fs::path(o_.out_dir) / replay_name;
    require_regular_file(buffer, "the checkpoint's replay file");
    if (fs::exists(buffer) && f.metadata.count(own_key("replay_checksum"))) {
      const std::string computed = file_checksum(buffer, "the checkpoint's replay file");
      if (computed != get(own_key("replay_checksum")))
        throw InputError(buffer.string() + ": not the replay file this checkpoint wrote (checksum " + computed +
                         ", the checkpoint's " + get(own_key("replay_checksum")) +
                         "): another run's file or a damaged one");
    }
    if (o_.refill_missing_replay && !fs::exists(buffer)) {
      learn_after_step_ = step_ + o_.warmup_steps;
      progress_ << "the checkpoint's replay file " << buffer.string() << " is missing: the replay starts empty and "
                << "the current policy refills it for " << o_.warmup_steps << " steps before the updates go on\n";
    } else {
      targets_->load_buffer(buffer.string());
    }
    if (dp_.ranks() > 1) learn_after_step_ = parallel::allreduce_max(learn_after_step_);  // one refill for all
    const std::string& r = get(own_key("rng"));
    if (r.size() != 64 || r.find_first_not_of("0123456789abcdef") != std::string::npos)
      throw std::runtime_error(path + ": malformed rng state (expected 64 hex digits)");
    tensor::Rng::State st;
    for (int i = 0; i < 4; ++i) st.s[i] = std::stoull(r.substr(static_cast<size_t>(16 * i), 16), nullptr, 16);
    rng_.set_state(st);
    recent_ratios_.clear();
    {
      std::istringstream is(get("recent_ratios"));
      std::string item;
      while (std::getline(is, item, ','))
        recent_ratios_.push_back(parse_double(item, path + ": checkpoint metadata 'recent_ratios'"));
    }
    episodes_list_.clear();
    for (int i = 0; i < shard_.envs; ++i) {
      const std::string key = own_key("episode." + std::to_string(i));
      Episode e = make_episode(slot_bin(shard_, static_cast<size_t>(i)));
      e.env.reset(split_blocks(get(key + ".sequence"), path + ": checkpoint metadata '" + key + ".sequence'"));
      if (e.warmup) e.warmup->reset(e.env.bin(), o_.agent.num_orientations);
      episodes_list_.push_back(std::move(e));
      // Replaying the actions rebuilds what the targets record of the running episode too.
      const std::string what = path + ": checkpoint metadata '" + key + ".actions'";
      for (int a : split_actions(get(key + ".actions"), episodes_list_.back().env.num_actions(), what)) {
        Environment& env = episodes_list_.back().env;
        if (env.done() || !env.mask()[static_cast<size_t>(a)])
          throw std::runtime_error(what + ": action " + std::to_string(a) + " is not feasible at step " +
                                   std::to_string(env.placements().size()) + " of its episode");
        step_episode(episodes_list_.size() - 1, a);
      }
    }
    if (dp_.rank() == 0) {  // rank 0 keeps the job's log
      if (f.metadata.count("log_checksum"))
        keep_checkpoints_log(get("log_checksum"), integer("log_bytes"));
      else
        truncate_log();
    }
    progress_ << "resumed from " << path << " at step " << step_ << "\n";
  }

  // Keeps the log as the checkpoint saw it, its first `bytes` bytes with that checksum: what was
  // written after it (rows the resumed run writes again, a line cut short by a kill) goes.
  void keep_checkpoints_log(const std::string& checksum, int64_t bytes) {
    require_regular_file(log_path(), "the training log");
    std::ifstream in(log_path(), std::ios::binary);
    if (!in)
      throw InputError(log_path() + ": missing; the checkpoint was written with this log (restore it, or start a "
                       "new run in another --out folder)");
    std::error_code ec;
    if (static_cast<int64_t>(fs::file_size(log_path(), ec)) < bytes || ec)
      throw InputError(log_path() + ": not the log this checkpoint was written with (shorter than its " +
                       std::to_string(bytes) + " bytes then): another run's log or a changed one");
    std::string text(static_cast<size_t>(bytes), '\0');
    in.read(text.data(), bytes);
    Checksum c;
    c.add(text);
    if (in.gcount() != bytes || c.hex() != checksum)
      throw InputError(log_path() + ": not the log this checkpoint was written with (its first " +
                       std::to_string(bytes) + " bytes have checksum " + c.hex() + ", the checkpoint's " + checksum +
                       "): another run's log or a changed one; appending to it would mix two runs");
    in.close();
    // The last row's step (none when only the header is there).
    size_t end = text.size();
    if (end > 0 && text[end - 1] == '\n') --end;
    const size_t nl = end > 0 ? text.rfind('\n', end - 1) : std::string::npos;
    const size_t begin = nl == std::string::npos ? 0 : nl + 1;
    const std::string last = text.substr(begin, end - begin);
    last_logged_step_ = -1;
    if (!last.empty() && last.rfind("step,", 0) != 0)
      last_logged_step_ =
          parse_int(last.substr(0, last.find(',')), 0, kMaxCheckpointCount, log_path() + ": last row's step");
    const std::string tmp = log_path() + ".tmp";
    {
      std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
      out << text;
      out.flush();
      if (!out) throw std::runtime_error(tmp + ": cannot write");
    }
    nn::commit_file(tmp, log_path());
  }

  // For checkpoints without a log checksum: keeps the log's rows up to the checkpoint's step.
  void truncate_log() {
    require_regular_file(log_path(), "the training log");
    std::ifstream in(log_path());
    std::vector<std::string> keep;
    std::string line;
    int64_t line_no = 1;
    if (in && std::getline(in, line)) keep.push_back(line);
    while (std::getline(in, line)) {
      ++line_no;
      if (line.empty()) continue;
      const int64_t row_step = parse_int(line.substr(0, line.find(',')), 0, kMaxCheckpointCount,
                                         log_path() + ":" + std::to_string(line_no) + ": step");
      if (row_step <= step_) {
        keep.push_back(line);
        last_logged_step_ = row_step;
      }
    }
    in.close();
    if (keep.empty()) keep.push_back(kLogHeader);
    const std::string tmp = log_path() + ".tmp";
    {
      std::ofstream out(tmp, std::ios::trunc);
      for (const auto& l : keep) out << l << "\n";
      out.flush();
      if (!out) throw std::runtime_error(tmp + ": cannot write");
    }
    nn::commit_file(tmp, log_path());
  }

  // What a crash can leave behind: temporary files of interrupted writes, and replay files no
  // checkpoint refers to (a kill between a replay write and its checkpoint's; ~100 MB each).
  // `keep_replay` holds the current checkpoint's replay files, one per rank (empty: there is none).
  void remove_stale_files(const std::set<std::string>& keep_replay) {
    for (const auto& entry : fs::directory_iterator(o_.out_dir)) {
      const std::string name = entry.path().filename().string();
      auto ends_with = [&](const std::string& tail) {
        return name.size() >= tail.size() && name.compare(name.size() - tail.size(), tail.size(), tail) == 0;
      };
      const bool ours_tmp = ends_with(".tmp") && (name.rfind("replay-", 0) == 0 || name == "checkpoint.safetensors.tmp" ||
                                                  name == "model.safetensors.tmp" ||
                                                  name == "best_model.safetensors.tmp" || name == "log.csv.tmp");
      const bool stale_replay = name.rfind("replay-", 0) == 0 && ends_with(".bin") && !keep_replay.count(name);
      if (ours_tmp || stale_replay) {
        progress_ << "removing " << entry.path().string() << " (left by an interrupted run)\n";
        fs::remove(entry.path());
      }
    }
  }

  // The settings a resume must keep; a job of several ranks adds their number (the environments'
  // and the batch's split, and the random streams, depend on it).
  std::map<std::string, std::string> run_fingerprint() const {
    auto m = fingerprint(o_, *targets_);
    if (dp_.ranks() > 1) m["ranks"] = std::to_string(dp_.ranks());
    return m;
  }

  TrainOptions o_;
  DataParallel dp_;
  TrainOptions shard_;  // this rank's share of o_ (the whole of it in one process)
  double act_seconds_ = 0.0, update_seconds_ = 0.0;  // this process's, for print_parallel_timing
  int64_t updates_in_run_ = 0;
  std::string run_id_;  // this run's identity, kept in its checkpoints
  std::ostream& progress_;
  GREViTAgent agent_;
  std::unique_ptr<TrainingTargets> targets_;
  tensor::Rng rng_;
  std::vector<Episode> episodes_list_;
  std::vector<std::pair<Bin, std::vector<std::vector<Block>>>> validation_;  // per played bin
  std::deque<double> recent_ratios_;
  int64_t step_ = 0, start_step_ = 0, episodes_ = 0, updates_ = 0;
  int64_t learn_after_step_ = 0;  // no updates before this step (a refilled replay, refill_missing_replay)
  double update_credit_ = 0.0, elapsed_s_ = 0.0;
  double best_validation_ = -1.0, last_validation_ = std::numeric_limits<double>::quiet_NaN();
  double last_validation_q0_ = std::numeric_limits<double>::quiet_NaN();
  int64_t next_log_ = 0, next_validation_ = 0, next_checkpoint_ = 0, last_logged_step_ = -1;
  int64_t last_validated_step_ = -1;  // this process's last validation (not kept in checkpoints)
  UpdateStats sum_;
  int64_t sum_count_ = 0;
};

}  // namespace

void for_each_greedy_episode(const GREViTNetwork& critic, const Bin& bin,
                             const std::vector<std::vector<Block>>& sequences, int num_orientations,
                             const std::function<void(size_t, const Environment&)>& finished, int max_batch) {
  // The sequences advance in lock-step, so each decision of up to max_batch of them is one
  // batched forward pass; results are those of GREViTPolicy played on each sequence alone. Only
  // one batch of environments exists at a time (memory stays flat however many sequences).
  const int A = bin.num_actions();
  const size_t batch = static_cast<size_t>(std::max(max_batch, 1));
  std::vector<Environment> envs;
  for (size_t start = 0; start < sequences.size(); start += batch) {
    const size_t end = std::min(sequences.size(), start + batch);
    envs.clear();
    for (size_t i = start; i < end; ++i) {
      envs.emplace_back(bin, num_orientations);
      envs.back().reset(sequences[i]);
    }
    while (true) {
      std::vector<size_t> live;
      std::vector<const State*> states;
      std::vector<Block> blocks;
      std::vector<const uint8_t*> masks;
      for (size_t k = 0; k < envs.size(); ++k)
        if (!envs[k].done()) {
          live.push_back(k);
          states.push_back(&envs[k].state());
          blocks.push_back(envs[k].current_block());
          masks.push_back(envs[k].mask().data());
        }
      if (live.empty()) break;
      std::vector<std::vector<uint8_t>> storage(masks.size());  // the decisions' masks (decision_mask)
      for (size_t k = 0; k < masks.size(); ++k) masks[k] = decision_mask(critic, *states[k], blocks[k], masks[k], storage[k]);
      const Tensor q = greedy_q_values(critic, states, blocks, masks, num_orientations);
      const std::vector<int64_t> best = rl::greedy_actions(q, mask_tensor(masks, A));
      for (size_t k = 0; k < live.size(); ++k) envs[live[k]].step(static_cast<int>(best[k]));
    }
    for (size_t k = 0; k < envs.size(); ++k) finished(start + k, envs[k]);
  }
}

std::vector<EpisodeResult> run_greedy_episodes(const GREViTNetwork& critic, const Bin& bin,
                                               const std::vector<std::vector<Block>>& sequences, int num_orientations,
                                               int max_batch) {
  std::vector<EpisodeResult> out(sequences.size());
  for_each_greedy_episode(
      critic, bin, sequences, num_orientations,
      [&](size_t i, const Environment& e) { out[i] = {e.ratio(), e.placements()}; }, max_batch);
  return out;
}

double evaluate_greedy(const GREViTNetwork& critic, const Bin& bin, const std::vector<std::vector<Block>>& sequences,
                       int num_orientations) {
  const auto results = run_greedy_episodes(critic, bin, sequences, num_orientations);
  double sum = 0;
  for (const auto& r : results) sum += r.ratio;
  return results.empty() ? 0.0 : sum / static_cast<double>(results.size());
}

MemoryEstimate estimate_memory(const TrainOptions& o) {
  MemoryEstimate m;
  const int64_t cells = o.bin.cells(), actions = o.bin.num_actions(), cap = o.replay_capacity;
  if (o.rollout_policy.empty()) {
    // rl::ReplayBuffer: two observations (cells + 3 floats), two action masks (bits), action,
    // reward, done; and the trainer's return per slot.
    const int64_t obs = cells + 3, words = (actions + 63) / 64;
    m.replay_bytes = cap * (2 * obs * 4 + 2 * words * 8 + 8 + 4 + 1 + 4);
  } else {
    m.replay_bytes = cap * ((cells + 3) + actions * 2);  // ActionValueBuffer: a state row, a uint16 per action
  }
  // Trained networks hold value, gradient and Adam's two moments; target networks a value.
  const AgentConfig& a = o.agent;
  const int64_t critic = a.critic.parameter_count(), actor = a.actor.parameter_count();
  const int64_t critics = a.twin_critics ? 2 : 1;
  m.network_bytes = 4 * (critics * critic * (4 + 1) + actor * 4);
  // What one update keeps for its backward pass, per token (batch x 6 orientations x cells) and
  // layer: layer-norm outputs and residuals, q/k/v, attention weights over the neighbourhood,
  // the MLP's hidden activations before and after GELU.
  auto per_update = [&](const NetworkConfig& c) {
    const int64_t k = int64_t{2 * c.radius + 1} * (2 * c.radius + 1);
    const int64_t per_token_layer = 10 * int64_t{c.features} + 2 * int64_t{c.mlp_hidden} + c.heads * k;
    const int64_t tokens = int64_t{o.batch} * kNumOrientations * cells;
    return 4 * tokens * (per_token_layer * std::max(c.layers, 1) + 4 * int64_t{c.features});
  };
  m.activation_bytes = critics * per_update(a.critic) + (o.rollout_policy.empty() ? per_update(a.actor) : 0);
  m.total_bytes = m.replay_bytes + m.network_bytes + m.activation_bytes + m.base_bytes;
  return m;
}

int64_t machine_memory_bytes() {
  std::ifstream in("/proc/meminfo");
  std::string key, unit;
  int64_t kb = 0;
  while (in >> key >> kb >> unit)
    if (key == "MemTotal:") return kb * 1024;
  return 0;
}

void train(const TrainOptions& options, std::ostream& progress, const std::atomic<bool>* stop) {
  if (options.out_dir.empty()) throw InputError("train: the output folder (--out) is empty");
  const MemoryEstimate m = estimate_memory(options);
  const int64_t machine = machine_memory_bytes();
  auto mb = [](int64_t bytes) { return std::to_string((bytes + (1 << 20) - 1) >> 20) + " MB"; };
  const std::string estimate = "memory estimate " + mb(m.total_bytes) + " (replay " + mb(m.replay_bytes) +
                               ", networks " + mb(m.network_bytes) + ", activations of one update " +
                               mb(m.activation_bytes) + ")";
  if (machine > 0 && m.total_bytes > machine)
    throw InputError("train: " + estimate + " exceeds this machine's memory (" + mb(machine) +
                     ", /proc/meminfo MemTotal); lower --replay, --batch or the network's size");
  progress << estimate << (machine > 0 ? ", machine " + mb(machine) : std::string()) << "\n";
  // The precision is the process's (tensor::linear reads it); restored however the run ends.
  struct PrecisionScope {
    tensor::LinearPrecision saved = tensor::linear_precision();
    explicit PrecisionScope(tensor::LinearPrecision p) { tensor::set_linear_precision(p); }
    ~PrecisionScope() { tensor::set_linear_precision(saved); }
  } precision_scope(options.linear_precision);
  try {
    Trainer(options, progress).run(stop);
  } catch (const fs::filesystem_error& e) {
    // A folder that vanished, a full disk, lost permissions: name the path and the reason.
    std::string paths = e.path1().string();
    if (!e.path2().empty()) paths += "' -> '" + e.path2().string();
    throw InputError(options.out_dir + ": file operation on '" + paths + "' failed: " + e.code().message());
  }
}

}  // namespace grevit::bpp::agent
