"""Fixed-size scratch arrays on a kernel's stack (no GADGET-2 counterpart: GADGET-2's walks keep
their per-target values in C locals; spec: algorithms.md §3, the tree walk).

A packet walk keeps a few arrays of PACKET lanes (positions, sums, softenings) per packet.
Allocated with `np.empty`, they are heap blocks that LLVM cannot tell apart, so every vector
loop over their lanes starts with run-time tests that the arrays do not overlap (some thirty
comparisons at each node a packet visits: a fifth of the galaxy walk, measured).  An array on
the stack (`alloca`) is a distinct object to LLVM: the tests vanish.

`stack_array_maker(dtype, size)` makes an intrinsic with no arguments that returns a pointer to
`size` values of `dtype` on the stack of the compiled function that calls it; each call site is
its own buffer, allocated once at the function's entry (in a `prange` loop: once per thread's
share of the loop), so a kernel must fill it again for each packet.  `numba.carray(ptr, shape)`
makes an array of it.  Such an array has no owner: it must not outlive the call (not be returned
or stored).
"""

import numba
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def stack_array_maker(dtype, size):
    """The intrinsic `f()` -> pointer to `size` values of `dtype` on the caller's stack."""
    nbtype = numba.from_dtype(np.dtype(dtype))

    @intrinsic
    def stack_buffer(typingctx):
        def codegen(context, builder, signature, args):
            return cgutils.alloca_once(builder, context.get_data_type(nbtype), size=size)
        return types.CPointer(nbtype)(), codegen

    return stack_buffer
