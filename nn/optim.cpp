#include "nn/optim.h"

#include <cmath>
#include <stdexcept>
#include <string>

namespace grevit::nn {

namespace {
// Optimisers refuse an undefined parameter, and a repeated one (it would be stepped twice).
void check_parameters(const std::vector<Variable>& params, const char* who) {
  for (size_t i = 0; i < params.size(); ++i) {
    if (!params[i].defined())
      throw std::invalid_argument(std::string(who) + ": parameter " + std::to_string(i) + " is an undefined Variable");
    for (size_t j = 0; j < i; ++j)
      if (params[j].id() == params[i].id())
        throw std::invalid_argument(std::string(who) + ": parameter " + std::to_string(i) +
                                    " is the same Variable as parameter " + std::to_string(j) +
                                    "; it would be updated twice per step");
  }
}
}  // namespace

namespace detail {
FlatGroups flatten_groups(const std::vector<ParamGroup>& groups, const char* who) {
  FlatGroups flat;
  for (size_t g = 0; g < groups.size(); ++g)
    for (const Variable& p : groups[g].params) {
      flat.params.push_back(p);
      flat.group_of.push_back(g);
    }
  check_parameters(flat.params, who);
  return flat;
}

void check_group_index(size_t group, size_t count, const char* who) {
  if (group >= count)
    throw std::out_of_range(std::string(who) + ": parameter group " + std::to_string(group) + " does not exist (" +
                            std::to_string(count) + " groups)");
}
}  // namespace detail

Adam::Adam(std::vector<Variable> params, AdamOptions options)
    : params_(std::move(params)), group_of_(params_.size(), 0), groups_(1), options_(options) {
  check_parameters(params_, "Adam");
  init_moments();
}

Adam::Adam(const std::vector<ParamGroup>& groups, AdamOptions options) : options_(options) {
  detail::FlatGroups flat = detail::flatten_groups(groups, "Adam");
  params_ = std::move(flat.params);
  group_of_ = std::move(flat.group_of);
  for (const ParamGroup& g : groups) groups_.push_back({g.lr, g.weight_decay});
  init_moments();
}

void Adam::init_moments() {
  for (const Variable& p : params_) {
    m_.push_back(Tensor::zeros(p.shape()));
    v_.push_back(Tensor::zeros(p.shape()));
  }
}

float Adam::group_lr(size_t group) const {
  detail::check_group_index(group, groups_.size(), "Adam::group_lr");
  return groups_[group].lr.value_or(options_.lr);
}

void Adam::set_group_lr(size_t group, float lr) {
  detail::check_group_index(group, groups_.size(), "Adam::set_group_lr");
  groups_[group].lr = lr;
}

void Adam::step() {
  ++t_;
  const float b1 = options_.beta1, b2 = options_.beta2;
  const float c1 = 1.0f - std::pow(b1, static_cast<float>(t_));
  const float c2 = 1.0f - std::pow(b2, static_cast<float>(t_));
  for (size_t i = 0; i < params_.size(); ++i) {
    Variable& p = params_[i];
    if (!p.has_grad()) continue;
    const Group& group = groups_[group_of_[i]];
    const float lr = group.lr.value_or(options_.lr);
    const float weight_decay = group.weight_decay.value_or(options_.weight_decay);
    float* w = p.update_in_place();  // counts as a write: graphs that saved the old value refuse their backward
    const float* g = p.grad().data();
    float* m = m_[i].data();
    float* v = v_[i].data();
    const int64_t n = p.value().numel();
    for (int64_t j = 0; j < n; ++j) {
      float gj = g[j];
      if (weight_decay != 0.0f && !options_.decoupled) gj += weight_decay * w[j];
      m[j] = b1 * m[j] + (1.0f - b1) * gj;
      v[j] = b2 * v[j] + (1.0f - b2) * gj * gj;
      if (options_.decoupled && weight_decay != 0.0f) w[j] -= lr * weight_decay * w[j];
      w[j] -= lr * (m[j] / c1) / (std::sqrt(v[j] / c2) + options_.eps);
    }
  }
}

void Adam::zero_grad() {
  for (Variable& p : params_) p.zero_grad();
}

NamedTensors Adam::state() const {
  NamedTensors out;
  for (size_t i = 0; i < params_.size(); ++i) {
    out.emplace_back("m." + std::to_string(i), m_[i]);
    out.emplace_back("v." + std::to_string(i), v_[i]);
  }
  // float holds integers exactly up to 2^24 steps; checkpoints store the count as two halves.
  out.emplace_back("t", Tensor::from_vector({2}, {static_cast<float>(t_ >> 20), static_cast<float>(t_ & 0xFFFFF)}));
  return out;
}

void Adam::load_state(const std::map<std::string, Tensor>& values, const std::string& origin) {
  auto fetch = [&](const std::string& name, const Shape& shape) -> const Tensor& {
    auto it = values.find(name);
    if (it == values.end()) throw std::runtime_error(origin + ": optimiser tensor '" + name + "' is missing");
    if (it->second.shape() != shape)
      throw std::runtime_error(origin + ": optimiser tensor '" + name + "' has shape " +
                               tensor::shape_string(it->second.shape()) + ", expected " + tensor::shape_string(shape));
    return it->second;
  };
  for (size_t i = 0; i < params_.size(); ++i) {
    m_[i] = fetch("m." + std::to_string(i), params_[i].shape()).clone();
    v_[i] = fetch("v." + std::to_string(i), params_[i].shape()).clone();
  }
  const Tensor& t = fetch("t", {2});
  t_ = (static_cast<int64_t>(t.data()[0]) << 20) + static_cast<int64_t>(t.data()[1]);
}

float clip_grad_norm(const std::vector<Variable>& params, float max_norm) {
  check_parameters(params, "clip_grad_norm");
  double total = 0.0;
  for (const Variable& p : params)
    if (p.has_grad()) {
      const float* g = p.grad().data();
      for (int64_t j = 0; j < p.grad().numel(); ++j) total += static_cast<double>(g[j]) * g[j];
    }
  const float norm = static_cast<float>(std::sqrt(total));
  if (norm > max_norm && norm > 0.0f) {
    const float scale = max_norm / norm;
    for (const Variable& p : params)
      if (p.has_grad()) {
        // Leaf gradients own their buffers (autograd keeps them private), so scaling in place is safe.
        float* g = p.mutable_grad().data();
        for (int64_t j = 0; j < p.grad().numel(); ++j) g[j] *= scale;
      }
  }
  return norm;
}

}  // namespace grevit::nn
