// batch_parallel: one parallel region per pass for a function whose rows are independent.
//
// A layer's ops each run their own parallel region, and every region ends in a barrier where all
// threads must check in. When another process takes one of the cores, the thread that shares it
// is descheduled for milliseconds at a time, and every barrier waits for it: two threads then run
// no faster than one. batch_parallel instead cuts the batch (dim 0) into chunks of fixed size and
// hands them out to the threads as they come free (a dynamic schedule); each chunk runs the whole
// function, forward and later backward, on one thread. So a pass has one barrier, and a slowed
// thread simply takes fewer chunks.
//
// Results do not depend on the thread count or on which thread ran which chunk: the chunks are
// cut by `chunk_rows` alone, each chunk runs on one thread, and the parameters' gradients are
// summed over the chunks in chunk order. Row i of the result must depend on row i of the input
// only (the function must keep to that). It then equals fn(x)'s row i bit for bit where rows are
// whole 64-byte lines (16 floats: a row of a token batch), and to rounding otherwise (kernels
// choose their vector code by the alignment of what they read and write).
#pragma once

#include <functional>
#include <vector>

#include "autograd/variable.h"

namespace grevit::autograd {

// y = fn(x) computed chunk by chunk: fn(x[r0:r1]) for r0 = 0, chunk_rows, ... concatenated along
// dim 0. `parameters` are the leaves fn reads that may need gradients (a module's parameters());
// a backward that reaches any other leaf needing a gradient throws, naming this op. Inside a
// chunk, or inside any parallel region, or with a single chunk, it is simply fn(x).
Variable batch_parallel(const Variable& x, const std::vector<Variable>& parameters, int64_t chunk_rows,
                        const std::function<Variable(const Variable&)>& fn);

// The same over row ranges, for a function that builds its own input for rows [r0, r1) (a
// network reading its patches, say): no input gradient; fn(r0, r1) gives those rows of the result.
Variable batch_parallel(int64_t rows, const std::vector<Variable>& parameters, int64_t chunk_rows,
                        const std::function<Variable(int64_t r0, int64_t r1)>& fn);

// The same with chunks of the caller's choosing: chunk c is rows [chunk_starts[c],
// chunk_starts[c + 1]), the list beginning at 0 and ending with the row count (rows that share
// work, a sample's orientations say, can then stay in one chunk).
Variable batch_parallel(const std::vector<int64_t>& chunk_starts, const std::vector<Variable>& parameters,
                        const std::function<Variable(int64_t r0, int64_t r1)>& fn);

// Whether this thread is running a chunk of batch_parallel (where nested calls run directly).
bool in_batch_parallel_chunk();

}  // namespace grevit::autograd
