"""Several MPI ranks (issue #8): pygadget2 under `mpiexec -n N` against GADGET-2's np-2
reference runs and against itself at other rank and thread counts.

Runs go through the mpich `mpiexec` installed next to the interpreter (tests/reference_runs.py),
with one numba thread per rank unless a test says otherwise.  The full 513-step galaxy_np2
comparison is marked `slow`.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from reference_runs import REFERENCE_RUNS, assert_same_outputs, run_case

MPIEXEC = Path(sys.executable).parent / "mpiexec"

pytestmark = [pytest.mark.mpi, pytest.mark.usefixtures("reference_runs_present")]

SHORT = "0.015625"  # 2^-6: nine steps of the galaxy
DECOMPOSITION_AND_TREE_LINES = ("Begin Step", "domain decomposition", "NTopleaves=", "work-load balance=",
                                "exchange of ", "begin Peano-Hilbert", "Peano-Hilbert done", "Tree construction",
                                "Begin tree force", "tree is done", "Start force computation",
                                "force computation done")


def short_galaxy_np2(workdir):
    """galaxy_np2's parameters to TimeMax 2^-6 (its first nine steps; snapshots at the start
    and the end)."""
    param = workdir / "galaxy_np2.param"
    param.write_text(re.sub(r"(?m)^TimeMax\s+\S+", "TimeMax " + SHORT, param.read_text()))


@pytest.fixture(scope="module")
def short_np2(tmp_path_factory):
    return run_case("galaxy_np2", tmp_path_factory.mktemp("np2"), prepare=short_galaxy_np2, ranks=2)


def reference_blocks(path, keep):
    """The stdout of a case split into lines, keeping those that `keep` accepts."""
    return [line for line in Path(path).read_text().splitlines() if keep(line)]


def test_first_snapshot_after_the_exchange_is_gadgets_np2_file(short_np2):
    """snapshot_000 is written after the first decomposition and particle exchange: GADGET-2's
    np-2 file byte for byte (same decomposition, same exchange order, same Peano-Hilbert order)."""
    run = short_np2
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert_same_outputs(run.output, run.reference / "output", ["snapshot_000"])


def test_info_and_tree_numbers_equal_gadgets_np2_run(short_np2):
    run = short_np2
    ours = (run.output / "info.txt").read_text()
    ref = (run.reference / "output" / "info.txt").read_text()
    assert len(ours) > 100 and ref.startswith(ours)
    keep = lambda line: line.startswith(("Nf=", "max. nodes", "particle-load"))  # noqa: E731
    ours = reference_blocks(run.output / "timings.txt", keep)
    ref = reference_blocks(run.reference / "output" / "timings.txt", keep)
    assert len(ours) > 20 and ours == ref[:len(ours)]


def test_decomposition_and_tree_lines_as_gadget_prints_them(short_np2):
    """The stdout of the decomposition (NTopleaves, work-load/memory balance, exchange of ...)
    and of the tree, as GADGET-2 prints it at 2 ranks, for every step of the short run."""
    run = short_np2
    keep = lambda line: line.startswith(DECOMPOSITION_AND_TREE_LINES)  # noqa: E731
    ours = [line for line in run.gadget_lines() if keep(line)]
    ref = reference_blocks(run.reference / "stdout.txt", keep)
    assert len(ours) > 100 and ours == ref[:len(ours)]
    assert sum(line.startswith("exchange of ") for line in ours) >= 3


def test_thread_count_does_not_change_the_bits(short_np2, tmp_path):
    other = run_case("galaxy_np2", tmp_path, prepare=short_galaxy_np2, ranks=2,
                     extra_env={"NUMBA_NUM_THREADS": "2"})
    assert other.returncode == 0, other.stdout[-2000:]
    names = sorted(p.name for p in short_np2.output.glob("snapshot_*")) + ["energy.txt", "info.txt"]
    assert_same_outputs(other.output, short_np2.output, names)


def test_four_ranks_stay_within_gadgets_own_rank_spread(short_np2, tmp_path):
    """4 ranks (oversubscribed on 2 cores) against 2 ranks: positions at the last output within
    GADGET-2's own np-1 vs np-2 spread at t = 0.25 (max 1.9e-3), and the same particles."""
    from pygadget2.tools.compare import compare_snapshots

    four = run_case("galaxy_np2", tmp_path, prepare=short_galaxy_np2, ranks=4)
    assert four.returncode == 0, four.stdout[-2000:] + four.stderr[-2000:]
    last = sorted(p.name for p in short_np2.output.glob("snapshot_*"))[-1]
    assert last != "snapshot_000"
    rep = compare_snapshots(four.output / last, short_np2.output / last)
    pos = rep.field("POS")
    assert pos is not None and pos.max_abs <= 1.9e-3, rep.format()
    assert "Running on 4 processors." in four.stdout


@pytest.mark.parametrize("parallel", [1, 2])
def test_two_files_per_snapshot_at_two_ranks(tmp_path, parallel):
    """NumFilesPerSnapshot 2 at 2 ranks: each rank writes its particles to its own file (in
    NumFilesWrittenInParallel groups); the two files hold exactly the particles of GADGET-2's
    single np-2 file, rank 0's first, with per-file counts and the totals in the header."""
    from pygadget2 import snapformat

    def two_files(workdir):
        short_galaxy_np2(workdir)
        param = workdir / "galaxy_np2.param"
        text = re.sub(r"(?m)^NumFilesPerSnapshot\s+\S+", "NumFilesPerSnapshot 2", param.read_text())
        text = re.sub(r"(?m)^NumFilesWrittenInParallel\s+\S+", "NumFilesWrittenInParallel %d" % parallel, text)
        param.write_text(text)

    run = run_case("galaxy_np2", tmp_path, prepare=two_files, ranks=2)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    single = snapformat.read_snapshot(str(run.reference / "output" / "snapshot_000"))
    both = snapformat.read_snapshot(str(run.output / "snapshot_000.0"))  # the set, in file order
    assert [os.path.basename(p) for p in both.paths] == ["snapshot_000.0", "snapshot_000.1"]
    for t in (1, 2):
        assert all(counts[t] > 0 for counts in both.file_npart)
        assert sum(int(counts[t]) for counts in both.file_npart) == int(single.npart[t])
        for block in ("POS", "VEL", "ID"):
            assert both.get(block, t).tobytes() == single.get(block, t).tobytes(), (t, block)
    for raw in both.file_headers:
        header = snapformat.parse_header(raw)
        assert list(header["npartTotal"]) == list(single.header["npartTotal"])
        assert int(header["num_files"]) == 2


@pytest.mark.parametrize("fmt", [2, 3])
def test_formats_2_and_3_at_two_ranks_hold_gadgets_np2_file(tmp_path, fmt):
    """SnapFormat 2 and 3 at 2 ranks: the master writes its own values and rank 1's, received
    type by type while it writes (io.BlockStream); every block of every type equals GADGET-2's
    np-2 format-1 file."""
    from pygadget2 import snapformat

    def in_format(workdir):
        short_galaxy_np2(workdir)
        param = workdir / "galaxy_np2.param"
        param.write_text(re.sub(r"(?m)^SnapFormat\s+\S+", "SnapFormat %d" % fmt, param.read_text()))
        if fmt == 3:
            with open(workdir / "Makefile.options", "a") as options:
                options.write("OPT += -DHAVE_HDF5\n")

    run = run_case("galaxy_np2", tmp_path, prepare=in_format, ranks=2)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    theirs = snapformat.read_snapshot(str(run.reference / "output" / "snapshot_000"))
    ours = snapformat.read_snapshot(str(run.output / ("snapshot_000" + (".hdf5" if fmt == 3 else ""))))
    assert list(ours.npart) == list(theirs.npart)
    for t in (1, 2):
        for block in ("POS", "VEL", "ID"):
            assert ours.get(block, t).tobytes() == theirs.get(block, t).tobytes(), (fmt, t, block)


def test_endrun_on_every_rank_ends_the_job_with_gadgets_code(tmp_path):
    """galaxy_error818 at 2 ranks: endrun(818) after step 0, exit status 50 from mpiexec,
    GADGET-2's message from rank 0, nothing left hanging."""
    run = run_case("galaxy_error818", tmp_path, ranks=2, timeout=600)
    assert run.returncode == 818 & 255, run.stdout[-2000:] + run.stderr[-2000:]
    assert "endrun called with an error level of 818" in run.stdout
    assert "A timestep of size zero was assigned on the integer timeline!" in run.stdout


def test_a_bad_ic_file_on_one_rank_ends_the_job(tmp_path):
    """Two IC files read by two ranks, the second one truncated: the rank that reads it stops
    with GADGET-2's message and the whole job ends with its status (no hang)."""
    from pygadget2.tools.convert import main as convert_main

    ics = tmp_path / "ics"
    ics.mkdir()
    assert convert_main([str(REFERENCE_RUNS.parent / "ICs" / "galaxy_littleendian.dat"), str(ics / "galaxy"),
                         "--format", "1", "--nfiles", "2"]) == 0
    second = ics / "galaxy.1"
    second.write_bytes(second.read_bytes()[:-5000])

    def use_split_ics(workdir):
        short_galaxy_np2(workdir)
        param = workdir / "galaxy_np2.param"
        param.write_text(re.sub(r"(?m)^InitCondFile\s+\S+", "InitCondFile %s" % (ics / "galaxy"), param.read_text()))

    run = run_case("galaxy_np2", tmp_path, prepare=use_split_ics, ranks=2, timeout=300)
    assert run.returncode != 0
    assert "galaxy.1" in run.stdout + run.stderr
    assert not list(run.output.glob("snapshot_*")) and not (run.output / "info.txt").exists()


@pytest.mark.slow
def test_galaxy_np2_full_run_is_byte_identical_to_gadget(tmp_path):
    """t = 0 -> 1 (513 steps) at 2 ranks: info.txt, energy.txt and all six snapshots equal
    GADGET-2's np-2 run byte for byte, and its stdout line for line."""
    run = run_case("galaxy_np2", tmp_path, ranks=2, timeout=3000)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert_same_outputs(run.output, run.reference / "output",
                        ["info.txt", "energy.txt"] + ["snapshot_%03d" % k for k in range(6)])
    assert run.gadget_lines() == (run.reference / "stdout.txt").read_text().splitlines()


def test_a_small_communication_buffer_splits_the_exports_into_bunches(short_np2, tmp_path):
    """BufferSize 1 (MB): the 30000 exports of a rank at step 0 no longer fit into one bunch,
    so GADGET-2 needs two rounds (`iter= 2` in timings.txt, as it prints it) — and the bits do
    not change."""
    def small_buffer(workdir):
        short_galaxy_np2(workdir)
        param = workdir / "galaxy_np2.param"
        param.write_text(re.sub(r"(?m)^BufferSize\s+\S+", "BufferSize 1", param.read_text()))

    run = run_case("galaxy_np2", tmp_path, prepare=small_buffer, ranks=2)
    assert run.returncode == 0, run.stdout[-2000:]
    iters = [line.split("iter=")[1].strip() for line in (run.output / "timings.txt").read_text().splitlines()
             if "iter=" in line]
    assert iters[:4] == ["2", "2", "1", "1"]
    assert_same_outputs(run.output, short_np2.output, ["snapshot_000", "snapshot_001", "energy.txt", "info.txt"])


def test_bunches_follow_gadgets_export_loop():
    """comm.bunch_bounds against GADGET-2's loop written out: targets are taken while fewer than
    BunchSizeForce - NTask exports have been collected."""
    from pygadget2.comm import bunch_bounds

    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(0, 60))
        flags = rng.integers(0, 3, n) * (rng.random(n) < rng.random())  # exports per target, runs of none
        targets = np.repeat(np.arange(n), flags)
        bunch_size, ntask = int(rng.integers(3, 12)), 2
        expected, i, exported = [], 0, 0
        while i < n:
            start, nexport = i, 0
            while i < n and nexport < bunch_size - ntask:
                nexport += int(flags[i])
                i += 1
            expected.append((start, i, exported, exported + nexport))
            exported += nexport
        assert bunch_bounds(targets, n, bunch_size, ntask) == expected


GADGET2_BINARY = os.environ.get("GADGET2_BINARY")  # a GADGET-2.0.7 built with the galaxy options


@pytest.mark.skipif(not GADGET2_BINARY, reason="needs $GADGET2_BINARY (a GADGET-2.0.7 built with the galaxy "
                                              "options) to compare with at rank counts that have no reference run")
@pytest.mark.parametrize("ranks,files,parallel", [(4, 1, 1), (2, 2, 1), (2, 2, 2)])
def test_byte_identical_to_a_gadget2_run_side_by_side(tmp_path, ranks, files, parallel):
    """At 4 ranks, and with two files per snapshot at 2 ranks, there is no GADGET-2 reference
    run: with a GADGET-2 binary at hand both codes run the same short galaxy case here, and
    the snapshots, energy.txt and info.txt must be equal byte for byte."""
    def setup(workdir):
        short_galaxy_np2(workdir)
        param = workdir / "galaxy_np2.param"
        text = re.sub(r"(?m)^NumFilesPerSnapshot\s+\S+", "NumFilesPerSnapshot %d" % files, param.read_text())
        text = re.sub(r"(?m)^NumFilesWrittenInParallel\s+\S+", "NumFilesWrittenInParallel %d" % parallel, text)
        param.write_text(text)

    ours = run_case("galaxy_np2", tmp_path / "ours", prepare=setup, ranks=ranks)
    assert ours.returncode == 0, ours.stdout[-2000:]
    theirs = ours.workdir.parent / "gadget2"  # the same depth: ../../ICs/ resolves
    shutil.copytree(ours.workdir, theirs, ignore=shutil.ignore_patterns("output"))
    (theirs / "output").mkdir()
    mpirun = os.environ.get("GADGET2_MPIRUN", "mpirun")
    extra = ["--allow-run-as-root", "--oversubscribe"] if "mpich" not in mpirun else []
    subprocess.run([mpirun] + extra + ["-np", str(ranks), GADGET2_BINARY, "galaxy_np2.param"], cwd=theirs,
                   capture_output=True, check=True, timeout=600)
    names = sorted(p.name for p in (theirs / "output").glob("snapshot_*")) + ["energy.txt", "info.txt"]
    assert len(names) >= 4
    assert_same_outputs(ours.output, theirs / "output", names)
