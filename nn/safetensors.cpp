#include "nn/safetensors.h"

#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <vector>

namespace grevit::nn {

namespace {

static_assert(sizeof(float) == 4, "safetensors F32 needs 4-byte floats");

std::string json_escape(const std::string& s) {
  std::string out;
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char buf[8];
      std::snprintf(buf, sizeof buf, "\\u%04x", c);
      out += buf;
    } else {
      out += c;
    }
  }
  return out;
}

// A minimal JSON reader for the safetensors header: objects, arrays, strings, integers.
class HeaderParser {
 public:
  HeaderParser(const std::string& text, const std::string& file) : s_(text), file_(file) {}

  SafetensorsFile parse(const std::vector<char>& data) {
    SafetensorsFile out;
    expect('{');
    if (peek() == '}') {
      ++i_;
      return out;
    }
    while (true) {
      const std::string name = string();
      expect(':');
      if (name == "__metadata__") {
        expect('{');
        if (peek() != '}')
          while (true) {
            std::string k = string();
            expect(':');
            out.metadata[k] = string();
            if (peek() == ',') {
              ++i_;
              continue;
            }
            break;
          }
        expect('}');
      } else {
        out.tensors[name] = tensor_entry(name, data);
      }
      if (peek() == ',') {
        ++i_;
        continue;
      }
      expect('}');
      break;
    }
    return out;
  }

 private:
  [[noreturn]] void fail(const std::string& what) const {
    throw std::runtime_error(file_ + ": malformed safetensors header (" + what + " at byte " + std::to_string(i_) + ")");
  }
  void skip_ws() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\r' || s_[i_] == '\t')) ++i_;
  }
  char peek() {
    skip_ws();
    if (i_ >= s_.size()) fail("unexpected end");
    return s_[i_];
  }
  void expect(char c) {
    if (peek() != c) fail(std::string("expected '") + c + "'");
    ++i_;
  }
  std::string string() {
    expect('"');
    std::string out;
    while (i_ < s_.size() && s_[i_] != '"') {
      if (s_[i_] == '\\') {
        ++i_;
        if (i_ >= s_.size()) fail("bad escape");
        const char e = s_[i_];
        if (e == 'u') {
          if (i_ + 4 >= s_.size()) fail("bad \\u escape");
          out += static_cast<char>(std::stoi(s_.substr(i_ + 1, 4), nullptr, 16));
          i_ += 4;
        } else {
          out += e == 'n' ? '\n' : e == 't' ? '\t' : e;
        }
      } else {
        out += s_[i_];
      }
      ++i_;
    }
    if (i_ >= s_.size()) fail("unterminated string");
    ++i_;
    return out;
  }
  int64_t integer() {
    skip_ws();
    size_t start = i_;
    while (i_ < s_.size() && (std::isdigit(static_cast<unsigned char>(s_[i_])) != 0)) ++i_;
    if (start == i_) fail("expected a non-negative integer");
    return std::stoll(s_.substr(start, i_ - start));
  }
  std::vector<int64_t> int_array() {
    std::vector<int64_t> out;
    expect('[');
    if (peek() == ']') {
      ++i_;
      return out;
    }
    while (true) {
      out.push_back(integer());
      if (peek() == ',') {
        ++i_;
        continue;
      }
      expect(']');
      return out;
    }
  }
  Tensor tensor_entry(const std::string& name, const std::vector<char>& data) {
    std::string dtype;
    std::vector<int64_t> shape, offsets;
    bool has_shape = false;
    expect('{');
    while (true) {
      const std::string key = string();
      expect(':');
      if (key == "dtype") {
        dtype = string();
      } else if (key == "shape") {
        shape = int_array();
        has_shape = true;
      } else if (key == "data_offsets") {
        offsets = int_array();
      } else {
        fail("unknown key '" + key + "' in tensor '" + name + "'");
      }
      if (peek() == ',') {
        ++i_;
        continue;
      }
      expect('}');
      break;
    }
    if (dtype != "F32")
      throw std::runtime_error(file_ + ": tensor '" + name + "' has dtype '" + dtype + "', only F32 is supported");
    if (!has_shape || offsets.size() != 2)
      throw std::runtime_error(file_ + ": tensor '" + name + "' lacks a shape or a [begin, end] data_offsets");
    const int64_t bytes = tensor::shape_numel(shape) * 4;
    if (offsets[1] < offsets[0] || offsets[1] - offsets[0] != bytes)
      throw std::runtime_error(file_ + ": tensor '" + name + "' has data_offsets [" + std::to_string(offsets[0]) + ", " +
                               std::to_string(offsets[1]) + "] that do not hold shape " + tensor::shape_string(shape));
    if (offsets[1] > static_cast<int64_t>(data.size()))
      throw std::runtime_error(file_ + ": truncated: tensor '" + name + "' needs bytes up to " +
                               std::to_string(offsets[1]) + " of the data section, the file has " +
                               std::to_string(data.size()));
    Tensor t = Tensor::empty(shape);
    std::memcpy(t.data(), data.data() + offsets[0], static_cast<size_t>(bytes));
    return t;
  }

  const std::string& s_;
  const std::string& file_;
  size_t i_ = 0;
};

void write_u64_le(std::ostream& os, uint64_t v) {
  unsigned char b[8];
  for (int i = 0; i < 8; ++i) b[i] = static_cast<unsigned char>(v >> (8 * i));
  os.write(reinterpret_cast<const char*>(b), 8);
}

}  // namespace

void save_safetensors(const std::string& path, const NamedTensors& tensors,
                      const std::map<std::string, std::string>& metadata) {
  std::ostringstream header;
  header << '{';
  bool first = true;
  if (!metadata.empty()) {
    header << "\"__metadata__\":{";
    for (auto it = metadata.begin(); it != metadata.end(); ++it)
      header << (it == metadata.begin() ? "" : ",") << '"' << json_escape(it->first) << "\":\""
             << json_escape(it->second) << '"';
    header << '}';
    first = false;
  }
  int64_t offset = 0;
  for (const auto& [name, t] : tensors) {
    if (name == "__metadata__") throw std::runtime_error(path + ": '__metadata__' cannot name a tensor");
    header << (first ? "" : ",") << '"' << json_escape(name) << "\":{\"dtype\":\"F32\",\"shape\":[";
    for (size_t i = 0; i < t.shape().size(); ++i) header << (i ? "," : "") << t.shape()[i];
    header << "],\"data_offsets\":[" << offset << ',' << offset + t.numel() * 4 << "]}";
    offset += t.numel() * 4;
    first = false;
  }
  header << '}';
  std::string h = header.str();
  while (h.size() % 8 != 0) h += ' ';  // the format pads the header to 8 bytes with spaces

  const std::string tmp = path + ".tmp";
  {
    std::ofstream os(tmp, std::ios::binary | std::ios::trunc);
    if (!os) throw std::runtime_error(path + ": cannot open '" + tmp + "' for writing");
    write_u64_le(os, h.size());
    os.write(h.data(), static_cast<std::streamsize>(h.size()));
    for (const auto& [name, t] : tensors)
      os.write(reinterpret_cast<const char*>(t.data()), static_cast<std::streamsize>(t.numel() * 4));
    os.flush();
    if (!os) throw std::runtime_error(path + ": write to '" + tmp + "' failed (disk full?)");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0)
    throw std::runtime_error(path + ": cannot rename '" + tmp + "' over it");
}

SafetensorsFile load_safetensors(const std::string& path) {
  std::ifstream is(path, std::ios::binary);
  if (!is) throw std::runtime_error(path + ": cannot open the file (does it exist?)");
  unsigned char len_bytes[8];
  if (!is.read(reinterpret_cast<char*>(len_bytes), 8))
    throw std::runtime_error(path + ": truncated: shorter than the 8-byte safetensors header length");
  uint64_t header_len = 0;
  for (int i = 0; i < 8; ++i) header_len |= static_cast<uint64_t>(len_bytes[i]) << (8 * i);
  is.seekg(0, std::ios::end);
  const uint64_t file_size = static_cast<uint64_t>(is.tellg());
  if (header_len > file_size - 8)
    throw std::runtime_error(path + ": truncated or not safetensors: header length " + std::to_string(header_len) +
                             " exceeds the file size " + std::to_string(file_size));
  is.seekg(8);
  std::string header(header_len, '\0');
  is.read(header.data(), static_cast<std::streamsize>(header_len));
  std::vector<char> data(file_size - 8 - header_len);
  is.read(data.data(), static_cast<std::streamsize>(data.size()));
  if (!is) throw std::runtime_error(path + ": read failed");
  return HeaderParser(header, path).parse(data);
}

void save_module(const std::string& path, const Module& module, const std::map<std::string, std::string>& metadata) {
  save_safetensors(path, module.state(), metadata);
}

std::map<std::string, std::string> load_module(const std::string& path, Module& module) {
  SafetensorsFile f = load_safetensors(path);
  module.load_state(f.tensors, path);
  return f.metadata;
}

}  // namespace grevit::nn
