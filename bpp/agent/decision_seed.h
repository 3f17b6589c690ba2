// The seed of a planner's decision: a hash of what the decision sees (heightmap, current block,
// preview) and the planner's own seed. A decision's sampled futures come from it, so the same
// decision always sees the same futures, whichever thread, thread count or episode order reaches it.
#pragma once

#include <cstdint>
#include <vector>

#include "bpp/environment.h"
#include "bpp/rng.h"

namespace grevit::bpp::agent {

inline uint64_t decision_seed(uint64_t seed, const State& state, const Block& block, const std::vector<Block>& preview) {
  uint64_t h = seed ^ 0x6a09e667f3bcc908ULL;
  auto mix = [&h](uint64_t v) {
    h ^= v + 0x9E3779B97F4A7C15ULL + (h << 6) + (h >> 2);
    splitmix64(h);
  };
  for (int i = 0; i < state.bin.cells(); ++i) mix(state.h[static_cast<size_t>(i)]);
  mix(static_cast<uint64_t>(block.x) | static_cast<uint64_t>(block.y) << 8 | static_cast<uint64_t>(block.z) << 16);
  for (const Block& b : preview)
    mix(static_cast<uint64_t>(b.x) | static_cast<uint64_t>(b.y) << 8 | static_cast<uint64_t>(b.z) << 16);
  return splitmix64(h);
}

}  // namespace grevit::bpp::agent
