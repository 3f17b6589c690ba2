# Three programs that use an installed grevit as a library:
#   cmake -S examples/library -B build-library -DCMAKE_PREFIX_PATH=<grevit prefix>
#   cmake --build build-library && build-library/mlp_classifier
cmake_minimum_required(VERSION 3.20)
project(grevit_library_examples LANGUAGES CXX)
find_package(grevit 0.1 REQUIRED)

add_executable(mlp_classifier mlp_classifier.cpp)
target_link_libraries(mlp_classifier PRIVATE grevit::nn)

add_executable(char_transformer char_transformer.cpp)
target_link_libraries(char_transformer PRIVATE grevit::nn)
# The text the language model learns unless --text names another.
target_compile_definitions(char_transformer PRIVATE
  GREVIT_EXAMPLE_TEXT="${CMAKE_CURRENT_SOURCE_DIR}/data/tiny.txt")

add_executable(cartpole cartpole.cpp)
target_link_libraries(cartpole PRIVATE grevit::rl)

# Until the exported targets carry C++20 themselves.
foreach(program mlp_classifier char_transformer cartpole)
  target_compile_features(${program} PRIVATE cxx_std_20)
endforeach()
