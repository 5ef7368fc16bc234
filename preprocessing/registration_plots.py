"""The look of a registration: a checkerboard blend and an edge overlay, before and after.

- checkerboard: squares taken alternately from the visual frame (grey) and the thermal frame, so
  a misregistered edge breaks at every square's border;
- edge overlay: the visual frame's edges in magenta, the thermal frame's in green
  (:func:`preprocessing.edge_maps.gradient_magnitude`); where they coincide they turn white.

NumPy/OpenCV only; images are written with :func:`preprocessing.scene_io.write_png`.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from preprocessing.edge_maps import gradient_magnitude, to_grey
from preprocessing.scene_io import write_png

SQUARES = 8  # along the longer side


def _stretch(grey: np.ndarray) -> np.ndarray:
    low, high = np.percentile(grey, (1, 99))
    return np.clip((grey - low) * (255.0 / max(high - low, 1e-6)), 0, 255).astype(np.uint8)


def checkerboard(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB: grey visual and thermal squares alternating (same-size inputs)."""
    visual_grey, thermal_grey = _stretch(to_grey(visual)), _stretch(to_grey(thermal))
    height, width = visual_grey.shape
    side = max(1, max(height, width) // SQUARES)
    rows, cols = np.indices((height, width))
    board = np.where(((rows // side) + (cols // side)) % 2 == 0, visual_grey, thermal_grey)
    return np.repeat(board[:, :, None], 3, axis=2)


def edge_overlay(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB: visual edges magenta, thermal edges green (same-size inputs)."""
    strength = [
        np.clip(gradient_magnitude(to_grey(image)) * 64.0, 0, 255).astype(np.uint8)
        for image in (visual, thermal)
    ]
    return np.dstack([strength[0], strength[1], strength[0]])


def _label(image: np.ndarray, text: str) -> np.ndarray:
    image = image.copy()
    cv2.putText(image, text, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 0), 1, cv2.LINE_AA)
    return image


def write_registration_look(
    path: str | Path, visual: np.ndarray, before: np.ndarray, after: np.ndarray, title: str
) -> Path:
    """One PNG, 2 x 2: checkerboard and edge overlay (rows), before and after (columns).

    Parameters
    ----------
    path : the PNG to write (atomically)
    visual : (H, W, 3) RGB or (H, W) visual frame
    before : (H, W) thermal frame only resized to the visual size
    after : (H, W) thermal frame warped by the registration (:func:`warp_thermal`)
    title : drawn on the first panel (frame name, correlation, refusal)
    """
    rows = [
        np.hstack(
            [_label(draw(visual, before), f"before  {title}"), _label(draw(visual, after), "after")]
        )
        for draw in (checkerboard, edge_overlay)
    ]
    return write_png(path, np.vstack(rows))
