// `grevit train`: discrete TAC training of a GREViT agent on generated block sequences.
//
// One loop (trainer.cpp) runs every kind of critic target; what differs between the kinds (TD or
// Monte Carlo targets on replayed transitions, rollout values of every feasible action) is behind
// TrainingTargets (training_targets.h).
//
// Files in the output folder:
//   log.csv                   one row per log interval (step, losses, alpha, ratios, time)
//   checkpoint.safetensors    networks, optimisers, random state, the running episodes
//   replay-<step>.bin         the buffer the checkpoint refers to (transitions, or rollout values)
//   model.safetensors         the latest validated critic (what `grevit eval --model` reads)
//   best_model.safetensors    the critic with the best validation ratio so far
// Checkpoints are written atomically (temporary file, then rename), the replay file before the
// checkpoint that names it, so a kill at any moment leaves a consistent checkpoint. --resume
// continues from it: the log keeps its rows up to the checkpoint's step and goes on from there,
// and the run reaches the same step count as an uninterrupted one.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <iosfwd>
#include <optional>
#include <string>
#include <vector>

#include "bpp/agent/agent.h"
#include "bpp/agent/augmentation.h"
#include "bpp/items.h"
#include "bpp/sequences.h"
#include "tensor/gemm_bf16.h"

namespace grevit::bpp::agent {

struct TrainOptions {
  Bin bin{10, 10, 10};
  std::string data = "random";  // random | cut1 | cut2 | mixed (each new sequence picks one) | items
  // data == "items": sequences (training and validation) come from this distribution, and the
  // written models keep it in their metadata ("items") for their planners' futures.
  std::optional<ItemDistribution> items;
  int64_t steps = 100000;        // environment steps (placed blocks) in total
  std::string out_dir;
  uint64_t seed = 1;
  bool resume = false;
  // With resume: a checkpoint whose replay file is gone (copied without it, e.g. into the
  // repository, which cannot hold ~100 MB a checkpoint) resumes with an empty replay, refilled by
  // the current policy for warmup_steps steps before the updates go on. Not bit-identical to an
  // uninterrupted run; without this flag a missing replay file is an error.
  bool refill_missing_replay = false;
  // A fresh run starts its critic from this model file (GREViTAgent::init_critic_from), or all
  // its networks and optimiser moments from this training checkpoint of another run; a resumed
  // run takes its networks from its own checkpoint and ignores it.
  std::string init_from;
  // The linear layers' products (tensor/gemm_bf16.h): bf16 rounds their inputs (about twice the
  // update's speed in the GEMMs); set for the whole process while the run lasts, and kept in
  // the checkpoint so a resume goes on in the same precision.
  tensor::LinearPrecision linear_precision = tensor::LinearPrecision::fp32;
  int envs = 16;                  // environments stepped in lock-step (one batched actor pass)
  int batch = 32;
  double updates_per_step = 0.25; // gradient updates per environment step
  int64_t warmup_steps = 2000;    // steps collected before learning starts, acting with:
  // "random" (uniform over feasible actions) or a heuristic name (cp, ep, ems, hm, dbl): the
  // replay then starts with sensible packings, which the critic evaluates and improves on.
  std::string warmup_policy = "random";
  int64_t replay_capacity = 100000;
  int64_t log_every = 1000;
  int64_t validate_every = 10000;
  int validation_sequences = 50;  // fixed validation sequences (seed 900, below the test seeds)
  int64_t checkpoint_every = 10000;
  double progress_seconds = 15.0;
  AugmentOptions augment;
  AgentConfig agent;
  // Non-empty: train the critic by approximate policy iteration instead of TAC. Every visited
  // state's feasible actions are valued by rollouts of this heuristic on the episode's own future
  // blocks or on sampled ones (rollout_futures; bpp/agent/rollout.h), and the critic regresses on
  // all of them; the behaviour is
  // epsilon-greedy on the critic. The actor, the target critic and extraction are not used.
  std::string rollout_policy;
  double epsilon = 0.05;  // rollout mode: probability of a uniformly random feasible action
  // Rollout mode: 0 = value each state on its episode's own future (one unbiased sample of the
  // future); M > 0 = the mean over M futures of i.i.d. Random blocks drawn for the step (shared by
  // the step's environments), whatever the dataset (with `items`: that distribution's futures). One rollout's value has a noise of about 0.08
  // against gaps of about 0.03 between the best actions; M futures divide it by sqrt(M). Rollouts
  // on Random futures rank placements well on CUT sequences too (docs/training.md).
  int rollout_futures = 0;
  // Rollout mode: 0 = value every feasible action of a visited state; K > 0 = only the critic's K
  // highest-Q feasible actions, plus rollout_random_actions others drawn uniformly (the rest stay
  // without a target). A greedy critic needs the order of its top actions right, and an action it
  // overvalues enters its top K and is corrected there; a state then costs K + R rollouts of each
  // future instead of one per feasible action (about 150 on a 10x10 bin).
  int rollout_top_actions = 0;
  int rollout_random_actions = 0;
  // Rollout mode: the environments' bins, environment i playing episode_bins[i % n] (empty: all
  // play `bin`). Each fits inside `bin`, which stays the training bin (inputs are scaled to it,
  // models record it); validation plays every one of them and its ratio is their mean. Whole
  // episodes on smaller bins teach one critic those bins, which extraction cannot do for rollout
  // values (a crop changes the future they were measured on).
  std::vector<Bin> episode_bins;
  // Learning rates fall linearly from the configured ones at step 0 to this fraction of them at
  // the last step (1 = constant). With noisy targets the late, small steps average the noise.
  // Below 1 the schedule is tied to `steps`, so a resume must keep the same step count.
  double lr_final_fraction = 1.0;
};

// Runs (or resumes) training. Progress lines go to `progress`. Stops early, after writing a
// checkpoint, when `stop` becomes true (e.g. on SIGINT). Throws std::runtime_error on bad files
// or a checkpoint from another configuration (the message names the setting that differs).
void train(const TrainOptions& options, std::ostream& progress, const std::atomic<bool>* stop = nullptr);

// The memory a training run needs, estimated up front from its options (train() refuses a run
// whose total exceeds the machine's memory, /proc/meminfo MemTotal, and prints the estimate).
struct MemoryEstimate {
  int64_t replay_bytes = 0;      // the replay buffer (transitions, or rollout values), allocated whole
  int64_t network_bytes = 0;     // parameters, gradients, Adam moments, target networks
  int64_t activation_bytes = 0;  // what one update keeps for its backward pass
  int64_t base_bytes = int64_t{256} << 20;  // the process, validation and acting batches, allocator cache
  int64_t total_bytes = 0;
};
MemoryEstimate estimate_memory(const TrainOptions& options);
// MemTotal of /proc/meminfo in bytes; 0 when it cannot be read.
int64_t machine_memory_bytes();

// Plays every sequence with the greedy critic (GREViTPolicy), up to max_batch sequences in
// lock-step so that each decision is one batched forward pass, and calls finished(i, env) for
// sequence i once it is over. Only max_batch environments exist at a time.
void for_each_greedy_episode(const GREViTNetwork& critic, const Bin& bin,
                             const std::vector<std::vector<Block>>& sequences, int num_orientations,
                             const std::function<void(size_t, const Environment&)>& finished, int max_batch = 64);
// The same, collecting every episode's result.
std::vector<EpisodeResult> run_greedy_episodes(const GREViTNetwork& critic, const Bin& bin,
                                               const std::vector<std::vector<Block>>& sequences, int num_orientations,
                                               int max_batch = 64);
// The greedy critic's mean packing ratio on `sequences` (validation and tests).
double evaluate_greedy(const GREViTNetwork& critic, const Bin& bin, const std::vector<std::vector<Block>>& sequences,
                       int num_orientations);

}  // namespace grevit::bpp::agent
