// grevit::rl — discrete Tsallis actor-critic (TAC) for any masked discrete-action problem.
//
// Notation: q > 0 is the entropic index, alpha >= 0 the temperature, pi a policy over A actions
// of which a 0/1 mask marks the feasible ones (mask entry != 0: feasible, as tensor::softmax).
//   ln_q(x)    = (x^(q-1) - 1) / (q - 1)            (log x at q = 1)
//   S_q(pi)    = sum_a (pi_a - pi_a^q) / (q - 1)  = -sum_a pi_a ln_q(pi_a)   (Shannon at q = 1)
//   J_pi       = mean_b sum_a pi_a (alpha ln_q(pi_a) - Q_a)           (actor, Q a constant)
//   V(s)       = sum_a pi_a (Q_a - alpha ln_q(pi_a))                  (exact over feasible a)
//   y          = r + gamma (1 - done) V(s')                           (critic target)
//
// Numerics. pi ln_q pi is evaluated as pi * expm1((q-1) ln pi) / (q-1), with ln pi taken from the
// log-softmax when the logits are known: this is the stable form of (pi^q - pi)/(q-1) (no
// cancellation for q near 1, no pi^q underflow issue). For |q - 1| < 1e-4 the log form is used
// (with its next series terms, so ln_q is continuous in q). Masked entries and entries
// with probability exactly 0 are skipped explicitly: they contribute exactly 0 to every sum and
// get gradient exactly 0, whatever their logit or Q value (even inf or NaN), so 0 * inf never
// happens. A mask argument may be left undefined (Tensor()): every action is then feasible.
#pragma once

#include <cstdint>
#include <vector>

#include "autograd/variable.h"
#include "tensor/random.h"
#include "tensor/tensor.h"

namespace grevit::rl {

// Below this |q - 1| the log form is used.
inline constexpr float kLogFormThreshold = 1e-4f;

// ln_q(x) for x >= 0. ln_q(0) = -1/(q-1) for q > 1 and -inf for q <= 1; NaN for x < 0.
float ln_q(float x, float q);
double ln_q(double x, double q);
// x ln_q(x) = (x^q - x)/(q-1): exactly 0 at x = 0 for every q > 0.
float x_ln_q_x(float x, float q);
double x_ln_q_x(double x, double q);

// ---- Actor.
struct ActorLoss {
  autograd::Variable loss;  // scalar J_pi (differentiable w.r.t. the logits)
  float mean_entropy = 0;   // mean over rows of S_q(pi), for logging
  tensor::Tensor probs;     // pi [B, A], masked entries exactly 0 (a constant)
};

// J = mean_b sum_a pi_a (alpha ln_q(pi_a) - Q_a), pi = masked softmax(logits), as ONE autograd op.
// logits, q_values, mask: [B, A]. q_values is a constant (no gradient). Backward, closed form:
//   dJ/dz_b = pi_b (h_b - hbar) / B,  h_a = alpha q ln_q(pi_a) - Q_a,  hbar = sum_a pi_a h_a,
// exactly 0 where masked. Throws std::invalid_argument naming the row if a mask row is empty,
// and ShapeError on shape mismatch. Requires q > 0, alpha >= 0.
ActorLoss tsallis_actor_loss_full(const autograd::Variable& logits, const tensor::Tensor& q_values,
                                  const tensor::Tensor& mask, float alpha, float q);
autograd::Variable tsallis_actor_loss(const autograd::Variable& logits, const tensor::Tensor& q_values,
                                      const tensor::Tensor& mask, float alpha, float q);

// ---- Values and entropies (constants; rows of probs sum to 1 over the feasible actions).
// V_b = sum_a pi_a (Q_a - alpha ln_q(pi_a)) over feasible a with pi_a > 0 -> [B].
// A row with no feasible action (a terminal s') gives 0.
tensor::Tensor tsallis_state_value(const tensor::Tensor& probs, const tensor::Tensor& q_values,
                                   const tensor::Tensor& mask, float alpha, float q);
// S_q per row -> [B] (Shannon entropy at q = 1); 0 for an empty row.
tensor::Tensor tsallis_entropy(const tensor::Tensor& probs, const tensor::Tensor& mask, float q);

// argmax_pi pi.Q + alpha S_q(pi) over the feasible simplex, per row -> [B, A]. From the KKT
// conditions (derived in tsallis.cpp; REFERENCE §5's form is right):
//   pi_a = [(1 + (q-1)(Q_a - lambda)/alpha) / q]_+^(1/(q-1)),  lambda by bisection: sum pi = 1.
// q = 1: softmax(Q/alpha); q = 2: sparsemax(Q/(2 alpha)). Requires alpha > 0, q > 0.
// A row with no feasible action gives zeros.
tensor::Tensor tsallis_optimal_policy(const tensor::Tensor& q_values, const tensor::Tensor& mask, float alpha,
                                      float q);

// ---- Critic.
// 0.5 mean_b (Q(s_b, a_b) - y_b)^2 with Q(s_b, a_b) = q_all[b, actions[b]]; q_all [B, A],
// targets [B] (a constant). With huber_delta > 0 the Huber loss of the difference instead:
// 0.5 d^2 for |d| <= delta, delta (|d| - delta/2) beyond (same value and gradient inside).
autograd::Variable critic_loss(const autograd::Variable& q_all, const std::vector<int64_t>& actions,
                               const tensor::Tensor& targets, float huber_delta = 0.0f);

// y = r + gamma (1 - done) V(s'); rewards, dones (0/1), next_values of one shape. Where done != 0,
// y = r exactly (next_values is not read: a terminal V may be anything, even NaN).
tensor::Tensor td_targets(const tensor::Tensor& rewards, const tensor::Tensor& dones,
                          const tensor::Tensor& next_values, float gamma);

// ---- Acting.
// One action per row of probs [B, A], drawn by inverse CDF with rng.uniform(); never an action of
// probability 0. Deterministic for a given Rng state.
std::vector<int64_t> sample_actions(const tensor::Tensor& probs, tensor::Rng& rng);
// Per row the feasible action with the largest score (the first on ties); -1 for an empty row.
std::vector<int64_t> greedy_actions(const tensor::Tensor& scores, const tensor::Tensor& mask);

}  // namespace grevit::rl
