// Save and load named float32 tensors in the safetensors format (an 8-byte little-endian header
// length, a JSON header naming each tensor's dtype, shape and byte range, then the raw data), so
// that other tools (Python's safetensors, for one) read the weights as they are.
#pragma once

#include <cstdint>
#include <iosfwd>
#include <map>
#include <optional>
#include <string>

#include "nn/module.h"

namespace grevit::nn {

struct SafetensorsFile {
  std::map<std::string, Tensor> tensors;
  std::map<std::string, std::string> metadata;  // the optional "__metadata__" string map
};

// Writes atomically: to "<path>.tmp", synced to disk, then renamed over `path` (nn::commit_file),
// so a kill or a power loss during the write leaves the previous file intact. Throws std::runtime_error naming the file on failure.
void save_safetensors(const std::string& path, const NamedTensors& tensors,
                      const std::map<std::string, std::string>& metadata = {});
// Throws std::runtime_error naming the file (and the tensor) when the file is missing, a
// directory, truncated, not safetensors, or holds a dtype other than F32.
//
// Checks what the format's specification requires: a header of at most 100 MB that is strict
// JSON (UTF-8, no duplicate keys), non-negative integer shapes and offsets whose byte counts do
// not overflow, tensors lying back to back from byte 0 without holes, overlaps or aliases, and
// nothing after the last one. Pipes and other non-seekable paths are read in bounded pieces.
SafetensorsFile load_safetensors(const std::string& path);
// The same from a stream; `origin` names it in messages. With `size` (the stream's length in
// bytes, when known) sizes are checked before anything is read.
SafetensorsFile read_safetensors(std::istream& in, const std::string& origin, std::optional<uint64_t> size = {});

// A module's parameters to and from a file.
void save_module(const std::string& path, const Module& module, const std::map<std::string, std::string>& metadata = {});
// Returns the file's metadata after loading every parameter (shapes must match exactly).
std::map<std::string, std::string> load_module(const std::string& path, Module& module);

}  // namespace grevit::nn
