"""numba's on-disk kernel cache, made safe for several processes at once (no GADGET-2
counterpart: GADGET-2 is compiled before it runs; spec: options.md, compile-time options).

`mpirun -np N` on a cold cache starts N processes that compile the same kernels at the same
moment, and so does a batch of jobs started together on one installation.  numba 0.68 saves an
entry by reading a function's index, adding the entry, writing the index and then the data file,
with nothing held between the steps.  Two processes saving different signatures of one function
can therefore lose one entry (the later index wins: it is compiled again by the next run) or
give both entries the same data file (an index entry then names the other signature's machine
code, which a later run would load).

:func:`install` wraps `IndexDataCacheFile.save` and `.load` in a POSIX record lock on a file
beside the function's index (`<index>.lock`; `fcntl.lockf`, which also holds across the nodes
of a shared file system where it supports locks): a save is one step for every other process,
and a load never sees an index entry before its data.

It also wraps `Dispatcher.compile` (the look-up in the cache, the compilation and the save of
one signature) in a second lock per function (`<index>.compile`), taken only when the index
does not hold the signature yet: of the processes that need a kernel nobody has compiled yet,
one compiles it and the others wait and then load it from
the cache, instead of every rank compiling every kernel (N times the CPU and the compiler's
memory on a node, and twice the wall time when the ranks outnumber the cores).  A compilation
that compiles a callee takes the callee's lock while holding its own: without recursion among
the kernels no two processes can wait for each other.

Where the platform has no `fcntl`, or a lock file cannot be made, the cache behaves as numba's
own.
"""

import contextlib
import os

# make's warm-up (pygadget2.warmup) sets this in its tiny runs: the code paths that only large
# inputs take (the threaded tree construction, the restart file's parallel checksum and its
# trimming of zero rows) are then taken on tiny inputs too, so that their kernels are compiled
# before the first large run (which would otherwise compile them in the middle of the run, with
# the compiler's memory on top of the run's).
WARMUP_VARIABLE = "PYGADGET2_WARMUP"


def warming_up() -> bool:
    """True in the tiny runs of make's warm-up (:data:`WARMUP_VARIABLE` set to 1)."""
    return os.environ.get(WARMUP_VARIABLE) == "1"


_INSTALLED = False


def install() -> None:
    """Patch numba's cache file class once per process (idempotent)."""
    global _INSTALLED
    if _INSTALLED:
        return
    try:
        import fcntl  # noqa: F401 (POSIX only)
    except ImportError:
        return
    from numba.core import caching, dispatcher

    cls = caching.IndexDataCacheFile
    plain_save, plain_load = cls.save, cls.load

    def save(self, key, data):
        with locked(self._index_path + ".lock", exclusive=True):
            return plain_save(self, key, data)

    def load(self, key):
        with locked(self._index_path + ".lock", exclusive=False):
            return plain_load(self, key)

    cls.save, cls.load = save, load
    plain_compile = dispatcher.Dispatcher.compile

    def compile(self, sig):
        cache_file = getattr(self._cache, "_cache_file", None)  # None: a kernel without cache=True
        if cache_file is None or _in_index(self, sig, cache_file):
            return plain_compile(self, sig)  # (a load: the ranks of a warm run load side by side)
        with locked(cache_file._index_path + ".compile", exclusive=True):
            return plain_compile(self, sig)

    dispatcher.Dispatcher.compile = compile
    _INSTALLED = True


def _in_index(dispatcher, sig, cache_file) -> bool:
    """Whether the cache index already holds `sig` of `dispatcher` for this source."""
    try:
        key = dispatcher._cache._index_key(sig, dispatcher.targetctx.codegen())
        with locked(cache_file._index_path + ".lock", exclusive=False):
            return key in cache_file._load_index()
    except Exception:  # numba's internals moved: take the compile lock as before
        return False


_HELD = set()  # lock files this process holds (POSIX locks are per process: never taken twice)


@contextlib.contextmanager
def locked(path: str, exclusive: bool):
    """Hold the lock file `path` (shared or exclusive) for the block."""
    import fcntl

    if path in _HELD:  # already ours (a recursive compilation): closing a second descriptor
        yield          # of the file would release the outer lock
        return
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # a read-only cache: numba's own behaviour
        yield
        return
    _HELD.add(path)
    try:
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        except OSError:  # a file system without locks
            pass
        yield
    finally:
        _HELD.discard(path)
        os.close(fd)  # (closing releases the lock)
