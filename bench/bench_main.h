// The benchmarks' main: Google Benchmark's, after binding the OpenMP threads as `grevit train`
// does (tensor/thread_binding.h: GREVIT_BIND_THREADS, default auto), so a benchmark times what a
// training run gets. The choice is printed in the context lines and the JSON's "context".
#pragma once

#include <benchmark/benchmark.h>

#include <cstdio>
#include <stdexcept>
#include <string>

#include "tensor/thread_binding.h"

namespace grevit_bench {

inline int run_benchmarks(int argc, char** argv) {
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 1;
  grevit::tensor::ThreadBinding mode;
  try {
    mode = grevit::tensor::thread_binding_from_environment(grevit::tensor::ThreadBinding::automatic);
  } catch (const std::invalid_argument& e) {
    std::fprintf(stderr, "error: %s\n", e.what());
    return 2;
  }
  const grevit::tensor::ThreadBindingResult bound = grevit::tensor::bind_threads(mode);
  std::string cpus;
  for (size_t i = 0; i < bound.cpus.size(); ++i) {
    if (i > 0) cpus += ',';
    cpus += std::to_string(bound.cpus[i]);
  }
  benchmark::AddCustomContext("thread_binding", std::string(grevit::tensor::thread_binding_name(mode)) + ": " +
                                                    (bound.bound ? "CPUs " + cpus : "not bound, " + bound.reason));
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}

}  // namespace grevit_bench

#define GREVIT_BENCHMARK_MAIN() \
  int main(int argc, char** argv) { return grevit_bench::run_benchmarks(argc, argv); }
