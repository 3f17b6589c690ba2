// grevit train: discrete Tsallis actor-critic training of a GREViT agent (bpp/agent/trainer.h).
#include <omp.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdio>
#include <csignal>
#include <cstdlib>
#include <iostream>
#include <string>
#include <vector>

#include "bpp/agent/rollout.h"
#include "bpp/agent/trainer.h"
#include "commands.h"
#include "flags.h"
#include "mpi_eval.h"

namespace grevit::cli {

namespace {

std::atomic<bool> g_stop{false};
extern "C" void on_interrupt(int) { g_stop.store(true); }

// A library default as --help shows it (shortest text that reads back as the same float).
std::string float_text(float v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", static_cast<double>(v));
  return buf;
}

// "10x10x10,9x9x9": bins as `grevit` writes them (to_string), comma-separated.
std::vector<bpp::Bin> parse_bin_list(const std::string& text) {
  std::vector<bpp::Bin> out;
  size_t pos = 0;
  while (pos <= text.size()) {
    const size_t end = std::min(text.find(',', pos), text.size());
    std::string item = text.substr(pos, end - pos);
    const std::string original = item;
    if (std::count(item.begin(), item.end(), 'x') != 2)
      throw UsageError("grevit train: --episode-bins item '" + original + "': expected XxYxZ, e.g. 10x10x10,8x8x8");
    std::replace(item.begin(), item.end(), 'x', ',');
    try {
      out.push_back(bpp::parse_bin(item));
    } catch (const std::exception&) {
      throw UsageError("grevit train: --episode-bins item '" + original + "': expected XxYxZ with sides 1.." +
                       std::to_string(bpp::kMaxBinSide) + ", e.g. 10x10x10,8x8x8");
    }
    pos = end + 1;
  }
  return out;
}

}  // namespace

int train_on_this_rank(const std::vector<std::string>& args) {
  const bpp::agent::TrainOptions d;
  const bpp::agent::AgentConfig a;
  Flags flags(
      "train",
      "Trains a GREViT agent (GRE critic + actor, discrete Tsallis actor-critic, rotation/mirror and\n"
      "extraction augmentation) on generated sequences. Writes DIR/log.csv, DIR/checkpoint.safetensors,\n"
      "DIR/model.safetensors (latest validated critic) and DIR/best_model.safetensors. Ctrl-C writes a\n"
      "checkpoint and stops; --resume continues from the checkpoint in DIR.",
      {
          {"bin", "X,Y,Z", "training bin", false, "10,10,10"},
          stability_flag_spec(),
          {"data", "NAME", "random, cut1, cut2 or mixed", false, "random"},
          {"items", "FILE",
           "train on sequences of this item distribution (a JSON file, docs/cli.md \"Item distributions\") instead\n"
           "of --data; the model keeps it for its planners' futures", false, ""},
          {"steps", "N", "environment steps (placed blocks) in total", true, ""},
          {"out", "DIR", "output folder", true, ""},
          {"seed", "S", "random seed (sequences, exploration, initial weights)", false, "1"},
          {"resume", "", "continue from DIR/checkpoint.safetensors (same settings required)", false, ""},
          {"refill-replay", "",
           "with --resume: if the checkpoint's replay file is gone, start with an empty replay and let the\n"
           "current policy refill it for --warmup steps before updating (not bit-identical)", false, ""},
          {"threads", "N", "OpenMP threads", false, "2"},
          bind_threads_flag_spec("OpenMP thread"),
          {"precision", "fp32|bf16",
           "the linear layers' products: bf16 rounds their inputs to bfloat16 (AVX512-BF16 CPUs only;\n"
           "faster updates, measured in docs/speed.md), fp32 accumulation either way (default: fp32, or\n"
           "GREVIT_LINEAR_PRECISION)", false, ""},
          {"orientations", "1|2|6", "allowed orientations", false, "6"},
          {"envs", "N", "environments stepped together", false, std::to_string(d.envs)},
          {"batch", "N", "transitions per gradient update", false, std::to_string(d.batch)},
          {"updates-per-step", "R", "gradient updates per environment step", false, "0.25"},
          {"warmup", "N", "steps collected before learning starts", false, std::to_string(d.warmup_steps)},
          {"warmup-policy", "NAME", "warm-up actions: random, hm, dbl, hm-full or dbl-full", false, "random"},
          {"replay", "N", "replay buffer capacity (transitions)", false, std::to_string(d.replay_capacity)},
          {"log-every", "N", "steps between log.csv rows", false, std::to_string(d.log_every)},
          {"validate-every", "N", "steps between validations (writes model.safetensors)", false,
           std::to_string(d.validate_every)},
          {"validation-sequences", "N", "fixed validation sequences (seed 900)", false,
           std::to_string(d.validation_sequences)},
          {"checkpoint-every", "N", "steps between checkpoints", false, std::to_string(d.checkpoint_every)},
          {"features", "N", "critic width", false, std::to_string(a.critic.features)},
          {"heads", "N", "critic attention heads", false, std::to_string(a.critic.heads)},
          {"layers", "N", "critic GRE layers", false, std::to_string(a.critic.layers)},
          {"radius", "N", "GRE neighbourhood radius", false, std::to_string(a.critic.radius)},
          {"mlp", "N", "critic MLP hidden width", false, std::to_string(a.critic.mlp_hidden)},
          {"actor-features", "N", "actor width", false, std::to_string(a.actor.features)},
          {"actor-layers", "N", "actor GRE layers", false, std::to_string(a.actor.layers)},
          {"q", "Q", "Tsallis entropic index (1 = Shannon)", false, float_text(a.tsallis_q)},
          {"alpha", "A", "entropy temperature", false, float_text(a.alpha)},
          {"gamma", "G", "discount", false, "1"},
          {"tau", "T", "target critic Polyak rate", false, "0.005"},
          {"lr", "LR", "critic learning rate", false, "0.0003"},
          {"actor-lr", "LR", "actor learning rate", false, "0.0003"},
          {"lr-final", "F", "learning rates fall linearly to F times their value at the last step (1 = constant)", false,
           "1"},
          {"placement-features", "", "give the critic's tokens their placement's geometry (height, void, support)",
           false, ""},
          {"reference-side", "R",
           "an any-bin network: read every bin in units of max(X, Y) / R cells (patches, attention stencil, wall "
           "distances), with placement features; it plays bins of any size",
           false, ""},
          {"actor-every", "K", "update the actor on every K-th critic update", false, "1"},
          {"extraction", "P",
           "probability of an extraction (crop) augmentation (default 0.5 with td / mc targets, 0 with rollout)",
           false, ""},
          {"no-symmetries", "", "turn off rotation/mirror augmentation", false, ""},
          {"targets", "td|mc|rollout",
           "critic targets: td (r + V(s'), the paper's TAC), mc (the episode's return), or rollout (every\n"
           "feasible action valued by a heuristic rollout on the episode's future: approximate policy iteration)",
           false, "td"},
          {"rollout-policy", "NAME", "with --targets rollout: the base heuristic (hm-full, hm, dbl-full, dbl, cp), or critic: the\n"
           "critic being trained, played greedily (policy iteration's next round; about one critic pass per\n"
           "rollout step, so value few actions on few futures: e.g. --rollout-top-actions 6\n"
           "--rollout-random-actions 2 --rollout-futures 4)",
           false, "hm-full"},
          {"state-value-weight", "W",
           "with --targets rollout: weight of the error of a state's mean value against that of the\n"
           "differences between its actions (1 = plain squared error)", false, "1"},
          {"rollout-futures", "M",
           "with --targets rollout: 0 = value on the episode's own future; M = mean over M sampled Random futures",
           false, "0"},
          {"rollout-top-actions", "K",
           "with --targets rollout: value only the critic's K highest-Q feasible actions of a state (0 = all)",
           false, "0"},
          {"rollout-random-actions", "R",
           "with --rollout-top-actions: also value R other feasible actions drawn at random", false, "0"},
          {"episode-bins", "BINS",
           "with --targets rollout: the environments' bins in turn, e.g. 10x10x10,9x9x9,8x8x8 (each inside\n"
           "--bin; validation plays each, its ratio the mean)", false, ""},
          {"init-from", "FILE",
           "start a new run's critic from this model file, or all its networks and optimiser moments from\n"
           "another run's checkpoint.safetensors (same network flags; the step count starts at 0)", false, ""},
          {"epsilon", "E", "with --targets rollout: probability of a random feasible action", false, "0.05"},
          {"twin-critics", "", "clipped double Q (two critics, the smaller target) instead of the paper's one critic",
           false, ""},
          {"no-entropy-in-target", "", "leave the entropy term out of V(s') in the TD target (not the paper's eq. 4)",
           false, ""},
          {"return-weight", "W", "with td targets: blend in the episode's return, y = (1-W) TD + W return", false, "0"},
      });
  if (!flags.parse(args)) return 0;
  bpp::agent::TrainOptions o;
  o.bin = bin_flag(flags);
  o.data = flags.get("data");
  if (o.data != "random" && o.data != "cut1" && o.data != "cut2" && o.data != "mixed")
    throw UsageError("grevit train: --data '" + o.data + "': expected random, cut1, cut2 or mixed");
  if (flags.has("items") && flags.has("data")) throw UsageError("grevit train: give --data NAME or --items FILE, not both");
  o.steps = flags.get_int("steps", 1, 1000000000L);
  o.out_dir = flags.get("out");
  o.seed = flags.get_u64("seed");
  o.resume = flags.has("resume");
  o.refill_missing_replay = flags.has("refill-replay");
  if (o.refill_missing_replay && !o.resume) throw UsageError("grevit train: --refill-replay applies only with --resume");
  const int orient = orientations_flag(flags);
  if (flags.has("items")) {
    o.items = bpp::ItemDistribution::read_file(flags.get("items"));  // train() checks it fits the bin
    o.data = "items";
  }
  o.envs = static_cast<int>(flags.get_int("envs", 1, 4096));
  o.batch = static_cast<int>(flags.get_int("batch", 1, 65536));
  o.updates_per_step = flags.get_double("updates-per-step", 0, 64);
  o.warmup_steps = flags.get_int("warmup", 0, 1000000000L);
  o.warmup_policy = flags.get("warmup-policy");
  o.replay_capacity = flags.get_int("replay", 1, 100000000L);
  o.log_every = flags.get_int("log-every", 1, 1000000000L);
  o.validate_every = flags.get_int("validate-every", 1, 1000000000L);
  o.validation_sequences = static_cast<int>(flags.get_int("validation-sequences", 1, 100000));
  o.checkpoint_every = flags.get_int("checkpoint-every", 1, 1000000000L);
  o.augment.symmetries = !flags.has("no-symmetries");
  o.agent.num_orientations = orient;
  auto& c = o.agent.critic;
  c.features = static_cast<int>(flags.get_int("features", 1, 4096));
  c.heads = static_cast<int>(flags.get_int("heads", 1, 64));
  c.layers = static_cast<int>(flags.get_int("layers", 0, 64));
  c.radius = static_cast<int>(flags.get_int("radius", 0, 16));
  c.mlp_hidden = static_cast<int>(flags.get_int("mlp", 1, 16384));
  if (c.features % c.heads != 0) throw UsageError("grevit train: --features must be a multiple of --heads");
  // L_p holds the longest block side of the distribution (the built-in sides always fit floor(max
  // side / 2)), so that no block patch is clipped.
  c.patch_side = o.items ? bpp::agent::patch_side_for(o.bin, o.items->largest_side(o.bin)) : bpp::agent::patch_side_for(o.bin);
  c.max_side = std::max(o.bin.X, o.bin.Y);
  c.height_scale = o.bin.Z;
  auto& ac = o.agent.actor;
  ac.features = static_cast<int>(flags.get_int("actor-features", 2, 4096));
  ac.layers = static_cast<int>(flags.get_int("actor-layers", 0, 64));
  ac.heads = ac.features % 2 == 0 ? 2 : 1;
  ac.mlp_hidden = 2 * ac.features;
  ac.radius = c.radius;
  ac.patch_side = c.patch_side;
  ac.max_side = c.max_side;
  ac.height_scale = c.height_scale;
  ac.sigmoid_output = false;
  o.agent.tsallis_q = static_cast<float>(flags.get_double("q", 0.01, 100));
  o.agent.alpha = static_cast<float>(flags.get_double("alpha", 0, 100));
  o.agent.gamma = static_cast<float>(flags.get_double("gamma", 0, 1));
  o.agent.tau = static_cast<float>(flags.get_double("tau", 0, 1));
  o.agent.critic_lr = static_cast<float>(flags.get_double("lr", 0, 1));
  o.agent.actor_lr = static_cast<float>(flags.get_double("actor-lr", 0, 1));
  o.agent.actor_update_every = static_cast<int>(flags.get_int("actor-every", 1, 1000));
  o.lr_final_fraction = flags.get_double("lr-final", 0, 1);
  c.placement_features = flags.has("placement-features");
  if (flags.has("reference-side")) {
    // The any-bin network reads the bin in units of s = max(X, Y) / R cells: its height scale is
    // the bin's height in those units, and its patch (in samples) holds half the reference bin
    // and the longest block of the distribution at the training bin's scale.
    c.reference_side = static_cast<int>(flags.get_int("reference-side", 1, bpp::kMaxBinSide));
    c.placement_features = true;
    const int floor_side = std::max(o.bin.X, o.bin.Y);
    c.height_scale = std::max(1, static_cast<int>(std::lround(static_cast<double>(c.reference_side) * o.bin.Z / floor_side)));
    const float s = bpp::agent::patch_scale(o.bin, c.reference_side, c.height_scale);
    const int longest = o.items ? o.items->largest_side(o.bin) : floor_side / 2;
    c.patch_side = std::max({1, c.reference_side / 2, static_cast<int>(std::ceil(static_cast<float>(longest) / s))});
    ac.reference_side = c.reference_side;
    ac.placement_features = true;
    ac.height_scale = c.height_scale;
    ac.patch_side = c.patch_side;
  }
  const std::string targets = flags.get("targets");
  if (targets != "td" && targets != "mc" && targets != "rollout")
    throw UsageError("grevit train: --targets '" + targets + "': expected td, mc or rollout");
  o.agent.monte_carlo_targets = targets == "mc";
  o.agent.twin_critics = flags.has("twin-critics");
  if (o.agent.twin_critics && targets == "rollout")
    throw UsageError("grevit train: --twin-critics applies to td and mc targets, not to --targets rollout");
  o.agent.entropy_in_target = !flags.has("no-entropy-in-target");
  o.augment.extraction_probability =
      flags.has("extraction") ? flags.get_double("extraction", 0, 1) : (targets == "rollout" ? 0.0 : 0.5);
  if (targets == "rollout") {
    o.rollout_policy = flags.get("rollout-policy");
    if (o.rollout_policy != bpp::agent::kCriticRolloutPolicy)
      (void)bpp::agent::make_rollout_policy(o.rollout_policy);  // names the valid heuristics
    o.epsilon = flags.get_double("epsilon", 0, 1);
    o.rollout_futures = static_cast<int>(flags.get_int("rollout-futures", 0, 1024));
    o.agent.state_value_weight = static_cast<float>(flags.get_double("state-value-weight", 0, 100));
    o.rollout_top_actions = static_cast<int>(flags.get_int("rollout-top-actions", 0, 100000));
    o.rollout_random_actions = static_cast<int>(flags.get_int("rollout-random-actions", 0, 100000));
    if (o.rollout_random_actions > 0 && o.rollout_top_actions == 0)
      throw UsageError("grevit train: --rollout-random-actions needs --rollout-top-actions K > 0 (without it "
                       "every feasible action is valued)");
    if (flags.has("episode-bins")) {
      o.episode_bins = parse_bin_list(flags.get("episode-bins"));
      for (bpp::Bin& b : o.episode_bins) b.stability = o.bin.stability;  // one rule for every bin played
    }
  } else {
    for (const char* name : {"rollout-top-actions", "rollout-random-actions", "episode-bins"})
      if (flags.has(name)) throw UsageError(std::string("grevit train: --") + name + " applies only to --targets rollout");
  }
  if (flags.has("init-from")) o.init_from = flags.get("init-from");
  o.agent.return_weight = static_cast<float>(flags.get_double("return-weight", 0, 1));
  omp_set_num_threads(static_cast<int>(flags.get_int("threads", 1, 256)));
  if (const tensor::ThreadBindingResult bound = tensor::bind_threads(thread_binding_flag(flags)); bound.bound) {
    std::cout << "threads bound one per CPU:";
    for (int cpu : bound.cpus) std::cout << ' ' << cpu;
    std::cout << "\n";
  }
  try {
    // Without the flag: GREVIT_LINEAR_PRECISION's, so the environment variable is never ignored.
    o.linear_precision = flags.has("precision") ? tensor::parse_linear_precision(flags.get("precision").c_str())
                                                : tensor::linear_precision();
  } catch (const std::invalid_argument& e) {
    throw UsageError(std::string("grevit train: --precision: ") + e.what());
  }
  if (o.linear_precision == tensor::LinearPrecision::bf16 && !tensor::cpu_has_bf16_dot())
    throw UsageError("grevit train: --precision bf16 needs a CPU with AVX512-BF16 dot products; this one has none (use fp32)");

  std::signal(SIGINT, on_interrupt);
  std::signal(SIGTERM, on_interrupt);
  bpp::agent::train(o, std::cout, &g_stop);
  return 0;
}

// mpirun -np N grevit train: data-parallel over the ranks (bpp/agent/data_parallel.h); rank 0
// prints, and writes the log, checkpoints and models.
int cmd_train(const std::vector<std::string>& args) {
  return run_on_every_rank([&] { return train_on_this_rank(args); });
}

}  // namespace grevit::cli
