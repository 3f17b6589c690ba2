// Dumps one GREViTAgent::update on the BM_AgentUpdate/32 batch, for bench/peer_torch_update.py:
// the networks' weights, the update's inputs as the networks see them, and what the update
// computed from them, in one safetensors file.
//
//   build/bench/dump_update OUTFILE [--batch 32] [--pristine] [--set KEY=VALUE ...]
//
// The agent is built from agent::AgentConfig{} (the library defaults at build time, written to
// the file's metadata) with seed 1, as BM_AgentUpdate builds it. --set overrides one field by its
// metadata name (e.g. --set twin_critics=1, --set critic.sigmoid_output=0), for testing the peer
// on other configurations; BM_AgentUpdate always runs the defaults. Unless --pristine, the heads
// (zero at construction, which makes every gradient upstream of them exactly zero) and the
// LayerNorm gains and biases of every network are set to random values first, so that the
// gradient check exercises every layer; the target networks get their own draws, and noise on
// every other tensor too (so a target differs from its critic).
//
// Two updates run from those weights:
//  * check: critic_lr = actor_lr = 0, tau = 0, grad_clip = 1e30. The parameters stay as they were
//    (verified) and hold the gradients of the losses: "grad.<net>.<param>". critic2's parameters
//    are not reachable from outside the agent; their gradients are read from its Adam state after
//    the one step (m = (1 - beta1) g from zero moments), a method checked here on critic and actor.
//  * step: the default learning rates, tau and grad_clip. "step.grad.<net>.*" holds the clipped
//    gradients the optimisers used and "step.after.<net>.*" every network after the update.
// Tensors (float32; integers stored exactly):
//   <net>.<param>                  weights before the updates (critic, critic_target, actor,
//                                  critic2, critic2_target)
//   input.bin [3]                  X, Y, Z
//   input.reward / done / action / orientation / cell / return_to_go [B]   (action = o*N + cell)
//   input.mask [B, 6N]             feasibility masks of the states (config.num_orientations)
//   input.pairs [P, 2]             (sample, orientation) pairs the all-orientation passes evaluate
//   input.bootstrap [Bn]           transitions whose target uses V(s') (not done)
//   input.next_mask [Bn, 6N], input.next_pairs [Pn, 2]     the same for their next states
//   input.<critic|actor>.state_patches [B, N, Lp^2], .block_patches [B, 6, Lp^2],
//        .next_state_patches [Bn, N, Lp^2], .next_block_patches [Bn, 6, Lp^2]  (that net's Lp)
//   input.<net>.features.<taken|current|next> [pairs*N, 6]  placement features, when that
//                                  network has placement_features on
// Metadata: the config (AgentConfig::to_metadata), "stats.*" / "step_stats.*" (UpdateStats of the
// two updates), "adam.beta1/beta2/eps", "batch", "perturbed", "overrides" (the --set list).
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <limits>
#include <map>
#include <random>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "bench/agent_fixtures.h"
#include "bpp/agent/agent.h"
#include "nn/safetensors.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using tensor::Tensor;

std::string text(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", v);
  return buf;
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() && s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Network tensors of GREViTAgent::state() ("critic.", "actor.", ...), not optimiser state.
bool is_network(const std::string& name) { return name.substr(0, name.find('.')).find("_opt") == std::string::npos; }

std::map<std::string, Tensor> snapshot(const nn::NamedTensors& state) {
  std::map<std::string, Tensor> out;
  for (const auto& [name, t] : state) out[name] = t.clone();
  return out;
}

// Random heads and LayerNorm parameters (see the file comment).
void perturb(std::map<std::string, Tensor>& state, uint64_t seed) {
  std::mt19937_64 gen(seed);
  std::normal_distribution<float> normal(0.0f, 1.0f);
  for (auto& [name, t] : state) {
    if (!is_network(name)) continue;
    float* p = t.data();
    const int64_t n = t.numel();
    if (ends_with(name, "head.weight")) {
      const float bound = 1.0f / std::sqrt(static_cast<float>(t.dim(1)));
      std::uniform_real_distribution<float> u(-bound, bound);
      for (int64_t i = 0; i < n; ++i) p[i] = u(gen);
    } else if (ends_with(name, "head.bias")) {
      for (int64_t i = 0; i < n; ++i) p[i] = 0.3f * normal(gen);
    } else if (name.find("norm") != std::string::npos) {
      for (int64_t i = 0; i < n; ++i) p[i] += 0.2f * normal(gen);
    } else if (name.find("_target.") != std::string::npos) {
      // Targets away from their critics, so the Polyak step's change is well above float rounding.
      for (int64_t i = 0; i < n; ++i) p[i] += 0.05f * normal(gen);
    }
  }
}

void add_grads(nn::NamedTensors& out, const std::string& prefix, const nn::Module& net) {
  for (const auto& [name, v] : net.named_parameters())
    out.emplace_back(prefix + name, v.has_grad() ? v.grad().clone() : Tensor::zeros(v.shape()));
}

// The gradient of the one Adam step from zero moments: m = (1 - beta1) g.
nn::NamedTensors grads_from_moments(const nn::Module& like, const std::map<std::string, Tensor>& state,
                                    const std::string& opt_prefix) {
  const float c = 1.0f - nn::AdamOptions{}.beta1;
  nn::NamedTensors out;
  size_t i = 0;
  for (const auto& [name, v] : like.named_parameters()) {
    const auto it = state.find(opt_prefix + "m." + std::to_string(i++));
    if (it == state.end() || it->second.shape() != v.shape())
      throw std::runtime_error("no Adam moment of the right shape for " + opt_prefix + name);
    Tensor g = it->second.clone();
    for (int64_t j = 0; j < g.numel(); ++j) g.data()[j] /= c;
    out.emplace_back(name, g);
  }
  return out;
}

double max_rel_diff(const Tensor& a, const Tensor& b) {
  double diff = 0.0, scale = 0.0;
  for (int64_t j = 0; j < a.numel(); ++j) {
    diff = std::max(diff, std::fabs(static_cast<double>(a.data()[j]) - b.data()[j]));
    scale = std::max(scale, std::fabs(static_cast<double>(b.data()[j])));
  }
  return diff / std::max(scale, 1e-30);
}

Tensor floats(const std::vector<float>& v) { return Tensor::from_vector({static_cast<int64_t>(v.size())}, v); }

Tensor pairs_tensor(const std::vector<agent::OrientationPair>& pairs) {
  std::vector<float> v;
  for (const auto& p : pairs) {
    v.push_back(static_cast<float>(p.sample));
    v.push_back(static_cast<float>(p.orientation));
  }
  return Tensor::from_vector({static_cast<int64_t>(pairs.size()), 2}, v);
}

Tensor masks_tensor(const std::vector<std::vector<uint8_t>>& masks) {
  std::vector<const uint8_t*> ptrs;
  for (const auto& m : masks) ptrs.push_back(m.data());
  return agent::mask_tensor(ptrs, static_cast<int>(masks[0].size()));
}

void add_metadata_stats(std::map<std::string, std::string>& meta, const std::string& prefix,
                        const agent::UpdateStats& s) {
  meta[prefix + "critic_loss"] = text(s.critic_loss);
  meta[prefix + "actor_loss"] = text(s.actor_loss);
  meta[prefix + "entropy"] = text(s.entropy);
  meta[prefix + "mean_q"] = text(s.mean_q);
  meta[prefix + "mean_target"] = text(s.mean_target);
}

agent::AgentConfig make_config(const std::vector<std::string>& overrides) {
  if (overrides.empty()) return agent::AgentConfig{};
  auto m = agent::AgentConfig{}.to_metadata();
  for (const std::string& kv : overrides) {
    const size_t eq = kv.find('=');
    if (eq == std::string::npos || !m.count(kv.substr(0, eq)))
      throw std::runtime_error("--set " + kv + ": expected KEY=VALUE with KEY a field of AgentConfig::to_metadata()");
    m[kv.substr(0, eq)] = kv.substr(eq + 1);
  }
  return agent::AgentConfig::from_metadata(m, "--set");
}

int run(const std::string& path, size_t batch_size, bool pristine, const std::vector<std::string>& overrides) {
  const auto batch = make_transitions(batch_size);
  const agent::AgentConfig config = make_config(overrides);
  const Bin bin = batch[0].state.bin;
  for (const auto& t : batch)
    if (!(t.state.bin == bin)) throw std::runtime_error("the batch has more than one bin (one group expected)");
  const int B = static_cast<int>(batch.size()), N = bin.cells(), n_orient = config.num_orientations;

  agent::AgentConfig check_config = config;
  check_config.critic_lr = check_config.actor_lr = 0.0f;
  check_config.tau = 0.0f;
  check_config.grad_clip = 1e30f;
  agent::GREViTAgent check(check_config, 1);
  std::map<std::string, Tensor> initial = snapshot(check.state());
  if (!pristine) perturb(initial, 12345);
  check.load_state(initial, "dump_update");

  nn::NamedTensors out;
  for (const auto& [name, t] : initial)
    if (is_network(name)) out.emplace_back(name, t);

  // ---- The check update: gradients of the losses, parameters unchanged.
  const agent::UpdateStats stats = check.update(batch);
  const std::map<std::string, Tensor> after_check = snapshot(check.state());
  for (const auto& [name, t] : initial)
    if (is_network(name) && max_rel_diff(after_check.at(name), t) != 0.0)
      throw std::runtime_error("the update with zero learning rates and tau changed " + name);
  add_grads(out, "grad.critic.", check.critic());
  add_grads(out, "grad.actor.", check.actor());
  // The moment method, checked where the gradients are known.
  for (const auto& [net, prefix] : {std::pair<const nn::Module*, std::string>{&check.critic(), "critic_opt."},
                                    {&check.actor(), "actor_opt."}}) {
    const auto from_m = grads_from_moments(*net, after_check, prefix);
    const auto params = net->named_parameters();
    for (size_t i = 0; i < params.size(); ++i)
      if (params[i].second.has_grad() && max_rel_diff(from_m[i].second, params[i].second.grad()) > 1e-6)
        throw std::runtime_error("gradient from Adam moments differs for " + prefix + params[i].first);
  }
  if (config.twin_critics)
    for (const auto& [name, g] : grads_from_moments(check.critic(), after_check, "critic2_opt."))
      out.emplace_back("grad.critic2." + name, g);

  // ---- The step update: default rates from the same weights.
  agent::GREViTAgent step(config, 1);
  step.load_state(initial, "dump_update");
  const agent::UpdateStats step_stats = step.update(batch);
  const std::map<std::string, Tensor> after_step = snapshot(step.state());
  for (const auto& [name, t] : after_step)
    if (is_network(name)) out.emplace_back("step.after." + name, t);
  add_grads(out, "step.grad.critic.", step.critic());
  add_grads(out, "step.grad.actor.", step.actor());
  if (config.twin_critics)
    for (const auto& [name, g] : grads_from_moments(step.critic(), after_step, "critic2_opt."))
      out.emplace_back("step.grad.critic2." + name, g);

  // ---- The inputs, as GREViTAgent::update derives them.
  std::vector<float> reward, done, action, orientation, cell, return_to_go, bootstrap;
  std::vector<std::vector<uint8_t>> masks, next_masks;
  std::vector<const State*> states, next_states;
  std::vector<Block> blocks, next_blocks;
  std::vector<agent::OrientationPair> taken;
  for (int b = 0; b < B; ++b) {
    const agent::Transition& t = batch[static_cast<size_t>(b)];
    const Action a = decode_action(bin, t.action);
    reward.push_back(t.reward);
    done.push_back(t.done ? 1.0f : 0.0f);
    action.push_back(static_cast<float>(t.action));
    orientation.push_back(static_cast<float>(a.o));
    cell.push_back(static_cast<float>(a.x * bin.Y + a.y));
    if (a.o * N + a.x * bin.Y + a.y != t.action) throw std::logic_error("action != o*N + cell");
    return_to_go.push_back(t.return_to_go);
    taken.push_back({b, a.o});
    masks.push_back(feasibility_mask(t.state, t.block, n_orient));
    states.push_back(&t.state);
    blocks.push_back(t.block);
    if (t.done || (config.monte_carlo_targets && std::isfinite(t.return_to_go))) continue;
    bootstrap.push_back(static_cast<float>(b));
    next_masks.push_back(feasibility_mask(t.next_state, t.next_block, n_orient));
    next_states.push_back(&t.next_state);
    next_blocks.push_back(t.next_block);
  }
  out.emplace_back("input.bin", floats({static_cast<float>(bin.X), static_cast<float>(bin.Y), static_cast<float>(bin.Z)}));
  out.emplace_back("input.reward", floats(reward));
  out.emplace_back("input.done", floats(done));
  out.emplace_back("input.action", floats(action));
  out.emplace_back("input.orientation", floats(orientation));
  out.emplace_back("input.cell", floats(cell));
  out.emplace_back("input.return_to_go", floats(return_to_go));
  out.emplace_back("input.mask", masks_tensor(masks));
  const bool any_next = !bootstrap.empty();
  if (any_next) {
    out.emplace_back("input.bootstrap", floats(bootstrap));
    out.emplace_back("input.next_mask", masks_tensor(next_masks));
  }
  auto mask_ptrs = [](const std::vector<std::vector<uint8_t>>& m) {
    std::vector<const uint8_t*> p;
    for (const auto& x : m) p.push_back(x.data());
    return p;
  };
  bool pairs_written = false;
  for (const auto& [net, net_config] : {std::pair<std::string, agent::NetworkConfig>{"critic", config.critic},
                                        {"actor", config.actor}}) {
    const std::string pre = "input." + net + ".";
    const int P2 = net_config.patch_side * net_config.patch_side;
    agent::PatchBatch cur = agent::make_patch_batch(states, blocks, net_config.patch_side, net_config.height_scale);
    agent::add_feasible_orientations(cur, mask_ptrs(masks));
    out.emplace_back(pre + "state_patches", Tensor::from_vector({B, N, P2}, cur.state_patches));
    out.emplace_back(pre + "block_patches", Tensor::from_vector({B, kNumOrientations, P2}, cur.block_patches));
    agent::PatchBatch next;
    if (any_next) {
      next = agent::make_patch_batch(next_states, next_blocks, net_config.patch_side, net_config.height_scale);
      agent::add_feasible_orientations(next, mask_ptrs(next_masks));
      const auto Bn = static_cast<int64_t>(next_states.size());
      out.emplace_back(pre + "next_state_patches", Tensor::from_vector({Bn, N, P2}, next.state_patches));
      out.emplace_back(pre + "next_block_patches", Tensor::from_vector({Bn, kNumOrientations, P2}, next.block_patches));
    }
    if (!pairs_written) {
      out.emplace_back("input.pairs", pairs_tensor(cur.pairs));
      if (any_next && !next.pairs.empty()) out.emplace_back("input.next_pairs", pairs_tensor(next.pairs));
      pairs_written = true;
    }
    if (net_config.placement_features) {
      agent::PatchBatch t = cur;
      t.pairs = taken;
      out.emplace_back(pre + "features.taken", agent::placement_features(t));
      out.emplace_back(pre + "features.current", agent::placement_features(cur));
      if (any_next && !next.pairs.empty()) out.emplace_back(pre + "features.next", agent::placement_features(next));
    }
  }

  auto meta = config.to_metadata();
  meta["format"] = "grevit-update-dump-1";
  meta["batch"] = std::to_string(B);
  meta["perturbed"] = pristine ? "0" : "1";
  std::string joined;
  for (const std::string& kv : overrides) joined += (joined.empty() ? "" : " ") + kv;
  meta["overrides"] = joined;
  meta["adam.beta1"] = text(nn::AdamOptions{}.beta1);
  meta["adam.beta2"] = text(nn::AdamOptions{}.beta2);
  meta["adam.eps"] = text(nn::AdamOptions{}.eps);
  add_metadata_stats(meta, "stats.", stats);
  add_metadata_stats(meta, "step_stats.", step_stats);
  nn::save_safetensors(path, out, meta);
  std::printf("dump_update: %s: %d transitions (%zu bootstrap), %zu tensors; critic_loss %s actor_loss %s\n",
              path.c_str(), B, bootstrap.size(), out.size(), text(stats.critic_loss).c_str(),
              text(stats.actor_loss).c_str());
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  std::string path;
  size_t batch = 32;
  bool pristine = false;
  std::vector<std::string> overrides;
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--pristine") {
      pristine = true;
    } else if (arg == "--set" && i + 1 < argc) {
      overrides.push_back(argv[++i]);
    } else if (arg == "--batch" && i + 1 < argc) {
      batch = static_cast<size_t>(std::strtoul(argv[++i], nullptr, 10));
    } else if (!arg.empty() && arg[0] != '-' && path.empty()) {
      path = arg;
    } else {
      path.clear();
      break;
    }
  }
  if (path.empty() || batch == 0) {
    std::fprintf(stderr, "usage: %s OUTFILE [--batch 32] [--pristine] [--set KEY=VALUE ...]\n", argv[0]);
    return 2;
  }
  try {
    return run(path, batch, pristine, overrides);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "dump_update: %s\n", e.what());
    return 1;
  }
}
