#include "bpp/policy.h"

#include <algorithm>
#include <stdexcept>

namespace grevit::bpp {

void show_preview(PlacementPolicy& policy, const std::vector<Block>& sequence, size_t current) {
  const size_t k = static_cast<size_t>(std::max(1, policy.lookahead()));
  if (k == 1) return;
  const size_t next = current + 1;
  policy.preview(sequence.data() + next, std::min(k - 1, sequence.size() - next));
}

EpisodeResult run_episode(PlacementPolicy& policy, const Bin& bin, const std::vector<Block>& sequence,
                          int num_orientations) {
  Environment env(bin, num_orientations);
  env.reset(sequence);
  policy.reset(bin, num_orientations);
  while (!env.done()) {
    show_preview(policy, sequence, env.step_index());
    const int a = policy.choose(env.state(), env.current_block(), env.mask().data());
    if (a == kNoPlacement) break;  // the policy closes the bin
    if (a < 0 || a >= env.num_actions() || !env.mask()[static_cast<size_t>(a)]) {
      throw std::logic_error("policy '" + policy.name() + "' chose infeasible action " + std::to_string(a));
    }
    env.step(a);
    policy.observe(env.state(), env.placements().back());
  }
  return {env.ratio(), env.placements()};
}

}  // namespace grevit::bpp
