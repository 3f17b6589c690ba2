# libFuzzer harnesses (clang only; GREVIT_BUILD_FUZZERS=ON, which also builds every library with
# -fsanitize=address,undefined and libFuzzer's coverage). One program per input format:
#   fuzz_sequences       bpp::read_sequences (the sequence file format)
#   fuzz_safetensors     nn::read_safetensors (the safetensors loader)
#   fuzz_flags           the grevit CLI's flag parser (examples/grevit/flags.h)
#   fuzz_model_metadata  NetworkConfig::from_metadata and the network it describes
#   fuzz_items           bpp::ItemDistribution (the items file of --items FILE) and what it generates
#   fuzz_service         grevit serve's request handling (examples/grevit/service/api.h), without HTTP
# Seed inputs: fuzz/corpus/<name>/. Run them with scripts/fuzz.sh.
# A new input format adds a harness here: fuzz_<name>.cpp, a line below, a corpus/<name>/ folder
# (and scripts/fuzz.sh picks it up).
function(grevit_add_fuzzer name)
  add_executable(fuzz_${name} fuzz_${name}.cpp ${ARGN})
  target_link_libraries(fuzz_${name} PRIVATE grevit_build_flags)
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer)
endfunction()

grevit_add_fuzzer(sequences)
target_link_libraries(fuzz_sequences PRIVATE grevit_bpp)

grevit_add_fuzzer(safetensors)
target_link_libraries(fuzz_safetensors PRIVATE grevit_nn)

# flags.cpp parses with CLI11 (header-only), so the harnesses that compile it need its headers.
find_package(CLI11 2.1 CONFIG REQUIRED)
grevit_add_fuzzer(flags ${PROJECT_SOURCE_DIR}/examples/grevit/flags.cpp)
target_include_directories(fuzz_flags PRIVATE ${PROJECT_SOURCE_DIR}/examples/grevit)
# flags.cpp parses --bind-threads with tensor::parse_thread_binding.
target_link_libraries(fuzz_flags PRIVATE grevit_bpp grevit_tensor CLI11::CLI11)

# Only the agent sources the metadata path uses (configs, the network, its patches, the floor
# symmetries the symmetric greedy critic averages over), not the whole agent layer: the sanitizer
# build in CI then compiles no more of bpp/agent than this.
grevit_add_fuzzer(model_metadata ${PROJECT_SOURCE_DIR}/bpp/agent/agent.cpp ${PROJECT_SOURCE_DIR}/bpp/agent/network.cpp
                  ${PROJECT_SOURCE_DIR}/bpp/agent/augmentation.cpp
                  ${PROJECT_SOURCE_DIR}/bpp/agent/patches.cpp)
target_link_libraries(fuzz_model_metadata PRIVATE grevit_rl grevit_bpp)

grevit_add_fuzzer(items)
target_link_libraries(fuzz_items PRIVATE grevit_bpp)

# The service's sources and the CLI's policy mapping they use, compiled here: the sanitizer build
# has GREVIT_BUILD_EXAMPLES off, so their libraries do not exist in it.
find_package(ZLIB REQUIRED)
set(grevit_examples ${PROJECT_SOURCE_DIR}/examples/grevit)
grevit_add_fuzzer(service ${grevit_examples}/service/api.cpp ${grevit_examples}/service/bin_service.cpp
                  ${grevit_examples}/service/journal.cpp ${grevit_examples}/service/request_json.cpp
                  ${grevit_examples}/policies.cpp ${grevit_examples}/flags.cpp ${grevit_examples}/millimetres.cpp)
target_include_directories(fuzz_service PRIVATE ${grevit_examples})
target_link_libraries(fuzz_service PRIVATE grevit_agent nlohmann_json::nlohmann_json ZLIB::ZLIB CLI11::CLI11)
