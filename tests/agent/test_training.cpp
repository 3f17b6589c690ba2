// Training end to end: a short run on a small bin learns to beat the random feasible policy; a
// killed run resumes from its checkpoint to the same result as an uninterrupted one; a checkpoint
// from other settings is refused.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <csignal>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>
#include <thread>

#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "bpp/agent/rollout.h"
#include "bpp/agent/trainer.h"
#include "bpp/heuristics.h"
#include "nn/safetensors.h"

namespace {

using namespace grevit;
using namespace grevit::bpp;
using namespace grevit::bpp::agent;
namespace fs = std::filesystem;

TrainOptions small_run(const std::string& dir) {
  TrainOptions o;
  o.bin = Bin{6, 6, 6};
  o.data = "random";
  o.out_dir = dir;
  o.seed = 3;
  o.envs = 8;
  o.batch = 32;
  o.updates_per_step = 0.25;
  o.warmup_steps = 400;
  o.replay_capacity = 20000;
  o.log_every = 400;
  o.validate_every = 100000;
  o.validation_sequences = 8;
  o.checkpoint_every = 800;
  o.progress_seconds = 1000;
  // As `grevit train` sets them: heights in units of the training Z, the actor's outputs logits.
  o.agent.critic = NetworkConfig{.features = 16, .heads = 2, .layers = 2, .radius = 1, .mlp_hidden = 32,
                                 .patch_side = 3, .max_side = 6, .height_scale = 6};
  o.agent.actor = NetworkConfig{.features = 8, .heads = 2, .layers = 1, .radius = 1, .mlp_hidden = 16,
                                .patch_side = 3, .max_side = 6, .sigmoid_output = false, .height_scale = 6};
  o.agent.critic_lr = 1e-3f;
  o.agent.actor_lr = 1e-3f;
  return o;
}

std::string fresh_dir(const std::string& name) {
  const std::string dir = ::testing::TempDir() + "/grevit_" + name;
  fs::remove_all(dir);
  return dir;
}

std::vector<std::string> lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> out;
  for (std::string l; std::getline(in, l);) out.push_back(l);
  return out;
}

double random_policy_ratio(const Bin& bin, const SequenceSet& set) {
  tensor::Rng rng(11);
  double sum = 0;
  for (const auto& seq : set) {
    Environment env(bin);
    env.reset(seq);
    while (!env.done()) {
      std::vector<int> feasible;
      for (int a = 0; a < env.num_actions(); ++a)
        if (env.mask()[static_cast<size_t>(a)]) feasible.push_back(a);
      env.step(feasible[rng.below(feasible.size())]);
    }
    sum += env.ratio();
  }
  return sum / static_cast<double>(set.size());
}

// The critic targets: "td" (the paper's TAC), "mc" (Monte Carlo returns), "rollout"
// (approximate policy iteration on heuristic-rollout values of every feasible action).
void set_targets(TrainOptions& o, const std::string& targets) {
  o.agent.monte_carlo_targets = targets == "mc";
  if (targets == "rollout" || targets == "rollout_topk" || targets == "rollout_bins" || targets == "rollout_critic") {
    // As the shipped model's run: sampled futures, placement features, a falling learning rate.
    o.rollout_policy = "hm-full";
    o.rollout_futures = 2;
    o.lr_final_fraction = 0.1;
    o.agent.critic.placement_features = true;
    o.agent.twin_critics = false;
    o.updates_per_step = 0.125;
  }
  if (targets == "rollout_topk" || targets == "rollout_bins" || targets == "rollout_critic") {
    // the critic's 4 best actions, 2 random others
    o.rollout_top_actions = 4;
    o.rollout_random_actions = 2;
  }
  if (targets == "rollout_bins") o.episode_bins = {Bin{6, 6, 6}, Bin{5, 5, 5}, Bin{4, 4, 4}};
  if (targets == "rollout_critic") {  // the critic's own rollouts, on one future (a critic call per block)
    o.rollout_policy = kCriticRolloutPolicy;
    o.rollout_futures = 1;
  }
}

class ShortRun : public ::testing::TestWithParam<std::string> {};

TEST_P(ShortRun, BeatsTheRandomFeasiblePolicy) {
  TrainOptions o = small_run(fresh_dir("learns_" + GetParam()));
  set_targets(o, GetParam());
  o.steps = 6000;
  std::ostringstream progress;
  train(o, progress);
  const auto model = load_model(o.out_dir + "/model.safetensors");
  // Fixed test sequences, never seen in training (training draws its own seeds).
  const SequenceSet test = generate_sequences(Dataset::Random, o.bin, 60, 4242);
  const double learned = evaluate_greedy(*model, o.bin, test, kNumOrientations);
  const double random = random_policy_ratio(o.bin, test);
  std::cout << "greedy learned policy " << learned << ", random feasible policy " << random << "\n";
  EXPECT_GT(learned, random + 0.05);
}

INSTANTIATE_TEST_SUITE_P(Targets, ShortRun, ::testing::Values("td", "mc", "rollout", "rollout_topk", "rollout_bins",
                                                                    "rollout_critic"),
                         [](const ::testing::TestParamInfo<std::string>& p) { return p.param; });

class Resume : public ::testing::TestWithParam<std::string> {};

TEST_P(Resume, ResumedRunMatchesAnUninterruptedOne) {
  // Uninterrupted reference.
  TrainOptions ref = small_run(fresh_dir("reference_" + GetParam()));
  set_targets(ref, GetParam());
  ref.lr_final_fraction = 1.0;  // a schedule over --steps would differ between the two runs' lengths
  ref.steps = 2400;
  std::ostringstream quiet;
  train(ref, quiet);

  // The same run, stopped (as if killed) after its checkpoint at step 1600, then resumed.
  TrainOptions first = small_run(fresh_dir("interrupted_" + GetParam()));
  set_targets(first, GetParam());
  first.lr_final_fraction = 1.0;
  first.steps = 1600;
  train(first, quiet);
  // Pretend the process died after logging rows past its checkpoint: resume must drop them.
  { std::ofstream(first.out_dir + "/log.csv", std::ios::app) << "2000,1,1,0,0,0,0,0,0,0,0,0\n"; }
  TrainOptions second = first;
  second.steps = 2400;
  second.resume = true;
  train(second, quiet);

  const auto a = lines(ref.out_dir + "/log.csv"), b = lines(second.out_dir + "/log.csv");
  ASSERT_EQ(a.size(), b.size());
  // Same steps, episodes, updates, losses and training ratios row by row: the first ten columns, up
  // to train_ratio (the others, validation ratio, elapsed time and validation q0, depend on when a
  // run ended and validated).
  auto training_columns = [](const std::string& row) {
    std::istringstream is(row);
    std::string field, columns;
    for (int column = 0; column < 10 && std::getline(is, field, ','); ++column) columns += field + ',';
    return columns;
  };
  for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(training_columns(a[i]), training_columns(b[i]));
  const auto ca = nn::load_safetensors(ref.out_dir + "/checkpoint.safetensors");
  const auto cb = nn::load_safetensors(second.out_dir + "/checkpoint.safetensors");
  EXPECT_EQ(ca.metadata.at("step"), "2400");
  EXPECT_EQ(cb.metadata.at("step"), "2400");
  for (const auto& [name, t] : ca.tensors) {
    const auto& u = cb.tensors.at(name);
    ASSERT_EQ(t.numel(), u.numel());
    // Bitwise: unfilled replay returns are NaN.
    EXPECT_EQ(std::memcmp(t.data(), u.data(), static_cast<size_t>(t.numel()) * sizeof(float)), 0) << name;
  }
}

INSTANTIATE_TEST_SUITE_P(Targets, Resume,
                         ::testing::Values("td", "rollout", "rollout_topk", "rollout_bins", "rollout_critic"),
                         [](const ::testing::TestParamInfo<std::string>& p) { return p.param; });

TEST(Training, KilledProcessResumesToTheFullStepCount) {
  const std::string exe = std::string(GREVIT_BINARY_DIR) + "/examples/grevit";
  if (!fs::exists(exe)) GTEST_SKIP() << "grevit CLI not built";
  const std::string dir = fresh_dir("killed");
  const std::string args = " train --bin 6,6,6 --steps 3200 --out " + dir +
                           " --envs 8 --warmup 400 --log-every 400 --checkpoint-every 400 --validate-every 100000"
                           " --validation-sequences 4 --features 16 --heads 2 --layers 1 --mlp 32 --actor-features 8"
                           " --threads 1";
  const pid_t pid = fork();
  ASSERT_GE(pid, 0);
  if (pid == 0) {
    setpgid(0, 0);  // its own process group, so the kill below reaches the CLI under the shell
    execl("/bin/sh", "sh", "-c", (exe + args + " > " + dir + ".out 2>&1").c_str(), static_cast<char*>(nullptr));
    _exit(127);
  }
  // Kill it (SIGKILL: no chance to clean up) once a checkpoint exists.
  for (int i = 0; i < 600 && !fs::exists(dir + "/checkpoint.safetensors"); ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  ASSERT_TRUE(fs::exists(dir + "/checkpoint.safetensors"));
  kill(-pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  const auto killed_log = lines(dir + "/log.csv");
  const std::string checkpoint_step = nn::load_safetensors(dir + "/checkpoint.safetensors").metadata.at("step");
  ASSERT_LT(std::stoll(checkpoint_step), 3200) << "the run finished before it could be killed";

  ASSERT_EQ(std::system((exe + args + " --resume > " + dir + ".out2 2>&1").c_str()), 0);
  const auto log = lines(dir + "/log.csv");
  // Every row the killed run had logged up to its checkpoint is still there, unchanged.
  for (size_t i = 0; i < killed_log.size(); ++i) {
    const auto comma = killed_log[i].find(',');
    if (i == 0 || std::stoll(killed_log[i].substr(0, comma)) <= std::stoll(checkpoint_step)) {
      ASSERT_LT(i, log.size());
      EXPECT_EQ(killed_log[i], log[i]);
    }
  }
  // One row per log interval, in order, ending at the full step count.
  int64_t previous = 0;
  for (size_t i = 1; i < log.size(); ++i) {
    const int64_t s = std::stoll(log[i].substr(0, log[i].find(',')));
    EXPECT_GT(s, previous);
    previous = s;
  }
  EXPECT_EQ(previous, 3200);
  EXPECT_EQ(nn::load_safetensors(dir + "/checkpoint.safetensors").metadata.at("step"), "3200");
}

TEST(Training, ACheckpointWithoutItsReplayResumesOnlyWhenAskedAndRefillsFirst) {
  TrainOptions o = small_run(fresh_dir("refill"));
  o.steps = 800;
  std::ostringstream quiet;
  train(o, quiet);
  const auto meta = nn::load_safetensors(o.out_dir + "/checkpoint.safetensors").metadata;
  const int64_t updates_at_checkpoint = std::stoll(meta.at("updates"));
  fs::remove(fs::path(o.out_dir) / meta.at("replay_file"));  // a checkpoint copied without its replay
  TrainOptions more = o;
  more.resume = true;
  more.steps = 1600;
  try {
    train(more, quiet);
    FAIL() << "expected the missing replay file to be an error";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find(meta.at("replay_file")), std::string::npos) << e.what();
  }
  more.refill_missing_replay = true;
  std::ostringstream progress;
  train(more, progress);
  EXPECT_NE(progress.str().find("refills it for 400 steps"), std::string::npos) << progress.str();
  // No update during the 400 refill steps after step 800: the row of step 1200 counts only that
  // step's own learning (8 environments x 0.25 = 2 updates), then 2 per step again.
  const auto log = lines(o.out_dir + "/log.csv");
  std::map<int64_t, int64_t> updates_at;
  for (size_t i = 1; i < log.size(); ++i) {
    std::istringstream row(log[i]);
    std::string step, episodes, updates;
    std::getline(row, step, ',');
    std::getline(row, episodes, ',');
    std::getline(row, updates, ',');
    updates_at[std::stoll(step)] = std::stoll(updates);
  }
  ASSERT_TRUE(updates_at.count(1200) && updates_at.count(1600)) << log.size();
  EXPECT_EQ(updates_at[1200], updates_at_checkpoint + 2);
  EXPECT_EQ(updates_at[1600], updates_at[1200] + 100);
  EXPECT_EQ(nn::load_safetensors(o.out_dir + "/checkpoint.safetensors").metadata.at("step"), "1600");
}

// With a top K, a valued state holds values for K + R of its feasible actions (all of them when
// it has fewer), and the K are the critic's highest: with a critic that has not learned yet and
// the same seed, the valued set is a function of the run's settings alone.
TEST(Training, RolloutTopActionsValueKPlusRFeasibleActionsPerState) {
  TrainOptions o = small_run(fresh_dir("topk"));
  set_targets(o, "rollout_topk");
  o.steps = 392;  // 49 steps of the 8 environments, all in the 400 of warm-up: no update
  o.checkpoint_every = 400;
  std::ostringstream quiet;
  train(o, quiet);
  const auto meta = nn::load_safetensors(o.out_dir + "/checkpoint.safetensors").metadata;
  ActionValueBuffer buffer(o.replay_capacity, o.bin);
  buffer.load((fs::path(o.out_dir) / meta.at("replay_file")).string());
  ASSERT_EQ(buffer.size(), 392);
  const GREViTPolicy greedy(std::shared_ptr<const GREViTNetwork>(load_model(o.out_dir + "/model.safetensors")));
  std::vector<float> values(static_cast<size_t>(o.bin.num_actions()));
  int capped = 0;
  for (int64_t i = 0; i < buffer.size(); ++i) {
    State s;
    Block b;
    buffer.get(i, s, b, values.data());
    const std::vector<uint8_t> mask = feasibility_mask(s, b, kNumOrientations);
    int feasible = 0, valued = 0;
    for (int a = 0; a < o.bin.num_actions(); ++a) {
      feasible += mask[static_cast<size_t>(a)];
      if (std::isfinite(values[static_cast<size_t>(a)])) {
        ++valued;
        EXPECT_TRUE(mask[static_cast<size_t>(a)]) << "a value for an infeasible action";
      }
    }
    EXPECT_EQ(valued, std::min(feasible, 6)) << "slot " << i;
    capped += feasible > 6;
    // The critic's four best are among the valued ones (the model is the run's unchanged critic).
    const std::vector<float> q = greedy.q_values(s, b, mask.data());
    // (A batch of one may round differently from the run's batch of eight: near-ties may swap.)
    const std::vector<int> best = highest_q_actions(q.data(), mask.data(), o.bin.num_actions(), 4);
    for (int a : best)
      EXPECT_TRUE(std::isfinite(values[static_cast<size_t>(a)]) ||
                  q[static_cast<size_t>(a)] - q[static_cast<size_t>(best.back())] < 1e-5f)
          << "slot " << i << " action " << a;
  }
  EXPECT_GT(capped, 100);  // most states have more feasible actions than are valued
}

// --episode-bins: environment i plays bin i mod 3; each bin's states fill their own buffer (in one
// replay file, capacities by share of environments), valued only on actions feasible there; the
// validation plays each bin and logs their mean.
TEST(Training, EpisodeBinsFillOneBufferPerBinAndValidateOnEach) {
  TrainOptions o = small_run(fresh_dir("episode-bins"));
  set_targets(o, "rollout_bins");
  o.steps = 392;  // 49 steps of the 8 environments (bins 6, 5, 4, 6, 5, 4, 6, 5), all warm-up
  o.checkpoint_every = 400;
  std::ostringstream progress;
  train(o, progress);
  EXPECT_NE(progress.str().find("6x6x6 "), std::string::npos) << progress.str();
  EXPECT_NE(progress.str().find("4x4x4 "), std::string::npos) << progress.str();
  const auto meta = nn::load_safetensors(o.out_dir + "/checkpoint.safetensors").metadata;
  EXPECT_EQ(meta.at("episode_bins"), "6x6x6,5x5x5,4x4x4");
  const std::vector<Bin> bins{{6, 6, 6}, {5, 5, 5}, {4, 4, 4}};
  const std::vector<int64_t> slots{3, 3, 2};
  std::vector<std::unique_ptr<ActionValueBuffer>> buffers;
  std::vector<ActionValueBuffer*> ptrs;
  for (size_t k = 0; k < bins.size(); ++k) {
    buffers.push_back(std::make_unique<ActionValueBuffer>((o.replay_capacity * slots[k] + 7) / 8, bins[k]));
    ptrs.push_back(buffers.back().get());
  }
  load_action_value_buffers((fs::path(o.out_dir) / meta.at("replay_file")).string(), ptrs);
  for (size_t k = 0; k < bins.size(); ++k) {
    EXPECT_EQ(buffers[k]->size(), 49 * slots[k]) << to_string(bins[k]);
    std::vector<float> values(static_cast<size_t>(bins[k].num_actions()));
    for (int64_t i = 0; i < buffers[k]->size(); ++i) {
      State s;
      Block b;
      buffers[k]->get(i, s, b, values.data());
      ASSERT_EQ(s.bin, bins[k]);
      const std::vector<uint8_t> mask = feasibility_mask(s, b, kNumOrientations);
      int valued = 0;
      for (int a = 0; a < bins[k].num_actions(); ++a)
        if (std::isfinite(values[static_cast<size_t>(a)])) {
          ++valued;
          EXPECT_TRUE(mask[static_cast<size_t>(a)]) << "a value for an infeasible action";
        }
      EXPECT_GT(valued, 0);
    }
  }
  // The validation ratio (the model records it) is the mean of the three bins' greedy ratios.
  std::map<std::string, std::string> model_meta;
  const auto model = load_model(o.out_dir + "/model.safetensors", &model_meta);
  double sum = 0;
  for (const Bin& bin : bins)
    sum += evaluate_greedy(*model, bin, generate_sequences(Dataset::Random, bin, o.validation_sequences, 900),
                           kNumOrientations);
  EXPECT_NEAR(std::stod(model_meta.at("validation_ratio")), sum / 3.0, 1e-5);
}

TEST(Training, RefusesEpisodeBinsOutsideTheTrainingBinOrWithTdTargets) {
  std::ostringstream quiet;
  TrainOptions o = small_run(fresh_dir("episode-bins-refused"));
  set_targets(o, "rollout");
  o.episode_bins = {Bin{6, 6, 6}, Bin{7, 5, 5}};
  try {
    train(o, quiet);
    FAIL() << "expected a bin larger than the training bin to be refused";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("7x5x5 does not fit inside the training bin 6x6x6"), std::string::npos)
        << e.what();
  }
  TrainOptions td = small_run(fresh_dir("episode-bins-td"));
  td.episode_bins = {Bin{5, 5, 5}};
  try {
    train(td, quiet);
    FAIL() << "expected episode bins to be refused for TD targets";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("--episode-bins applies to rollout targets"), std::string::npos) << e.what();
  }
}

// --init-from: a new run starts from the model's critic (with no update, the run's model is that
// critic exactly); a model of another network is refused, naming the setting.
TEST(Training, InitFromStartsTheCriticFromAModelAndRefusesAnotherNetwork) {
  TrainOptions first = small_run(fresh_dir("init-source"));
  first.steps = 800;
  std::ostringstream quiet;
  train(first, quiet);
  TrainOptions second = small_run(fresh_dir("init-target"));
  second.seed = 99;  // another initialisation, overwritten by the model's
  second.steps = 200;  // within warm-up: no update
  second.init_from = first.out_dir + "/model.safetensors";
  std::ostringstream progress;
  train(second, progress);
  EXPECT_NE(progress.str().find("critic initialised from"), std::string::npos) << progress.str();
  const auto a = nn::load_safetensors(first.out_dir + "/model.safetensors");
  const auto b = nn::load_safetensors(second.out_dir + "/model.safetensors");
  ASSERT_EQ(a.tensors.size(), b.tensors.size());
  for (const auto& [name, t] : a.tensors)
    EXPECT_EQ(std::memcmp(t.data(), b.tensors.at(name).data(), static_cast<size_t>(t.numel()) * sizeof(float)), 0)
        << name;
  TrainOptions other = small_run(fresh_dir("init-other"));
  other.agent.critic.features = 8;
  other.init_from = second.init_from;
  try {
    train(other, quiet);
    FAIL() << "expected a model of another network to be refused";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("critic.features is 16 there, 8 here"), std::string::npos) << e.what();
  }
}

// --init-from with another run's checkpoint: every network starts from it (the critic, its
// target and the actor: with no update, the new run's checkpoint holds them exactly), the step
// count starts at 0, and a checkpoint of another network is refused, naming the setting.
TEST(Training, InitFromACheckpointStartsEveryNetworkAndRefusesAnotherNetwork) {
  TrainOptions first = small_run(fresh_dir("init-ckpt-source"));
  first.steps = 800;
  std::ostringstream quiet;
  train(first, quiet);
  const std::string source = first.out_dir + "/checkpoint.safetensors";
  TrainOptions second = small_run(fresh_dir("init-ckpt-target"));
  second.seed = 99;
  second.steps = 200;  // within warm-up: no update
  second.data = "cut2";  // a changed setting that --resume would refuse
  second.init_from = source;
  std::ostringstream progress;
  train(second, progress);
  EXPECT_NE(progress.str().find("initialised from the checkpoint"), std::string::npos) << progress.str();
  const auto a = nn::load_safetensors(source);
  const auto b = nn::load_safetensors(second.out_dir + "/checkpoint.safetensors");
  EXPECT_EQ(b.metadata.at("step"), "200");
  int compared = 0;
  for (const std::string prefix : {"critic.", "critic_target.", "actor."}) {
    for (const auto& [name, t] : a.tensors) {
      if (name.rfind(prefix, 0) != 0) continue;
      const auto& u = b.tensors.at(name);
      ASSERT_EQ(u.numel(), t.numel()) << name;
      EXPECT_EQ(std::memcmp(t.data(), u.data(), static_cast<size_t>(t.numel()) * sizeof(float)), 0) << name;
      ++compared;
    }
  }
  EXPECT_GT(compared, 10);
  TrainOptions other = small_run(fresh_dir("init-ckpt-other"));
  other.agent.actor.features = 12;
  other.init_from = source;
  try {
    train(other, quiet);
    FAIL() << "expected a checkpoint of another network to be refused";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("actor.features is 8 there, 12 here"), std::string::npos) << e.what();
  }
}

TEST(Training, RefusesAWarmupPolicyThatClosesTheBinEarly) {
  TrainOptions o = small_run(fresh_dir("warmup-cp"));
  o.warmup_policy = "cp";
  std::ostringstream quiet;
  try {
    train(o, quiet);
    FAIL() << "expected the warm-up policy to be refused";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("'cp'"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("hm-full"), std::string::npos) << e.what();
  }
}

TEST(Training, RefusesACheckpointFromOtherSettings) {
  TrainOptions o = small_run(fresh_dir("refuse"));
  o.steps = 400;
  std::ostringstream quiet;
  train(o, quiet);
  // Without --resume an existing run is never overwritten.
  try {
    train(o, quiet);
    FAIL() << "expected a refusal to overwrite";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("--resume"), std::string::npos) << e.what();
  }
  TrainOptions other = o;
  other.resume = true;
  other.steps = 800;
  other.agent.alpha = 0.5f;
  try {
    train(other, quiet);
    FAIL() << "expected the checkpoint to be refused";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("alpha"), std::string::npos) << e.what();
  }
}

// A bf16 run keeps its precision in the checkpoint: resumed in fp32 it is refused by name, the
// process's precision is back to what it was after the run, and the run's losses differ from an
// fp32 run's (the products really were rounded).
TEST(Training, ABf16RunKeepsItsPrecisionAcrossAResume) {
  if (!tensor::cpu_has_bf16_dot()) GTEST_SKIP() << "this CPU has no AVX512-BF16";
  std::ostringstream quiet;
  TrainOptions fp32 = small_run(fresh_dir("precision_fp32"));
  fp32.steps = 800;
  train(fp32, quiet);
  TrainOptions bf16 = small_run(fresh_dir("precision_bf16"));
  bf16.steps = 800;
  bf16.linear_precision = tensor::LinearPrecision::bf16;
  train(bf16, quiet);
  EXPECT_EQ(tensor::linear_precision(), tensor::LinearPrecision::fp32);
  const auto meta = nn::load_safetensors(bf16.out_dir + "/checkpoint.safetensors").metadata;
  ASSERT_TRUE(meta.count("linear_precision"));
  EXPECT_EQ(meta.at("linear_precision"), "bf16");
  EXPECT_FALSE(nn::load_safetensors(fp32.out_dir + "/checkpoint.safetensors").metadata.count("linear_precision"));
  EXPECT_NE(lines(fp32.out_dir + "/log.csv").back().substr(0, 60), lines(bf16.out_dir + "/log.csv").back().substr(0, 60));
  TrainOptions resumed = bf16;
  resumed.resume = true;
  resumed.steps = 1200;
  resumed.linear_precision = tensor::LinearPrecision::fp32;
  try {
    train(resumed, quiet);
    FAIL() << "expected the bf16 checkpoint to be refused in fp32";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("linear_precision"), std::string::npos) << e.what();
  }
  resumed.linear_precision = tensor::LinearPrecision::bf16;
  train(resumed, quiet);
  EXPECT_EQ(lines(resumed.out_dir + "/log.csv").size(), 4u);  // header and rows at 400, 800, 1200
}

// ---- Crash hygiene and hostile checkpoints (issue 14).

// A run interrupted between two log rows (its checkpoint then holds the log's running sums)
// and resumed writes the log an uninterrupted run writes: every row byte for byte, but for the
// elapsed_s column.
TEST(Training, AResumedLogEqualsAnUninterruptedOne) {
  auto options = [](const std::string& dir) {
    TrainOptions o = small_run(fresh_dir(dir));
    o.steps = 2000;
    o.log_every = 400;
    o.checkpoint_every = 100000;
    return o;
  };
  std::ostringstream quiet;
  const TrainOptions ref = options("log_reference");
  train(ref, quiet);

  const TrainOptions first = options("log_interrupted");
  // Stop (as Ctrl-C does) at step 1000, halfway between the rows of steps 800 and 1200, with
  // updates summed since step 800: the stop is checked once per step, so a progress stream that
  // raises it can't be used; a thread watching the step would be timing-dependent. Instead the
  // run is given 1000 steps of checkpoint interval and stopped right after that checkpoint.
  TrainOptions stopped = first;
  stopped.checkpoint_every = 1000;
  std::atomic<bool> stop{false};
  std::thread watcher([&] {
    while (!fs::exists(first.out_dir + "/checkpoint.safetensors")) std::this_thread::sleep_for(std::chrono::milliseconds(2));
    stop = true;
  });
  train(stopped, quiet, &stop);
  watcher.join();
  const auto cp = nn::load_safetensors(first.out_dir + "/checkpoint.safetensors");
  const int64_t stopped_at = std::stoll(cp.metadata.at("step"));
  ASSERT_LT(stopped_at, 2000);
  ASSERT_NE(stopped_at % 400, 0) << "stopped on a log row: nothing pending to carry over";
  ASSERT_NE(cp.metadata.at("log.sum_count"), "0");
  TrainOptions second = stopped;
  second.resume = true;
  train(second, quiet);

  auto without_elapsed = [](const std::string& row) {
    std::istringstream is(row);
    std::string field, out;
    for (int column = 0; std::getline(is, field, ','); ++column)
      if (column != 11) out += field + ',';  // 11: elapsed_s
    return out;
  };
  const auto a = lines(ref.out_dir + "/log.csv"), b = lines(second.out_dir + "/log.csv");
  ASSERT_EQ(a.size(), b.size());
  ASSERT_EQ(a.size(), 6u);  // header + steps 400, 800, ..., 2000
  for (size_t i = 0; i < a.size(); ++i) EXPECT_EQ(without_elapsed(a[i]), without_elapsed(b[i])) << "row " << i;
}

TEST(Training, StaleTemporaryAndReplayFilesAreRemovedOnStart) {
  TrainOptions o = small_run(fresh_dir("stale"));
  o.steps = 800;
  std::ostringstream quiet;
  train(o, quiet);
  const auto cp = nn::load_safetensors(o.out_dir + "/checkpoint.safetensors");
  const std::string replay = cp.metadata.at("replay_file");
  // What kills at various moments leave: an interrupted replay write, an unreferenced newer
  // replay file (killed before its checkpoint was renamed), interrupted checkpoint / model / log
  // writes. (The run below writes checkpoint, model and log again itself, which renames their
  // .tmp away anyway: its progress output shows they were removed on start.)
  const std::vector<std::string> stale{"replay-1000.bin.tmp", "replay-1000.bin", "checkpoint.safetensors.tmp",
                                       "log.csv.tmp", "model.safetensors.tmp", "best_model.safetensors.tmp"};
  for (const auto& name : stale) std::ofstream(o.out_dir + "/" + name) << "partial";
  std::ofstream(o.out_dir + "/notes.tmp") << "not ours";
  TrainOptions more = o;
  more.resume = true;
  more.steps = 1200;
  std::ostringstream progress;
  train(more, progress);
  for (const auto& name : stale) {
    EXPECT_NE(progress.str().find("removing " + o.out_dir + "/" + name + " "), std::string::npos)
        << name << ": " << progress.str();
    EXPECT_FALSE(fs::exists(o.out_dir + "/" + name)) << name;
  }
  EXPECT_TRUE(fs::exists(o.out_dir + "/notes.tmp"));  // files that are not the trainer's stay
  EXPECT_FALSE(fs::exists(o.out_dir + "/" + replay));  // superseded by the new checkpoint's
  size_t replays = 0;
  for (const auto& e : fs::directory_iterator(o.out_dir)) replays += e.path().filename().string().rfind("replay-", 0) == 0;
  EXPECT_EQ(replays, 1u);
  // A fresh start (no checkpoint) removes leftovers too.
  const std::string dir2 = fresh_dir("stale_fresh");
  fs::create_directories(dir2);
  std::ofstream(dir2 + "/replay-600.bin.tmp") << "partial";
  std::ofstream(dir2 + "/replay-600.bin") << "partial";
  TrainOptions fresh = small_run(dir2);
  fresh.steps = 400;
  train(fresh, quiet);
  EXPECT_FALSE(fs::exists(dir2 + "/replay-600.bin.tmp"));
  EXPECT_FALSE(fs::exists(dir2 + "/replay-600.bin"));
}

TEST(Training, MalformedCheckpointFieldsAreNamed) {
  TrainOptions o = small_run(fresh_dir("malformed"));
  o.steps = 400;
  std::ostringstream quiet;
  train(o, quiet);
  const std::string path = o.out_dir + "/checkpoint.safetensors";
  const auto original = nn::load_safetensors(path);
  nn::NamedTensors tensors(original.tensors.begin(), original.tensors.end());
  auto resume_error = [&](const std::string& key, const std::string& value) {
    auto meta = original.metadata;
    meta[key] = value;
    // As a checkpoint from before checksums: the changed field is what is read, not refused as damage.
    for (const char* k : {"run_id", "checksum"}) meta.erase(k);
    nn::save_safetensors(path, tensors, meta);
    TrainOptions more = o;
    more.resume = true;
    more.steps = 800;
    std::string message;
    try {
      train(more, quiet);
    } catch (const std::runtime_error& e) {
      message = e.what();
    }
    return message;
  };
  for (const auto& [key, value] : std::vector<std::pair<std::string, std::string>>{
           {"step", "12abc"}, {"step", "99999999999999999999999"}, {"updates", "-3"}, {"best_validation", "0.5x"},
           {"episode.0.actions", "3,100000000000"}, {"episode.0.actions", "1,x"}, {"episode.1.sequence", "2,2"},
           {"episode.1.sequence", "2,2,2abc"}, {"recent_ratios", "0.5,zz"}}) {
    const std::string m = resume_error(key, value);
    EXPECT_NE(m.find("'" + key + "'"), std::string::npos) << key << " = " << value << ": " << m;
    EXPECT_NE(m.find(path), std::string::npos) << m;
    EXPECT_EQ(m.find("stoi"), std::string::npos) << m;
    EXPECT_EQ(m.find("stoll"), std::string::npos) << m;
  }
  // An action the episode cannot take (out of range, or infeasible where it is replayed).
  EXPECT_NE(resume_error("episode.0.actions", "216").find("'episode.0.actions'"), std::string::npos);
  // A log line whose step is not a number: the file and line are named (a checkpoint with a log
  // checksum keeps the bytes it saw instead, whatever follows them).
  auto old_meta = original.metadata;
  for (const char* k : {"run_id", "checksum", "log_checksum", "log_bytes"}) old_meta.erase(k);
  nn::save_safetensors(path, tensors, old_meta);
  { std::ofstream(o.out_dir + "/log.csv", std::ios::app) << "12x,1,1\n"; }
  TrainOptions more = o;
  more.resume = true;
  more.steps = 800;
  try {
    train(more, quiet);
    FAIL() << "a malformed log line was accepted";
  } catch (const std::runtime_error& e) {
    EXPECT_NE(std::string(e.what()).find("log.csv:3"), std::string::npos) << e.what();
  }
}

TEST(Training, TheMemoryEstimateRefusesWhatTheMachineCannotHold) {
  TrainOptions o = small_run(fresh_dir("memory"));
  const MemoryEstimate small = estimate_memory(o);
  EXPECT_GT(small.replay_bytes, 0);
  EXPECT_LT(small.total_bytes, int64_t{1} << 30);
  // The replay buffer as the trainer allocates it: 20,000 slots of two 6x6+3 observations etc.
  EXPECT_EQ(small.replay_bytes, 20000 * (2 * 39 * 4 + 2 * 4 * 8 + 8 + 4 + 1 + 4));
  o.replay_capacity = 100000000;  // ~10 GB per million slots of this bin
  o.bin = Bin{32, 32, 32};
  ASSERT_GT(machine_memory_bytes(), 0);
  ASSERT_GT(estimate_memory(o).total_bytes, machine_memory_bytes());
  std::ostringstream quiet;
  try {
    train(o, quiet);
    FAIL() << "a run needing more than the machine's memory was started";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find("memory estimate"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("replay"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(o.out_dir));  // refused before anything was made
}

}  // namespace

namespace {

int run_quietly(const std::string& command, std::string* output = nullptr) {
  const std::string out_file = ::testing::TempDir() + "/grevit_train_cli_output.txt";
  const int status = std::system((command + " > " + out_file + " 2>&1").c_str());
  if (output) {
    std::ifstream in(out_file);
    *output = std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  return WIFEXITED(status) ? WEXITSTATUS(status) : -1;
}

}  // namespace

TEST(Training, TheCliTrainsThePapersTacByDefaultAndTheDeviationsAreFlags) {
  const std::string exe = std::string(GREVIT_BINARY_DIR) + "/examples/grevit";
  if (!fs::exists(exe)) GTEST_SKIP() << "grevit CLI not built";
  const std::string small = " train --bin 6,6,6 --steps 64 --envs 4 --warmup 32 --log-every 32 --checkpoint-every 64"
                            " --validate-every 64 --validation-sequences 2 --features 8 --heads 2 --layers 1 --mlp 8"
                            " --actor-features 4 --threads 1 --out ";
  const std::string paper = fresh_dir("cli-defaults"), deviations = fresh_dir("cli-flags");
  ASSERT_EQ(run_quietly(exe + small + paper), 0);
  ASSERT_EQ(run_quietly(exe + small + deviations + " --twin-critics --no-entropy-in-target --extraction 0"), 0);
  const auto m = nn::load_safetensors(paper + "/checkpoint.safetensors").metadata;
  EXPECT_EQ(m.at("entropy_in_target"), "1");                 // V(s') of eq. (4)
  EXPECT_EQ(m.at("twin_critics"), "0");                      // one critic and its target
  EXPECT_EQ(std::stod(m.at("augment.extraction_probability")), 0.5);
  EXPECT_EQ(m.at("critic.sigmoid_output"), "1");             // Q in (0, 1)
  EXPECT_EQ(m.at("actor.sigmoid_output"), "0");              // logits
  EXPECT_EQ(m.at("critic.height_scale"), "6");               // heights in units of the training Z
  EXPECT_EQ(m.at("actor.height_scale"), "6");
  const auto d = nn::load_safetensors(deviations + "/checkpoint.safetensors").metadata;
  EXPECT_EQ(d.at("entropy_in_target"), "0");
  EXPECT_EQ(d.at("twin_critics"), "1");
  EXPECT_EQ(std::stod(d.at("augment.extraction_probability")), 0.0);
  // The model file carries the height scale, so eval reads heights as training did.
  EXPECT_EQ(nn::load_safetensors(paper + "/model.safetensors").metadata.at("critic.height_scale"), "6");
  // Twin critics do not apply to rollout targets: refused by name, as a usage error.
  std::string out;
  EXPECT_EQ(run_quietly(exe + small + fresh_dir("cli-twin-rollout") + " --targets rollout --twin-critics", &out), 2);
  EXPECT_NE(out.find("--twin-critics"), std::string::npos) << out;
  // An unknown rollout policy is refused with the heuristics and the critic's own rollouts named;
  // the critic's own rollouts run.
  EXPECT_NE(run_quietly(exe + small + fresh_dir("cli-bad-rollout") + " --targets rollout --rollout-policy ems", &out), 0);
  EXPECT_NE(out.find("rollout policy 'ems'"), std::string::npos) << out;
  EXPECT_NE(out.find("critic"), std::string::npos) << out;
  const std::string critic_rollouts = fresh_dir("cli-critic-rollout");
  ASSERT_EQ(run_quietly(exe + small + critic_rollouts +
                            " --targets rollout --rollout-policy critic --rollout-futures 1 --rollout-top-actions 2",
                        &out),
            0)
      << out;
  EXPECT_EQ(nn::load_safetensors(critic_rollouts + "/checkpoint.safetensors").metadata.at("rollout_policy"), "critic");
}

namespace {

std::string file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}
void put_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary | std::ios::trunc) << bytes;
}
// The message train() throws ("" when it returns).
std::string train_error(const TrainOptions& o) {
  std::ostringstream quiet;
  try {
    train(o, quiet);
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  return "";
}

}  // namespace

TEST(Training, AResumeWithoutItsCheckpointIsAnErrorThatLeavesTheFolderAlone) {
  // It used to start a new run: the replay deleted, the models and the log overwritten.
  TrainOptions o = small_run(fresh_dir("resume_missing"));
  o.steps = 400;
  o.resume = true;
  fs::create_directories(o.out_dir);
  for (const char* name : {"replay-400.bin", "log.csv", "model.safetensors"}) put_bytes(o.out_dir + "/" + name, name);
  const std::string m = train_error(o);
  EXPECT_NE(m.find(o.out_dir + "/checkpoint.safetensors: no such checkpoint"), std::string::npos) << m;
  for (const char* name : {"replay-400.bin", "log.csv", "model.safetensors"})
    EXPECT_EQ(file_bytes(o.out_dir + "/" + name), name);
}

TEST(Training, ADamagedOrForeignCheckpointReplayOrLogIsRefusedByName) {
  TrainOptions a = small_run(fresh_dir("identity_a")), b = small_run(fresh_dir("identity_b"));
  a.steps = b.steps = 400;
  b.seed = 4;  // another run with the same settings otherwise: its files have the same names
  std::ostringstream quiet;
  train(a, quiet);
  train(b, quiet);
  TrainOptions more = a;
  more.resume = true;
  more.steps = 800;
  const std::string ckpt = a.out_dir + "/checkpoint.safetensors", replay = a.out_dir + "/replay-400.bin",
                    log = a.out_dir + "/log.csv";
  const std::string good_ckpt = file_bytes(ckpt), good_replay = file_bytes(replay), good_log = file_bytes(log);
  auto flipped = [](std::string bytes, size_t from_end) {
    bytes[bytes.size() - from_end] ^= 0x10;
    return bytes;
  };
  auto refused = [&](const std::string& file, const std::string& bytes, const std::string& expected) {
    put_bytes(file, bytes);
    const std::string m = train_error(more);
    EXPECT_NE(m.find(file + ": "), std::string::npos) << m;
    EXPECT_NE(m.find(expected), std::string::npos) << m;
    put_bytes(ckpt, good_ckpt);
    put_bytes(replay, good_replay);
    put_bytes(log, good_log);
  };
  refused(ckpt, flipped(good_ckpt, 100), "damaged checkpoint: its checksum");  // a weight
  refused(replay, flipped(good_replay, 1000), "not the replay file this checkpoint wrote");
  refused(replay, file_bytes(b.out_dir + "/replay-400.bin"), "not the replay file this checkpoint wrote");
  refused(log, file_bytes(b.out_dir + "/log.csv"), "not the log this checkpoint was written with");
  refused(log, good_log.substr(0, good_log.size() - 5), "not the log this checkpoint was written with");
  // A FIFO in place of the replay: refused before it is opened (the open blocked, SIGTERM only
  // set the stop flag).
  fs::remove(replay);
  ASSERT_EQ(::mkfifo(replay.c_str(), 0600), 0);
  const std::string m = train_error(more);
  EXPECT_NE(m.find(replay + ": not a regular file"), std::string::npos) << m;
  fs::remove(replay);
  put_bytes(replay, good_replay);
  // Rows written after the checkpoint (here a line cut short by a kill) go; the run resumes.
  { std::ofstream(log, std::ios::app) << "720,3"; }
  EXPECT_EQ(train_error(more), "");
  EXPECT_EQ(lines(log).size(), 3u);  // the header and the rows of steps 400 and 800
}

TEST(Training, ACheckpointWithoutRunIdentityStillResumes) {
  // Checkpoints written before the identity and checksums existed (models/*-run/) have none of
  // their fields, and resume with their replay and log unchecked.
  for (const char* shipped : {"tac-run", "rollout-gre-run", "rollout-bins-run"}) {
    const auto f = nn::load_safetensors(std::string(GREVIT_SOURCE_DIR) + "/models/" + shipped + "/checkpoint.safetensors");
    for (const char* key : {"run_id", "checksum", "replay_checksum", "log_checksum", "log_bytes"})
      EXPECT_EQ(f.metadata.count(key), 0u) << shipped << " " << key;
  }
  TrainOptions o = small_run(fresh_dir("old_checkpoint"));
  o.steps = 400;
  std::ostringstream quiet;
  train(o, quiet);
  const std::string path = o.out_dir + "/checkpoint.safetensors";
  auto f = nn::load_safetensors(path);
  for (const char* key : {"run_id", "checksum", "replay_checksum", "log_checksum", "log_bytes"}) f.metadata.erase(key);
  nn::save_safetensors(path, nn::NamedTensors(f.tensors.begin(), f.tensors.end()), f.metadata);
  TrainOptions more = o;
  more.resume = true;
  more.steps = 800;
  std::ostringstream progress;
  train(more, progress);
  EXPECT_NE(progress.str().find("has no run identity"), std::string::npos) << progress.str();
  EXPECT_EQ(nn::load_safetensors(path).metadata.count("run_id"), 1u);  // its checkpoints have one from now on
  // One of the two fields alone is damage, not age.
  auto g = nn::load_safetensors(path);
  g.metadata.erase("checksum");
  nn::save_safetensors(path, nn::NamedTensors(g.tensors.begin(), g.tensors.end()), g.metadata);
  more.steps = 1200;
  EXPECT_NE(train_error(more).find("damaged checkpoint: it has a run identity but no checksum"), std::string::npos);
}
