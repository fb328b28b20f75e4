"""Shared test fixtures: the read-only GADGET-2 reference material next to the repository."""

import os

import pytest

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(REPO_ROOT), "shared")


@pytest.fixture(scope="session")
def shared_dir():
    """`<repo root>/../shared` (GADGET-2 spec and reference runs); skips when absent."""
    if not os.path.isdir(os.path.join(SHARED, "reference")):
        pytest.skip("reference material not found at %s (../shared next to the repository)" % SHARED)
    return SHARED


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
