#include "bpp/agent/data_parallel.h"

#include <algorithm>

namespace grevit::bpp::agent {

GREViTAgent::GradientReducer DataParallel::reducer() {
  return [this](const std::vector<nn::Variable>& parameters, int local_samples) {
    return reduce(parameters, local_samples);
  };
}

bool DataParallel::reduce(const std::vector<nn::Variable>& parameters, int local_samples) {
  size_t total = 0;
  for (const auto& p : parameters) total += static_cast<size_t>(p.value().numel());
  // [gradients times the local count][one presence flag per parameter][the local count]
  flat_.assign(total + parameters.size() + 1, 0.0f);
  const float count = static_cast<float>(local_samples);
  size_t at = 0;
  for (size_t k = 0; k < parameters.size(); ++k) {
    const auto& p = parameters[k];
    const size_t n = static_cast<size_t>(p.value().numel());
    if (p.has_grad()) {
      const float* g = p.grad().data();
      for (size_t i = 0; i < n; ++i) flat_[at + i] = g[i] * count;
      flat_[total + k] = 1.0f;
    }
    at += n;
  }
  flat_.back() = count;
  parallel::allreduce_sum(flat_.data(), flat_.size(), &stats_);
  const float all_samples = flat_.back();  // exact: counts are far below 2^24
  if (!(all_samples > 0.0f)) {
    last_weight_ = 0.0;
    return false;
  }
  last_weight_ = static_cast<double>(local_samples) / static_cast<double>(all_samples);
  at = 0;
  for (size_t k = 0; k < parameters.size(); ++k) {
    nn::Variable p = parameters[k];
    const size_t n = static_cast<size_t>(p.value().numel());
    // A parameter some rank's samples reached has a gradient on every rank (as it would in one
    // process fitting all the samples); one no rank's reached keeps none (Adam skips it).
    if (flat_[total + k] > 0.0f) {
      if (!p.has_grad()) p.set_grad(tensor::Tensor::zeros(p.value().shape()));
      float* g = p.mutable_grad().data();
      for (size_t i = 0; i < n; ++i) g[i] = flat_[at + i] / all_samples;
    }
    at += n;
  }
  return true;
}

UpdateStats DataParallel::combine(const UpdateStats& local) const {
  double v[5] = {local.critic_loss * last_weight_, local.actor_loss * last_weight_, local.entropy * last_weight_,
                 local.mean_q * last_weight_, local.mean_target * last_weight_};
  parallel::allreduce_sum(v, 5);
  UpdateStats out;
  out.critic_loss = static_cast<float>(v[0]);
  out.actor_loss = static_cast<float>(v[1]);
  out.entropy = static_cast<float>(v[2]);
  out.mean_q = static_cast<float>(v[3]);
  out.mean_target = static_cast<float>(v[4]);
  return out;
}

}  // namespace grevit::bpp::agent
