// The GREViT agent (paper section V): a GRE critic Q(s, b, a), a target copy of it, and an actor
// pi(a | s, b), trained by discrete Tsallis actor-critic (rl/tsallis.h).
//
// Where compute goes, and how this keeps it small:
// * The critic is trained only on the orientation of the action taken: the six orientations
//   are independent inputs (paper IV-A), so the critic's forward and backward run on B*N tokens,
//   not 6*B*N.
// * Orientations without a feasible action (and duplicates of equal-sided blocks) are never
//   evaluated, for acting, targets or the actor.
// * V(s') is exact over the feasible set of s' (REFERENCE §5), from the target critic and the actor.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/augmentation.h"
#include "bpp/agent/network.h"
#include "bpp/agent/transition.h"
#include "bpp/policy.h"
#include "nn/optim.h"

namespace grevit::bpp::agent {

struct AgentConfig {
  NetworkConfig critic;
  // The actor's outputs are logits: no sigmoid.
  NetworkConfig actor{.features = 32, .heads = 2, .layers = 1, .radius = 3, .mlp_hidden = 64, .sigmoid_output = false};
  int num_orientations = kNumOrientations;
  float tsallis_q = 2.0f;        // entropic index (q = 1: Shannon, as SAC)
  float alpha = 0.01f;           // temperature
  float gamma = 1.0f;            // the packing ratio is an undiscounted sum of rewards
  float tau = 0.005f;            // Polyak rate of the target critic
  float critic_lr = 3e-4f;
  float actor_lr = 3e-4f;
  float grad_clip = 1.0f;
  // The actor (and its extra critic pass) is updated on every k-th critic update (a delayed
  // policy update, as TD3 does): most of an update's time is these all-orientation passes.
  int actor_update_every = 1;
  // V(s') of eq. (4) with its entropy term alpha S_q(pi) (the paper's target). With the critic's
  // sigmoid head Q stays in (0, 1) whatever the bonus; false drops the bonus (a deviation, kept
  // as a flag for measurements).
  bool entropy_in_target = true;
  // Critic targets: false = the TD target r + gamma V(s') of the paper; true = the Monte Carlo
  // return of the transition where it is known (TD elsewhere). With gamma = 1 bootstrapped
  // targets let the critic's own overestimates compound along ~30-step episodes; the returns
  // of this deterministic MDP are exact and cannot overestimate.
  bool monte_carlo_targets = false;
  // With TD targets: blend in the Monte Carlo return where known, y = (1 - w) y_TD + w G. A
  // lambda-return in miniature: the bootstrapped share of the target (and so the compounding of
  // its bias along an episode) shrinks by 1 - w, the variance of G enters with w^2.
  float return_weight = 0.0f;
  // Clipped double Q (Fujimoto et al. 2018, as SAC and TAC's code use): two critics regress on
  // one target built from the smaller of their two target copies. Counters the upward bias that
  // a policy concentrated on the highest of ~300 noisy Q values puts into V(s'). Not in the
  // paper (one critic and its target network), and a third of an update's time: off by default.
  bool twin_critics = false;
  // fit_action_values: the squared error of a sample splits exactly into the error of its mean
  // over the valued actions (the state's value: which, with one rollout per state, is mostly the
  // luck of that episode's future) and the error of the deviations from it (which action is
  // better: what a greedy policy uses). This weights the first part; 1 is the plain squared error.
  float state_value_weight = 1.0f;

  std::map<std::string, std::string> to_metadata() const;
  static AgentConfig from_metadata(const std::map<std::string, std::string>& m, const std::string& origin);
};

struct UpdateStats {
  float critic_loss = 0, actor_loss = 0, entropy = 0, mean_q = 0, mean_target = 0;
};

class GREViTAgent {
 public:
  GREViTAgent(const AgentConfig& config, uint64_t seed);
  const AgentConfig& config() const { return config_; }

  // Q of every action of each state, [S, 6*X*Y]; actions of orientations without a feasible
  // action read -inf. No gradient. masks: one 6*X*Y row per state.
  tensor::Tensor q_values(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                          const std::vector<const uint8_t*>& masks, bool use_target = false) const;
  // The actor's distribution pi(. | s, b), [S, 6*X*Y], infeasible actions exactly 0.
  tensor::Tensor policy(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                        const std::vector<const uint8_t*>& masks) const;

  // One gradient step of the critic and of the actor on a batch, then the target update.
  // Transitions may come from bins of different sizes (extraction augmentation).
  UpdateStats update(const std::vector<Transition>& batch);

  // One gradient step of the critic alone towards given action values (the rollout trainer):
  // values[b] has 6*X*Y entries, NaN where there is no target; the loss is the mean over samples
  // of the mean squared error over each sample's valued actions. States may come from bins of
  // different sizes (a multi-bin run): each bin is its own pass, one optimiser step follows them.
  UpdateStats fit_action_values(const std::vector<const State*>& states, const std::vector<Block>& blocks,
                                const std::vector<const float*>& values);

  // Starts the critic (and its target copy, and the twin's) from a trained network of the same
  // configuration (`grevit train --init-from`): fine-tuning, or a new recipe continuing an old
  // one's critic. The optimisers start fresh. Throws InputError naming the first setting that
  // differs, `origin` being where `net` came from.
  void init_critic_from(const GREViTNetwork& net, const std::string& origin);
  // Starts every network and optimiser moment from another run's training checkpoint (its
  // metadata and tensors; `grevit train --init-from CHECKPOINT`), so a run can go on with changed
  // settings. Throws InputError naming the first network setting that differs.
  void init_from_checkpoint(const std::map<std::string, std::string>& metadata,
                            const std::map<std::string, tensor::Tensor>& tensors, const std::string& origin);

  // Data-parallel training (data_parallel.h): fit_action_values calls the reducer after its
  // backward passes and before clipping, with the critic's parameters and the number of samples
  // this process fitted (0 included: every process must take part). It makes the gradients those
  // of the whole batch of every process and returns false when no process had a sample (then no
  // step is taken). update (TD targets) calls it the same way for the critic (and the twin) and,
  // when it steps the actor, for the actor, in that order on every process (the actor's schedule
  // follows the optimiser's step count, the same everywhere). Unset (one process): nothing changes.
  using GradientReducer = std::function<bool(const std::vector<nn::Variable>& parameters, int local_samples)>;
  void set_gradient_reducer(GradientReducer reducer) { gradient_reducer_ = std::move(reducer); }

  // Scales both optimisers' learning rates to `fraction` of the configured ones (schedules).
  void set_learning_rate_fraction(float fraction);

  GREViTNetwork& critic() { return *critic_; }
  const GREViTNetwork& critic() const { return *critic_; }
  GREViTNetwork& actor() { return *actor_; }

  // Everything a resumed run needs: networks, target, optimiser moments. Names are prefixed
  // "critic.", "critic_target.", "actor.", "critic_opt.", "actor_opt.".
  nn::NamedTensors state() const;
  void load_state(const std::map<std::string, tensor::Tensor>& tensors, const std::string& origin);

 private:
  AgentConfig config_;
  std::unique_ptr<GREViTNetwork> critic_, critic_target_, actor_;
  std::unique_ptr<nn::Adam> critic_opt_, actor_opt_;
  std::unique_ptr<GREViTNetwork> critic2_, critic2_target_;  // with twin_critics
  std::unique_ptr<nn::Adam> critic2_opt_;
  GradientReducer gradient_reducer_;
};

// Writes the critic and its configuration (the model `grevit eval --policy grevit` loads).
void save_model(const std::string& path, const GREViTAgent& agent, const std::map<std::string, std::string>& extra);
// Loads a model file into a critic network; throws std::runtime_error naming the file.
std::unique_ptr<GREViTNetwork> load_model(const std::string& path, std::map<std::string, std::string>* metadata = nullptr);
// The same from a model file's tensors and metadata already read (`origin` names it).
std::unique_ptr<GREViTNetwork> load_model(const std::map<std::string, tensor::Tensor>& tensors,
                                          const std::map<std::string, std::string>& metadata, const std::string& origin);

// The paper's greedy policy: the feasible action with the highest Q (section V-C, k = 1); for a
// model with symmetries > 1, the highest of its Q averaged over that many floor symmetries.
class GREViTPolicy : public PlacementPolicy {
 public:
  explicit GREViTPolicy(std::shared_ptr<const GREViTNetwork> critic, int num_orientations = kNumOrientations)
      : critic_(std::move(critic)), num_orientations_(num_orientations) {}
  std::string name() const override { return "grevit"; }
  void reset(const Bin& bin, int num_orientations) override;
  int choose(const State& state, const Block& block, const uint8_t* mask) override;
  // Q of every action (-inf where not evaluated), for planners.
  std::vector<float> q_values(const State& state, const Block& block, const uint8_t* mask) const;

 private:
  std::shared_ptr<const GREViTNetwork> critic_;
  int num_orientations_;
};

// The floor symmetries a symmetric evaluation averages over: the first `count` of identity,
// rot180, mirror_x, mirror_y (valid on every floor, keeping every orientation), then rot90,
// rot270, transpose, anti_transpose (on a square floor with at least two orientations).
std::vector<Symmetry> averaged_symmetries(const Bin& bin, int num_orientations, int count);

// Q of every action of each (state, block) in the state's own frame, the mean of the critic's
// over averaged_symmetries(bin, num_orientations, symmetries) of it (each turned state evaluated
// with the turned mask: the stability rules are symmetric under the floor's symmetries); -inf
// where mask is 0. Rows of 6*X*Y. critic_calls, when given, counts the batched critic calls.
std::vector<float> symmetric_q_values(const GREViTNetwork& critic, const std::vector<const State*>& states,
                                      const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                                      int num_orientations, int symmetries, int* critic_calls = nullptr);

// Q over `symmetries` floor symmetries, [S, 6*X*Y] (-inf where not evaluated): the critic's own
// (evaluate_all_actions) for 1, else symmetric_q_values. MCTS evaluates its nodes with it
// (PlannerConfig::symmetries).
tensor::Tensor q_values_over_symmetries(const GREViTNetwork& critic, const std::vector<const State*>& states,
                                        const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                                        int num_orientations, int symmetries);

// The Q the greedy policy ranks each state's actions by: q_values_over_symmetries with the
// model's own NetworkConfig::symmetries. Shared by GREViTPolicy and the batched greedy
// evaluation, so both make the same choices.
tensor::Tensor greedy_q_values(const GREViTNetwork& critic, const std::vector<const State*>& states,
                               const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                               int num_orientations);

// The actions a decision of `critic` chooses among: `mask` (the feasible ones) itself, or, for a
// model with flush_placements, a copy in `storage` holding only the flush ones.
const uint8_t* decision_mask(const GREViTNetwork& critic, const State& state, const Block& block,
                             const uint8_t* mask, std::vector<uint8_t>& storage);

// Feasibility masks (one 6*X*Y byte row per state) as a 0/1 tensor [states, actions].
tensor::Tensor mask_tensor(const std::vector<const uint8_t*>& masks, int actions);

// Q of all actions of a batch from one network (shared by the agent and the policy).
tensor::Tensor evaluate_all_actions(const GREViTNetwork& net, const std::vector<const State*>& states,
                                    const std::vector<Block>& blocks, const std::vector<const uint8_t*>& masks,
                                    float fill);

// The feasible actions (mask[a] != 0) of highest Q, at most m of them, highest first; equal Q: the
// lower action index. q and mask have num_actions entries. The planners' candidate sets.
std::vector<int> highest_q_actions(const float* q, const uint8_t* mask, int num_actions, int m);

}  // namespace grevit::bpp::agent
