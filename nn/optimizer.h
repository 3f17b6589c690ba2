// What every optimiser offers (a step, zero_grad, and a learning rate per parameter group), so
// that learning-rate schedules (nn/lr_schedule.h) drive Adam and SGD alike.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "nn/module.h"

namespace grevit::nn {

// Parameters that share a learning rate and a weight decay; an unset field takes the
// optimiser's option. E.g. no weight decay on biases and norms:
//   Adam({{decayed}, {not_decayed, std::nullopt, 0.0f}}, {.lr = 3e-4f, .weight_decay = 0.1f})
// (decayed and not_decayed being std::vector<Variable>; with single Variables in braces, spell
// the type, std::vector<ParamGroup>{{{a}}, {{b}}}, which would otherwise read as a Variable list.)
struct ParamGroup {
  std::vector<Variable> params = {};
  std::optional<float> lr = std::nullopt;
  std::optional<float> weight_decay = std::nullopt;
};

class Optimizer {
 public:
  virtual ~Optimizer() = default;
  virtual void step() = 0;
  virtual void zero_grad() = 0;
  // One group per ParamGroup given at construction (one in all for a plain parameter list).
  virtual size_t group_count() const = 0;
  // The rate a group steps with now; set_group_lr fixes it from then on (a schedule's way in).
  virtual float group_lr(size_t group) const = 0;
  virtual void set_group_lr(size_t group, float lr) = 0;
};

namespace detail {
// The flat parameter list of groups, and each parameter's group; refuses an undefined or a
// repeated parameter (it would be stepped twice) naming `who`, as the plain constructors do.
struct FlatGroups {
  std::vector<Variable> params;
  std::vector<size_t> group_of;
};
FlatGroups flatten_groups(const std::vector<ParamGroup>& groups, const char* who);
void check_group_index(size_t group, size_t count, const char* who);
}  // namespace detail

}  // namespace grevit::nn
