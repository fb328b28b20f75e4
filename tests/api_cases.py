"""Small runs for the API and external-potential tests (pygadget2/simulation.py, external.py):
case directories with ICs, a parameter file and an options file, and runners for the command
line and for Python scripts using the API (each in its own process: one option set per
process)."""

import os
import shutil
import subprocess
import sys

import numpy as np

from conftest import REPO_ROOT

MPIEXEC = os.path.join(os.path.dirname(sys.executable), "mpiexec")
LOG_FILES = ("energy.txt", "info.txt")


def environment():
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    env.setdefault("PYGADGET2_CACHE_DIR", os.path.join(REPO_ROOT, ".pygadget2-cache"))
    return env


def collision_case(directory, outputs=("out",), n=100, time_max=0.03, snapshot_every=0.01):
    """The bundled example (two Plummer spheres) with `n` particles per sphere, shortened; one
    parameter file `<out>.param` per output directory."""
    directory = str(directory)
    sys.path.insert(0, os.path.join(REPO_ROOT, "tools"))
    try:
        import make_example_ics
    finally:
        sys.path.pop(0)
    arrays = make_example_ics.collision_ics(n_per_sphere=n)
    os.makedirs(os.path.join(directory, "ICs"), exist_ok=True)
    make_example_ics.write_format1_ics(os.path.join(directory, "ICs", "collision.dat"), *arrays)
    text = open(os.path.join(REPO_ROOT, "parameterfiles", "collision.param")).read()
    text = _set_tag(text, "TimeMax", time_max)
    text = _set_tag(text, "TimeBetSnapshot", snapshot_every)
    for out in outputs:
        os.makedirs(os.path.join(directory, out), exist_ok=True)
        with open(os.path.join(directory, out + ".param"), "w") as fh:
            fh.write(_set_tag(text, "OutputDir", out + "/"))
    shutil.copy(os.path.join(REPO_ROOT, "Makefile.options"), directory)
    return directory


def _set_tag(text, tag, value):
    lines = [("%-22s %s" % (tag, value)) if line.split()[:1] == [tag] else line
             for line in text.splitlines()]
    return "\n".join(lines) + "\n"


# The timeouts catch a hang, not slowness: a run whose option set is new compiles its kernels
# cold, which took over 300 s on a busy 2-core machine (test_external's orbit case).
RUN_TIMEOUT = 1200


def run_cli(directory, args, ranks=None, timeout=RUN_TIMEOUT):
    """Run `python -m pygadget2 ARGS` in `directory` (under mpiexec with `ranks`); must succeed."""
    return _run([sys.executable, "-m", "pygadget2"] + list(args), directory, ranks, timeout)


def run_script(directory, source, ranks=None, timeout=RUN_TIMEOUT):
    """Run the Python `source` in `directory` (under mpiexec with `ranks`); must succeed."""
    path = os.path.join(str(directory), "script.py")
    with open(path, "w") as fh:
        fh.write(source)
    return _run([sys.executable, path], directory, ranks, timeout)


def _run(command, directory, ranks, timeout):
    if ranks:
        command = [MPIEXEC, "-n", str(ranks)] + command
    result = subprocess.run(command, cwd=directory, capture_output=True, text=True,
                            env=environment(), timeout=timeout)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return result


def output_files(directory, out):
    """{name: bytes} of the snapshots and the logs energy.txt/info.txt of one output dir."""
    path = os.path.join(str(directory), out)
    names = sorted(n for n in os.listdir(path) if n.startswith("snapshot_") or n in LOG_FILES)
    return {name: open(os.path.join(path, name), "rb").read() for name in names}


def energy_columns(path):
    """energy.txt as a float array (one row per line)."""
    return np.loadtxt(path, ndmin=2)
