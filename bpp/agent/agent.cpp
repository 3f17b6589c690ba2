#include "bpp/agent/agent.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "autograd/functions.h"
#include "nn/safetensors.h"
#include "rl/tsallis.h"
#include "tensor/ops.h"

namespace grevit::bpp::agent {

namespace ag = grevit::autograd;
using autograd::Variable;
using tensor::Tensor;

Tensor mask_tensor(const std::vector<const uint8_t*>& masks, int actions) {
  Tensor m = Tensor::empty({static_cast<int64_t>(masks.size()), actions});
  for (size_t b = 0; b < masks.size(); ++b)
    for (int a = 0; a < actions; ++a) m.data()[b * static_cast<size_t>(actions) + static_cast<size_t>(a)] = masks[b][a];
  return m;
}

namespace {

std::string float_text(float v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", static_cast<double>(v));
  return buf;
}

float parse_float(const std::map<std::string, std::string>& m, const std::string& key, const std::string& origin) {
  auto it = m.find(key);
  if (it == m.end()) throw std::runtime_error(origin + ": metadata lacks '" + key + "'");
  try {
    size_t used = 0;
    const float v = std::stof(it->second, &used);
    if (used != it->second.size()) throw std::invalid_argument("");
    return v;
  } catch (const std::exception&) {
    throw std::runtime_error(origin + ": metadata '" + key + "' = '" + it->second + "' is not a number");
  }
}

int parse_int(const std::map<std::string, std::string>& m, const std::string& key, int lo, int hi,
              const std::string& origin) {
  auto it = m.find(key);
  if (it == m.end()) throw std::runtime_error(origin + ": metadata lacks '" + key + "'");
  const std::string& text = it->second;
  const bool digits = !text.empty() && text.size() <= 9 && text.find_first_not_of("0123456789") == std::string::npos;
  const int v = digits ? std::stoi(text) : -1;
  if (!digits || v < lo || v > hi)
    throw std::runtime_error(origin + ": metadata '" + key + "' = '" + text + "': expected an integer in " +
                             std::to_string(lo) + ".." + std::to_string(hi));
  return v;
}

}  // namespace

std::map<std::string, std::string> AgentConfig::to_metadata() const {
  auto m = critic.to_metadata("critic.");
  for (auto& kv : actor.to_metadata("actor.")) m.insert(kv);
  m["num_orientations"] = std::to_string(num_orientations);
  m["tsallis_q"] = float_text(tsallis_q);
  m["alpha"] = float_text(alpha);
  m["gamma"] = float_text(gamma);
  m["tau"] = float_text(tau);
  m["critic_lr"] = float_text(critic_lr);
  m["actor_lr"] = float_text(actor_lr);
  m["grad_clip"] = float_text(grad_clip);
  m["entropy_in_target"] = std::to_string(entropy_in_target ? 1 : 0);
  m["actor_update_every"] = std::to_string(actor_update_every);
  m["monte_carlo_targets"] = std::to_string(monte_carlo_targets ? 1 : 0);
  m["twin_critics"] = std::to_string(twin_critics ? 1 : 0);
  m["return_weight"] = float_text(return_weight);
  m["state_value_weight"] = float_text(state_value_weight);
  return m;
}

AgentConfig AgentConfig::from_metadata(const std::map<std::string, std::string>& m, const std::string& origin) {
  AgentConfig c;
  c.critic = NetworkConfig::from_metadata(m, "critic.", origin);
  c.actor = NetworkConfig::from_metadata(m, "actor.", origin);
  c.num_orientations = parse_int(m, "num_orientations", 1, kNumOrientations, origin);
  c.tsallis_q = parse_float(m, "tsallis_q", origin);
  c.alpha = parse_float(m, "alpha", origin);
  c.gamma = parse_float(m, "gamma", origin);
  c.tau = parse_float(m, "tau", origin);
  c.critic_lr = parse_float(m, "critic_lr", origin);
  c.actor_lr = parse_float(m, "actor_lr", origin);
  c.grad_clip = parse_float(m, "grad_clip", origin);
  c.entropy_in_target = parse_float(m, "entropy_in_target", origin) != 0.0f;
  c.actor_update_every = parse_int(m, "actor_update_every", 1, 1000000, origin);
  c.monte_carlo_targets = parse_float(m, "monte_carlo_targets", origin) != 0.0f;
  c.twin_critics = parse_float(m, "twin_critics", origin) != 0.0f;
  c.return_weight = parse_float(m, "return_weight", origin);
  c.state_value_weight = parse_float(m, "state_value_weight", origin);
  return c;
}

GREViTAgent::GREViTAgent(const AgentConfig& config, uint64_t seed) : config_(config) {
  tensor::Rng rng(seed);
  critic_ = std::make_unique<GREViTNetwork>(config.critic, rng);
  critic_target_ = std::make_unique<GREViTNetwork>(config.critic, rng);
  critic_target_->copy_parameters_from(*critic_);
  actor_ = std::make_unique<GREViTNetwork>(config.actor, rng);
  critic_opt_ = std::make_unique<nn::Adam>(critic_->parameters(), nn::AdamOptions{.lr = config.critic_lr});
  if (config.twin_critics) {
    critic2_ = std::make_unique<GREViTNetwork>(config.critic, rng);
    critic2_target_ = std::make_unique<GREViTNetwork>(config.critic, rng);
    critic2_target_->copy_parameters_from(*critic2_);
    critic2_opt_ = std::make_unique<nn::Adam>(critic2_->parameters(), nn::AdamOptions{.lr = config.critic_lr});
  }
  actor_opt_ = std::make_unique<nn::Adam>(actor_->parameters(), nn::AdamOptions{.lr = config.actor_lr});
}

namespace {

// "KEY is THEIRS there, OURS here" for the first setting of `want` that `have` lacks or holds
// otherwise; empty when there is none.
std::string first_difference(const std::map<std::string, std::string>& want,
                             const std::map<std::string, std::string>& have) {
  for (const auto& [key, value] : want) {
    auto it = have.find(key);
    if (it == have.end() || it->second != value)
      return key + " is " + (it == have.end() ? "absent" : it->second) + " there, " + value + " here";
  }
  return "";
}

}  // namespace

void GREViTAgent::init_critic_from(const GREViTNetwork& net, const std::string& origin) {
  if (!(net.config() == config_.critic)) {
    const std::string differs =
        first_difference(config_.critic.to_metadata("critic."), net.config().to_metadata("critic."));
    throw InputError(origin + ": its critic is not the network this run trains (" +
                     (differs.empty() ? "the configurations differ" : differs) +
                     "); pass the network flags it was trained with");
  }
  critic_->copy_parameters_from(net);
  critic_target_->copy_parameters_from(net);
  if (critic2_) {
    critic2_->copy_parameters_from(net);
    critic2_target_->copy_parameters_from(net);
  }
}

void GREViTAgent::init_from_checkpoint(const std::map<std::string, std::string>& metadata,
                                       const std::map<std::string, Tensor>& tensors, const std::string& origin) {
  auto networks = config_.critic.to_metadata("critic.");
  for (auto& kv : config_.actor.to_metadata("actor.")) networks.insert(kv);
  networks["twin_critics"] = std::to_string(config_.twin_critics ? 1 : 0);
  const std::string differs = first_difference(networks, metadata);
  if (!differs.empty())
    throw InputError(origin + ": its networks are not the ones this run trains (" + differs +
                     "); pass the network flags it was trained with");
  load_state(tensors, origin);
}

namespace {

Tensor evaluate_at_pitch(const GREViTNetwork& net, const std::vector<const State*>& states,
                         const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks, float fill,
                         int pitch) {
  PatchBatch batch = make_patch_batch(net.config(), states, blocks, pitch);
  add_feasible_orientations(batch, masks);
  const int S = batch.samples;
  if (batch.pairs.empty()) return Tensor::full({S, batch.bin.num_actions()}, fill);
  ag::NoGradGuard no_grad;
  return pairs_to_actions(net.forward(batch), batch.pairs, S, fill).value();
}

}  // namespace

Tensor evaluate_all_actions(const GREViTNetwork& net, const std::vector<const State*>& states,
                            const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks, float fill) {
  const NetworkConfig& config = net.config();
  if (!config.lattice_reading || config.reference_side == 0 || states.empty())
    return evaluate_at_pitch(net, states, blocks, masks, fill, 1);
  // Each state at its own pitch, whatever else is in the batch: a state's Q must not depend on
  // its company (a planner batches differently from the greedy policy).
  if (states.size() != blocks.size() || states.size() != masks.size())
    throw std::invalid_argument("evaluate_all_actions: one block and one mask per state needed");
  const float s = patch_scale(states[0]->bin, config.reference_side, config.height_scale);
  std::map<int, std::vector<size_t>> by_pitch;
  for (size_t i = 0; i < states.size(); ++i) by_pitch[lattice_pitch(*states[i], blocks[i], s)].push_back(i);
  if (by_pitch.size() == 1) return evaluate_at_pitch(net, states, blocks, masks, fill, by_pitch.begin()->first);
  const int A = states[0]->bin.num_actions();
  Tensor out = Tensor::empty({static_cast<int64_t>(states.size()), A});
  for (const auto& [pitch, rows] : by_pitch) {
    std::vector<const State*> st;
    std::vector<Block> bl;
    std::vector<const uint8_t*> ms;
    for (const size_t i : rows) {
      st.push_back(states[i]);
      bl.push_back(blocks[i]);
      ms.push_back(masks[i]);
    }
    const Tensor q = evaluate_at_pitch(net, st, bl, ms, fill, pitch);
    for (size_t r = 0; r < rows.size(); ++r)
      std::copy_n(q.data() + static_cast<int64_t>(r) * A, A, out.data() + static_cast<int64_t>(rows[r]) * A);
  }
  return out;
}

Tensor GREViTAgent::q_values(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                             const std::vector<const uint8_t*>& masks, bool use_target) const {
  return evaluate_all_actions(use_target ? *critic_target_ : *critic_, states, blocks, masks,
                              -std::numeric_limits<float>::infinity());
}

Tensor GREViTAgent::policy(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                           const std::vector<const uint8_t*>& masks) const {
  const Tensor logits = evaluate_all_actions(*actor_, states, blocks, masks, 0.0f);
  return tensor::softmax(logits, mask_tensor(masks, states[0]->bin.num_actions()));
}

UpdateStats GREViTAgent::update(const std::vector<Transition>& batch) {
  if (batch.empty()) throw std::invalid_argument("GREViTAgent::update: empty batch");
  UpdateStats stats;
  const float total = static_cast<float>(batch.size());
  const int n_orient = config_.num_orientations;

  // Group by bin (extraction makes smaller bins); each group's losses are weighted by its share,
  // and gradients accumulate across the groups' backward passes before one optimiser step.
  std::map<std::tuple<int, int, int>, std::vector<const Transition*>> groups;
  for (const Transition& t : batch) groups[{t.state.bin.X, t.state.bin.Y, t.state.bin.Z}].push_back(&t);

  struct GroupData {
    std::vector<const Transition*> items;
    std::vector<std::vector<uint8_t>> masks;
    std::vector<const uint8_t*> mask_ptrs;
    std::vector<const State*> states;
    std::vector<Block> blocks;
  };
  std::vector<GroupData> data;
  for (auto& [key, items] : groups) {
    GroupData g;
    g.items = items;
    for (const Transition* t : items) {
      g.masks.push_back(feasibility_mask(t->state, t->block, n_orient));
      g.states.push_back(&t->state);
      g.blocks.push_back(t->block);
    }
    for (const auto& m : g.masks) g.mask_ptrs.push_back(m.data());
    data.push_back(std::move(g));
  }

  // The optimiser's step count is checkpointed, so the actor schedule survives a resume.
  const bool update_actor = critic_opt_->steps() % std::max(1, config_.actor_update_every) == 0;

  // ---- Critic: y = r + gamma (1 - done) V(s'), V exact over the feasible set of s'.
  critic_->zero_grad();
  if (critic2_) critic2_->zero_grad();
  for (GroupData& g : data) {
    const int B = static_cast<int>(g.items.size());
    const Bin bin = g.items[0]->state.bin;
    Tensor rewards = Tensor::empty({B}), dones = Tensor::empty({B});
    // Only transitions that bootstrap need s': its mask and the target / actor passes over it
    // (done ones have no V(s'), those whose target is their return do not use it).
    std::vector<int> bootstrap;
    std::vector<std::vector<uint8_t>> next_masks;
    std::vector<const State*> next_states;
    std::vector<Block> next_blocks;
    for (int b = 0; b < B; ++b) {
      const Transition& t = *g.items[static_cast<size_t>(b)];
      rewards.data()[b] = t.reward;
      dones.data()[b] = t.done ? 1.0f : 0.0f;
      if (t.done || (config_.monte_carlo_targets && std::isfinite(t.return_to_go))) continue;
      bootstrap.push_back(b);
      next_masks.push_back(feasibility_mask(t.next_state, t.next_block, n_orient));
      next_states.push_back(&t.next_state);
      next_blocks.push_back(t.next_block);
    }
    Tensor next_v = Tensor::zeros({B});
    if (!bootstrap.empty()) {
      std::vector<const uint8_t*> ptrs;
      for (const auto& m : next_masks) ptrs.push_back(m.data());
      Tensor next_q = evaluate_all_actions(*critic_target_, next_states, next_blocks, ptrs, 0.0f);
      if (critic2_target_)
        next_q = tensor::minimum(next_q, evaluate_all_actions(*critic2_target_, next_states, next_blocks, ptrs, 0.0f));
      const Tensor next_mask = mask_tensor(ptrs, bin.num_actions());
      const Tensor next_pi =
          tensor::softmax(evaluate_all_actions(*actor_, next_states, next_blocks, ptrs, 0.0f), next_mask);
      const Tensor v = rl::tsallis_state_value(next_pi, next_q, next_mask,
                                               config_.entropy_in_target ? config_.alpha : 0.0f, config_.tsallis_q);
      for (size_t k = 0; k < bootstrap.size(); ++k) next_v.data()[bootstrap[k]] = v.data()[k];
    }
    Tensor targets = rl::td_targets(rewards, dones, next_v, config_.gamma);
    const float w = config_.monte_carlo_targets ? 1.0f : config_.return_weight;
    if (w > 0.0f)
      for (int b = 0; b < B; ++b) {
        const float g_return = g.items[static_cast<size_t>(b)]->return_to_go;
        if (std::isfinite(g_return)) targets.data()[b] = (1.0f - w) * targets.data()[b] + w * g_return;
      }

    // Q(s, a) on the taken orientation only.
    PatchBatch patches = make_patch_batch(config_.critic, g.states, g.blocks);
    std::vector<int64_t> cells;
    for (int b = 0; b < B; ++b) {
      const Action a = decode_action(bin, g.items[static_cast<size_t>(b)]->action);
      patches.pairs.push_back({b, a.o});
      cells.push_back(a.x * bin.Y + a.y);
    }
    Variable q = critic_->forward(patches);  // [B, N]
    Variable loss = ag::mul_scalar(rl::critic_loss(q, cells, targets), static_cast<float>(B) / total);
    loss.backward();
    if (critic2_)
      ag::mul_scalar(rl::critic_loss(critic2_->forward(patches), cells, targets), static_cast<float>(B) / total)
          .backward();
    stats.critic_loss += loss.value().item();
    stats.mean_q += tensor::sum_all(tensor::gather(q.value(), 1, cells, {B, 1})).item() / total;
    stats.mean_target += tensor::sum_all(targets).item() / total;
  }
  // Data-parallel (set_gradient_reducer): the losses above are means over this rank's batch; the
  // reducer makes each gradient the mean over every rank's, so every rank takes the same step.
  const int local_samples = static_cast<int>(batch.size());
  if (gradient_reducer_) {
    gradient_reducer_(critic_->parameters(), local_samples);
    if (critic2_) gradient_reducer_(critic2_->parameters(), local_samples);
  }
  nn::clip_grad_norm(critic_->parameters(), config_.grad_clip);
  critic_opt_->step();
  if (critic2_) {
    nn::clip_grad_norm(critic2_->parameters(), config_.grad_clip);
    critic2_opt_->step();
  }

  // ---- Actor: minimise sum_a pi_a (alpha ln_q pi_a - Q(s, a)) against the updated critic.
  actor_->zero_grad();
  if (update_actor) {
    for (GroupData& g : data) {
      const int B = static_cast<int>(g.items.size());
      const Bin bin = g.items[0]->state.bin;
      const Tensor q_all = evaluate_all_actions(*critic_, g.states, g.blocks, g.mask_ptrs, 0.0f);
      PatchBatch patches = make_patch_batch(config_.actor, g.states, g.blocks);
      add_feasible_orientations(patches, g.mask_ptrs);
      Variable logits = pairs_to_actions(actor_->forward(patches), patches.pairs, B, 0.0f);
      rl::ActorLoss a = rl::tsallis_actor_loss_full(logits, q_all, mask_tensor(g.mask_ptrs, bin.num_actions()),
                                                    config_.alpha, config_.tsallis_q);
      Variable loss = ag::mul_scalar(a.loss, static_cast<float>(B) / total);
      loss.backward();
      stats.actor_loss += loss.value().item();
      stats.entropy += a.mean_entropy * static_cast<float>(B) / total;
    }
    if (gradient_reducer_) gradient_reducer_(actor_->parameters(), local_samples);
    nn::clip_grad_norm(actor_->parameters(), config_.grad_clip);
    actor_opt_->step();
  }

  critic_target_->polyak_update_from(*critic_, config_.tau);
  if (critic2_) critic2_target_->polyak_update_from(*critic2_, config_.tau);
  return stats;
}

UpdateStats GREViTAgent::fit_action_values(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                                           const std::vector<const float*>& values) {
  if (states.empty() || states.size() != blocks.size() || states.size() != values.size())
    throw std::invalid_argument("GREViTAgent::fit_action_values: states, blocks and values must be non-empty and "
                                "of one length");
  // Samples by bin (a multi-bin run), in order of first appearance. Each group is one forward and
  // backward pass; the losses are normalised by the whole batch's sample count, so that the sum
  // of the groups' losses is the batch loss and one optimiser step follows all of them.
  std::vector<std::vector<size_t>> groups;
  std::vector<Bin> group_bins;
  int samples_with_values = 0;
  for (size_t b = 0; b < states.size(); ++b) {
    const Bin& bin = states[b]->bin;
    size_t g = 0;
    while (g < group_bins.size() && !(group_bins[g] == bin)) ++g;
    if (g == group_bins.size()) {
      group_bins.push_back(bin);
      groups.emplace_back();
    }
    groups[g].push_back(b);
    for (int a = 0; a < bin.num_actions(); ++a)
      if (std::isfinite(values[b][a])) {
        ++samples_with_values;
        break;
      }
  }
  UpdateStats stats;
  if (samples_with_values == 0 && !gradient_reducer_) return stats;
  critic_->zero_grad();
  for (size_t g = 0; g < groups.size() && samples_with_values > 0; ++g) {
    const std::vector<size_t>& members = groups[g];
    const int B = static_cast<int>(members.size()), A = group_bins[g].num_actions();
    // per_sample: 1/count on a sample's valued actions (its mean); weights: that / samples (the batch mean).
    Tensor targets = Tensor::zeros({B, A}), per_sample = Tensor::zeros({B, A});
    std::vector<std::vector<uint8_t>> valued(static_cast<size_t>(B), std::vector<uint8_t>(static_cast<size_t>(A), 0));
    std::vector<const uint8_t*> valued_ptrs;
    std::vector<const State*> group_states;
    std::vector<Block> group_blocks;
    for (int b = 0; b < B; ++b) {
      const float* v = values[members[static_cast<size_t>(b)]];
      group_states.push_back(states[members[static_cast<size_t>(b)]]);
      group_blocks.push_back(blocks[members[static_cast<size_t>(b)]]);
      int count = 0;
      for (int a = 0; a < A; ++a) count += std::isfinite(v[a]) ? 1 : 0;
      for (int a = 0; a < A; ++a) {
        if (!std::isfinite(v[a])) continue;
        valued[static_cast<size_t>(b)][static_cast<size_t>(a)] = 1;
        targets.data()[static_cast<size_t>(b) * A + a] = v[a];
        per_sample.data()[static_cast<size_t>(b) * A + a] = 1.0f / static_cast<float>(count);
      }
      valued_ptrs.push_back(valued[static_cast<size_t>(b)].data());
    }
    Tensor weights = per_sample.clone();
    for (int64_t i = 0; i < weights.numel(); ++i) weights.data()[i] /= static_cast<float>(samples_with_values);
    PatchBatch patches = make_patch_batch(config_.critic, group_states, group_blocks);
    add_feasible_orientations(patches, valued_ptrs);
    Variable q = pairs_to_actions(critic_->forward(patches), patches.pairs, B, 0.0f);
    // sum_a w_a d_a^2 = sum_a w_a (d_a - dbar)^2 + dbar^2 per sample (w summing to 1 over its
    // valued actions), so the two parts are weighted separately (state_value_weight).
    Variable diff = q - Variable(targets);
    Variable mean_diff = ag::sum(ag::mul(diff, Variable(per_sample)), 1, true);  // [B, 1]
    Variable centred = diff - mean_diff;
    Variable loss = ag::sum_all(ag::mul(ag::mul(centred, centred), Variable(weights)));
    if (config_.state_value_weight > 0.0f)
      loss = loss + ag::mul_scalar(ag::sum_all(ag::mul(mean_diff, mean_diff)),
                                   config_.state_value_weight / static_cast<float>(samples_with_values));
    loss.backward();
    stats.critic_loss += loss.value().item();
    stats.mean_q += tensor::sum_all(tensor::mul(q.value(), weights)).item();
    stats.mean_target += tensor::sum_all(tensor::mul(targets, weights)).item();
  }
  if (gradient_reducer_ && !gradient_reducer_(critic_->parameters(), samples_with_values)) return stats;
  nn::clip_grad_norm(critic_->parameters(), config_.grad_clip);
  critic_opt_->step();
  return stats;
}

void GREViTAgent::set_learning_rate_fraction(float fraction) {
  critic_opt_->options().lr = config_.critic_lr * fraction;
  if (critic2_opt_) critic2_opt_->options().lr = config_.critic_lr * fraction;
  actor_opt_->options().lr = config_.actor_lr * fraction;
}

nn::NamedTensors GREViTAgent::state() const {
  nn::NamedTensors out;
  auto add = [&](const std::string& prefix, const nn::NamedTensors& part) {
    for (const auto& [name, t] : part) out.emplace_back(prefix + name, t);
  };
  add("critic.", critic_->state());
  add("critic_target.", critic_target_->state());
  add("actor.", actor_->state());
  add("critic_opt.", critic_opt_->state());
  if (critic2_) {
    add("critic2.", critic2_->state());
    add("critic2_target.", critic2_target_->state());
    add("critic2_opt.", critic2_opt_->state());
  }
  add("actor_opt.", actor_opt_->state());
  return out;
}

void GREViTAgent::load_state(const std::map<std::string, Tensor>& tensors, const std::string& origin) {
  auto part = [&](const std::string& prefix) {
    std::map<std::string, Tensor> out;
    for (const auto& [name, t] : tensors)
      if (name.rfind(prefix, 0) == 0) out[name.substr(prefix.size())] = t;
    return out;
  };
  critic_->load_state(part("critic."), origin);
  critic_target_->load_state(part("critic_target."), origin);
  actor_->load_state(part("actor."), origin);
  critic_opt_->load_state(part("critic_opt."), origin);
  if (critic2_) {
    critic2_->load_state(part("critic2."), origin);
    critic2_target_->load_state(part("critic2_target."), origin);
    critic2_opt_->load_state(part("critic2_opt."), origin);
  }
  actor_opt_->load_state(part("actor_opt."), origin);
}

void save_model(const std::string& path, const GREViTAgent& agent, const std::map<std::string, std::string>& extra) {
  auto meta = agent.config().critic.to_metadata("critic.");
  meta["format"] = "grevit-critic-1";
  for (const auto& kv : extra) meta.insert(kv);
  nn::save_safetensors(path, agent.critic().state(), meta);
}

std::unique_ptr<GREViTNetwork> load_model(const std::string& path, std::map<std::string, std::string>* metadata) {
  nn::SafetensorsFile f = nn::load_safetensors(path);
  auto net = load_model(f.tensors, f.metadata, path);
  if (metadata) *metadata = std::move(f.metadata);
  return net;
}

std::unique_ptr<GREViTNetwork> load_model(const std::map<std::string, Tensor>& tensors,
                                          const std::map<std::string, std::string>& metadata, const std::string& origin) {
  auto fmt = metadata.find("format");
  if (fmt == metadata.end() || fmt->second != "grevit-critic-1")
    throw std::runtime_error(origin + ": not a grevit model file (metadata 'format' should be 'grevit-critic-1')");
  const NetworkConfig config = NetworkConfig::from_metadata(metadata, "critic.", origin);
  // The tensors are in memory already: check that they can be the described network before
  // building it, so a small file cannot make the loader build (and time) a huge one.
  int64_t floats = 0;
  for (const auto& [name, t] : tensors) floats += t.numel();
  if (floats != config.parameter_count())
    throw std::runtime_error(origin + ": the file's tensors hold " + std::to_string(floats) +
                             " floats, but its metadata (critic.features " + std::to_string(config.features) +
                             ", critic.layers " + std::to_string(config.layers) + ", critic.mlp_hidden " +
                             std::to_string(config.mlp_hidden) + ", critic.max_side " +
                             std::to_string(config.max_side) + ") describes a network of " +
                             std::to_string(config.parameter_count()));
  tensor::Rng rng(0);
  auto net = std::make_unique<GREViTNetwork>(config, rng);
  net->load_state(tensors, origin);
  return net;
}

std::vector<int> highest_q_actions(const float* q, const uint8_t* mask, int num_actions, int m) {
  std::vector<int> order;
  for (int a = 0; a < num_actions; ++a)
    if (mask[a]) order.push_back(a);
  const size_t kept = std::min(order.size(), static_cast<size_t>(std::max(m, 0)));
  std::partial_sort(order.begin(), order.begin() + static_cast<std::ptrdiff_t>(kept), order.end(),
                    [q](int a, int b) { return q[a] != q[b] ? q[a] > q[b] : a < b; });
  order.resize(kept);
  return order;
}

const uint8_t* decision_mask(const GREViTNetwork& critic, const State& state, const Block& block,
                             const uint8_t* mask, std::vector<uint8_t>& storage) {
  if (!critic.config().flush_placements) return mask;
  storage.assign(mask, mask + state.bin.num_actions());
  keep_flush_actions(state, block, storage.data());
  return storage.data();
}

std::vector<float> symmetric_q_values(const GREViTNetwork& critic, const std::vector<const State*>& states,
                                      const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                                      int num_orientations, int symmetries, int* critic_calls) {
  const Bin& bin = states.front()->bin;
  const size_t A = static_cast<size_t>(bin.num_actions());
  const std::vector<Symmetry> syms = averaged_symmetries(bin, num_orientations, symmetries);
  constexpr float kNone = -std::numeric_limits<float>::infinity();
  std::vector<float> out(states.size() * A, 0.0f);
  // Chunks keep a call's activations small; every sample's Q depends on that sample alone.
  constexpr size_t kChunk = 128;
  const size_t per_chunk = std::max<size_t>(1, kChunk / syms.size());
  for (size_t first = 0; first < states.size(); first += per_chunk) {
    const size_t n = std::min(per_chunk, states.size() - first);
    std::vector<State> turned;  // the states seen in each symmetry other than the identity
    turned.reserve(n * syms.size());
    std::vector<std::vector<uint8_t>> turned_masks;
    std::vector<const State*> sp;
    std::vector<Block> bp;
    std::vector<const uint8_t*> mp;
    for (Symmetry sym : syms)
      for (size_t k = first; k < first + n; ++k) {
        if (sym == Symmetry::identity) {
          sp.push_back(states[k]);
          mp.push_back(masks[k]);
        } else {
          turned.push_back(transform_state(*states[k], sym));
          // The mask of the turned state is the turned mask: the stability rules are symmetric
          // under the floor's symmetries, and a turned state has only a heightmap, which the pct
          // rule cannot judge (it needs the placed boxes).
          std::vector<uint8_t> tm(A, 0);
          for (size_t a = 0; a < A; ++a)
            if (masks[k][a])
              tm[static_cast<size_t>(transform_action(bin, blocks[k], static_cast<int>(a), sym, num_orientations))] = 1;
          turned_masks.push_back(std::move(tm));
          sp.push_back(&turned.back());
          mp.push_back(turned_masks.back().data());
        }
        bp.push_back(blocks[k]);
      }
    const std::vector<float> q = evaluate_all_actions(critic, sp, bp, mp, kNone).to_vector();
    if (critic_calls) ++*critic_calls;
    for (size_t j = 0; j < syms.size(); ++j)
      for (size_t k = 0; k < n; ++k) {
        const float* row = q.data() + (j * n + k) * A;
        float* dst = out.data() + (first + k) * A;
        const uint8_t* m = masks[first + k];
        if (syms[j] == Symmetry::identity) {
          for (size_t a = 0; a < A; ++a) dst[a] += row[a];
        } else {
          for (size_t a = 0; a < A; ++a)
            if (m[a])
              dst[a] += row[static_cast<size_t>(
                  transform_action(bin, blocks[first + k], static_cast<int>(a), syms[j], num_orientations))];
        }
      }
  }
  const float scale = 1.0f / static_cast<float>(syms.size());
  for (size_t k = 0; k < states.size(); ++k)
    for (size_t a = 0; a < A; ++a) {
      float& v = out[k * A + a];
      v = masks[k][a] ? v * scale : kNone;
    }
  return out;
}

std::vector<Symmetry> averaged_symmetries(const Bin& bin, int num_orientations, int count) {
  // Axis-keeping ones first: they are valid on every floor and keep every orientation offered.
  static const Symmetry order[] = {Symmetry::identity, Symmetry::rot180, Symmetry::mirror_x, Symmetry::mirror_y,
                                   Symmetry::rot90,    Symmetry::rot270, Symmetry::transpose, Symmetry::anti_transpose};
  std::vector<Symmetry> out;
  for (Symmetry s : order) {
    if (static_cast<int>(out.size()) == count) break;
    if (symmetry_valid(bin, s) && (!swaps_axes(s) || num_orientations >= 2)) out.push_back(s);
  }
  return out;
}

Tensor q_values_over_symmetries(const GREViTNetwork& critic, const std::vector<const State*>& states,
                                const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                                int num_orientations, int symmetries) {
  if (symmetries <= 1 || states.empty())
    return evaluate_all_actions(critic, states, blocks, masks, -std::numeric_limits<float>::infinity());
  return Tensor::from_vector({static_cast<int64_t>(states.size()), states[0]->bin.num_actions()},
                             symmetric_q_values(critic, states, blocks, masks, num_orientations, symmetries));
}

Tensor greedy_q_values(const GREViTNetwork& critic, const std::vector<const State*>& states,
                       const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                       int num_orientations) {
  return q_values_over_symmetries(critic, states, blocks, masks, num_orientations, critic.config().symmetries);
}

void GREViTPolicy::reset(const Bin& bin, int num_orientations) {
  (void)bin;
  num_orientations_ = num_orientations;
}

std::vector<float> GREViTPolicy::q_values(const State& state, const Block& block, const uint8_t* feasible) const {
  std::vector<uint8_t> storage;
  const uint8_t* mask = decision_mask(*critic_, state, block, feasible, storage);
  return greedy_q_values(*critic_, {&state}, {block}, {mask}, num_orientations_).to_vector();
}

int GREViTPolicy::choose(const State& state, const Block& block, const uint8_t* feasible) {
  std::vector<uint8_t> storage;
  const uint8_t* mask = decision_mask(*critic_, state, block, feasible, storage);
  const Tensor q = greedy_q_values(*critic_, {&state}, {block}, {mask}, num_orientations_);
  const int64_t best = rl::greedy_actions(q, mask_tensor({mask}, state.bin.num_actions()))[0];
  if (best < 0) throw std::logic_error("GREViTPolicy: no feasible action");
  return static_cast<int>(best);
}

}  // namespace grevit::bpp::agent
