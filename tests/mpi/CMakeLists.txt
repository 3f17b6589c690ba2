# Tests that run as MPI jobs (GREVIT_MPI): ctest starts them under mpiexec with 2 (and 3, 4) ranks on
# this one machine. Open MPI's mpirun needs --oversubscribe for more ranks than cores and, as
# root (containers, CI), --allow-run-as-root.
execute_process(COMMAND ${MPIEXEC_EXECUTABLE} --version OUTPUT_VARIABLE grevit_mpiexec_version ERROR_QUIET)
set(grevit_mpiexec_flags "")
if(grevit_mpiexec_version MATCHES "Open MPI|OpenRTE")
  set(grevit_mpiexec_flags --oversubscribe --allow-run-as-root)
endif()

add_executable(test_mpi test_allreduce.cpp test_data_parallel.cpp)
target_link_libraries(test_mpi PRIVATE grevit_parallel grevit_agent GTest::gtest_main grevit_build_flags)
foreach(ranks 2 3)
  add_test(NAME mpi_allreduce_np${ranks}
           COMMAND ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} ${ranks} ${grevit_mpiexec_flags} $<TARGET_FILE:test_mpi>)
  set_tests_properties(mpi_allreduce_np${ranks} PROPERTIES TIMEOUT 300 PROCESSORS ${ranks} ENVIRONMENT OMP_NUM_THREADS=1)
endforeach()

# grevit eval under mpirun -np 2 against a plain grevit eval: tables (but the time) and placements
# byte for byte, for a heuristic, the greedy critic, MCTS and the rollout planner.
if(TARGET grevit)
  add_test(NAME mpi_sharded_eval
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/sharded_eval.sh $<TARGET_FILE:grevit> ${PROJECT_SOURCE_DIR}
                   ${CMAKE_CURRENT_BINARY_DIR}/sharded_eval ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} 2
                   ${grevit_mpiexec_flags})
  set_tests_properties(mpi_sharded_eval PROPERTIES TIMEOUT 600 PROCESSORS 2 ENVIRONMENT OMP_NUM_THREADS=1)
endif()

# grevit train on 2 ranks: repeatable bit for bit, a killed rank fails the job and --resume ends
# with the uninterrupted run's model, another number of ranks is refused.
if(TARGET grevit)
  add_test(NAME mpi_train_ranks
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/train_ranks.sh $<TARGET_FILE:grevit> ${CMAKE_CURRENT_BINARY_DIR}/train_ranks
                   ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} ${grevit_mpiexec_flags})
  set_tests_properties(mpi_train_ranks PROPERTIES TIMEOUT 900 PROCESSORS 2 ENVIRONMENT OMP_NUM_THREADS=1)
  # The same with TD targets (the paper's TAC): each rank's replay returns travel in the checkpoint.
  add_test(NAME mpi_train_ranks_td
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/train_ranks.sh $<TARGET_FILE:grevit> ${CMAKE_CURRENT_BINARY_DIR}/train_ranks_td
                   ${MPIEXEC_EXECUTABLE} ${MPIEXEC_NUMPROC_FLAG} ${grevit_mpiexec_flags})
  set_tests_properties(mpi_train_ranks_td PROPERTIES TIMEOUT 900 PROCESSORS 2 ENVIRONMENT "OMP_NUM_THREADS=1;TARGETS=td")
endif()
