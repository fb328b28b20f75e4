"""system.py: the pinned glibc mmap threshold gives freed large arrays back to the system;
numpy's huge-page advice is off in a pygadget2 process."""

import subprocess
import sys

import pytest

PROBE = """
import sys
import numpy as np
from pygadget2.system import pin_malloc_mmap_threshold

def rss_kb():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS'):
            return int(line.split()[1])

if sys.argv[1] == 'pin':
    assert pin_malloc_mmap_threshold()
base = rss_kb()
for _ in range(5):
    a = np.ones(2_000_000)   # 16 MB, as the tree walk's per-step arrays
    del a
print(rss_kb() - base)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc/procfs behaviour")
def test_freed_large_arrays_leave_resident_memory_only_without_the_pin():
    def growth(mode):
        out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
        return int(out.stdout.strip())

    assert growth("pin") < 4000
    assert growth("adaptive") > 12000  # glibc's default: the freed 16 MB stays resident


HUGEPAGE_PROBE = """
from numpy._core import multiarray
from pygadget2.main import prepare_process
multiarray._set_madvise_hugepage(True)  # on, whatever numpy started with
prepare_process()
print(multiarray._set_madvise_hugepage(False))  # the previous value: off after prepare_process
"""


def test_prepare_process_turns_numpy_hugepage_advice_off():
    pytest.importorskip("numpy._core.multiarray")
    out = subprocess.run([sys.executable, "-c", HUGEPAGE_PROBE], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
