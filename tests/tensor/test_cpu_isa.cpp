// Run-time instruction-set dispatch (tensor/cpu_isa.h): the chosen build, and the three builds
// of tensor/ops.cpp computing the same ops.
#include <gtest/gtest.h>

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
#endif

}  // namespace
