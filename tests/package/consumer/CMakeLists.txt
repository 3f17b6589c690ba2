# An outside project using the installed grevit package.
cmake_minimum_required(VERSION 3.20)
project(grevit_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
find_package(grevit 0.1 REQUIRED)
add_executable(consumer main.cpp)
target_link_libraries(consumer PRIVATE grevit::nn)
