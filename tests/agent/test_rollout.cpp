// Rollout action values (the targets of `grevit train --targets rollout`), their buffer, and the
// critic's regression step on them.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <utility>

#include "bpp/agent/agent.h"
#include "bpp/agent/rollout.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;

// The environment itself, stepped action by action, as the reference for a rollout value.
double reference_value(const Environment& at, int action, PlacementPolicy& policy) {
  Environment e = at;
  const long before = e.placed_volume();
  e.step(action);
  while (!e.done()) e.step(policy.choose(e.state(), e.current_block(), e.mask().data()));
  return static_cast<double>(e.placed_volume() - before) / e.bin().volume();
}

TEST(RolloutValues, MatchTheEnvironmentPlayingTheHeuristic) {
  const Bin bin{8, 8, 8};
  for (Dataset d : {Dataset::Random, Dataset::Cut2}) {
    const auto seq = generate_sequence(d, bin, 17);
    Environment env(bin);
    env.reset(seq);
    auto hm = make_heuristic("hm-full");
    // Value the states after 0, 5 and 10 placements (HM playing the prefix).
    for (int k = 0; k <= 10 && !env.done(); ++k) {
      if (k % 5 == 0) {
        std::vector<float> values(static_cast<size_t>(bin.num_actions()));
        auto policy = make_rollout_policy("hm-full");
        const size_t next = env.step_index() + 1;
        rollout_action_values(*policy, env.state(), env.current_block(), env.mask().data(), seq.data() + next,
                              seq.size() - next, kNumOrientations, values.data());
        int valued = 0;
        for (int a = 0; a < bin.num_actions(); ++a) {
          if (!env.mask()[static_cast<size_t>(a)]) {
            EXPECT_TRUE(std::isnan(values[static_cast<size_t>(a)])) << a;
            continue;
          }
          ++valued;
          EXPECT_FLOAT_EQ(values[static_cast<size_t>(a)], static_cast<float>(reference_value(env, a, *hm))) << a;
        }
        EXPECT_EQ(valued, env.num_feasible());
      }
      env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
    }
  }
}

TEST(RolloutValues, ARolloutStopsWhenItsPolicyClosesTheBin) {
  // A full column at the far corner leaves CP no candidate (see the heuristics tests), although
  // 1x1x1 blocks fit on the floor: a CP rollout packs nothing more, an HM rollout packs them all.
  State s(Bin{4, 4, 4});
  s.set_height(3, 3, 4);
  const std::vector<Block> future{{1, 1, 1}, {1, 1, 1}, {1, 1, 1}};
  auto cp = make_rollout_policy("cp");
  auto hm = make_rollout_policy("hm-full");
  EXPECT_EQ(rollout_volume(*cp, s, future.data(), future.size(), kNumOrientations), 0);
  EXPECT_EQ(rollout_volume(*hm, s, future.data(), future.size(), kNumOrientations), 3);
}

TEST(RolloutValues, UnknownPolicyIsRefusedWithTheValidNames) {
  try {
    make_rollout_policy("ems");  // stateful: not allowed
    FAIL();
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'ems'"), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("hm-full"), std::string::npos);
  }
}

// The critic played greedily one rollout at a time, one state per critic call: the reference for
// the lockstep rollouts.
long critic_rollout_alone(const GREViTAgent& agent, State state, const std::vector<Block>& future,
                          int num_orientations) {
  long volume = 0;
  for (const Block& b : future) {
    const auto mask = feasibility_mask(state, b, num_orientations);
    if (std::count(mask.begin(), mask.end(), uint8_t{1}) == 0) break;
    const tensor::Tensor q = agent.q_values({&state}, {b}, {mask.data()});
    const int a = highest_q_actions(q.data(), mask.data(), state.bin.num_actions(), 1).front();
    const Action act = decode_action(state.bin, a);
    apply_placement(state, oriented(b, act.o), act.x, act.y);
    volume += b.volume();
  }
  return volume;
}

TEST(CriticRollouts, MatchTheCriticPlayingEachRolloutAlone) {
  // Under Zhao's rule with six orientations and under PCT's with two: starts at different fill
  // levels, futures of different lengths (one empty), batches smaller than the rollouts.
  for (const auto& [stability, orientations] : {std::pair{Stability::Zhao, 6}, std::pair{Stability::Pct, 2}}) {
    Bin bin{6, 6, 6};
    bin.stability = stability;
    AgentConfig config;
    config.critic = NetworkConfig{.features = 16, .heads = 2, .layers = 1, .radius = 1, .mlp_hidden = 32,
                                  .patch_side = 3, .max_side = 6};
    config.actor = config.critic;
    config.twin_critics = false;
    config.num_orientations = orientations;
    const GREViTAgent agent(config, 21);
    auto hm = make_heuristic("hm-full");
    std::vector<State> starts;
    std::vector<std::vector<Block>> futures;
    for (int k = 0; k < 7; ++k) {
      const auto seq = generate_sequence(Dataset::Random, bin, 100 + static_cast<uint64_t>(k));
      Environment env(bin, orientations);
      env.reset(seq);
      for (int i = 0; i < 2 * k && !env.done(); ++i)
        env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
      starts.push_back(env.state());
      const size_t next = env.done() ? seq.size() : env.step_index();
      futures.emplace_back(seq.begin() + static_cast<std::ptrdiff_t>(next),
                           seq.begin() + static_cast<std::ptrdiff_t>(std::min(seq.size(), next + 4 + 3 * k)));
    }
    futures[3].clear();
    std::vector<std::pair<const Block*, size_t>> over;
    for (const auto& f : futures) over.emplace_back(f.data(), f.size());
    const std::vector<long> volumes = critic_rollout_volumes(agent, starts, over, orientations, 3);
    ASSERT_EQ(volumes.size(), starts.size());
    long total = 0;
    for (size_t k = 0; k < starts.size(); ++k) {
      EXPECT_EQ(volumes[k], critic_rollout_alone(agent, starts[k], futures[k], orientations)) << k;
      total += volumes[k];
    }
    EXPECT_EQ(volumes[3], 0);
    EXPECT_GT(total, 0);
    // Other batch sizes give the same volumes.
    EXPECT_EQ(critic_rollout_volumes(agent, starts, over, orientations, 1), volumes);
    EXPECT_EQ(critic_rollout_volumes(agent, starts, over, orientations), volumes);
  }
}

TEST(CriticRollouts, RefuseStartsInTwoBinsOrWithoutAFuture) {
  AgentConfig config;
  config.critic = NetworkConfig{.features = 8, .heads = 2, .layers = 1, .radius = 1, .mlp_hidden = 16,
                                .patch_side = 2, .max_side = 5};
  config.actor = config.critic;
  const GREViTAgent agent(config, 1);
  const std::vector<Block> f{{1, 1, 1}};
  EXPECT_THROW(critic_rollout_volumes(agent, {State(Bin{5, 5, 5}), State(Bin{4, 4, 4})},
                                      {{f.data(), 1}, {f.data(), 1}}, kNumOrientations),
               std::invalid_argument);
  EXPECT_THROW(critic_rollout_volumes(agent, {State(Bin{5, 5, 5})}, {}, kNumOrientations), std::invalid_argument);
}

TEST(ActionValueBuffer, RoundTripRingAndFiles) {
  const Bin bin{4, 3, 5};
  const int A = bin.num_actions();
  ActionValueBuffer buf(3, bin);
  auto sample = [&](int k, State& s, Block& b, std::vector<float>& v) {
    s = State(bin);
    for (int i = 0; i < bin.cells(); ++i) s.h[static_cast<size_t>(i)] = static_cast<uint8_t>((i + k) % 6);
    b = {1 + k % 2, 2, 1 + k % 3};
    v.assign(static_cast<size_t>(A), std::nanf(""));
    for (int a = k; a < A; a += 3) v[static_cast<size_t>(a)] = static_cast<float>(a) / static_cast<float>(A + k);
  };
  for (int k = 0; k < 5; ++k) {  // 5 adds into 3 slots: slots hold k = 3, 4, 2
    State s;
    Block b;
    std::vector<float> v;
    sample(k, s, b, v);
    buf.add(s, b, v.data());
  }
  EXPECT_EQ(buf.size(), 3);
  EXPECT_EQ(buf.total_added(), 5);
  auto check = [&](const ActionValueBuffer& b2) {
    const int expect_k[3] = {3, 4, 2};
    for (int slot = 0; slot < 3; ++slot) {
      State s, s_ref;
      Block blk, blk_ref;
      std::vector<float> v(static_cast<size_t>(A)), v_ref;
      b2.get(slot, s, blk, v.data());
      sample(expect_k[slot], s_ref, blk_ref, v_ref);
      EXPECT_EQ(s, s_ref);
      EXPECT_EQ(blk, blk_ref);
      for (int a = 0; a < A; ++a) {
        if (std::isnan(v_ref[static_cast<size_t>(a)])) {
          EXPECT_TRUE(std::isnan(v[static_cast<size_t>(a)]));
        } else {
          EXPECT_NEAR(v[static_cast<size_t>(a)], v_ref[static_cast<size_t>(a)], 1.0 / 65534);
        }
      }
    }
  };
  check(buf);
  const std::string path = ::testing::TempDir() + "/grevit_values.bin";
  buf.save(path);
  ActionValueBuffer loaded(3, bin);
  loaded.load(path);
  EXPECT_EQ(loaded.total_added(), 5);
  check(loaded);
  // Another capacity or bin is refused, naming the file; so is a truncated file.
  ActionValueBuffer other(4, bin);
  EXPECT_THROW(other.load(path), std::runtime_error);
  ActionValueBuffer other_bin(3, Bin{3, 4, 5});
  EXPECT_THROW(other_bin.load(path), std::runtime_error);
  std::filesystem::resize_file(path, std::filesystem::file_size(path) - 9);
  try {
    loaded.load(path);
    FAIL();
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
  }
  check(loaded);  // unchanged by the refused load
}

// A one-critic agent with a one-layer network of the given width, as the rollout trainer uses.
AgentConfig rollout_agent_config(int features, int max_side, float lr) {
  AgentConfig config;
  config.critic = NetworkConfig{.features = features, .heads = 2, .layers = 1, .radius = 1,
                                .mlp_hidden = 2 * features, .patch_side = 2, .max_side = max_side};
  config.actor = config.critic;
  config.twin_critics = false;
  config.critic_lr = lr;
  return config;
}

TEST(FitActionValues, RegressesOnEveryValuedAction) {
  GREViTAgent agent(rollout_agent_config(16, 5, 3e-3f), 5);
  const Bin bin{5, 5, 5};
  std::vector<State> states;
  std::vector<Block> blocks;
  std::vector<std::vector<float>> values;
  for (int k = 0; k < 4; ++k) {
    State s(bin);
    for (int i = 0; i < bin.cells(); ++i) s.h[static_cast<size_t>(i)] = static_cast<uint8_t>((i * (k + 1)) % 3);
    const Block b{2, 1 + k % 2, 2};
    const auto mask = feasibility_mask(s, b, kNumOrientations);
    std::vector<float> v(static_cast<size_t>(bin.num_actions()), std::nanf(""));
    for (int a = 0; a < bin.num_actions(); ++a)
      if (mask[static_cast<size_t>(a)]) v[static_cast<size_t>(a)] = 0.1f + 0.5f * static_cast<float>((a * 7 + k) % 11) / 11;
    states.push_back(s);
    blocks.push_back(b);
    values.push_back(v);
  }
  std::vector<const State*> sp;
  std::vector<const float*> vp;
  for (size_t k = 0; k < states.size(); ++k) {
    sp.push_back(&states[k]);
    vp.push_back(values[k].data());
  }
  const float first = agent.fit_action_values(sp, blocks, vp).critic_loss;
  float last = first;
  for (int i = 0; i < 300; ++i) last = agent.fit_action_values(sp, blocks, vp).critic_loss;
  EXPECT_LT(last, 0.2f * first) << "first " << first << " last " << last;
  // The fitted Q, as greedy acting reads it, is close to the targets on every valued action.
  std::vector<std::vector<uint8_t>> masks;
  std::vector<const uint8_t*> mask_ptrs;
  for (size_t k = 0; k < states.size(); ++k) masks.push_back(feasibility_mask(states[k], blocks[k], kNumOrientations));
  for (const auto& m : masks) mask_ptrs.push_back(m.data());
  const tensor::Tensor q = agent.q_values(sp, blocks, mask_ptrs);
  double err = 0;
  int n = 0;
  for (size_t k = 0; k < states.size(); ++k)
    for (int a = 0; a < bin.num_actions(); ++a)
      if (std::isfinite(values[k][static_cast<size_t>(a)])) {
        err += std::abs(q.data()[k * static_cast<size_t>(bin.num_actions()) + static_cast<size_t>(a)] -
                        values[k][static_cast<size_t>(a)]);
        ++n;
      }
  EXPECT_LT(err / n, 0.06);
}

TEST(FitActionValues, StateValueWeightZeroIgnoresAShiftOfAStatesValues) {
  // With state_value_weight 0 only the deviations from a sample's mean count: adding a constant to
  // all of a sample's targets leaves the loss unchanged.
  AgentConfig config = rollout_agent_config(8, 4, 0.0f);  // lr 0: compare losses at the same weights
  config.state_value_weight = 0.0f;
  GREViTAgent agent(config, 9);
  const Bin bin{4, 4, 4};
  State s(bin);
  s.set_height(1, 1, 2);
  const Block b{2, 2, 1};
  const auto mask = feasibility_mask(s, b, kNumOrientations);
  std::vector<float> v(static_cast<size_t>(bin.num_actions()), std::nanf("")), shifted;
  for (int a = 0; a < bin.num_actions(); ++a)
    if (mask[static_cast<size_t>(a)]) v[static_cast<size_t>(a)] = 0.05f * static_cast<float>(a % 5);
  shifted = v;
  for (auto& x : shifted)
    if (std::isfinite(x)) x += 0.3f;
  const float l0 = agent.fit_action_values({&s}, {b}, {v.data()}).critic_loss;
  const float l1 = agent.fit_action_values({&s}, {b}, {shifted.data()}).critic_loss;
  EXPECT_NEAR(l0, l1, 1e-6f);
  EXPECT_GT(l0, 0.0f);
}

// A batch of states of two bins (a multi-bin run) is one loss: each bin's samples are their own
// pass, normalised by the whole batch, so the batch loss is the mean of the samples' losses.
TEST(FitActionValues, ABatchOfTwoBinsIsTheMeanOfItsSamplesLosses) {
  const AgentConfig config = rollout_agent_config(8, 5, 0.0f);  // lr 0: every loss at the same weights
  auto sample = [](const Bin& bin, int k, State& s, Block& b, std::vector<float>& v) {
    s = State(bin);
    for (int i = 0; i < bin.cells(); ++i) s.h[static_cast<size_t>(i)] = static_cast<uint8_t>((i * (k + 2)) % 3);
    b = Block{2, 1 + k % 2, 1};
    const auto mask = feasibility_mask(s, b, kNumOrientations);
    v.assign(static_cast<size_t>(bin.num_actions()), std::nanf(""));
    for (int a = 0; a < bin.num_actions(); ++a)
      if (mask[static_cast<size_t>(a)]) v[static_cast<size_t>(a)] = 0.2f + 0.05f * static_cast<float>((a * 3 + k) % 7);
  };
  State s5, s4, t5;
  Block b5, b4, c5;
  std::vector<float> v5, v4, w5;
  sample(Bin{5, 5, 5}, 0, s5, b5, v5);
  sample(Bin{4, 4, 4}, 1, s4, b4, v4);
  sample(Bin{5, 5, 5}, 2, t5, c5, w5);
  GREViTAgent agent(config, 3);
  const float mixed = agent.fit_action_values({&s5, &s4, &t5}, {b5, b4, c5}, {v5.data(), v4.data(), w5.data()}).critic_loss;
  const float l5 = agent.fit_action_values({&s5}, {b5}, {v5.data()}).critic_loss;
  const float l4 = agent.fit_action_values({&s4}, {b4}, {v4.data()}).critic_loss;
  const float m5 = agent.fit_action_values({&t5}, {c5}, {w5.data()}).critic_loss;
  EXPECT_GT(l4, 0.0f);
  EXPECT_NEAR(mixed, (l5 + l4 + m5) / 3.0f, 1e-5f);
}

}  // namespace
