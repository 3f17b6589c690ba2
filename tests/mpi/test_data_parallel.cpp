// Data-parallel critic updates (bpp/agent/data_parallel.h), run as an MPI job by ctest: ranks that
// each fit their share of a batch take the update one process takes on the whole batch.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>
#include <vector>

#include "bpp/agent/agent.h"
#include "bpp/agent/data_parallel.h"
#include "bpp/environment.h"
#include "parallel/world.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;

AgentConfig small_critic_config() {
  AgentConfig config;
  config.critic.features = 16;
  config.critic.heads = 2;
  config.critic.layers = 1;
  config.critic.radius = 1;
  config.critic.mlp_hidden = 32;
  config.critic.patch_side = 2;
  config.critic.max_side = 6;
  config.actor = config.critic;
  config.twin_critics = false;
  config.critic_lr = 3e-3f;
  return config;
}

// A batch of B valued states: varied heightmaps and blocks, every feasible action valued.
struct Batch {
  std::vector<State> states;
  std::vector<Block> blocks;
  std::vector<std::vector<float>> values;
};

Batch make_batch(int B) {
  const Bin bin{6, 6, 6};
  Batch out;
  for (int k = 0; k < B; ++k) {
    State s(bin);
    for (int i = 0; i < bin.cells(); ++i) s.h[static_cast<size_t>(i)] = static_cast<uint8_t>((i * (k + 1) + k) % 4);
    const Block b{1 + k % 3, 1 + (k / 3) % 2, 2};
    const auto mask = feasibility_mask(s, b, kNumOrientations);
    std::vector<float> v(static_cast<size_t>(bin.num_actions()), std::nanf(""));
    for (int a = 0; a < bin.num_actions(); ++a)
      if (mask[static_cast<size_t>(a)]) v[static_cast<size_t>(a)] = 0.1f + 0.6f * static_cast<float>((a * 5 + 3 * k) % 13) / 13;
    out.states.push_back(s);
    out.blocks.push_back(b);
    out.values.push_back(v);
  }
  return out;
}

UpdateStats fit(GREViTAgent& agent, const Batch& batch, size_t begin, size_t end) {
  std::vector<const State*> sp;
  std::vector<Block> bp;
  std::vector<const float*> vp;
  for (size_t k = begin; k < end; ++k) {
    sp.push_back(&batch.states[k]);
    bp.push_back(batch.blocks[k]);
    vp.push_back(batch.values[k].data());
  }
  return agent.fit_action_values(sp, bp, vp);
}

std::vector<float> flat_weights(const GREViTAgent& agent) {
  std::vector<float> out;
  for (const auto& p : agent.critic().parameters())
    out.insert(out.end(), p.value().data(), p.value().data() + p.value().numel());
  return out;
}

TEST(DataParallel, RanksFittingShardsOfTheBatchTakeTheUpdateOfOneProcessOnTheWholeBatch) {
  const parallel::World& w = parallel::world();
  ASSERT_GE(w.size, 2) << "run under mpirun -np 2 or more";
  const int B = 4 * w.size;
  const Batch batch = make_batch(B);
  const parallel::Share mine = parallel::share_of(static_cast<size_t>(B), w.rank, w.size);

  GREViTAgent sharded(small_critic_config(), 7), whole(small_critic_config(), 7);
  DataParallel dp;
  sharded.set_gradient_reducer(dp.reducer());
  for (int step = 0; step < 5; ++step) {
    const UpdateStats s = dp.combine(fit(sharded, batch, mine.begin, mine.end));
    const UpdateStats r = fit(whole, batch, 0, static_cast<size_t>(B));
    EXPECT_NEAR(s.critic_loss, r.critic_loss, 1e-6f * (1 + std::abs(r.critic_loss))) << "step " << step;
    EXPECT_NEAR(s.mean_q, r.mean_q, 1e-6f) << "step " << step;
    EXPECT_NEAR(s.mean_target, r.mean_target, 1e-6f) << "step " << step;
  }
  const std::vector<float> a = flat_weights(sharded), b = flat_weights(whole);
  ASSERT_EQ(a.size(), b.size());
  float worst = 0, moved = 0;
  const std::vector<float> start = flat_weights(GREViTAgent(small_critic_config(), 7));
  for (size_t i = 0; i < a.size(); ++i) {
    worst = std::max(worst, std::abs(a[i] - b[i]));
    moved = std::max(moved, std::abs(b[i] - start[i]));
  }
  EXPECT_LT(worst, 2e-6f);
  EXPECT_GT(moved, 1e-3f);  // five steps of lr 3e-3 moved the weights: the comparison means something
  EXPECT_EQ(dp.reduce_stats().calls, 5);
  EXPECT_GT(dp.reduce_stats().bytes_sent, 0);

  // Every rank holds the same bits.
  const std::string bytes(reinterpret_cast<const char*>(a.data()), a.size() * sizeof(float));
  for (const std::string& other : parallel::all_gather(bytes)) EXPECT_TRUE(other == bytes);
}

// Transitions from the batch's states: the first feasible action of each, its volume as the
// reward, the next state the heightmap after it, every third one terminal, returns known.
std::vector<Transition> make_transitions(const Batch& batch) {
  std::vector<Transition> out;
  for (size_t k = 0; k < batch.states.size(); ++k) {
    Transition t;
    // The batch's heightmap where it has a feasible action for its block, else the empty bin.
    t.state = batch.states[k];
    t.block = batch.blocks[k];
    std::vector<uint8_t> mask = feasibility_mask(t.state, t.block, kNumOrientations);
    if (std::find(mask.begin(), mask.end(), uint8_t{1}) == mask.end()) {
      t.state = State(t.state.bin);
      mask = feasibility_mask(t.state, t.block, kNumOrientations);
    }
    int a = 0;
    while (!mask[static_cast<size_t>(a)]) ++a;
    const size_t varied = static_cast<size_t>(a) + k % 3;  // not always the first: vary the cells
    t.action = varied < mask.size() && mask[varied] ? static_cast<int>(varied) : a;
    t.next_state = t.state;
    apply_action(t.next_state, t.block, t.action, kNumOrientations);
    const Bin& bin = t.state.bin;
    t.reward = static_cast<float>(t.block.x * t.block.y * t.block.z) / static_cast<float>(bin.X * bin.Y * bin.Z);
    t.next_block = batch.blocks[(k + 1) % batch.blocks.size()];
    t.done = k % 3 == 2;
    t.return_to_go = t.reward + 0.2f * static_cast<float>(k % 4);
    out.push_back(t);
  }
  return out;
}

std::vector<float> flat_actor_weights(GREViTAgent& agent) {
  std::vector<float> out;
  for (const auto& p : agent.actor().parameters())
    out.insert(out.end(), p.value().data(), p.value().data() + p.value().numel());
  return out;
}

TEST(DataParallel, TdUpdatesOfShardsEqualTheUpdateOfTheWholeBatch) {
  // The paper's TAC on replayed transitions: critic and actor steps, TD targets blended with
  // returns; ranks updating on their shards end where one process on the whole batch does.
  const parallel::World& w = parallel::world();
  const int B = 3 * w.size;
  const std::vector<Transition> all = make_transitions(make_batch(B));
  const parallel::Share mine = parallel::share_of(static_cast<size_t>(B), w.rank, w.size);
  const std::vector<Transition> shard(all.begin() + static_cast<std::ptrdiff_t>(mine.begin),
                                      all.begin() + static_cast<std::ptrdiff_t>(mine.end));
  AgentConfig config = small_critic_config();
  config.return_weight = 0.5f;
  GREViTAgent sharded(config, 5), whole(config, 5);
  DataParallel dp;
  sharded.set_gradient_reducer(dp.reducer());
  for (int step = 0; step < 4; ++step) {
    const UpdateStats s = dp.combine(sharded.update(shard));
    const UpdateStats r = whole.update(all);
    EXPECT_NEAR(s.critic_loss, r.critic_loss, 1e-5f * (1 + std::abs(r.critic_loss))) << "step " << step;
    EXPECT_NEAR(s.actor_loss, r.actor_loss, 1e-5f * (1 + std::abs(r.actor_loss))) << "step " << step;
  }
  float worst = 0, worst_actor = 0;
  const std::vector<float> a = flat_weights(sharded), b = flat_weights(whole);
  for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, std::abs(a[i] - b[i]));
  const std::vector<float> pa = flat_actor_weights(sharded), pb = flat_actor_weights(whole);
  GREViTAgent fresh(config, 5);
  const std::vector<float> p0 = flat_actor_weights(fresh);
  float actor_moved = 0;
  for (size_t i = 0; i < pa.size(); ++i) {
    worst_actor = std::max(worst_actor, std::abs(pa[i] - pb[i]));
    actor_moved = std::max(actor_moved, std::abs(pb[i] - p0[i]));
  }
  EXPECT_LT(worst, 5e-6f);
  EXPECT_LT(worst_actor, 5e-6f);
  EXPECT_GT(actor_moved, 1e-4f);  // the actor was stepped: the comparison means something
  const std::string bytes(reinterpret_cast<const char*>(a.data()), a.size() * sizeof(float));
  for (const std::string& other : parallel::all_gather(bytes)) EXPECT_TRUE(other == bytes);
}

TEST(DataParallel, UnevenSharesWeighEverySampleAlike) {
  // Rank 0 fits three samples, every other rank one: the update is still that of the mean over all.
  const parallel::World& w = parallel::world();
  const int B = 3 + (w.size - 1);
  const Batch batch = make_batch(B);
  const size_t begin = w.rank == 0 ? 0 : static_cast<size_t>(2 + w.rank), end = w.rank == 0 ? 3 : begin + 1;
  GREViTAgent sharded(small_critic_config(), 3), whole(small_critic_config(), 3);
  DataParallel dp;
  sharded.set_gradient_reducer(dp.reducer());
  const UpdateStats s = dp.combine(fit(sharded, batch, begin, end));
  const UpdateStats r = fit(whole, batch, 0, static_cast<size_t>(B));
  EXPECT_NEAR(s.critic_loss, r.critic_loss, 1e-6f * (1 + std::abs(r.critic_loss)));
  const std::vector<float> a = flat_weights(sharded), b = flat_weights(whole);
  float worst = 0;
  for (size_t i = 0; i < a.size(); ++i) worst = std::max(worst, std::abs(a[i] - b[i]));
  EXPECT_LT(worst, 1e-6f);
}

}  // namespace
