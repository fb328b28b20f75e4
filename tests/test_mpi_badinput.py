"""Bad input and failures at several ranks (issue #8): a clear message from rank 0, the same
exit status from the whole job, nothing hanging and no file in OutputDir half-written."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MPIEXEC = Path(sys.executable).parent / "mpiexec"

pytestmark = pytest.mark.mpi


def example(tmp_path, n_per_sphere, **override):
    """The bundled two-sphere example with `n_per_sphere` particles per sphere, in tmp_path."""
    subprocess.run([sys.executable, str(REPO / "tools" / "make_example_ics.py"), "ICs/c.dat", "--n",
                    str(n_per_sphere), "--output-dir", "out"], cwd=tmp_path, check=True, capture_output=True)
    text = (REPO / "parameterfiles" / "collision.param").read_text()
    values = dict(InitCondFile="ICs/c.dat", OutputDir="out/", OutputListFilename="none", TimeMax="0.02")
    values.update(override)
    for tag, value in values.items():
        text = re.sub(r"(?m)^%s\s+\S+" % tag, "%s %s" % (tag, value), text)
    (tmp_path / "c.param").write_text(text)
    return "c.param"


def launch(tmp_path, ranks, args, timeout=300):
    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONPATH=str(REPO))
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    command = [str(MPIEXEC), "-n", str(ranks), sys.executable, "-m", "pygadget2", "--options",
               str(REPO / "Makefile.options")] + args
    return subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=timeout)


def test_fewer_particles_than_ranks(tmp_path):
    name = example(tmp_path, 2)  # 4 particles
    result = launch(tmp_path, 6, [name])
    assert result.returncode == 1
    assert result.stdout.count("fewer than the 6 MPI ranks") == 1  # rank 0's message, once
    assert os.listdir(tmp_path / "out") == []


def test_more_ranks_than_a_rank_can_hold_grows_instead_of_stopping(tmp_path):
    """6 particles on 4 ranks: PartAllocFactor and TreeAllocFactor give room for 1 particle and
    no tree node per rank, where GADGET-2 stops (errors 1313 and 11); pygadget2 grows them."""
    name = example(tmp_path, 3)
    result = launch(tmp_path, 4, [name])
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "MaxPart raised to 2" in result.stdout and "MaxNodes raised to" in result.stdout
    assert (tmp_path / "out" / "snapshot_001").exists()


def test_more_files_per_snapshot_than_ranks_is_refused_before_any_output(tmp_path):
    name = example(tmp_path, 50, NumFilesPerSnapshot="4")
    result = launch(tmp_path, 2, [name])
    assert result.returncode == 0  # GADGET-2's endrun(0)
    assert "Number of processors must be larger or equal than All.NumFilesPerSnapshot." in result.stdout
    assert os.listdir(tmp_path / "out") == []


def test_a_rank_killed_mid_run_ends_the_job_and_leaves_no_torn_file(tmp_path):
    """SIGKILL of one rank while the job runs: mpiexec ends the other rank, exits non-zero, and
    no snapshot under its final name is incomplete (snapshots are written under a temporary
    name and renamed)."""
    from pygadget2 import snapformat

    name = example(tmp_path, 2000, TimeMax="0.25", TimeBetSnapshot="0.002")
    env = dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONPATH=str(REPO))
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    command = [str(MPIEXEC), "-n", "2", sys.executable, "-m", "pygadget2", "--options",
               str(REPO / "Makefile.options"), name]
    proc = subprocess.Popen(command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 120
    while not list((tmp_path / "out").glob("snapshot_002")) and time.time() < deadline:
        time.sleep(0.2)
    ranks = _descendants_running(proc.pid, "-m pygadget2")
    assert len(ranks) == 2, ranks
    os.kill(int(ranks[-1]), signal.SIGKILL)
    proc.communicate(timeout=120)
    assert proc.returncode != 0
    for snapshot in (tmp_path / "out").glob("snapshot_*"):
        snap = snapformat.read_snapshot(str(snapshot))  # complete and readable
        assert sum(int(n) for n in snap.npart) == 4000


def _descendants_running(pid, marker):
    """PIDs below `pid` (children, grandchildren, ...) whose command line contains `marker`."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        children = subprocess.run(["pgrep", "-P", str(parent)], capture_output=True, text=True).stdout.split()
        for child in map(int, children):
            todo.append(child)
            try:
                cmdline = Path("/proc/%d/cmdline" % child).read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            if marker in cmdline:
                found.append(child)
    return found
