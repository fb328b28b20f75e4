"""The kernel cache under concurrent compilation (pygadget2.kernelcache): `mpirun -np N` on a
cold cache has N processes needing and saving the same kernels at once."""

import multiprocessing
import os
import subprocess
import sys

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


INSTALLED_PROBE = """
from numba.core import caching, dispatcher
from pygadget2.main import prepare_process
prepare_process()
print(caching.IndexDataCacheFile.save.__module__, caching.IndexDataCacheFile.load.__module__,
      dispatcher.Dispatcher.compile.__module__)
"""


def test_every_run_installs_the_locks():
    # prepare_process: the set-up of the command line and of pygadget2.Simulation
    out = subprocess.run([sys.executable, "-c", INSTALLED_PROBE], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["pygadget2.kernelcache"] * 3


KERNEL_MODULE = '''
import numba
import numpy as np


@numba.njit(cache=True)
def kernel(a):
    total = 0.0
    for i in range(a.shape[0]):
        x = a[i]
        total += np.sin(x) * np.cos(x) + np.sqrt(abs(x)) - np.exp(-x * x)
    return total
'''

COMPILING_PROCESS = '''
import os, sys, time
sys.path.insert(0, sys.argv[1])
from pygadget2 import kernelcache
kernelcache.install()
import numpy as np
import kernel_module
while not os.path.exists(sys.argv[2]):
    time.sleep(0.001)
kernel_module.kernel(np.arange(10.0))
stats = kernel_module.kernel.stats
print(sum(stats.cache_misses.values()), sum(stats.cache_hits.values()))
'''


def test_processes_needing_one_kernel_compile_it_once(tmp_path):
    # without the compile lock both processes compile it (two cache misses)
    (tmp_path / "kernel_module.py").write_text(KERNEL_MODULE)
    go = tmp_path / "go"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-c", COMPILING_PROCESS, str(tmp_path), str(go)], env=env,
                              stdout=subprocess.PIPE, text=True) for _ in range(2)]
    go.write_text("")
    results = sorted(tuple(int(v) for v in proc.communicate(timeout=120)[0].split()) for proc in procs)
    assert results == [(0, 1), (1, 0)]  # one compiled (a miss), the other loaded its entry (a hit)
