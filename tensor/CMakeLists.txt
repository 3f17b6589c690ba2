# ops.cpp holds the compute kernels: compiled once per instruction set, chosen at run time.
grevit_add_layer(tensor PORTABLE DEPS Eigen3::Eigen OpenMP::OpenMP_CXX ISA_SOURCES ops.cpp)
