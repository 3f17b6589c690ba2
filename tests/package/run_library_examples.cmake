# Script mode: cmake -DBUILD_DIR=... -DEXAMPLES_SOURCE=... -DWORK_DIR=... -DCXX_COMPILER=...
#   -P run_library_examples.cmake
# Installs this build's core component into a scratch prefix, builds examples/library against it
# as an outside project would (the compiler's default target: baseline x86-64, no -march), and
# runs the three programs; each exits non-zero if it did not learn.
file(REMOVE_RECURSE ${WORK_DIR})
set(prefix ${WORK_DIR}/prefix)
include(${CMAKE_CURRENT_LIST_DIR}/run_command.cmake)
run(${CMAKE_COMMAND} --install ${BUILD_DIR} --prefix ${prefix} --component core)
# The libraries' compiler, so the examples link against code of the same ABI.
run(${CMAKE_COMMAND} -S ${EXAMPLES_SOURCE} -B ${WORK_DIR}/build -DCMAKE_PREFIX_PATH=${prefix}
    -DCMAKE_BUILD_TYPE=Release -DCMAKE_CXX_COMPILER=${CXX_COMPILER})
run(${CMAKE_COMMAND} --build ${WORK_DIR}/build -j2)
# One thread each: the training runs are sized for it, and ctest runs other tests beside them.
foreach(program mlp_classifier char_transformer cartpole)
  run(${WORK_DIR}/build/${program} --threads 1)
endforeach()
