# Three programs that use an installed grevit as a library:
#   cmake -S examples/library -B build-library -DCMAKE_PREFIX_PATH=<grevit prefix>
#   cmake --build build-library && build-library/mlp_classifier
cmake_minimum_required(VERSION 3.20)
project(grevit_library_examples LANGUAGES CXX)
# The core component (tensor, autograd, nn, rl) is all these need; C++20 comes with its targets.
find_package(grevit 0.1 REQUIRED COMPONENTS core)
# ISO C++20 without GNU extensions: the standard comes from the targets (cxx_std_20), nothing else.
set(CMAKE_CXX_EXTENSIONS OFF)

add_executable(mlp_classifier mlp_classifier.cpp)
target_link_libraries(mlp_classifier PRIVATE grevit::nn)

add_executable(char_transformer char_transformer.cpp)
target_link_libraries(char_transformer PRIVATE grevit::nn)
# The text the language model learns unless --text names another.
target_compile_definitions(char_transformer PRIVATE
  GREVIT_EXAMPLE_TEXT="${CMAKE_CURRENT_SOURCE_DIR}/data/tiny.txt")

add_executable(cartpole cartpole.cpp)
target_link_libraries(cartpole PRIVATE grevit::rl)
