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
