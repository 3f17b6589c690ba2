// Fuzzes the safetensors loader on both of its paths: a stream of known size (a regular file)
// and one of unknown size (a pipe). Any bytes either load into tensors that match their header,
// or throw std::runtime_error naming the input.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <sstream>
#include <string>

#include "nn/safetensors.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string bytes(reinterpret_cast<const char*>(data), size);
  for (const bool known_size : {true, false}) {
    std::istringstream in(bytes);
    try {
      const auto f = grevit::nn::read_safetensors(in, "fuzz", known_size ? std::optional<uint64_t>(size) : std::nullopt);
      int64_t floats = 0;
      for (const auto& [name, t] : f.tensors) {
        floats += t.numel();
        volatile float sink = 0;  // touch every value: a tensor larger than its bytes would be caught by ASan
        for (int64_t i = 0; i < t.numel(); ++i) sink = sink + t.data()[i];
      }
      if (static_cast<uint64_t>(floats) * 4 + 8 > size) std::abort();  // tensors can't hold more than the input
    } catch (const std::runtime_error& e) {
      if (std::string(e.what()).rfind("fuzz", 0) != 0) std::abort();  // every message names the input
    }
  }
  return 0;
}
