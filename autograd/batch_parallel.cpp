#include "autograd/batch_parallel.h"

#include <algorithm>
#include <exception>
#include <cstring>
#include <memory>
#include <mutex>
#include <stdexcept>
#include <string>
#include <utility>

#include "tensor/ops.h"

#ifdef _OPENMP
#include <omp.h>
#endif

namespace grevit::autograd {

namespace {

thread_local bool t_in_chunk = false;

// What a chunk's thread carries: the caller's grad mode, and the mark that nested calls run directly.
struct ChunkScope {
  GradModeGuard grad_mode;
  bool previous = t_in_chunk;
  explicit ChunkScope(bool grad) : grad_mode(grad) { t_in_chunk = true; }
  ~ChunkScope() { t_in_chunk = previous; }
};

bool inside_parallel_region() {
#ifdef _OPENMP
  return omp_in_parallel() != 0;
#else
  return false;
#endif
}

// Runs body(c) for every chunk, dynamically scheduled, the largest chunks (by rows) handed out
// first: the last ones then are the smallest, so the region's closing barrier waits less for the
// thread that took the last (a thread slowed by a busy core most of all). Which thread runs a
// chunk, and when, changes no result. The first exception (in chunk order) is rethrown once all
// chunks have ended, since none may leave an OpenMP region.
template <class Body>
void for_each_chunk(const std::vector<int64_t>& starts, const Body& body) {
  const int64_t chunks = static_cast<int64_t>(starts.size()) - 1;
  std::vector<int64_t> order(static_cast<size_t>(chunks));
  for (int64_t c = 0; c < chunks; ++c) order[static_cast<size_t>(c)] = c;
  const auto rows = [&](int64_t c) { return starts[static_cast<size_t>(c) + 1] - starts[static_cast<size_t>(c)]; };
  std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return rows(a) > rows(b); });
  std::vector<std::exception_ptr> errors(static_cast<size_t>(chunks));
#pragma omp parallel for schedule(dynamic, 1)
  for (int64_t i = 0; i < chunks; ++i) {
    const int64_t c = order[static_cast<size_t>(i)];
    try {
      body(c);
    } catch (...) {
      errors[static_cast<size_t>(c)] = std::current_exception();
    }
  }
  for (const auto& e : errors)
    if (e) std::rethrow_exception(e);
}

// Each chunk's input leaf and result (the root of its own graph), kept for the backward.
struct ChunkGraphs {
  std::vector<Variable> inputs, outputs;
};

}  // namespace

bool in_batch_parallel_chunk() { return t_in_chunk; }

namespace {

// fn(input rows, r0, r1) for each chunk; `x` is the input (undefined for the row-range form).
using ChunkFn = std::function<Variable(const Variable& in, int64_t r0, int64_t r1)>;

// Chunk c is rows [starts[c], starts[c + 1]) (starts ends with the row count).
Variable run_chunks(const Variable& x, std::shared_ptr<const std::vector<int64_t>> starts,
                    const std::vector<Variable>& parameters, const ChunkFn& fn) {
  const int64_t chunks = static_cast<int64_t>(starts->size()) - 1, rows = starts->back();

  const bool grad = grad_enabled();
  auto graphs = std::make_shared<ChunkGraphs>();
  graphs->inputs.resize(static_cast<size_t>(chunks));
  graphs->outputs.resize(static_cast<size_t>(chunks));
  // The result is allocated by the first chunk to finish (only then is its shape known); every
  // chunk copies its rows into it inside the one parallel region.
  std::mutex allocation;
  Tensor value;
  float* value_data = nullptr;
  int64_t row_size = 0;
  for_each_chunk(*starts, [&](int64_t c) {
    ChunkScope scope(grad);
    const int64_t r0 = (*starts)[static_cast<size_t>(c)], r1 = (*starts)[static_cast<size_t>(c) + 1];
    Variable in = x.defined() ? Variable(x.value().rows(r0, r1), grad && x.requires_grad()) : Variable();
    Variable out = fn(in, r0, r1);
    if (out.value().ndim() < 1 || out.dim(0) != r1 - r0)
      throw tensor::ShapeError("batch_parallel: the function turned a chunk of " + std::to_string(r1 - r0) +
                               " rows into " + tensor::shape_string(out.shape()) +
                               "; it must keep dim 0 (one output row per input row)");
    {
      std::lock_guard<std::mutex> lock(allocation);
      Shape full = out.shape();
      full[0] = rows;
      if (!value_data) {
        value = Tensor::empty(full);
        value_data = value.data();
        row_size = out.value().numel() / (r1 - r0);
      } else if (value.shape() != full) {
        throw tensor::ShapeError("batch_parallel: the function gave chunks of different shapes (" +
                                 tensor::shape_string(value.shape()) + " and " + tensor::shape_string(full) +
                                 " in all)");
      }
    }
    std::memcpy(value_data + r0 * row_size, std::as_const(out).value().data(), static_cast<size_t>((r1 - r0) * row_size) * sizeof(float));
    graphs->inputs[static_cast<size_t>(c)] = std::move(in);
    graphs->outputs[static_cast<size_t>(c)] = std::move(out);
  });
  bool needs_grad = false;
  for (const Variable& out : graphs->outputs) needs_grad = needs_grad || out.requires_grad();
  if (!needs_grad) return Variable(std::move(value), false);

  std::vector<Variable> inputs;
  if (x.defined()) inputs.push_back(x);
  std::vector<SavedTensor> saved;  // the parameters' values, which the chunks' graphs read
  for (const Variable& p : parameters) {
    inputs.push_back(p);
    saved.emplace_back(p.value());
  }
  const Shape x_shape = x.defined() ? x.shape() : Shape{};
  const bool has_x = x.defined(), x_needs = has_x && x.requires_grad();
  std::vector<const void*> ids;
  for (const Variable& p : parameters) ids.push_back(p.id());
  auto backward = [graphs, chunks, starts, rows, x_shape, has_x, x_needs, ids](const Tensor& g) {
    const bool retain = backward_retains_graph();
    std::vector<LeafGradients> captured(static_cast<size_t>(chunks));
    const size_t first_parameter = has_x ? 1 : 0;
    std::vector<Tensor> grads(first_parameter + ids.size());
    // The input's gradient is written in place by each chunk, inside the region.
    float* dx = nullptr;
    int64_t dx_row_size = 0;
    if (x_needs) {
      grads[0] = Tensor::empty(x_shape);  // every chunk writes its rows (zeros where it has none)
      dx = grads[0].data();
      dx_row_size = grads[0].numel() / std::max<int64_t>(rows, 1);
    }
    for_each_chunk(*starts, [&](int64_t c) {
      const Variable& out = graphs->outputs[static_cast<size_t>(c)];
      if (!out.requires_grad()) {
        const int64_t r0 = (*starts)[static_cast<size_t>(c)], r1 = (*starts)[static_cast<size_t>(c) + 1];
        if (dx) std::fill_n(dx + r0 * dx_row_size, (r1 - r0) * dx_row_size, 0.0f);
        return;
      }
      ChunkScope scope(true);
      LeafGradients& leaves = captured[static_cast<size_t>(c)];
      {
        LeafGradientCapture capture(&leaves);
        const int64_t r0 = (*starts)[static_cast<size_t>(c)], r1 = (*starts)[static_cast<size_t>(c) + 1];
        out.backward(g.rows(r0, r1), BackwardOptions{.retain_graph = retain});
        const Variable& in = graphs->inputs[static_cast<size_t>(c)];
        auto it = in.defined() ? leaves.find(in.id()) : leaves.end();
        if (dx) {
          float* rows_dx = dx + r0 * dx_row_size;
          const size_t count = static_cast<size_t>((r1 - r0) * dx_row_size);
          if (it != leaves.end())
            std::memcpy(rows_dx, std::as_const(it->second).data(), count * sizeof(float));
          else
            std::fill_n(rows_dx, count, 0.0f);
        }
        if (it != leaves.end()) leaves.erase(it);
      }
    });
    // The parameters' gradients: summed over the chunks in chunk order.
    for (int64_t c = 0; c < chunks; ++c) {
      LeafGradients& leaves = captured[static_cast<size_t>(c)];
      size_t known = 0;
      for (size_t k = 0; k < ids.size(); ++k) {
        auto it = leaves.find(ids[k]);
        if (it == leaves.end()) continue;
        ++known;
        Tensor& sum = grads[first_parameter + k];
        if (!sum.defined()) {
          sum = std::move(it->second);  // captured gradients are private buffers
        } else {
          float* s = sum.data();
          const float* d = std::as_const(it->second).data();
          for (int64_t i = 0, n = sum.numel(); i < n; ++i) s[i] += d[i];
        }
      }
      if (known != leaves.size())
        throw std::logic_error(
            "batch_parallel: the function reached a variable that needs a gradient but is neither its input "
            "nor one of the parameters passed to batch_parallel (pass every parameter the function reads)");
    }
    if (!retain) graphs->outputs.clear();  // the chunks' graphs are spent
    return grads;
  };
  return make_result(std::move(value), std::move(inputs), std::move(backward), "batch_parallel", saved);
}

bool runs_directly(int64_t rows, int64_t chunk_rows) {
  if (chunk_rows < 1)
    throw std::invalid_argument("batch_parallel: chunk_rows must be at least 1, not " + std::to_string(chunk_rows));
  return rows <= chunk_rows || t_in_chunk || inside_parallel_region();
}

std::shared_ptr<const std::vector<int64_t>> even_chunks(int64_t rows, int64_t chunk_rows) {
  auto starts = std::make_shared<std::vector<int64_t>>();
  for (int64_t r = 0; r < rows; r += chunk_rows) starts->push_back(r);
  starts->push_back(rows);
  return starts;
}

}  // namespace

Variable batch_parallel(const Variable& x, const std::vector<Variable>& parameters, int64_t chunk_rows,
                        const std::function<Variable(const Variable&)>& fn) {
  if (x.value().ndim() < 1) throw tensor::ShapeError("batch_parallel: the input needs a batch dimension (dim 0)");
  if (runs_directly(x.dim(0), chunk_rows)) return fn(x);
  return run_chunks(x, even_chunks(x.dim(0), chunk_rows), parameters,
                    [&fn](const Variable& in, int64_t, int64_t) { return fn(in); });
}

Variable batch_parallel(int64_t rows, const std::vector<Variable>& parameters, int64_t chunk_rows,
                        const std::function<Variable(int64_t r0, int64_t r1)>& fn) {
  if (rows < 1) throw std::invalid_argument("batch_parallel: no rows");
  if (runs_directly(rows, chunk_rows)) return fn(0, rows);
  return run_chunks(Variable(), even_chunks(rows, chunk_rows), parameters,
                    [&fn](const Variable&, int64_t r0, int64_t r1) { return fn(r0, r1); });
}

Variable batch_parallel(const std::vector<int64_t>& chunk_starts, const std::vector<Variable>& parameters,
                        const std::function<Variable(int64_t r0, int64_t r1)>& fn) {
  if (chunk_starts.size() < 2 || chunk_starts.front() != 0)
    throw std::invalid_argument("batch_parallel: chunk_starts must begin at 0 and end with the row count");
  for (size_t i = 1; i < chunk_starts.size(); ++i)
    if (chunk_starts[i] <= chunk_starts[i - 1])
      throw std::invalid_argument("batch_parallel: chunk_starts must increase (chunk " + std::to_string(i - 1) +
                                  " would be empty)");
  const int64_t rows = chunk_starts.back();
  if (chunk_starts.size() == 2 || t_in_chunk || inside_parallel_region()) return fn(0, rows);
  return run_chunks(Variable(), std::make_shared<const std::vector<int64_t>>(chunk_starts), parameters,
                    [&fn](const Variable&, int64_t r0, int64_t r1) { return fn(r0, r1); });
}

}  // namespace grevit::autograd
