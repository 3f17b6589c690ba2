// grevit::autograd — reverse-mode automatic differentiation over grevit::tensor.
//
// The whole idea in four pieces:
// - A Variable is a shared handle to a value, its gradient, and (for results of ops) the Node
//   that made it.
// - A Node holds the op's inputs (the graph's edges) and a backward function that maps the
//   gradient of the result to gradients of the inputs. The function captures whatever it saved
//   from the forward pass (Flashlight style: the backward sits beside the forward in one place).
// - backward() orders the nodes reachable from the root in reverse topological order, runs each
//   backward once, and sums gradients where a value fans out.
// - As each node runs it drops its inputs and its saved tensors, so the graph frees itself and
//   a second backward through the same graph is refused with a clear error. A backward asked to
//   retain the graph ({.retain_graph = true}) keeps it instead, so a later backward through it
//   works (and adds to the leaves' gradients, as any second backward does).
// - Saved tensors share storage with the values they came from, so a node also records the
//   storage version (tensor/tensor.h) of each tensor its backward reads. backward() compares
//   them all before it runs anything, and refuses, naming the op, if one was written since
//   (PyTorch's "modified by an inplace operation"): the gradient would mix the old forward with
//   the new values. Writes to values no backward reads (add's inputs, say) are fine.
// - Parameters change in place through update_in_place(), which counts as a write: the
//   optimisers' step, Module::load_state and Polyak averaging use it. So `loss.backward();
//   opt.step();` works as always, while a backward through a graph built before the step (two
//   forwards, `la.backward(); opt.step(); lb.backward()`) throws instead of using new weights.
// Under a NoGradGuard ops record nothing (inference), so nothing is checked either.
// Every accessor and op refuses an undefined Variable by name (tensor::ShapeError).
#pragma once

#include <array>
#include <functional>
#include <initializer_list>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "tensor/tensor.h"

namespace grevit::autograd {

using tensor::Shape;
using tensor::Tensor;

class Variable;

struct BackwardOptions {
  // Keep the graph (nodes, saved tensors) for another backward through it; without it the graph
  // is freed as the backward runs and a second backward is refused.
  bool retain_graph = false;
};

// Gradients of the inputs given the gradient of the result. An entry may be left undefined when
// that input needs no gradient.
using BackwardFn = std::function<std::vector<Tensor>(const Tensor& grad_output)>;

// The buffer of a tensor a backward reads, and its version when the op saved it. Holds only the
// buffer (no shape), so recording it costs a reference count, not an allocation.
class SavedTensor {
 public:
  SavedTensor() = default;
  // Implicit, so ops write make_result(..., {x, out}); an undefined tensor records nothing.
  SavedTensor(const Tensor& t) : storage_(t.storage()), version_(storage_ ? storage_->version() : 0) {}
  bool recorded() const { return storage_ != nullptr; }
  uint64_t saved_version() const { return version_; }
  uint64_t current_version() const { return storage_->version(); }

 private:
  std::shared_ptr<const tensor::Storage> storage_;
  uint64_t version_ = 0;
};

struct Node {
  std::vector<Variable> inputs;
  BackwardFn backward;
  const char* op = "";  // for error messages
  // What the backward reads. Built-in ops save at most two tensors, kept inline so recording them
  // allocates nothing beyond the Node; a custom op's further ones go to saved_more.
  std::array<SavedTensor, 2> saved;
  std::vector<SavedTensor> saved_more;
};

class Variable {
 public:
  Variable() = default;  // undefined
  explicit Variable(Tensor value, bool requires_grad = false);

  bool defined() const { return impl_ != nullptr; }
  const Tensor& value() const { return impl("value()").value; }
  // Mutable access to the value; writing its elements counts as an in-place write (see above).
  Tensor& value() { return impl("value()").value; }
  const Shape& shape() const { return impl("shape()").value.shape(); }
  int64_t dim(int i) const { return impl("dim()").value.dim(i); }
  bool requires_grad() const { return impl_ && impl_->requires_grad; }  // false when undefined
  bool is_leaf() const { return !impl("is_leaf()").node; }

  // The explicit way to change a leaf's value in place (optimisers, Module::load_state, Polyak
  // averaging): the value's elements to write. It counts as a write, so a graph that saved the
  // old value refuses its backward. Refused for an op's result, whose graph it would corrupt.
  float* update_in_place();

  // The accumulated gradient (undefined until a backward reaches this variable).
  const Tensor& grad() const { return impl("grad()").grad; }
  bool has_grad() const { return impl("has_grad()").grad.defined(); }
  void set_grad(Tensor g) { impl("set_grad()").grad = std::move(g); }
  // In-place access for optimisers and clipping (leaf gradients own their buffers).
  Tensor& mutable_grad() const { return impl("mutable_grad()").grad; }
  void zero_grad() { impl("zero_grad()").grad = Tensor(); }

  // The single value of a one-element Variable (ShapeError naming the shape otherwise).
  float item() const { return impl("item()").value.item(); }

  // Backward from a one-element result (seeded with 1), or from any result with its gradient.
  void backward() const;
  void backward(const Tensor& grad_output) const;
  // The same, retaining the graph when asked: loss.backward({.retain_graph = true}).
  void backward(const BackwardOptions& options) const;
  void backward(const Tensor& grad_output, const BackwardOptions& options) const;

  // The same value, cut off from the graph.
  Variable detach() const { return Variable(impl("detach()").value, false); }

  // Used by ops: a result carrying `node`.
  static Variable from_op(Tensor value, std::shared_ptr<Node> node);
  const std::shared_ptr<Node>& node() const { return impl("node()").node; }
  const void* id() const { return impl_.get(); }

 private:
  struct Impl {
    Tensor value;
    Tensor grad;
    bool requires_grad = false;
    std::shared_ptr<Node> node;
    bool consumed = false;  // its graph was already freed by a backward
  };
  // The state, or a ShapeError naming the accessor when this Variable is undefined.
  Impl& impl(const char* accessor) const {
    if (!impl_) throw_undefined(accessor);
    return *impl_;
  }
  [[noreturn]] static void throw_undefined(const char* accessor);
  std::shared_ptr<Impl> impl_;
  friend void run_backward(const Variable& root, const Tensor& grad_output, bool retain_graph);
};

// Prints "Variable(requires_grad) Tensor[...] {...}" (the value as tensor's operator<< does).
std::ostream& operator<<(std::ostream& os, const Variable& v);

// Grad mode: ops record graph nodes only while it is enabled (the default), per thread.
bool grad_enabled();
// Sets this thread's grad mode for its lifetime, then restores the previous one (a worker thread
// that runs part of a caller's computation takes the caller's mode with it).
class GradModeGuard {
 public:
  explicit GradModeGuard(bool enabled);
  ~GradModeGuard();
  GradModeGuard(const GradModeGuard&) = delete;
  GradModeGuard& operator=(const GradModeGuard&) = delete;

 private:
  bool previous_;
};
class NoGradGuard {
 public:
  NoGradGuard();
  ~NoGradGuard();
  NoGradGuard(const NoGradGuard&) = delete;
  NoGradGuard& operator=(const NoGradGuard&) = delete;

 private:
  bool previous_;
};

// Builds the result of an op: records a Node only if grad mode is on and some input needs a
// gradient; otherwise the result is a plain constant and `backward` is dropped. `saved` lists
// the tensors `backward` reads that a caller can reach (inputs' values, the result, views of
// them; undefined entries are skipped): their versions are recorded now and checked before the
// backward runs. A custom op that captures such a tensor should list it, as PyTorch's
// save_for_backward; one it leaves out is not checked.
Variable make_result(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op,
                     std::initializer_list<SavedTensor> saved = {});
// The same with the saved tensors in a vector (an op whose count of them is known at run time).
Variable make_result(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op,
                     const std::vector<SavedTensor>& saved);

// For ops that run backward passes of their own inside their backward (batch_parallel):
// - while a LeafGradientCapture lives, a backward on its thread adds the gradients of leaves
//   (Variables no op made, parameters above all) into `into`, keyed by Variable::id(), and leaves
//   the leaves' own gradients alone, so several threads can run backward passes that share
//   parameters and add up their gradients afterwards in an order of their choosing;
// - backward_retains_graph() tells a backward function whether the backward running it on this
//   thread keeps the graph, so the inner passes can do the same.
using LeafGradients = std::unordered_map<const void*, Tensor>;
class LeafGradientCapture {
 public:
  explicit LeafGradientCapture(LeafGradients* into);
  ~LeafGradientCapture();
  LeafGradientCapture(const LeafGradientCapture&) = delete;
  LeafGradientCapture& operator=(const LeafGradientCapture&) = delete;

 private:
  LeafGradients* previous_;
};
bool backward_retains_graph();

}  // namespace grevit::autograd
