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
and a load never sees an index entry before its data.  Where the platform has no `fcntl`, or
the lock file cannot be made, the cache behaves as numba's own.
"""

import contextlib
import os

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
    from numba.core import caching

    cls = caching.IndexDataCacheFile
    plain_save, plain_load = cls.save, cls.load

    def save(self, key, data):
        with locked(self, exclusive=True):
            return plain_save(self, key, data)

    def load(self, key):
        with locked(self, exclusive=False):
            return plain_load(self, key)

    cls.save, cls.load = save, load
    _INSTALLED = True


@contextlib.contextmanager
def locked(cache_file, exclusive: bool):
    """Hold the lock of one function's cache entries (its index path + `.lock`)."""
    import fcntl

    path = cache_file._index_path + ".lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError:  # a read-only cache: numba's own behaviour
        yield
        return
    try:
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        except OSError:  # a file system without locks
            pass
        yield
    finally:
        os.close(fd)  # (closing releases the lock)
