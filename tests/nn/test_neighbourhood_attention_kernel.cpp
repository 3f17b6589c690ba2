// Tests of the fused grid-neighbourhood attention kernel: the neighbour table, agreement with
// the dense masked reference (forward and every gradient, both backward schedules, fused strided
// QKV buffers), finite differences against an independent double-precision evaluation, and
// determinism across runs and thread counts.
#include "nn/neighbourhood_attention_kernel.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <memory>
#include <ostream>
#include <random>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace {

using namespace grevit::nn::kernels;

// ------------------------------------------------------------------ neighbour table

TEST(GridNeighbourhood, CountsAtRadiusOneOnTenByTen) {
  const GridNeighbourhood g = make_grid_neighbourhood(10, 10, 1);
  EXPECT_EQ(g.tokens(), 100);
  EXPECT_EQ(g.max_keys, 9);
  ASSERT_EQ(g.keys.size(), 900u);
  ASSERT_EQ(g.counts.size(), 100u);
  for (int x = 0; x < 10; ++x)
    for (int y = 0; y < 10; ++y) {
      const bool ex = x == 0 || x == 9, ey = y == 0 || y == 9;
      const int expected = ex && ey ? 4 : (ex || ey ? 6 : 9);
      EXPECT_EQ(g.counts[static_cast<size_t>(x * 10 + y)], expected) << x << "," << y;
    }
}

TEST(GridNeighbourhood, SingleCellSeesItself) {
  const GridNeighbourhood g = make_grid_neighbourhood(1, 1, 1);
  ASSERT_EQ(g.counts.size(), 1u);
  EXPECT_EQ(g.counts[0], 1);
  EXPECT_EQ(g.keys[0], 0);
  for (int i = 1; i < g.max_keys; ++i) EXPECT_EQ(g.keys[static_cast<size_t>(i)], -1);
}

TEST(GridNeighbourhood, RadiusTwoCounts) {
  const GridNeighbourhood g = make_grid_neighbourhood(10, 10, 2);
  EXPECT_EQ(g.max_keys, 25);
  auto cnt = [&](int x, int y) { return g.counts[static_cast<size_t>(x * 10 + y)]; };
  EXPECT_EQ(cnt(0, 0), 9);   // 3 x 3
  EXPECT_EQ(cnt(1, 1), 16);  // 4 x 4
  EXPECT_EQ(cnt(0, 5), 15);  // 3 x 5
  EXPECT_EQ(cnt(1, 5), 20);  // 4 x 5
  EXPECT_EQ(cnt(5, 5), 25);
  EXPECT_EQ(cnt(9, 9), 9);
}

TEST(GridNeighbourhood, KeysAscendingPaddedAndSymmetric) {
  for (int r : {0, 1, 2, 3}) {
    const GridNeighbourhood g = make_grid_neighbourhood(4, 7, r);
    const int N = g.tokens(), K = g.max_keys;
    EXPECT_EQ(K, (2 * r + 1) * (2 * r + 1));
    auto sees = [&](int n, int m) {
      for (int i = 0; i < g.counts[static_cast<size_t>(n)]; ++i)
        if (g.keys[static_cast<size_t>(n * K + i)] == m) return true;
      return false;
    };
    for (int n = 0; n < N; ++n) {
      const int c = g.counts[static_cast<size_t>(n)];
      for (int i = 1; i < c; ++i)
        EXPECT_LT(g.keys[static_cast<size_t>(n * K + i - 1)], g.keys[static_cast<size_t>(n * K + i)]);
      for (int i = c; i < K; ++i) EXPECT_EQ(g.keys[static_cast<size_t>(n * K + i)], -1);
      for (int i = 0; i < c; ++i) {
        const int m = g.keys[static_cast<size_t>(n * K + i)];
        const int rs = g.reverse_slot[static_cast<size_t>(n * K + i)];
        ASSERT_GE(rs, 0);
        EXPECT_EQ(g.keys[static_cast<size_t>(m * K + rs)], n);
      }
      for (int m = 0; m < N; ++m) {
        const int dx = std::abs(n / 7 - m / 7), dy = std::abs(n % 7 - m % 7);
        EXPECT_EQ(sees(n, m), dx <= r && dy <= r) << n << " " << m;
        EXPECT_EQ(sees(n, m), sees(m, n));
      }
    }
  }
}

TEST(GridNeighbourhood, SpacedStencilIsTheRoundedOffsets) {
  // Offsets round(k * s), half away from zero: at s = 2.5, k = -2..2 gives -5, -3, 0, 3, 5.
  EXPECT_EQ(grid_offset(1, 2.5f), 3);
  EXPECT_EQ(grid_offset(-1, 2.5f), -3);
  EXPECT_EQ(grid_offset(2, 2.5f), 5);
  EXPECT_EQ(grid_offset(3, 1.0f), 3);
  for (const float s : {1.0f, 1.6f, 2.5f, 4.0f}) {
    const GridNeighbourhood g = make_grid_neighbourhood(9, 12, 2, s);
    const int N = g.tokens(), K = g.max_keys;
    EXPECT_EQ(K, 25);
    std::vector<int> offsets;
    for (int k = -2; k <= 2; ++k) offsets.push_back(grid_offset(k, s));
    auto on_stencil = [&](int d) { return std::find(offsets.begin(), offsets.end(), d) != offsets.end(); };
    for (int n = 0; n < N; ++n) {
      const int c = g.counts[static_cast<size_t>(n)];
      for (int i = 1; i < c; ++i)
        EXPECT_LT(g.keys[static_cast<size_t>(n * K + i - 1)], g.keys[static_cast<size_t>(n * K + i)]);
      int expected = 0;
      for (int m = 0; m < N; ++m) expected += on_stencil(m / 12 - n / 12) && on_stencil(m % 12 - n % 12) ? 1 : 0;
      EXPECT_EQ(c, expected) << "s " << s << " token " << n;
      for (int i = 0; i < c; ++i) {
        const int m = g.keys[static_cast<size_t>(n * K + i)];
        EXPECT_TRUE(on_stencil(m / 12 - n / 12) && on_stencil(m % 12 - n % 12));
        const int rs = g.reverse_slot[static_cast<size_t>(n * K + i)];
        ASSERT_GE(rs, 0);
        EXPECT_EQ(g.keys[static_cast<size_t>(m * K + rs)], n);  // symmetric: m sees n back
      }
    }
  }
  // Spacing 1 is the plain stencil.
  const GridNeighbourhood plain = make_grid_neighbourhood(7, 5, 2), spaced = make_grid_neighbourhood(7, 5, 2, 1.0f);
  EXPECT_EQ(plain.keys, spaced.keys);
  EXPECT_EQ(plain.counts, spaced.counts);
}

TEST(GridNeighbourhood, RejectsBadArguments) {
  EXPECT_THROW(make_grid_neighbourhood(0, 3, 1), std::invalid_argument);
  EXPECT_THROW(make_grid_neighbourhood(3, 0, 1), std::invalid_argument);
  EXPECT_THROW(make_grid_neighbourhood(3, 3, -1), std::invalid_argument);
  EXPECT_THROW(make_grid_neighbourhood(3, 3, 1, 0.5f), std::invalid_argument);
  EXPECT_THROW(make_grid_neighbourhood(3, 3, 1, std::numeric_limits<float>::quiet_NaN()), std::invalid_argument);
}

TEST(GridNeighbourhood, AHugeRadiusIsTheWholeGrid) {
  // A model file's radius, unchecked: 2124266926 on a 3 x 31 grid once overflowed the table size
  // and wrote past it. Any radius past the longer side is full attention over the grid.
  const GridNeighbourhood huge = make_grid_neighbourhood(3, 31, 2124266926);
  const GridNeighbourhood full = make_grid_neighbourhood(3, 31, 30);
  EXPECT_EQ(huge.max_keys, full.max_keys);
  EXPECT_EQ(huge.keys, full.keys);
  EXPECT_EQ(huge.reverse_slot, full.reverse_slot);
  for (int n = 0; n < 3 * 31; ++n) EXPECT_EQ(huge.counts[static_cast<size_t>(n)], 3 * 31);
}

// ------------------------------------------------------------------ problem buffers

struct Case {
  int X, Y, radius, batch, heads, head_dim;
  int pad;  // extra floats per row of the fused QKV buffer beyond 3 * H * dh
};

std::string case_name(const Case& c) {
  return std::to_string(c.X) + "x" + std::to_string(c.Y) + "_r" + std::to_string(c.radius) + "_b" +
         std::to_string(c.batch) + "_h" + std::to_string(c.heads) + "_d" +
         std::to_string(c.head_dim) + "_pad" + std::to_string(c.pad);
}
void PrintTo(const Case& c, std::ostream* os) { *os << case_name(c); }

// One fused QKV buffer [B*N, 3*H*dh + pad] and the outputs / gradients around it.
struct Buffers {
  AttentionShape s;
  int64_t qkv_stride, out_stride;
  std::vector<float> qkv, out, lse, dout, dqkv;
  float scale;

  explicit Buffers(const Case& c, unsigned seed = 7) {
    s = {c.batch, c.X * c.Y, c.heads, c.head_dim};
    const int64_t w = static_cast<int64_t>(c.heads) * c.head_dim;
    qkv_stride = 3 * w + c.pad;
    out_stride = w + (c.pad ? 3 : 0);
    const int64_t rows = static_cast<int64_t>(s.batch) * s.tokens;
    std::mt19937 rng(seed);
    std::normal_distribution<float> nd(0.0f, 1.0f);
    qkv.resize(static_cast<size_t>(rows * qkv_stride));
    for (float& x : qkv) x = nd(rng);
    dout.resize(static_cast<size_t>(rows * out_stride));
    for (float& x : dout) x = nd(rng);
    out.assign(static_cast<size_t>(rows * out_stride), 0.0f);
    lse.assign(static_cast<size_t>(rows * s.heads), 0.0f);
    dqkv.assign(static_cast<size_t>(rows * qkv_stride), 0.0f);
    scale = 1.0f / std::sqrt(static_cast<float>(c.head_dim));
  }
  int64_t w() const { return static_cast<int64_t>(s.heads) * s.head_dim; }
  const float* q() const { return qkv.data(); }
  const float* k() const { return qkv.data() + w(); }
  const float* v() const { return qkv.data() + 2 * w(); }
  float* dq() { return dqkv.data(); }
  float* dk() { return dqkv.data() + w(); }
  float* dv() { return dqkv.data() + 2 * w(); }

  void forward(const GridNeighbourhood& g, bool dense) {
    if (dense)
      dense_masked_attention_forward(g, s, scale, q(), k(), v(), qkv_stride, out.data(),
                                     out_stride, lse.data());
    else
      neighbourhood_attention_forward(g, s, scale, q(), k(), v(), qkv_stride, out.data(),
                                      out_stride, lse.data());
  }
  void backward(const GridNeighbourhood& g, bool dense,
                BackwardSchedule sched = BackwardSchedule::automatic) {
    if (dense)
      dense_masked_attention_backward(g, s, scale, q(), k(), v(), qkv_stride, out.data(),
                                      dout.data(), out_stride, lse.data(), dq(), dk(), dv(),
                                      qkv_stride);
    else
      neighbourhood_attention_backward(g, s, scale, q(), k(), v(), qkv_stride, out.data(),
                                       dout.data(), out_stride, lse.data(), dq(), dk(), dv(),
                                       qkv_stride, sched);
  }
};

// Compares the H*dh used columns of rows of two strided buffers:
// |a - b| <= tol * (|b| + max|b| / 10 + 1). Inputs are O(1), so the floor is tol in absolute terms;
// it covers gradients that are exactly zero (dq at radius 0) where the dense side leaves noise.
void expect_close(const std::vector<float>& a, const std::vector<float>& b, int64_t rows,
                  int64_t stride, int64_t offset, int64_t width, float tol, const char* what) {
  float ref_max = 0.0f;
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t e = 0; e < width; ++e)
      ref_max = std::max(ref_max, std::abs(b[static_cast<size_t>(r * stride + offset + e)]));
  int failures = 0;
  for (int64_t r = 0; r < rows && failures < 5; ++r)
    for (int64_t e = 0; e < width; ++e) {
      const size_t i = static_cast<size_t>(r * stride + offset + e);
      const float bound = tol * (std::abs(b[i]) + 0.1f * ref_max + 1.0f);
      if (!(std::abs(a[i] - b[i]) <= bound)) {
        ADD_FAILURE() << what << " row " << r << " col " << e << ": fused " << a[i] << " dense "
                      << b[i] << " (bound " << bound << ")";
        if (++failures >= 5) break;
      }
    }
}

class FusedVsDense : public ::testing::TestWithParam<Case> {};

TEST_P(FusedVsDense, ForwardAndGradientsMatch) {
  const Case c = GetParam();
  const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius);
  Buffers fused(c), dense(c);
  fused.forward(g, false);
  dense.forward(g, true);
  const int64_t rows = static_cast<int64_t>(c.batch) * c.X * c.Y;
  const float tol = 1e-5f;
  expect_close(fused.out, dense.out, rows, fused.out_stride, 0, fused.w(), tol, "out");
  expect_close(fused.lse, dense.lse, rows, c.heads, 0, c.heads, tol, "lse");

  // Each side's backward from its own forward results.
  fused.backward(g, false, BackwardSchedule::per_sample);
  dense.backward(g, true);
  const int64_t w = fused.w();
  expect_close(fused.dqkv, dense.dqkv, rows, fused.qkv_stride, 0, w, tol, "dq");
  expect_close(fused.dqkv, dense.dqkv, rows, fused.qkv_stride, w, w, tol, "dk");
  expect_close(fused.dqkv, dense.dqkv, rows, fused.qkv_stride, 2 * w, w, tol, "dv");

  // The padding columns of the fused dQKV buffer are left untouched.
  for (int64_t r = 0; r < rows; ++r)
    for (int64_t e = 3 * w; e < fused.qkv_stride; ++e)
      EXPECT_EQ(fused.dqkv[static_cast<size_t>(r * fused.qkv_stride + e)], 0.0f);

  // The flat schedule is bit-identical to the per-sample one.
  std::vector<float> per_sample = fused.dqkv;
  std::fill(fused.dqkv.begin(), fused.dqkv.end(), 0.0f);
  fused.backward(g, false, BackwardSchedule::flat);
  EXPECT_EQ(0, std::memcmp(per_sample.data(), fused.dqkv.data(), per_sample.size() * sizeof(float)));
}

INSTANTIATE_TEST_SUITE_P(
    Grids, FusedVsDense,
    ::testing::Values(Case{1, 1, 1, 2, 2, 16, 0}, Case{1, 1, 2, 1, 1, 5, 3},
                      Case{2, 3, 1, 3, 2, 16, 0}, Case{2, 3, 2, 2, 3, 5, 7},
                      Case{4, 4, 1, 2, 4, 16, 0}, Case{4, 4, 2, 3, 2, 32, 5},
                      Case{7, 7, 1, 2, 4, 16, 4}, Case{7, 7, 2, 2, 1, 64, 0},
                      Case{7, 7, 1, 3, 3, 5, 1}, Case{10, 10, 1, 3, 4, 16, 0},
                      Case{10, 10, 1, 2, 4, 32, 8}, Case{10, 10, 2, 2, 2, 24, 0},
                      Case{10, 10, 2, 5, 4, 16, 2}, Case{3, 10, 1, 2, 2, 8, 0},
                      Case{10, 10, 4, 2, 2, 16, 0},  // 81 keys: several 16-key chunks
                      Case{6, 5, 0, 2, 2, 16, 0},    // radius 0: attends to itself only
                      // every vector path: H dividing 16 (1, 8, 16) groups whole tokens per
                      // chunk; H = 3, 5, 6 chunks straddle tokens; N * H not a multiple of 16
                      Case{7, 7, 1, 2, 1, 32, 0}, Case{5, 3, 2, 2, 8, 16, 3},
                      Case{3, 3, 1, 2, 16, 16, 0}, Case{7, 7, 1, 2, 3, 16, 0},
                      Case{4, 5, 2, 2, 5, 32, 4}, Case{10, 10, 1, 2, 6, 64, 0},
                      Case{9, 7, 1, 3, 4, 64, 1},
                      // the critic's and the actor's radius-3 stencils (up to 49 keys per
                      // query), and N not a multiple of a chunk's tokens
                      Case{10, 10, 3, 2, 4, 16, 0}, Case{10, 10, 3, 2, 2, 16, 3},
                      Case{7, 9, 3, 2, 4, 16, 0}, Case{5, 3, 3, 2, 2, 16, 0},
                      Case{6, 7, 3, 2, 1, 16, 2}, Case{9, 9, 3, 2, 4, 32, 0}),
    [](const ::testing::TestParamInfo<Case>& param_info) { return case_name(param_info.param); });

// The fused kernels on spread-out stencils (any key table works; these are the any-bin network's).
TEST(FusedVsDense, SpacedStencilsMatch) {
  for (const auto& [c, s] : {std::pair{Case{12, 12, 2, 2, 4, 16, 0}, 2.5f}, std::pair{Case{9, 11, 1, 2, 3, 16, 1}, 1.6f},
                             std::pair{Case{10, 10, 3, 2, 4, 16, 0}, 3.0f}}) {
    const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius, s);
    Buffers fused(c), dense(c);
    fused.forward(g, false);
    dense.forward(g, true);
    const int64_t rows = static_cast<int64_t>(c.batch) * c.X * c.Y, w = fused.w();
    expect_close(fused.out, dense.out, rows, fused.out_stride, 0, w, 1e-5f, "out");
    fused.backward(g, false, BackwardSchedule::per_sample);
    dense.backward(g, true);
    expect_close(fused.dqkv, dense.dqkv, rows, fused.qkv_stride, 0, 3 * w, 1e-5f, "dqkv");
  }
}

// Forward sanity with a closed form: equal keys give a uniform average of the neighbours' values.
TEST(NeighbourhoodAttention, EqualKeysAverageValues) {
  const GridNeighbourhood g = make_grid_neighbourhood(5, 4, 1);
  Buffers b(Case{5, 4, 1, 1, 2, 16, 0});
  const int64_t w = b.w();
  for (int n = 0; n < 20; ++n)
    for (int64_t e = 0; e < w; ++e) b.qkv[static_cast<size_t>(n * b.qkv_stride + w + e)] = 0.5f;
  b.forward(g, false);
  for (int n = 0; n < 20; ++n)
    for (int64_t e = 0; e < w; ++e) {
      double mean = 0.0;
      const int c = g.counts[static_cast<size_t>(n)];
      for (int i = 0; i < c; ++i) {
        const int m = g.keys[static_cast<size_t>(n * g.max_keys + i)];
        mean += b.qkv[static_cast<size_t>(m * b.qkv_stride + 2 * w + e)];
      }
      EXPECT_NEAR(b.out[static_cast<size_t>(n * b.out_stride + e)], mean / c, 1e-5);
    }
}

// ------------------------------------------------------------------ finite differences

// Loss L = sum(out * R) evaluated independently in double, straight from grid coordinates.
double loss_double(const Case& c, const std::vector<double>& qkv, int64_t qs,
                   const std::vector<float>& R, int64_t os, double scale) {
  const int N = c.X * c.Y, H = c.heads, d = c.head_dim;
  const int64_t w = static_cast<int64_t>(H) * d;
  double L = 0.0;
  std::vector<double> sc(static_cast<size_t>(N));
  for (int b = 0; b < c.batch; ++b)
    for (int n = 0; n < N; ++n)
      for (int h = 0; h < H; ++h) {
        const double* qn = &qkv[static_cast<size_t>((b * N + n) * qs + h * d)];
        double mx = -1e300;
        for (int m = 0; m < N; ++m) {
          const bool inside = std::abs(n / c.Y - m / c.Y) <= c.radius &&
                              std::abs(n % c.Y - m % c.Y) <= c.radius;
          if (!inside) {
            sc[static_cast<size_t>(m)] = -1e300;
            continue;
          }
          const double* km = &qkv[static_cast<size_t>((b * N + m) * qs + w + h * d)];
          double dotv = 0.0;
          for (int e = 0; e < d; ++e) dotv += qn[e] * km[e];
          sc[static_cast<size_t>(m)] = scale * dotv;
          mx = std::max(mx, scale * dotv);
        }
        double sum = 0.0;
        for (int m = 0; m < N; ++m) {
          double& x = sc[static_cast<size_t>(m)];
          x = x < -1e299 ? 0.0 : std::exp(x - mx);
          sum += x;
        }
        for (int e = 0; e < d; ++e) {
          double o = 0.0;
          for (int m = 0; m < N; ++m)
            o += sc[static_cast<size_t>(m)] *
                 qkv[static_cast<size_t>((b * N + m) * qs + 2 * w + h * d + e)];
          L += o / sum * R[static_cast<size_t>((b * N + n) * os + h * d + e)];
        }
      }
  return L;
}

// The fused backward against central differences of the double-precision loss: every entry of
// q, k and v of a small problem with border tokens. Fails if any term of the backward is wrong
// (e.g. with the delta term dropped the dq / dk errors are O(1), far above the tolerance).
TEST(NeighbourhoodAttention, BackwardMatchesDoubleFiniteDifferences) {
  for (const Case c : {Case{3, 4, 1, 2, 2, 5, 2}, Case{4, 3, 2, 1, 2, 16, 0}}) {
    const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius);
    Buffers b(c, 11);
    b.forward(g, false);
    b.backward(g, false);  // dout = R
    std::vector<double> qkv(b.qkv.begin(), b.qkv.end());
    const double eps = 1e-5;
    double max_grad = 0.0;
    for (float x : b.dqkv) max_grad = std::max(max_grad, static_cast<double>(std::abs(x)));
    const int64_t rows = static_cast<int64_t>(c.batch) * c.X * c.Y;
    int checked = 0;
    for (int64_t r = 0; r < rows; ++r)
      for (int64_t e = 0; e < 3 * b.w(); ++e) {
        const size_t i = static_cast<size_t>(r * b.qkv_stride + e);
        const double saved = qkv[i];
        qkv[i] = saved + eps;
        const double lp = loss_double(c, qkv, b.qkv_stride, b.dout, b.out_stride, b.scale);
        qkv[i] = saved - eps;
        const double lm = loss_double(c, qkv, b.qkv_stride, b.dout, b.out_stride, b.scale);
        qkv[i] = saved;
        const double fd = (lp - lm) / (2 * eps);
        ASSERT_NEAR(b.dqkv[i], fd, 1e-4 * (std::abs(fd) + max_grad))
            << "row " << r << " col " << e << " (" << (e / b.w() == 0 ? "q" : e / b.w() == 1 ? "k" : "v")
            << ")";
        ++checked;
      }
    EXPECT_EQ(checked, rows * 3 * b.w());
  }
}

// Central differences of the fused float forward itself (no independent reference involved).
TEST(NeighbourhoodAttention, BackwardMatchesFloatFiniteDifferences) {
  const Case c{5, 5, 1, 2, 2, 16, 0};
  const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius);
  Buffers b(c, 5);
  b.forward(g, false);
  b.backward(g, false);
  auto loss = [&](Buffers& t) {
    t.forward(g, false);
    double L = 0.0;
    for (size_t i = 0; i < t.out.size(); ++i) L += static_cast<double>(t.out[i]) * t.dout[i];
    return L;
  };
  std::mt19937 rng(3);
  std::uniform_int_distribution<int64_t> pick(0, static_cast<int64_t>(b.qkv.size()) - 1);
  double max_grad = 0.0;
  for (float x : b.dqkv) max_grad = std::max(max_grad, static_cast<double>(std::abs(x)));
  Buffers t = b;
  const float eps = 1e-2f;
  for (int trial = 0; trial < 200; ++trial) {
    const size_t i = static_cast<size_t>(pick(rng));
    const float saved = t.qkv[i];
    t.qkv[i] = saved + eps;
    const double lp = loss(t);
    t.qkv[i] = saved - eps;
    const double lm = loss(t);
    t.qkv[i] = saved;
    const double fd = (lp - lm) / (2.0 * eps);
    EXPECT_NEAR(b.dqkv[i], fd, 2e-3 * (std::abs(fd) + max_grad)) << "index " << i;
  }
}

// ------------------------------------------------------------------ determinism and errors

TEST(NeighbourhoodAttention, DeterministicAcrossRunsAndThreadCounts) {
  const Case c{10, 10, 1, 16, 4, 16, 0};
  const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius);
  auto run = [&](int threads) {
#ifdef _OPENMP
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
#else
    (void)threads;
#endif
    Buffers b(c, 21);
    b.forward(g, false);
    b.backward(g, false);
#ifdef _OPENMP
    omp_set_num_threads(before);
#endif
    std::vector<float> all = b.out;
    all.insert(all.end(), b.lse.begin(), b.lse.end());
    all.insert(all.end(), b.dqkv.begin(), b.dqkv.end());
    return all;
  };
  const std::vector<float> a = run(2), b = run(2), c1 = run(1), c3 = run(3);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(0, std::memcmp(a.data(), b.data(), a.size() * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(a.data(), c1.data(), a.size() * sizeof(float)));
  EXPECT_EQ(0, std::memcmp(a.data(), c3.data(), a.size() * sizeof(float)));
}

// Large, 64-byte aligned gradient buffers are written with streaming stores (see the kernel);
// the values must be bit-identical to those of the regular stores used for a misaligned buffer.
TEST(NeighbourhoodAttention, StreamingGradientStoresMatchRegularStores) {
  const Case c{10, 10, 1, 224, 4, 16, 0};  // 3 * B * N * H * dh floats = 17.2 MB >= 16 MiB
  const GridNeighbourhood g = make_grid_neighbourhood(c.X, c.Y, c.radius);
  Buffers b(c, 9);
  b.forward(g, false);
  const size_t n = b.dqkv.size();
  struct Free {
    void operator()(float* x) const { std::free(x); }
  };
  std::unique_ptr<float, Free> block(
      static_cast<float*>(std::aligned_alloc(64, (n + 16) * sizeof(float))));
  ASSERT_TRUE(block);
  auto run = [&](float* dst) {
    std::fill(dst, dst + n, 0.0f);
    neighbourhood_attention_backward(g, b.s, b.scale, b.q(), b.k(), b.v(), b.qkv_stride,
                                     b.out.data(), b.dout.data(), b.out_stride, b.lse.data(), dst,
                                     dst + b.w(), dst + 2 * b.w(), b.qkv_stride);
    return std::vector<float>(dst, dst + n);
  };
  const std::vector<float> streamed = run(block.get());       // aligned: streaming stores
  const std::vector<float> regular = run(block.get() + 1);    // misaligned: regular stores
  EXPECT_EQ(0, std::memcmp(streamed.data(), regular.data(), n * sizeof(float)));
}

TEST(NeighbourhoodAttention, RejectsInconsistentArguments) {
  const GridNeighbourhood g = make_grid_neighbourhood(3, 3, 1);
  std::vector<float> buf(9 * 3 * 8, 0.0f), out(9 * 8), lse(9 * 2);
  const float* p = buf.data();
  EXPECT_THROW(neighbourhood_attention_forward(g, {1, 8, 2, 4}, 1.0f, p, p + 8, p + 16, 24,
                                               out.data(), 8, lse.data()),
               std::invalid_argument);  // tokens != grid
  EXPECT_THROW(neighbourhood_attention_forward(g, {1, 9, 2, 4}, 1.0f, p, p + 8, p + 16, 7,
                                               out.data(), 8, lse.data()),
               std::invalid_argument);  // stride too small
  EXPECT_THROW(neighbourhood_attention_forward(g, {1, 9, 0, 4}, 1.0f, p, p + 8, p + 16, 24,
                                               out.data(), 8, lse.data()),
               std::invalid_argument);  // no heads
  EXPECT_NO_THROW(neighbourhood_attention_forward(g, {0, 9, 2, 4}, 1.0f, p, p + 8, p + 16, 24,
                                                  out.data(), 8, lse.data()));  // empty batch
}

}  // namespace
