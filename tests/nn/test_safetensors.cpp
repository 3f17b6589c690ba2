// safetensors: round trips, the standard file layout (read back independently, also by numpy),
// error cases, module save/load, atomic writes.
#include "nn/safetensors.h"

#include <gtest/gtest.h>

#include <csignal>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <functional>
#include <limits>
#include <fstream>
#include <iterator>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <sys/stat.h>

#include "nn/layers.h"

namespace {

namespace fs = std::filesystem;
namespace nn = grevit::nn;
using grevit::tensor::Rng;
using grevit::tensor::Shape;
using grevit::tensor::Tensor;

// A fresh directory per test under the test scratch folder (TEST_TMPDIR, one per ctest entry,
// so two runs of this program at once do not share files).
class Safetensors : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) / "test_nn_safetensors" /
           ::testing::UnitTest::GetInstance()->current_test_info()->name();
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override { fs::remove_all(dir_); }
  std::string path(const std::string& name) const { return (dir_ / name).string(); }
  fs::path dir_;
};

std::string read_bytes(const std::string& p) {
  std::ifstream is(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(is), std::istreambuf_iterator<char>());
}
void write_bytes(const std::string& p, const std::string& bytes) {
  std::ofstream os(p, std::ios::binary | std::ios::trunc);
  os.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}
// A hand-made safetensors file: 8-byte little-endian header length, header, data.
std::string make_file(const std::string& header, const std::string& data) {
  std::string out(8, '\0');
  for (int i = 0; i < 8; ++i) out[static_cast<size_t>(i)] = static_cast<char>((header.size() >> (8 * i)) & 0xFF);
  return out + header + data;
}

template <typename F>
std::string load_error(F f) {
  try {
    f();
  } catch (const std::runtime_error& e) {
    return e.what();
  }
  ADD_FAILURE() << "expected a std::runtime_error";
  return "";
}

nn::NamedTensors sample_tensors() {
  Rng rng(1);
  return {{"encoder.weight", grevit::tensor::randn({3, 4}, rng)},
          {"encoder.bias", Tensor::from_vector({4}, {1.5f, -2.0f, 0.0f, 1e-30f})},
          {"scale", Tensor::scalar(-7.25f)},
          {"cube", grevit::tensor::randn({2, 1, 3}, rng)},
          {"empty", Tensor::zeros({0, 5})}};
}

TEST_F(Safetensors, RoundTripOfSeveralTensorsAndMetadata) {
  const auto tensors = sample_tensors();
  const std::map<std::string, std::string> meta{{"format", "pt"}, {"note", "quote \" backslash \\ tab\t"}};
  nn::save_safetensors(path("a.safetensors"), tensors, meta);
  const nn::SafetensorsFile f = nn::load_safetensors(path("a.safetensors"));
  ASSERT_EQ(f.tensors.size(), tensors.size());
  for (const auto& [name, t] : tensors) {
    ASSERT_TRUE(f.tensors.count(name)) << name;
    const Tensor& got = f.tensors.at(name);
    EXPECT_EQ(got.shape(), t.shape()) << name;
    EXPECT_EQ(got.to_vector(), t.to_vector()) << name;  // bit-exact
    EXPECT_FALSE(got.shares_storage_with(t));
  }
  EXPECT_EQ(f.tensors.at("scale").ndim(), 0);
  EXPECT_EQ(f.tensors.at("scale").item(), -7.25f);
  EXPECT_EQ(f.metadata, meta);
  // Without metadata, and with no tensors at all.
  nn::save_safetensors(path("b.safetensors"), {{"x", Tensor::ones({2})}});
  EXPECT_TRUE(nn::load_safetensors(path("b.safetensors")).metadata.empty());
  nn::save_safetensors(path("c.safetensors"), {});
  EXPECT_TRUE(nn::load_safetensors(path("c.safetensors")).tensors.empty());
}

TEST_F(Safetensors, FileLayoutIsStandard) {
  nn::save_safetensors(path("a.safetensors"), sample_tensors(), {{"k", "v"}});
  const std::string bytes = read_bytes(path("a.safetensors"));
  ASSERT_GE(bytes.size(), 8u);
  uint64_t n = 0;
  for (int i = 0; i < 8; ++i) n |= static_cast<uint64_t>(static_cast<unsigned char>(bytes[static_cast<size_t>(i)])) << (8 * i);
  ASSERT_LE(8 + n, bytes.size());
  EXPECT_EQ(n % 8, 0u);  // padded to 8 bytes
  const std::string header = bytes.substr(8, n);
  EXPECT_EQ(header.front(), '{');
  EXPECT_NE(header.find("\"dtype\":\"F32\""), std::string::npos) << header;
  EXPECT_NE(header.find("\"shape\":[3,4]"), std::string::npos) << header;
  EXPECT_NE(header.find("\"shape\":[]"), std::string::npos) << header;
  EXPECT_NE(header.find("\"data_offsets\""), std::string::npos) << header;
  EXPECT_NE(header.find("\"__metadata__\":{\"k\":\"v\"}"), std::string::npos) << header;
  // Data section: the sum of all tensor sizes, little-endian floats. Find "scale" and its bytes.
  const size_t data_bytes = (12 + 4 + 1 + 6 + 0) * 4;
  EXPECT_EQ(bytes.size(), 8 + n + data_bytes);
  const size_t at = header.find("\"scale\":{");
  ASSERT_NE(at, std::string::npos);
  const size_t off = header.find("\"data_offsets\":[", at);
  const long begin = std::stol(header.substr(off + 16));
  float v;
  std::memcpy(&v, bytes.data() + 8 + n + static_cast<size_t>(begin), 4);
  EXPECT_EQ(v, -7.25f);
}

TEST_F(Safetensors, ReadableByNumpy) {
  if (std::system("/usr/bin/python3 -c 'import numpy' > /dev/null 2>&1") != 0) GTEST_SKIP() << "no numpy";
  const auto tensors = sample_tensors();
  nn::save_safetensors(path("a.safetensors"), tensors, {{"epoch", "3"}});
  // An independent reader: the header's JSON through Python's json, the data through numpy.
  const std::string script = path("read.py");
  {
    std::ofstream py(script);
    py << "import json, struct, sys\n"
          "import numpy as np\n"
          "raw = open(sys.argv[1], 'rb').read()\n"
          "(n,) = struct.unpack('<Q', raw[:8])\n"
          "header = json.loads(raw[8:8 + n].decode('utf-8'))\n"
          "data = raw[8 + n:]\n"
          "assert header.pop('__metadata__') == {'epoch': '3'}\n"
          "end = 0\n"
          "with open(sys.argv[2], 'w') as out:\n"
          "    for name in sorted(header):\n"
          "        e = header[name]\n"
          "        assert e['dtype'] == 'F32', e\n"
          "        b, f = e['data_offsets']\n"
          "        a = np.frombuffer(data[b:f], dtype='<f4').reshape(e['shape'])\n"
          "        end = max(end, f)\n"
          "        out.write(name + ' [' + ','.join(map(str, a.shape)) + '] ' + repr(float(a.sum(dtype=np.float64))) + '\\n')\n"
          "assert end == len(data), (end, len(data))\n";
  }
  const std::string out = path("out.txt");
  const std::string cmd = "/usr/bin/python3 '" + script + "' '" + path("a.safetensors") + "' '" + out + "'";
  ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
  std::ifstream is(out);
  std::map<std::string, std::pair<std::string, double>> seen;
  std::string name, shape;
  double sum;
  while (is >> name >> shape >> sum) seen[name] = {shape, sum};
  ASSERT_EQ(seen.size(), tensors.size());
  for (const auto& [tname, t] : tensors) {
    std::string want_shape = "[";
    for (size_t i = 0; i < t.shape().size(); ++i) {
      if (i) want_shape += ',';
      want_shape += std::to_string(t.shape()[i]);
    }
    want_shape += "]";
    double want_sum = 0;
    for (float x : t.to_vector()) want_sum += x;
    ASSERT_TRUE(seen.count(tname)) << tname;
    EXPECT_EQ(seen[tname].first, want_shape) << tname;
    EXPECT_NEAR(seen[tname].second, want_sum, 1e-6) << tname;
  }
}

TEST_F(Safetensors, ReadableByPythonSafetensors) {
  if (std::system("/usr/bin/python3 -c 'import safetensors' > /dev/null 2>&1") != 0)
    GTEST_SKIP() << "Python safetensors is not installed";
  nn::save_safetensors(path("a.safetensors"), sample_tensors(), {{"format", "np"}});
  const std::string cmd = "/usr/bin/python3 -c \"import sys; from safetensors.numpy import load_file; "
                          "t = load_file(sys.argv[1]); assert abs(float(t['scale']) + 7.25) < 1e-6; "
                          "assert t['encoder.weight'].shape == (3, 4)\" '" +
                          path("a.safetensors") + "'";
  EXPECT_EQ(std::system(cmd.c_str()), 0);
}

TEST_F(Safetensors, MissingFileNamesTheFile) {
  const std::string p = path("nope.safetensors");
  const std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find(p), std::string::npos) << m;
}

TEST_F(Safetensors, TruncatedFileSaysSoAndNamesTheFile) {
  nn::save_safetensors(path("a.safetensors"), sample_tensors());
  const std::string bytes = read_bytes(path("a.safetensors"));
  // Cut in half (inside the header here), cut inside the data section, and cut to 5 bytes.
  const uint64_t n = static_cast<unsigned char>(bytes[0]) | (static_cast<uint64_t>(static_cast<unsigned char>(bytes[1])) << 8);
  for (size_t keep : {bytes.size() / 2, static_cast<size_t>(8 + n + 10), size_t{5}}) {
    const std::string p = path("cut_" + std::to_string(keep) + ".safetensors");
    write_bytes(p, bytes.substr(0, keep));
    const std::string m = load_error([&] { nn::load_safetensors(p); });
    EXPECT_NE(m.find("truncated"), std::string::npos) << keep << ": " << m;
    EXPECT_NE(m.find(p), std::string::npos) << keep << ": " << m;
  }
}

TEST_F(Safetensors, GarbageFileIsRefused) {
  const std::string p = path("garbage.safetensors");
  write_bytes(p, "this is certainly not a safetensors file, just some text");
  std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find(p), std::string::npos) << m;
  // A plausible length but a header that is not JSON.
  write_bytes(p, make_file("hello wo", ""));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("malformed"), std::string::npos) << m;
  EXPECT_NE(m.find(p), std::string::npos) << m;
  // Offsets that do not match the shape.
  write_bytes(p, make_file(R"({"x":{"dtype":"F32","shape":[2],"data_offsets":[0,4]}})", std::string(8, '\0')));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'x'"), std::string::npos) << m;
  // Empty file.
  write_bytes(p, "");
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find(p), std::string::npos) << m;
}

TEST_F(Safetensors, WrongDtypeIsRefusedNamingTheTensor) {
  const std::string p = path("f16.safetensors");
  write_bytes(p, make_file(R"({"half":{"dtype":"F16","shape":[2],"data_offsets":[0,4]}})", std::string(4, '\0')));
  const std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'half'"), std::string::npos) << m;
  EXPECT_NE(m.find("F16"), std::string::npos) << m;
  EXPECT_NE(m.find(p), std::string::npos) << m;
}

TEST_F(Safetensors, HandWrittenFileIsRead) {
  // A file written by another tool: whitespace, key order, metadata last.
  float vals[3] = {1.0f, -2.0f, 0.5f};
  std::string data(reinterpret_cast<const char*>(vals), 12);
  const std::string header =
      R"({ "v" : { "shape" : [3], "data_offsets" : [0, 12], "dtype" : "F32" }, "__metadata__" : { "a" : "b" } })";
  write_bytes(path("h.safetensors"), make_file(header, data));
  const auto f = nn::load_safetensors(path("h.safetensors"));
  EXPECT_EQ(f.tensors.at("v").to_vector(), (std::vector<float>{1.0f, -2.0f, 0.5f}));
  EXPECT_EQ(f.metadata.at("a"), "b");
}

TEST_F(Safetensors, ModuleRoundTripAndMismatchedShape) {
  Rng rng(2), rng2(3);
  nn::MLP a({3, 4, 2}, nn::Activation::ReLU, rng), b({3, 4, 2}, nn::Activation::ReLU, rng2);
  nn::save_module(path("m.safetensors"), a, {{"step", "12"}});
  const auto meta = nn::load_module(path("m.safetensors"), b);
  EXPECT_EQ(meta.at("step"), "12");
  for (size_t i = 0; i < a.parameters().size(); ++i)
    EXPECT_EQ(b.parameters()[i].value().to_vector(), a.parameters()[i].value().to_vector());
  // A module of another shape: the error names the tensor and the file.
  nn::MLP c({3, 5, 2}, nn::Activation::ReLU, rng);
  const std::string m = load_error([&] { nn::load_module(path("m.safetensors"), c); });
  EXPECT_NE(m.find("'0.weight'"), std::string::npos) << m;
  EXPECT_NE(m.find(path("m.safetensors")), std::string::npos) << m;
  // A module with an extra layer: the missing tensor is named.
  nn::MLP d({3, 4, 2, 2}, nn::Activation::ReLU, rng);
  const std::string m2 = load_error([&] { nn::load_module(path("m.safetensors"), d); });
  EXPECT_NE(m2.find("'2.weight'"), std::string::npos) << m2;
}

TEST_F(Safetensors, AtomicWriteLeavesNoTmpFileAndReplacesTheOld) {
  nn::save_safetensors(path("a.safetensors"), {{"x", Tensor::ones({3})}});
  nn::save_safetensors(path("a.safetensors"), {{"y", Tensor::zeros({2})}});
  EXPECT_FALSE(fs::exists(path("a.safetensors.tmp")));
  size_t files = 0;
  for (const auto& e : fs::directory_iterator(dir_)) {
    ++files;
    EXPECT_EQ(e.path().filename().string(), "a.safetensors");
  }
  EXPECT_EQ(files, 1u);
  const auto f = nn::load_safetensors(path("a.safetensors"));
  EXPECT_EQ(f.tensors.size(), 1u);
  EXPECT_TRUE(f.tensors.count("y"));
  // An unwritable destination fails with the file named, and the old file stays intact.
  const std::string bad = path("no_such_dir/x.safetensors");
  const std::string m = load_error([&] { nn::save_safetensors(bad, {{"x", Tensor::ones({1})}}); });
  EXPECT_NE(m.find(bad), std::string::npos) << m;
  EXPECT_THROW(nn::save_safetensors(path("z.safetensors"), {{"__metadata__", Tensor::ones({1})}}), std::runtime_error);
  EXPECT_FALSE(fs::exists(path("z.safetensors")));
}

// ---- Hostile files (issue 14): every one refused with a message naming the file and what is wrong.

TEST_F(Safetensors, AShapeWhoseByteCountOverflowsIsRefused) {
  // 80 bytes: shape [2^62] with data_offsets [0, 0]; 2^62 * 4 bytes wraps to 0 in int64.
  const std::string p = path("huge.safetensors");
  const std::string header = R"({"x":{"dtype":"F32","shape":[4611686018427387904],"data_offsets":[0,0]}})";
  write_bytes(p, make_file(header + std::string(72 - header.size(), ' '), ""));
  ASSERT_EQ(read_bytes(p).size(), 80u);
  const std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find(p), std::string::npos) << m;
  EXPECT_NE(m.find("'x'"), std::string::npos) << m;
  // Two dimensions whose product wraps int64 to 0.
  write_bytes(p, make_file(R"({"x":{"dtype":"F32","shape":[4294967296,4294967296],"data_offsets":[0,0]}})", ""));
  const std::string m2 = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m2.find("'x'"), std::string::npos) << m2;
}

TEST_F(Safetensors, OverLongIntegersNameTheTensorNotStoll) {
  const std::string p = path("long.safetensors");
  write_bytes(p, make_file(R"({"x":{"dtype":"F32","shape":[123456789012345678901234567890],"data_offsets":[0,4]}})",
                           std::string(4, '\0')));
  std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'x'"), std::string::npos) << m;
  EXPECT_EQ(m.find("stoll"), std::string::npos) << m;
  write_bytes(p, make_file(R"({"x":{"dtype":"F32","shape":[1],"data_offsets":[-1,3]}})", std::string(4, '\0')));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'x'"), std::string::npos) << m;
}

TEST_F(Safetensors, OffsetsMustTileTheDataSection) {
  const std::string p = path("tiles.safetensors");
  const std::string eight(8, '\0');
  // Aliased: both tensors read the same 8 bytes.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                           R"("b":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", eight));
  std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("back to back"), std::string::npos) << m;
  // Overlapping.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},)"
                           R"("b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})", eight + "1234"));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'b'"), std::string::npos) << m;
  // A hole before the first tensor.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})", eight));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("'a'"), std::string::npos) << m;
  // Trailing bytes after the last tensor.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", eight));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("trailing"), std::string::npos) << m;
  EXPECT_NE(m.find(p), std::string::npos) << m;
  // Back to back in another order than the header's is fine.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":[1],"data_offsets":[4,8]},)"
                           R"("b":{"dtype":"F32","shape":[1],"data_offsets":[0,4]}})", eight));
  EXPECT_EQ(nn::load_safetensors(p).tensors.size(), 2u);
}

TEST_F(Safetensors, HeaderIsStrictJson) {
  const std::string p = path("json.safetensors");
  auto meta_file = [&](const std::string& value) {
    write_bytes(p, make_file(R"({"__metadata__":{"k":")" + value + R"("}})", ""));
  };
  // \u escapes decode to UTF-8 (two bytes for U+00E9), surrogate pairs too.
  meta_file(R"(caf\u00e9 \ud83d\ude00)");
  EXPECT_EQ(nn::load_safetensors(p).metadata.at("k"), "caf\xC3\xA9 \xF0\x9F\x98\x80");
  for (const std::string bad : {R"(\u-001)", R"(\uZZZZ)", R"(\u12)", R"(\ud83d)", "\xFF\xFE", "tab\there"}) {
    meta_file(bad);
    const std::string m = load_error([&] { nn::load_safetensors(p); });
    EXPECT_NE(m.find("malformed"), std::string::npos) << bad << ": " << m;
    EXPECT_NE(m.find(p), std::string::npos) << m;
    EXPECT_EQ(m.find("stoi"), std::string::npos) << m;
  }
  // Duplicate keys, anything after the JSON object but padding, non-string metadata.
  write_bytes(p, make_file(R"({"__metadata__":{"k":"1","k":"2"}})", ""));
  EXPECT_NE(load_error([&] { nn::load_safetensors(p); }).find("'k' appears twice"), std::string::npos);
  write_bytes(p, make_file(R"({"__metadata__":{"k":"1"}} x)", ""));
  EXPECT_NE(load_error([&] { nn::load_safetensors(p); }).find("malformed"), std::string::npos);
  write_bytes(p, make_file(R"({"__metadata__":{"k":1}})", ""));
  EXPECT_NE(load_error([&] { nn::load_safetensors(p); }).find("'k'"), std::string::npos);
  write_bytes(p, make_file(R"({"__metadata__":{"k":"1"}}      )", ""));  // space padding is the format's
  EXPECT_EQ(nn::load_safetensors(p).metadata.at("k"), "1");
}

TEST_F(Safetensors, AHugeHeaderLengthIsRefusedBeforeReading) {
  const std::string p = path("hdr.safetensors");
  std::string bytes(8, '\0');
  bytes[3] = 0x10;  // 2^28 = 268 MB, over the format's 100 MB header limit
  write_bytes(p, bytes + "{}");
  const std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("limit"), std::string::npos) << m;
}

TEST_F(Safetensors, ADirectoryIsRefusedAsSuch) {
  const std::string m = load_error([&] { nn::load_safetensors(dir_.string()); });
  EXPECT_NE(m.find("is a directory"), std::string::npos) << m;
}

TEST_F(Safetensors, APipeIsReadToTheSizesItsHeaderGives) {
  nn::save_safetensors(path("a.safetensors"), sample_tensors(), {{"k", "v"}});
  const std::string bytes = read_bytes(path("a.safetensors"));
  const std::string fifo = path("fifo");
  std::signal(SIGPIPE, SIG_IGN);
  auto through_pipe = [&](const std::string& content) {
    fs::remove(fifo);
    EXPECT_EQ(::mkfifo(fifo.c_str(), 0600), 0);
    std::thread writer([&] { write_bytes(fifo, content); });
    std::string error;
    nn::SafetensorsFile f;
    try {
      f = nn::load_safetensors(fifo);
    } catch (const std::runtime_error& e) {
      error = e.what();  // the writer then fails with EPIPE (SIGPIPE is ignored here) and ends
    }
    writer.join();
    return std::make_pair(f, error);
  };
  auto [f, error] = through_pipe(bytes);
  EXPECT_EQ(error, "");
  EXPECT_EQ(f.tensors.size(), sample_tensors().size());
  EXPECT_EQ(f.metadata.at("k"), "v");
  EXPECT_EQ(f.tensors.at("scale").item(), -7.25f);
  // A stream much shorter than its header claims: refused as truncated, at the cost of its bytes.
  std::string claim(8, '\0');
  claim[3] = 0x05;  // a 84 MB header
  error = through_pipe(claim + "{\"a\"").second;
  EXPECT_NE(error.find("truncated"), std::string::npos) << error;
  error = through_pipe(bytes.substr(0, bytes.size() - 3)).second;
  EXPECT_NE(error.find("truncated"), std::string::npos) << error;
  error = through_pipe(bytes + "xyz").second;
  EXPECT_NE(error.find("trailing"), std::string::npos) << error;
}

}  // namespace

namespace {
double seconds_of(const std::function<void()>& f) {
  const auto t0 = std::chrono::steady_clock::now();
  f();
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}
}  // namespace

TEST_F(Safetensors, AHeaderOfAHundredThousandTensorsIsReadInLinearTime) {
  // 100,000 zero-size tensors (5.8 MB of header) took over 2 minutes with nlohmann's callback
  // parser (20,000: 5.3 s, quadratic). Read now in about linear time: 10 times the tensors take
  // 10 to 25 times as long (the DOM's map and the allocator; a quadratic parse 100 times), and
  // the 100,000 under the issue's 2 s on a quiet machine. The bounds are ratios to the small
  // header's time, not seconds: on a machine whose cores are shared (two training runs and
  // builds beside ctest) the 10,000 took 0.68 s and the 100,000 10.5 s, linear, but over any
  // fixed number of seconds.
  auto header_of = [](int n) {
    std::string header = "{";
    char name[16];
    for (int i = 0; i < n; ++i) {
      std::snprintf(name, sizeof name, "t%06d", i);
      header += std::string(i ? "," : "") + "\"" + name + R"(":{"dtype":"F32","shape":[0],"data_offsets":[0,0]})";
    }
    return header;
  };
  const std::string p = path("many.safetensors");
  auto load_seconds = [&](int n) {
    write_bytes(p, make_file(header_of(n) + "}", ""));
    size_t count = 0;
    double best = 1e9;
    for (int rep = 0; rep < 2; ++rep)  // the better of two: a descheduled moment is not the parser's
      best = std::min(best, seconds_of([&] { count = nn::load_safetensors(p).tensors.size(); }));
    EXPECT_EQ(count, static_cast<size_t>(n));
    return best;
  };
  const double small = load_seconds(10000), large = load_seconds(100000);
  std::printf("10,000-tensor header: %.3f s, 100,000: %.3f s\n", small, large);
  EXPECT_LT(large, 50 * small + 0.05);
  // The same with the last name twice: refused, as quickly, naming it.
  write_bytes(p, make_file(header_of(100000) + R"(,"t099999":{"dtype":"F32","shape":[0],"data_offsets":[0,0]}})", ""));
  std::string m;
  const double s = seconds_of([&] { m = load_error([&] { nn::load_safetensors(p); }); });
  EXPECT_NE(m.find("'t099999' appears twice"), std::string::npos) << m;
  EXPECT_LT(s, 50 * small + 0.05);
}

TEST_F(Safetensors, DeepNestingAndHugeValuesAreRefusedWithAShortMessage) {
  const std::string p = path("deep.safetensors");
  // A shape nested 100,000 deep: the message's dump() of it recursed that deep.
  write_bytes(p, make_file(R"({"a":{"dtype":"F32","shape":)" + std::string(100000, '[') + std::string(100000, ']') +
                               R"(,"data_offsets":[0,0]}})", ""));
  std::string m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("nested deeper than"), std::string::npos) << m.substr(0, 300);
  // A dtype of 100,000 characters is quoted by its start only.
  write_bytes(p, make_file(R"({"a":{"dtype":")" + std::string(100000, 'x') + R"(","shape":[0],"data_offsets":[0,0]}})", ""));
  m = load_error([&] { nn::load_safetensors(p); });
  EXPECT_NE(m.find("has dtype 'xxxx"), std::string::npos) << m.substr(0, 300);
  EXPECT_LT(m.size(), 500u) << m.substr(0, 300);
}

TEST_F(Safetensors, AModelWithNanOrInfiniteWeightsIsRefusedNamingTheTensor) {
  Rng rng(2);
  nn::MLP a({3, 4, 2}, nn::Activation::ReLU, rng), b({3, 4, 2}, nn::Activation::ReLU, rng);
  for (const float bad : {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::infinity(),
                          -std::numeric_limits<float>::infinity()}) {
    auto state = a.state();
    for (auto& [name, t] : state)
      if (name == "1.bias") t.data()[1] = bad;
    nn::save_safetensors(path("bad.safetensors"), state, {});
    const std::string m = load_error([&] { nn::load_module(path("bad.safetensors"), b); });
    EXPECT_NE(m.find("'1.bias'"), std::string::npos) << m;
    EXPECT_NE(m.find("element 1"), std::string::npos) << m;
    EXPECT_NE(m.find(path("bad.safetensors")), std::string::npos) << m;
  }
}
