cmake_minimum_required(VERSION 3.20)
project(grevit VERSION 0.1.0 LANGUAGES CXX)

# Release unless asked otherwise: every number this project reports is an optimised build.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

option(GREVIT_NATIVE "Compile the programs, tests and bin-packing layers for the host CPU (-march=native); the library layers stay portable" ON)
option(GREVIT_BUILD_TESTS "Build the GoogleTest suite" ON)
option(GREVIT_BUILD_BENCH "Build the Google Benchmark programs" ON)
option(GREVIT_BUILD_EXAMPLES "Build the example programs (grevit CLI, demos)" ON)
option(GREVIT_SANITIZE "Build with AddressSanitizer + UndefinedBehaviorSanitizer (scripts/test-sanitizers.sh)" OFF)
option(GREVIT_BUILD_FUZZERS "Build the libFuzzer harnesses in fuzz/ (clang++; implies GREVIT_SANITIZE)" OFF)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_CXX_FLAGS_RELEASE "-O3 -DNDEBUG")

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenMP REQUIRED COMPONENTS CXX)
find_package(nlohmann_json 3 REQUIRED)  # the safetensors header parser (nn/, private)
# MPI (Debian libopenmpi-dev): data-parallel `grevit train` and sharded `grevit eval` under mpirun
# (parallel/). Without it, or with GREVIT_MPI=OFF, parallel/ is a one-process job and the build is
# otherwise the same.
find_package(MPI COMPONENTS CXX QUIET)
set(grevit_mpi_default OFF)
if(MPI_CXX_FOUND)
  set(grevit_mpi_default ON)
endif()
option(GREVIT_MPI "Build the MPI paths of grevit train and grevit eval (needs MPI, e.g. Open MPI)" ${grevit_mpi_default})
if(GREVIT_MPI AND NOT MPI_CXX_FOUND)
  message(FATAL_ERROR "GREVIT_MPI is ON but no MPI for C++ was found (bash scripts/install_deps.sh installs Open MPI)")
endif()

# Warnings for the project's own targets only (not for consumers).
add_library(grevit_warnings INTERFACE)
# -Wno-maybe-uninitialized: GCC 12 reports false positives inside its own AVX-512 intrinsics
# headers when Eigen inlines them (GCC bug 105593); every other warning stays on.
target_compile_options(grevit_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow
                       $<$<CXX_COMPILER_ID:GNU>:-Wno-maybe-uninitialized>)
# The project's programs, tests, benchmarks and the bin-packing layers: the warnings, and with
# GREVIT_NATIVE code for the build machine's CPU. The library layers (tensor, autograd, nn, rl)
# stay portable: baseline code with run-time dispatched kernels (cmake/GrevitIsa.cmake).
add_library(grevit_build_flags INTERFACE)
target_link_libraries(grevit_build_flags INTERFACE grevit_warnings)
if(GREVIT_NATIVE)
  target_compile_options(grevit_build_flags INTERFACE -march=native)
endif()

# Sanitizers and fuzzing instrument every target, so they are set before the layers are added.
if(GREVIT_BUILD_FUZZERS)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "GREVIT_BUILD_FUZZERS needs clang++ (configure with -DCMAKE_CXX_COMPILER=clang++)")
  endif()
  set(GREVIT_SANITIZE ON)
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()
if(GREVIT_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  # At the sanitizer build's -O1, clang reports the `omp simd` loops it did not vectorise.
  add_compile_options($<$<CXX_COMPILER_ID:Clang>:-Wno-pass-failed>)
  add_link_options(-fsanitize=address,undefined)
endif()

include(GNUInstallDirs)
include(cmake/GrevitIsa.cmake)
include(cmake/GrevitLayer.cmake)
# grevit/version.h, on every layer's include path (build/include) and installed with the core.
configure_file(cmake/version.h.in ${PROJECT_BINARY_DIR}/include/grevit/version.h @ONLY)

add_subdirectory(tensor)
add_subdirectory(autograd)
add_subdirectory(nn)
add_subdirectory(rl)
add_subdirectory(parallel)
add_subdirectory(bpp)

if(GREVIT_BUILD_EXAMPLES)
  add_subdirectory(examples)
endif()
# Python bindings (python/): on when pybind11 is found (Debian python3-pybind11). Debian's pybind11
# and numpy are for the system interpreter, so that one is preferred over another python3 on PATH.
if(NOT DEFINED Python_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python_EXECUTABLE /usr/bin/python3)
endif()
set(PYBIND11_FINDPYTHON ON)
find_package(pybind11 CONFIG QUIET)
set(grevit_python_default OFF)
if(pybind11_FOUND AND GREVIT_BUILD_EXAMPLES)
  set(grevit_python_default ON)
endif()
option(GREVIT_BUILD_PYTHON "Build the Python module grevit (needs pybind11 and the examples' policy mapping)"
       ${grevit_python_default})
if(GREVIT_BUILD_PYTHON)
  if(NOT pybind11_FOUND)
    message(FATAL_ERROR "GREVIT_BUILD_PYTHON is ON but pybind11 was not found (bash scripts/install_deps.sh)")
  endif()
  if(NOT GREVIT_BUILD_EXAMPLES)
    message(FATAL_ERROR "GREVIT_BUILD_PYTHON needs GREVIT_BUILD_EXAMPLES (the policy mapping of examples/grevit)")
  endif()
endif()

if(GREVIT_BUILD_BENCH)
  find_package(benchmark REQUIRED)
  add_subdirectory(bench)
endif()
if(GREVIT_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()
if(GREVIT_BUILD_TESTS)
  enable_testing()
  find_package(GTest REQUIRED)
  add_subdirectory(tests)
endif()
if(GREVIT_BUILD_PYTHON)
  add_subdirectory(python)
endif()

# --- Packaging: find_package(grevit [COMPONENTS core bpp]).
#   core: tensor, autograd, nn, rl (libraries and headers), grevit/version.h and the CMake files;
#   bpp: parallel, bpp, agent (needs core); programs: the grevit executable (examples/).
# `cmake --install build --component core` installs the core alone; each component exports its
# own target set, so grevitConfig.cmake loads only what is installed. Headers install under
# include/grevit/ (cmake/GrevitHeaders.cmake), included as <grevit/<layer>/<file>.h>.
include(CMakePackageConfigHelpers)
include(cmake/GrevitHeaders.cmake)
set(grevit_cmake_dir ${CMAKE_INSTALL_LIBDIR}/cmake/grevit)
install(TARGETS grevit_tensor grevit_autograd grevit_nn grevit_rl
        EXPORT grevitCoreTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT core
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT core)
install(TARGETS grevit_parallel grevit_bpp grevit_agent
        EXPORT grevitBppTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT bpp
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR} COMPONENT bpp)
foreach(layer tensor autograd nn rl)
  grevit_install_headers(${layer} TARGET grevit_${layer} COMPONENT core RECURSE)
endforeach()
grevit_install_headers(parallel TARGET grevit_parallel COMPONENT bpp RECURSE)
# bpp/'s own headers and the agent's; bpp/render/ is not installed (nor is its library).
grevit_install_headers(bpp TARGET grevit_bpp COMPONENT bpp)
grevit_install_headers(bpp/agent TARGET grevit_agent COMPONENT bpp)
install(FILES ${PROJECT_BINARY_DIR}/include/grevit/version.h
        DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/grevit COMPONENT core)
install(EXPORT grevitCoreTargets NAMESPACE grevit:: DESTINATION ${grevit_cmake_dir} COMPONENT core)
install(EXPORT grevitBppTargets NAMESPACE grevit:: DESTINATION ${grevit_cmake_dir} COMPONENT bpp)
configure_package_config_file(cmake/grevitConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/grevitConfig.cmake
  INSTALL_DESTINATION ${grevit_cmake_dir})
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/grevitConfigVersion.cmake
  COMPATIBILITY SameMajorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/grevitConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/grevitConfigVersion.cmake
        DESTINATION ${grevit_cmake_dir} COMPONENT core)
