// The bf16 GEMM (tensor/gemm_bf16.h): its rounding, its products against a double-precision
// reference on the rounded inputs, and the linear layers run with it.
#include <gtest/gtest.h>
#include <omp.h>

#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "tensor/gemm_bf16.h"
#include "tensor/ops.h"

namespace grevit::tensor {
namespace {

float bits_float(uint32_t u) {
  float x;
  std::memcpy(&x, &u, sizeof x);
  return x;
}

std::vector<float> random_values(int64_t n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> d(0.0f, 1.0f);
  std::vector<float> v(static_cast<size_t>(n));
  for (auto& x : v) x = d(rng);
  return v;
}

Tensor random_tensor(Shape shape, uint32_t seed) {
  Tensor t = Tensor::empty(shape);
  const auto v = random_values(t.numel(), seed);
  std::memcpy(t.data(), v.data(), v.size() * sizeof(float));
  return t;
}

double rounded(float x) { return from_bf16(to_bf16(x)); }

// Restores the process's precision whatever a test does.
struct PrecisionGuard {
  LinearPrecision saved = linear_precision();
  ~PrecisionGuard() { set_linear_precision(saved); }
};

#define SKIP_WITHOUT_BF16() \
  if (!cpu_has_bf16_dot()) GTEST_SKIP() << "this CPU has no AVX512-BF16"

TEST(Bf16, RoundsToNearestEven) {
  EXPECT_EQ(to_bf16(1.0f), 0x3F80);
  EXPECT_EQ(to_bf16(-2.0f), 0xC000);
  // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even mantissa (1).
  EXPECT_EQ(to_bf16(bits_float(0x3F808000u)), 0x3F80);
  // 1 + 3 * 2^-8 lies halfway between 1 + 2^-7 (odd) and 1 + 2^-6: up to the even one.
  EXPECT_EQ(to_bf16(bits_float(0x3F818000u)), 0x3F82);
  EXPECT_EQ(to_bf16(bits_float(0x3F808001u)), 0x3F81);  // just above halfway: up
  EXPECT_EQ(to_bf16(bits_float(0x00000001u)), 0x0000);  // denormal: zero of its sign
  EXPECT_EQ(to_bf16(bits_float(0x80400000u)), 0x8000);
  EXPECT_EQ(to_bf16(std::numeric_limits<float>::infinity()), 0x7F80);
  EXPECT_TRUE(std::isnan(from_bf16(to_bf16(std::numeric_limits<float>::quiet_NaN()))));
  EXPECT_EQ(from_bf16(0x3F80), 1.0f);
}

// The vector packing (the CPU's own conversion) must agree bit for bit with the scalar
// to_bf16 on every kind of value, in both packing layouts.
TEST(Bf16, VectorPackingMatchesScalarRounding) {
  SKIP_WITHOUT_BF16();
  std::mt19937 rng(7);
  const int64_t R = 37, C = 45;
  std::vector<float> src(static_cast<size_t>(R * C));
  for (auto& x : src) {
    uint32_t u = rng();
    if (u % 7 == 0) u &= 0x807FFFFFu;  // some denormals
    x = bits_float(u);
    if (std::isnan(x)) x = 1.5f;
  }
  // Every half-word of a packed matrix, padding included, against to_bf16 of its source entry
  // (k, j) = src[k * k_stride + j * j_stride].
  auto expect_packed = [&](const char* layout, int64_t reduction, int64_t cols, int64_t k_stride, int64_t j_stride) {
    const Bf16Pairs p = pack_bf16_pairs(src.data(), reduction, cols, k_stride, j_stride);
    ASSERT_EQ(p.pairs, (reduction + 1) / 2) << layout;
    ASSERT_EQ(p.stride % 32, 0) << layout;
    for (int64_t k = 0; k < reduction + 1; ++k)
      for (int64_t j = 0; j < p.stride; ++j) {
        const uint32_t w = p.words[static_cast<size_t>(k / 2 * p.stride + j)];
        const uint16_t got = static_cast<uint16_t>(k % 2 ? w >> 16 : w & 0xFFFFu);
        const uint16_t want =
            k < reduction && j < cols ? to_bf16(src[static_cast<size_t>(k * k_stride + j * j_stride)]) : 0;
        ASSERT_EQ(got, want) << layout << " layout, k " << k << " j " << j;
      }
  };
  expect_packed("rows", R, C, C, 1);     // each reduction row contiguous
  expect_packed("columns", C, R, 1, C);  // each column contiguous along the reduction
}

// C = A B on the bf16-rounded inputs, in double: the kernel's fp32 sums are within a few fp32
// roundings of it; sizes that fill no tile evenly, an odd reduction, and accumulation onto C.
TEST(Bf16, ProductsMatchTheRoundedReference) {
  SKIP_WITHOUT_BF16();
  for (const auto& [M, N, K] : std::vector<std::array<int64_t, 3>>{{1, 1, 1}, {13, 33, 7}, {40, 64, 64}, {25, 100, 129}}) {
    const auto a = random_values(M * K, 1), bt = random_values(N * K, 2), c0 = random_values(M * N, 3);
    // B(k, n) = bt[n * K + k] (a weight's transpose, as the forward pass packs it).
    const Bf16Pairs b = pack_bf16_pairs(bt.data(), K, N, 1, K);
    std::vector<float> c = c0, fresh(static_cast<size_t>(M * N), 99.0f);
    gemm_bf16_rows(M, a.data(), K, b, c.data(), N, true);
    gemm_bf16_rows(M, a.data(), K, b, fresh.data(), N, false);
    // A linear layer's forward in one pass: product + residual + bias.
    const auto bias = random_values(N, 4);
    std::vector<float> fused(static_cast<size_t>(M * N), 7.0f);
    gemm_bf16_rows(M, a.data(), K, b, fused.data(), N, false, bias.data(), c0.data(), N);
    // The same product with A given by its packed transpose.
    const Bf16Pairs at = pack_bf16_pairs(a.data(), K, M, 1, K);
    std::vector<float> packed(static_cast<size_t>(M * N), -5.0f);
    gemm_bf16_packed(at, b, packed.data(), N, false);
    for (int64_t i = 0; i < M; ++i)
      for (int64_t j = 0; j < N; ++j) {
        double ref = 0, mag = 0;
        for (int64_t k = 0; k < K; ++k) {
          const double p = rounded(a[static_cast<size_t>(i * K + k)]) * rounded(bt[static_cast<size_t>(j * K + k)]);
          ref += p;
          mag += std::abs(p);
        }
        const size_t ij = static_cast<size_t>(i * N + j);
        const double tol = 1e-6 * (mag + 1.0);
        ASSERT_NEAR(fresh[ij], ref, tol) << M << "x" << N << "x" << K << " at " << i << "," << j;
        ASSERT_NEAR(packed[ij], ref, tol) << "packed A, " << M << "x" << N << "x" << K;
        ASSERT_NEAR(c[ij], ref + c0[ij], tol + 1e-6 * std::abs(c0[ij])) << "accumulate";
        ASSERT_NEAR(fused[ij], ref + c0[ij] + bias[static_cast<size_t>(j)],
                    tol + 1e-6 * (std::abs(c0[ij]) + std::abs(bias[static_cast<size_t>(j)])))
            << "bias and residual";
      }
  }
}

TEST(Bf16, PrecisionNamesAndRefusals) {
  EXPECT_EQ(parse_linear_precision("fp32"), LinearPrecision::fp32);
  EXPECT_EQ(parse_linear_precision("bf16"), LinearPrecision::bf16);
  EXPECT_THROW(parse_linear_precision("fp16"), std::invalid_argument);
  EXPECT_STREQ(linear_precision_name(LinearPrecision::bf16), "bf16");
  if (!cpu_has_bf16_dot()) {
    PrecisionGuard guard;
    EXPECT_THROW(set_linear_precision(LinearPrecision::bf16), std::runtime_error);
  }
}

// linear and linear_backward with bf16 products: within bf16's rounding of the fp32 results
// (relative error about 2^-8 per operand), and the same bits on one and on two threads.
TEST(Bf16, LinearLayersStayCloseToFp32AndDeterministic) {
  SKIP_WITHOUT_BF16();
  PrecisionGuard guard;
  const Tensor x = random_tensor({700, 64}, 11), w = random_tensor({192, 64}, 12), b = random_tensor({192}, 13);
  const Tensor res = random_tensor({700, 192}, 14), dy = random_tensor({700, 192}, 15);
  set_linear_precision(LinearPrecision::fp32);
  const Tensor y32 = linear(x, w, b, res);
  const LinearGrads g32 = linear_backward(x, w, dy, true, true);
  set_linear_precision(LinearPrecision::bf16);
  auto run = [&](int threads) {
    omp_set_num_threads(threads);
    Tensor y = linear(x, w, b, res);
    LinearGrads g = linear_backward(x, w, dy, true, true);
    omp_set_num_threads(1);
    return std::make_pair(y, g);
  };
  const auto [y1, g1] = run(1);
  const auto [y2, g2] = run(2);
  auto max_rel = [](const Tensor& got, const Tensor& want) {
    double worst = 0, scale = 0;
    for (int64_t i = 0; i < want.numel(); ++i) scale = std::max(scale, std::abs(double(want.data()[i])));
    for (int64_t i = 0; i < want.numel(); ++i)
      worst = std::max(worst, std::abs(double(got.data()[i]) - want.data()[i]) / scale);
    return worst;
  };
  // Sums of 64 to 700 products of unit normals, each operand off by up to 2^-9 relative.
  EXPECT_LT(max_rel(y1, y32), 0.01);
  EXPECT_GT(max_rel(y1, y32), 0.0);  // it really ran in bf16
  EXPECT_LT(max_rel(g1.dx, g32.dx), 0.01);
  EXPECT_LT(max_rel(g1.dweight, g32.dweight), 0.01);
  EXPECT_EQ(max_rel(g1.dbias, g32.dbias), 0.0);  // the bias gradient is a plain fp32 sum
  EXPECT_EQ(std::memcmp(y1.data(), y2.data(), sizeof(float) * y1.numel()), 0);
  EXPECT_EQ(std::memcmp(g1.dx.data(), g2.dx.data(), sizeof(float) * g1.dx.numel()), 0);
  EXPECT_EQ(std::memcmp(g1.dweight.data(), g2.dweight.data(), sizeof(float) * g1.dweight.numel()), 0);
}

}  // namespace
}  // namespace grevit::tensor
