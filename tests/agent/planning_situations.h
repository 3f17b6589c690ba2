// Fixtures shared by the planner and network tests: a small random critic, mid-episode
// situations, and the settings of how a model is played.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <map>
#include <memory>
#include <stdexcept>
#include <string>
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

// The weights of `net` in a network configured as `config`, which differs from net's only in how
// the model is played (flush placements, the lattice reading, symmetries).
inline std::shared_ptr<GREViTNetwork> with_config(const GREViTNetwork& net, const NetworkConfig& config) {
  tensor::Rng rng(0);
  auto out = std::make_shared<GREViTNetwork>(config, rng);
  std::map<std::string, tensor::Tensor> weights;
  for (const auto& [name, t] : net.state()) weights[name] = t;
  out->load_state(weights, "test");
  return out;
}

// A setting of how a model is played travels in its metadata: absent from the metadata of
// `unset`, written as `value` in that of `set`, read back to `set`, and each of `bad` refused.
inline void expect_setting_travels(const NetworkConfig& unset, const NetworkConfig& set, const std::string& key,
                                   const std::string& value, const std::vector<std::string>& bad) {
  const std::string full = "critic." + key;
  EXPECT_EQ(unset.to_metadata("critic.").count(full), 0u) << key;  // written only when set
  const auto m = set.to_metadata("critic.");
  ASSERT_EQ(m.count(full), 1u) << key;
  EXPECT_EQ(m.at(full), value);
  EXPECT_EQ(NetworkConfig::from_metadata(m, "critic.", "test"), set) << key;
  for (const std::string& v : bad) {
    auto broken = m;
    broken[full] = v;
    EXPECT_THROW(NetworkConfig::from_metadata(broken, "critic.", "test"), std::runtime_error) << key << " = " << v;
  }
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
