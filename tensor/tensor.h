// grevit::tensor — a small float32 tensor: a shape, a contiguous buffer, cheap views.
//
// Design choices, and why:
// - Every tensor is contiguous and row-major. Views exist only where they cost nothing to keep
//   contiguous: reshape, and a range of the leading dimension (`rows`). Everything else
//   (transpose, slice of an inner dimension) copies. Kernels then never deal with strides, which
//   keeps them short and fast; the copies are cheap at this project's sizes.
// - Buffers come from a caching allocator keyed by size class (tensor.cpp). RL training repeats the
//   same shapes every step, so after the first step no large allocation touches the OS again.
// - A Device tag sits on every buffer: the seam for a later CUDA backend. Today only CPU exists,
//   and ops check it (ops.cpp) so a future device cannot reach a CPU kernel by accident.
// - Every buffer carries a version counter, shared by all views of it. What counts as a write,
//   and bumps it: the non-const data() (every kernel and every op writes through it, and so do
//   the optimisers' in-place updates, Module::load_state and copy_into_slice). Reading through
//   the const data() does not. Autograd records the version of each tensor an op saves for its
//   backward and refuses the backward if it moved (autograd/variable.h), so a value changed in
//   place after it was saved gives an error, never a silently wrong gradient. A read through a
//   non-const tensor also counts: read saved values through a const reference (std::as_const).
#pragma once

#include <atomic>
#include <cstdint>
#include <initializer_list>
#include <iosfwd>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace grevit::tensor {

enum class Device { CPU };

using Shape = std::vector<int64_t>;

std::string shape_string(const Shape& shape);
// The most elements a tensor may have: its float byte count (4 per element) still fits int64.
constexpr int64_t kMaxNumel = INT64_MAX / 4;
// The element count of a shape; throws ShapeError for a negative dimension or a count above
// kMaxNumel (checked arithmetic: shapes come from files too).
int64_t shape_numel(const Shape& shape);

// Thrown for shape mismatches and other misuse of the API; the message names the op and shapes.
class ShapeError : public std::invalid_argument {
 public:
  using std::invalid_argument::invalid_argument;
};

// A reference-counted, 64-byte aligned float buffer. Returned to the cache when the last tensor
// using it goes away.
class Storage {
 public:
  Storage(int64_t size, Device device);
  ~Storage();
  Storage(const Storage&) = delete;
  Storage& operator=(const Storage&) = delete;
  float* data() { return data_; }
  const float* data() const { return data_; }
  int64_t size() const { return size_; }
  Device device() const { return device_; }

  // The number of writes so far. Bumped by a relaxed load and store, not a locked increment: it
  // costs a plain add per write. Concurrent writers (rows of one batch filled by several threads)
  // may lose increments, but every value stored after a version was read is above it, so a saved
  // version is still told apart from the current one, which is all the check needs.
  uint64_t version() const { return version_.load(std::memory_order_relaxed); }
  void bump_version() { version_.store(version_.load(std::memory_order_relaxed) + 1, std::memory_order_relaxed); }

 private:
  float* data_;
  int64_t size_;
  Device device_;
  std::atomic<uint64_t> version_{0};
};

// Counters of the caching allocator, for tests and benchmarks.
struct AllocatorStats {
  int64_t fresh_allocations = 0;  // buffers obtained from the system
  int64_t cache_hits = 0;         // buffers reused from the cache
  int64_t cached_bytes = 0;       // bytes held in the cache right now
};
AllocatorStats allocator_stats();
void release_cached_buffers();  // hand every cached buffer back to the system

class Tensor {
 public:
  Tensor() = default;  // undefined tensor: defined() is false

  // Uninitialised contents: only for outputs a kernel overwrites entirely.
  static Tensor empty(const Shape& shape, Device device = Device::CPU);
  static Tensor zeros(const Shape& shape);
  static Tensor full(const Shape& shape, float value);
  static Tensor ones(const Shape& shape) { return full(shape, 1.0f); }
  static Tensor scalar(float value) { return full({}, value); }
  static Tensor from_vector(const Shape& shape, const std::vector<float>& values);

  bool defined() const { return storage_ != nullptr; }
  const Shape& shape() const { return shape_; }
  int ndim() const { return static_cast<int>(shape_.size()); }
  // Size of dimension i; negative i counts from the end, as in Python.
  int64_t dim(int i) const;
  int64_t numel() const { return numel_; }
  Device device() const { return storage_ ? storage_->device() : Device::CPU; }

  // The elements. The non-const form counts as a write (it bumps version()); both throw for an
  // undefined tensor (a default-constructed one, or a gradient no backward has reached yet).
  float* data() {
    if (!storage_) throw_undefined("data()");
    storage_->bump_version();
    return storage_->data() + offset_;
  }
  const float* data() const {
    if (!storage_) throw_undefined("data()");
    return storage_->data() + offset_;
  }
  // Writes to this tensor's storage so far (any view of it); see the file comment.
  uint64_t version() const {
    if (!storage_) throw_undefined("version()");
    return storage_->version();
  }
  // The single value of a one-element tensor.
  float item() const;
  std::vector<float> to_vector() const;

  // Views (share the buffer).
  Tensor reshape(const Shape& shape) const;  // one entry may be -1
  Tensor rows(int64_t begin, int64_t end) const;  // [begin, end) of dimension 0
  // A fresh copy.
  Tensor clone() const;
  // True when both tensors read the same memory (used to keep gradient buffers private).
  bool shares_storage_with(const Tensor& other) const { return storage_ == other.storage_; }
  long storage_use_count() const { return storage_.use_count(); }
  // The buffer itself (shared by every view), read-only: autograd keeps it to watch its version.
  std::shared_ptr<const Storage> storage() const { return storage_; }

 private:
  [[noreturn]] static void throw_undefined(const char* accessor);
  std::shared_ptr<Storage> storage_;
  int64_t offset_ = 0;
  int64_t numel_ = 0;
  Shape shape_;
};

// Prints "Tensor[2, 3] {{1, 2, 3}, {4, 5, 6}}": the shape, then the values nested by dimension.
// A dimension longer than 6 shows its first and last 3 entries around "...", so a large tensor
// prints in a few lines; an undefined one prints "Tensor(undefined)".
std::ostream& operator<<(std::ostream& os, const Tensor& t);

}  // namespace grevit::tensor
