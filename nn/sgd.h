// Stochastic gradient descent with momentum, Nesterov momentum and weight decay, with the
// update rule of PyTorch's torch.optim.SGD so that results carry over:
//   g = grad + weight_decay * p
//   b = g on the first step, momentum * b + (1 - dampening) * g after
//   p -= lr * (nesterov ? g + momentum * b : b)         (momentum 0: p -= lr * g)
#pragma once

#include <map>
#include <string>
#include <vector>

#include "nn/optimizer.h"

namespace grevit::nn {

struct SGDOptions {
  float lr = 1e-2f;
  float momentum = 0.0f;
  float dampening = 0.0f;
  float weight_decay = 0.0f;
  bool nesterov = false;  // needs momentum > 0 and dampening 0, as in PyTorch
};

class SGD : public Optimizer {
 public:
  SGD(std::vector<Variable> params, SGDOptions options);
  // Groups' lr and weight decay, where set, replace the options' for their parameters.
  SGD(const std::vector<ParamGroup>& groups, SGDOptions options);
  // Parameters without a gradient this step are left untouched (their momentum too).
  void step() override;
  void zero_grad() override;
  SGDOptions& options() { return options_; }

  size_t group_count() const override { return groups_.size(); }
  float group_lr(size_t group) const override;
  void set_group_lr(size_t group, float lr) override;

  // The momentum buffers, for checkpoints: "momentum.<i>" for each parameter that has one.
  NamedTensors state() const;
  // Refuses a buffer of the wrong shape or for a parameter that does not exist, naming `origin`.
  void load_state(const std::map<std::string, Tensor>& values, const std::string& origin);

 private:
  struct Group {
    std::optional<float> lr, weight_decay;
  };
  void check_options() const;
  std::vector<Variable> params_;
  std::vector<size_t> group_of_;
  std::vector<Group> groups_;
  std::vector<Tensor> momentum_;  // undefined until a parameter's first step with momentum
  SGDOptions options_;
};

}  // namespace grevit::nn
