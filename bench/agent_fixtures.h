// Inputs shared by the agent benchmarks (bench_agent.cpp) and the PyTorch peer's dump
// (dump_update.cpp), so that BM_AgentUpdate and the peer's gradient check see the same batch.
#pragma once

#include <cstdint>
#include <vector>

#include "bpp/agent/transition.h"
#include "bpp/environment.h"
#include "bpp/heuristics.h"
#include "bpp/sequences.h"

namespace {

// Real transitions: HM episodes on random sequences of a 10x10x10 bin.
inline std::vector<grevit::bpp::agent::Transition> make_transitions(size_t count) {
  using namespace grevit::bpp;
  const Bin bin{10, 10, 10};
  std::vector<agent::Transition> out;
  auto hm = make_heuristic("hm");
  uint64_t seed = 1;
  while (out.size() < count) {
    auto seq = generate_sequence(Dataset::Random, bin, seed++);
    Environment env(bin);
    env.reset(seq);
    hm->reset(bin, kNumOrientations);
    while (!env.done() && out.size() < count) {
      agent::Transition t;
      t.state = env.state();
      t.block = env.current_block();
      t.action = hm->choose(env.state(), t.block, env.mask().data());
      t.reward = static_cast<float>(env.step(t.action));
      hm->observe(env.state(), env.placements().back());
      t.next_state = env.state();
      t.done = env.done();
      if (!t.done) t.next_block = env.current_block();
      out.push_back(t);
    }
  }
  return out;
}

}  // namespace
