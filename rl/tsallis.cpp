#include "rl/tsallis.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>
#include <string>

#include "autograd/functions.h"
#include "tensor/parallel.h"
#include "tensor/ops.h"

namespace grevit::rl {

using autograd::Variable;
using tensor::Shape;
using tensor::ShapeError;
using tensor::Tensor;

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();
// Below this many elements a kernel runs on one thread (thread start-up would dominate).
constexpr int64_t kParallelGrain = int64_t{1} << 17;  // as tensor/ops.cpp's

bool log_form(double q) { return std::fabs(q - 1.0) < static_cast<double>(kLogFormThreshold); }

// ln_q(x) from L = ln x (finite): (e^((q-1) L) - 1)/(q-1) through expm1, which has no
// cancellation. For |q - 1| < kLogFormThreshold the log form, with the series' next two terms
// (L + e L^2/2 + e^2 L^3/6), so ln_q stays continuous in q across the switch.
double ln_q_from_log(double L, double q) {
  const double e = q - 1.0;
  if (log_form(q)) return L * (1.0 + e * L * (0.5 + e * L / 6.0));
  return std::expm1(e * L) / e;
}

void check_q(float q, const char* op) {
  if (!(q > 0.0f)) throw std::invalid_argument(std::string(op) + ": the entropic index q must be > 0, got " +
                                               std::to_string(q));
}

// Checks that t is [B, A] when (B, A) are known, or 2-D when B < 0, and returns its shape.
void check_2d(const Tensor& t, const char* op, const char* name, int64_t B, int64_t A) {
  if (!t.defined()) throw std::invalid_argument(std::string(op) + ": " + name + " is undefined");
  if (t.ndim() != 2 || (B >= 0 && (t.dim(0) != B || t.dim(1) != A)))
    throw ShapeError(std::string(op) + ": " + name + " must be [B, A]" +
                     (B >= 0 ? " = [" + std::to_string(B) + ", " + std::to_string(A) + "]" : std::string()) +
                     ", got " + tensor::shape_string(t.shape()));
}

void check_mask(const Tensor& mask, const char* op, int64_t B, int64_t A) {
  if (mask.defined()) check_2d(mask, op, "mask", B, A);
}

inline bool feasible(const float* m, int64_t a) { return m == nullptr || m[a] != 0.0f; }

}  // namespace

// ---------------------------------------------------------------------------------------------
double ln_q(double x, double q) {
  if (std::isnan(x) || x < 0.0) return std::numeric_limits<double>::quiet_NaN();
  if (x == 0.0) return q > 1.0 ? -1.0 / (q - 1.0) : -kInf;
  if (q == 1.0) return std::log(x);
  return ln_q_from_log(std::log(x), q);
}
float ln_q(float x, float q) { return static_cast<float>(ln_q(static_cast<double>(x), static_cast<double>(q))); }

double x_ln_q_x(double x, double q) {
  if (x == 0.0) return 0.0;
  return x * ln_q(x, q);
}
float x_ln_q_x(float x, float q) {
  return static_cast<float>(x_ln_q_x(static_cast<double>(x), static_cast<double>(q)));
}

// ---------------------------------------------------------------------------------------------
// Actor loss. Per row, with L_a = ln pi_a = z_a - logsumexp(z over feasible):
//   J_row = sum_a [alpha pi_a ln_q(pi_a) - pi_a Q_a]
// d/dpi [pi ln_q pi] = d/dpi [(pi^q - pi)/(q-1)] = (q pi^(q-1) - 1)/(q-1) = q ln_q(pi) + 1, so
//   dJ_row/dpi_a = alpha (q ln_q(pi_a) + 1) - Q_a = h_a + alpha.
// Softmax Jacobian: dpi_a/dz_b = pi_a (delta_ab - pi_b), hence
//   dJ_row/dz_b = pi_b (g_b - sum_a pi_a g_a) with g = h + alpha; the constant alpha cancels
//   (sum pi = 1), leaving pi_b (h_b - hbar). The batch mean divides by B.
ActorLoss tsallis_actor_loss_full(const Variable& logits, const Tensor& q_values, const Tensor& mask, float alpha,
                                  float q) {
  constexpr const char* op = "tsallis_actor_loss";
  check_q(q, op);
  if (!(alpha >= 0.0f)) throw std::invalid_argument(std::string(op) + ": alpha must be >= 0");
  const Tensor& zt = logits.value();
  check_2d(zt, op, "logits", -1, -1);
  const int64_t B = zt.dim(0), A = zt.dim(1);
  check_2d(q_values, op, "q_values", B, A);
  check_mask(mask, op, B, A);
  if (B == 0 || A == 0) throw ShapeError(std::string(op) + ": empty batch " + tensor::shape_string(zt.shape()));

  const float* z = zt.data();
  const float* Q = q_values.data();
  const float* M = mask.defined() ? mask.data() : nullptr;

  // Serial pre-pass so that errors are thrown outside the parallel region.
  for (int64_t b = 0; b < B; ++b) {
    const float* mr = M ? M + b * A : nullptr;
    bool any = false, finite = false;
    for (int64_t a = 0; a < A; ++a)
      if (feasible(mr, a)) {
        any = true;
        finite = finite || z[b * A + a] > -std::numeric_limits<float>::infinity();
      }
    if (!any)
      throw std::invalid_argument(std::string(op) + ": mask row " + std::to_string(b) +
                                  " has no feasible action (a policy over an empty action set is undefined)");
    if (!finite)
      throw std::invalid_argument(std::string(op) + ": row " + std::to_string(b) +
                                  ": every feasible logit is -inf");
  }

  const bool need_grad = autograd::grad_enabled() && logits.requires_grad();
  Tensor probs = Tensor::empty({B, A});
  Tensor dz;
  if (need_grad) dz = Tensor::empty({B, A});
  std::vector<double> row_loss(static_cast<size_t>(B)), row_entropy(static_cast<size_t>(B));
  const double dq = q, dalpha = alpha, inv_b = 1.0 / static_cast<double>(B);
  float* P = probs.data();
  float* D = need_grad ? dz.data() : nullptr;

  tensor::parallel_for(B, B * A > kParallelGrain, [&](int64_t b) {
    const float* zr = z + b * A;
    const float* Qr = Q + b * A;
    const float* mr = M ? M + b * A : nullptr;
    float* pr = P + b * A;
    double mx = -kInf;
    for (int64_t a = 0; a < A; ++a)
      if (feasible(mr, a)) mx = std::max(mx, static_cast<double>(zr[a]));
    // e_a = exp(z_a - max) once; pi_a = e_a / s and ln pi_a = z_a - lse.
    std::vector<double> pe(static_cast<size_t>(A), 0.0), lnq(static_cast<size_t>(A), 0.0);
    double s = 0.0;
    for (int64_t a = 0; a < A; ++a)
      if (feasible(mr, a)) s += pe[static_cast<size_t>(a)] = std::exp(static_cast<double>(zr[a]) - mx);
    const double lse = mx + std::log(s), inv_s = 1.0 / s;
    double loss = 0.0, ent = 0.0, hbar = 0.0;
    for (int64_t a = 0; a < A; ++a) {
      const auto i = static_cast<size_t>(a);
      const double p = pe[i] * inv_s;  // 0 where masked
      pe[i] = p;
      pr[a] = static_cast<float>(p);
      if (!(p > 0.0)) continue;  // masked, or underflowed to exactly 0: contributes exactly 0
      const double L = static_cast<double>(zr[a]) - lse;
      const double l = q == 1.0f ? L : q == 2.0f ? p - 1.0 : ln_q_from_log(L, dq);
      lnq[i] = l;
      const double qa = Qr[a];
      loss += p * (dalpha * l - qa);
      ent -= p * l;
      hbar += p * (dalpha * dq * l - qa);
    }
    row_loss[static_cast<size_t>(b)] = loss;
    row_entropy[static_cast<size_t>(b)] = ent;
    if (need_grad) {
      float* dr = D + b * A;
      for (int64_t a = 0; a < A; ++a) {
        const auto i = static_cast<size_t>(a);
        const double p = pe[i];
        dr[a] = p > 0.0 ? static_cast<float>(p * (dalpha * dq * lnq[i] - static_cast<double>(Qr[a]) - hbar) * inv_b)
                        : 0.0f;
      }
    }
  });

  double total = 0.0, total_entropy = 0.0;
  for (int64_t b = 0; b < B; ++b) {
    total += row_loss[static_cast<size_t>(b)];
    total_entropy += row_entropy[static_cast<size_t>(b)];
  }
  ActorLoss out;
  out.probs = probs;
  out.mean_entropy = static_cast<float>(total_entropy * inv_b);
  Tensor value = Tensor::scalar(static_cast<float>(total * inv_b));
  out.loss = autograd::make_result(
      value, {logits},
      [dz](const Tensor& g) { return std::vector<Tensor>{tensor::mul_scalar(dz, g.item())}; }, op);
  return out;
}

Variable tsallis_actor_loss(const Variable& logits, const Tensor& q_values, const Tensor& mask, float alpha, float q) {
  return tsallis_actor_loss_full(logits, q_values, mask, alpha, q).loss;
}

// ---------------------------------------------------------------------------------------------
Tensor tsallis_state_value(const Tensor& probs, const Tensor& q_values, const Tensor& mask, float alpha, float q) {
  constexpr const char* op = "tsallis_state_value";
  check_q(q, op);
  check_2d(probs, op, "probs", -1, -1);
  const int64_t B = probs.dim(0), A = probs.dim(1);
  check_2d(q_values, op, "q_values", B, A);
  check_mask(mask, op, B, A);
  Tensor out = Tensor::empty({B});
  const float* P = probs.data();
  const float* Q = q_values.data();
  const float* M = mask.defined() ? mask.data() : nullptr;
  for (int64_t b = 0; b < B; ++b) {
    const float* mr = M ? M + b * A : nullptr;
    double v = 0.0;
    for (int64_t a = 0; a < A; ++a) {
      const double p = P[b * A + a];
      if (!feasible(mr, a) || !(p > 0.0)) continue;
      v += p * (static_cast<double>(Q[b * A + a]) - static_cast<double>(alpha) * ln_q(p, static_cast<double>(q)));
    }
    out.data()[b] = static_cast<float>(v);
  }
  return out;
}

Tensor tsallis_entropy(const Tensor& probs, const Tensor& mask, float q) {
  constexpr const char* op = "tsallis_entropy";
  check_q(q, op);
  check_2d(probs, op, "probs", -1, -1);
  const int64_t B = probs.dim(0), A = probs.dim(1);
  check_mask(mask, op, B, A);
  Tensor out = Tensor::empty({B});
  const float* P = probs.data();
  const float* M = mask.defined() ? mask.data() : nullptr;
  for (int64_t b = 0; b < B; ++b) {
    const float* mr = M ? M + b * A : nullptr;
    double s = 0.0;
    for (int64_t a = 0; a < A; ++a) {
      const double p = P[b * A + a];
      if (!feasible(mr, a) || !(p > 0.0)) continue;
      s -= x_ln_q_x(p, static_cast<double>(q));
    }
    out.data()[b] = static_cast<float>(s);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
// Optimal policy. maximise F(pi) = sum_a pi_a Q_a + alpha sum_a (pi_a - pi_a^q)/(q-1)
// subject to sum_a pi_a = 1, pi_a >= 0. Lagrangian stationarity with multipliers lambda (sum)
// and mu_a >= 0 (pi_a >= 0, mu_a pi_a = 0):
//   Q_a + alpha (1 - q pi_a^(q-1))/(q-1) - lambda + mu_a = 0.
// Where pi_a > 0 (mu_a = 0): q pi_a^(q-1) = 1 + (q-1)(Q_a - lambda)/alpha, i.e.
//   pi_a = [(1 + (q-1)(Q_a - lambda)/alpha)/q]^(1/(q-1)).
// For q > 1 the derivative of F at pi_a = 0 is Q_a + alpha/(q-1) - lambda, so pi_a = 0 exactly
// when 1 + (q-1)(Q_a - lambda)/alpha <= 0: the [.]_+ of REFERENCE §5 (its form is correct). For
// q < 1 the derivative is +inf at 0, so every feasible pi_a > 0. F is strictly concave (q > 0),
// so these conditions give the unique optimum. At q = 2: pi_a = [Q_a/(2 alpha) - tau]_+ with
// tau = (lambda/alpha - 1)/2: sparsemax(Q/(2 alpha)). sum_a pi_a(lambda) is decreasing in lambda;
// at lambda = Qmax - alpha the largest entry is exactly 1, giving the lower bracket.
Tensor tsallis_optimal_policy(const Tensor& q_values, const Tensor& mask, float alpha, float q) {
  constexpr const char* op = "tsallis_optimal_policy";
  check_q(q, op);
  if (!(alpha > 0.0f)) throw std::invalid_argument(std::string(op) + ": alpha must be > 0");
  check_2d(q_values, op, "q_values", -1, -1);
  const int64_t B = q_values.dim(0), A = q_values.dim(1);
  check_mask(mask, op, B, A);
  Tensor out = Tensor::zeros({B, A});
  const float* Q = q_values.data();
  const float* M = mask.defined() ? mask.data() : nullptr;
  const double dq = q, da = alpha;
  std::vector<double> pi(static_cast<size_t>(A));
  for (int64_t b = 0; b < B; ++b) {
    const float* Qr = Q + b * A;
    const float* mr = M ? M + b * A : nullptr;
    int64_t n = 0;
    double qmax = -kInf;
    for (int64_t a = 0; a < A; ++a)
      if (feasible(mr, a)) {
        ++n;
        qmax = std::max(qmax, static_cast<double>(Qr[a]));
      }
    if (n == 0) continue;
    std::fill(pi.begin(), pi.end(), 0.0);
    if (log_form(dq)) {  // softmax(Q / alpha)
      for (int64_t a = 0; a < A; ++a)
        if (feasible(mr, a)) pi[static_cast<size_t>(a)] = std::exp((static_cast<double>(Qr[a]) - qmax) / da);
    } else {
      const double e = dq - 1.0, expo = 1.0 / e;
      auto fill = [&](double lambda) {
        double s = 0.0;
        for (int64_t a = 0; a < A; ++a) {
          double p = 0.0;
          if (feasible(mr, a)) {
            const double base = (1.0 + e * (static_cast<double>(Qr[a]) - lambda) / da) / dq;
            p = base > 0.0 ? std::pow(base, expo) : 0.0;
          }
          pi[static_cast<size_t>(a)] = p;
          s += p;
        }
        return s;
      };
      double lo = qmax - da;  // sum >= 1
      // sum <= 1: q > 1, every base <= 0 beyond Qmax + alpha/(q-1); q < 1, every pi <= 1/n.
      double hi = dq > 1.0 ? qmax + da / e
                           : qmax + da * (dq * std::pow(static_cast<double>(n), 1.0 - dq) - 1.0) / (1.0 - dq);
      for (int it = 0; it < 200 && hi - lo > 1e-14 * std::max(1.0, std::fabs(lo)); ++it) {
        const double mid = 0.5 * (lo + hi);
        (fill(mid) > 1.0 ? lo : hi) = mid;
      }
      fill(0.5 * (lo + hi));
    }
    double s = 0.0;
    for (double p : pi) s += p;
    float* o = out.data() + b * A;
    for (int64_t a = 0; a < A; ++a) o[a] = static_cast<float>(pi[static_cast<size_t>(a)] / s);
  }
  return out;
}

// ---------------------------------------------------------------------------------------------
Variable critic_loss(const Variable& q_all, const std::vector<int64_t>& actions, const Tensor& targets,
                     float huber_delta) {
  constexpr const char* op = "critic_loss";
  check_2d(q_all.value(), op, "q_all", -1, -1);
  const int64_t B = q_all.dim(0), A = q_all.dim(1);
  if (B == 0) throw ShapeError(std::string(op) + ": empty batch");
  if (static_cast<int64_t>(actions.size()) != B)
    throw ShapeError(std::string(op) + ": " + std::to_string(actions.size()) + " actions for a batch of " +
                     std::to_string(B));
  if (!targets.defined() || targets.numel() != B || targets.ndim() > 2)
    throw ShapeError(std::string(op) + ": targets must be [B] = [" + std::to_string(B) + "], got " +
                     (targets.defined() ? tensor::shape_string(targets.shape()) : std::string("undefined")));
  for (int64_t b = 0; b < B; ++b)
    if (actions[static_cast<size_t>(b)] < 0 || actions[static_cast<size_t>(b)] >= A)
      throw std::out_of_range(std::string(op) + ": action " + std::to_string(actions[static_cast<size_t>(b)]) +
                              " of row " + std::to_string(b) + " is outside [0, " + std::to_string(A) + ")");
  if (!(huber_delta >= 0.0f)) throw std::invalid_argument(std::string(op) + ": huber_delta must be >= 0");

  Variable qsa = autograd::reshape(autograd::gather(q_all, 1, actions, {B, 1}), {B});
  const float* x = qsa.value().data();
  const float* y = targets.data();
  Tensor dloss = Tensor::empty({B});  // dL/dQ(s_b, a_b)
  const double inv_b = 1.0 / static_cast<double>(B), delta = huber_delta;
  double total = 0.0;
  for (int64_t b = 0; b < B; ++b) {
    const double d = static_cast<double>(x[b]) - static_cast<double>(y[b]);
    if (delta > 0.0 && std::fabs(d) > delta) {
      total += delta * (std::fabs(d) - 0.5 * delta);
      dloss.data()[b] = static_cast<float>((d > 0 ? delta : -delta) * inv_b);
    } else {
      total += 0.5 * d * d;
      dloss.data()[b] = static_cast<float>(d * inv_b);
    }
  }
  return autograd::make_result(
      Tensor::scalar(static_cast<float>(total * inv_b)), {qsa},
      [dloss](const Tensor& g) { return std::vector<Tensor>{tensor::mul_scalar(dloss, g.item())}; }, op);
}

Tensor td_targets(const Tensor& rewards, const Tensor& dones, const Tensor& next_values, float gamma) {
  constexpr const char* op = "td_targets";
  if (!rewards.defined() || !dones.defined() || !next_values.defined())
    throw std::invalid_argument(std::string(op) + ": undefined input");
  if (dones.shape() != rewards.shape() || next_values.shape() != rewards.shape())
    throw ShapeError(std::string(op) + ": rewards " + tensor::shape_string(rewards.shape()) + ", dones " +
                     tensor::shape_string(dones.shape()) + " and next_values " +
                     tensor::shape_string(next_values.shape()) + " must have one shape");
  Tensor out = Tensor::empty(rewards.shape());
  const float* r = rewards.data();
  const float* d = dones.data();
  const float* v = next_values.data();
  float* y = out.data();
  for (int64_t i = 0; i < out.numel(); ++i) y[i] = d[i] != 0.0f ? r[i] : r[i] + gamma * v[i];
  return out;
}

// ---------------------------------------------------------------------------------------------
std::vector<int64_t> sample_actions(const Tensor& probs, tensor::Rng& rng) {
  constexpr const char* op = "sample_actions";
  check_2d(probs, op, "probs", -1, -1);
  const int64_t B = probs.dim(0), A = probs.dim(1);
  std::vector<int64_t> out(static_cast<size_t>(B));
  for (int64_t b = 0; b < B; ++b) {
    const float* p = probs.data() + b * A;
    double total = 0.0;
    int64_t last = -1;
    for (int64_t a = 0; a < A; ++a)
      if (p[a] > 0.0f) {
        total += p[a];
        last = a;
      }
    if (last < 0) throw std::invalid_argument(std::string(op) + ": row " + std::to_string(b) + " has no action of positive probability");
    const double u = static_cast<double>(rng.uniform()) * total;
    double c = 0.0;
    int64_t pick = last;
    for (int64_t a = 0; a < A; ++a)
      if (p[a] > 0.0f) {
        c += p[a];
        if (u < c) {
          pick = a;
          break;
        }
      }
    out[static_cast<size_t>(b)] = pick;
  }
  return out;
}

std::vector<int64_t> greedy_actions(const Tensor& scores, const Tensor& mask) {
  constexpr const char* op = "greedy_actions";
  check_2d(scores, op, "scores", -1, -1);
  const int64_t B = scores.dim(0), A = scores.dim(1);
  check_mask(mask, op, B, A);
  std::vector<int64_t> out(static_cast<size_t>(B), -1);
  for (int64_t b = 0; b < B; ++b) {
    const float* s = scores.data() + b * A;
    const float* mr = mask.defined() ? mask.data() + b * A : nullptr;
    for (int64_t a = 0; a < A; ++a)
      if (feasible(mr, a) && (out[static_cast<size_t>(b)] < 0 || s[a] > s[out[static_cast<size_t>(b)]]))
        out[static_cast<size_t>(b)] = a;
  }
  return out;
}

}  // namespace grevit::rl
