grevit_add_layer(tensor DEPS Eigen3::Eigen OpenMP::OpenMP_CXX)
