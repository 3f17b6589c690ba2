#include "nn/optim.h"

#include <cmath>
#include <stdexcept>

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

Adam::Adam(std::vector<Variable> params, AdamOptions options) : params_(std::move(params)), options_(options) {
  check_parameters(params_, "Adam");
  for (const Variable& p : params_) {
    m_.push_back(Tensor::zeros(p.shape()));
    v_.push_back(Tensor::zeros(p.shape()));
  }
}

void Adam::step() {
  ++t_;
  const float b1 = options_.beta1, b2 = options_.beta2;
  const float c1 = 1.0f - std::pow(b1, static_cast<float>(t_));
  const float c2 = 1.0f - std::pow(b2, static_cast<float>(t_));
  for (size_t i = 0; i < params_.size(); ++i) {
    Variable& p = params_[i];
    if (!p.has_grad()) continue;
    float* w = p.update_in_place();  // counts as a write: graphs that saved the old value refuse their backward
    const float* g = p.grad().data();
    float* m = m_[i].data();
    float* v = v_[i].data();
    const int64_t n = p.value().numel();
    for (int64_t j = 0; j < n; ++j) {
      float gj = g[j];
      if (options_.weight_decay != 0.0f && !options_.decoupled) gj += options_.weight_decay * w[j];
      m[j] = b1 * m[j] + (1.0f - b1) * gj;
      v[j] = b2 * v[j] + (1.0f - b2) * gj * gj;
      if (options_.decoupled && options_.weight_decay != 0.0f) w[j] -= options_.lr * options_.weight_decay * w[j];
      w[j] -= options_.lr * (m[j] / c1) / (std::sqrt(v[j] / c2) + options_.eps);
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
