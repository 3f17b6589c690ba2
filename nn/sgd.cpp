#include "nn/sgd.h"

#include <stdexcept>

namespace grevit::nn {

SGD::SGD(std::vector<Variable> params, SGDOptions options)
    : SGD(std::vector<ParamGroup>{ParamGroup{std::move(params), std::nullopt, std::nullopt}}, options) {}

SGD::SGD(const std::vector<ParamGroup>& groups, SGDOptions options) : options_(options) {
  detail::FlatGroups flat = detail::flatten_groups(groups, "SGD");
  params_ = std::move(flat.params);
  group_of_ = std::move(flat.group_of);
  for (const ParamGroup& g : groups) groups_.push_back({g.lr, g.weight_decay});
  momentum_.resize(params_.size());
  check_options();
}

void SGD::check_options() const {
  if (options_.momentum < 0.0f)
    throw std::invalid_argument("SGD: momentum must be non-negative, got " + std::to_string(options_.momentum));
  if (options_.nesterov && (options_.momentum <= 0.0f || options_.dampening != 0.0f))
    throw std::invalid_argument("SGD: Nesterov momentum needs momentum > 0 and dampening 0, got momentum " +
                                std::to_string(options_.momentum) + " and dampening " +
                                std::to_string(options_.dampening));
}

float SGD::group_lr(size_t group) const {
  detail::check_group_index(group, groups_.size(), "SGD::group_lr");
  return groups_[group].lr.value_or(options_.lr);
}

void SGD::set_group_lr(size_t group, float lr) {
  detail::check_group_index(group, groups_.size(), "SGD::set_group_lr");
  groups_[group].lr = lr;
}

void SGD::step() {
  check_options();  // options() is writable between steps
  const float mu = options_.momentum, damp = options_.dampening;
  for (size_t i = 0; i < params_.size(); ++i) {
    Variable& p = params_[i];
    if (!p.has_grad()) continue;
    const Group& group = groups_[group_of_[i]];
    const float lr = group.lr.value_or(options_.lr);
    const float weight_decay = group.weight_decay.value_or(options_.weight_decay);
    const float* g = p.grad().data();
    const int64_t n = p.value().numel();
    const bool first = !momentum_[i].defined();
    if (mu != 0.0f && first) momentum_[i] = Tensor::zeros(p.shape());
    float* w = p.update_in_place();  // counts as a write: graphs that saved the old value refuse their backward
    float* b = mu != 0.0f ? momentum_[i].data() : nullptr;
    for (int64_t j = 0; j < n; ++j) {
      float d = g[j];
      if (weight_decay != 0.0f) d += weight_decay * w[j];
      if (b) {
        b[j] = first ? d : mu * b[j] + (1.0f - damp) * d;
        d = options_.nesterov ? d + mu * b[j] : b[j];
      }
      w[j] -= lr * d;
    }
  }
}

void SGD::zero_grad() {
  for (Variable& p : params_) p.zero_grad();
}

NamedTensors SGD::state() const {
  NamedTensors out;
  for (size_t i = 0; i < params_.size(); ++i)
    if (momentum_[i].defined()) out.emplace_back("momentum." + std::to_string(i), momentum_[i]);
  return out;
}

void SGD::load_state(const std::map<std::string, Tensor>& values, const std::string& origin) {
  std::vector<Tensor> loaded(params_.size());
  for (const auto& [name, t] : values) {
    const std::string prefix = "momentum.";
    size_t index = params_.size();
    if (name.rfind(prefix, 0) == 0) {
      try {
        size_t used = 0;
        index = std::stoul(name.substr(prefix.size()), &used);
        if (used != name.size() - prefix.size()) index = params_.size();
      } catch (const std::exception&) {
        index = params_.size();
      }
    }
    if (index >= params_.size())
      throw std::runtime_error(origin + ": optimiser tensor '" + name + "' is not a momentum buffer of this SGD (" +
                               std::to_string(params_.size()) + " parameters)");
    if (t.shape() != params_[index].shape())
      throw std::runtime_error(origin + ": optimiser tensor '" + name + "' has shape " + tensor::shape_string(t.shape()) +
                               ", expected " + tensor::shape_string(params_[index].shape()));
    loaded[index] = t.clone();
  }
  momentum_ = std::move(loaded);
}

}  // namespace grevit::nn
