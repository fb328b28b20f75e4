"""system.py: the pinned glibc mmap threshold gives freed large arrays back to the system;
numpy's huge-page advice is off in a pygadget2 process; the OpenMP wait policy; the command
line spares numba's BLAS probe (the import of scipy.linalg)."""

import os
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


def test_a_users_own_glibc_mmap_threshold_is_left_alone():
    from pygadget2.system import pin_malloc_mmap_threshold

    assert not pin_malloc_mmap_threshold(environ={"MALLOC_MMAP_THRESHOLD_": "4194304"})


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


def test_worker_threads_spin_only_when_the_cores_are_free():
    from pygadget2.system import SPIN_COUNT, omp_wait_settings

    spin = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": str(SPIN_COUNT)}
    passive = {"OMP_WAIT_POLICY": "PASSIVE"}
    idle, one_busy = (lambda: 0.0), (lambda: 1.0)
    assert omp_wait_settings({}, cpus=2, other_runnable=idle, threads=2, local_ranks=1) == spin
    assert omp_wait_settings({}, cpus=2, other_runnable=one_busy, threads=2, local_ranks=1) == passive
    assert omp_wait_settings({}, cpus=2, other_runnable=idle, threads=1, local_ranks=2) == passive  # no workers
    assert omp_wait_settings({}, cpus=4, other_runnable=idle, threads=2, local_ranks=2) == spin
    assert omp_wait_settings({}, cpus=4, other_runnable=idle, threads=2, local_ranks=3) == passive  # oversubscribed

    def unread():
        raise AssertionError("the machine was read although spinning was out of the question")

    assert omp_wait_settings({}, cpus=8, other_runnable=unread, threads=1, local_ranks=1) == passive
    for user in ({"OMP_WAIT_POLICY": "ACTIVE"}, {"GOMP_SPINCOUNT": "0"}):  # the user's choice stands
        assert omp_wait_settings(user, cpus=8, other_runnable=unread, threads=2, local_ranks=1) == {}


def test_ranks_on_one_machine_share_its_cores_between_their_threads():
    from pygadget2.system import thread_settings

    assert thread_settings({}, cpus=2, local_ranks=2) == {"NUMBA_NUM_THREADS": "1"}
    assert thread_settings({}, cpus=16, local_ranks=4) == {"NUMBA_NUM_THREADS": "4"}
    assert thread_settings({}, cpus=2, local_ranks=3) == {"NUMBA_NUM_THREADS": "1"}  # at least one
    assert thread_settings({}, cpus=8, local_ranks=1) == {}  # numba's default: every processor
    assert thread_settings({"NUMBA_NUM_THREADS": "2"}, cpus=2, local_ranks=2) == {}  # the user's choice


def test_local_rank_count_from_the_launchers_environment():
    from pygadget2.system import local_rank_count

    assert local_rank_count({}) == 1
    assert local_rank_count({"MPI_LOCALNRANKS": "2"}) == 2  # mpich's hydra
    assert local_rank_count({"OMPI_COMM_WORLD_LOCAL_SIZE": "4"}) == 4  # Open MPI
    assert local_rank_count({"SLURM_NTASKS_PER_NODE": "3(x2)"}) == 3
    assert local_rank_count({"MPI_LOCALNRANKS": "x", "SLURM_NTASKS_PER_NODE": "2,1"}) == 2


def test_prepare_process_sets_the_wait_policy_and_keeps_the_users():
    """prepare_process (the first thing main does, before any kernel starts numba's threads)
    sets PASSIVE at least, and keeps an explicit user setting."""
    probe = ("import os, sys\nfrom pygadget2.main import prepare_process\nprepare_process()\n"
             "import numba\nprint(os.environ['OMP_WAIT_POLICY'], os.environ.get('GOMP_SPINCOUNT', '-'))\n")
    plain = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                           env={k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")})
    from pygadget2.system import SPIN_COUNT

    policy, spin = plain.stdout.split()
    assert policy == "PASSIVE" and spin in ("-", str(SPIN_COUNT))
    user = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                          env=dict(os.environ, OMP_WAIT_POLICY="ACTIVE"))
    assert user.stdout.split()[0] == "ACTIVE"


def test_prepare_process_gives_each_local_rank_its_share_of_the_cores():
    """Two ranks on the machine (as mpich's mpiexec says): numba runs cpus // 2 threads (at
    least one) in each; an explicit NUMBA_NUM_THREADS stands."""
    probe = ("from pygadget2.main import prepare_process\nprepare_process()\n"
             "import numba\nprint(numba.get_num_threads())\n")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    shared = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                            env=dict(env, MPI_LOCALNRANKS="2"))
    assert int(shared.stdout) == max(1, len(os.sched_getaffinity(0)) // 2)
    cpus = len(os.sched_getaffinity(0))
    if cpus < 2:
        return  # the user's choice could not differ from the share
    user = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True,
                          env=dict(env, MPI_LOCALNRANKS="2", NUMBA_NUM_THREADS=str(cpus)))
    assert int(user.stdout) == cpus  # not cpus // 2


BLAS_PROBE = """
import sys
import numba
import numpy as np
from pygadget2.main import main
from pygadget2.system import skip_numba_blas_probe
main(['--options', 'no-such-options-file', 'no-such.param'])  # refused, after the process set-up
import numba.np.arraymath as arraymath
print(arraymath._HAVE_BLAS, 'scipy.linalg' in sys.modules, skip_numba_blas_probe())

@numba.njit
def total(a):
    return a.sum()

print(total(np.arange(4.0)))
import scipy.linalg  # the block is lifted: a later import works
print(scipy.linalg.norm(np.ones(4)))
"""


def test_command_line_skips_numbas_blas_probe_and_leaves_scipy_importable():
    out = subprocess.run([sys.executable, "-c", BLAS_PROBE], capture_output=True, text=True, check=True,
                         cwd=os.path.dirname(os.path.abspath(__file__)))
    last = out.stdout.strip().splitlines()[-3:]
    assert last == ["False False False", "6.0", "2.0"]
