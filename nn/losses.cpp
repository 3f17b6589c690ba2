#include "nn/losses.h"

#include <stdexcept>
#include <string>

#include "autograd/functions.h"
#include "autograd/selection.h"

namespace grevit::nn {

namespace ag = grevit::autograd;

namespace {

void require(const Variable& v, const char* op, const char* what) {
  if (!v.defined()) throw std::invalid_argument(std::string(op) + ": " + what + " is an undefined Variable");
}

Variable reduce(const Variable& per_element, Reduction reduction) {
  switch (reduction) {
    case Reduction::Mean:
      return ag::mean_all(per_element);
    case Reduction::Sum:
      return ag::sum_all(per_element);
    case Reduction::None:
      break;
  }
  return per_element;
}

void check_same_shape(const Variable& prediction, const Variable& target, const char* op) {
  require(prediction, op, "the prediction");
  require(target, op, "the target");
  if (prediction.shape() != target.shape())
    throw tensor::ShapeError(std::string(op) + ": prediction " + tensor::shape_string(prediction.shape()) +
                             " and target " + tensor::shape_string(target.shape()) + " must have the same shape");
}

}  // namespace

Variable nll_loss(const Variable& log_probs, const std::vector<int64_t>& targets, const ClassLossOptions& options) {
  require(log_probs, "nll_loss", "the input");
  const Shape& shape = log_probs.shape();
  if (shape.empty()) throw tensor::ShapeError("nll_loss: the input needs a class dimension, got a scalar");
  const int64_t C = shape.back(), rows = C == 0 ? 0 : log_probs.value().numel() / C;
  if (static_cast<int64_t>(targets.size()) != rows)
    throw std::invalid_argument("nll_loss: " + std::to_string(targets.size()) + " targets for input " +
                                tensor::shape_string(shape) + ", which has " + std::to_string(rows) +
                                " rows of " + std::to_string(C) + " classes");
  // The picked entry of each row; an ignored row picks class 0 and is then weighted 0.
  std::vector<int64_t> picks(targets.size());
  std::vector<float> keep(targets.size(), 1.0f);
  int64_t kept = 0;
  for (size_t i = 0; i < targets.size(); ++i) {
    const int64_t t = targets[i];
    if (options.ignore_index && t == *options.ignore_index) {
      picks[i] = 0;
      keep[i] = 0.0f;
      continue;
    }
    if (t < 0 || t >= C)
      throw std::invalid_argument("nll_loss: target " + std::to_string(t) + " at row " + std::to_string(i) +
                                  " is not a class in [0, " + std::to_string(C) + ")" +
                                  (options.ignore_index ? " nor the ignore index " + std::to_string(*options.ignore_index)
                                                        : std::string()));
    picks[i] = t;
    ++kept;
  }
  Shape row_shape(shape.begin(), shape.end() - 1);
  Variable flat = ag::reshape(log_probs, {rows, C});
  Variable picked = ag::reshape(ag::gather(flat, 1, picks, {rows, 1}), {rows});
  Variable per_row = ag::neg(picked);
  if (options.ignore_index) per_row = ag::mul(per_row, Variable(Tensor::from_vector({rows}, keep)));
  switch (options.reduction) {
    case Reduction::Mean:
      if (kept == 0)
        throw std::invalid_argument(
            options.ignore_index && rows > 0
                ? "nll_loss: every target is the ignore index " + std::to_string(*options.ignore_index) +
                      ", so the mean loss is undefined"
                : std::string("nll_loss: no rows, so the mean loss is undefined"));
      return ag::mul_scalar(ag::sum_all(per_row), 1.0f / static_cast<float>(kept));
    case Reduction::Sum:
      return ag::sum_all(per_row);
    case Reduction::None:
      break;
  }
  return ag::reshape(per_row, row_shape);
}

Variable cross_entropy(const Variable& logits, const std::vector<int64_t>& targets, const ClassLossOptions& options) {
  require(logits, "cross_entropy", "the input");
  if (logits.shape().empty()) throw tensor::ShapeError("cross_entropy: the input needs a class dimension, got a scalar");
  return nll_loss(ag::log_softmax(logits), targets, options);
}

Variable mse_loss(const Variable& prediction, const Variable& target, Reduction reduction) {
  check_same_shape(prediction, target, "mse_loss");
  Variable d = ag::sub(prediction, target);
  return reduce(ag::mul(d, d), reduction);
}

Variable huber_loss(const Variable& prediction, const Variable& target, float delta, Reduction reduction) {
  check_same_shape(prediction, target, "huber_loss");
  if (!(delta > 0.0f)) throw std::invalid_argument("huber_loss: delta must be positive, got " + std::to_string(delta));
  // With a = |d| and q = min(a, delta): 0.5 q^2 + delta (a - q) is 0.5 a^2 inside the threshold
  // and delta (a - delta / 2) beyond it, in one expression with the right gradient on both sides.
  Variable a = ag::abs(ag::sub(prediction, target));
  Variable q = ag::clamp(a, 0.0f, delta);
  Variable per_element = ag::add(ag::mul_scalar(ag::mul(q, q), 0.5f), ag::mul_scalar(ag::sub(a, q), delta));
  return reduce(per_element, reduction);
}

}  // namespace grevit::nn
