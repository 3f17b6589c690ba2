// Run-time instruction-set dispatch (tensor/cpu_isa.h): the chosen build, and the three builds
// of tensor/ops.cpp computing the same ops.
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <vector>
#include <cstdlib>
#include <string>

#include "tensor/cpu_isa.h"
#include "tensor/ops.h"
// The builds' own functions (tensor/ops_builds.h declares the wider ones under this macro).
#if defined(GREVIT_TEST_X86_ISA_VARIANTS)
#define GREVIT_X86_ISA_VARIANTS 1
#endif
#include "tensor/ops_builds.h"
#include "tensor/random.h"


namespace {

using namespace grevit::tensor;

TEST(CpuIsa, TheEnvironmentVariableChoosesANarrowerBuild) {
  const char* requested = std::getenv("GREVIT_CPU_ISA");
  if (requested != nullptr && *requested != '\0')
    EXPECT_EQ(std::string(cpu_isa_name(active_cpu_isa())), requested);
  else
    EXPECT_EQ(active_cpu_isa(), best_supported_cpu_isa());
  EXPECT_LE(static_cast<int>(active_cpu_isa()), static_cast<int>(best_supported_cpu_isa()));
  EXPECT_STREQ(cpu_isa_name(CpuIsa::baseline), "baseline");
  EXPECT_STREQ(cpu_isa_name(CpuIsa::avx2), "avx2");
  EXPECT_STREQ(cpu_isa_name(CpuIsa::avx512), "avx512");
}

#if defined(GREVIT_TEST_X86_ISA_VARIANTS)
// Every build this CPU can run gives the same products, norms and activations up to rounding
// (the wider builds use FMA and other summation orders), and the public op is the chosen build's.
TEST(CpuIsa, TheBuildsAgree) {
  Rng rng(5);
  const Tensor x = randn({37, 70}, rng), w = randn({45, 70}, rng), b = randn({45}, rng);
  const Tensor g = randn({70}, rng), beta = randn({70}, rng);
  const Tensor reference_linear = isa_baseline::linear(x, w, b, Tensor());
  const Tensor reference_norm = isa_baseline::layer_norm(x, g, beta, 1e-5f).y;
  const Tensor reference_gelu = isa_baseline::gelu(x);
  const Tensor reference_softmax = isa_baseline::softmax(x, Tensor());
  const Tensor reference_product = isa_baseline::matmul(x, w, false, true);
  const CpuIsa best = best_supported_cpu_isa();
  auto check = [&](const Tensor& lin, const Tensor& norm, const Tensor& ge, const Tensor& sm, const Tensor& mm) {
    EXPECT_TRUE(allclose(lin, reference_linear, 1e-5f, 1e-4f));
    EXPECT_TRUE(allclose(norm, reference_norm, 1e-5f, 1e-5f));
    EXPECT_TRUE(allclose(ge, reference_gelu, 1e-5f, 1e-6f));
    EXPECT_TRUE(allclose(sm, reference_softmax, 1e-5f, 1e-7f));
    EXPECT_TRUE(allclose(mm, reference_product, 1e-5f, 1e-4f));
  };
  if (best >= CpuIsa::avx2)
    check(isa_avx2::linear(x, w, b, Tensor()), isa_avx2::layer_norm(x, g, beta, 1e-5f).y, isa_avx2::gelu(x),
          isa_avx2::softmax(x, Tensor()), isa_avx2::matmul(x, w, false, true));
  if (best >= CpuIsa::avx512)
    check(isa_avx512::linear(x, w, b, Tensor()), isa_avx512::layer_norm(x, g, beta, 1e-5f).y, isa_avx512::gelu(x),
          isa_avx512::softmax(x, Tensor()), isa_avx512::matmul(x, w, false, true));
  // The public op runs the chosen build: bit for bit its result.
  const Tensor chosen = active_cpu_isa() == CpuIsa::avx512 ? isa_avx512::linear(x, w, b, Tensor())
                        : active_cpu_isa() == CpuIsa::avx2 ? isa_avx2::linear(x, w, b, Tensor())
                                                           : reference_linear;
  EXPECT_EQ(max_abs_diff(linear(x, w, b), chosen), 0.0f);
}

// The AVX-512 build's LayerNorm at d = 16, 32, 64 and 128 sums in one written-out order (each
// row's 16 lane partials over its vectors, then the lanes left to right; FMAs where the code
// says so), the order GCC gave its per-row loop at -O2 and above before that order was written
// out, so the shipped models' results stayed the same bits. Here that order is spelt in scalar
// code (std::fma for each fused step) and compared bit for bit, forward and backward, at the
// build's own optimisation level (the sanitizer build's included).
TEST(CpuIsa, Avx512LayerNormSumsInItsWrittenOrder) {
  if (best_supported_cpu_isa() < CpuIsa::avx512) GTEST_SKIP() << "no AVX-512 on this CPU";
  Rng rng(18);
  for (const int D : {16, 32, 64, 128}) {
    const int R = 37;  // two blocks of 16 and a partial one
    Tensor x = randn({R, D}, rng);
    for (int i = 0; i < R; ++i)
      for (int j = 0; j < D; ++j) x.data()[i * D + j] = x.data()[i * D + j] * (1.0f + 0.5f * (i % 3)) + 0.1f * (i % 4);
    const Tensor gamma = randn({D}, rng), beta = randn({D}, rng), dy = randn({R, D}, rng);
    const LayerNormResult f = isa_avx512::layer_norm(x, gamma, beta, 1e-5f);
    const LayerNormGrads b = isa_avx512::layer_norm_backward(x, gamma, f.mean, f.rstd, dy);
    // In the lanes' order: lane l of row i sums elements l, 16 + l, ... from zero, then the lanes.
    const auto in_order = [&](const auto& element) {
      float lanes[16];
      for (int l = 0; l < 16; ++l) {
        lanes[l] = 0.0f;
        for (int c = 0; c < D / 16; ++c) lanes[l] = element(16 * c + l, lanes[l]);
      }
      float sum = 0.0f;
      for (int l = 0; l < 16; ++l) sum += lanes[l];
      return sum / static_cast<float>(D);
    };
    std::vector<float> dgamma(static_cast<size_t>(D), 0.0f), dbeta(static_cast<size_t>(D), 0.0f);
    for (int i = 0; i < R; ++i) {
      const float* xr = x.data() + i * D;
      const float* gr = dy.data() + i * D;
      const float m = in_order([&](int j, float acc) { return acc + xr[j]; });
      const float var = in_order([&](int j, float acc) {
        const float d = xr[j] - m;
        return std::fma(d, d, acc);
      });
      const float rs = 1.0f / std::sqrt(var + 1e-5f);
      ASSERT_EQ(std::memcmp(&m, f.mean.data() + i, sizeof(float)), 0) << "D " << D << " row " << i;
      ASSERT_EQ(std::memcmp(&rs, f.rstd.data() + i, sizeof(float)), 0) << "D " << D << " row " << i;
      for (int j = 0; j < D; ++j) {
        const float t = (xr[j] - m) * rs;
        const float y = std::fma(t, gamma.data()[j], beta.data()[j]);
        ASSERT_EQ(std::memcmp(&y, f.y.data() + i * D + j, sizeof(float)), 0) << "D " << D << " y " << i << "," << j;
      }
      // The product rounded on its own, as the kernel's is (the compiler may not fuse it into
      // the sum here: a volatile is never contracted).
      const auto rounded_product = [](float a, float c) {
        volatile float p = a * c;
        return static_cast<float>(p);
      };
      const float s1 = in_order([&](int j, float acc) { return acc + rounded_product(gr[j], gamma.data()[j]); });
      const float s2 = in_order([&](int j, float acc) {
        const float gg = rounded_product(gr[j], gamma.data()[j]);
        return std::fma((xr[j] - m) * rs, gg, acc);
      });
      for (int j = 0; j < D; ++j) {
        const float xhat = (xr[j] - m) * rs;
        const float t = std::fma(-xhat, s2, std::fma(gr[j], gamma.data()[j], -s1));
        const float dx = rs * t;
        ASSERT_EQ(std::memcmp(&dx, b.dx.data() + i * D + j, sizeof(float)), 0) << "D " << D << " dx " << i << "," << j;
        dgamma[static_cast<size_t>(j)] = std::fma(xhat, gr[j], dgamma[static_cast<size_t>(j)]);
        dbeta[static_cast<size_t>(j)] += gr[j];
      }
    }
    ASSERT_EQ(std::memcmp(dgamma.data(), b.dgamma.data(), static_cast<size_t>(D) * sizeof(float)), 0) << "D " << D;
    ASSERT_EQ(std::memcmp(dbeta.data(), b.dbeta.data(), static_cast<size_t>(D) * sizeof(float)), 0) << "D " << D;
  }
}
#endif

}  // namespace
