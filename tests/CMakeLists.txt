include(GoogleTest)
# One test program per layer folder: tests/<layer>/*.cpp -> test_<layer>, linked to that layer only.
set(layer_target_tensor grevit_tensor)
set(layer_target_autograd grevit_autograd)
set(layer_target_nn grevit_nn)
set(layer_target_rl grevit_rl)
set(layer_target_bpp grevit_bpp)
set(layer_target_agent grevit_agent)
set(layer_target_render grevit_render)
# tests/service: the placement service (its logic alone, and the grevit serve program over HTTP).
set(layer_target_service grevit_service PkgConfig::HTTPLIB)
set(grevit_test_tmpdir ${PROJECT_BINARY_DIR}/test-tmp)
file(MAKE_DIRECTORY ${grevit_test_tmpdir})
foreach(layer tensor autograd nn rl bpp agent render service)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${layer}/*.cpp)
  if(layer STREQUAL "service" AND NOT TARGET grevit_service)
    continue()  # GREVIT_BUILD_EXAMPLES=OFF
  endif()
  if(sources)
    add_executable(test_${layer} ${sources})
    target_link_libraries(test_${layer} PRIVATE ${layer_target_${layer}} GTest::gtest_main grevit_build_flags)
    target_compile_definitions(test_${layer} PRIVATE
      GREVIT_SOURCE_DIR="${PROJECT_SOURCE_DIR}" GREVIT_BINARY_DIR="${PROJECT_BINARY_DIR}")
    # One thread per test process: ctest runs two tests at once on this 2-core machine, and
    # oversubscribed OpenMP threads spin against each other. Scratch files (::testing::TempDir())
    # go under this build's own folder: two checkouts testing at once on one machine wrote the
    # same /tmp/grevit_* training runs and failed each other's resume tests.
    gtest_discover_tests(test_${layer} DISCOVERY_TIMEOUT 60 PROPERTIES TIMEOUT 900
                         ENVIRONMENT "OMP_NUM_THREADS=1;TEST_TMPDIR=${grevit_test_tmpdir}")
  endif()
endforeach()
if(avx512 IN_LIST GREVIT_ISAS)  # tests/tensor/test_cpu_isa.cpp compares the builds of tensor/ops.cpp
  target_compile_definitions(test_tensor PRIVATE GREVIT_TEST_X86_ISA_VARIANTS=1)
endif()
# The same library-layer suites once more with each narrower build of the dispatched kernels
# forced (tensor/cpu_isa.h): what a CPU without AVX-512, or without AVX2, runs. One test per
# program and instruction set; test_agent's critic covers the kernels end to end.
foreach(layer tensor autograd nn rl agent)
  foreach(isa avx2 baseline)
    if(NOT isa IN_LIST GREVIT_ISAS OR NOT TARGET test_${layer} OR (layer STREQUAL "agent" AND isa STREQUAL "avx2"))
      continue()  # test_agent takes minutes: its run on the baseline build covers the critic
    endif()
    add_test(NAME test_${layer}_isa_${isa} COMMAND test_${layer})
    set_tests_properties(test_${layer}_isa_${isa} PROPERTIES TIMEOUT 900
      ENVIRONMENT "GREVIT_CPU_ISA=${isa};OMP_NUM_THREADS=1;TEST_TMPDIR=${grevit_test_tmpdir}/isa_${isa}")
    file(MAKE_DIRECTORY ${grevit_test_tmpdir}/isa_${isa})
  endforeach()
endforeach()
# Eigen is private to the layers; test_linalg checks a product against it directly.
if(TARGET test_tensor)
  target_link_libraries(test_tensor PRIVATE Eigen3::Eigen)
endif()
add_subdirectory(package)
if(GREVIT_MPI)
  add_subdirectory(mpi)  # tests that run as MPI jobs
endif()
