"""Frames valid as files but wrong for a method: the grey visual frame given to MNDVI."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.input_checks import grey_visual_warning, is_grey_frame


def test_grey_frames_within_jpeg_rounding_are_grey_and_colour_ones_not():
    rng = np.random.default_rng(0)
    grey = np.repeat(rng.integers(0, 256, (32, 32, 1), dtype=np.uint8), 3, axis=2)
    jpeg_like = np.clip(grey.astype(int) + rng.integers(-1, 2, grey.shape), 0, 255)
    assert is_grey_frame(grey) and is_grey_frame(jpeg_like.astype(np.uint8))
    coloured = grey.copy()
    coloured[:2, :, 1] = np.minimum(coloured[:2, :, 1].astype(int) + 40, 255)  # 6 % of pixels
    coloured[:2, :, 0] = 0
    assert not is_grey_frame(coloured)
    assert grey_visual_warning(coloured) is None
    assert "grey level instead of the red band" in grey_visual_warning(grey)


def test_a_single_channel_array_is_refused():
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        is_grey_frame(np.zeros((4, 4), np.uint8))
