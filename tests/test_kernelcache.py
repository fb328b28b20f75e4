"""The kernel cache under concurrent compilation (pygadget2.kernelcache): `mpirun -np N` on a
cold cache has N processes saving entries of the same kernels at once."""

import multiprocessing

from numba.core import caching

from pygadget2 import kernelcache

KEYS_PER_PROCESS = 40


def _save_entries(path, who, start):
    kernelcache.install()
    cache_file = caching.IndexDataCacheFile(path, "kernel", "stamp")
    start.wait()
    for i in range(KEYS_PER_PROCESS):
        cache_file.save(("signature", who, i), ("machine code", who, i))


def test_concurrent_saves_keep_every_entry_with_its_own_data(tmp_path):
    # numba's plain cache loses entries and maps some to another signature's data here
    # (measured: 24-47 of 80 missing or wrong, up to 9 foreign)
    context = multiprocessing.get_context("fork")
    start = context.Event()
    workers = [context.Process(target=_save_entries, args=(str(tmp_path), who, start)) for who in range(2)]
    for worker in workers:
        worker.start()
    start.set()
    for worker in workers:
        worker.join(60)
        assert worker.exitcode == 0
    cache_file = caching.IndexDataCacheFile(str(tmp_path), "kernel", "stamp")
    loaded = {(who, i): cache_file.load(("signature", who, i)) for who in range(2) for i in range(KEYS_PER_PROCESS)}
    assert loaded == {(who, i): ("machine code", who, i) for who in range(2) for i in range(KEYS_PER_PROCESS)}
    assert len(set(cache_file._load_index().values())) == 2 * KEYS_PER_PROCESS


def test_activating_options_installs_the_lock():
    from pygadget2 import config  # noqa: F401 (activates the options of the test session)

    assert caching.IndexDataCacheFile.save.__module__ == "pygadget2.kernelcache"
    assert caching.IndexDataCacheFile.load.__module__ == "pygadget2.kernelcache"
