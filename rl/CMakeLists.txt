grevit_add_layer(rl DEPS grevit_nn)
