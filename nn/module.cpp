#include "nn/module.h"

#include <cmath>
#include <cstring>
#include <stdexcept>
#include <utility>

namespace grevit::nn {

void Module::check_new_name(const std::string& name, const char* caller) const {
  if (name.empty()) throw std::invalid_argument(std::string(caller) + ": the name is empty");
  if (name.find('.') != std::string::npos)
    throw std::invalid_argument(std::string(caller) + ": name '" + name +
                                "' contains '.', which separates the parts of a parameter's full name");
  for (const auto& p : params_)
    if (p.first == name)
      throw std::invalid_argument(std::string(caller) + ": name '" + name + "' is already a parameter of this module");
  for (const auto& b : buffers_)
    if (b.first == name)
      throw std::invalid_argument(std::string(caller) + ": name '" + name + "' is already a buffer of this module");
  for (const auto& c : children_)
    if (c.first == name)
      throw std::invalid_argument(std::string(caller) + ": name '" + name + "' is already a child module of this module");
}

Variable Module::register_parameter(const std::string& name, Tensor value) {
  check_new_name(name, "register_parameter");
  if (!value.defined()) throw std::invalid_argument("register_parameter: the value of '" + name + "' is undefined");
  Variable v(std::move(value), true);
  params_.emplace_back(name, v);
  return v;
}

Tensor Module::register_buffer(const std::string& name, Tensor value) {
  check_new_name(name, "register_buffer");
  if (!value.defined()) throw std::invalid_argument("register_buffer: the value of '" + name + "' is undefined");
  buffers_.emplace_back(name, value);
  return value;
}

void Module::collect_buffers(const std::string& prefix, NamedTensors& out,
                             std::unordered_set<const void*>& seen) const {
  // A shared module is visited once per name; its buffers are listed under the first, as its
  // parameters are.
  for (const auto& entry : buffers_)
    if (seen.insert(&entry).second) out.emplace_back(prefix + entry.first, entry.second);
  for (const auto& [name, child] : children_) child->collect_buffers(prefix + name + ".", out, seen);
}

NamedTensors Module::named_buffers() const {
  NamedTensors out;
  std::unordered_set<const void*> seen;
  collect_buffers("", out, seen);
  return out;
}

void Module::collect(const std::string& prefix, std::vector<std::pair<std::string, Variable>>& out,
                     std::unordered_set<const void*>& seen) const {
  for (const auto& [name, v] : params_)
    if (seen.insert(v.id()).second) out.emplace_back(prefix + name, v);
  for (const auto& [name, child] : children_) child->collect(prefix + name + ".", out, seen);
}

std::vector<std::pair<std::string, Variable>> Module::named_parameters() const {
  std::vector<std::pair<std::string, Variable>> out;
  std::unordered_set<const void*> seen;
  collect("", out, seen);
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
  for (auto& entry : named_buffers()) out.push_back(std::move(entry));
  return out;
}

void Module::load_state(const std::map<std::string, Tensor>& values, const std::string& origin) {
  const auto params = named_parameters();
  NamedTensors buffers = named_buffers();
  // Parameters and buffers are checked alike; every check passes before anything is written.
  std::vector<std::pair<std::string, Shape>> expected;
  for (const auto& [name, v] : params) expected.emplace_back(name, v.shape());
  for (const auto& [name, t] : buffers) expected.emplace_back(name, t.shape());
  for (const auto& [name, shape] : expected) {
    auto it = values.find(name);
    if (it == values.end()) throw std::runtime_error(origin + ": tensor '" + name + "' is missing");
    if (it->second.shape() != shape)
      throw std::runtime_error(origin + ": tensor '" + name + "' has shape " + tensor::shape_string(it->second.shape()) +
                               ", the model expects " + tensor::shape_string(shape));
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
    for (const auto& e : expected) known = known || e.first == name;
    if (!known) throw std::runtime_error(origin + ": tensor '" + name + "' is not a parameter of this model");
  }
  for (auto [name, v] : params) {
    const Tensor& src = values.at(name);
    std::memcpy(v.update_in_place(), src.data(), static_cast<size_t>(src.numel()) * sizeof(float));
  }
  for (auto& [name, t] : buffers) {
    const Tensor& src = values.at(name);
    std::memcpy(t.data(), src.data(), static_cast<size_t>(src.numel()) * sizeof(float));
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
    float* dst = mine[i].second.update_in_place();
    const float* src = std::as_const(theirs[i].second).value().data();  // a read: the source is not bumped
    const int64_t n = mine[i].second.value().numel();
    if (tau == 1.0f)
      std::memcpy(dst, src, static_cast<size_t>(n) * sizeof(float));
    else
      for (int64_t j = 0; j < n; ++j) dst[j] = (1.0f - tau) * dst[j] + tau * src[j];
  }
}

}  // namespace grevit::nn
