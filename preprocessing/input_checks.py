"""Checks of frames that are valid files but wrong for a method: the warning, or None.

A grey visual frame (R = G = B) still gives an MNDVI mask, but a meaningless one: MNDVI compares
the IR band with the red band, and a grey frame's "red" is its grey level. (A colour image given
as the thermal frame is refused outright by :func:`preprocessing.image_io.normalise_thermal`.)

NumPy only.
"""

from __future__ import annotations

import numpy as np

# channels within this many levels of each other count as equal (JPEG rounding of grey frames)
GREY_CHANNEL_TOLERANCE = 2
# ... on at least this share of the pixels
GREY_PIXEL_SHARE = 0.99


def is_grey_frame(visual_rgb: np.ndarray) -> bool:
    """True when a 3-channel frame is grey: R = G = B (within tolerance) on nearly every pixel.

    Parameters
    ----------
    visual_rgb : (H, W, 3) ndarray, 0-255

    Examples
    --------
    >>> is_grey_frame(np.full((4, 4, 3), 90, np.uint8))
    True
    >>> is_grey_frame(np.array([[[30, 120, 30]]], np.uint8))
    False
    """
    image = np.asarray(visual_rgb)
    if image.ndim != 3 or image.shape[2] < 3 or image.size == 0:
        raise ValueError(f"visual frame must be (H, W, 3), got shape {image.shape}")
    channels = image[:, :, :3].astype(np.int16)
    spread = channels.max(axis=2) - channels.min(axis=2)
    return bool(np.mean(spread <= GREY_CHANNEL_TOLERANCE) >= GREY_PIXEL_SHARE)


def grey_visual_warning(visual_rgb: np.ndarray) -> str | None:
    """The warning for a grey visual frame given to MNDVI, or None when the frame has colour."""
    if not is_grey_frame(visual_rgb):
        return None
    return (
        "the frame is grey (R = G = B), so MNDVI compares the IR band with a grey level instead "
        "of the red band; give the colour frame"
    )
