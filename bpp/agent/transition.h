// One step of experience in the bin packing MDP, as the GREViT trainer stores and augments it.
#pragma once

#include <limits>

#include "bpp/environment.h"

namespace grevit::bpp::agent {

struct Transition {
  State state;            // heightmap before the step (its bin is the bin of the transition)
  Block block;            // the block placed
  int action = 0;         // o*X*Y + x*Y + y in state.bin
  float reward = 0.0f;    // block volume / bin volume of the bin the episode ran in
  State next_state;       // heightmap after the step (same bin)
  Block next_block;       // the next block (meaningless when done)
  bool done = false;      // no next block, or the next block has no feasible placement
  // The rewards actually collected from this step to the end of its episode (the Monte Carlo
  // return of the policy that acted), or NaN when unknown (e.g. after an extraction, which
  // changes the future). The packing MDP is deterministic, so it is an exact return.
  float return_to_go = std::numeric_limits<float>::quiet_NaN();
};

}  // namespace grevit::bpp::agent
