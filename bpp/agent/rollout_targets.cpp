// Rollout critic targets (training_targets.h): approximate policy iteration.
//
// Before the environments act, every feasible action of each running state (or, with
// rollout_top_actions K, the critic's K highest-Q ones and rollout_random_actions others) is valued
// by rollouts of the base heuristic (rollout.h), or of the critic itself played greedily
// (rollout_policy "critic": all rollouts of a step in lockstep, one batched critic call per block),
// and the state enters the action-value buffer with its values (NaN for the actions not valued):
// nothing waits for the episode's end, so stepping records nothing. The behaviour is epsilon-greedy
// on the critic (the actor is not used), and a learning step regresses the critic on a batch of
// valued states (GREViTAgent::fit_action_values), each in a random symmetry of the bin. Extraction
// is refused: a crop changes the future the values were measured on. Smaller bins are learnt from
// whole episodes on them instead (TrainOptions::episode_bins): each played bin has its own value
// buffer, a batch draws uniformly over all of them, and the critic's passes go one bin at a time.
#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "bpp/agent/augmentation.h"
#include "bpp/agent/rollout.h"
#include "bpp/agent/training_targets.h"
#include "bpp/sequences.h"
#include "rl/tsallis.h"

namespace grevit::bpp::agent {

namespace {

using tensor::Tensor;

class RolloutTargets final : public TrainingTargets {
 public:
  explicit RolloutTargets(const TrainOptions& o) : o_(o) {
    if (!critic_rollouts()) (void)make_rollout_policy(o.rollout_policy);  // throws InputError listing names
    if (!(o.epsilon >= 0 && o.epsilon <= 1)) throw std::invalid_argument("train: epsilon must be in [0, 1]");
    if (o.augment.extraction_probability > 0)
      throw InputError("train: extraction augmentation does not apply to rollout targets (a crop changes the "
                       "future the rollout values were measured on); use --extraction 0");
    if (o.rollout_top_actions < 0 || o.rollout_random_actions < 0 ||
        (o.rollout_random_actions > 0 && o.rollout_top_actions == 0))
      throw InputError("train: --rollout-top-actions and --rollout-random-actions must be >= 0, and random "
                       "actions are drawn only beside a top K (--rollout-top-actions K > 0)");
    // One buffer per played bin, its share of the capacity that of its environments, so that
    // the samples of every bin stay about as old as each other.
    bins_ = played_bins(o);
    for (const Bin& bin : bins_) {
      int64_t slots = 0;
      for (int i = 0; i < o.envs; ++i) slots += slot_bin(o, static_cast<size_t>(i)) == bin ? 1 : 0;
      const int64_t capacity = (o.replay_capacity * slots + o.envs - 1) / o.envs;
      values_.push_back(std::make_unique<ActionValueBuffer>(std::max<int64_t>(capacity, 1), bin));
      symmetries_.push_back(symmetries_for(bin));
    }
  }

  // The action values of every running state enter the value buffer. States are valued in
  // parallel; each value depends on its episode alone, so the buffer's contents do not depend on
  // the thread count.
  void before_acting(const GREViTAgent& agent, const DecisionBatch& d, tensor::Rng& rng) override {
    const int n = static_cast<int>(d.envs.size());
    // The actions to value: every feasible one, or the critic's top K and R random others. The
    // critic's Q is kept for behaviour(), which acts on the same decisions.
    cached_q_.clear();
    std::vector<std::vector<uint8_t>> chosen;
    if (o_.rollout_top_actions > 0) {
      cached_q_ = q_rows(agent, d);
      for (int i = 0; i < n; ++i)
        chosen.push_back(chosen_actions(cached_q_[static_cast<size_t>(i)].data(), d.masks[static_cast<size_t>(i)],
                                        d.envs[static_cast<size_t>(i)]->num_actions(), rng));
    }
    // Sampled futures: i.i.d. Random blocks of each played bin from the same seeds, shared by the
    // step's environments of that bin; with an item distribution, its futures from the same seeds
    // (a perfect fill's depend on each episode's step).
    Futures futures(bins_.size());
    std::vector<uint64_t> future_seeds;
    for (int m = 0; m < o_.rollout_futures; ++m) {
      future_seeds.push_back(rng.next_u64());
      if (!o_.items)
        for (size_t k = 0; k < bins_.size(); ++k) futures[k].push_back(generate_random(bins_[k], future_seeds.back()));
    }
    const std::vector<std::vector<float>> values = critic_rollouts()
                                                       ? critic_action_values(agent, d, chosen, futures, future_seeds)
                                                       : heuristic_action_values(d, chosen, futures, future_seeds);
    for (int i = 0; i < n; ++i)
      values_[bin_index(d.envs[static_cast<size_t>(i)]->bin())]->add(
          *d.states[static_cast<size_t>(i)], d.blocks[static_cast<size_t>(i)], values[static_cast<size_t>(i)].data());
  }

  // Epsilon-greedy on the critic.
  std::vector<int64_t> behaviour(const GREViTAgent& agent, const DecisionBatch& d, tensor::Rng& rng) override {
    const std::vector<std::vector<float>> q = cached_q_.empty() ? q_rows(agent, d) : std::move(cached_q_);
    cached_q_.clear();
    std::vector<int64_t> actions;
    for (size_t i = 0; i < d.masks.size(); ++i) {
      const int A = d.envs[i]->num_actions();
      // The first feasible action of highest Q (rl::greedy_actions' choice).
      const int greedy = highest_q_actions(q[i].data(), d.masks[i], A, 1).front();
      actions.push_back(rng.uniform() < o_.epsilon ? random_feasible(d.masks[i], A, rng) : greedy);
    }
    return actions;
  }

  // The sample entered the value buffer when its state was valued (before_acting).
  void before_step(size_t, const Environment&, int) override {}
  void after_step(size_t, const Environment&, float) override {}
  void episode_ended(size_t) override {}

  int64_t stored() const override {
    int64_t n = 0;
    for (const auto& v : values_) n += v->size();
    return n;
  }

  // One critic regression step on a batch of valued states (a random symmetry each).
  UpdateStats learn(GREViTAgent& agent, tensor::Rng& rng) override {
    std::vector<State> states(static_cast<size_t>(o_.batch));
    std::vector<Block> blocks(static_cast<size_t>(o_.batch));
    std::vector<std::vector<float>> values(static_cast<size_t>(o_.batch));
    std::vector<float> raw;
    for (int b = 0; b < o_.batch; ++b) {
      State s;
      Block blk;
      // Uniform over all stored samples, whichever bin's buffer holds them.
      int64_t slot = static_cast<int64_t>(rng.below(static_cast<uint64_t>(stored())));
      size_t k = 0;
      while (slot >= values_[k]->size()) slot -= values_[k++]->size();
      const Bin& bin = bins_[k];
      const int A = bin.num_actions();
      raw.resize(static_cast<size_t>(A));
      values[static_cast<size_t>(b)].resize(static_cast<size_t>(A));
      values_[k]->get(slot, s, blk, raw.data());
      const std::vector<Symmetry>& syms = symmetries_[k];
      const Symmetry sym = o_.augment.symmetries ? syms[rng.below(syms.size())] : Symmetry::identity;
      states[static_cast<size_t>(b)] = transform_state(s, sym);
      blocks[static_cast<size_t>(b)] = blk;
      auto& v = values[static_cast<size_t>(b)];
      std::fill(v.begin(), v.end(), std::numeric_limits<float>::quiet_NaN());
      for (int a = 0; a < A; ++a)
        if (std::isfinite(raw[static_cast<size_t>(a)]))
          v[static_cast<size_t>(transform_action(bin, blk, a, sym, o_.agent.num_orientations))] =
              raw[static_cast<size_t>(a)];
    }
    std::vector<const State*> sp;
    std::vector<const float*> vp;
    for (int b = 0; b < o_.batch; ++b) {
      sp.push_back(&states[static_cast<size_t>(b)]);
      vp.push_back(values[static_cast<size_t>(b)].data());
    }
    return agent.fit_action_values(sp, blocks, vp);
  }

  void save_buffer(const std::string& path) const override {
    std::vector<const ActionValueBuffer*> all;
    for (const auto& v : values_) all.push_back(v.get());
    save_action_value_buffers(path, all);
  }
  void load_buffer(const std::string& path) override {
    std::vector<ActionValueBuffer*> all;
    for (const auto& v : values_) all.push_back(v.get());
    load_action_value_buffers(path, all);
  }

  // Rollout checkpoints have always held the TD kind's "trainer.returns" as one NaN (the trainer
  // once kept a one-slot transition replay in this mode too): written so that their layout stays
  // the same, and accepted but not needed on resume.
  void add_checkpoint_tensors(nn::NamedTensors& tensors) const override {
    tensors.emplace_back("trainer.returns", Tensor::from_vector({1}, {std::numeric_limits<float>::quiet_NaN()}));
  }
  void take_checkpoint_tensors(std::map<std::string, Tensor>& tensors, const std::string&) override {
    tensors.erase("trainer.returns");
  }

  void add_fingerprint(std::map<std::string, std::string>& m) const override {
    m["rollout_policy"] = o_.rollout_policy;
    m["epsilon"] = std::to_string(o_.epsilon);
    m["rollout_futures"] = std::to_string(o_.rollout_futures);
    if (o_.rollout_top_actions > 0) {  // absent otherwise: runs from before these settings resume
      m["rollout_top_actions"] = std::to_string(o_.rollout_top_actions);
      m["rollout_random_actions"] = std::to_string(o_.rollout_random_actions);
    }
  }

 private:
  // --rollout-policy critic: the critic's own greedy rollouts (critic_rollout_volumes) instead of
  // a heuristic's.
  bool critic_rollouts() const { return o_.rollout_policy == kCriticRolloutPolicy; }

  using Futures = std::vector<std::vector<std::vector<Block>>>;  // [bin][future]: the step's sampled blocks

  // The futures one decision's actions are averaged over: the step's sampled ones (its bin's, or
  // with an item distribution its own from the same seeds, kept in `own`), or, with no sampled
  // futures, the episode's own remaining blocks.
  std::vector<std::pair<const Block*, size_t>> futures_of(const Environment& env, const Futures& futures,
                                                          const std::vector<uint64_t>& future_seeds,
                                                          std::vector<std::vector<Block>>& own) const {
    std::vector<std::pair<const Block*, size_t>> over;
    if (o_.items)
      for (uint64_t s : future_seeds) own.push_back(o_.items->future(env.bin(), s, env.step_index() + 1));
    for (const auto& f : o_.items ? own : futures[bin_index(env.bin())]) over.emplace_back(f.data(), f.size());
    if (o_.rollout_futures == 0) {
      const auto& seq = env.sequence();
      const size_t next = env.step_index() + 1;
      over.emplace_back(seq.data() + next, seq.size() - next);
    }
    return over;
  }

  // The values of the chosen actions (every feasible one without a top K) of every decision,
  // NaN elsewhere, by the base heuristic's rollouts: the decisions in parallel, each value
  // depending on its episode alone.
  std::vector<std::vector<float>> heuristic_action_values(const DecisionBatch& d,
                                                          const std::vector<std::vector<uint8_t>>& chosen,
                                                          const Futures& futures,
                                                          const std::vector<uint64_t>& future_seeds) const {
    const int n = static_cast<int>(d.envs.size());
    std::vector<std::vector<float>> values(static_cast<size_t>(n));
#pragma omp parallel for schedule(dynamic, 1)
    for (int i = 0; i < n; ++i) {
      const Environment& env = *d.envs[static_cast<size_t>(i)];
      const int A = env.num_actions();
      auto policy = make_rollout_policy(o_.rollout_policy);
      std::vector<std::vector<Block>> own;
      const auto over = futures_of(env, futures, future_seeds, own);
      values[static_cast<size_t>(i)].assign(static_cast<size_t>(A), 0.0f);
      float* out = values[static_cast<size_t>(i)].data();
      std::vector<float> one(static_cast<size_t>(A));
      for (const auto& [blocks, count] : over) {
        rollout_action_values(*policy, env.state(), env.current_block(),
                              chosen.empty() ? env.mask().data() : chosen[static_cast<size_t>(i)].data(), blocks, count,
                              o_.agent.num_orientations, one.data());
        for (int a = 0; a < A; ++a) out[a] += one[static_cast<size_t>(a)] / static_cast<float>(over.size());
      }
    }
    return values;
  }

  // The same by the critic's own greedy rollouts: every rollout of one bin in lockstep
  // (critic_rollout_volumes), the futures those of the heuristic path.
  std::vector<std::vector<float>> critic_action_values(const GREViTAgent& agent, const DecisionBatch& d,
                                                       const std::vector<std::vector<uint8_t>>& chosen,
                                                       const Futures& futures,
                                                       const std::vector<uint64_t>& future_seeds) const {
    const size_t n = d.envs.size();
    std::vector<std::vector<std::vector<Block>>> own(n);  // [env][future]: with an item distribution
    std::vector<std::vector<std::pair<const Block*, size_t>>> over(n);
    for (size_t i = 0; i < n; ++i) over[i] = futures_of(*d.envs[i], futures, future_seeds, own[i]);
    std::vector<std::vector<float>> values(n);
    for (const Bin& bin : bins_) {
      struct Job {
        size_t env;
        int action;
      };
      std::vector<Job> jobs;
      std::vector<State> starts;
      std::vector<std::pair<const Block*, size_t>> job_futures;
      for (size_t i = 0; i < n; ++i) {
        const Environment& env = *d.envs[i];
        if (!(env.bin() == bin)) continue;
        const int A = env.num_actions();
        values[i].assign(static_cast<size_t>(A), std::numeric_limits<float>::quiet_NaN());
        const uint8_t* valued = chosen.empty() ? env.mask().data() : chosen[i].data();
        for (int a = 0; a < A; ++a) {
          if (!valued[a]) continue;
          values[i][static_cast<size_t>(a)] = 0.0f;
          State after = env.state();
          const Action act = decode_action(bin, a);
          apply_placement(after, oriented(env.current_block(), act.o), act.x, act.y);
          for (const auto& f : over[i]) {
            jobs.push_back({i, a});
            starts.push_back(after);
            job_futures.push_back(f);
          }
        }
      }
      const std::vector<long> volumes =
          critic_rollout_volumes(agent, std::move(starts), job_futures, o_.agent.num_orientations);
      const double volume = bin.volume();
      for (size_t j = 0; j < jobs.size(); ++j) {
        const Job& job = jobs[j];
        const long v = d.envs[job.env]->current_block().volume() + volumes[j];
        values[job.env][static_cast<size_t>(job.action)] +=
            static_cast<float>(static_cast<double>(v) / volume) / static_cast<float>(over[job.env].size());
      }
    }
    return values;
  }

  // A mask of the actions to value: the K highest-Q feasible actions of `q`, and R of the other
  // feasible ones drawn uniformly without replacement (R draws from rng, in order).
  std::vector<uint8_t> chosen_actions(const float* q, const uint8_t* mask, int A, tensor::Rng& rng) const {
    std::vector<uint8_t> out(static_cast<size_t>(A), 0);
    for (int a : highest_q_actions(q, mask, A, o_.rollout_top_actions)) out[static_cast<size_t>(a)] = 1;
    std::vector<int> rest;
    for (int a = 0; a < A; ++a)
      if (mask[a] && !out[static_cast<size_t>(a)]) rest.push_back(a);
    for (int r = 0; r < o_.rollout_random_actions && !rest.empty(); ++r) {
      const size_t k = rng.below(rest.size());
      out[static_cast<size_t>(rest[k])] = 1;
      rest[k] = rest.back();
      rest.pop_back();
    }
    return out;
  }

  size_t bin_index(const Bin& bin) const {
    return static_cast<size_t>(std::find(bins_.begin(), bins_.end(), bin) - bins_.begin());
  }

  // The critic's Q of every decision, one row of 6*X*Y per environment: one batched pass per
  // played bin (the network batches states of one bin).
  std::vector<std::vector<float>> q_rows(const GREViTAgent& agent, const DecisionBatch& d) const {
    std::vector<std::vector<float>> rows(d.envs.size());
    for (const Bin& bin : bins_) {
      std::vector<size_t> members;
      DecisionBatch g;
      for (size_t i = 0; i < d.envs.size(); ++i)
        if (d.envs[i]->bin() == bin) {
          members.push_back(i);
          g.states.push_back(d.states[i]);
          g.blocks.push_back(d.blocks[i]);
          g.masks.push_back(d.masks[i]);
        }
      if (members.empty()) continue;
      const Tensor q = agent.q_values(g.states, g.blocks, g.masks);
      const size_t A = static_cast<size_t>(bin.num_actions());
      for (size_t m = 0; m < members.size(); ++m) rows[members[m]].assign(q.data() + m * A, q.data() + (m + 1) * A);
    }
    return rows;
  }

  TrainOptions o_;
  std::vector<Bin> bins_;                                  // the played bins, in order
  std::vector<std::unique_ptr<ActionValueBuffer>> values_;  // one per played bin
  std::vector<std::vector<Symmetry>> symmetries_;           // each played bin's (augmentation)
  std::vector<std::vector<float>> cached_q_;  // the critic's Q of the step's decisions (top-K valuation only)
};

}  // namespace

std::unique_ptr<TrainingTargets> make_rollout_targets(const TrainOptions& options) {
  return std::make_unique<RolloutTargets>(options);
}

}  // namespace grevit::bpp::agent
