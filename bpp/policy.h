// The placement-policy interface shared by the heuristics, the learned GREViT policy and planners,
// and a small episode runner.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "bpp/environment.h"

namespace grevit::bpp {

inline constexpr int kNoPlacement = -1;

class PlacementPolicy {
 public:
  virtual ~PlacementPolicy() = default;
  virtual std::string name() const = 0;
  // Called at the start of every sequence, before the first choose().
  virtual void reset(const Bin& bin, int num_orientations) {
    (void)bin;
    (void)num_orientations;
  }
  // Returns an action index (o*X*Y + x*Y + y) whose mask entry is 1, or kNoPlacement when the
  // policy's own rule offers no feasible place for the block (a candidate-point heuristic whose
  // candidates all fail): the bin is then closed and the episode ends, as when no action is
  // feasible at all. `mask` has 6*X*Y entries and at least one of them is 1.
  virtual int choose(const State& state, const Block& block, const uint8_t* mask) = 0;
  // How many blocks the policy sees at each decision, the current one included (the paper's k;
  // 1 = no preview).
  virtual int lookahead() const { return 1; }
  // Called before every choose() when lookahead() > 1 with the blocks that arrive after the current
  // one: lookahead() - 1 of them, fewer near the end of the sequence.
  virtual void preview(const Block* upcoming, size_t count) {
    (void)upcoming;
    (void)count;
  }
  // Told of every placement right after it is made (`after` = the state with the block placed), so
  // that stateful policies (candidate-point lists, EMS lists) can update.
  virtual void observe(const State& after, const Placement& placement) {
    (void)after;
    (void)placement;
  }
};

struct EpisodeResult {
  double ratio = 0.0;
  std::vector<Placement> placements;
};

// Shows a policy with lookahead() > 1 the blocks after sequence[current] (lookahead() - 1 of them,
// fewer near the end), as before each of its decisions; nothing for other policies.
void show_preview(PlacementPolicy& policy, const std::vector<Block>& sequence, size_t current);

// Plays one sequence with `policy` (reset, then choose/step/observe until done or until the policy
// returns kNoPlacement). Throws std::logic_error if the policy returns an action that is not
// feasible.
EpisodeResult run_episode(PlacementPolicy& policy, const Bin& bin, const std::vector<Block>& sequence,
                          int num_orientations = kNumOrientations);

}  // namespace grevit::bpp
