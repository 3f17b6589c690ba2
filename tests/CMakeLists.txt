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
# Eigen is private to the layers; test_linalg checks a product against it directly.
if(TARGET test_tensor)
  target_link_libraries(test_tensor PRIVATE Eigen3::Eigen)
endif()
add_subdirectory(package)
if(GREVIT_MPI)
  add_subdirectory(mpi)  # tests that run as MPI jobs
endif()
