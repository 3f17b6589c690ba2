// Fuzzes the model metadata path: the input, as "key=value" lines, is a model's metadata. It
// either describes a network within bounds (whose parameter count then matches the network
// built from it, for small ones) or is refused with std::runtime_error naming the input.
#include <cstddef>
#include <cstdint>
#include <cstdlib>
#include <map>
#include <sstream>
#include <string>

#include "bpp/agent/agent.h"
#include "bpp/agent/network.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace grevit::bpp::agent;
  std::map<std::string, std::string> meta;
  std::istringstream in(std::string(reinterpret_cast<const char*>(data), size));
  for (std::string line; std::getline(in, line);) {
    const size_t eq = line.find('=');
    if (eq != std::string::npos) meta[line.substr(0, eq)] = line.substr(eq + 1);
  }
  try {
    const NetworkConfig c = NetworkConfig::from_metadata(meta, "critic.", "fuzz");
    const int64_t count = c.parameter_count();
    if (count <= 0) std::abort();
    if (count < 20000) {  // small enough to build on every input
      grevit::tensor::Rng rng(1);
      GREViTNetwork net(c, rng);
      int64_t built = 0;
      for (const auto& p : net.parameters()) built += p.value().numel();
      if (built != count) std::abort();
    }
  } catch (const std::runtime_error& e) {
    if (std::string(e.what()).rfind("fuzz", 0) != 0) std::abort();
  }
  try {
    (void)AgentConfig::from_metadata(meta, "fuzz");
  } catch (const std::runtime_error&) {
  }
  return 0;
}
