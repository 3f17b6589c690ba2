#include "nn/module.h"

#include <cmath>
#include <cstring>
#include <stdexcept>

namespace grevit::nn {

Variable Module::register_parameter(const std::string& name, Tensor value) {
  for (const auto& p : params_)
    if (p.first == name) throw std::logic_error("register_parameter: duplicate name " + name);
  Variable v(std::move(value), true);
  params_.emplace_back(name, v);
  return v;
}

void Module::collect(const std::string& prefix, std::vector<std::pair<std::string, Variable>>& out) const {
  for (const auto& [name, v] : params_) out.emplace_back(prefix + name, v);
  for (const auto& [name, child] : children_) child->collect(prefix + name + ".", out);
}

std::vector<std::pair<std::string, Variable>> Module::named_parameters() const {
  std::vector<std::pair<std::string, Variable>> out;
  collect("", out);
  return out;
}

std::vector<Variable> Module::parameters() const {
  std::vector<Variable> out;
  for (auto& [name, v] : named_parameters()) out.push_back(v);
  return out;
}

int64_t Module::parameter_count() const {
  int64_t n = 0;
  for (const Variable& v : parameters()) n += v.value().numel();
  return n;
}

void Module::zero_grad() {
  for (Variable& v : parameters()) v.zero_grad();
}

void Module::train(bool on) {
  training_ = on;
  for (auto& [name, child] : children_) child->train(on);
}

NamedTensors Module::state() const {
  NamedTensors out;
  for (const auto& [name, v] : named_parameters()) out.emplace_back(name, v.value());
  return out;
}

void Module::load_state(const std::map<std::string, Tensor>& values, const std::string& origin) {
  const auto params = named_parameters();
  for (const auto& [name, v] : params) {
    auto it = values.find(name);
    if (it == values.end()) throw std::runtime_error(origin + ": tensor '" + name + "' is missing");
    if (it->second.shape() != v.shape())
      throw std::runtime_error(origin + ": tensor '" + name + "' has shape " + tensor::shape_string(it->second.shape()) +
                               ", the model expects " + tensor::shape_string(v.shape()));
    // A NaN or infinite weight makes every output NaN (or every action tie) without a word: refuse
    // it where the file is read.
    const float* data = it->second.data();
    for (int64_t i = 0; i < it->second.numel(); ++i)
      if (!std::isfinite(data[i]))
        throw std::runtime_error(origin + ": tensor '" + name + "' holds " + std::to_string(data[i]) + " at element " +
                                 std::to_string(i) + "; a model's weights must be finite numbers");
  }
  for (const auto& [name, t] : values) {
    bool known = false;
    for (const auto& p : params) known = known || p.first == name;
    if (!known) throw std::runtime_error(origin + ": tensor '" + name + "' is not a parameter of this model");
  }
  for (auto [name, v] : params) {
    const Tensor& src = values.at(name);
    std::memcpy(v.value().data(), src.data(), static_cast<size_t>(src.numel()) * sizeof(float));
  }
}

void Module::copy_parameters_from(const Module& other) { polyak_update_from(other, 1.0f); }

void Module::polyak_update_from(const Module& source, float tau) {
  auto mine = named_parameters();
  auto theirs = source.named_parameters();
  if (mine.size() != theirs.size())
    throw std::logic_error("polyak_update_from: modules have different parameter counts");
  for (size_t i = 0; i < mine.size(); ++i) {
    if (mine[i].first != theirs[i].first || mine[i].second.shape() != theirs[i].second.shape())
      throw std::logic_error("polyak_update_from: parameter " + mine[i].first + " does not match " + theirs[i].first);
    float* dst = mine[i].second.value().data();
    const float* src = theirs[i].second.value().data();
    const int64_t n = mine[i].second.value().numel();
    if (tau == 1.0f)
      std::memcpy(dst, src, static_cast<size_t>(n) * sizeof(float));
    else
      for (int64_t j = 0; j < n; ++j) dst[j] = (1.0f - tau) * dst[j] + tau * src[j];
  }
}

}  // namespace grevit::nn
