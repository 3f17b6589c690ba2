#include "tensor/tensor.h"

#include <algorithm>
#include <cstdlib>
#include <cstring>
#include <map>
#include <mutex>
#include <ostream>
#include <sstream>

namespace grevit::tensor {

namespace {

// Caching allocator: freed buffers are kept in a free list per size class and handed out again.
// Training repeats its shapes every step, so sizes hit almost always; a cap on the cached bytes
// keeps a program that changes shapes from growing without bound.
class BufferCache {
 public:
  static BufferCache& instance() {
    static BufferCache* cache = new BufferCache();  // never destroyed: tensors may outlive main
    return *cache;
  }

  float* acquire(int64_t size) {
    const size_t bytes = byte_size(size);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto it = free_.find(bytes);
      if (it != free_.end() && !it->second.empty()) {
        float* p = it->second.back();
        it->second.pop_back();
        cached_bytes_ -= static_cast<int64_t>(bytes);
        ++hits_;
        return p;
      }
      ++fresh_;
    }
    void* p = std::aligned_alloc(64, bytes);
    if (p == nullptr) throw std::bad_alloc();
    return static_cast<float*>(p);
  }

  void release(float* p, int64_t size) {
    const size_t bytes = byte_size(size);
    std::lock_guard<std::mutex> lock(mutex_);
    if (cached_bytes_ + static_cast<int64_t>(bytes) > kMaxCachedBytes) {
      std::free(p);
      return;
    }
    free_[bytes].push_back(p);
    cached_bytes_ += static_cast<int64_t>(bytes);
  }

  AllocatorStats stats() {
    std::lock_guard<std::mutex> lock(mutex_);
    return {fresh_, hits_, cached_bytes_};
  }

  void clear() {
    std::lock_guard<std::mutex> lock(mutex_);
    for (auto& [bytes, list] : free_)
      for (float* p : list) std::free(p);
    free_.clear();
    cached_bytes_ = 0;
  }

 private:
  static constexpr int64_t kMaxCachedBytes = int64_t{1} << 30;
  // Size classes: a request is rounded up to one of eight steps per power of two (at most 12.5%
  // waste), so tensors whose sizes vary a little from step to step (a batch with another number
  // of rows) still reuse each other's buffers instead of filling the cache with exact sizes.
  static size_t byte_size(int64_t size) {
    size_t bytes = static_cast<size_t>(std::max<int64_t>(size, 1)) * sizeof(float);
    bytes = (bytes + 63) / 64 * 64;  // aligned_alloc wants a multiple of the alignment
    if (bytes <= 4096) return bytes;
    size_t top = 1;
    while (top * 2 <= bytes) top *= 2;
    const size_t step = top / 8;
    return (bytes + step - 1) / step * step;
  }
  std::mutex mutex_;
  std::map<size_t, std::vector<float*>> free_;
  int64_t cached_bytes_ = 0, fresh_ = 0, hits_ = 0;
};

}  // namespace

Storage::Storage(int64_t size, Device device)
    : data_(BufferCache::instance().acquire(size)), size_(size), device_(device) {}

Storage::~Storage() { BufferCache::instance().release(data_, size_); }

AllocatorStats allocator_stats() { return BufferCache::instance().stats(); }
void release_cached_buffers() { BufferCache::instance().clear(); }

std::string shape_string(const Shape& shape) {
  std::ostringstream os;
  os << '[';
  for (size_t i = 0; i < shape.size(); ++i) os << (i ? ", " : "") << shape[i];
  os << ']';
  return os.str();
}

int64_t shape_numel(const Shape& shape) {
  bool any_zero = false;
  for (int64_t s : shape) {
    if (s < 0) throw ShapeError("negative dimension in shape " + shape_string(shape));
    any_zero = any_zero || s == 0;
  }
  if (any_zero) return 0;
  int64_t n = 1;
  for (int64_t s : shape) {
    // Checked: a shape read from a file may ask for more elements than int64 counts (or than a
    // byte count of 4 per element can hold), which would wrap into a small, wrong size.
    if (n > kMaxNumel / s)
      throw ShapeError("shape " + shape_string(shape) + " has more than " + std::to_string(kMaxNumel) + " elements");
    n *= s;
  }
  return n;
}

Tensor Tensor::empty(const Shape& shape, Device device) {
  Tensor t;
  t.numel_ = shape_numel(shape);
  t.shape_ = shape;
  t.storage_ = std::make_shared<Storage>(t.numel_, device);
  return t;
}

Tensor Tensor::zeros(const Shape& shape) {
  Tensor t = empty(shape);
  std::memset(t.data(), 0, static_cast<size_t>(t.numel_) * sizeof(float));
  return t;
}

Tensor Tensor::full(const Shape& shape, float value) {
  Tensor t = empty(shape);
  std::fill_n(t.data(), t.numel_, value);
  return t;
}

Tensor Tensor::from_vector(const Shape& shape, const std::vector<float>& values) {
  if (shape_numel(shape) != static_cast<int64_t>(values.size()))
    throw ShapeError("from_vector: shape " + shape_string(shape) + " holds " +
                     std::to_string(shape_numel(shape)) + " values, got " + std::to_string(values.size()));
  Tensor t = empty(shape);
  std::copy(values.begin(), values.end(), t.data());
  return t;
}

void Tensor::throw_undefined(const char* accessor) {
  throw ShapeError(std::string("Tensor::") + accessor +
                   ": the tensor is undefined (default-constructed, or a gradient that no backward has reached)");
}

int64_t Tensor::dim(int i) const {
  const int n = ndim();
  const int j = i < 0 ? i + n : i;
  if (j < 0 || j >= n)
    throw ShapeError("dimension " + std::to_string(i) + " out of range for shape " + shape_string(shape_));
  return shape_[static_cast<size_t>(j)];
}

float Tensor::item() const {
  if (!storage_) throw_undefined("item()");
  if (numel_ != 1) throw ShapeError("item() needs one element, shape is " + shape_string(shape_));
  return *data();
}

std::vector<float> Tensor::to_vector() const {
  if (!defined()) return {};
  return std::vector<float>(data(), data() + numel_);
}

Tensor Tensor::reshape(const Shape& shape) const {
  if (!storage_) throw_undefined("reshape()");
  Shape out = shape;
  int64_t known = 1;
  int infer = -1;
  for (size_t i = 0; i < out.size(); ++i) {
    if (out[i] == -1) {
      if (infer >= 0) throw ShapeError("reshape: more than one -1 in " + shape_string(shape));
      infer = static_cast<int>(i);
    } else {
      if (out[i] < 0) throw ShapeError("reshape: negative size in " + shape_string(shape));
      known *= out[i];
    }
  }
  if (infer >= 0) {
    if (known == 0 || numel_ % known != 0)
      throw ShapeError("reshape: cannot reshape " + shape_string(shape_) + " into " + shape_string(shape));
    out[static_cast<size_t>(infer)] = numel_ / known;
  }
  if (shape_numel(out) != numel_)
    throw ShapeError("reshape: cannot reshape " + shape_string(shape_) + " into " + shape_string(shape));
  Tensor t = *this;
  t.shape_ = out;
  return t;
}

Tensor Tensor::rows(int64_t begin, int64_t end) const {
  if (!storage_) throw_undefined("rows()");
  if (ndim() == 0 || begin < 0 || end < begin || end > shape_[0])
    throw ShapeError("rows(" + std::to_string(begin) + ", " + std::to_string(end) + ") out of range for shape " +
                     shape_string(shape_));
  const int64_t row = shape_[0] == 0 ? 0 : numel_ / shape_[0];
  Tensor t = *this;
  t.shape_[0] = end - begin;
  t.offset_ += begin * row;
  t.numel_ = (end - begin) * row;
  return t;
}

Tensor Tensor::clone() const {
  if (!storage_) throw_undefined("clone()");
  Tensor t = empty(shape_, device());
  std::memcpy(t.data(), data(), static_cast<size_t>(numel_) * sizeof(float));
  return t;
}

namespace {
constexpr int64_t kPrintEdge = 3;  // entries shown at each end of a long dimension

void print_values(std::ostream& os, const float* data, const Shape& shape, size_t dim, int64_t stride) {
  const int64_t len = shape[dim];
  const int64_t inner = stride / std::max<int64_t>(len, 1);
  os << '{';
  for (int64_t i = 0; i < len; ++i) {
    if (len > 2 * kPrintEdge && i == kPrintEdge) {
      os << ", ...";
      i = len - kPrintEdge - 1;
      continue;
    }
    if (i > 0) os << ", ";
    if (dim + 1 == shape.size())
      os << data[i];
    else
      print_values(os, data + i * inner, shape, dim + 1, inner);
  }
  os << '}';
}
}  // namespace

std::ostream& operator<<(std::ostream& os, const Tensor& t) {
  if (!t.defined()) return os << "Tensor(undefined)";
  os << "Tensor" << shape_string(t.shape()) << ' ';
  if (t.ndim() == 0) return os << t.data()[0];
  print_values(os, t.data(), t.shape(), 0, t.numel());
  return os;
}

}  // namespace grevit::tensor
