#include "nn/lr_schedule.h"

#include <cmath>
#include <stdexcept>
#include <string>
#include <utility>

namespace grevit::nn {

LrSchedule step_decay(int64_t step_size, float gamma) {
  if (step_size < 1) throw std::invalid_argument("step_decay: step_size must be positive, got " + std::to_string(step_size));
  return [step_size, gamma](int64_t step) {
    return static_cast<float>(std::pow(static_cast<double>(gamma), static_cast<double>(step / step_size)));
  };
}

LrSchedule cosine_decay(int64_t total_steps, float min_factor) {
  if (total_steps < 1)
    throw std::invalid_argument("cosine_decay: total_steps must be positive, got " + std::to_string(total_steps));
  return [total_steps, min_factor](int64_t step) {
    const double t = static_cast<double>(std::min(step, total_steps)) / static_cast<double>(total_steps);
    return static_cast<float>(min_factor + (1.0 - min_factor) * 0.5 * (1.0 + std::cos(3.14159265358979323846 * t)));
  };
}

LrSchedule linear_warmup(int64_t warmup_steps, LrSchedule after) {
  if (warmup_steps < 0)
    throw std::invalid_argument("linear_warmup: warmup_steps must be non-negative, got " + std::to_string(warmup_steps));
  return [warmup_steps, after = std::move(after)](int64_t step) {
    if (step < warmup_steps) return static_cast<float>(step + 1) / static_cast<float>(warmup_steps);
    return after ? after(step - warmup_steps) : 1.0f;
  };
}

LrScheduler::LrScheduler(Optimizer& optimizer, LrSchedule schedule) : optimizer_(optimizer), schedule_(std::move(schedule)) {
  if (!schedule_) throw std::invalid_argument("LrScheduler: the schedule is empty");
  for (size_t g = 0; g < optimizer_.group_count(); ++g) base_.push_back(optimizer_.group_lr(g));
  apply();
}

void LrScheduler::step() {
  ++step_;
  apply();
}

void LrScheduler::apply() {
  const float f = schedule_(step_);
  for (size_t g = 0; g < base_.size(); ++g) optimizer_.set_group_lr(g, base_[g] * f);
}

}  // namespace grevit::nn
