"""Timers: GADGET-2's `system.c` `second()` / `timediff()` (spec: options.md WALLCLOCK, logs.md §4).

With WALLCLOCK GADGET-2 times with `MPI_Wtime()` (wall clock); without it with `clock()`
(process CPU time).  The 2^32-tick wrap correction of `timediff` is not needed with Python's
clocks.  The clock choice is made from the active option set by the caller.

Process settings made before the run starts (pygadget2 additions, no GADGET-2 counterpart):
malloc's mmap threshold, numpy's huge-page advice, and numba's worker threads: how many per
rank and their OpenMP wait policy (:func:`choose_thread_settings`).
"""

import os
import sys
import time


def make_second(wallclock: bool):
    """Return GADGET's `second()` for the option set: wall clock or process CPU time."""
    return time.perf_counter if wallclock else time.process_time


def timediff(t0: float, t1: float) -> float:
    """Elapsed seconds between two `second()` readings."""
    return t1 - t0


M_MMAP_THRESHOLD = -3  # glibc mallopt parameter number


MMAP_THRESHOLD = 1 << 20  # bytes: 1 MiB


def pin_malloc_mmap_threshold(nbytes: int = MMAP_THRESHOLD, environ=os.environ) -> bool:
    """Fix glibc's mmap threshold at `nbytes` so that it stops adapting.

    glibc raises the threshold each time a large mmapped block is freed; afterwards blocks of
    that size come from the heap and are not returned to the system when freed.  The tree
    walk and the domain decomposition allocate and free several MB per step, so with the
    adaptive threshold the resident memory creeps up by their size.  GADGET-2 allocates its
    buffers once; this keeps our peak close to what is really in use.  The price is a page
    fault per page of every fresh large array; the PM meshes, the largest arrays that come
    back at every PM step, therefore keep their memory (`pm_mesh.MeshBuffers`).  At 1 MiB
    (glibc starts at 128 KiB) the per-particle arrays of runs up to about 10^5 particles come
    from the heap and are reused without faults (galaxy, 60000 particles, t = 0 -> 0.25: 0.90x
    the wall time, system time 0.9 s against 2.3 s), while those of 10^6 particles, which decide
    the memory per particle, are still mapped and given back (131 -> 132 B per particle at one
    rank, 192 -> 194 at two; tools/bench_scale.py --sizes 1e6 [--ranks 2]).  Returns True
    if set (False on a C library without mallopt, or when the user set glibc's own
    MALLOC_MMAP_THRESHOLD_, which pins the threshold at that value from the start).
    """
    import ctypes
    import ctypes.util

    if environ.get("MALLOC_MMAP_THRESHOLD_"):
        return False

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


NUMBA_BLAS_PROBE = "scipy.linalg.cython_blas"


def skip_numba_blas_probe() -> bool:
    """Let numba find no BLAS without importing scipy.linalg.

    When numba loads its first kernel it imports `numba.np.arraymath`, which checks whether
    BLAS is available (for np.dot and np.linalg in kernels) by importing
    `scipy.linalg.cython_blas`: scipy.linalg and its dependencies, 0.2 s of every start-up on
    this machine (a quarter of the time to the first step of a small run).  No pygadget2 kernel
    calls BLAS, so the command line lets the probe fail (an import of a module that
    `sys.modules` holds as None raises ImportError at once) and then lifts the block: scipy.fft
    for the PM and any later import of scipy.linalg work as usual.  Only a kernel that calls
    BLAS would now fail to compile, which is why the library API (`Simulation`, where a user's
    own numba code may run in the same process) does not do this.  Returns True if the probe
    was skipped (False: numba had already run it, or scipy.linalg is already imported)."""
    if "numba.np.arraymath" in sys.modules or NUMBA_BLAS_PROBE in sys.modules:
        return False
    sys.modules[NUMBA_BLAS_PROBE] = None
    try:
        import numba.np.arraymath  # noqa: F401 (runs the probe, which now fails fast)
    finally:
        if sys.modules.get(NUMBA_BLAS_PROBE, 0) is None:
            del sys.modules[NUMBA_BLAS_PROBE]
    return True


# OpenMP wait policy of numba's worker threads ------------------------------------------------
SPIN_COUNT = 30000  # GOMP_SPINCOUNT when the threads have their cores to themselves


def omp_wait_settings(environ, cpus: int, other_runnable, threads: int, local_ranks: int) -> dict:
    """The OpenMP variables to set (a dict, empty if the user chose already).

    Between two parallel kernels a worker thread either sleeps at once (OMP_WAIT_POLICY=PASSIVE)
    or spins a little first (GOMP_SPINCOUNT).  Waking a sleeping thread costs 80-100 us on this
    project's virtual machines, which a small run pays several times a step (gassphere_np1,
    1472 particles: 0.85x the wall time with GOMP_SPINCOUNT=30000); but a spinning thread takes
    its core from any other process, and on a busy machine that made the same run 1.32x slower.
    So the threads spin only when this rank's threads and the machine's other runnable work fit
    the cores: `cpus` usable processors, `other_runnable()` the threads of other processes ready
    to run (called only when spinning is possible: it reads the machine for a few ms),
    `threads` numba threads per rank, `local_ranks` ranks on this machine."""
    if "OMP_WAIT_POLICY" in environ or "GOMP_SPINCOUNT" in environ:
        return {}
    if threads > 1 and local_ranks * threads + other_runnable() <= cpus:
        return {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": str(SPIN_COUNT)}
    return {"OMP_WAIT_POLICY": "PASSIVE"}


def other_runnable_threads(samples: int = 5, pause: float = 0.002) -> float:
    """Runnable threads of other processes (/proc/stat's procs_running less this one), the
    median of a few readings; 0.0 where /proc/stat cannot be read."""
    readings = []
    for k in range(samples):
        try:
            with open("/proc/stat") as handle:
                for line in handle:
                    if line.startswith("procs_running "):
                        readings.append(max(0, int(line.split()[1]) - 1))
                        break
        except (OSError, ValueError):
            return 0.0
        if k + 1 < samples:
            time.sleep(pause)
    return float(sorted(readings)[len(readings) // 2]) if readings else 0.0


def local_rank_count(environ) -> int:
    """MPI ranks on this machine, from the launcher's environment (mpich's hydra, Open MPI,
    Slurm); 1 when none says."""
    for name in ("MPI_LOCALNRANKS", "OMPI_COMM_WORLD_LOCAL_SIZE", "SLURM_NTASKS_PER_NODE"):
        try:
            return max(1, int(environ[name].split("(")[0].split(",")[0]))
        except (KeyError, ValueError):
            continue
    return 1


def thread_settings(environ, cpus: int, local_ranks: int) -> dict:
    """NUMBA_NUM_THREADS to set (a dict, empty if the user chose already or one rank runs
    here): the ranks on this machine share its `cpus` usable processors, at least one thread
    each.  numba's default, every processor in every rank, oversubscribes the cores as soon as
    two ranks share a machine (`mpirun -np 16` on a 16-core node: 256 threads).  On this
    project's 2-core machine gassphere_np2 ran 0.97x the wall time of two threads per rank
    (median of 5 pairs, 0.91-1.04): the gain there is small, the harm avoided grows with the
    node."""
    if "NUMBA_NUM_THREADS" in environ or local_ranks <= 1:
        return {}
    return {"NUMBA_NUM_THREADS": str(max(1, cpus // local_ranks))}


def choose_thread_settings(environ) -> dict:
    """Set (in `environ`) and return what :func:`thread_settings` and :func:`omp_wait_settings`
    choose for this process; must run before numba is imported (it reads NUMBA_NUM_THREADS
    once) and before its threading layer starts (libgomp reads its variables once)."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = os.cpu_count() or 1
    ranks = local_rank_count(environ)
    chosen = thread_settings(environ, cpus, ranks)
    if chosen and "numba" in sys.modules:
        chosen = {}  # numba has read its thread count already (an embedding program imported it)
    environ.update(chosen)
    try:
        threads = int(environ.get("NUMBA_NUM_THREADS", "") or cpus)
    except ValueError:
        threads = cpus

    def others():
        return max(0.0, other_runnable_threads() - (ranks - 1))  # the sibling ranks start with us

    waiting = omp_wait_settings(environ, cpus, others, threads, ranks)
    environ.update(waiting)
    return dict(chosen, **waiting)
