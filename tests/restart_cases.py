"""Helpers of the restart tests: the galaxy_fmt1 reference case (60000 particles, 9 steps, the
GADGET-2 outputs next to it) copied, with tags of its parameter file changed, and run with
pygadget2, optionally through restart_driver.py (a stop or a kill at a chosen point)."""

import os
import re
from pathlib import Path

from reference_runs import REFERENCE_RUNS, copy_case, run_in

CASE = "galaxy_fmt1"
REFERENCE = REFERENCE_RUNS / CASE / "output"
DRIVER = Path(__file__).with_name("restart_driver.py")
SNAPSHOTS = ["snapshot_%03d" % k for k in range(4)]
OUTPUTS = SNAPSHOTS + ["energy.txt", "info.txt"]


def set_tags(workdir: Path, **tags) -> None:
    """Give tags of the case's parameter file new values."""
    path = next(workdir.glob("*.param"))
    text = path.read_text()
    for tag, value in tags.items():
        text, count = re.subn(r"(?m)^%s\s+.*$" % tag, "%s %s" % (tag, value), text)
        assert count == 1, tag
    path.write_text(text)


def galaxy(tmp_path: Path, name: str = "case", case: str = CASE, **tags) -> Path:
    """A copy of the case under tmp_path/name with `tags` set."""
    return copy_case(case, tmp_path / name, lambda workdir: set_tags(workdir, **tags))


def start(workdir: Path, flag=None, ranks=1, stop_after=None, kill=None, timeout=900):
    """Run the case in `workdir` (RestartFlag `flag`), through the driver for a stop/kill."""
    case = workdir.name
    options = []
    if stop_after is not None:
        options += ["--stop-after-step", str(stop_after)]
    if kill is not None:
        options += ["--kill", kill]
    script = [str(DRIVER)] + options + ["--"] if options else None
    args = [case + ".param"] + ([str(flag)] if flag is not None else [])
    return run_in(case, workdir, args, ranks=ranks, script=script, timeout=timeout,
                  extra_env={"NUMBA_NUM_THREADS": "1"})


def ok(result):
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result


def differing(outputs: Path, reference: Path, names=OUTPUTS) -> list:
    """The names whose bytes differ between the two directories (or that are missing)."""
    return [name for name in names
            if not (outputs / name).exists() or (outputs / name).read_bytes() != (reference / name).read_bytes()]


def final_name_files(outputs: Path) -> dict:
    """{name: bytes} of the files under their final names (no hidden temporary files)."""
    return {p.name: p.read_bytes() for p in sorted(outputs.iterdir()) if not p.name.startswith(".")}


def assert_no_torn_file(outputs: Path) -> None:
    """Every restart file under a final name passes its checks, every snapshot has the size of
    GADGET-2's."""
    from pygadget2 import restartfile

    size = os.path.getsize(REFERENCE / "snapshot_000")
    for path in outputs.iterdir():
        if path.name.startswith("restart."):
            restartfile.read_summary(path, verify=True)
        elif path.name.startswith("snapshot_"):
            assert path.stat().st_size == size, path
