// Optimisers over a list of parameters, and gradient-norm clipping.
#pragma once

#include <vector>

#include "nn/module.h"
#include "nn/optimizer.h"

namespace grevit::nn {

struct AdamOptions {
  float lr = 1e-3f;
  float beta1 = 0.9f;
  float beta2 = 0.999f;
  float eps = 1e-8f;
  // Adam: L2 penalty added to the gradient. AdamW: decoupled decay p -= lr * wd * p.
  float weight_decay = 0.0f;
  bool decoupled = false;
};

// Adam (Kingma & Ba) with bias correction; AdamW (Loshchilov & Hutter) when decoupled.
// Parameters without a gradient this step are left untouched.
class Adam : public Optimizer {
 public:
  Adam(std::vector<Variable> params, AdamOptions options);
  // Parameter groups: each group's lr and weight decay, where set, replace the options' for its
  // parameters (the moments, state() and load_state run over the groups' parameters in order).
  Adam(const std::vector<ParamGroup>& groups, AdamOptions options);
  void step() override;
  void zero_grad() override;
  int64_t steps() const { return t_; }
  // The options; options().lr is the rate of every group without an lr of its own (a plain
  // parameter list is one such group), read at each step.
  AdamOptions& options() { return options_; }

  size_t group_count() const override { return groups_.size(); }
  float group_lr(size_t group) const override;
  void set_group_lr(size_t group, float lr) override;

  // Moments and step count, for checkpoints: "m.<i>", "v.<i>" and "t" (one element).
  NamedTensors state() const;
  // Refuses state of another size or shape, naming the tensor and `origin`.
  void load_state(const std::map<std::string, Tensor>& values, const std::string& origin);

 private:
  struct Group {
    std::optional<float> lr, weight_decay;
  };
  void init_moments();
  std::vector<Variable> params_;
  std::vector<size_t> group_of_;  // the group of each parameter
  std::vector<Group> groups_;
  std::vector<Tensor> m_, v_;
  AdamOptions options_;
  int64_t t_ = 0;
};

class AdamW : public Adam {
 public:
  AdamW(std::vector<Variable> params, AdamOptions options)
      : Adam(std::move(params), (options.decoupled = true, options)) {}
  AdamW(const std::vector<ParamGroup>& groups, AdamOptions options)
      : Adam(groups, (options.decoupled = true, options)) {}
};

// Scales all gradients so their joint L2 norm is at most max_norm; returns the norm before.
float clip_grad_norm(const std::vector<Variable>& params, float max_norm);

}  // namespace grevit::nn
