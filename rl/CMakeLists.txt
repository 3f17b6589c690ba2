grevit_add_layer(rl PORTABLE DEPS grevit_nn)
