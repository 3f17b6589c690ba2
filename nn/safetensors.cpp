#include "nn/safetensors.h"

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <optional>
#include <unordered_set>
#include <stdexcept>
#include <system_error>
#include <vector>

#include "nn/durable_file.h"

namespace grevit::nn {

namespace {

static_assert(sizeof(float) == 4, "safetensors F32 needs 4-byte floats");

using nlohmann::json;
using nlohmann::ordered_json;

// The bound of the reference implementation (safetensors' MAX_HEADER_SIZE): a header claiming
// more is refused before anything is allocated for it.
constexpr uint64_t kMaxHeaderBytes = 100'000'000;
// Streams of unknown size (pipes) are read in pieces growing from 64 KiB to 64 MiB, so that a
// stream which claims more than it holds costs about what it holds.
constexpr uint64_t kFirstReadChunk = uint64_t{64} << 10, kMaxReadChunk = uint64_t{64} << 20;

[[noreturn]] void fail(const std::string& path, const std::string& what) { throw std::runtime_error(path + ": " + what); }

// At most the first 100 bytes of a name or value (cut on a character boundary): a message quotes
// what it refuses, never megabytes of a hostile header.
std::string clipped(const std::string& text) {
  constexpr size_t kShown = 100;
  if (text.size() <= kShown) return text;
  size_t n = kShown;
  while (n > 0 && (static_cast<unsigned char>(text[n]) & 0xC0) == 0x80) --n;
  return text.substr(0, n) + "... (" + std::to_string(text.size()) + " bytes)";
}
std::string shown(const json& v) { return clipped(v.dump(-1, ' ', false, json::error_handler_t::replace)); }

// Appends up to n bytes from `is` to `out`; returns false when the stream ends first.
bool read_up_to(std::istream& is, uint64_t n, std::string& out) {
  uint64_t chunk = kFirstReadChunk;
  while (n > 0) {
    const uint64_t piece = std::min(n, chunk);
    chunk = std::min(2 * chunk, kMaxReadChunk);
    const size_t at = out.size();
    out.resize(at + piece);
    is.read(out.data() + at, static_cast<std::streamsize>(piece));
    const auto got = static_cast<uint64_t>(is.gcount());
    out.resize(at + got);
    if (got < piece) return false;
    n -= piece;
  }
  return true;
}

// One tensor's header entry, validated against itself (dtype, shape, byte count).
struct Entry {
  std::string name;
  tensor::Shape shape;
  uint64_t begin = 0, end = 0;
};

Entry parse_entry(const std::string& path, const std::string& name, const json& e) {
  const std::string where = "tensor '" + clipped(name) + "'";
  if (!e.is_object()) fail(path, where + ": expected an object with dtype, shape and data_offsets");
  for (const auto& [key, value] : e.items()) {
    (void)value;
    if (key != "dtype" && key != "shape" && key != "data_offsets")
      fail(path, "malformed safetensors header: unknown key '" + clipped(key) + "' in " + where);
  }
  if (!e.contains("dtype") || !e.contains("shape") || !e.contains("data_offsets"))
    fail(path, where + " lacks a dtype, a shape or a [begin, end] data_offsets");
  const json& dtype = e.at("dtype");
  if (!dtype.is_string()) fail(path, where + ": dtype is not a string");
  if (dtype.get<std::string>() != "F32")
    fail(path, where + " has dtype '" + clipped(dtype.get<std::string>()) + "', only F32 is supported");
  auto unsigned_ints = [&](const char* key) {
    const json& a = e.at(key);
    std::vector<uint64_t> out;
    if (!a.is_array()) fail(path, where + ": " + key + " is not an array");
    for (const json& v : a) {
      if (!v.is_number_unsigned()) fail(path, where + ": " + key + " holds " + shown(v) + ", expected non-negative integers");
      out.push_back(v.get<uint64_t>());
    }
    return out;
  };
  Entry out;
  out.name = name;
  for (uint64_t s : unsigned_ints("shape")) {
    if (s > static_cast<uint64_t>(tensor::kMaxNumel)) fail(path, where + ": shape dimension " + std::to_string(s) + " is too large");
    out.shape.push_back(static_cast<int64_t>(s));
  }
  const std::vector<uint64_t> offsets = unsigned_ints("data_offsets");
  if (offsets.size() != 2) fail(path, where + " lacks a shape or a [begin, end] data_offsets");
  out.begin = offsets[0];
  out.end = offsets[1];
  int64_t numel = 0;
  try {
    numel = tensor::shape_numel(out.shape);  // checked: at most kMaxNumel, so 4 * numel fits
  } catch (const tensor::ShapeError& err) {
    fail(path, where + ": " + err.what());
  }
  const auto bytes = static_cast<uint64_t>(numel) * 4;
  if (out.end < out.begin || out.end - out.begin != bytes)
    fail(path, where + " has data_offsets [" + std::to_string(out.begin) + ", " + std::to_string(out.end) +
                   "] that do not hold shape " + tensor::shape_string(out.shape) + " of F32 (" +
                   std::to_string(bytes) + " bytes)");
  return out;
}

// A header nests three levels (header, tensor, shape); deeper text is refused while it is parsed,
// before anything recursive (dump() in a message) sees it.
constexpr size_t kMaxHeaderDepth = 16;

// nlohmann's DOM builder, refusing duplicate keys (JSON readers resolve them differently) and
// nesting beyond kMaxHeaderDepth. A SAX handler sees each key once: nlohmann's callback parser,
// used here before, made 100,000 tensors take minutes.
class StrictDom : public nlohmann::detail::json_sax_dom_parser<json> {
  using Base = nlohmann::detail::json_sax_dom_parser<json>;

 public:
  StrictDom(json& out, const std::string& path) : Base(out), path_(path) {}
  bool start_object(size_t n) { return open() && Base::start_object(n); }
  bool start_array(size_t n) { return open() && Base::start_array(n); }
  bool end_object() {
    --depth_;
    return Base::end_object();
  }
  bool end_array() {
    --depth_;
    return Base::end_array();
  }
  bool key(json::string_t& k) {
    Keys& f = frames_[depth_ - 1];
    bool seen = false;
    if (f.many.empty()) {
      seen = std::find(f.few.begin(), f.few.end(), k) != f.few.end();
      f.few.push_back(k);
      if (f.few.size() > 16) f.many.insert(f.few.begin(), f.few.end());
    } else {
      seen = !f.many.insert(k).second;
    }
    if (seen) fail(path_, "malformed safetensors header: key '" + clipped(k) + "' appears twice");
    return Base::key(k);
  }

 private:
  // The keys of one open object (arrays get one too, unused, so that every end closes one): a
  // tensor's three scanned, the header's many hashed. Kept per depth and reused, since a header
  // of 100,000 tensors opens 200,000 objects and arrays.
  struct Keys {
    std::vector<std::string> few;
    std::unordered_set<std::string> many;
  };
  bool open() {
    if (depth_ >= kMaxHeaderDepth)
      fail(path_, "malformed safetensors header: nested deeper than " + std::to_string(kMaxHeaderDepth) + " levels");
    if (depth_ == frames_.size()) frames_.emplace_back();
    Keys& f = frames_[depth_++];
    f.few.clear();
    f.many.clear();
    return true;
  }
  const std::string& path_;
  std::vector<Keys> frames_;
  size_t depth_ = 0;
};

// Parses the JSON header (strict JSON: UTF-8 checked, \u escapes decoded; the format allows
// trailing spaces as padding).
json parse_header(const std::string& path, const std::string& text) {
  json h;
  try {
    StrictDom dom(h, path);
    json::sax_parse(text, &dom);
  } catch (const json::exception& e) {
    fail(path, std::string("malformed safetensors header (") + e.what() + ")");
  }
  if (!h.is_object()) fail(path, "malformed safetensors header: expected a JSON object");
  return h;
}

}  // namespace

void save_safetensors(const std::string& path, const NamedTensors& tensors,
                      const std::map<std::string, std::string>& metadata) {
  ordered_json header = ordered_json::object();
  if (!metadata.empty()) {
    ordered_json m = ordered_json::object();
    for (const auto& [k, v] : metadata) m[k] = v;
    header["__metadata__"] = m;
  }
  int64_t offset = 0;
  for (const auto& [name, t] : tensors) {
    if (name == "__metadata__") throw std::runtime_error(path + ": '__metadata__' cannot name a tensor");
    if (header.contains(name)) throw std::runtime_error(path + ": two tensors are named '" + name + "'");
    header[name] = {{"dtype", "F32"}, {"shape", t.shape()}, {"data_offsets", {offset, offset + t.numel() * 4}}};
    offset += t.numel() * 4;
  }
  std::string h;
  try {
    h = header.dump();
  } catch (const ordered_json::exception& e) {  // a name or metadata value that is not UTF-8
    throw std::runtime_error(path + ": cannot write the header: " + e.what());
  }
  while (h.size() % 8 != 0) h += ' ';  // the format pads the header to 8 bytes with spaces

  const std::string tmp = path + ".tmp";
  {
    std::ofstream os(tmp, std::ios::binary | std::ios::trunc);
    if (!os) throw std::runtime_error(path + ": cannot open '" + tmp + "' for writing");
    unsigned char len[8];
    for (int i = 0; i < 8; ++i) len[i] = static_cast<unsigned char>(static_cast<uint64_t>(h.size()) >> (8 * i));
    os.write(reinterpret_cast<const char*>(len), 8);
    os.write(h.data(), static_cast<std::streamsize>(h.size()));
    for (const auto& [name, t] : tensors)
      os.write(reinterpret_cast<const char*>(t.data()), static_cast<std::streamsize>(t.numel() * 4));
    os.flush();
    if (!os) {
      os.close();
      std::remove(tmp.c_str());
      throw std::runtime_error(path + ": write to '" + tmp + "' failed (disk full?)");
    }
  }
  commit_file(tmp, path);
}

SafetensorsFile load_safetensors(const std::string& path) {
  namespace fs = std::filesystem;
  std::error_code ec;
  const fs::file_status status = fs::status(path, ec);
  if (fs::is_directory(status)) fail(path, "is a directory, not a safetensors file");
  std::ifstream is(path, std::ios::binary);
  if (!is) fail(path, "cannot open the file (does it exist?)");
  // Regular files are checked against their size up front; pipes and other streams are read to
  // the sizes the header claims, in bounded pieces.
  std::optional<uint64_t> size;
  if (fs::is_regular_file(status)) size = fs::file_size(path, ec);
  return read_safetensors(is, path, ec ? std::nullopt : size);
}

SafetensorsFile read_safetensors(std::istream& is, const std::string& path, std::optional<uint64_t> stream_size) {
  const bool regular = stream_size.has_value();
  const uint64_t file_size = stream_size.value_or(0);
  std::string bytes;
  if (!read_up_to(is, 8, bytes)) fail(path, "truncated: shorter than the 8-byte safetensors header length");
  uint64_t header_len = 0;
  for (int i = 0; i < 8; ++i) header_len |= static_cast<uint64_t>(static_cast<unsigned char>(bytes[static_cast<size_t>(i)])) << (8 * i);
  if (header_len > kMaxHeaderBytes)
    fail(path, "not safetensors: header length " + std::to_string(header_len) + " exceeds the format's limit of " +
                   std::to_string(kMaxHeaderBytes) + " bytes");
  if (regular && (file_size < 8 || header_len > file_size - 8))
    fail(path, "truncated or not safetensors: header length " + std::to_string(header_len) + " exceeds the file size " +
                   std::to_string(file_size));
  std::string header_text;
  if (!read_up_to(is, header_len, header_text))
    fail(path, "truncated: the header is shorter than its length " + std::to_string(header_len));
  const json header = parse_header(path, header_text);

  SafetensorsFile out;
  std::vector<Entry> entries;
  for (const auto& [name, value] : header.items()) {
    if (name == "__metadata__") {
      if (!value.is_object()) fail(path, "__metadata__ is not an object of strings");
      for (const auto& [k, v] : value.items()) {
        if (!v.is_string()) fail(path, "__metadata__ '" + clipped(k) + "' is " + shown(v) + ", expected a string");
        out.metadata[k] = v.get<std::string>();
      }
    } else {
      entries.push_back(parse_entry(path, name, value));
    }
  }
  // The data section is exactly the tensors, back to back: no holes, no overlaps, no aliases,
  // nothing after the last one (the format's own rule; it rules out polyglot files).
  std::sort(entries.begin(), entries.end(),
            [](const Entry& a, const Entry& b) { return a.begin != b.begin ? a.begin < b.begin : a.end < b.end; });
  uint64_t data_size = 0;
  for (const Entry& e : entries) {
    if (e.begin != data_size)
      fail(path, "tensor '" + clipped(e.name) + "' has data_offsets [" + std::to_string(e.begin) + ", " + std::to_string(e.end) +
                     "]: tensors must lie back to back from byte 0 without overlapping (expected it to begin at " +
                     std::to_string(data_size) + ")");
    data_size = e.end;
  }
  if (regular) {
    const uint64_t have = file_size - 8 - header_len;
    if (have < data_size)
      fail(path, "truncated: the tensors need " + std::to_string(data_size) + " bytes of data, the file has " +
                     std::to_string(have));
    if (have > data_size)
      fail(path, std::to_string(have - data_size) + " trailing bytes after the last tensor (data section of " +
                     std::to_string(data_size) + " bytes)");
  }
  std::string data;  // only for streams of unknown size
  if (!regular) {
    if (!read_up_to(is, data_size, data))
      fail(path, "truncated: the tensors need " + std::to_string(data_size) + " bytes of data, the stream had " +
                     std::to_string(data.size()));
    if (is.peek() != std::char_traits<char>::eof()) fail(path, "trailing bytes after the last tensor");
  }
  for (const Entry& e : entries) {
    tensor::Tensor t = tensor::Tensor::empty(e.shape);
    const uint64_t n = e.end - e.begin;
    if (regular)
      is.read(reinterpret_cast<char*>(t.data()), static_cast<std::streamsize>(n));
    else if (n > 0)
      std::memcpy(t.data(), data.data() + e.begin, n);
    out.tensors.emplace(e.name, std::move(t));
  }
  if (!is) fail(path, "read failed");
  return out;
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
