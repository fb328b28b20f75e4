"""Timers: GADGET-2's `system.c` `second()` / `timediff()` (spec: options.md WALLCLOCK, logs.md §4).

With WALLCLOCK GADGET-2 times with `MPI_Wtime()` (wall clock); without it with `clock()`
(process CPU time).  The 2^32-tick wrap correction of `timediff` is not needed with Python's
clocks.  The clock choice is made from the active option set by the caller.
"""

import time


def make_second(wallclock: bool):
    """Return GADGET's `second()` for the option set: wall clock or process CPU time."""
    return time.perf_counter if wallclock else time.process_time


def timediff(t0: float, t1: float) -> float:
    """Elapsed seconds between two `second()` readings."""
    return t1 - t0
