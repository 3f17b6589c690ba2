# An outside project using the installed grevit core. It sets no C++ standard: C++20 comes with
# the grevit targets (main.cpp checks).
cmake_minimum_required(VERSION 3.20)
project(grevit_consumer LANGUAGES CXX)
find_package(grevit 0.1 REQUIRED COMPONENTS core)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE grevit::nn grevit::rl)
# The version find_package read from grevitConfigVersion.cmake, for main.cpp to compare with
# the installed grevit/version.h.
target_compile_definitions(consumer PRIVATE GREVIT_PACKAGE_VERSION="${grevit_VERSION}")
