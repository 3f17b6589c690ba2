# Script mode:
#   cmake -DBUILD_DIR=<grevit build> -DCONSUMER_SOURCE=<project> -DWORK_DIR=<scratch>
#         [-DCOMPONENT=core] [-DREFUSED_VERSION=99] [-DREFUSED_COMPONENTS=bpp] -P run_consumer.cmake
# Installs the build (only COMPONENT when given) into WORK_DIR/prefix, checks the installed files,
# then configures, builds and runs CONSUMER_SOURCE against that prefix. REFUSED_VERSION and
# REFUSED_COMPONENTS each configure find_probe/, which asks for that version or those components
# and must fail.
foreach(var BUILD_DIR CONSUMER_SOURCE WORK_DIR)
  if(NOT DEFINED ${var})
    message(FATAL_ERROR "run_consumer.cmake: -D${var}=... is required")
  endif()
endforeach()
file(REMOVE_RECURSE ${WORK_DIR})
set(prefix ${WORK_DIR}/prefix)
include(${CMAKE_CURRENT_LIST_DIR}/run_command.cmake)

set(install_args --install ${BUILD_DIR} --prefix ${prefix})
if(DEFINED COMPONENT)
  list(APPEND install_args --component ${COMPONENT})
endif()
run(${CMAKE_COMMAND} ${install_args})

# Eigen and nlohmann-json are private to the layers (header-only, used in their .cpp files):
# neither the exported targets nor the installed headers may ask a consumer for them. Installed
# headers include each other as "grevit/<layer>/...", never by the in-tree "<layer>/..." path.
file(GLOB_RECURSE installed_cmake ${prefix}/*.cmake)
foreach(f IN LISTS installed_cmake)
  file(READ ${f} text)
  if(text MATCHES "Eigen|nlohmann")
    message(FATAL_ERROR "${f} refers to Eigen or nlohmann-json (\"${CMAKE_MATCH_0}\"); consumers of the package must not need them")
  endif()
endforeach()
file(GLOB_RECURSE installed_headers ${prefix}/*.h)
if(NOT installed_headers)
  message(FATAL_ERROR "no headers were installed under ${prefix}")
endif()
foreach(f IN LISTS installed_headers)
  file(STRINGS ${f} includes REGEX "^[ \t]*#[ \t]*include")
  foreach(line IN LISTS includes)
    if(line MATCHES "[\"<](Eigen|unsupported/Eigen|nlohmann)/")
      message(FATAL_ERROR "${f} includes ${CMAKE_MATCH_1}: ${line}")
    endif()
    if(line MATCHES "[\"<](tensor|autograd|nn|rl|parallel|bpp)/")
      message(FATAL_ERROR "${f} includes the in-tree path \"${CMAKE_MATCH_1}/...\" (installed, it is \"grevit/${CMAKE_MATCH_1}/...\"): ${line}")
    endif()
  endforeach()
endforeach()
# Nor may the static libraries define Eigen's (or any std::) inline functions as global symbols:
# a consumer's own Eigen, compiled with other flags, would be merged with them by the linker (the
# kernels' copies are local to their objects, cmake/GrevitIsa.cmake, and no other library file
# uses Eigen).
find_program(NM nm)
if(NM)
  file(GLOB_RECURSE installed_libraries ${prefix}/*.a)
  foreach(library IN LISTS installed_libraries)
    execute_process(COMMAND ${NM} -C -g --defined-only ${library} OUTPUT_VARIABLE symbols RESULT_VARIABLE rc)
    if(NOT rc EQUAL 0)
      message(FATAL_ERROR "nm failed on ${library}")
    endif()
    if(symbols MATCHES "[^\n]*Eigen::[^\n]*")
      message(FATAL_ERROR "${library} defines a global Eigen symbol: ${CMAKE_MATCH_0}")
    endif()
  endforeach()
endif()
if(NOT EXISTS ${prefix}/include/grevit/version.h)
  message(FATAL_ERROR "grevit/version.h was not installed")
endif()

# The core alone: nothing of parallel, bpp or agent.
if(COMPONENT STREQUAL "core")
  file(GLOB_RECURSE extra_files ${prefix}/include/grevit/parallel/* ${prefix}/include/grevit/bpp/*
       ${prefix}/*grevit_parallel* ${prefix}/*grevit_bpp* ${prefix}/*grevit_agent*
       ${prefix}/*grevitBppTargets*)
  if(extra_files)
    string(JOIN "\n  " extra_list ${extra_files})
    message(FATAL_ERROR "installing the core component also installed:\n  ${extra_list}")
  endif()
  file(GLOB core_libraries ${prefix}/lib*/libgrevit_*.a)
  list(LENGTH core_libraries core_library_count)
  if(NOT core_library_count EQUAL 4)
    message(FATAL_ERROR "the core component should install the 4 libraries of tensor, autograd, nn and rl, not: ${core_libraries}")
  endif()
endif()

run(${CMAKE_COMMAND} -S ${CONSUMER_SOURCE} -B ${WORK_DIR}/build -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_BUILD_TYPE=Release)
run(${CMAKE_COMMAND} --build ${WORK_DIR}/build -j2)
run(${WORK_DIR}/build/consumer)
# The consumer prints the instruction set its kernels ran with; on an emulated older CPU it must
# run, and with the build that CPU allows.
if(QEMU)
  foreach(cpu_and_isa "Haswell;avx2" "Nehalem;baseline")
    list(GET cpu_and_isa 0 cpu)
    list(GET cpu_and_isa 1 isa)
    execute_process(COMMAND ${QEMU} -cpu ${cpu} ${WORK_DIR}/build/consumer
                    RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
    if(NOT rc EQUAL 0 OR NOT out MATCHES "kernels: ${isa}\n")
      message(FATAL_ERROR "the consumer on an emulated ${cpu} CPU (expected the ${isa} kernels) failed (${rc}):\n${out}\n${err}")
    endif()
    message(STATUS "emulated ${cpu}: ${out}")
  endforeach()
endif()

# What the package must refuse: a configure of find_probe/ that has to fail, with `expected`
# in its output (its spaces match any white space: CMake wraps long messages).
function(expect_refusal name expected)
  string(REPLACE " " "[ \t\r\n]+" expected_regex "${expected}")
  execute_process(COMMAND ${CMAKE_COMMAND} -S ${CMAKE_CURRENT_LIST_DIR}/find_probe -B ${WORK_DIR}/probe_${name}
                          -DCMAKE_PREFIX_PATH=${prefix} ${ARGN}
                  RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(rc EQUAL 0)
    message(FATAL_ERROR "find_package(grevit ${ARGN}) succeeded against ${prefix}; it must fail\n${out}")
  endif()
  if(NOT "${out}${err}" MATCHES "${expected_regex}")
    message(FATAL_ERROR "find_package(grevit ${ARGN}) failed without saying \"${expected}\":\n${out}\n${err}")
  endif()
  message(STATUS "refused as expected (${ARGN})")
endfunction()
if(DEFINED REFUSED_VERSION)
  expect_refusal(version "compatible with requested version \"${REFUSED_VERSION}\"" -DPROBE_VERSION=${REFUSED_VERSION})
endif()
if(DEFINED REFUSED_COMPONENTS)
  expect_refusal(components "installed without the component ${REFUSED_COMPONENTS}" "-DPROBE_COMPONENTS=${REFUSED_COMPONENTS}")
endif()
