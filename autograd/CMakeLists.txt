grevit_add_layer(autograd DEPS grevit_tensor)
