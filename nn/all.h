// Everything of the tensor, autograd and nn layers in one include, for programs that use grevit
// as a library:  #include <grevit/nn/all.h>  (installed as include/grevit/nn/all.h, found through
// the grevit::nn target's include directory; inside this tree it is "nn/all.h"). It lives in nn/,
// the top of these three layers, so it installs with the nn headers and includes nothing above
// them (rl and bpp have their own).
#pragma once

#include "tensor/indexing.h"
#include "tensor/ops.h"
#include "tensor/random.h"
#include "tensor/tensor.h"

#include "autograd/axes.h"
#include "autograd/functions.h"
#include "autograd/gradcheck.h"
#include "autograd/selection.h"
#include "autograd/variable.h"

#include "nn/attention.h"
#include "nn/embedding.h"
#include "nn/layers.h"
#include "nn/losses.h"
#include "nn/lr_schedule.h"
#include "nn/module.h"
#include "nn/multihead_attention.h"
#include "nn/optim.h"
#include "nn/optimizer.h"
#include "nn/safetensors.h"
#include "nn/sgd.h"
