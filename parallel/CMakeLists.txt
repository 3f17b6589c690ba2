# grevit_parallel: the processes of an MPI job (rank, size), the deterministic bucketed all-reduce
# and the few collectives grevit train and grevit eval use. Built with MPI when GREVIT_MPI is ON
# (GREVIT_WITH_MPI defined, linked to MPI::MPI_CXX); without it every call is that of a one-process
# job, so callers have no #ifdefs.
grevit_add_layer(parallel)
if(GREVIT_MPI)
  target_compile_definitions(grevit_parallel PRIVATE GREVIT_WITH_MPI=1)
  target_link_libraries(grevit_parallel PRIVATE MPI::MPI_CXX)
endif()
