// Data-parallel training over the ranks of an MPI job (mpirun -np N grevit train; parallel/world.h).
//
// Every rank runs its share of the environments and of each update's batch; after the backward
// passes of an update the critic's gradients are summed over the ranks with the deterministic
// all-reduce (in rank order, bucketed) and every rank takes the same optimiser step, so all
// ranks hold the same weights at every step. The sum starts once the whole backward pass is
// done (the autograd engine has no per-parameter hook to start a bucket earlier); its buckets
// are then exchanged and summed in a pipeline (parallel::allreduce_sum).
#pragma once

#include <vector>

#include "bpp/agent/agent.h"
#include "parallel/world.h"

namespace grevit::bpp::agent {

class DataParallel {
 public:
  DataParallel() : world_(parallel::world()) {}
  int rank() const { return world_.rank; }
  int ranks() const { return world_.size; }

  // The reducer GREViTAgent::set_gradient_reducer takes: one all-reduce of one flat buffer
  // holding every parameter's gradient times this rank's sample count, whether it has a gradient,
  // and the count; the sums divided by the total count are the gradients of the whole batch's
  // mean loss, on every rank.
  GREViTAgent::GradientReducer reducer();

  // An update's statistics on this rank (means over its own samples) made the means over every
  // rank's samples of the last reduced update, the same on every rank.
  UpdateStats combine(const UpdateStats& local) const;

  // What the all-reduces cost so far (bytes, seconds, calls).
  const parallel::ReduceStats& reduce_stats() const { return stats_; }

 private:
  bool reduce(const std::vector<nn::Variable>& parameters, int local_samples);

  parallel::World world_;
  double last_weight_ = 1.0;  // this rank's share of the last update's samples
  std::vector<float> flat_;
  parallel::ReduceStats stats_;
};

}  // namespace grevit::bpp::agent
