#include "autograd/selection.h"

#include <string>

#include "tensor/indexing.h"

namespace grevit::autograd {

namespace T = grevit::tensor;

namespace {
void require(const char* op, std::initializer_list<const Variable*> inputs) {
  int i = 0;
  for (const Variable* v : inputs) {
    ++i;
    if (!v->defined())
      throw T::ShapeError(std::string(op) + ": input " + std::to_string(i) + " is an undefined Variable");
  }
}

// The share of the gradient that goes to `a` in maximum (take_greater) or minimum: 1 where a
// was chosen, 1/2 at a tie, 0 elsewhere; in the broadcast shape of a and b.
Tensor chosen_share(const Tensor& a, const Tensor& b, bool take_greater) {
  Tensor won = take_greater ? T::greater(a, b) : T::less(a, b);
  return T::add(won, T::mul_scalar(T::equal(a, b), 0.5f));
}

Variable elementwise_extremum(const Variable& a, const Variable& b, bool take_greater, const char* op) {
  require(op, {&a, &b});
  Tensor va = a.value(), vb = b.value();
  Tensor out = take_greater ? T::maximum(va, vb) : T::minimum(va, vb);
  return make_result(out, {a, b},
                     [va, vb, take_greater](const Tensor& g) {
                       Tensor share_a = chosen_share(va, vb, take_greater);
                       Tensor share_b = chosen_share(vb, va, take_greater);
                       return std::vector<Tensor>{T::sum_to_shape(T::mul(g, share_a), va.shape()),
                                                  T::sum_to_shape(T::mul(g, share_b), vb.shape())};
                     },
                     op, {va, vb});
}

Variable extremum_values(const Variable& a, int dim, const T::MaxResult& r, const char* op) {
  const Shape s = a.shape();
  const int d = dim < 0 ? dim + static_cast<int>(s.size()) : dim;
  Shape kept = s;
  kept[static_cast<size_t>(d)] = 1;
  return make_result(r.values, {a},
                     [s, d, kept, indices = r.indices](const Tensor& g) {
                       return std::vector<Tensor>{T::scatter_add(s, d, indices, g.reshape(kept))};
                     },
                     op);
}
}  // namespace

Variable maximum(const Variable& a, const Variable& b) { return elementwise_extremum(a, b, true, "maximum"); }
Variable minimum(const Variable& a, const Variable& b) { return elementwise_extremum(a, b, false, "minimum"); }

Variable clamp(const Variable& a, float lo, float hi) {
  require("clamp", {&a});
  if (!(lo <= hi))
    throw T::ShapeError("clamp: the lower bound " + std::to_string(lo) + " is above the upper bound " +
                        std::to_string(hi));
  Tensor x = a.value();
  return make_result(T::clamp(x, lo, hi), {a},
                     [x, lo, hi](const Tensor& g) {
                       Tensor dx = Tensor::empty(x.shape());
                       const float* px = x.data();
                       const float* pg = g.data();
                       float* pd = dx.data();
                       for (int64_t i = 0; i < x.numel(); ++i) pd[i] = px[i] >= lo && px[i] <= hi ? pg[i] : 0.0f;
                       return std::vector<Tensor>{dx};
                     },
                     "clamp", {x});
}

Variable abs(const Variable& a) {
  require("abs", {&a});
  Tensor x = a.value();
  return make_result(T::abs(x), {a},
                     [x](const Tensor& g) {
                       Tensor dx = Tensor::empty(x.shape());
                       const float* px = x.data();
                       const float* pg = g.data();
                       float* pd = dx.data();
                       for (int64_t i = 0; i < x.numel(); ++i)
                         pd[i] = px[i] > 0.0f ? pg[i] : (px[i] < 0.0f ? -pg[i] : 0.0f);
                       return std::vector<Tensor>{dx};
                     },
                     "abs", {x});
}

Variable where(const Tensor& cond, const Variable& a, const Variable& b) {
  require("where", {&a, &b});
  if (!cond.defined()) throw T::ShapeError("where: the condition is an undefined tensor");
  const Shape sa = a.shape(), sb = b.shape();
  return make_result(T::where(cond, a.value(), b.value()), {a, b},
                     [cond, sa, sb](const Tensor& g) {
                       const Tensor zero = Tensor::scalar(0.0f);
                       return std::vector<Tensor>{T::sum_to_shape(T::where(cond, g, zero), sa),
                                                  T::sum_to_shape(T::where(cond, zero, g), sb)};
                     },
                     "where", {cond});
}

ExtremumResult max(const Variable& a, int dim, bool keepdim) {
  require("max", {&a});
  T::MaxResult r = T::max(a.value(), dim, keepdim);
  return {extremum_values(a, dim, r, "max"), r.indices};
}

ExtremumResult min(const Variable& a, int dim, bool keepdim) {
  require("min", {&a});
  T::MaxResult r = T::min(a.value(), dim, keepdim);
  return {extremum_values(a, dim, r, "min"), r.indices};
}

Variable index_select(const Variable& a, int dim, const std::vector<int64_t>& indices) {
  require("index_select", {&a});
  const Shape s = a.shape();
  return make_result(T::index_select(a.value(), dim, indices), {a},
                     [s, dim, indices](const Tensor& g) { return std::vector<Tensor>{T::index_add(s, dim, indices, g)}; },
                     "index_select");
}

}  // namespace grevit::autograd
