// CartPole (the pole-balancing task of Barto, Sutton & Anderson, 1983, with the dynamics and
// limits of Gym's CartPole-v1: episodes end when the pole leans past 12 degrees, the cart leaves
// +-2.4, or after 500 steps) learned by advantage actor-critic over a batch of environments run
// in lock step. The actor's loss is rl::tsallis_actor_loss, so the policy is regularised by the
// Tsallis entropy; n-step returns come from rl::td_targets and actions from rl::sample_actions.
// The program fails (exit 1) unless, at the end of its step budget, the mean return of the last
// kWindow episodes reaches kBar.
//   cartpole [--seed N] [--threads N]
#include <omp.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <numbers>
#include <numeric>
#include <vector>

#include <grevit/nn/all.h>
#include <grevit/rl/tsallis.h>

namespace ag = grevit::autograd;
namespace nn = grevit::nn;
namespace rl = grevit::rl;
namespace T = grevit::tensor;

namespace {

constexpr int kMaxEpisodeSteps = 500;
constexpr int64_t kEnvs = 16, kRollout = 8;  // an update every kRollout steps of every env
constexpr int64_t kStepBudget = 300000;      // environment steps, all envs together
constexpr size_t kWindow = 20;
constexpr double kBar = 400.0;
constexpr float kGamma = 0.99f, kAlpha = 0.01f, kEntropicIndex = 1.5f;

class CartPole {
 public:
  static constexpr int kObservation = 4, kActions = 2;

  void reset(T::Rng& rng) {
    for (double& s : state_) s = 0.1 * rng.uniform() - 0.05;
    steps_ = 0;
  }
  // Pushes the cart left (action 0) or right (1) for one 0.02 s Euler step; true when the
  // episode is over. Every step survived earns a reward of 1.
  bool step(int64_t action) {
    constexpr double gravity = 9.8, cart_mass = 1.0, pole_mass = 0.1, half_length = 0.5, force_magnitude = 10.0,
                     tau = 0.02, total_mass = cart_mass + pole_mass, pole_moment = pole_mass * half_length;
    auto& [x, x_dot, theta, theta_dot] = state_;
    const double force = action == 1 ? force_magnitude : -force_magnitude;
    const double cos_theta = std::cos(theta), sin_theta = std::sin(theta);
    const double temp = (force + pole_moment * theta_dot * theta_dot * sin_theta) / total_mass;
    const double theta_acc = (gravity * sin_theta - cos_theta * temp) /
                             (half_length * (4.0 / 3.0 - pole_mass * cos_theta * cos_theta / total_mass));
    const double x_acc = temp - pole_moment * theta_acc * cos_theta / total_mass;
    x += tau * x_dot;
    x_dot += tau * x_acc;
    theta += tau * theta_dot;
    theta_dot += tau * theta_acc;
    ++steps_;
    // Reaching the step limit ends an episode as a fall does (the usual simplification: the
    // critic is not told that the state after a time-out still had value).
    constexpr double theta_limit = 12.0 * std::numbers::pi / 180.0, x_limit = 2.4;
    return std::abs(x) > x_limit || std::abs(theta) > theta_limit || steps_ >= kMaxEpisodeSteps;
  }
  // The state scaled to about [-1, 1] (by the limits, and by rough bounds on the velocities).
  void observe(float* out) const {
    constexpr double scale[kObservation] = {2.4, 3.0, 0.21, 3.0};
    for (int i = 0; i < kObservation; ++i) out[i] = static_cast<float>(state_[i] / scale[i]);
  }

 private:
  double state_[kObservation] = {};
  int steps_ = 0;
};

}  // namespace

int main(int argc, char** argv) {
  int threads = 1;
  uint64_t seed = 11;
  for (int i = 1; i < argc; i += 2) {  // every option takes a value
    const bool is_threads = std::strcmp(argv[i], "--threads") == 0, is_seed = std::strcmp(argv[i], "--seed") == 0;
    char* end = nullptr;
    const long long v = i + 1 < argc ? std::strtoll(argv[i + 1], &end, 10) : -1;
    const bool valid = end != nullptr && end != argv[i + 1] && *end == '\0' && v >= (is_threads ? 1 : 0) &&
                       v <= (is_threads ? 256 : 1LL << 62);
    if ((!is_threads && !is_seed) || !valid) {
      std::fprintf(stderr, "cartpole: bad argument '%s'%s%s (usage: cartpole [--seed N >= 0] [--threads 1..256])\n",
                   argv[i], i + 1 < argc ? " " : "", i + 1 < argc ? argv[i + 1] : "");
      return 2;
    }
    if (is_threads)
      threads = static_cast<int>(v);
    else
      seed = static_cast<uint64_t>(v);
  }
  omp_set_num_threads(threads);

  T::Rng rng(seed);
  nn::MLP actor({CartPole::kObservation, 64, CartPole::kActions}, nn::Activation::Tanh, rng);
  nn::MLP critic({CartPole::kObservation, 64, 1}, nn::Activation::Tanh, rng);
  std::vector<ag::Variable> parameters = actor.parameters();
  for (const ag::Variable& p : critic.parameters()) parameters.push_back(p);
  nn::Adam optimiser(parameters, {.lr = 3e-3f});

  std::vector<CartPole> envs(kEnvs);
  for (CartPole& env : envs) env.reset(rng);
  std::vector<double> episode_return(kEnvs, 0.0);
  std::deque<double> recent;  // the returns of the last kWindow finished episodes
  int64_t episodes = 0, env_steps = 0;
  double recent_mean = 0.0;

  T::Tensor observation = T::Tensor::empty({kEnvs, CartPole::kObservation});
  for (int64_t e = 0; e < kEnvs; ++e) envs[e].observe(observation.data() + e * CartPole::kObservation);

  for (int64_t update = 1; env_steps < kStepBudget; ++update) {
    std::vector<T::Tensor> observations, rewards, dones;
    std::vector<int64_t> actions;
    for (int64_t t = 0; t < kRollout; ++t) {
      std::vector<int64_t> chosen;
      {
        ag::NoGradGuard no_grad;
        chosen = rl::sample_actions(T::softmax(actor.forward(ag::Variable(observation)).value()), rng);
      }
      T::Tensor reward = T::Tensor::ones({kEnvs}), done = T::Tensor::zeros({kEnvs});
      T::Tensor next = T::Tensor::empty({kEnvs, CartPole::kObservation});
      for (int64_t e = 0; e < kEnvs; ++e) {
        episode_return[e] += 1.0;
        if (envs[e].step(chosen[e])) {
          done.data()[e] = 1.0f;
          recent.push_back(episode_return[e]);
          if (recent.size() > kWindow) recent.pop_front();
          episode_return[e] = 0.0;
          ++episodes;
          envs[e].reset(rng);
        }
        envs[e].observe(next.data() + e * CartPole::kObservation);
      }
      observations.push_back(observation);
      actions.insert(actions.end(), chosen.begin(), chosen.end());
      rewards.push_back(reward);
      dones.push_back(done);
      observation = next;
      env_steps += kEnvs;
    }
    if (!recent.empty()) recent_mean = std::accumulate(recent.begin(), recent.end(), 0.0) / recent.size();

    // n-step returns, bootstrapped from the critic's value of the state after the rollout.
    std::vector<T::Tensor> returns(kRollout);
    {
      ag::NoGradGuard no_grad;
      T::Tensor next_return = critic.forward(ag::Variable(observation)).value().reshape({kEnvs});
      for (int64_t t = kRollout - 1; t >= 0; --t)
        next_return = returns[t] = rl::td_targets(rewards[t], dones[t], next_return, kGamma);
    }
    const ag::Variable batch(T::concat(observations, 0));  // [kRollout * kEnvs, 4], row t * kEnvs + e
    const T::Tensor target = T::concat(returns, 0);

    ag::Variable values = ag::reshape(critic.forward(batch), {kRollout * kEnvs});
    ag::Variable logits = actor.forward(batch);
    // The actor loss takes a value per action. Giving only the action taken a value, its
    // advantage divided by its (constant) probability, makes the loss's gradient the policy
    // gradient -A grad log pi(a), with the Tsallis entropy bonus added.
    const T::Tensor probs = T::softmax(logits.value());
    const T::Tensor advantage = target - values.value();
    T::Tensor action_values = T::Tensor::zeros({kRollout * kEnvs, CartPole::kActions});
    float* q = action_values.data();
    for (int64_t b = 0; b < kRollout * kEnvs; ++b) {
      const int64_t entry = b * CartPole::kActions + actions[b];
      q[entry] = advantage.data()[b] / probs.data()[entry];
    }
    ag::Variable loss = rl::tsallis_actor_loss(logits, action_values, T::Tensor(), kAlpha, kEntropicIndex) +
                        0.5f * nn::mse_loss(values, ag::Variable(target));
    optimiser.zero_grad();
    loss.backward();
    nn::clip_grad_norm(parameters, 1.0f);
    optimiser.step();

    if (update % 250 == 0)
      std::printf("steps %6lld  episodes %5lld  mean return of the last %zu %.1f\n",
                  static_cast<long long>(env_steps), static_cast<long long>(episodes), recent.size(), recent_mean);
  }
  std::printf("after %lld steps and %lld episodes: mean return of the last %zu episodes %.1f (bar %.0f of %d)\n",
              static_cast<long long>(env_steps), static_cast<long long>(episodes), recent.size(), recent_mean, kBar,
              kMaxEpisodeSteps);
  return recent.size() == kWindow && recent_mean >= kBar ? 0 : 1;
}
