"""Shared test fixtures: where ../shared lives, and a skip when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_dir() -> Path | None:
    """The shared data folder: $DEEPFUSENET_SHARED, else ../shared beside the repository."""
    env = os.environ.get("DEEPFUSENET_SHARED")
    candidate = Path(env) if env else REPO_ROOT.parent / "shared"
    return candidate if candidate.is_dir() else None


@pytest.fixture(scope="session")
def shared() -> Path:
    """Path to ../shared; skips the test with a clear reason when it is not there."""
    path = shared_dir()
    if path is None:
        pytest.skip(
            "../shared (or $DEEPFUSENET_SHARED) is absent: real data and weights unavailable"
        )
    return path


def pytest_collection_modifyitems(config, items):
    """Refuse a test that uses the ``shared`` fixture without ``@pytest.mark.shared``.

    ``-m "not shared"`` is how a machine without ../shared deselects them; an unmarked one would
    be reported as a skip instead of being deselected, and its absence from the marker list hides
    what a run without ../shared did not check.
    """
    unmarked = [
        item.nodeid
        for item in items
        if "shared" in getattr(item, "fixturenames", ())
        and item.get_closest_marker("shared") is None
    ]
    if unmarked:
        raise pytest.UsageError(
            "tests that use the 'shared' fixture must carry @pytest.mark.shared: "
            + ", ".join(unmarked)
        )
