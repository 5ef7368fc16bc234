"""``reg.json``: a visual-thermal registration written, read back and applied.

Written by ``python -m preprocessing.register`` (:func:`registration_document` builds it), read by
every consumer where the two streams meet (the preprocessing CLI's TRF, the robot runtime) with
:func:`read_registration`, applied with :func:`aligned_pair` (or :func:`warp_thermal` on frames
already in the registered geometry; :func:`load_registered_scene` for a scene with its mask). Fields (``format_version`` 1):

- ``matrix``: (3, 3) thermal pixel -> visual pixel, ``visual ~ matrix @ thermal`` on
  ``(column, row, 1)``, pixel centres at integers (OpenCV's convention); null with ``per_frame``;
- ``model``, ``per_frame``, ``visual_shape`` / ``thermal_shape`` ([H, W] of the frames
  registered: of the panoramas for an O-D rig);
- ``pairs``: per frame name, its own ``matrix``, ``correlation``, ``level_disagreement_px``
  and, for a fixed rig, ``rig_residual_px``;
- ``omni``: null, or ``{"visual": geometry, "ir": geometry, "panorama_shape": [H, W]}`` for an
  O-D rig (geometry = ``{"center", "r_inner", "r_outer"}``, :mod:`preprocessing.omni`): both
  frames are unwrapped with their own camera's geometry first, then the matrix applies;
- ``options``: the estimator's settings, ``seconds``.

NumPy/OpenCV only.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from preprocessing.image_io import read_thermal, read_visual
from preprocessing.planar_transforms import check_model
from preprocessing.scene_io import LoadedScene, Scene, read_mask

FORMAT = "deepfusenet-kit visual-thermal registration"
FORMAT_VERSION = 1
DIRECTION = (
    "visual ~ matrix @ thermal on pixel coordinates (column, row, 1), pixel centres at integers"
)


@dataclass(frozen=True)
class Registration:
    """A ``reg.json`` read back (see the module docstring for the fields)."""

    path: Path
    model: str
    per_frame: bool
    matrix: np.ndarray | None
    frame_matrices: dict[str, np.ndarray]
    visual_shape: tuple[int, int] | None
    thermal_shape: tuple[int, int] | None
    omni: dict | None

    def matrix_for(self, frame: str | None = None) -> np.ndarray:
        """The (3, 3) matrix to apply to ``frame`` (the rig's one unless registered per frame).

        Raises
        ------
        ValueError
            A per-frame registration without an entry for ``frame``.
        """
        if not self.per_frame:
            return self.matrix
        if frame not in self.frame_matrices:
            raise ValueError(
                f"registration {self.path} was made per frame and has no frame {frame!r} "
                f"(it has {len(self.frame_matrices)}: {', '.join(sorted(self.frame_matrices)[:5])}"
                "...); register these frames, or register the rig without --per-frame"
            )
        return self.frame_matrices[frame]

    def summary(self) -> dict:
        """What a consumer records of it (timing / output JSON): file, model, matrix."""
        return {
            "file": str(self.path),
            "model": self.model,
            "per_frame": self.per_frame,
            "matrix": None if self.matrix is None else self.matrix.tolist(),
            "omni": self.omni is not None,
        }


def _matrix(value, where: str) -> np.ndarray:
    try:
        matrix = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{where} is not a 3x3 list of numbers") from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)) or abs(matrix[2, 2]) < 1e-12:
        raise ValueError(f"{where} must be 3x3 finite numbers with matrix[2][2] != 0")
    return matrix / matrix[2, 2]


def _shape(value, where: str) -> tuple[int, int] | None:
    if value is None:
        return None
    if not (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(v, int) and v > 0 for v in value)
    ):
        raise ValueError(f"{where} must be [height, width] in pixels, got {value!r}")
    return (value[0], value[1])


def read_registration(path: str | Path) -> Registration:
    """Read and check a ``reg.json`` written by ``python -m preprocessing.register``.

    Raises
    ------
    ValueError
        The file is missing, not JSON, of another format or version, or has an invalid field
        (the message names the file and the field).
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"registration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"registration file {path} is not readable JSON: {error}") from None
    return parse_registration(data, path)


def parse_registration(data: dict, path: str | Path) -> Registration:
    """A ``reg.json``'s parsed JSON object checked and read back, e.g. one a model carries in its
    run.json or ONNX metadata; ``path`` names where it came from (in errors and
    :meth:`Registration.summary`).

    Raises
    ------
    ValueError
        As :func:`read_registration`.
    """
    path = Path(path)
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(
            f'{path} is not a registration file (no "format": {FORMAT!r}); make one with '
            "python -m preprocessing.register"
        )
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"registration file {path} has format_version {data.get('format_version')!r}; this "
            f"kit reads {FORMAT_VERSION}: register the frames again"
        )
    try:
        model = check_model(data.get("model"))
    except ValueError as error:
        raise ValueError(f"registration file {path}: {error}") from None
    per_frame = data.get("per_frame")
    if not isinstance(per_frame, bool):
        raise ValueError(f"registration file {path}: 'per_frame' must be true or false")
    pairs = data.get("pairs")
    if not isinstance(pairs, dict) or not pairs:
        raise ValueError(f"registration file {path}: 'pairs' must be a non-empty object")
    frames = {
        str(name): _matrix(
            entry.get("matrix") if isinstance(entry, dict) else None,
            f"registration file {path}: pairs[{name!r}].matrix",
        )  # fmt: skip
        for name, entry in pairs.items()
    }
    matrix = None if per_frame else _matrix(data.get("matrix"), f"registration file {path}: matrix")
    omni = data.get("omni")
    if omni is not None and not (
        isinstance(omni, dict) and {"visual", "ir", "panorama_shape"} <= set(omni)
    ):
        raise ValueError(
            f"registration file {path}: 'omni' must be null or hold 'visual', 'ir' and "
            "'panorama_shape'"
        )
    return Registration(
        path, model, per_frame, matrix, frames,
        _shape(data.get("visual_shape"), f"registration file {path}: visual_shape"),
        _shape(data.get("thermal_shape"), f"registration file {path}: thermal_shape"),
        omni,
    )  # fmt: skip


def warp_thermal(
    thermal: np.ndarray,
    registration: Registration | np.ndarray,
    visual_shape: tuple[int, int],
    *,
    frame: str | None = None,
) -> np.ndarray:
    """The thermal frame resampled on the visual frame's pixel grid.

    Parameters
    ----------
    thermal : (h, w) or (h, w, C) ndarray, in the geometry that was registered (for an O-D rig:
        the thermal panorama; :func:`aligned_pair` unwraps first)
    registration : :class:`Registration` or a (3, 3) thermal -> visual matrix
    visual_shape : (H, W) (or (H, W, 3)) of the visual frame
    frame : the frame's name (needed by a per-frame registration)

    Returns
    -------
    (H, W) or (H, W, C) ndarray of ``thermal``'s dtype, bilinear; visual pixels the thermal camera
    does not see take the nearest thermal edge pixel's value (``BORDER_REPLICATE``) so that no
    artificial cold or hot band appears.

    Raises
    ------
    ValueError
        Frame sizes other than those registered (the matrix would not apply), or no matrix for
        ``frame``.
    """
    height, width = visual_shape[:2]
    if isinstance(registration, Registration):
        expected = {"thermal": registration.thermal_shape, "visual": registration.visual_shape}
        seen = {"thermal": tuple(thermal.shape[:2]), "visual": (height, width)}
        for role in ("thermal", "visual"):
            if expected[role] is not None and expected[role] != seen[role]:
                raise ValueError(
                    f"registration {registration.path} was made for {role} frames of "
                    f"{expected[role][1]}x{expected[role][0]} px, got {seen[role][1]}x"
                    f"{seen[role][0]} (width x height); register these frames"
                )
        matrix = registration.matrix_for(frame)
    else:
        matrix = _matrix(registration, "registration matrix")
    return cv2.warpPerspective(thermal, matrix, (width, height), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)  # fmt: skip


def omni_maps(omni: dict) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """The unwrap tables of an O-D rig's two cameras, from a registration's ``omni`` block."""
    from preprocessing.omni import unwrap_maps

    shape = tuple(omni["panorama_shape"])
    return tuple(
        unwrap_maps(omni[role]["center"], omni[role]["r_inner"], omni[role]["r_outer"], shape)
        for role in ("visual", "ir")
    )


def aligned_pair(
    visual: np.ndarray, thermal: np.ndarray, registration: Registration, *, frame: str | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A frame pair as the registration aligns it: for an O-D rig both unwrapped to the shared
    panorama first, then the thermal frame warped onto the visual one.

    Returns
    -------
    visual : the visual frame (its panorama for an O-D rig)
    thermal : the thermal frame on the visual frame's pixel grid (:func:`warp_thermal`)
    """
    if registration.omni is not None:
        from preprocessing.omni import unwrap

        visual_maps, ir_maps = omni_maps(registration.omni)
        visual, thermal = unwrap(visual, visual_maps), unwrap(thermal, ir_maps)
    return visual, warp_thermal(thermal, registration, visual.shape, frame=frame)


def load_registered_scene(scene: Scene, registration: Registration) -> LoadedScene:
    """Read a scene's frames (and mask) aligned by ``registration`` (:func:`aligned_pair`).

    The mask lives in the visual frame: for an O-D rig it is unwrapped with the visual camera's
    geometry (nearest neighbour), like the visual frame.

    Raises
    ------
    ValueError
        Unreadable files, frames other than those registered, or a mask of another size.
    """
    visual, ir = aligned_pair(
        read_visual(scene.visual), read_thermal(scene.ir), registration, frame=scene.name
    )
    mask = None
    if scene.mask is not None:
        mask = read_mask(scene.mask)
        if registration.omni is not None:
            from preprocessing.omni import unwrap

            visual_maps = omni_maps(registration.omni)[0]
            mask = unwrap(mask.astype(np.uint8), visual_maps, interpolation=cv2.INTER_NEAREST) > 0
        if mask.shape != visual.shape[:2]:
            raise ValueError(
                f"scene {scene.name}: mask {scene.mask} ({mask.shape[1]}x{mask.shape[0]}) and "
                f"the registered visual frame ({visual.shape[1]}x{visual.shape[0]}, width x "
                "height) differ in size; masks must cover the visual frame"
            )
    return LoadedScene(scene.name, visual, ir, mask)
