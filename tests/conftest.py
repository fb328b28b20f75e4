"""Shared test fixtures: the read-only GADGET-2 reference material next to the repository."""

import os
import shutil
import subprocess
import sys
from typing import NamedTuple

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(REPO_ROOT), "shared")


UNDER_CI = os.environ.get("CI", "").lower() == "true"

# The suite's runs compile some fifty tree-walk variants; compiling each one's potential twin
# ahead as well (forcetree.compile_potential_twin, for later runs with OUTPUTPOTENTIAL) would
# add minutes.  The tests of make (made_example) turn it back on.
os.environ.setdefault("PYGADGET2_POTENTIAL_TWINS", "0")
# Two workers share the cores: numba's threads sleep between kernels rather than spin
# (system.choose_thread_settings would look only at the moment a run starts).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def missing_reference(what: str):
    """Reference material is absent: skip locally, fail under CI (`CI=true`)."""
    message = "%s not found (../shared next to the repository is the GADGET-2 reference material)" % what
    if UNDER_CI:
        pytest.fail("CI=true: " + message, pytrace=False)
    pytest.skip(message)


def pytest_sessionstart(session):
    """Under CI the reference material must be there: stop at once, naming the path."""
    if UNDER_CI and not os.path.isdir(os.path.join(SHARED, "reference", "runs")):
        pytest.exit("CI=true but the GADGET-2 reference material %s is missing; the reference "
                    "comparisons cannot run" % os.path.join(SHARED, "reference", "runs"), returncode=3)


@pytest.fixture(scope="session")
def shared_dir():
    """`<repo root>/../shared` (GADGET-2 spec and reference runs); skips when absent (fails
    under CI)."""
    if not os.path.isdir(os.path.join(SHARED, "reference")):
        missing_reference(os.path.join(SHARED, "reference"))
    return SHARED


@pytest.fixture(scope="session")
def reference_runs_present():
    runs = os.path.join(SHARED, "reference", "runs")
    if not os.path.isdir(runs):
        missing_reference(runs)
    return runs


def ref_runs():
    """The GADGET-2 reference run directories `<shared>/reference/runs/*/` (sorted paths;
    empty when the reference material is absent)."""
    runs = os.path.join(SHARED, "reference", "runs")
    if not os.path.isdir(runs):
        return []
    return sorted(os.path.join(runs, name) for name in os.listdir(runs)
                  if os.path.isdir(os.path.join(runs, name)))


@pytest.fixture
def config_cache(tmp_path, monkeypatch):
    """A private PYGADGET2_CACHE_DIR for tests that generate config modules."""
    path = tmp_path / "pygadget2-cache"
    monkeypatch.setenv("PYGADGET2_CACHE_DIR", str(path))
    return path


class MadeExample(NamedTuple):
    """A directory where `make` ran on the repository's Makefile and Makefile.options."""

    work: object  # pathlib.Path: Makefile, Makefile.options, ./Gadget2
    cache: object  # pathlib.Path: its own PYGADGET2_CACHE_DIR, filled by make
    built: subprocess.CompletedProcess  # make's result (text stdout/stderr)


@pytest.fixture(scope="session")
def made_example(tmp_path_factory):
    """`make` with a kernel cache of its own, done once per session: the cold compilation of
    every kernel Makefile.options uses takes minutes, and the tests of make and of repeated
    warm-ups (tests/test_cli.py) both start from it."""
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    work = tmp_path_factory.mktemp("made")
    for name in ("Makefile", "Makefile.options"):
        shutil.copy(os.path.join(REPO_ROOT, name), work / name)
    cache = work / "pygadget2-cache"
    built = subprocess.run(["make", "PYTHON=%s" % sys.executable], cwd=work, capture_output=True, text=True,
                           env=dict(os.environ, PYGADGET2_CACHE_DIR=str(cache), PYGADGET2_POTENTIAL_TWINS="1"))
    return MadeExample(work, cache, built)
