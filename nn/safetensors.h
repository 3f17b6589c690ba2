// Save and load named float32 tensors in the safetensors format (an 8-byte little-endian header
// length, a JSON header naming each tensor's dtype, shape and byte range, then the raw data), so
// that other tools (Python's safetensors, for one) read the weights as they are.
#pragma once

#include <map>
#include <string>

#include "nn/module.h"

namespace grevit::nn {

struct SafetensorsFile {
  std::map<std::string, Tensor> tensors;
  std::map<std::string, std::string> metadata;  // the optional "__metadata__" string map
};

// Writes atomically: to "<path>.tmp", flushed, then renamed over `path`, so a kill during the
// write leaves the previous file intact. Throws std::runtime_error naming the file on failure.
void save_safetensors(const std::string& path, const NamedTensors& tensors,
                      const std::map<std::string, std::string>& metadata = {});
// Throws std::runtime_error naming the file (and the tensor) when the file is missing,
// truncated, not safetensors, or holds a dtype other than F32.
SafetensorsFile load_safetensors(const std::string& path);

// A module's parameters to and from a file.
void save_module(const std::string& path, const Module& module, const std::map<std::string, std::string>& metadata = {});
// Returns the file's metadata after loading every parameter (shapes must match exactly).
std::map<std::string, std::string> load_module(const std::string& path, Module& module);

}  // namespace grevit::nn
