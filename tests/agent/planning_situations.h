// Fixtures shared by the planner tests: a small random critic and mid-episode situations.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <memory>
#include <vector>

#include "bpp/agent/network.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"

namespace grevit::bpp::agent::fixtures {

// An untrained critic for bins up to 6x6 (cheap; its Q is nearly flat).
inline std::shared_ptr<const GREViTNetwork> random_critic(uint64_t seed) {
  tensor::Rng rng(seed);
  const NetworkConfig c{.features = 8, .heads = 2, .layers = 2, .radius = 1, .mlp_hidden = 16, .patch_side = 3,
                        .max_side = 6};
  return std::make_shared<const GREViTNetwork>(c, rng);
}

// A state part-way through a Random sequence, reached by HM, with the blocks still to come.
struct Situation {
  State state;
  std::vector<Block> blocks;  // blocks[0] = the block to place now
};

inline Situation situation(const Bin& bin, uint64_t seed, size_t placed) {
  const auto seq = generate_sequence(Dataset::Random, bin, seed);
  Environment env(bin);
  env.reset(seq);
  auto hm = make_heuristic("hm-full");
  for (size_t i = 0; i < placed && !env.done(); ++i)
    env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
  EXPECT_FALSE(env.done()) << "seed " << seed << ": choose a situation with a block to place";
  return {env.state(), std::vector<Block>(seq.begin() + static_cast<std::ptrdiff_t>(env.step_index()), seq.end())};
}

}  // namespace grevit::bpp::agent::fixtures
