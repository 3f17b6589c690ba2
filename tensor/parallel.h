// grevit::tensor::parallel_for: an OpenMP loop that opens a parallel region only where one helps.
//
// libgomp starts a team, takes a lock and makes a futex call for every region it opens, even a
// region that is inactive (an `if` clause that is false) or nested inside another one, where it
// runs on one thread anyway: a few microseconds each, and on a virtual machine the system call
// costs more. The ops run thousands of such small loops per training step, and inside a chunk of
// autograd::batch_parallel every loop is nested. So a loop runs as a plain loop unless it is
// worth splitting, more than one thread is allowed, and this thread is not already inside a
// parallel region. Every iteration must be independent of the others (any order gives the same
// result), as in any `omp parallel for`.
#pragma once

#include <cstdint>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace grevit::tensor {

// Whether a loop that is worth splitting should open a region here.
inline bool open_parallel_region(bool worth_splitting) {
#ifdef _OPENMP
  return worth_splitting && omp_get_max_threads() > 1 && !omp_in_parallel();
#else
  (void)worth_splitting;
  return false;
#endif
}

// body(i) for i in [0, n): split statically over the threads when open_parallel_region says so.
template <class Body>
void parallel_for(int64_t n, bool worth_splitting, const Body& body) {
  if (n > 1 && open_parallel_region(worth_splitting)) {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < n; ++i) body(i);
    return;
  }
  for (int64_t i = 0; i < n; ++i) body(i);
}

}  // namespace grevit::tensor
