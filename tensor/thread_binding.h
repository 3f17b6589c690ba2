// grevit::tensor::bind_threads: one CPU for each OpenMP thread, so the kernel cannot stack them.
//
// With as many threads as CPUs and another process busy on one of them, Linux puts both of a
// two-thread team on the free CPU most of the time (163 of 200 samples of `ps -L -o psr` during
// a TAC update beside a loop pinned to the second CPU): the team then shares one core where one
// and a half are there to take, and every parallel region waits for the thread that is not
// running. Bound one thread per CPU, the team keeps its own core and half of the busy one
// (docs/speed.md, "On a shared machine"). With fewer threads than CPUs binding would instead keep
// a thread on a busy CPU while another CPU is idle, so `automatic` binds only a team as large as
// the CPUs the process may use.
//
// It pays only where work goes to the threads as they come free (autograd::batch_parallel's
// chunks, eval's sequences): work dealt out in equal shares leaves the bound thread on the busy
// core with its whole share at half speed. Binding changes no result: every parallel loop in
// grevit gives the same answer on any thread. It is the programs' choice (grevit train, grevit
// eval's workers and the benchmarks bind by default), never the library's: a host application's threads are its own, and a thread it creates later inherits
// the calling thread's one-CPU mask. Linux only; elsewhere nothing is bound.
#pragma once

#include <string>
#include <string_view>
#include <vector>

namespace grevit::tensor {

enum class ThreadBinding {
  off,        // never bind
  automatic,  // bind when the team has exactly as many threads as the process has CPUs
  on,         // bind whenever the team fits the CPUs, one each
};

// "auto", "on" or "off"; anything else throws std::invalid_argument naming the expected values.
ThreadBinding parse_thread_binding(std::string_view text);
const char* thread_binding_name(ThreadBinding binding);

// GREVIT_BIND_THREADS when it is set (throws std::invalid_argument naming the variable when its
// value is not auto, on or off), otherwise `fallback`.
ThreadBinding thread_binding_from_environment(ThreadBinding fallback);

struct ThreadBindingResult {
  bool bound = false;
  std::vector<int> cpus;  // thread i's CPU when bound
  std::string reason;     // why nothing was bound, or what was
};

// The CPUs a team of `threads` would be bound to under `mode`, by the rules of bind_threads
// below (thread 0's first: the CPU the calling thread is on); `bound` false, with the reason,
// where they would not be bound. Binds nothing.
ThreadBindingResult plan_thread_binding(int threads, ThreadBinding mode);

// Binds the calling thread to one CPU; false when the kernel refuses (or off Linux). For a
// program's own worker threads (grevit eval's episode workers), each binding itself to its CPU
// of a plan_thread_binding made by the thread that starts them.
bool bind_this_thread(int cpu);

// Binds thread i of the next OpenMP teams of omp_get_max_threads() threads to its own CPU of the
// calling thread's affinity mask; the calling thread (the team's master, thread 0) keeps the CPU
// it is running on. Nothing is bound, and the reason says why, when the mode is off, when
// OMP_PROC_BIND, OMP_PLACES or GOMP_CPU_AFFINITY is set (OpenMP's own binding is then the
// user's), inside a parallel region, on one thread, when the team is larger than the CPUs, or
// (automatic) smaller than them. Call it again after omp_set_num_threads raises the thread
// count: libgomp starts the new threads with the master's mask.
ThreadBindingResult bind_threads(ThreadBinding mode);

}  // namespace grevit::tensor
