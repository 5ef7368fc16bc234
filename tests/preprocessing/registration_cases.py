"""Pairs with a known thermal -> visual transform, shared by the registration tests.

- :func:`synthetic_scene`: blobs and bars, a frame with structure at every scale;
- :func:`warped_thermal`: that frame seen by a "thermal camera" a known transform away, with the
  polarity inverted;
- :func:`generator_pair`: a plants18 scene rendered as the generator renders it, the thermal frame
  misregistered by :func:`plants18.thermal_camera.misregistration` (the known truth).
"""

from __future__ import annotations

import cv2
import numpy as np

from plants18.scene_layout import compose_scene
from plants18.surface_temperature import temperature_map
from plants18.textures import render_visual
from plants18.thermal_camera import ThermalCamera, capture, misregistration
from plants18.water_supply import water_supply
from preprocessing.image_io import normalise_thermal

GENERATOR_SHAPE = (240, 640)


def synthetic_scene(shape: tuple[int, int], seed: int = 0) -> np.ndarray:
    """(H, W) float32 grey frame, 0-255: random ellipses and bars on a smooth background."""
    rng = np.random.default_rng(seed)
    height, width = shape
    frame = cv2.GaussianBlur(rng.uniform(60, 200, (height // 16 + 1, width // 16 + 1)), (0, 0), 1)
    frame = cv2.resize(frame, (width, height), interpolation=cv2.INTER_CUBIC).astype(np.float32)
    for _ in range(max(12, height * width // 2500)):
        centre = (int(rng.integers(0, width)), int(rng.integers(0, height)))
        axes = (int(rng.integers(4, width // 8)), int(rng.integers(4, height // 8)))
        colour = float(rng.uniform(0, 255))
        if rng.random() < 0.7:
            cv2.ellipse(frame, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        else:
            cv2.line(frame, centre, (centre[0] + axes[0], centre[1] - axes[1]), colour, 3)
    return cv2.GaussianBlur(frame, (0, 0), 0.8)


def similarity(shape, rotation_deg, scale, shift) -> np.ndarray:
    """(3, 3) rotation + scale about the frame centre, then ``shift`` (x, y) pixels."""
    height, width = shape
    centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    matrix = np.vstack([cv2.getRotationMatrix2D(centre, rotation_deg, scale), (0.0, 0.0, 1.0)])
    matrix[:2, 2] += shift
    return matrix


def warped_thermal(
    visual: np.ndarray, truth: np.ndarray, thermal_shape: tuple[int, int] | None = None
) -> np.ndarray:
    """The frame a camera sees when ``visual ~ truth @ thermal``: ``thermal(x) = visual(truth x)``,
    inverted (255 - value), reflected at the borders, optionally in another size."""
    height, width = thermal_shape or visual.shape[:2]
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    seen = cv2.warpPerspective(visual, truth, (width, height), flags=flags,
                               borderMode=cv2.BORDER_REFLECT_101)  # fmt: skip
    return (255.0 - seen).astype(np.float32)


def generator_pair(
    scene_seed: int,
    misregistration_seed: int,
    time_of_day: str,
    camera: ThermalCamera = ThermalCamera(),  # noqa: B008 - frozen dataclass
):
    """A plants18 scene and its thermal frame, misregistered as the generator does it.

    Returns
    -------
    visual : (240, 640, 3) uint8 RGB
    thermal : (240, 640) float32 0-255 (the kit's thermal normalisation of the 8-bit frame)
    truth : (3, 3) thermal -> visual matrix, the inverse of the generator's colour -> thermal
        misregistration drawn from ``misregistration_seed`` (``capture`` draws it first) within
        ``camera``'s ``max_shift_px`` / ``max_rotation_deg``
    """
    scene = compose_scene(GENERATOR_SHAPE, np.random.default_rng(scene_seed))
    rng = np.random.default_rng(1000 + scene_seed)
    supply = water_supply(scene.labels.shape, rng)
    shade = scene.shade if time_of_day == "day" else None
    visual, light = render_visual(
        scene.labels, rng, time_of_day=time_of_day, shade=shade, supply=supply
    )
    temperature = temperature_map(scene.labels, light, time_of_day, rng, supply=supply)
    thermal = capture(temperature, np.random.default_rng(misregistration_seed), camera=camera)
    colour_to_thermal = misregistration(
        GENERATOR_SHAPE, np.random.default_rng(misregistration_seed), camera
    )
    truth = np.linalg.inv(np.vstack([colour_to_thermal, (0.0, 0.0, 1.0)]))
    return visual, normalise_thermal(thermal), truth, scene.labels


def rig_document(matrix, shape: tuple[int, int] | None) -> dict:
    """A fixed rig's ``reg.json`` contents: one (3, 3) thermal -> visual ``matrix`` for frames of
    ``shape`` (H, W; both cameras; None: any size), as ``python -m preprocessing.register`` writes."""
    from preprocessing.registration_file import FORMAT, FORMAT_VERSION

    matrix = [list(map(float, row)) for row in matrix]
    size = None if shape is None else [int(shape[0]), int(shape[1])]
    return {
        "format": FORMAT, "format_version": FORMAT_VERSION, "model": "translation",
        "per_frame": False, "matrix": matrix, "visual_shape": size, "thermal_shape": size,
        "omni": None, "pairs": {"a": {"matrix": matrix}},
    }  # fmt: skip
