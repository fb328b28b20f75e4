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


M_MMAP_THRESHOLD = -3  # glibc mallopt parameter number


def pin_malloc_mmap_threshold(nbytes: int = 128 * 1024) -> bool:
    """Fix glibc's mmap threshold (its default start value) so that it stops adapting.

    glibc raises the threshold each time a large mmapped block is freed; afterwards blocks of
    that size come from the heap and are not returned to the system when freed.  The tree
    walk and the domain decomposition allocate and free several MB per step, so with the
    adaptive threshold the resident memory creeps up by their size.  GADGET-2 allocates its
    buffers once; this keeps our peak close to what is really in use.  Returns True if set
    (False on a C library without mallopt).
    """
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        return bool(libc.mallopt(M_MMAP_THRESHOLD, int(nbytes)))
    except (OSError, AttributeError):
        return False


def disable_numpy_hugepages() -> bool:
    """Stop numpy from asking for transparent huge pages for its large arrays
    (`madvise(MADV_HUGEPAGE)`; numpy's switch NUMPY_MADVISE_HUGEPAGE=0, which is read only when
    numpy is imported).  Where the kernel's THP defrag setting is `madvise`, each first touch
    of such a page compacts memory synchronously: the fresh 16-34 MB FFT meshes and their
    dtype casts of a PM step then took 0.2 s more per step (lcdm_gas to a = 0.25: PM 23.8 s
    against 10.9 s without, 52.5 s against 39.8 s the whole run, and 23 s against 10 s system
    time).  Returns True if the switch was found (numpy >= 1.20)."""
    import importlib

    for module in ("numpy._core.multiarray", "numpy.core.multiarray"):
        try:
            setter = importlib.import_module(module)._set_madvise_hugepage
        except (ImportError, AttributeError):
            continue
        setter(False)
        return True
    return False
