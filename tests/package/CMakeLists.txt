# Installs this build's core component into a scratch prefix, checks what was installed (no bpp,
# no Eigen or nlohmann-json, only grevit/... includes), then configures, builds and runs a tiny
# outside project that finds it with find_package(grevit 0.1 REQUIRED COMPONENTS core), and
# checks that asking for grevit 99 or for the bpp component fails. With qemu-user (Debian
# qemu-user) the consumer runs again on emulated CPUs without AVX-512 (Haswell: the AVX2 kernels)
# and without AVX at all (Nehalem: the baseline kernels), where an instruction the CPU lacks
# stops it with SIGILL.
find_program(GREVIT_QEMU_X86_64 qemu-x86_64)
set(grevit_qemu "")
if(GREVIT_QEMU_X86_64 AND "avx512" IN_LIST GREVIT_ISAS)
  set(grevit_qemu ${GREVIT_QEMU_X86_64})
endif()
add_test(NAME package_consumer
  COMMAND ${CMAKE_COMMAND}
    -DBUILD_DIR=${PROJECT_BINARY_DIR}
    -DCONSUMER_SOURCE=${CMAKE_CURRENT_SOURCE_DIR}/consumer
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/package_test
    -DCOMPONENT=core
    -DREFUSED_VERSION=99
    -DREFUSED_COMPONENTS=bpp
    -DQEMU=${grevit_qemu}
    -P ${CMAKE_CURRENT_SOURCE_DIR}/run_consumer.cmake)
set_tests_properties(package_consumer PROPERTIES TIMEOUT 600)

# The same install, then examples/library (an MLP classifier, a character-level transformer and
# CartPole actor-critic) built against it and run: each program fails unless it learned.
add_test(NAME library_examples
  COMMAND ${CMAKE_COMMAND}
    -DBUILD_DIR=${PROJECT_BINARY_DIR}
    -DEXAMPLES_SOURCE=${PROJECT_SOURCE_DIR}/examples/library
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/library_examples_test
    -DCXX_COMPILER=${CMAKE_CXX_COMPILER}
    -P ${CMAKE_CURRENT_SOURCE_DIR}/run_library_examples.cmake)
set_tests_properties(library_examples PROPERTIES TIMEOUT 600)
