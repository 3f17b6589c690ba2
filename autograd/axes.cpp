#include "autograd/axes.h"

#include <string>

#include "autograd/functions.h"
#include "tensor/indexing.h"

namespace grevit::autograd {

namespace T = grevit::tensor;

namespace {
void require(const char* op, const Variable& v, int index = 1) {
  if (!v.defined())
    throw T::ShapeError(std::string(op) + ": input " + std::to_string(index) + " is an undefined Variable");
}

int normalise_dim(int dim, int ndim, const char* op) {
  const int d = dim < 0 ? dim + ndim : dim;
  if (d < 0 || d >= ndim)
    throw T::ShapeError(std::string(op) + ": dimension " + std::to_string(dim) + " out of range for " +
                        std::to_string(ndim) + "-d tensor");
  return d;
}
}  // namespace

Variable permute(const Variable& a, const std::vector<int>& dims) {
  require("permute", a);
  Tensor out = T::permute(a.value(), dims);
  return make_result(out, {a},
                     [inverse = T::inverse_permutation(dims)](const Tensor& g) {
                       return std::vector<Tensor>{T::permute(g, inverse)};
                     },
                     "permute");
}

// Over an inner axis: that axis is swapped to the end, where the kernels work, and back; the
// gradient runs through the same transposes.
Variable softmax(const Variable& a, int dim) {
  require("softmax", a);
  const int last = a.value().ndim() - 1, d = normalise_dim(dim, a.value().ndim(), "softmax");
  if (d == last) return softmax(a, Tensor());
  return transpose(softmax(transpose(a, d, last), Tensor()), d, last);
}

Variable log_softmax(const Variable& a, int dim) {
  require("log_softmax", a);
  const int last = a.value().ndim() - 1, d = normalise_dim(dim, a.value().ndim(), "log_softmax");
  if (d == last) return log_softmax(a, Tensor());
  return transpose(log_softmax(transpose(a, d, last), Tensor()), d, last);
}

Variable broadcast_matmul(const Variable& a, const Variable& b, bool ta, bool tb) {
  require("broadcast_matmul", a, 1);
  require("broadcast_matmul", b, 2);
  Tensor va = a.value(), vb = b.value();
  const bool ga = a.requires_grad(), gb = b.requires_grad();
  return make_result(T::broadcast_matmul(va, vb, ta, tb), {a, b},
                     [va, vb, ta, tb, ga, gb](const Tensor& g) {
                       // C = op(A) op(B): dop(A) = G op(B)^T and dop(B) = op(A)^T G, transposed back
                       // where A or B was used transposed, then summed over broadcast batch dimensions.
                       Tensor da, db;
                       if (ga)
                         da = T::sum_to_shape(
                             ta ? T::broadcast_matmul(vb, g, tb, true) : T::broadcast_matmul(g, vb, false, !tb),
                             va.shape());
                       if (gb)
                         db = T::sum_to_shape(
                             tb ? T::broadcast_matmul(g, va, true, ta) : T::broadcast_matmul(va, g, !ta, false),
                             vb.shape());
                       return std::vector<Tensor>{da, db};
                     },
                     "broadcast_matmul", {ga ? SavedTensor(vb) : SavedTensor(), gb ? SavedTensor(va) : SavedTensor()});
}

}  // namespace grevit::autograd
