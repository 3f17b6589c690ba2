// grevit::nn — modules: named parameters, sub-modules, train/eval, parameter copies.
#pragma once

#include <map>
#include <memory>
#include <stdexcept>
#include <string>
#include <unordered_set>
#include <utility>
#include <vector>

#include "autograd/variable.h"
#include "tensor/random.h"

namespace grevit::nn {

using autograd::Variable;
using tensor::Rng;
using tensor::Shape;
using tensor::Tensor;

using NamedTensors = std::vector<std::pair<std::string, Tensor>>;

class Module {
 public:
  Module() = default;
  virtual ~Module() = default;
  // Modules own their parameters; copying one would silently share them. Use clone_parameters_from.
  Module(const Module&) = delete;
  Module& operator=(const Module&) = delete;

  // Parameters of this module and its children, named "child.grandchild.param". A module
  // registered twice (shared) lists its parameters once, under the first name, so optimisers step
  // each parameter once and state() saves it once.
  std::vector<std::pair<std::string, Variable>> named_parameters() const;
  std::vector<Variable> parameters() const;
  int64_t parameter_count() const;
  void zero_grad();

  void train(bool on = true);
  void eval() { train(false); }
  bool is_training() const { return training_; }

  // Buffers of this module and its children (see register_buffer), named as parameters are.
  NamedTensors named_buffers() const;

  // Values of every parameter, then of every buffer (shared storage: clone to keep a snapshot).
  // What save_module writes.
  NamedTensors state() const;
  // Copies values in by name. Every parameter and buffer must be present with its shape, and no
  // extra names may appear; a mismatch throws std::runtime_error naming the tensor and `origin`
  // (e.g. the file it came from).
  void load_state(const std::map<std::string, Tensor>& values, const std::string& origin);
  // Copies every parameter's value from a module of the same structure (target networks).
  void copy_parameters_from(const Module& other);
  // target = (1 - tau) target + tau source, parameter by parameter (Polyak averaging).
  void polyak_update_from(const Module& source, float tau);

  // Registration, usually from a module's constructor (public, so a module can also be put
  // together from outside). Names are one name space for parameters, buffers and children,
  // non-empty and without '.' (the separator of full names); a repeated or malformed name, an
  // undefined value or a null module throws std::invalid_argument naming it. The same module may
  // be registered under two names.
  //
  // A parameter: a leaf Variable that requires a gradient, listed by parameters().
  Variable register_parameter(const std::string& name, Tensor value);
  // A buffer: state that is saved and loaded with the module (state(), save_module,
  // load_module) but is not a parameter: no gradient, not in parameters(), never stepped by an
  // optimiser (running statistics, a fixed table, a step count). The returned tensor shares the
  // module's storage, so load_state's values appear in it; change it in place, not by assigning
  // a new tensor to it.
  Tensor register_buffer(const std::string& name, Tensor value);
  template <typename M>
  std::shared_ptr<M> register_module(const std::string& name, std::shared_ptr<M> module) {
    check_new_name(name, "register_module");
    if (!module) throw std::invalid_argument("register_module: module '" + name + "' is null");
    children_.emplace_back(name, module);
    return module;
  }

 private:
  void check_new_name(const std::string& name, const char* caller) const;
  void collect(const std::string& prefix, std::vector<std::pair<std::string, Variable>>& out,
               std::unordered_set<const void*>& seen) const;
  void collect_buffers(const std::string& prefix, NamedTensors& out, std::unordered_set<const void*>& seen) const;
  std::vector<std::pair<std::string, Variable>> params_;
  NamedTensors buffers_;
  std::vector<std::pair<std::string, std::shared_ptr<Module>>> children_;
  bool training_ = true;
};

}  // namespace grevit::nn
