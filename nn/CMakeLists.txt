grevit_add_layer(nn DEPS grevit_autograd)
