"""The PBS and Slurm job scripts of parameterfiles/ (issue #8): GADGET-2's form
(`mpirun -np 2 ./Gadget2 <paramfile>` after `make`), run here directly by bash as the batch
system would, with the scheduler's working-directory variable set."""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.mpi


@pytest.mark.parametrize("script,workdir_variable", [("job_pbs.sh", "PBS_O_WORKDIR"),
                                                     ("job_slurm.sh", "SLURM_SUBMIT_DIR")])
def test_job_script_runs_the_example_at_two_ranks(tmp_path, script, workdir_variable):
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    shutil.copy(REPO / "Makefile", tmp_path)
    shutil.copy(REPO / "Makefile.options", tmp_path)
    (tmp_path / "parameterfiles").mkdir()
    shutil.copy(REPO / "parameterfiles" / script, tmp_path / "parameterfiles")
    cache = dict(os.environ)
    cache.setdefault("PYGADGET2_CACHE_DIR", str(REPO / ".pygadget2-cache"))  # warm kernels, as the suite's
    built = subprocess.run(["make", "PYTHON=%s" % sys.executable], cwd=tmp_path, capture_output=True, text=True,
                           env=cache)
    assert built.returncode == 0, built.stdout + built.stderr
    subprocess.run([sys.executable, str(REPO / "tools" / "make_example_ics.py"), "ICs/collision.dat", "--n", "300",
                    "--output-dir", "output/collision"], cwd=tmp_path, check=True, capture_output=True)
    text = (REPO / "parameterfiles" / "collision.param").read_text()
    text = re.sub(r"(?m)^TimeMax\s+\S+", "TimeMax 0.02", text)
    text = re.sub(r"(?m)^OutputListFilename\s+\S+", "OutputListFilename none", text)
    (tmp_path / "short.param").write_text(text)
    env = dict(cache, PARAMFILE="short.param", PATH=str(Path(sys.executable).parent) + os.pathsep + os.environ["PATH"])
    env[workdir_variable] = str(tmp_path)
    result = subprocess.run(["bash", str(tmp_path / "parameterfiles" / script)], cwd="/", env=env,
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    assert "Running on 2 processors." in result.stdout
    assert (tmp_path / "output" / "collision" / "snapshot_001").exists()
