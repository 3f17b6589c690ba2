// TD and Monte Carlo critic targets (training_targets.h): discrete TAC on replayed transitions.
//
// The actor acts (sampled from its distribution). A step waits in its episode until the episode
// ends, when its return-to-go becomes known; then the episode's steps enter the transition replay
// (rl/replay_buffer.h), each return beside its slot, since the agent's Monte Carlo targets and
// return blending need it. A learning step is GREViTAgent::update on a replay batch, each
// transition with a random augmentation (symmetry, and extraction when asked for).
#include <limits>
#include <stdexcept>

#include "bpp/agent/augmentation.h"
#include "bpp/agent/training_targets.h"
#include "rl/replay_buffer.h"
#include "rl/tsallis.h"

namespace grevit::bpp::agent {

namespace {

using tensor::Tensor;

// A step waiting for its episode to end (when its return becomes known) before entering the replay.
struct PendingStep {
  std::vector<float> obs, mask, next_obs, next_mask;
  int action = 0;
  float reward = 0;
  bool done = false;
};

class TdTargets final : public TrainingTargets {
 public:
  explicit TdTargets(const TrainOptions& o)
      : o_(o),
        replay_(o.replay_capacity, o.bin.cells() + 3, o.bin.num_actions()),
        returns_(static_cast<size_t>(o.replay_capacity), std::numeric_limits<float>::quiet_NaN()),
        pending_(static_cast<size_t>(o.envs)) {
    if (!o.episode_bins.empty())
      throw InputError("train: --episode-bins applies to rollout targets; TD and Monte Carlo targets learn the "
                       "smaller bins by extraction augmentation (--extraction P)");
  }

  void before_acting(const GREViTAgent&, const DecisionBatch&, tensor::Rng&) override {}

  std::vector<int64_t> behaviour(const GREViTAgent& agent, const DecisionBatch& d, tensor::Rng& rng) override {
    return rl::sample_actions(agent.policy(d.states, d.blocks, d.masks), rng);
  }

  void before_step(size_t env_index, const Environment& env, int action) override {
    PendingStep p;
    p.obs.resize(static_cast<size_t>(o_.bin.cells() + 3));
    p.next_obs.resize(p.obs.size());
    p.mask.assign(env.mask().begin(), env.mask().end());
    encode(env.state(), env.current_block(), p.obs.data());
    p.action = action;
    pending_[env_index].push_back(std::move(p));
  }

  void after_step(size_t env_index, const Environment& env, float reward) override {
    PendingStep& p = pending_[env_index].back();
    p.reward = reward;
    p.done = env.done();
    const Block next_block = env.step_index() < env.sequence().size() ? env.current_block() : Block{};
    encode(env.state(), next_block, p.next_obs.data());
    p.next_mask.assign(env.mask().begin(), env.mask().end());
  }

  // The episode's transitions enter the replay with their returns-to-go.
  void episode_ended(size_t env_index) override {
    std::vector<PendingStep>& pending = pending_[env_index];
    float to_go = 0.0f;
    std::vector<float> returns(pending.size());
    for (size_t i = pending.size(); i-- > 0;) {
      to_go += pending[i].reward;
      returns[i] = to_go;
    }
    for (size_t i = 0; i < pending.size(); ++i) {
      const PendingStep& p = pending[i];
      returns_[static_cast<size_t>(replay_.next_slot())] = returns[i];
      replay_.add(p.obs, p.mask, p.action, p.reward, p.next_obs, p.next_mask, p.done);
    }
    pending.clear();
  }

  int64_t stored() const override { return replay_.size(); }

  // One update on a replay batch (augmented).
  UpdateStats learn(GREViTAgent& agent, tensor::Rng& rng) override {
    const int64_t obs_size = replay_.obs_size();
    const auto slots = replay_.sample(o_.batch, rng);
    std::vector<float> obs(static_cast<size_t>(o_.batch * obs_size)), next(obs.size()),
        rewards(static_cast<size_t>(o_.batch)), dones(static_cast<size_t>(o_.batch));
    std::vector<int64_t> actions(static_cast<size_t>(o_.batch));
    replay_.copy_observations(slots, obs.data());
    replay_.copy_next_observations(slots, next.data());
    replay_.copy_actions(slots, actions.data());
    replay_.copy_rewards(slots, rewards.data());
    replay_.copy_dones(slots, dones.data());
    std::vector<Transition> batch(static_cast<size_t>(o_.batch));
    for (int b = 0; b < o_.batch; ++b) {
      Transition t;
      decode(obs.data() + b * obs_size, t.state, t.block);
      decode(next.data() + b * obs_size, t.next_state, t.next_block);
      t.action = static_cast<int>(actions[static_cast<size_t>(b)]);
      t.reward = rewards[static_cast<size_t>(b)];
      t.done = dones[static_cast<size_t>(b)] != 0.0f;
      t.return_to_go = returns_[static_cast<size_t>(slots[static_cast<size_t>(b)])];
      Transition a = augment(t, rng.next_u64(), o_.agent.num_orientations, o_.augment);
      // A symmetry keeps the future (and so the return); an extraction to a smaller bin does not.
      if (!(a.state.bin == t.state.bin)) a.return_to_go = std::numeric_limits<float>::quiet_NaN();
      batch[static_cast<size_t>(b)] = std::move(a);
    }
    return agent.update(batch);
  }

  void save_buffer(const std::string& path) const override { replay_.save(path); }
  void load_buffer(const std::string& path) override { replay_.load(path); }

  void add_checkpoint_tensors(nn::NamedTensors& tensors) const override {
    tensors.emplace_back("trainer.returns", Tensor::from_vector({static_cast<int64_t>(returns_.size())}, returns_));
  }

  void take_checkpoint_tensors(std::map<std::string, Tensor>& tensors, const std::string& origin) override {
    auto it = tensors.find("trainer.returns");
    if (it == tensors.end() || it->second.numel() != static_cast<int64_t>(returns_.size()))
      throw std::runtime_error(origin + ": checkpoint lacks the replay returns of this replay capacity");
    returns_ = it->second.to_vector();
    tensors.erase(it);
  }

  // None of its own: TD checkpoints were made before there was another kind, and stay valid.
  void add_fingerprint(std::map<std::string, std::string>&) const override {}

 private:
  // A replay observation: the heights, then the block's sides.
  static void encode(const State& s, const Block& b, float* out) {
    const int N = s.bin.cells();
    for (int i = 0; i < N; ++i) out[i] = s.h[static_cast<size_t>(i)];
    out[N] = static_cast<float>(b.x);
    out[N + 1] = static_cast<float>(b.y);
    out[N + 2] = static_cast<float>(b.z);
  }

  void decode(const float* in, State& s, Block& b) const {
    s = State(o_.bin);
    const int N = o_.bin.cells();
    for (int i = 0; i < N; ++i) s.h[static_cast<size_t>(i)] = static_cast<uint8_t>(in[i]);
    b = {static_cast<int>(in[N]), static_cast<int>(in[N + 1]), static_cast<int>(in[N + 2])};
  }

  TrainOptions o_;
  rl::ReplayBuffer replay_;
  std::vector<float> returns_;                    // return-to-go of each replay slot
  std::vector<std::vector<PendingStep>> pending_;  // per environment: its running episode's steps
};

}  // namespace

std::unique_ptr<TrainingTargets> make_td_targets(const TrainOptions& options) {
  return std::make_unique<TdTargets>(options);
}

}  // namespace grevit::bpp::agent
