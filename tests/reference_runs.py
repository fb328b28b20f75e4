"""Run pygadget2 on a GADGET-2 reference case, in a copy of the case directory.

`../shared/reference/runs/<case>/` holds the case's `.param` (relative paths: ICs at
`../../ICs/`, outputs in `output/`), its `Makefile.options` and `outputs.txt`.  The copy is laid
out the same way under a temporary directory (`ICs/` is a symlink to the reference ICs), so the
unchanged param file works, and pygadget2 is started exactly as a user would:
`python -m pygadget2 --options Makefile.options <case>.param`.
"""

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REFERENCE_RUNS = SHARED / "reference" / "runs"
REFERENCE_ICS = SHARED / "reference" / "ICs"
MPIEXEC = str(Path(sys.executable).parent / "mpiexec")


@dataclass
class CaseRun:
    case: str
    workdir: Path
    returncode: int
    stdout: str
    stderr: str

    @property
    def output(self) -> Path:
        return self.workdir / "output"

    @property
    def reference(self) -> Path:
        return REFERENCE_RUNS / self.case

    def gadget_lines(self):
        """stdout without pygadget2's own `pygadget2:` lines."""
        return [line for line in self.stdout.splitlines() if not line.startswith("pygadget2:")]


def run_case(case: str, tmp_root: Path, extra_env=None, timeout=1200, prepare=None, ranks=1) -> CaseRun:
    """Copy the case's inputs to tmp_root/runs/<case>/ and run pygadget2 there (`prepare(workdir)`,
    if given, is called just before the start); `ranks` > 1 runs it under the mpich `mpiexec`
    next to the interpreter, with one numba thread per rank."""
    workdir = copy_case(case, tmp_root, prepare)
    return run_in(case, workdir, [case + ".param"], extra_env=extra_env, timeout=timeout, ranks=ranks)


def copy_case(case: str, tmp_root: Path, prepare=None) -> Path:
    """The case's inputs in tmp_root/runs/<case>/ (ICs linked), `prepare(workdir)` applied."""
    source = REFERENCE_RUNS / case
    if not source.is_dir():
        from conftest import missing_reference

        missing_reference("GADGET-2 reference case %s" % source)
    workdir = tmp_root / "runs" / case
    workdir.mkdir(parents=True)
    (workdir / "output").mkdir()
    ics = tmp_root / "ICs"
    if not ics.exists():
        ics.symlink_to(REFERENCE_ICS)
    for name in (case + ".param", "Makefile.options", "outputs.txt"):
        if (source / name).exists():
            shutil.copy(source / name, workdir / name)
    if prepare is not None:
        prepare(workdir)
    return workdir


def run_in(case: str, workdir: Path, args, extra_env=None, timeout=1200, ranks=1, script=None) -> CaseRun:
    """`python -m pygadget2 --options Makefile.options ARGS` in `workdir` (or `script` ... ARGS
    with `script` a list of the interpreter's arguments before them)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))
    if extra_env:
        env.update(extra_env)
    head = ["-m", "pygadget2"] if script is None else list(script)
    command = [sys.executable] + head + ["--options", "Makefile.options"] + [str(a) for a in args]
    if ranks > 1:
        command = [MPIEXEC, "-n", str(ranks)] + command
        env.setdefault("NUMBA_NUM_THREADS", "1")
    proc = subprocess.run(command, cwd=workdir, env=env, capture_output=True, text=True, timeout=timeout)
    return CaseRun(case, workdir, proc.returncode, proc.stdout, proc.stderr)


def assert_same_bytes(ours: Path, theirs: Path) -> None:
    """`ours` equals `theirs` byte for byte; a difference is reported by its first offset
    (pytest's own report of two unequal megabyte strings took over 20 minutes)."""
    a, b = Path(ours).read_bytes(), Path(theirs).read_bytes()
    if a == b:
        return
    n = min(len(a), len(b))
    unequal = np.flatnonzero(np.frombuffer(a, np.uint8, n) != np.frombuffer(b, np.uint8, n))
    first = int(unequal[0]) if unequal.size else n
    pytest.fail("%s differs from %s from byte %d on (sizes %d and %d)" % (ours, theirs, first, len(a), len(b)),
                pytrace=False)


def assert_same_outputs(ours: Path, theirs: Path, names) -> None:
    """Each named file of directory `ours` equals the one in `theirs` byte for byte."""
    for name in names:
        assert_same_bytes(Path(ours) / name, Path(theirs) / name)
