// Losses on Variables: cross-entropy from logits, negative log-likelihood, mean squared error and
// Huber (smooth L1). Each is a composite of autograd ops, so its gradient is theirs.
//
// Classes sit on the last dimension, as everywhere in this library: logits [..., C] with one
// integer target per row (targets.size() == numel / C, row-major). (PyTorch puts them on dim 1.)
#pragma once

#include <cstdint>
#include <optional>
#include <vector>

#include "nn/module.h"

namespace grevit::nn {

enum class Reduction {
  Mean,  // the average over the elements (over the rows not ignored, for the class losses)
  Sum,
  None,  // one loss per element (per row for the class losses; 0 at an ignored row)
};

struct ClassLossOptions {
  Reduction reduction = Reduction::Mean;
  // Rows whose target equals this add nothing and do not count in the mean (padding in a
  // sequence batch). With every row ignored the mean is undefined: refused with an error.
  std::optional<int64_t> ignore_index = std::nullopt;
};

// -log_probs[row, target[row]], reduced. log_probs are log-probabilities ([..., C]); a target
// outside [0, C) that is not the ignore index throws std::invalid_argument naming it.
Variable nll_loss(const Variable& log_probs, const std::vector<int64_t>& targets, const ClassLossOptions& options = {});
// nll_loss(log_softmax(logits)), computed stably from unnormalised logits [..., C].
Variable cross_entropy(const Variable& logits, const std::vector<int64_t>& targets,
                       const ClassLossOptions& options = {});

// (prediction - target)^2 per element, reduced; the shapes must be equal.
Variable mse_loss(const Variable& prediction, const Variable& target, Reduction reduction = Reduction::Mean);
// Huber loss with threshold delta > 0: 0.5 d^2 where |d| <= delta, delta (|d| - delta / 2)
// beyond, d = prediction - target (PyTorch's HuberLoss; smooth L1 with beta is this / beta).
Variable huber_loss(const Variable& prediction, const Variable& target, float delta = 1.0f,
                    Reduction reduction = Reduction::Mean);

}  // namespace grevit::nn
