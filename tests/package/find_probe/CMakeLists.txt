# Only find_package(grevit [PROBE_VERSION] REQUIRED COMPONENTS PROBE_COMPONENTS): run_consumer.cmake
# configures this with what the installed package must refuse, and checks that it fails.
cmake_minimum_required(VERSION 3.20)
project(grevit_find_probe LANGUAGES CXX)
set(PROBE_VERSION "" CACHE STRING "the grevit version to ask for (empty: any)")
set(PROBE_COMPONENTS core CACHE STRING "the grevit components to ask for")
find_package(grevit ${PROBE_VERSION} REQUIRED COMPONENTS ${PROBE_COMPONENTS})
