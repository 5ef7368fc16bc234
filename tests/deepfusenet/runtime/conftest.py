"""Fixtures shared by the runtime tests."""

import cv2
import numpy as np
import pytest


@pytest.fixture
def frames(tmp_path):
    """A 53 x 37 visual/thermal pair in memory and on disk (``f.png``, ``ir/f.png``)."""
    rng = np.random.default_rng(0)
    visual = rng.integers(0, 256, (37, 53, 3), dtype=np.uint8)
    thermal = rng.integers(0, 256, (37, 53), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "f.png"), visual[..., ::-1])
    (tmp_path / "ir").mkdir()
    cv2.imwrite(str(tmp_path / "ir" / "f.png"), thermal)
    return visual, thermal


@pytest.fixture(autouse=True)
def decisions_in_tmp(tmp_path, monkeypatch):
    """``--engine auto``'s decision cache in the test's folder, never the user's ~/.cache."""
    from deepfusenet.runtime import engine_decisions

    folder = tmp_path / "auto_engine_decisions"
    monkeypatch.setattr(engine_decisions, "DEFAULT_DIR", folder)
    return folder
