// Benchmarks of the bpp layer (one thread): the feasibility mask of a mid-episode 10x10x10 state
// (600 actions), the first feasible action, a replay with the mask on demand, one HM decision, one
// HM episode, and HM over the 500 shipped Random bin-10 sequences; the mask and hm-full per
// decision on bins of 10, 32, 64 and 100 cells a side.
#include <benchmark/benchmark.h>

#include "bench/bench_main.h"

#include <cstdlib>
#include <filesystem>
#include <stdexcept>

#include "bpp/environment.h"
#include "bpp/heuristics.h"
#include "bpp/items.h"
#include "bpp/policy.h"
#include "bpp/rng.h"
#include "bpp/sequences.h"

using namespace grevit::bpp;

namespace {

// A mid-episode state: a Random sequence played with HM until about half the bin is filled.
struct MidEpisode {
  State state;
  Block next;
};

MidEpisode mid_episode(uint64_t seed) {
  const Bin bin{10, 10, 10};
  Environment env(bin);
  env.reset(generate_random(bin, seed));
  HeightmapMinimization hm;
  hm.reset(bin, 6);
  while (!env.done() && env.ratio() < 0.35) env.step(hm.choose(env.state(), env.current_block(), env.mask().data()));
  return {env.state(), env.done() ? Block{3, 4, 2} : env.current_block()};
}

std::string shipped(const std::string& file) {
  const char* dirs[] = {std::getenv("GREVIT_DATA_DIR"), "data", "../data", "../../data"};
  for (const char* dir : dirs) {
    if (dir && std::filesystem::exists(std::string(dir) + "/" + file)) return std::string(dir) + "/" + file;
  }
#ifdef GREVIT_SOURCE_DIR
  return std::string(GREVIT_SOURCE_DIR) + "/data/" + file;
#else
  throw std::runtime_error("cannot find data/" + file + " (run from the repository root or set GREVIT_DATA_DIR)");
#endif
}

void BM_FeasibilityMask10(benchmark::State& st) {
  const MidEpisode m = mid_episode(7);
  uint8_t mask[600];
  int feasible = 0;
  for (auto _ : st) {
    feasible = feasibility_mask(m.state, m.next, 6, mask);
    benchmark::DoNotOptimize(mask);
    benchmark::ClobberMemory();
  }
  st.counters["feasible"] = feasible;
}
BENCHMARK(BM_FeasibilityMask10);

void BM_FeasibilityMask10_Batch(benchmark::State& st) {  // 16 different mid-episode states
  std::vector<MidEpisode> ms;
  for (uint64_t s = 0; s < 16; ++s) ms.push_back(mid_episode(100 + s));
  uint8_t mask[600];
  for (auto _ : st) {
    for (const auto& m : ms) benchmark::DoNotOptimize(feasibility_mask(m.state, m.next, 6, mask));
  }
  st.SetItemsProcessed(st.iterations() * 16);
}
BENCHMARK(BM_FeasibilityMask10_Batch);

// What an environment with its mask on demand pays per step instead (Environment::set_mask_on_demand):
// the same 16 states, stopping at the first feasible action.
void BM_AnyFeasibleAction10_Batch(benchmark::State& st) {
  std::vector<MidEpisode> ms;
  for (uint64_t s = 0; s < 16; ++s) ms.push_back(mid_episode(100 + s));
  for (auto _ : st) {
    for (const auto& m : ms) benchmark::DoNotOptimize(any_feasible_action(m.state, m.next, 6));
  }
  st.SetItemsProcessed(st.iterations() * 16);
}
BENCHMARK(BM_AnyFeasibleAction10_Batch);

// Replaying recorded placements through environments with the mask on demand (what
// grevit.PackingEnv.step does with action_mask=False, without Python): the shipped CUT-2 set's
// hm-full actions, one Environment reused over the 500 sequences, so the end-of-episode test's
// remembered placements (Environment::has_feasible_action) carry across episodes as they do there.
void BM_OnDemandReplayShippedCut2_10(benchmark::State& st) {
  const Bin bin{10, 10, 10};
  const SequenceSet set = read_sequences_file(shipped("cut2_10x10x10.csv"), bin);
  std::vector<std::vector<int>> actions;
  size_t steps = 0;
  const auto hm = make_heuristic("hm-full");
  for (const auto& seq : set) {
    std::vector<int> a;
    for (const Placement& p : run_episode(*hm, bin, seq).placements) a.push_back(p.action);
    steps += a.size();
    actions.push_back(std::move(a));
  }
  Environment env(bin);
  env.set_mask_on_demand(true);
  double volume = 0;
  for (auto _ : st) {
    volume = 0;
    for (size_t i = 0; i < set.size(); ++i) {
      env.reset(set[i]);
      for (int a : actions[i]) env.step(a);
      volume += env.ratio();
    }
    benchmark::DoNotOptimize(volume);
  }
  st.SetItemsProcessed(static_cast<int64_t>(st.iterations() * steps));
  st.counters["mean_ratio"] = volume / static_cast<double>(set.size());
}
BENCHMARK(BM_OnDemandReplayShippedCut2_10)->Unit(benchmark::kMillisecond);

// Square bins of side S (and height S) with blocks scaled to the bin (sides 10% to 50% of S, as
// GOPT's larger bins), half-way through an hm-full episode: the mask of one decision, and one whole
// hm-full decision (its mask and its choice). S = 10, 32, 64, 100.
MidEpisode mid_episode_scaled(int side, uint64_t seed) {
  const Bin bin{side, side, side};
  const int lo = std::max(1, side / 10), hi = std::max(lo, side / 2);
  Rng rng(seed);
  std::vector<Block> seq;
  for (int i = 0; i < 4000; ++i)
    seq.push_back({lo + static_cast<int>(rng.below(static_cast<uint64_t>(hi - lo + 1))),
                   lo + static_cast<int>(rng.below(static_cast<uint64_t>(hi - lo + 1))),
                   lo + static_cast<int>(rng.below(static_cast<uint64_t>(hi - lo + 1)))});
  Environment env(bin);
  env.reset(seq);
  const auto hm = make_heuristic("hm-full");
  hm->reset(bin, 6);
  while (!env.done() && env.ratio() < 0.35) env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
  return {env.state(), env.done() ? seq.back() : env.current_block()};
}

void BM_FeasibilityMaskScaledBin(benchmark::State& st) {
  const MidEpisode m = mid_episode_scaled(static_cast<int>(st.range(0)), 11);
  std::vector<uint8_t> mask(static_cast<size_t>(m.state.bin.num_actions()));
  int feasible = 0;
  for (auto _ : st) {
    feasible = feasibility_mask(m.state, m.next, 6, mask.data());
    benchmark::ClobberMemory();
  }
  st.counters["feasible"] = feasible;
}
BENCHMARK(BM_FeasibilityMaskScaledBin)->Arg(10)->Arg(32)->Arg(64)->Arg(100)->Unit(benchmark::kMicrosecond);

void BM_HMFullDecisionScaledBin(benchmark::State& st) {
  const MidEpisode m = mid_episode_scaled(static_cast<int>(st.range(0)), 11);
  std::vector<uint8_t> mask(static_cast<size_t>(m.state.bin.num_actions()));
  const auto hm = make_heuristic("hm-full");
  hm->reset(m.state.bin, 6);
  for (auto _ : st) {
    feasibility_mask(m.state, m.next, 6, mask.data());
    benchmark::DoNotOptimize(hm->choose(m.state, m.next, mask.data()));
  }
}
BENCHMARK(BM_HMFullDecisionScaledBin)->Arg(10)->Arg(32)->Arg(64)->Arg(100)->Unit(benchmark::kMicrosecond);

// hm-full per decision over whole episodes of the shipped any-bin items (data/items/anybin.json:
// sides 10% to 50% of the bin side, ceil(0.1 S)..floor(0.5 S)), each decision's mask included, on
// cube bins of side S: the mean over every fill level, where the two benchmarks above measure one
// state half-way. Four sequences per iteration; items/s is decisions per second.
void BM_HMFullEpisodeAnyBinItems(benchmark::State& st) {
  const int side = static_cast<int>(st.range(0));
  const Bin bin{side, side, side};
  const ItemDistribution items = ItemDistribution::read_file(shipped("items/anybin.json"));
  const SequenceSet set = items.sequences(bin, 4, 5000 + static_cast<uint64_t>(side));
  const auto hm = make_heuristic("hm-full");
  int64_t decisions = 0;
  double ratio = 0;
  for (auto _ : st) {
    ratio = 0;
    for (const auto& seq : set) {
      const EpisodeResult r = run_episode(*hm, bin, seq, 6);
      decisions += static_cast<int64_t>(r.placements.size()) + 1;  // the closing block's mask too
      ratio += r.ratio;
    }
  }
  st.SetItemsProcessed(decisions);
  st.counters["decisions_per_episode"] = static_cast<double>(decisions) / static_cast<double>(st.iterations() * 4);
  st.counters["mean_ratio"] = ratio / 4;
}
BENCHMARK(BM_HMFullEpisodeAnyBinItems)->Arg(10)->Arg(32)->Arg(64)->Arg(100)->Unit(benchmark::kMillisecond);

// PCT's setting 1 (bin 10, sides 1..5, two orientations, the pct rule): the mask of a mid-episode
// state, whose every placement above the floor walks the stacking tree.
void BM_FeasibilityMaskPct10(benchmark::State& st) {
  const Bin bin{10, 10, 10, Stability::Pct};
  Rng rng(5);
  std::vector<Block> seq;
  for (int i = 0; i < 150; ++i)
    seq.push_back({1 + static_cast<int>(rng.below(5)), 1 + static_cast<int>(rng.below(5)), 1 + static_cast<int>(rng.below(5))});
  Environment env(bin, 2);
  env.reset(seq);
  const auto hm = make_heuristic("hm-full");
  hm->reset(bin, 2);
  while (!env.done() && env.ratio() < 0.35) env.step(hm->choose(env.state(), env.current_block(), env.mask().data()));
  const Block next = env.done() ? Block{3, 4, 2} : env.current_block();
  uint8_t mask[600];
  int feasible = 0;
  for (auto _ : st) {
    feasible = feasibility_mask(env.state(), next, 2, mask);
    benchmark::ClobberMemory();
  }
  st.counters["feasible"] = feasible;
  st.counters["boxes"] = env.state().stack.num_boxes();
}
BENCHMARK(BM_FeasibilityMaskPct10)->Unit(benchmark::kMicrosecond);

void BM_HMDecision10(benchmark::State& st) {
  const MidEpisode m = mid_episode(7);
  uint8_t mask[600];
  feasibility_mask(m.state, m.next, 6, mask);
  HeightmapMinimization hm;
  for (auto _ : st) benchmark::DoNotOptimize(hm.choose(m.state, m.next, mask));
}
BENCHMARK(BM_HMDecision10);

void BM_HMEpisode10(benchmark::State& st) {
  const Bin bin{10, 10, 10};
  const auto seq = generate_random(bin, 7);
  HeightmapMinimization hm;
  double r = 0;
  for (auto _ : st) r = run_episode(hm, bin, seq).ratio;
  st.counters["ratio"] = r;
}
BENCHMARK(BM_HMEpisode10);

void BM_HMShippedRandom10(benchmark::State& st) {
  const Bin bin{10, 10, 10};
  const SequenceSet set = read_sequences_file(shipped("random_10x10x10.csv"), bin);
  HeightmapMinimization hm;
  double mean = 0;
  for (auto _ : st) {
    double sum = 0;
    for (const auto& seq : set) sum += run_episode(hm, bin, seq).ratio;
    mean = sum / static_cast<double>(set.size());
  }
  st.counters["mean_ratio"] = mean;
  st.counters["sequences"] = static_cast<double>(set.size());
}
BENCHMARK(BM_HMShippedRandom10)->Unit(benchmark::kMillisecond);

}  // namespace

GREVIT_BENCHMARK_MAIN()
