#include "autograd/variable.h"

#include <ostream>
#include <stdexcept>
#include <unordered_map>

#include "tensor/ops.h"

namespace grevit::autograd {

namespace {
thread_local bool g_grad_enabled = true;
thread_local LeafGradients* g_leaf_capture = nullptr;
thread_local bool g_backward_retains = false;
}

bool grad_enabled() { return g_grad_enabled; }
GradModeGuard::GradModeGuard(bool enabled) : previous_(g_grad_enabled) { g_grad_enabled = enabled; }
GradModeGuard::~GradModeGuard() { g_grad_enabled = previous_; }
NoGradGuard::NoGradGuard() : previous_(g_grad_enabled) { g_grad_enabled = false; }
NoGradGuard::~NoGradGuard() { g_grad_enabled = previous_; }

LeafGradientCapture::LeafGradientCapture(LeafGradients* into) : previous_(g_leaf_capture) { g_leaf_capture = into; }
LeafGradientCapture::~LeafGradientCapture() { g_leaf_capture = previous_; }
bool backward_retains_graph() { return g_backward_retains; }

Variable::Variable(Tensor value, bool requires_grad) : impl_(std::make_shared<Impl>()) {
  impl_->value = std::move(value);
  impl_->requires_grad = requires_grad;
}

void Variable::throw_undefined(const char* accessor) {
  throw tensor::ShapeError(std::string("Variable::") + accessor +
                           ": the Variable is undefined (default-constructed, e.g. the bias of a layer built "
                           "without one)");
}

float* Variable::update_in_place() {
  Impl& state = impl("update_in_place()");
  if (state.node)
    throw std::logic_error(std::string("update_in_place: the Variable is the result of ") + state.node->op +
                           ", not a leaf; writing it would corrupt its graph (update the parameters it came from)");
  return state.value.data();
}

Variable Variable::from_op(Tensor value, std::shared_ptr<Node> node) {
  Variable v(std::move(value), true);
  v.impl_->node = std::move(node);
  return v;
}

namespace {
template <class Saved>
Variable make_result_with(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op,
                          const Saved& saved) {
  bool needs = false;
  if (grad_enabled())
    for (const Variable& in : inputs) needs = needs || in.requires_grad();
  if (!needs) return Variable(std::move(value), false);
  auto node = std::make_shared<Node>();
  node->inputs = std::move(inputs);
  node->backward = std::move(backward);
  node->op = op;
  size_t n = 0;
  for (const SavedTensor& s : saved) {
    if (!s.recorded()) continue;
    if (n < node->saved.size())
      node->saved[n++] = s;
    else
      node->saved_more.push_back(s);
  }
  return Variable::from_op(std::move(value), std::move(node));
}
}  // namespace

Variable make_result(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op,
                     std::initializer_list<SavedTensor> saved) {
  return make_result_with(std::move(value), std::move(inputs), std::move(backward), op, saved);
}
Variable make_result(Tensor value, std::vector<Variable> inputs, BackwardFn backward, const char* op,
                     const std::vector<SavedTensor>& saved) {
  return make_result_with(std::move(value), std::move(inputs), std::move(backward), op, saved);
}

namespace {
// Adds g into a leaf's gradient, or into the thread's capture while one is active.
void accumulate_leaf(const void* id, Tensor& leaf_grad, const Tensor& g) {
  if (g_leaf_capture) {
    Tensor& slot = (*g_leaf_capture)[id];
    slot = slot.defined() ? tensor::add(slot, g) : g.clone();
    return;
  }
  // A leaf keeps a private buffer: an op may hand the same tensor to several inputs, and
  // optimisers or clipping later change leaf gradients in place.
  leaf_grad = leaf_grad.defined() ? tensor::add(leaf_grad, g) : g.clone();
}

// Every node is checked before any backward runs, so a refused backward leaves every gradient
// and the graph as they were.
void check_saved_versions(const Node& node) {
  int index = 0;
  auto check = [&](const SavedTensor& s) {
    ++index;
    if (!s.recorded() || s.current_version() == s.saved_version()) return;
    throw std::logic_error("backward: one of the tensors that " + std::string(node.op) +
                           " saved for its gradient (number " + std::to_string(index) +
                           ") was modified by an in-place write: its version is " +
                           std::to_string(s.current_version()) + ", it was saved at " +
                           std::to_string(s.saved_version()) + ". Run the backward before changing the value " +
                           "(e.g. before the optimiser's step), or run the forward again after it");
  };
  for (const SavedTensor& s : node.saved) check(s);
  for (const SavedTensor& s : node.saved_more) check(s);
}
}  // namespace

void run_backward(const Variable& root, const Tensor& grad_output, bool retain_graph) {
  using Impl = Variable::Impl;
  if (!root.defined()) throw std::logic_error("backward: undefined variable");
  if (root.impl_->consumed)
    throw std::logic_error(
        "backward: the graph of this result was already freed by an earlier backward (pass "
        "{.retain_graph = true} to that backward to run another through the same graph)");
  if (!root.requires_grad()) throw std::logic_error("backward: the result does not depend on any variable that requires a gradient");
  if (grad_output.shape() != root.shape())
    throw tensor::ShapeError("backward: gradient shape " + tensor::shape_string(grad_output.shape()) +
                             " differs from the result's " + tensor::shape_string(root.shape()));

  // Reverse topological order by an iterative depth-first search (graphs can be deep). The
  // order holds owning pointers: releasing a node's inputs below must not free a variable that
  // is still to be visited.
  std::vector<std::shared_ptr<Impl>> order;
  std::unordered_map<Impl*, bool> visited;
  std::vector<std::pair<Impl*, size_t>> stack{{root.impl_.get(), 0}};
  order.reserve(64);
  visited[root.impl_.get()] = true;
  std::unordered_map<Impl*, std::shared_ptr<Impl>> owner{{root.impl_.get(), root.impl_}};
  while (!stack.empty()) {
    Impl* impl = stack.back().first;
    size_t& next = stack.back().second;
    if (impl->node && next < impl->node->inputs.size()) {
      const std::shared_ptr<Impl>& child = impl->node->inputs[next++].impl_;
      // An intermediate whose graph an earlier backward freed would otherwise pass for a leaf,
      // and the variables behind it would silently get no gradient.
      if (child && child->requires_grad && child->consumed)
        throw std::logic_error(std::string("backward: an input of ") + impl->node->op +
                               " comes from a graph that an earlier backward already freed (pass "
                               "{.retain_graph = true} to that backward to keep it)");
      if (child && child->requires_grad && !visited[child.get()]) {
        visited[child.get()] = true;
        owner[child.get()] = child;
        stack.push_back({child.get(), 0});
      }
    } else {
      if (impl->node) check_saved_versions(*impl->node);
      order.push_back(std::move(owner[impl]));
      stack.pop_back();
    }
  }
  owner.clear();

  if (!root.impl_->node) {  // a leaf root: it accumulates into a private buffer like any leaf
    accumulate_leaf(root.impl_.get(), root.impl_->grad, grad_output);
    return;
  }
  struct RetainScope {
    bool previous = g_backward_retains;
    explicit RetainScope(bool retain) { g_backward_retains = retain; }
    ~RetainScope() { g_backward_retains = previous; }
  } retain_scope(retain_graph);
  root.impl_->grad = grad_output;
  for (auto it = order.rbegin(); it != order.rend(); ++it) {
    std::shared_ptr<Impl> impl = std::move(*it);  // dropped at the end of this iteration
    if (!impl->node) continue;  // a leaf: its gradient stays
    // Retaining the graph keeps the node (a copy of the pointer); otherwise it is taken out and
    // freed below, and the result marked so that a later backward is refused.
    std::shared_ptr<Node> node = retain_graph ? impl->node : std::move(impl->node);
    if (!retain_graph) impl->consumed = true;
    Tensor grad = std::move(impl->grad);  // intermediate gradients are not kept
    if (!grad.defined()) continue;        // no path from the root reached it
    std::vector<Tensor> grads = node->backward(grad);
    if (grads.size() != node->inputs.size())
      throw std::logic_error(std::string("backward of ") + node->op + " returned the wrong number of gradients");
    for (size_t i = 0; i < grads.size(); ++i) {
      Impl* in = node->inputs[i].impl_.get();
      if (!in || !in->requires_grad || !grads[i].defined()) continue;
      if (grads[i].shape() != in->value.shape())
        throw std::logic_error(std::string("backward of ") + node->op + " gave gradient " +
                               tensor::shape_string(grads[i].shape()) + " for input " +
                               tensor::shape_string(in->value.shape()));
      if (!in->node)
        accumulate_leaf(in, in->grad, grads[i]);
      else
        in->grad = in->grad.defined() ? tensor::add(in->grad, grads[i]) : std::move(grads[i]);
    }
    // node goes out of scope here: its inputs and saved tensors are released.
  }
}

void Variable::backward() const {
  if (!defined() || impl_->value.numel() != 1)
    throw tensor::ShapeError("backward(): needs a one-element result; pass the gradient for shape " +
                             (defined() ? tensor::shape_string(shape()) : std::string("(undefined)")));
  run_backward(*this, Tensor::full(shape(), 1.0f), false);
}

void Variable::backward(const Tensor& grad_output) const { run_backward(*this, grad_output, false); }

void Variable::backward(const BackwardOptions& options) const {
  if (!defined() || impl_->value.numel() != 1)
    throw tensor::ShapeError("backward(): needs a one-element result; pass the gradient for shape " +
                             (defined() ? tensor::shape_string(shape()) : std::string("(undefined)")));
  run_backward(*this, Tensor::full(shape(), 1.0f), options.retain_graph);
}

void Variable::backward(const Tensor& grad_output, const BackwardOptions& options) const {
  run_backward(*this, grad_output, options.retain_graph);
}

std::ostream& operator<<(std::ostream& os, const Variable& v) {
  if (!v.defined()) return os << "Variable(undefined)";
  return os << (v.requires_grad() ? "Variable(requires_grad) " : "Variable ") << v.value();
}

}  // namespace grevit::autograd
