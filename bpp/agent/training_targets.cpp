// Picking the kind of critic target, and the exploration draw the loop and a kind share
// (training_targets.h).
#include "bpp/agent/training_targets.h"

#include <algorithm>

namespace grevit::bpp::agent {

std::unique_ptr<TrainingTargets> make_training_targets(const TrainOptions& options) {
  return options.rollout_policy.empty() ? make_td_targets(options) : make_rollout_targets(options);
}

std::vector<Bin> played_bins(const TrainOptions& o) {
  std::vector<Bin> out;
  for (const Bin& b : o.episode_bins)
    if (std::find(out.begin(), out.end(), b) == out.end()) out.push_back(b);
  if (out.empty()) out.push_back(o.bin);
  return out;
}

Bin slot_bin(const TrainOptions& o, size_t env_index) {
  return o.episode_bins.empty() ? o.bin : o.episode_bins[env_index % o.episode_bins.size()];
}

int random_feasible(const uint8_t* mask, int num_actions, tensor::Rng& rng) {
  std::vector<int> feasible;
  for (int a = 0; a < num_actions; ++a)
    if (mask[a]) feasible.push_back(a);
  return feasible[rng.below(feasible.size())];
}

}  // namespace grevit::bpp::agent
