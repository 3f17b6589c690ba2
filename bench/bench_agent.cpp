// The GREViT agent's training costs on a 10x10x10 bin:
//   BM_AgentUpdate/<batch>   one gradient update (critic + actor + target), default networks;
//                            GFLOP: its arithmetic (update_flops), GFLOP/s the rate reached
//   BM_TrainingSteps         environment steps per second of the training loop with updates
//   BM_CriticForward[Backward]/<radius>/<layers>  the critic at 64 states x 6 orientations
//   BM_ActingStep/<envs>     one acting step of <envs> environments in lock-step (actor forward,
//                            sampling, environment step), the data-collection side of training
//   BM_GreedyDecision        one greedy critic decision (what `grevit eval --policy grevit` does)
//   BM_AnyBinGreedyDecision/<side>  one greedy decision (the mask, the flush placements and the
//                            critic) of models/grevit-anybin.safetensors on a side^3 bin, ten HM
//                            placements into a sequence of its scaled items
//                            (data/items/anybin-scaled.json): how it grows with the bin
//   BM_RolloutValues         the rollout targets of one state: every feasible action valued by an
//                            hm-full rollout on the rest of the sequence (`--targets rollout`)
//   BM_FitActionValues/<batch>  one critic regression step on rollout values (the rollout
//                            trainer's gradient update: every feasible orientation of every sample)
//   BM_PlannerDecision/<k>   one decision of the eager MCTS (`grevit eval --policy grevit --lookahead k
//                            --search eager`) with the shipped model, its default budget (32 expansions
//                            of the top 8, one leaf per critic call), in an episode, so the kept subtree
//                            and the transposition table are reused as in evaluation; per decision:
//                            the critic calls, the states they evaluated, the table's hits
//   BM_LazyPlannerDecision/<k>  the same with the lazy search, what `--lookahead k` plays by default
//                            (PlannerConfig::lazy_search: 160 nodes, 8 leaves per call, exploration 0.04)
//   BM_GrevitPlanPreviewDecision/<k>  one decision of `grevit eval --policy grevit-plan --lookahead k`
//                            (ExpectimaxPlannerConfig::for_lookahead), in the same CUT-2 episodes; per
//                            decision: the critic calls and the (state, block) pairs they valued
//   BM_RolloutPlannerDecision/<k>  one decision of `grevit eval --policy grevit --futures 32
//                            --lookahead k`: the shipped critic's top 32 actions, each rolled out
//                            by HM on 32 futures, in CUT-2 episodes
//   build/bench/bench_agent
#include <benchmark/benchmark.h>

#include "bench/bench_main.h"

#include <algorithm>
#include <filesystem>
#include <sstream>

#include "bench/agent_fixtures.h"
#include "bpp/agent/agent.h"
#include "bpp/agent/expectimax_planner.h"
#include "bpp/agent/planner.h"
#include "bpp/agent/rollout.h"
#include "bpp/agent/rollout_planner.h"
#include "bpp/agent/trainer.h"
#include "bpp/heuristics.h"
#include "bpp/items.h"
#include "bpp/sequences.h"
#include "autograd/functions.h"
#include "rl/tsallis.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;

// The arithmetic of one forward pass of a GREViT network per token on a bin, in FLOPs (a
// multiply-add counts 2): the linear layers (qkv, output projection, MLP, head), the attention
// scores and weighted sums over each token's neighbours (the bin's mean key count), and the
// state half of the patch embedding (computed once per state cell, shared by the orientations,
// so passed separately). LayerNorm, GELU, softmax and the adds are left out: they are memory
// passes, not arithmetic.
struct TokenFlops {
  double per_token = 0, per_state_cell = 0;
};
TokenFlops forward_flops(const agent::NetworkConfig& c, const Bin& bin) {
  const double d = c.features, m = c.mlp_hidden, p2 = double{1} * c.patch_side * c.patch_side;
  double keys = 0;  // mean neighbours per token, out-of-grid ones dropped
  for (int x = 0; x < bin.X; ++x)
    for (int y = 0; y < bin.Y; ++y)
      keys += (std::min(bin.X - 1, x + c.radius) - std::max(0, x - c.radius) + 1.0) *
              (std::min(bin.Y - 1, y + c.radius) - std::max(0, y - c.radius) + 1.0);
  keys /= bin.cells();
  const double layer = 2 * (d * 3 * d + d * d + 2 * d * m) + 2 * 2 * keys * d;
  return {c.layers * layer + 2 * d + 2 * p2 * d /* block embedding, per token */, 2 * p2 * d};
}

// FLOPs of one GREViTAgent::update on `batch` (backward counted as twice the forward): the
// target critic(s) and the actor over the next states' feasible orientations, the critic(s)
// forward and backward on the taken orientation, and the actor step (the critic over every
// feasible orientation of the states, the actor forward and backward).
double update_flops(const agent::AgentConfig& config, const std::vector<agent::Transition>& batch) {
  const Bin bin = batch.front().state.bin;
  const double N = bin.cells();
  auto orientations = [&](const State& s, const Block& b) {
    const auto mask = feasibility_mask(s, b, config.num_orientations);
    int n = 0;
    for (int o = 0; o < kNumOrientations; ++o)
      n += std::any_of(mask.begin() + o * bin.cells(), mask.begin() + (o + 1) * bin.cells(), [](uint8_t v) { return v; });
    return n;
  };
  double next_tokens = 0, next_states = 0, tokens = 0;
  for (const auto& t : batch) {
    tokens += orientations(t.state, t.block) * N;
    if (t.done) continue;
    next_tokens += orientations(t.next_state, t.next_block) * N;
    ++next_states;
  }
  const double states = static_cast<double>(batch.size());
  const TokenFlops c = forward_flops(config.critic, bin), a = forward_flops(config.actor, bin);
  const double critics = config.twin_critics ? 2 : 1;
  const double targets = critics * (next_tokens * c.per_token + next_states * N * c.per_state_cell) +
                         next_tokens * a.per_token + next_states * N * a.per_state_cell;
  const double critic_step = critics * 3 * (states * N * (c.per_token + c.per_state_cell));
  const double actor_step = tokens * c.per_token + states * N * c.per_state_cell +
                            3 * (tokens * a.per_token + states * N * a.per_state_cell);
  return targets + critic_step + actor_step;
}

void BM_AgentUpdate(benchmark::State& state) {
  const auto batch = make_transitions(static_cast<size_t>(state.range(0)));
  const agent::AgentConfig config;
  agent::GREViTAgent a(config, 1);
  for (auto _ : state) benchmark::DoNotOptimize(a.update(batch).critic_loss);
  const double flops = update_flops(config, batch);
  state.counters["samples/s"] = benchmark::Counter(static_cast<double>(batch.size()), benchmark::Counter::kIsIterationInvariantRate);
  state.counters["GFLOP"] = flops * 1e-9;
  state.counters["GFLOP/s"] = benchmark::Counter(flops * 1e-9, benchmark::Counter::kIsIterationInvariantRate);
}

// Training throughput: `grevit train`'s loop (bpp/agent/trainer.h) with the TAC defaults, 16
// environments on mixed sequences, 0.25 updates per step at batch 32, for 2,000 steps after a
// 500-step hm-full warm-up (the replay holds HM packings when updates start). Each iteration is
// one such run into a fresh folder: acting, replay, augmentation (symmetries, extraction 0.5),
// updates, one log row per 500 steps, the final validation (20 sequences) and checkpoint.
void BM_TrainingSteps(benchmark::State& state) {
  agent::TrainOptions o;
  o.linear_precision = tensor::linear_precision();  // GREVIT_LINEAR_PRECISION=bf16 runs it in bf16
  o.bin = Bin{10, 10, 10};
  o.data = "mixed";
  o.warmup_steps = 500;
  o.warmup_policy = "hm-full";
  o.steps = o.warmup_steps + 2000;
  o.updates_per_step = 0.25;
  o.replay_capacity = 20000;
  o.log_every = 500;
  o.validate_every = o.steps + 1;  // only the final validation
  o.validation_sequences = 20;
  o.checkpoint_every = o.steps + 1;
  o.progress_seconds = 1e9;
  o.augment.extraction_probability = 0.5;
  o.agent.critic.height_scale = o.bin.Z;
  o.agent.actor.height_scale = o.bin.Z;
  int run = 0;
  std::ostringstream progress;
  for (auto _ : state) {
    o.out_dir = (std::filesystem::temp_directory_path() / ("grevit_bench_train_" + std::to_string(run++))).string();
    std::filesystem::remove_all(o.out_dir);
    agent::train(o, progress);
    std::filesystem::remove_all(o.out_dir);
  }
  state.counters["env_steps/s"] =
      benchmark::Counter(static_cast<double>(o.steps - o.warmup_steps), benchmark::Counter::kIsIterationInvariantRate);
}

// The critic alone at training shapes: 64 states x every orientation (384 token sets of a
// 10 x 10 bin), for a network of radius range(0) and range(1) layers (the rest default).
// Forward without gradients (acting, targets), and forward + backward of a fixed output gradient.
agent::NetworkConfig critic_config(int radius, int layers) {
  agent::NetworkConfig c = agent::AgentConfig{}.critic;
  c.radius = radius;
  c.layers = layers;
  return c;
}

agent::PatchBatch all_orientation_batch(size_t states) {
  const auto t = make_transitions(states);
  std::vector<const State*> sp;
  std::vector<Block> blocks;
  for (const auto& x : t) {
    sp.push_back(&x.state);
    blocks.push_back(x.block);
  }
  agent::PatchBatch batch = agent::make_patch_batch(sp, blocks, agent::AgentConfig{}.critic.patch_side, agent::AgentConfig{}.critic.height_scale);
  for (int s = 0; s < batch.samples; ++s)
    for (int o = 0; o < kNumOrientations; ++o) batch.pairs.push_back({s, o});
  return batch;
}

void BM_CriticForward(benchmark::State& state) {
  tensor::Rng rng(1);
  agent::GREViTNetwork net(critic_config(static_cast<int>(state.range(0)), static_cast<int>(state.range(1))), rng);
  const agent::PatchBatch batch = all_orientation_batch(64);
  autograd::NoGradGuard no_grad;
  for (auto _ : state) benchmark::DoNotOptimize(net.forward(batch).value().data());
  state.counters["tokens/s"] = benchmark::Counter(static_cast<double>(batch.pairs.size()) * 100.0,
                                                  benchmark::Counter::kIsIterationInvariantRate);
}

void BM_CriticForwardBackward(benchmark::State& state) {
  tensor::Rng rng(1);
  agent::GREViTNetwork net(critic_config(static_cast<int>(state.range(0)), static_cast<int>(state.range(1))), rng);
  const agent::PatchBatch batch = all_orientation_batch(64);
  const tensor::Tensor grad = tensor::randn({static_cast<int64_t>(batch.pairs.size()), 100}, rng, 1.0f);
  for (auto _ : state) {
    net.zero_grad();
    autograd::Variable q = net.forward(batch);
    autograd::sum_all(autograd::mul(q, autograd::Variable(grad))).backward();
  }
  state.counters["tokens/s"] = benchmark::Counter(static_cast<double>(batch.pairs.size()) * 100.0,
                                                  benchmark::Counter::kIsIterationInvariantRate);
}

void BM_ActingStep(benchmark::State& state) {
  const Bin bin{10, 10, 10};
  const int envs = static_cast<int>(state.range(0));
  agent::GREViTAgent a(agent::AgentConfig{}, 1);
  std::vector<Environment> env(static_cast<size_t>(envs), Environment(bin));
  uint64_t seed = 100;
  tensor::Rng rng(3);
  for (auto& e : env) e.reset(generate_sequence(Dataset::Random, bin, seed++));
  for (auto _ : state) {
    std::vector<const State*> states;
    std::vector<Block> blocks;
    std::vector<const uint8_t*> masks;
    for (auto& e : env) {
      if (e.done()) e.reset(generate_sequence(Dataset::Random, bin, seed++));
      states.push_back(&e.state());
      blocks.push_back(e.current_block());
      masks.push_back(e.mask().data());
    }
    const auto actions = rl::sample_actions(a.policy(states, blocks, masks), rng);
    for (size_t i = 0; i < env.size(); ++i) env[i].step(static_cast<int>(actions[i]));
  }
  state.counters["env_steps/s"] = benchmark::Counter(envs, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_GreedyDecision(benchmark::State& state) {
  const auto t = make_transitions(20);
  agent::GREViTAgent a(agent::AgentConfig{}, 1);
  std::shared_ptr<const agent::GREViTNetwork> critic(&a.critic(), [](const agent::GREViTNetwork*) {});
  agent::GREViTPolicy policy(critic);
  const auto mask = feasibility_mask(t[10].state, t[10].block, kNumOrientations);
  for (auto _ : state) benchmark::DoNotOptimize(policy.choose(t[10].state, t[10].block, mask.data()));
}

void BM_AnyBinGreedyDecision(benchmark::State& state) {
  const int side = static_cast<int>(state.range(0));
  const Bin bin{side, side, side};
  // The shipped model as `grevit eval` plays it (its flush placements included), on its scaled
  // items, ten HM placements into a sequence (about a quarter of the bin filled).
  const std::shared_ptr<const agent::GREViTNetwork> critic =
      agent::load_model(GREVIT_SOURCE_DIR "/models/grevit-anybin.safetensors");
  agent::GREViTPolicy policy(critic);
  policy.reset(bin, kNumOrientations);
  const ItemDistribution items = ItemDistribution::read_file(GREVIT_SOURCE_DIR "/data/items/anybin-scaled.json");
  Environment env(bin);
  env.reset(items.sequence(bin, 3));
  auto hm = make_heuristic("hm");
  hm->reset(bin, kNumOrientations);
  for (int i = 0; i < 10 && !env.done(); ++i) {
    env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
    hm->observe(env.state(), env.placements().back());
  }
  for (auto _ : state) {
    const auto mask = feasibility_mask(env.state(), env.current_block(), kNumOrientations);
    benchmark::DoNotOptimize(policy.choose(env.state(), env.current_block(), mask.data()));
  }
  state.counters["cells"] = static_cast<double>(bin.cells());
  state.counters["flush"] = critic->config().flush_placements ? 1 : 0;
}

// States of HM episodes with their sequences' remaining blocks, at every step of the episode.
struct ValuedState {
  State state;
  Block block;
  std::vector<uint8_t> mask;
  std::vector<Block> future;
};

std::vector<ValuedState> make_states(size_t count) {
  const Bin bin{10, 10, 10};
  std::vector<ValuedState> out;
  auto hm = make_heuristic("hm-full");
  uint64_t seed = 1;
  while (out.size() < count) {
    const auto seq = generate_sequence(Dataset::Random, bin, seed++);
    Environment env(bin);
    env.reset(seq);
    while (!env.done() && out.size() < count) {
      out.push_back({env.state(), env.current_block(), env.mask(),
                     std::vector<Block>(seq.begin() + static_cast<long>(env.step_index()) + 1, seq.end())});
      env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
    }
  }
  return out;
}

void BM_RolloutValues(benchmark::State& state) {
  const auto states = make_states(200);  // about six episodes: early, middle and late states
  auto policy = agent::make_rollout_policy("hm-full");
  std::vector<float> values(static_cast<size_t>(states[0].state.bin.num_actions()));
  size_t i = 0;
  for (auto _ : state) {
    const ValuedState& v = states[i++ % states.size()];
    agent::rollout_action_values(*policy, v.state, v.block, v.mask.data(), v.future.data(), v.future.size(),
                                 kNumOrientations, values.data());
    benchmark::DoNotOptimize(values.data());
  }
  state.counters["states/s"] = benchmark::Counter(1, benchmark::Counter::kIsIterationInvariantRate);
}

void BM_FitActionValues(benchmark::State& state) {
  const auto states = make_states(static_cast<size_t>(state.range(0)));
  auto policy = agent::make_rollout_policy("hm-full");
  std::vector<std::vector<float>> values;
  std::vector<const State*> sp;
  std::vector<Block> blocks;
  std::vector<const float*> vp;
  for (const auto& v : states) {
    values.emplace_back(static_cast<size_t>(v.state.bin.num_actions()));
    agent::rollout_action_values(*policy, v.state, v.block, v.mask.data(), v.future.data(), v.future.size(),
                                 kNumOrientations, values.back().data());
  }
  for (size_t k = 0; k < states.size(); ++k) {
    sp.push_back(&states[k].state);
    blocks.push_back(states[k].block);
    vp.push_back(values[k].data());
  }
  agent::AgentConfig config;
  config.twin_critics = false;
  agent::GREViTAgent a(config, 1);
  for (auto _ : state) benchmark::DoNotOptimize(a.fit_action_values(sp, blocks, vp).critic_loss);
  state.counters["samples/s"] =
      benchmark::Counter(static_cast<double>(states.size()), benchmark::Counter::kIsIterationInvariantRate);
}

// Times `planner`'s decisions along CUT-2 episodes of the 10x10x10 bin, previewing as run_episode
// does (show_preview) (a planner keeps what it learnt between decisions, as in evaluation); after(planner) runs
// after each decision, inside the timing.
template <class Planner, class After>
void time_decisions(benchmark::State& state, Planner& planner, After after) {
  const Bin bin{10, 10, 10};
  uint64_t seed = 1;
  std::vector<Block> seq;
  Environment env(bin);
  for (auto _ : state) {
    if (env.done()) {
      state.PauseTiming();
      seq = generate_sequence(Dataset::Cut2, bin, seed++);
      env.reset(seq);
      planner.reset(bin, kNumOrientations);
      state.ResumeTiming();
    }
    show_preview(planner, seq, env.step_index());
    env.step(planner.choose(env.state(), env.current_block(), env.mask().data()));
    after(planner);
  }
}

std::shared_ptr<const agent::GREViTNetwork> shipped_critic() {
  return agent::load_model(GREVIT_SOURCE_DIR "/models/grevit-bin10.safetensors");
}

void time_planner(benchmark::State& state, const agent::PlannerConfig& c) {
  agent::MctsPlanner planner(shipped_critic(), c);
  long nodes = 0, calls = 0, evaluated = 0, hits = 0;
  time_decisions(state, planner, [&](const agent::MctsPlanner& p) {
    nodes += p.last_stats().nodes;
    calls += p.last_stats().critic_calls;
    evaluated += p.last_stats().evaluated_states;
    hits += p.last_stats().transposition_hits;
  });
  auto per_decision = [&state](long n) {
    return benchmark::Counter(static_cast<double>(n), benchmark::Counter::kAvgIterations);
  };
  state.counters["tree nodes"] = per_decision(nodes);
  state.counters["critic calls"] = per_decision(calls);
  state.counters["states evaluated"] = per_decision(evaluated);
  state.counters["table hits"] = per_decision(hits);
}

void BM_PlannerDecision(benchmark::State& state) {
  agent::PlannerConfig c;
  c.lookahead = static_cast<int>(state.range(0));
  time_planner(state, c);
}

// The lazy search at the setting chosen on validation sequences (planner.h).
void BM_LazyPlannerDecision(benchmark::State& state) {
  time_planner(state, agent::PlannerConfig::lazy_search(static_cast<int>(state.range(0))));
}

void BM_RolloutPlannerDecision(benchmark::State& state) {
  agent::RolloutPlannerConfig c;
  c.lookahead = static_cast<int>(state.range(0));
  agent::RolloutPlanner planner(shipped_critic(), c);
  time_decisions(state, planner, [](const agent::RolloutPlanner&) {});
}

// Times grevit-plan's decisions at config c along the CUT-2 episodes of time_decisions; per
// decision: the critic calls and the (state, block) pairs they valued.
void time_grevit_plan(benchmark::State& state, const agent::ExpectimaxPlannerConfig& c) {
  agent::ExpectimaxPlanner planner(shipped_critic(), c);
  long calls = 0, states = 0;
  time_decisions(state, planner, [&](const agent::ExpectimaxPlanner& p) {
    calls += p.last_critic_calls();
    states += p.last_states_valued();
  });
  state.counters["critic calls"] = benchmark::Counter(static_cast<double>(calls), benchmark::Counter::kAvgIterations);
  state.counters["states valued"] = benchmark::Counter(static_cast<double>(states), benchmark::Counter::kAvgIterations);
}

// One grevit-plan decision with its defaults (the policy `grevit eval --policy grevit-plan`
// plays), no preview, along CUT-2 episodes of the 10x10x10 bin; the greedy critic's decision is
// BM_GreedyDecision, the symmetry-averaged greedy one range(0) = 0 here (q_mix 1).
void BM_GrevitPlanDecision(benchmark::State& state) {
  agent::ExpectimaxPlannerConfig c;
  if (state.range(0) == 0) c.q_mix = 1.0f;
  time_grevit_plan(state, c);
}

// One grevit-plan decision with range(0) blocks seen, at the settings chosen for that preview
// (ExpectimaxPlannerConfig::for_lookahead), along the same CUT-2 episodes; beside
// BM_PlannerDecision and BM_LazyPlannerDecision, the MCTS over the same preview.
void BM_GrevitPlanPreviewDecision(benchmark::State& state) {
  time_grevit_plan(state, agent::ExpectimaxPlannerConfig::for_lookahead(static_cast<int>(state.range(0))));
}

}  // namespace

BENCHMARK(BM_GrevitPlanDecision)->Arg(1)->Arg(0)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_GrevitPlanPreviewDecision)->Arg(3)->Arg(5)->Arg(8)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_RolloutPlannerDecision)->Arg(1)->Arg(8)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_PlannerDecision)->Arg(3)->Arg(5)->Arg(8)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_LazyPlannerDecision)->Arg(3)->Arg(5)->Arg(8)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_RolloutValues)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_FitActionValues)->Arg(32)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_AgentUpdate)->Arg(16)->Arg(32)->Arg(64)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_ActingStep)->Arg(1)->Arg(16)->Unit(benchmark::kMillisecond)->UseRealTime();
// {radius, layers}: the shipped 3-layer radius-1 critic, then the nets whose receptive field
// covers a 10 x 10 bin from every token (radius x layers >= 9 with L_p = 5).
#define GREVIT_CRITIC_SHAPES ->Args({1, 3})->Args({1, 9})->Args({2, 5})->Args({3, 3})
BENCHMARK(BM_CriticForward) GREVIT_CRITIC_SHAPES->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_CriticForwardBackward) GREVIT_CRITIC_SHAPES->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_TrainingSteps)->Unit(benchmark::kSecond)->UseRealTime()->Iterations(1);
BENCHMARK(BM_GreedyDecision)->Unit(benchmark::kMillisecond)->UseRealTime();
BENCHMARK(BM_AnyBinGreedyDecision)->Arg(10)->Arg(32)->Arg(64)->Arg(100)->Unit(benchmark::kMillisecond)->UseRealTime();

GREVIT_BENCHMARK_MAIN()
