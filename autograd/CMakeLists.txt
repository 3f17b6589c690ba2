grevit_add_layer(autograd PORTABLE DEPS grevit_tensor)
