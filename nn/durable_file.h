// Crash-safe replacement of a file: write a temporary file, then commit_file() it over the
// target. Used by every checkpoint-like file (safetensors, replay buffers, training logs).
#pragma once

#include <string>

namespace grevit::nn {

// Makes the closed, fully written file `tmp` the file `path`: fsyncs `tmp`, renames it over
// `path` and fsyncs the folder, so that after a crash (a power loss included) `path` holds
// either its old contents or the new ones, whole. Throws std::runtime_error naming both files.
void commit_file(const std::string& tmp, const std::string& path);

// fsyncs an existing file (e.g. a log appended to in place). Throws std::runtime_error naming it.
void sync_file(const std::string& path);

}  // namespace grevit::nn
