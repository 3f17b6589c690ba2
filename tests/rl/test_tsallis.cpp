// Discrete Tsallis actor-critic: ln_q, the actor loss (value, closed-form backward, finite
// differences, masks), convergence of the actor loss to the closed-form optimum (sparsemax at
// q = 2, softmax at q = 1), state values, entropies, TD targets, the critic loss, and acting.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <string>
#include <vector>

#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "nn/optim.h"
#include "rl/tsallis.h"
#include "tensor/ops.h"
#include "tensor/random.h"

namespace {

namespace ag = grevit::autograd;
namespace T = grevit::tensor;
namespace rl = grevit::rl;
using ag::Variable;
using T::Rng;
using T::Shape;
using T::Tensor;
using Vars = std::vector<Variable>;

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

Tensor randn(const Shape& s, uint64_t seed, float stddev = 1.0f) {
  Rng rng(seed);
  return T::randn(s, rng, stddev);
}

// A [B, A] 0/1 mask with about `keep` of the entries feasible and at least two per row.
Tensor random_mask(int64_t B, int64_t A, uint64_t seed, float keep = 0.6f) {
  Rng rng(seed);
  Tensor m = Tensor::zeros({B, A});
  for (int64_t b = 0; b < B; ++b) {
    for (int64_t a = 0; a < A; ++a) m.data()[b * A + a] = rng.uniform() < keep ? 1.0f : 0.0f;
    m.data()[b * A + static_cast<int64_t>(rng.below(static_cast<uint64_t>(A)))] = 1.0f;
    m.data()[b * A + (b % A)] = 1.0f;
  }
  return m;
}

// Reference ln_q by the textbook formula (pow), in double.
double ref_ln_q(double x, double q) { return q == 1.0 ? std::log(x) : (std::pow(x, q - 1.0) - 1.0) / (q - 1.0); }

// Masked softmax in double.
std::vector<double> ref_softmax(const float* z, const float* m, int64_t A) {
  double mx = -INFINITY;
  for (int64_t a = 0; a < A; ++a)
    if (m[a] != 0) mx = std::max(mx, static_cast<double>(z[a]));
  std::vector<double> p(static_cast<size_t>(A), 0.0);
  double s = 0;
  for (int64_t a = 0; a < A; ++a)
    if (m[a] != 0) s += p[static_cast<size_t>(a)] = std::exp(z[a] - mx);
  for (double& v : p) v /= s;
  return p;
}

// Sort-based sparsemax of one row over the feasible entries (Martins & Astudillo 2016).
std::vector<double> ref_sparsemax(const std::vector<double>& x, const std::vector<bool>& feasible) {
  std::vector<double> v;
  for (size_t i = 0; i < x.size(); ++i)
    if (feasible[i]) v.push_back(x[i]);
  std::sort(v.rbegin(), v.rend());
  double cum = 0, tau = 0;
  for (size_t k = 0; k < v.size(); ++k) {
    cum += v[k];
    if (1.0 + static_cast<double>(k + 1) * v[k] > cum) tau = (cum - 1.0) / static_cast<double>(k + 1);
  }
  std::vector<double> p(x.size(), 0.0);
  for (size_t i = 0; i < x.size(); ++i)
    if (feasible[i]) p[i] = std::max(0.0, x[i] - tau);
  return p;
}

// ------------------------------------------------------------------------------------------------
TEST(LnQ, ClosedFormsAtQOneOneAndHalfTwoThree) {
  for (float x : {0.01f, 0.3f, 0.5f, 1.0f, 2.0f, 7.0f}) {
    const double xd = x;
    EXPECT_NEAR(rl::ln_q(x, 1.0f), std::log(xd), 1e-6) << x;
    EXPECT_NEAR(rl::ln_q(x, 2.0f), xd - 1.0, 1e-6) << x;
    EXPECT_NEAR(rl::ln_q(x, 1.5f), 2.0 * (std::sqrt(xd) - 1.0), 1e-5) << x;
    EXPECT_NEAR(rl::ln_q(x, 3.0f), (xd * xd - 1.0) / 2.0, 1e-4 * std::max(1.0, xd * xd)) << x;
    EXPECT_NEAR(rl::ln_q(x, 0.5f), -2.0 * (1.0 / std::sqrt(xd) - 1.0), 1e-4 / std::sqrt(xd)) << x;
    EXPECT_NEAR(rl::ln_q(xd, 1.5), 2.0 * (std::sqrt(xd) - 1.0), 1e-12) << x;
  }
  EXPECT_EQ(rl::ln_q(1.0f, 1.7f), 0.0f);
}

TEST(LnQ, ContinuousThroughQEqualsOne) {
  for (double x : {1e-6, 1e-3, 0.2, 0.9, 3.0}) {
    const double L = std::log(x);
    // Across the switch to the log form (|q-1| = 1e-4) on both sides, and at q = 1 itself.
    for (double e : {-2e-4, -1.0001e-4, -0.9999e-4, -1e-6, 0.0, 1e-6, 0.9999e-4, 1.0001e-4, 2e-4}) {
      const double exact = e == 0.0 ? L : std::expm1(e * L) / e;
      EXPECT_NEAR(rl::ln_q(x, 1.0 + e), exact, 1e-10 * std::max(1.0, L * L)) << "x " << x << " q-1 " << e;
    }
    // Close to log, and the float overload agrees.
    EXPECT_NEAR(rl::ln_q(static_cast<float>(x), 1.00005f), L, 1e-4 * std::max(1.0, L * L)) << x;
    // Monotone in q for x < 1 (ln_q(x) increases with q).
    if (x < 1.0) {
      EXPECT_LT(rl::ln_q(x, 0.9999), rl::ln_q(x, 1.0001)) << x;
    }
  }
}

TEST(LnQ, ZeroAndStableProducts) {
  EXPECT_EQ(rl::ln_q(0.0f, 2.0f), -1.0f);
  EXPECT_EQ(rl::ln_q(0.0f, 3.0f), -0.5f);
  EXPECT_EQ(rl::ln_q(0.0f, 1.0f), -std::numeric_limits<float>::infinity());
  EXPECT_EQ(rl::ln_q(0.0f, 0.5f), -std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(rl::ln_q(-0.5f, 2.0f)));
  for (float q : {0.5f, 1.0f, 1.00001f, 1.5f, 2.0f, 3.0f}) {
    EXPECT_EQ(rl::x_ln_q_x(0.0f, q), 0.0f) << q;  // never 0 * inf
    for (float x : {1e-30f, 1e-5f, 0.25f, 0.8f}) {
      const double ref = q == 1.0f ? x * std::log(static_cast<double>(x))
                                   : (std::pow(static_cast<double>(x), q) - x) / (q - 1.0);
      EXPECT_NEAR(rl::x_ln_q_x(x, q), ref, 1e-6 * std::max(1.0, std::fabs(ref)) + 1e-12) << x << " " << q;
    }
  }
}

// ------------------------------------------------------------------------------------------------
// Direct computation of the loss and closed-form gradient, in double, with pow.
struct Ref {
  double loss = 0, entropy = 0;
  std::vector<double> probs, grad;
};
Ref reference(const Tensor& z, const Tensor& Q, const Tensor& m, double alpha, double q) {
  const int64_t B = z.dim(0), A = z.dim(1);
  Ref r;
  r.probs.assign(static_cast<size_t>(B * A), 0.0);
  r.grad.assign(static_cast<size_t>(B * A), 0.0);
  for (int64_t b = 0; b < B; ++b) {
    const auto p = ref_softmax(z.data() + b * A, m.data() + b * A, A);
    double hbar = 0;
    std::vector<double> h(static_cast<size_t>(A), 0.0);
    for (int64_t a = 0; a < A; ++a) {
      const double pa = p[static_cast<size_t>(a)];
      r.probs[static_cast<size_t>(b * A + a)] = pa;
      if (m.data()[b * A + a] == 0 || pa == 0) continue;
      const double qa = Q.data()[b * A + a];
      r.loss += pa * (alpha * ref_ln_q(pa, q) - qa) / static_cast<double>(B);
      r.entropy += (q == 1.0 ? -pa * std::log(pa) : (pa - std::pow(pa, q)) / (q - 1.0)) / static_cast<double>(B);
      h[static_cast<size_t>(a)] = alpha * q * ref_ln_q(pa, q) - qa;
      hbar += pa * h[static_cast<size_t>(a)];
    }
    for (int64_t a = 0; a < A; ++a)
      if (m.data()[b * A + a] != 0)
        r.grad[static_cast<size_t>(b * A + a)] = p[static_cast<size_t>(a)] * (h[static_cast<size_t>(a)] - hbar) / static_cast<double>(B);
  }
  return r;
}

// Masked entries get garbage (huge logits, NaN Q) to prove they are never read into a sum.
void poison_masked(Tensor& z, Tensor& Q, const Tensor& m) {
  for (int64_t i = 0; i < m.numel(); ++i)
    if (m.data()[i] == 0) {
      z.data()[i] = 1e30f;
      Q.data()[i] = kNaN;
    }
}

TEST(ActorLoss, ValueEntropyProbsAndClosedFormGradientMatchDirectComputation) {
  const int64_t B = 5, A = 9;
  for (float q : {0.5f, 1.0f, 1.00005f, 1.5f, 2.0f, 3.0f}) {
    Tensor z = randn({B, A}, 11, 1.5f), Q = randn({B, A}, 12), m = random_mask(B, A, 13);
    const Tensor zc = z.clone(), Qc = Q.clone();
    poison_masked(z, Q, m);
    const float alpha = 0.3f;
    Variable logits(z, true);
    const rl::ActorLoss out = rl::tsallis_actor_loss_full(logits, Q, m, alpha, q);
    const Ref r = reference(zc, Qc, m, alpha, q);
    EXPECT_NEAR(out.loss.value().item(), r.loss, 1e-5) << "q " << q;
    EXPECT_NEAR(out.mean_entropy, r.entropy, 1e-5) << "q " << q;
    EXPECT_TRUE(std::isfinite(out.loss.value().item()));
    // The entropy also agrees with tsallis_entropy on the returned probabilities.
    EXPECT_NEAR(out.mean_entropy, T::mean_all(rl::tsallis_entropy(out.probs, m, q)).item(), 1e-5);
    out.loss.backward();
    ASSERT_TRUE(logits.has_grad());
    for (int64_t i = 0; i < B * A; ++i) {
      EXPECT_NEAR(out.probs.data()[i], r.probs[static_cast<size_t>(i)], 1e-6) << "q " << q << " i " << i;
      EXPECT_NEAR(logits.grad().data()[i], r.grad[static_cast<size_t>(i)], 1e-6) << "q " << q << " i " << i;
      if (m.data()[i] == 0) {
        EXPECT_EQ(out.probs.data()[i], 0.0f);
        EXPECT_EQ(logits.grad().data()[i], 0.0f);  // exactly, not just small
      }
    }
  }
}

TEST(ActorLoss, GradientMatchesFiniteDifferencesWithMasks) {
  const int64_t B = 3, A = 7;
  const Tensor Q = randn({B, A}, 21), m = random_mask(B, A, 22, 0.5f);
  for (float q : {1.0f, 1.5f, 2.0f, 3.0f}) {
    for (float alpha : {0.2f, 1.0f}) {
      const Tensor z = randn({B, A}, 23, 1.0f);
      const ag::GradCheckResult r = ag::gradcheck(
          [&](const Vars& v) { return rl::tsallis_actor_loss(v[0], Q, m, alpha, q); }, {z},
          ag::GradCheckOptions{.eps = 3e-3f, .atol = 3e-4f, .rtol = 1e-2f});
      EXPECT_TRUE(r.ok) << "q " << q << " alpha " << alpha << ": " << r.message;
      // Composed inside a larger graph (scaled, summed with another use of the logits).
      const ag::GradCheckResult r2 = ag::gradcheck(
          [&](const Vars& v) {
            return ag::mul_scalar(rl::tsallis_actor_loss(ag::mul_scalar(v[0], 2.0f), Q, m, alpha, q), 3.0f) +
                   ag::mean_all(v[0]);
          },
          {z}, ag::GradCheckOptions{.eps = 3e-3f, .atol = 1e-3f, .rtol = 1e-2f});
      EXPECT_TRUE(r2.ok) << "composed q " << q << ": " << r2.message;
    }
  }
}

TEST(ActorLoss, NoMaskMeansAllFeasibleAndNoGraphWithoutGrad) {
  const Tensor z = randn({2, 4}, 31), Q = randn({2, 4}, 32);
  const float a = rl::tsallis_actor_loss(Variable(z, true), Q, Tensor(), 0.5f, 1.5f).value().item();
  const float b = rl::tsallis_actor_loss(Variable(z, true), Q, Tensor::ones({2, 4}), 0.5f, 1.5f).value().item();
  EXPECT_EQ(a, b);
  Variable c = rl::tsallis_actor_loss(Variable(z, false), Q, Tensor(), 0.5f, 1.5f);
  EXPECT_FALSE(c.requires_grad());
  ag::NoGradGuard guard;
  EXPECT_FALSE(rl::tsallis_actor_loss(Variable(z, true), Q, Tensor(), 0.5f, 1.5f).requires_grad());
}

TEST(ActorLoss, EmptyMaskRowAndBadShapesThrowClearly) {
  const Tensor z = randn({3, 4}, 41), Q = randn({3, 4}, 42);
  Tensor m = Tensor::ones({3, 4});
  for (int a = 0; a < 4; ++a) m.data()[1 * 4 + a] = 0.0f;
  try {
    rl::tsallis_actor_loss(Variable(z, true), Q, m, 0.2f, 2.0f);
    ADD_FAILURE() << "no throw";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("mask row 1"), std::string::npos) << e.what();
  }
  EXPECT_THROW(rl::tsallis_actor_loss(Variable(z, true), randn({3, 5}, 1), Tensor(), 0.2f, 2.0f), T::ShapeError);
  EXPECT_THROW(rl::tsallis_actor_loss(Variable(z, true), Q, Tensor::ones({4}), 0.2f, 2.0f), T::ShapeError);
  EXPECT_THROW(rl::tsallis_actor_loss(Variable(z, true), Q, Tensor(), 0.2f, 0.0f), std::invalid_argument);
}

TEST(ActorLoss, OneFeasibleActionHasZeroLossAndGradientForQAboveOne) {
  // pi = 1 on the only feasible action: pi ln_q pi = 0, loss = -Q, gradient 0 everywhere.
  Tensor m = Tensor::zeros({1, 3});
  m.data()[2] = 1;
  Variable z(randn({1, 3}, 51), true);
  const Tensor Q = Tensor::from_vector({1, 3}, {5.0f, 6.0f, 0.75f});
  Variable loss = rl::tsallis_actor_loss(z, Q, m, 0.4f, 2.0f);
  EXPECT_FLOAT_EQ(loss.value().item(), -0.75f);
  loss.backward();
  for (float g : z.grad().to_vector()) EXPECT_EQ(g, 0.0f);
}

// ------------------------------------------------------------------------------------------------
// Gradient descent on the logits of a fixed Q converges to the closed-form optimum.
Tensor minimise_actor_loss(const Tensor& Q, const Tensor& m, float alpha, float q, int steps) {
  Variable z(randn(Q.shape(), 61, 0.5f), true);
  grevit::nn::Adam opt({z}, grevit::nn::AdamOptions{.lr = 0.05f});
  Tensor probs;
  for (int t = 0; t < steps; ++t) {
    opt.zero_grad();
    rl::ActorLoss out = rl::tsallis_actor_loss_full(z, Q, m, alpha, q);
    out.loss.backward();
    opt.step();
  }
  return rl::tsallis_actor_loss_full(z, Q, m, alpha, q).probs;
}

struct Problem {
  Tensor Q, m;
};
Problem sparse_problem() {
  // Row 0: sparsemax(Q/(2 alpha)) = [0.4333, 0.2333, 0, 0, 0.3333] at alpha = 0.5.
  // Row 1: the best Q (9) is masked; of the rest two get 0.
  Problem p;
  p.Q = Tensor::from_vector({2, 5}, {1.0f, 0.8f, 0.1f, -0.5f, 0.9f,  //
                                     9.0f, 0.2f, 0.7f, -0.3f, 0.6f});
  p.m = Tensor::from_vector({2, 5}, {1, 1, 1, 1, 1, 0, 1, 1, 1, 1});
  return p;
}

TEST(TsallisOptimum, QTwoIsSparsemaxOfQOverTwoAlpha) {
  const Problem p = sparse_problem();
  for (float alpha : {0.5f, 0.1f, 2.0f}) {
    const Tensor pi = rl::tsallis_optimal_policy(p.Q, p.m, alpha, 2.0f);
    for (int64_t b = 0; b < 2; ++b) {
      std::vector<double> x;
      std::vector<bool> f;
      for (int64_t a = 0; a < 5; ++a) {
        x.push_back(p.Q.data()[b * 5 + a] / (2.0 * alpha));
        f.push_back(p.m.data()[b * 5 + a] != 0);
      }
      const auto sp = ref_sparsemax(x, f);
      for (int64_t a = 0; a < 5; ++a) {
        EXPECT_NEAR(pi.data()[b * 5 + a], sp[static_cast<size_t>(a)], 1e-6) << alpha << " " << b << " " << a;
        if (sp[static_cast<size_t>(a)] == 0) {
          EXPECT_EQ(pi.data()[b * 5 + a], 0.0f);
        }
      }
    }
  }
  const Tensor pi = rl::tsallis_optimal_policy(p.Q, p.m, 0.5f, 2.0f);
  EXPECT_NEAR(pi.data()[0], 1.3 / 3, 1e-6);
  EXPECT_EQ(pi.data()[2], 0.0f);
  EXPECT_EQ(pi.data()[5], 0.0f);  // masked
}

TEST(TsallisOptimum, QOneIsSoftmaxOfQOverAlpha) {
  const Tensor Q = randn({3, 6}, 71, 2.0f), m = random_mask(3, 6, 72);
  const Tensor pi = rl::tsallis_optimal_policy(Q, m, 0.7f, 1.0f);
  EXPECT_LT(T::max_abs_diff(pi, T::softmax(T::mul_scalar(Q, 1.0f / 0.7f), m)), 1e-6f);
}

TEST(TsallisOptimum, SatisfiesKktAndBeatsPerturbations) {
  const int64_t B = 4, A = 8;
  const Tensor Q = randn({B, A}, 81, 1.0f), m = random_mask(B, A, 82);
  for (float q : {0.5f, 1.0f, 1.5f, 2.0f, 3.0f}) {
    const float alpha = 0.3f;
    const Tensor pi = rl::tsallis_optimal_policy(Q, m, alpha, q);
    const Tensor V = rl::tsallis_state_value(pi, Q, m, alpha, q);  // = pi.Q + alpha S_q(pi)
    Rng rng(83);
    for (int64_t b = 0; b < B; ++b) {
      double s = 0, c_support = NAN;
      for (int64_t a = 0; a < A; ++a) {
        const double p = pi.data()[b * A + a], qa = Q.data()[b * A + a];
        s += p;
        if (m.data()[b * A + a] == 0) {
          EXPECT_EQ(p, 0.0);
          continue;
        }
        // Stationarity: Q_a - alpha q ln_q(pi_a) is one constant (lambda + alpha) on the support.
        if (p > 1e-6) {
          const double c = qa - alpha * q * ref_ln_q(p, q);
          if (std::isnan(c_support)) c_support = c;
          EXPECT_NEAR(c, c_support, 2e-4) << "q " << q << " b " << b << " a " << a;
        }
      }
      EXPECT_NEAR(s, 1.0, 1e-6);
      // Off the support (q > 1): Q_a + alpha/(q-1) <= lambda = c - alpha.
      for (int64_t a = 0; a < A; ++a)
        if (m.data()[b * A + a] != 0 && pi.data()[b * A + a] == 0.0f) {
          EXPECT_GT(q, 1.0f);
          EXPECT_LE(Q.data()[b * A + a] + alpha / (q - 1.0f), c_support - alpha + 1e-5);
        }
      // No feasible perturbation does better.
      for (int trial = 0; trial < 50; ++trial) {
        Tensor other = pi.rows(b, b + 1).clone(), mq = m.rows(b, b + 1).clone(), qq = Q.rows(b, b + 1).clone();
        double tot = 0;
        for (int64_t a = 0; a < A; ++a) {
          float& o = other.data()[a];
          if (mq.data()[a] != 0) o = std::max(0.0f, o + 0.05f * (rng.uniform() - 0.5f));
          tot += o;
        }
        for (int64_t a = 0; a < A; ++a) other.data()[a] = static_cast<float>(other.data()[a] / tot);
        EXPECT_LE(rl::tsallis_state_value(other, qq, mq, alpha, q).item(), V.data()[b] + 1e-6) << "q " << q;
      }
    }
  }
}

TEST(TsallisOptimum, GradientDescentOnActorLossReachesSparsemaxAtQTwo) {
  const Problem p = sparse_problem();
  const float alpha = 0.5f;
  const Tensor pi = minimise_actor_loss(p.Q, p.m, alpha, 2.0f, 3000);
  const Tensor target = rl::tsallis_optimal_policy(p.Q, p.m, alpha, 2.0f);
  EXPECT_LT(T::max_abs_diff(pi, target), 1e-3f);
  int zeros = 0;
  for (int64_t i = 0; i < target.numel(); ++i)
    if (target.data()[i] == 0.0f && p.m.data()[i] != 0) {
      ++zeros;
      EXPECT_LT(pi.data()[i], 1e-3f) << i;  // the learned policy is (near) sparse too
    }
  EXPECT_GE(zeros, 3);
}

TEST(TsallisOptimum, GradientDescentReachesOptimumAtQOneAndAHalfAndOne) {
  const Tensor Q = randn({3, 6}, 91, 1.0f), m = random_mask(3, 6, 92);
  for (float q : {1.0f, 1.5f, 3.0f}) {
    const float alpha = 0.4f;
    const Tensor pi = minimise_actor_loss(Q, m, alpha, q, 3000);
    const Tensor target = rl::tsallis_optimal_policy(Q, m, alpha, q);
    EXPECT_LT(T::max_abs_diff(pi, target), 2e-3f) << "q " << q;
  }
  // At q = 1 the optimum is softmax(Q / alpha), reached tightly (no sparse corner to approach).
  const Tensor pi = minimise_actor_loss(Q, m, 0.4f, 1.0f, 3000);
  EXPECT_LT(T::max_abs_diff(pi, T::softmax(T::mul_scalar(Q, 1.0f / 0.4f), m)), 1e-5f);
}

TEST(TsallisOptimum, ActorGradientVanishesAtTheInteriorOptimum) {
  // For q <= 1 the optimum is interior, so logits = ln pi* are a stationary point of J.
  const Tensor Q = randn({2, 5}, 95), m = random_mask(2, 5, 96);
  for (float q : {0.5f, 1.0f}) {
    const Tensor pi = rl::tsallis_optimal_policy(Q, m, 0.5f, q);
    Tensor z = Tensor::zeros({2, 5});
    for (int64_t i = 0; i < 10; ++i) z.data()[i] = m.data()[i] != 0 ? std::log(pi.data()[i]) : 0.0f;
    Variable logits(z, true);
    rl::tsallis_actor_loss(logits, Q, m, 0.5f, q).backward();
    for (float g : logits.grad().to_vector()) EXPECT_NEAR(g, 0.0f, 1e-5f) << "q " << q;
  }
}

// ------------------------------------------------------------------------------------------------
TEST(StateValueAndEntropy, ByHand) {
  // Row 0: pi = [0.5, 0.5, 0], third masked (Q 100 must not count). Row 1: one action. Row 2: empty.
  const Tensor P = Tensor::from_vector({3, 3}, {0.5f, 0.5f, 0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 0.0f, 0.0f});
  const Tensor Q = Tensor::from_vector({3, 3}, {1.0f, 2.0f, 100.0f, kNaN, 3.0f, kNaN, kNaN, kNaN, kNaN});
  const Tensor M = Tensor::from_vector({3, 3}, {1, 1, 0, 0, 1, 0, 0, 0, 0});
  const float alpha = 0.1f;
  // q = 2: ln_2(0.5) = -0.5, so V = 0.5 (1 + 0.05) + 0.5 (2 + 0.05) = 1.55; S_2 = 2 (0.5 - 0.25) = 0.5.
  auto V = rl::tsallis_state_value(P, Q, M, alpha, 2.0f).to_vector();
  EXPECT_NEAR(V[0], 1.55f, 1e-6f);
  EXPECT_NEAR(V[1], 3.0f, 1e-6f);
  EXPECT_EQ(V[2], 0.0f);
  auto S = rl::tsallis_entropy(P, M, 2.0f).to_vector();
  EXPECT_NEAR(S[0], 0.5f, 1e-6f);
  EXPECT_EQ(S[1], 0.0f);
  EXPECT_EQ(S[2], 0.0f);
  // q = 1: V = 1.5 + 0.1 ln 2, S = ln 2.
  V = rl::tsallis_state_value(P, Q, M, alpha, 1.0f).to_vector();
  EXPECT_NEAR(V[0], 1.5f + 0.1f * std::log(2.0f), 1e-6f);
  S = rl::tsallis_entropy(P, M, 1.0f).to_vector();
  EXPECT_NEAR(S[0], std::log(2.0f), 1e-6f);
  // q = 3: S_3 = (1 - sum p^3)/2 = (1 - 0.25)/2 = 0.375; ln_3(0.5) = (0.25 - 1)/2 = -0.375.
  S = rl::tsallis_entropy(P, M, 3.0f).to_vector();
  EXPECT_NEAR(S[0], 0.375f, 1e-6f);
  V = rl::tsallis_state_value(P, Q, M, alpha, 3.0f).to_vector();
  EXPECT_NEAR(V[0], 1.5f + 0.1f * 0.375f, 1e-6f);
  // Uniform over n: S_q = (1 - n^(1-q))/(q-1); at q = 2, n = 4: 0.75.
  EXPECT_NEAR(rl::tsallis_entropy(Tensor::full({1, 4}, 0.25f), Tensor(), 2.0f).item(), 0.75f, 1e-6f);
  // The mask decides: a masked entry counts for nothing even with probability > 0, and a feasible
  // entry of probability 0 adds exactly 0 (ln_1(0) = -inf must not meet the 0).
  const Tensor P2 = Tensor::from_vector({2, 3}, {0.5f, 0.5f, 0.2f, 0.0f, 1.0f, 0.0f});
  const Tensor Q2 = Tensor::from_vector({2, 3}, {1.0f, 2.0f, 100.0f, 7.0f, 3.0f, kNaN});
  const Tensor M2 = Tensor::from_vector({2, 3}, {1, 1, 0, 1, 1, 0});
  for (float q : {1.0f, 2.0f}) {
    V = rl::tsallis_state_value(P2, Q2, M2, alpha, q).to_vector();
    EXPECT_NEAR(V[0], q == 1.0f ? 1.5f + 0.1f * std::log(2.0f) : 1.55f, 1e-6f) << q;
    EXPECT_EQ(V[1], 3.0f) << q;
    S = rl::tsallis_entropy(P2, M2, q).to_vector();
    EXPECT_NEAR(S[0], q == 1.0f ? std::log(2.0f) : 0.5f, 1e-6f) << q;
    EXPECT_EQ(S[1], 0.0f) << q;
  }
  EXPECT_NEAR(rl::tsallis_entropy(Tensor::full({1, 4}, 0.25f), Tensor(), 1.5f).item(),
              (1.0 - std::pow(4.0, -0.5)) / 0.5, 1e-6);
}

TEST(TdTargets, DiscountedAndTerminal) {
  const Tensor r = Tensor::from_vector({4}, {1.0f, 2.0f, 3.0f, -1.0f});
  const Tensor d = Tensor::from_vector({4}, {0, 1, 0, 1});
  const Tensor v = Tensor::from_vector({4}, {10.0f, kNaN, -1.0f, std::numeric_limits<float>::infinity()});
  const auto y = rl::td_targets(r, d, v, 0.9f).to_vector();
  EXPECT_FLOAT_EQ(y[0], 10.0f);
  EXPECT_EQ(y[1], 2.0f);  // the terminal next value is not read: no NaN
  EXPECT_FLOAT_EQ(y[2], 2.1f);
  EXPECT_EQ(y[3], -1.0f);
  EXPECT_FLOAT_EQ(rl::td_targets(r, d, v, 1.0f).to_vector()[0], 11.0f);
  EXPECT_THROW(rl::td_targets(r, Tensor::zeros({3}), v, 0.9f), T::ShapeError);
}

TEST(CriticLoss, ValueAndGradient) {
  const Tensor q = Tensor::from_vector({3, 4}, {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11});
  const std::vector<int64_t> act{0, 3, 2};
  const Tensor y = Tensor::from_vector({3}, {-0.5f, 5.0f, 13.0f});  // d = 0.5, 2, -3
  Variable qa(q, true);
  Variable l = rl::critic_loss(qa, act, y);
  EXPECT_NEAR(l.value().item(), 0.5 * (0.25 + 4.0 + 9.0) / 3.0, 1e-6);
  l.backward();
  const std::vector<float> g = qa.grad().to_vector();
  for (int i = 0; i < 12; ++i) {
    const float expect = i == 0 ? 0.5f / 3 : i == 7 ? 2.0f / 3 : i == 10 ? -3.0f / 3 : 0.0f;
    EXPECT_NEAR(g[static_cast<size_t>(i)], expect, 1e-6f) << i;
  }
  // Huber, delta 1: 0.125, 1.5, 2.5; gradient d clipped to [-1, 1].
  Variable qh(q, true);
  Variable h = rl::critic_loss(qh, act, y, 1.0f);
  EXPECT_NEAR(h.value().item(), (0.125 + 1.5 + 2.5) / 3.0, 1e-6);
  h.backward();
  EXPECT_NEAR(qh.grad().data()[0], 0.5f / 3, 1e-6f);
  EXPECT_NEAR(qh.grad().data()[7], 1.0f / 3, 1e-6f);
  EXPECT_NEAR(qh.grad().data()[10], -1.0f / 3, 1e-6f);
  // Huber with a large delta is the squared loss.
  EXPECT_FLOAT_EQ(rl::critic_loss(Variable(q), act, y, 100.0f).value().item(), l.value().item());

  const Tensor qr = randn({5, 6}, 101), yr = randn({5}, 102);
  const std::vector<int64_t> ar{1, 5, 0, 1, 3};
  auto r = ag::gradcheck([&](const Vars& v) { return rl::critic_loss(v[0], ar, yr); }, {qr});
  EXPECT_TRUE(r.ok) << r.message;
  auto rh = ag::gradcheck([&](const Vars& v) { return rl::critic_loss(v[0], ar, yr, 0.3f); }, {qr},
                          ag::GradCheckOptions{.eps = 1e-3f});
  EXPECT_TRUE(rh.ok) << rh.message;

  EXPECT_THROW(rl::critic_loss(qa, {0, 4, 1}, y), std::out_of_range);
  EXPECT_THROW(rl::critic_loss(qa, {0, 1}, y), T::ShapeError);
  EXPECT_THROW(rl::critic_loss(qa, act, Tensor::zeros({2})), T::ShapeError);
}

// ------------------------------------------------------------------------------------------------
TEST(Acting, SampleActionsFollowsProbabilitiesAndIsDeterministic) {
  const Tensor p = Tensor::from_vector({1, 5}, {0.1f, 0.0f, 0.6f, 0.3f, 0.0f});
  Tensor many = Tensor::empty({20000, 5});
  for (int64_t b = 0; b < 20000; ++b) std::copy_n(p.data(), 5, many.data() + b * 5);
  Rng r1(5), r2(5);
  const auto a1 = rl::sample_actions(many, r1), a2 = rl::sample_actions(many, r2);
  EXPECT_EQ(a1, a2);
  std::vector<int> count(5, 0);
  for (int64_t a : a1) ++count[static_cast<size_t>(a)];
  EXPECT_EQ(count[1], 0);
  EXPECT_EQ(count[4], 0);
  EXPECT_NEAR(count[0] / 20000.0, 0.1, 0.01);
  EXPECT_NEAR(count[2] / 20000.0, 0.6, 0.015);
  EXPECT_NEAR(count[3] / 20000.0, 0.3, 0.015);
  EXPECT_THROW(rl::sample_actions(Tensor::zeros({1, 3}), r1), std::invalid_argument);
}

TEST(Acting, GreedyRespectsMask) {
  const Tensor s = Tensor::from_vector({3, 4}, {5, 1, 2, 5, 9, 1, 2, 3, 0, 0, 0, 0});
  const Tensor m = Tensor::from_vector({3, 4}, {1, 1, 1, 1, 0, 1, 1, 0, 0, 0, 0, 0});
  EXPECT_EQ(rl::greedy_actions(s, m), (std::vector<int64_t>{0, 2, -1}));
  EXPECT_EQ(rl::greedy_actions(s, Tensor()), (std::vector<int64_t>{0, 0, 0}));
}

}  // namespace
