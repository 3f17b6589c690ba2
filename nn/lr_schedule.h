// Learning-rate schedules that drive an optimiser's rates. A schedule is a factor of the step
// count; a scheduler multiplies each parameter group's base rate (its rate when the scheduler
// was made) by it, so groups with different rates keep their ratio:
//   nn::Adam opt(model.parameters(), {.lr = 3e-4f});
//   nn::LrScheduler sched(opt, nn::linear_warmup(100, nn::cosine_decay(900)));
//   for (...) { loss.backward(); opt.step(); opt.zero_grad(); sched.step(); }
#pragma once

#include <cstdint>
#include <functional>
#include <vector>

#include "nn/optimizer.h"

namespace grevit::nn {

// The factor at a step count (0 for the first optimiser step).
using LrSchedule = std::function<float(int64_t step)>;

// gamma^(step / step_size), integer division: the rate drops by gamma every step_size steps.
LrSchedule step_decay(int64_t step_size, float gamma);
// Half a cosine from 1 at step 0 down to min_factor at total_steps, and min_factor after.
LrSchedule cosine_decay(int64_t total_steps, float min_factor = 0.0f);
// (step + 1) / warmup_steps for the first warmup_steps steps, then after(step - warmup_steps);
// after defaults to a constant 1.
LrSchedule linear_warmup(int64_t warmup_steps, LrSchedule after = {});

class LrScheduler {
 public:
  // Records every group's current rate as its base and sets the rates for step 0.
  LrScheduler(Optimizer& optimizer, LrSchedule schedule);
  // Advances one step and sets every group's rate to base * schedule(step).
  void step();
  int64_t steps() const { return step_; }
  float factor() const { return schedule_(step_); }
  const std::vector<float>& base_rates() const { return base_; }

 private:
  void apply();
  Optimizer& optimizer_;
  LrSchedule schedule_;
  std::vector<float> base_;
  int64_t step_ = 0;
};

}  // namespace grevit::nn
