"""Shared test fixtures: the read-only GADGET-2 reference material next to the repository."""

import os

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(REPO_ROOT), "shared")


UNDER_CI = os.environ.get("CI", "").lower() == "true"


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
