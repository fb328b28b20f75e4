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
from llvmlite import ir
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


def stack_array_like_maker(size):
    """The intrinsic `f(a)` -> pointer to `size` values of the array `a`'s dtype on the
    caller's stack (FLOAT lanes: float32, or float64 with DOUBLEPRECISION)."""

    @intrinsic
    def stack_buffer_like(typingctx, a):
        def codegen(context, builder, signature, args):
            return cgutils.alloca_once(builder, context.get_data_type(a.dtype), size=size)
        return types.CPointer(a.dtype)(a), codegen

    return stack_buffer_like


@intrinsic
def movemask32(typingctx, ptr):
    """The 32 bytes at `ptr` (a pointer of `stack_array_maker(np.uint8, 32)`) as a uint32 lane
    mask: bit i set where byte i is not 0.  A loop that writes a comparison per lane into such
    bytes becomes vector compares, and this is one `vpmovmskb`: numba's `bits |= ok << i` loop
    over the lanes stays a chain of scalar shifts."""
    def codegen(context, builder, signature, args):
        lanes = ir.VectorType(ir.IntType(8), 32)
        loaded = builder.load(builder.bitcast(args[0], lanes.as_pointer()), align=1)
        return builder.bitcast(builder.icmp_unsigned("!=", loaded, ir.Constant(lanes, None)), ir.IntType(32))
    return types.uint32(ptr), codegen
