#include "tensor/thread_binding.h"

#include <algorithm>
#include <cstdlib>
#include <stdexcept>

#ifdef _OPENMP
#include <omp.h>
#endif
#ifdef __linux__
#include <pthread.h>
#include <sched.h>
#endif

namespace grevit::tensor {

ThreadBinding parse_thread_binding(std::string_view text) {
  if (text == "auto") return ThreadBinding::automatic;
  if (text == "on") return ThreadBinding::on;
  if (text == "off") return ThreadBinding::off;
  throw std::invalid_argument("'" + std::string(text) + "': expected auto, on or off");
}

const char* thread_binding_name(ThreadBinding binding) {
  switch (binding) {
    case ThreadBinding::automatic: return "auto";
    case ThreadBinding::on: return "on";
    case ThreadBinding::off: return "off";
  }
  return "?";
}

ThreadBinding thread_binding_from_environment(ThreadBinding fallback) {
  const char* value = std::getenv("GREVIT_BIND_THREADS");
  if (value == nullptr || *value == '\0') return fallback;
  try {
    return parse_thread_binding(value);
  } catch (const std::invalid_argument& e) {
    throw std::invalid_argument(std::string("GREVIT_BIND_THREADS ") + e.what());
  }
}

ThreadBindingResult plan_thread_binding(int threads, ThreadBinding mode) {
  ThreadBindingResult result;
  if (mode == ThreadBinding::off) {
    result.reason = "binding off";
    return result;
  }
  for (const char* variable : {"OMP_PROC_BIND", "OMP_PLACES", "GOMP_CPU_AFFINITY"}) {
    const char* value = std::getenv(variable);
    if (value != nullptr && *value != '\0') {
      result.reason = std::string(variable) + " is set: OpenMP's own binding applies";
      return result;
    }
  }
#ifdef __linux__
  if (threads <= 1) {
    result.reason = "one thread";
    return result;
  }
  cpu_set_t mask;
  CPU_ZERO(&mask);
  if (pthread_getaffinity_np(pthread_self(), sizeof mask, &mask) != 0) {
    result.reason = "the thread's CPU mask could not be read";
    return result;
  }
  std::vector<int> allowed;
  for (int cpu = 0; cpu < CPU_SETSIZE; ++cpu)
    if (CPU_ISSET(cpu, &mask)) allowed.push_back(cpu);
  const int cpus = static_cast<int>(allowed.size());
  if (threads > cpus) {
    result.reason = std::to_string(threads) + " threads on " + std::to_string(cpus) + " CPUs: no CPU of its own for each";
    return result;
  }
  if (mode == ThreadBinding::automatic && threads < cpus) {
    result.reason = std::to_string(threads) + " threads on " + std::to_string(cpus) +
                    " CPUs: left to the kernel, which can move a thread to an idle CPU";
    return result;
  }
  // Thread 0 keeps the CPU the caller is on (its data is in that core's cache); the others take
  // the remaining CPUs in order.
  const int here = sched_getcpu();
  if (std::find(allowed.begin(), allowed.end(), here) != allowed.end()) result.cpus.push_back(here);
  for (int cpu : allowed)
    if (cpu != here) result.cpus.push_back(cpu);
  result.cpus.resize(static_cast<size_t>(threads));
  result.bound = true;
  result.reason = std::to_string(threads) + " threads, one per CPU";
  return result;
#else
  (void)threads;
  result.reason = "thread binding needs Linux";
  return result;
#endif
}

bool bind_this_thread(int cpu) {
#ifdef __linux__
  if (cpu < 0 || cpu >= CPU_SETSIZE) return false;
  cpu_set_t one;
  CPU_ZERO(&one);
  CPU_SET(cpu, &one);
  return pthread_setaffinity_np(pthread_self(), sizeof one, &one) == 0;
#else
  (void)cpu;
  return false;
#endif
}

ThreadBindingResult bind_threads(ThreadBinding mode) {
#ifdef _OPENMP
  if (omp_in_parallel()) {
    ThreadBindingResult result;
    result.reason = "called inside a parallel region";
    return result;
  }
  ThreadBindingResult result = plan_thread_binding(omp_get_max_threads(), mode);
  if (!result.bound) return result;
#ifdef __linux__
  cpu_set_t mask;
  CPU_ZERO(&mask);
  pthread_getaffinity_np(pthread_self(), sizeof mask, &mask);
  const int threads = static_cast<int>(result.cpus.size());
  int failures = 0;
#pragma omp parallel num_threads(threads) reduction(+ : failures)
  if (!bind_this_thread(result.cpus[static_cast<size_t>(omp_get_thread_num())])) ++failures;
  if (failures > 0) {
    // Leave no thread half-bound: every thread gets the mask it started with back.
#pragma omp parallel num_threads(threads)
    pthread_setaffinity_np(pthread_self(), sizeof mask, &mask);
    result.bound = false;
    result.cpus.clear();
    result.reason = "the kernel refused a thread's CPU";
  }
#endif
  return result;
#else
  (void)mode;
  ThreadBindingResult result;
  result.reason = "thread binding needs OpenMP";
  return result;
#endif
}

}  // namespace grevit::tensor
