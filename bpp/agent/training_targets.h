// The kinds of critic target `grevit train` learns from, behind one interface, so that the
// training loop (trainer.cpp: environments, warm-up, step counter, update credit, log, validation,
// checkpoints) is written once and never asks which kind it runs.
//
// A kind decides what differs between them: how the environments act once warm-up is over, what
// it records as they step and when their episodes end, what it has stored to learn from, one
// learning step, and its part of a checkpoint (its buffer file, extra tensors, the settings a
// resume must keep). Two kinds exist:
//   td_targets.cpp       TAC on replayed transitions: TD targets, or Monte Carlo returns where
//                        known (AgentConfig::monte_carlo_targets, return_weight), augmented batches.
//   rollout_targets.cpp  approximate policy iteration: every visited state's feasible actions
//                        valued by heuristic rollouts (rollout.h), epsilon-greedy on the critic.
// Every draw a kind makes comes from the loop's one random stream, in the loop's order, so a run
// stays a deterministic function of its seed and a resumed run repeats an uninterrupted one.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "bpp/agent/agent.h"
#include "bpp/agent/trainer.h"
#include "bpp/environment.h"
#include "nn/module.h"
#include "tensor/random.h"

namespace grevit::bpp::agent {

// The current decision of every running environment, in environment order: the environments
// themselves and the batched form the agent's networks take.
struct DecisionBatch {
  std::vector<const Environment*> envs;
  std::vector<const State*> states;
  std::vector<Block> blocks;
  std::vector<const uint8_t*> masks;  // 6*X*Y entries each
};

class TrainingTargets {
 public:
  virtual ~TrainingTargets() = default;

  // At every step before the environments act, warm-up included (the agent as it is now).
  virtual void before_acting(const GREViTAgent& agent, const DecisionBatch& decisions, tensor::Rng& rng) = 0;
  // The actions once warm-up is over (warm-up acts the same way for every kind).
  virtual std::vector<int64_t> behaviour(const GREViTAgent& agent, const DecisionBatch& decisions,
                                         tensor::Rng& rng) = 0;
  // Environment `env_index` takes `action`: before_step sees env before the step, after_step after
  // it, with the step's reward. Also called when a resume replays a running episode's actions.
  virtual void before_step(size_t env_index, const Environment& env, int action) = 0;
  virtual void after_step(size_t env_index, const Environment& env, float reward) = 0;
  // The episode of environment `env_index` ended (a new one starts in it next).
  virtual void episode_ended(size_t env_index) = 0;

  // Samples stored to learn from: learning starts once there are a batch of them.
  virtual int64_t stored() const = 0;
  // One learning step on a batch of stored samples.
  virtual UpdateStats learn(GREViTAgent& agent, tensor::Rng& rng) = 0;

  // The buffer file a checkpoint names (replay-<step>.bin).
  virtual void save_buffer(const std::string& path) const = 0;
  virtual void load_buffer(const std::string& path) = 0;
  // The kind's own tensors in a checkpoint, beside the agent's.
  virtual void add_checkpoint_tensors(nn::NamedTensors& tensors) const = 0;
  // Reads them back (`origin` names the checkpoint in errors) and removes them from `tensors`.
  virtual void take_checkpoint_tensors(std::map<std::string, tensor::Tensor>& tensors, const std::string& origin) = 0;
  // The kind's settings a checkpoint must agree with to be resumed.
  virtual void add_fingerprint(std::map<std::string, std::string>& fingerprint) const = 0;
};

// The kind the options ask for: rollout targets when rollout_policy is set, else TD / Monte Carlo.
// Throws InputError or std::invalid_argument for options the kind cannot train with.
std::unique_ptr<TrainingTargets> make_training_targets(const TrainOptions& options);
std::unique_ptr<TrainingTargets> make_td_targets(const TrainOptions& options);
std::unique_ptr<TrainingTargets> make_rollout_targets(const TrainOptions& options);

// The distinct bins a run's environments play, in the order of TrainOptions::episode_bins (the
// training bin alone when it is empty), and the bin environment i plays.
std::vector<Bin> played_bins(const TrainOptions& options);
Bin slot_bin(const TrainOptions& options, size_t env_index);

// A uniformly random feasible action (mask[a] != 0; one draw from rng). The warm-up's and the
// rollout kind's exploration.
int random_feasible(const uint8_t* mask, int num_actions, tensor::Rng& rng);

}  // namespace grevit::bpp::agent
