"""The command line (pygadget2/main.py, begrun.py), the root Makefile's ./Gadget2 launcher, the
README commands and .ci/run (spec parameters.md §1-§2, logs.md §7.1)."""

import os
import re
import shutil
import subprocess
import sys

import pytest

from conftest import REPO_ROOT, SHARED
from pygadget2 import warmup
from pygadget2.parameters import TAGS

GALAXY = os.path.join(SHARED, "reference", "runs", "galaxy_np1")
MPIEXEC = os.path.join(os.path.dirname(sys.executable), "mpiexec")


def pygadget2(args, cwd, mpi=None, timeout=120):
    command = [sys.executable, "-m", "pygadget2"] + list(args)
    if mpi:
        command = [MPIEXEC, "-n", str(mpi)] + command
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def gadget_lines(stdout):
    return "".join(line for line in stdout.splitlines(True) if not line.startswith("pygadget2: "))


def _param_file(tmp_path, drop=(), extra="", **override):
    values = {tag: ("x" if kind == "S" else "1") for tag, kind in TAGS}
    values.update(OutputDir="out", PeriodicBoundariesOn="0", OutputListOn="0",
                  TypeOfTimestepCriterion="0", NumFilesWrittenInParallel="1",
                  RestartFile="restart", EnergyFile="energy.txt", InfoFile="info.txt",
                  CpuFile="cpu.txt", TimingsFile="timings.txt", BufferSize="5",
                  UnitLength_in_cm="1", UnitMass_in_g="1", UnitVelocity_in_cm_per_s="1")
    values.update(override)
    (tmp_path / "out").mkdir(exist_ok=True)
    text = "".join("%s %s\n" % (t, values[t]) for t, _ in TAGS if t not in drop) + extra
    (tmp_path / "run.param").write_text(text)
    shutil.copy(os.path.join(REPO_ROOT, "Makefile.options"), tmp_path / "Makefile.options")
    return "run.param"


NOTE = ("Note: This is a massively parallel code, but you are running with 1 processor only.\n"
        "Compared to an equivalent serial code, there is some unnecessary overhead.\n")


def test_no_arguments(tmp_path):
    result = pygadget2([], tmp_path)
    assert result.returncode == 0
    assert result.stdout == NOTE + "Parameters are missing.\nCall with <ParameterFile> [<RestartFlag>]\n"


def test_parameter_file_not_found(tmp_path, config_cache):
    shutil.copy(os.path.join(REPO_ROOT, "Makefile.options"), tmp_path)
    result = pygadget2(["nosuch.param"], tmp_path)
    assert result.returncode == 0
    assert gadget_lines(result.stdout) == (NOTE + "\nThis is Gadget, version `2.0'.\n\n"
                                           "Running on 1 processors.\n\nParameter file nosuch.param not found.\n\n")
    assert "pygadget2:   -DUNEQUALSOFTENINGS\n" in result.stdout


@pytest.mark.parametrize("kwargs,message,where", [
    ({"drop": ("TimeMax",)}, "Error. I miss a value for tag 'TimeMax' in parameter file 'run.param'.\n",
     "run.param: 1 of the 65 required tags missing: TimeMax"),
    ({"extra": "TimeMax 2\n"}, "Error in file run.param:   Tag 'TimeMax' not allowed or multiple defined.\n",
     "run.param:66: tag 'TimeMax' given again (first on line 22)"),
    ({"extra": "Foo 2\n"}, "Error in file run.param:   Tag 'Foo' not allowed or multiple defined.\n",
     "run.param:66: unknown tag 'Foo'"),
    ({"extra": "# comment\n"}, "Error in file run.param:   Tag '#' not allowed or multiple defined.\n",
     "run.param:66: '#' is not a comment character"),
    ({"PeriodicBoundariesOn": "1"}, "Code was compiled with periodic boundary conditions switched off.\n"
     "You must set `PeriodicBoundariesOn=0', or recompile the code.\n",
     "run.param:17: PeriodicBoundariesOn 1"),
])
def test_bad_parameter_files(tmp_path, config_cache, kwargs, message, where):
    name = _param_file(tmp_path, **kwargs)
    result = pygadget2([name], tmp_path)
    assert result.returncode == 0  # GADGET-2 ends parameter errors with status 0
    assert gadget_lines(result.stdout).endswith("Running on 1 processors.\n" + message)
    assert where in result.stderr


def test_non_numeric_value_then_endrun_exit_status(tmp_path, config_cache):
    """atof("abc") is 0 without complaint in GADGET-2; the run goes on.  RestartFlag 7 behaves
    like 1: the missing restart file ends it with endrun(7870) -> status 190."""
    name = _param_file(tmp_path, TimeMax="abc")
    result = pygadget2([name, "7"], tmp_path)
    assert result.returncode == 7870 & 255
    assert "run.param:22: value 'abc' of TimeMax is not a plain number" in result.stderr
    assert gadget_lines(result.stdout).endswith(
        "Restart file 'out/restart.0' not found.\ntask 0: endrun called with an error level of 7870\n\n\n")
    # GADGET-2 opens (truncates) the logs before it looks for the restart file; pygadget2
    # writes nothing into OutputDir for a run that stops at start-up
    assert sorted(os.listdir(tmp_path / "out")) == []


def test_startup_output_matches_gadget2(tmp_path, shared_dir, config_cache):
    """Everything pygadget2 prints up to the restart-file read equals GADGET-2's stdout."""
    shutil.copy(os.path.join(GALAXY, "galaxy_np1.param"), tmp_path)
    (tmp_path / "output").mkdir()
    result = pygadget2(["--options", os.path.join(GALAXY, "Makefile.options"), "galaxy_np1.param", "1"],
                       tmp_path)
    assert result.returncode == 190
    ours = gadget_lines(result.stdout)
    ours = ours[:ours.index("Restart file 'output/restart.0' not found.")]
    reference = open(os.path.join(GALAXY, "stdout.txt")).read()
    assert len(ours) > 500 and reference.startswith(ours)
    assert (tmp_path / "galaxy_np1.param-usedvalues").read_bytes() == \
        open(os.path.join(GALAXY, "galaxy_np1.param-usedvalues"), "rb").read()
    assert not (tmp_path / "output" / "parameters-usedvalues").exists()  # the run failed at start-up


def test_a_failing_rerun_leaves_the_previous_outputs_alone(tmp_path, config_cache):
    """A rerun into an OutputDir with a bad IC, a refused option or a missing restart file stops
    before any file in OutputDir is opened for writing: the old logs, usedvalues and config
    record survive byte for byte."""
    name = _param_file(tmp_path, InitCondFile="ics.dat")
    out = tmp_path / "out"
    old = {"cpu.txt": "old cpu\n", "info.txt": "old info\n", "energy.txt": "old energy\n",
           "timings.txt": "old timings\n", "parameters-usedvalues": "old usedvalues\n",
           "pygadget2-config.txt": "old config\n", "snapshot_000": "old snapshot\n"}
    for file_name, text in old.items():
        (out / file_name).write_text(text)
    (tmp_path / "ics.dat").write_bytes(b"not a GADGET file" * 20)
    bad_ic = pygadget2([name], tmp_path)
    (tmp_path / "refused.options").write_text("OPT += -DPMGRID=16\nOPT += -DPERIODIC\n")
    refused = pygadget2(["--options", "refused.options", name], tmp_path)
    restart = pygadget2([name, "1"], tmp_path)
    assert "can't" in bad_ic.stdout.lower() or "not a gadget" in (bad_ic.stdout + bad_ic.stderr).lower()
    assert "You must set `PeriodicBoundariesOn=1'" in refused.stdout and refused.returncode == 0
    assert restart.returncode == 7870 & 255
    for file_name, text in old.items():
        assert (out / file_name).read_text() == text, file_name
    assert sorted(os.listdir(out)) == sorted(old)


def test_missing_and_bad_options_file(tmp_path, config_cache):
    name = _param_file(tmp_path)
    os.remove(tmp_path / "Makefile.options")
    result = pygadget2([name], tmp_path)
    assert result.returncode == 1 and "Makefile.options not found" in result.stderr
    (tmp_path / "opts").write_text("OPT += -DPEANOHILBERT\nOPT += -DPERIODC\n")
    result = pygadget2(["--options", "opts", name], tmp_path)
    assert result.returncode == 1
    assert "opts:2: unknown option -DPERIODC (not a GADGET-2.0.7 flag; did you mean PERIODIC?)" in result.stderr
    assert "This is Gadget" not in result.stdout


@pytest.mark.mpi
def test_mpiexec_abort_status(tmp_path, config_cache):
    """Under mpich's mpiexec, endrun(7870) on a rank (MPI_Abort) gives exit status 190."""
    if not os.path.exists(MPIEXEC):
        pytest.skip("no mpiexec next to %s" % sys.executable)
    name = _param_file(tmp_path)
    result = pygadget2([name, "1"], tmp_path, mpi=2)
    assert result.returncode == 190, result.stderr
    assert "Running on 2 processors." in result.stdout and "Note:" not in result.stdout
    assert "endrun called with an error level of 7870" in result.stdout


@pytest.mark.mpi
def test_mpiexec_parameter_error_exit_zero(tmp_path, config_cache):
    if not os.path.exists(MPIEXEC):
        pytest.skip("no mpiexec next to %s" % sys.executable)
    name = _param_file(tmp_path, NumFilesWrittenInParallel="3")
    result = pygadget2([name], tmp_path, mpi=2)
    assert result.returncode == 0
    assert gadget_lines(result.stdout).endswith(
        "NumFilesWrittenInParallel MUST be smaller than number of processors\n")
    assert result.stdout.count("This is Gadget") == 1  # only rank 0 prints


def _cache_listing(directory):
    """Every file under `directory` with its modification time and size."""
    listing = {}
    for root, _dirs, files in os.walk(directory):
        for name in files:
            stat = os.stat(os.path.join(root, name))
            listing[os.path.relpath(os.path.join(root, name), directory)] = (stat.st_mtime_ns, stat.st_size)
    return listing


def _bundled_example(tmp_path, time_max="0.02", criterion="1"):
    """The README's example (tools/make_example_ics.py + collision.param) with fewer particles
    and a short TimeMax, in tmp_path; returns the parameter file name."""
    (tmp_path / "parameterfiles").mkdir(exist_ok=True)
    text = open(os.path.join(REPO_ROOT, "parameterfiles", "collision.param")).read()
    for tag, value in (("TimeMax", time_max), ("TypeOfOpeningCriterion", criterion)):
        text = re.sub(r"(?m)^%s\s+\S+" % tag, "%s %s" % (tag, value), text)
    name = "parameterfiles/collision_%s.param" % criterion
    (tmp_path / name).write_text(text)
    subprocess.run([sys.executable, os.path.join(REPO_ROOT, "tools", "make_example_ics.py"),
                    "--n", "500"], cwd=tmp_path, check=True, capture_output=True)
    return name


@pytest.fixture
def made(made_example, monkeypatch):
    """The session's made_example, with its kernel cache (and make's compilation of the
    potential twins) in effect for the runs of the test."""
    monkeypatch.setenv("PYGADGET2_CACHE_DIR", str(made_example.cache))
    monkeypatch.setenv("PYGADGET2_POTENTIAL_TWINS", "1")
    return made_example


def test_make_compiles_and_writes_gadget2_launcher(made):
    """`make` compiles the kernels its options file uses: after it, runs of the bundled
    example (both opening criteria) compile nothing, and ./Gadget2 runs."""
    tmp_path, built = made.work, made.built
    name = _param_file(tmp_path)
    assert built.returncode == 0, built.stderr
    assert built.stdout.count("compiling kernels: ") == len(warmup.CASES), built.stdout
    launcher = tmp_path / "Gadget2"
    assert os.access(launcher, os.X_OK)
    kernels = made.cache / "kernels"
    warm = _cache_listing(kernels)
    assert sum(path.endswith(".nbi") for path in warm) > 30
    for criterion in ("1", "0"):
        example = _bundled_example(tmp_path, criterion=criterion)
        run = subprocess.run(["./Gadget2", example], cwd=tmp_path, capture_output=True, text=True)
        assert run.returncode == 0, run.stderr
        assert "Begin Step 1" in run.stdout
        assert _cache_listing(kernels) == warm, "a run after make compiled kernels"
    if os.path.exists(MPIEXEC):
        run = subprocess.run([MPIEXEC, "-n", "2", "./Gadget2", example], cwd=tmp_path,
                             capture_output=True, text=True)
        assert run.returncode == 0 or "not implemented yet: more than one MPI rank" in run.stdout, run.stderr
        assert _cache_listing(kernels) == warm, "a 2-rank run after make compiled kernels"
    _second_options_file_compiles_no_walk_and_no_id_kernel(tmp_path, kernels, example)
    result = subprocess.run(["./Gadget2", name, "1"], cwd=tmp_path, capture_output=True, text=True)
    assert result.returncode == 190
    assert "pygadget2:   -DSYNCHRONIZATION\n" in result.stdout
    (tmp_path / "bad.options").write_text("OPT += -DTWODIMS\n")
    failed = subprocess.run(["make", "OPTIONS=bad.options", "PYTHON=%s" % sys.executable],
                            cwd=tmp_path, capture_output=True, text=True)
    assert failed.returncode != 0 and "TWODIMS requires PERIODIC" in failed.stderr
    assert "compiling kernels" not in failed.stdout
    subprocess.run(["make", "clean"], cwd=tmp_path, capture_output=True, check=True)
    assert not launcher.exists()


def test_repeated_warmup_compiles_nothing_until_a_source_changes(tmp_path, made):
    """After make of Makefile.options (the session's made_example), warming that file again
    compiles nothing; another options file (a TreePM box) is compiled, all its cases run."""
    assert made.built.returncode == 0, made.built.stderr
    assert made.built.stdout.count("compiling kernels: ") == len(warmup.CASES)
    again = subprocess.run([sys.executable, "-m", "pygadget2.warmup", str(made.work / "Makefile.options")],
                           capture_output=True, text=True, cwd=REPO_ROOT)
    assert again.returncode == 0 and again.stdout.startswith("kernels already compiled for these options (delete ")
    other = tmp_path / "treepm.options"
    other.write_text("OPT += -DPERIODIC\nOPT += -DPMGRID=16\n")
    treepm = subprocess.run([sys.executable, "-m", "pygadget2.warmup", str(other)], capture_output=True, text=True,
                            cwd=REPO_ROOT)
    assert treepm.returncode == 0, treepm.stdout + treepm.stderr
    assert treepm.stdout.count("compiling kernels: ") == len(warmup.CASES)
    assert "skipped" not in treepm.stdout and "failed" not in treepm.stdout


def _second_options_file_compiles_no_walk_and_no_id_kernel(tmp_path, kernels, example):
    """Issue 7's second options file: Makefile.options + LONGIDS + OUTPUTPOTENTIAL +
    COMPUTE_POTENTIAL_ENERGY, run without make after make of Makefile.options, compiles no
    tree walk (the potential walks were compiled with the force walks) and no kernel that
    reads the IDs (they take them as 32-bit words)."""
    options = open(os.path.join(REPO_ROOT, "Makefile.options")).read()
    (tmp_path / "second.options").write_text(
        options + "OPT += -DLONGIDS\nOPT += -DOUTPUTPOTENTIAL\nOPT += -DCOMPUTE_POTENTIAL_ENERGY\n")
    before = _cache_listing(kernels)
    run = pygadget2(["--options", "second.options", example], tmp_path)
    assert run.returncode == 0, run.stderr
    assert "Begin Step 1" in run.stdout
    changed = sorted(path for path, stamp in _cache_listing(kernels).items() if before.get(path) != stamp)
    for kernel in ("walk_kernel", "insert_particles", "assign_new_steps", "spline_potential_factor"):
        assert not [path for path in changed if kernel in path], (kernel, changed)


def test_readme_commands_and_ci():
    lines = open(os.path.join(REPO_ROOT, "README")).read().splitlines()
    assert lines[0] == ("python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/python "
                        "tools/make_example_ics.py && .venv/bin/pygadget2 --options Makefile.options "
                        "parameterfiles/collision.param")
    assert lines[1] == ("python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && "
                        ".venv/bin/python -m pytest -q -n 2 --dist loadfile")
    ci = open(os.path.join(REPO_ROOT, ".ci", "run")).read()
    assert "set -euo pipefail" in ci and "sed -n 2p README" in ci
    assert os.access(os.path.join(REPO_ROOT, ".ci", "run"), os.X_OK)
    assert "## Performance" in lines
    for path in ("parameterfiles/collision.param", "Makefile.options"):
        assert os.path.exists(os.path.join(REPO_ROOT, path)), path


def test_python_m_and_console_script_agree(tmp_path):
    script = os.path.join(os.path.dirname(sys.executable), "pygadget2")
    if not os.path.exists(script):
        pytest.skip("pygadget2 console script not installed")
    a = subprocess.run([script], cwd=tmp_path, capture_output=True, text=True)
    b = pygadget2([], tmp_path)
    assert (a.returncode, a.stdout) == (b.returncode, b.stdout)


def test_licence_declared_consistently():
    """GPL-3.0-or-later (GSL's licence; GADGET-2's GPL-2.0-or-later allows it) everywhere."""
    setup = open(os.path.join(REPO_ROOT, "setup.cfg")).read()
    assert re.search(r"(?m)^license = GPL-3\.0-or-later$", setup)
    assert "GPL-2.0" not in setup
    copying = open(os.path.join(REPO_ROOT, "COPYING")).read()
    assert copying.split()[:6] == ["GNU", "GENERAL", "PUBLIC", "LICENSE", "Version", "3,"]
    readme = open(os.path.join(REPO_ROOT, "README")).read()
    notice = readme[readme.index("## Licence and NOTICE"):]
    for credit in ("GADGET-2.0.7", "Volker Springel", "GSL", "ranlxd", "Lüscher", "QUADPACK"):
        assert credit in notice, credit


def test_a_closed_standard_output_stops_the_run_with_sigpipes_status_and_one_line(tmp_path, shared_dir, config_cache):
    """`pygadget2 run.param | head`: once the reader has gone, the run stops as GADGET-2 (killed
    by SIGPIPE: status 141) but says why on stderr, without a traceback."""
    shutil.copy(os.path.join(GALAXY, "galaxy_np1.param"), tmp_path / "run.param")
    shutil.copy(os.path.join(GALAXY, "Makefile.options"), tmp_path / "Makefile.options")
    shutil.copy(os.path.join(GALAXY, "outputs.txt"), tmp_path / "outputs.txt")
    text = (tmp_path / "run.param").read_text()
    ics = os.path.join(SHARED, "reference", "ICs", "galaxy_littleendian.dat")
    (tmp_path / "run.param").write_text(re.sub(r"(?m)^InitCondFile\s.*$", "InitCondFile " + ics, text))
    (tmp_path / "output").mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "pygadget2", "--options", "Makefile.options", "run.param"],
                            cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone before the first line
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 141
    assert err.decode() == "pygadget2: task 0: standard output was closed (broken pipe); the run stops\n"
