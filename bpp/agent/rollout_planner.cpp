#include "bpp/agent/rollout_planner.h"

#include <omp.h>

#include <algorithm>
#include <atomic>
#include <limits>
#include <stdexcept>

#include "bpp/agent/agent.h"
#include "bpp/agent/decision_seed.h"
#include "bpp/agent/rollout.h"
#include "bpp/rng.h"
#include "bpp/sequences.h"

namespace grevit::bpp::agent {

void RolloutPlannerConfig::validate() const {
  auto bad = [](const std::string& what) { throw InputError("rollout planner: " + what); };
  if (lookahead < 1 || lookahead > 64) bad("lookahead " + std::to_string(lookahead) + " is not in 1..64");
  if (candidates < 1) bad("candidates " + std::to_string(candidates) + " must be >= 1");
  if (futures < 1) bad("futures " + std::to_string(futures) + " must be >= 1");
  (void)make_rollout_policy(base_policy);  // names the valid ones
}

RolloutPlanner::RolloutPlanner(std::shared_ptr<const GREViTNetwork> critic, RolloutPlannerConfig config)
    : critic_(std::move(critic)), config_(std::move(config)) {
  if (!critic_) throw std::invalid_argument("RolloutPlanner: no critic");
  config_.validate();
}

void RolloutPlanner::reset(const Bin&, int num_orientations) {
  num_orientations_ = num_orientations;
  upcoming_.clear();
  decisions_ = 0;
}

void RolloutPlanner::preview(const Block* upcoming, size_t count) { upcoming_.assign(upcoming, upcoming + count); }

int RolloutPlanner::choose(const State& state, const Block& block, const uint8_t* feasible) {
  std::vector<uint8_t> storage;
  const uint8_t* mask = decision_mask(*critic_, state, block, feasible, storage);
  const Bin& bin = state.bin;
  const std::vector<float> q =
      evaluate_all_actions(*critic_, {&state}, {block}, {mask}, -std::numeric_limits<float>::infinity()).to_vector();
  candidates_ = highest_q_actions(q.data(), mask, bin.num_actions(), config_.candidates);

  // The futures: the preview, then Random blocks (or the distribution's) unless the preview shows
  // the sequence ending.
  const bool sequence_ends = upcoming_.size() < static_cast<size_t>(config_.lookahead - 1);
  const int num_futures = sequence_ends ? 1 : config_.futures;  // a known future needs one rollout
  uint64_t stream = decision_seed(config_.seed, state, block, upcoming_);
  std::vector<std::vector<Block>> futures(static_cast<size_t>(num_futures), upcoming_);
  const size_t seen = decisions_ + 1 + upcoming_.size();  // blocks of the sequence known so far
  if (!sequence_ends)
    for (auto& f : futures) {
      const uint64_t s = splitmix64(stream);
      const std::vector<Block> tail =
          config_.futures_from ? config_.futures_from->future(bin, s, seen) : generate_random(bin, s);
      f.insert(f.end(), tail.begin(), tail.end());
    }

  // Candidates are independent: OpenMP threads share them, each with its own base policy and mask
  // buffer. A value depends on its candidate and the futures only, so any thread count gives the
  // same values (inside `grevit eval --threads N`, N > 1, this runs on one thread per episode).
  const int threads = std::max(1, std::min(omp_get_max_threads(), static_cast<int>(candidates_.size())));
  while (bases_.size() < static_cast<size_t>(threads)) bases_.push_back(make_rollout_policy(config_.base_policy));
  scratch_masks_.resize(static_cast<size_t>(threads) * static_cast<size_t>(bin.num_actions()));
  values_.assign(candidates_.size(), 0.0f);
  const int num_candidates = static_cast<int>(candidates_.size());
  std::atomic<bool> stopped{false};
#pragma omp parallel for schedule(dynamic) num_threads(threads)
  for (int c = 0; c < num_candidates; ++c) {
    const size_t t = static_cast<size_t>(omp_get_thread_num());
    uint8_t* scratch = scratch_masks_.data() + t * static_cast<size_t>(bin.num_actions());
    State after = state;
    const Action act = decode_action(bin, candidates_[static_cast<size_t>(c)]);
    apply_placement(after, oriented(block, act.o), act.x, act.y);
    long total = 0;
    for (const auto& f : futures) {
      if (stop_ && (stopped.load(std::memory_order_relaxed) || stop_())) {
        stopped = true;
        break;
      }
      total += rollout_volume_into(*bases_[t], after, f.data(), f.size(), num_orientations_, scratch);
    }
    const double mean = static_cast<double>(total) / num_futures + block.volume();
    values_[static_cast<size_t>(c)] = static_cast<float>(mean / bin.volume());
  }
  if (stopped) return kNoPlacement;  // before any state changes: a stopped decision never happened
  // The best value; ties keep the earlier (higher-Q) candidate.
  size_t best = 0;
  for (size_t c = 1; c < values_.size(); ++c)
    if (values_[c] > values_[best]) best = c;
  upcoming_.clear();
  ++decisions_;
  return candidates_.empty() ? kNoPlacement : candidates_[best];
}

}  // namespace grevit::bpp::agent
