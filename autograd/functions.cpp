#include "autograd/functions.h"

#include "tensor/ops.h"

namespace grevit::autograd {

namespace T = grevit::tensor;

namespace {
// Ops refuse an undefined input by name instead of dereferencing it.
void require(const char* op, std::initializer_list<const Variable*> inputs) {
  int i = 0;
  for (const Variable* v : inputs) {
    ++i;
    if (!v->defined())
      throw T::ShapeError(std::string(op) + ": input " + std::to_string(i) + " is an undefined Variable");
  }
}

// A tensor the backward reads only when `needed` (the gradient that uses it is wanted).
SavedTensor saved_if(bool needed, const Tensor& t) { return needed ? SavedTensor(t) : SavedTensor(); }
}  // namespace

Variable add(const Variable& a, const Variable& b) {
  require("add", {&a, &b});
  const Shape sa = a.shape(), sb = b.shape();
  return make_result(T::add(a.value(), b.value()), {a, b},
                     [sa, sb](const Tensor& g) {
                       return std::vector<Tensor>{T::sum_to_shape(g, sa), T::sum_to_shape(g, sb)};
                     },
                     "add");
}

Variable sub(const Variable& a, const Variable& b) {
  require("sub", {&a, &b});
  const Shape sa = a.shape(), sb = b.shape();
  return make_result(T::sub(a.value(), b.value()), {a, b},
                     [sa, sb](const Tensor& g) {
                       return std::vector<Tensor>{T::sum_to_shape(g, sa), T::sum_to_shape(T::neg(g), sb)};
                     },
                     "sub");
}

Variable mul(const Variable& a, const Variable& b) {
  require("mul", {&a, &b});
  Tensor va = a.value(), vb = b.value();
  const bool ga = a.requires_grad(), gb = b.requires_grad();
  return make_result(T::mul(va, vb), {a, b},
                     [va, vb, ga, gb](const Tensor& g) {
                       return std::vector<Tensor>{ga ? T::sum_to_shape(T::mul(g, vb), va.shape()) : Tensor(),
                                                  gb ? T::sum_to_shape(T::mul(g, va), vb.shape()) : Tensor()};
                     },
                     "mul", {saved_if(ga, vb), saved_if(gb, va)});
}

Variable div(const Variable& a, const Variable& b) {
  require("div", {&a, &b});
  Tensor va = a.value(), vb = b.value();
  Tensor out = T::div(va, vb);
  const bool ga = a.requires_grad(), gb = b.requires_grad();
  return make_result(out, {a, b},
                     [vb, out, ga, gb, sa = va.shape()](const Tensor& g) {
                       Tensor gq = T::div(g, vb);
                       return std::vector<Tensor>{
                           ga ? T::sum_to_shape(gq, sa) : Tensor(),
                           gb ? T::sum_to_shape(T::neg(T::mul(gq, out)), vb.shape()) : Tensor()};
                     },
                     "div", {vb, saved_if(gb, out)});
}

Variable add_scalar(const Variable& a, float s) {
  require("add_scalar", {&a});
  return make_result(T::add_scalar(a.value(), s), {a}, [](const Tensor& g) { return std::vector<Tensor>{g}; },
                     "add_scalar");
}

Variable mul_scalar(const Variable& a, float s) {
  require("mul_scalar", {&a});
  return make_result(T::mul_scalar(a.value(), s), {a},
                     [s](const Tensor& g) { return std::vector<Tensor>{T::mul_scalar(g, s)}; }, "mul_scalar");
}

Variable neg(const Variable& a) {
  require("neg", {&a});
  return mul_scalar(a, -1.0f);
}

Variable exp(const Variable& a) {
  require("exp", {&a});
  Tensor out = T::exp(a.value());
  return make_result(out, {a}, [out](const Tensor& g) { return std::vector<Tensor>{T::mul(g, out)}; }, "exp",
                     {out});
}

Variable log(const Variable& a) {
  require("log", {&a});
  Tensor x = a.value();
  return make_result(T::log(x), {a}, [x](const Tensor& g) { return std::vector<Tensor>{T::div(g, x)}; }, "log",
                     {x});
}

Variable sqrt(const Variable& a) {
  require("sqrt", {&a});
  Tensor out = T::sqrt(a.value());
  return make_result(out, {a},
                     [out](const Tensor& g) { return std::vector<Tensor>{T::div(T::mul_scalar(g, 0.5f), out)}; },
                     "sqrt", {out});
}

Variable pow(const Variable& a, float e) {
  require("pow", {&a});
  Tensor x = a.value();
  return make_result(T::pow(x, e), {a},
                     [x, e](const Tensor& g) {
                       return std::vector<Tensor>{T::mul(g, T::mul_scalar(T::pow(x, e - 1.0f), e))};
                     },
                     "pow", {x});
}

Variable tanh(const Variable& a) {
  require("tanh", {&a});
  Tensor out = T::tanh(a.value());
  return make_result(out, {a},
                     [out](const Tensor& g) {
                       // d tanh = 1 - tanh^2
                       return std::vector<Tensor>{T::mul(g, T::add_scalar(T::neg(T::mul(out, out)), 1.0f))};
                     },
                     "tanh", {out});
}

Variable sigmoid(const Variable& a) {
  require("sigmoid", {&a});
  Tensor out = T::sigmoid(a.value());
  return make_result(out, {a},
                     [out](const Tensor& g) {
                       return std::vector<Tensor>{T::mul(g, T::mul(out, T::add_scalar(T::neg(out), 1.0f)))};
                     },
                     "sigmoid", {out});
}

Variable relu(const Variable& a) {
  require("relu", {&a});
  Tensor x = a.value();
  return make_result(T::relu(x), {a}, [x](const Tensor& g) { return std::vector<Tensor>{T::relu_backward(x, g)}; },
                     "relu", {x});
}

Variable gelu(const Variable& a) {
  require("gelu", {&a});
  Tensor x = a.value();
  return make_result(T::gelu(x), {a}, [x](const Tensor& g) { return std::vector<Tensor>{T::gelu_backward(x, g)}; },
                     "gelu", {x});
}

namespace {
// Expand a reduced gradient back over `dim` of `shape`.
Tensor expand_over(const Tensor& g, const Shape& shape, int dim, bool keepdim) {
  const int d = dim < 0 ? dim + static_cast<int>(shape.size()) : dim;
  Shape kept = shape;
  kept[static_cast<size_t>(d)] = 1;
  Tensor gk = keepdim ? g : g.reshape(kept);
  return T::add(Tensor::zeros(shape), gk);
}
}  // namespace

Variable sum(const Variable& a, int dim, bool keepdim) {
  require("sum", {&a});
  const Shape s = a.shape();
  return make_result(T::sum(a.value(), dim, keepdim), {a},
                     [s, dim, keepdim](const Tensor& g) { return std::vector<Tensor>{expand_over(g, s, dim, keepdim)}; },
                     "sum");
}

Variable mean(const Variable& a, int dim, bool keepdim) {
  require("mean", {&a});
  const Shape s = a.shape();
  const float n = static_cast<float>(a.dim(dim));
  return make_result(T::mean(a.value(), dim, keepdim), {a},
                     [s, dim, keepdim, n](const Tensor& g) {
                       return std::vector<Tensor>{T::mul_scalar(expand_over(g, s, dim, keepdim), 1.0f / n)};
                     },
                     "mean");
}

Variable sum_all(const Variable& a) {
  require("sum_all", {&a});
  const Shape s = a.shape();
  return make_result(T::sum_all(a.value()), {a},
                     [s](const Tensor& g) { return std::vector<Tensor>{Tensor::full(s, g.item())}; }, "sum_all");
}

Variable mean_all(const Variable& a) {
  require("mean_all", {&a});
  const Shape s = a.shape();
  const float n = static_cast<float>(a.value().numel());
  return make_result(T::mean_all(a.value()), {a},
                     [s, n](const Tensor& g) { return std::vector<Tensor>{Tensor::full(s, g.item() / n)}; },
                     "mean_all");
}

Variable softmax(const Variable& a, const Tensor& mask) {
  require("softmax", {&a});
  Tensor out = T::softmax(a.value(), mask);
  return make_result(out, {a}, [out](const Tensor& g) { return std::vector<Tensor>{T::softmax_backward(out, g)}; },
                     "softmax", {out});
}

Variable log_softmax(const Variable& a, const Tensor& mask) {
  require("log_softmax", {&a});
  Tensor out = T::log_softmax(a.value(), mask);
  return make_result(out, {a},
                     [out](const Tensor& g) { return std::vector<Tensor>{T::log_softmax_backward(out, g)}; },
                     "log_softmax", {out});
}

Variable matmul(const Variable& a, const Variable& b, bool ta, bool tb) {
  require("matmul", {&a, &b});
  Tensor va = a.value(), vb = b.value();
  const bool ga = a.requires_grad(), gb = b.requires_grad();
  return make_result(
      T::matmul(va, vb, ta, tb), {a, b},
      [va, vb, ta, tb, ga, gb](const Tensor& g) {
        // C = op(A) op(B): dop(A) = G op(B)^T, dop(B) = op(A)^T G; undo the op by transposing the product.
        Tensor da, db;
        if (ga) {
          if (ta && va.ndim() == 3 && vb.ndim() == 2)  // no 2-D x 3-D product: dA_i = (G_i op(B)^T)^T
            da = T::transpose(T::matmul(g, vb, false, !tb), 1, 2);
          else
            da = ta ? T::matmul(vb, g, tb, true) : T::matmul(g, vb, false, !tb);
        }
        if (gb) {
          db = tb ? T::matmul(g, va, true, ta) : T::matmul(va, g, !ta, false);
          if (vb.ndim() == 2 && db.ndim() == 3) db = T::sum(db, 0);  // shared matrix: sum over the batch
        }
        return std::vector<Tensor>{da, db};
      },
      "matmul", {saved_if(ga, vb), saved_if(gb, va)});
}

Variable linear(const Variable& x, const Variable& weight, const Variable& bias) {
  require("linear", {&x, &weight});
  Tensor vx = x.value(), vw = weight.value();
  const bool has_bias = bias.defined();
  const bool gx = x.requires_grad();
  std::vector<Variable> inputs{x, weight};
  if (has_bias) inputs.push_back(bias);
  return make_result(T::linear(vx, vw, has_bias ? bias.value() : Tensor()), std::move(inputs),
                     [vx, vw, has_bias, gx](const Tensor& g) {
                       T::LinearGrads lg = T::linear_backward(vx, vw, g, gx, has_bias);
                       std::vector<Tensor> out{lg.dx, lg.dweight};
                       if (has_bias) out.push_back(lg.dbias);
                       return out;
                     },
                     "linear", {vx, saved_if(gx, vw)});
}

Variable linear_residual(const Variable& x, const Variable& weight, const Variable& bias, const Variable& residual) {
  require("linear_residual", {&x, &weight, &residual});
  Tensor vx = x.value(), vw = weight.value();
  const bool has_bias = bias.defined();
  const bool gx = x.requires_grad();
  std::vector<Variable> inputs{x, weight, residual};
  if (has_bias) inputs.push_back(bias);
  return make_result(T::linear(vx, vw, has_bias ? bias.value() : Tensor(), residual.value()), std::move(inputs),
                     [vx, vw, has_bias, gx](const Tensor& g) {
                       T::LinearGrads lg = T::linear_backward(vx, vw, g, gx, has_bias);
                       std::vector<Tensor> out{lg.dx, lg.dweight, g};
                       if (has_bias) out.push_back(lg.dbias);
                       return out;
                     },
                     "linear_residual", {vx, saved_if(gx, vw)});
}

Variable layer_norm(const Variable& x, const Variable& gamma, const Variable& beta, float eps) {
  require("layer_norm", {&x, &gamma, &beta});
  Tensor vx = x.value(), vg = gamma.value();
  T::LayerNormResult r = T::layer_norm(vx, vg, beta.value(), eps);
  Tensor m = r.mean, rs = r.rstd;
  return make_result(r.y, {x, gamma, beta},
                     [vx, vg, m, rs](const Tensor& g) {
                       T::LayerNormGrads lg = T::layer_norm_backward(vx, vg, m, rs, g);
                       return std::vector<Tensor>{lg.dx, lg.dgamma, lg.dbeta};
                     },
                     "layer_norm", {vx, vg});
}

Variable reshape(const Variable& a, const Shape& shape) {
  require("reshape", {&a});
  const Shape s = a.shape();
  return make_result(a.value().reshape(shape), {a},
                     [s](const Tensor& g) { return std::vector<Tensor>{g.reshape(s)}; }, "reshape");
}

Variable transpose(const Variable& a, int d0, int d1) {
  require("transpose", {&a});
  return make_result(T::transpose(a.value(), d0, d1), {a},
                     [d0, d1](const Tensor& g) { return std::vector<Tensor>{T::transpose(g, d0, d1)}; },
                     "transpose");
}

Variable slice(const Variable& a, int dim, int64_t begin, int64_t end) {
  require("slice", {&a});
  const Shape s = a.shape();
  Tensor out = T::slice(a.value(), dim, begin, end);
  if (begin < 0) begin += a.dim(dim);  // a negative begin counts from the end (valid: slice checked it)
  return make_result(out, {a},
                     [s, dim, begin](const Tensor& g) {
                       Tensor full = Tensor::zeros(s);
                       T::copy_into_slice(full, dim, begin, g);
                       return std::vector<Tensor>{full};
                     },
                     "slice");
}

Variable concat(const std::vector<Variable>& parts, int dim) {
  for (const Variable& p : parts) require("concat", {&p});
  std::vector<Tensor> values;
  std::vector<int64_t> sizes;
  for (const Variable& p : parts) {
    values.push_back(p.value());
    sizes.push_back(p.dim(dim));
  }
  return make_result(T::concat(values, dim), parts,
                     [sizes, dim](const Tensor& g) {
                       std::vector<Tensor> out;
                       int64_t at = 0;
                       for (int64_t s : sizes) {
                         out.push_back(T::slice(g, dim, at, at + s));
                         at += s;
                       }
                       return out;
                     },
                     "concat");
}

Variable gather(const Variable& a, int dim, const std::vector<int64_t>& index, const Shape& index_shape) {
  require("gather", {&a});
  const Shape s = a.shape();
  return make_result(T::gather(a.value(), dim, index, index_shape), {a},
                     [s, dim, index](const Tensor& g) {
                       return std::vector<Tensor>{T::scatter_add(s, dim, index, g)};
                     },
                     "gather");
}

}  // namespace grevit::autograd
