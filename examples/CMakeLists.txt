# The grevit command-line program: one file per subcommand under examples/grevit/.
# grevit_cli: the flag parser and the policy-name mapping (policies.h) that `grevit eval`, the
# service and the Python bindings share, so that a name means the same policy everywhere.
# The flags are parsed by CLI11 (Debian libcli11-dev, header-only; used by flags.cpp alone).
find_package(CLI11 2.1 CONFIG REQUIRED)
add_library(grevit_cli STATIC grevit/flags.cpp grevit/policies.cpp grevit/data_dir.cpp grevit/millimetres.cpp)
target_include_directories(grevit_cli PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}/grevit)
target_link_libraries(grevit_cli PUBLIC grevit_agent PRIVATE CLI11::CLI11 grevit_build_flags)

# grevit_service: the placement service's bins and journal, without HTTP (unit-tested alone).
find_package(nlohmann_json 3.2 REQUIRED)
find_package(ZLIB REQUIRED)
add_library(grevit_service STATIC grevit/service/bin_service.cpp grevit/service/journal.cpp grevit/service/api.cpp
            grevit/service/request_json.cpp)
target_link_libraries(grevit_service PUBLIC grevit_cli nlohmann_json::nlohmann_json PRIVATE ZLIB::ZLIB grevit_build_flags)

# cpp-httplib from Debian (libcpp-httplib-dev) ships a pkg-config file, no CMake package.
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET GLOBAL cpp-httplib)  # GLOBAL: tests/service uses it too

file(GLOB grevit_commands CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/grevit/cmd_*.cpp)
# packed_runs.cpp: the placements handling that grevit render and grevit view share.
# mpi_eval.cpp: what eval and train do as ranks of an MPI job (mpirun -np N grevit ...).
add_executable(grevit grevit/main.cpp grevit/packed_runs.cpp grevit/mpi_eval.cpp ${grevit_commands})
target_link_libraries(grevit PRIVATE grevit_cli grevit_service grevit_render PkgConfig::HTTPLIB grevit_build_flags)
install(TARGETS grevit RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR} COMPONENT programs)

# Small API demos: one program per examples/*.cpp.
file(GLOB demo_sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cpp)
foreach(src ${demo_sources})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE grevit_nn grevit_build_flags)
endforeach()
# offline_ceiling (the exhaustive upper bound of a sequence set, docs/results.md "Any boxes") reads flags.
target_link_libraries(offline_ceiling PRIVATE grevit_cli)
