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
//   a second backward through the same graph is refused with a clear error.
// Under a NoGradGuard ops record nothing (inference).
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "tensor/tensor.h"

namespace grevit::autograd {

using tensor::Shape;
using tensor::Tensor;

class Variable;

// Gradients of the inputs given the gradient of the result. An entry may be left undefined when
// that input needs no gradient.
using BackwardFn = std::function<std::vector<Tensor>(const Tensor& grad_output)>;

struct Node {
  std::vector<Variable> inputs;
  BackwardFn backward;
  const char* op = "";  // for error messages
};

class Variable {
 public:
  Variable() = default;  // undefined
  explicit Variable(Tensor value, bool requires_grad = false);

  bool defined() const { return impl_ != nullptr; }
  const Tensor& value() const { return impl_->value; }
  Tensor& value() { return impl_->value; }
  const Shape& shape() const { return impl_->value.shape(); }
  int64_t dim(int i) const { return impl_->value.dim(i); }
  bool requires_grad() const { return impl_ && impl_->requires_grad; }
  bool is_leaf() const { return !impl_->node; }

  // The accumulated gradient (undefined until a backward reaches this variable).
  const Tensor& grad() const { return impl_->grad; }
  bool has_grad() const { return impl_->grad.defined(); }
  void set_grad(Tensor g) { impl_->grad = std::move(g); }
  // In-place access for optimisers and clipping (leaf gradients own their buffers).
  Tensor& mutable_grad() const { return impl_->grad; }
  void zero_grad() { impl_->grad = Tensor(); }

  // Backward from a one-element result (seeded with 1), or from any result with its gradient.
  void backward() const;
  void backward(const Tensor& grad_output) const;

  // The same value, cut off from the graph.
  Variable detach() const { return Variable(impl_->value, false); }

  // Used by ops: a result carrying `node`.
  static Variable from_op(Tensor value, std::shared_ptr<Node> node);
  const std::shared_ptr<Node>& node() const { return impl_->node; }
  const void* id() const { return impl_.get(); }

 private:
  struct Impl {
    Tensor value;
    Tensor grad;
    bool requires_grad = false;
    std::shared_ptr<Node> node;
    bool consumed = false;  // its graph was already freed by a backward
  };
  std::shared_ptr<Impl> impl_;
  friend void run_backward(const Variable& root, const Tensor& grad_output);
};

// Grad mode: ops record graph nodes only while it is enabled (the default), per thread.
bool grad_enabled();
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
// gradient; otherwise the result is a plain constant and `backward` is dropped.
Variable make_result(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op);

}  // namespace grevit::autograd
