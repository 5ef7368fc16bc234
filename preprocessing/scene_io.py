"""Reading a scene folder (``visual/``, ``ir/``, optional ``masks/``) and writing results safely.

Scene layout (``../shared/GUIDE.md``): ``visual/<name>``, ``ir/<name>``, ``masks/<name>``; files
are matched by stem (``a.jpg`` in ``visual/`` pairs with ``a.png`` in ``ir/``). Masks are
single-channel images, non-zero = vegetation. Visual frames are read with
``preprocessing.image_io.read_visual`` (RGB uint8) and IR frames with ``read_thermal`` (the kit's
thermal normalisation, (H, W) float32 0-255), so a frame means the same as everywhere in the kit.

Every problem of a folder triple is collected and reported at once in one :class:`SceneError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from preprocessing.atomic_io import write_bytes_atomic
from preprocessing.image_io import images_by_stem, read_mask_ids, read_thermal, read_visual


class SceneError(ValueError):
    """A scene folder that cannot be evaluated; the message lists every problem found."""


@dataclass(frozen=True)
class Scene:
    """The files of one scene: ``name`` is the shared stem; ``mask`` is None without masks."""

    name: str
    visual: Path
    ir: Path
    mask: Path | None = None


@dataclass(frozen=True)
class LoadedScene:
    """One scene's pixels.

    Attributes
    ----------
    name : str
    visual : (H, W, 3) uint8 RGB
    ir : (H, W) float32, 0-255 (thermal normalisation of ``preprocessing.image_io``)
    mask : (H, W) bool (True = vegetation), or None
    """

    name: str
    visual: np.ndarray
    ir: np.ndarray
    mask: np.ndarray | None


def _images_by_stem(folder: Path, role: str, problems: list[str]) -> dict[str, Path]:
    if not folder.is_dir():
        problems.append(f"{role} folder {folder} does not exist")
        return {}
    by_stem, duplicates = images_by_stem(folder)
    for kept, skipped in duplicates:
        problems.append(
            f"{role} folder {folder} has two images named {kept.stem!r} "
            f"({kept.name}, {skipped.name}); keep one"
        )
    if not by_stem:
        problems.append(f"{role} folder {folder} holds no images (png, jpg, bmp, tif)")
    return by_stem


def _unmatched(names: set[str], role: str, other: str, folder: Path) -> list[str]:
    if not names:
        return []
    shown = ", ".join(sorted(names)[:10]) + (" ..." if len(names) > 10 else "")
    return [f"{len(names)} {role} image(s) have no {other} image in {folder}: {shown}"]


def discover_scenes(
    visual_dir: str | Path, ir_dir: str | Path, masks_dir: str | Path | None = None
) -> list[Scene]:
    """Match the images of a visual, an IR and an optional mask folder by stem.

    Parameters
    ----------
    visual_dir, ir_dir : folders of visual and IR frames
    masks_dir : folder of ground-truth masks, optional

    Returns
    -------
    list of :class:`Scene`, sorted by name.

    Raises
    ------
    SceneError
        Missing or empty folders, duplicate stems, or images without a partner (all listed).
    """
    problems: list[str] = []
    visual_dir, ir_dir = Path(visual_dir), Path(ir_dir)
    visuals = _images_by_stem(visual_dir, "visual", problems)
    irs = _images_by_stem(ir_dir, "IR", problems)
    masks = _images_by_stem(Path(masks_dir), "masks", problems) if masks_dir is not None else None
    if visuals and irs:
        problems += _unmatched(set(visuals) - set(irs), "visual", "IR", ir_dir)
        problems += _unmatched(set(irs) - set(visuals), "IR", "visual", visual_dir)
    if masks and visuals:
        problems += _unmatched(set(visuals) - set(masks), "visual", "mask", Path(masks_dir))
        problems += _unmatched(set(masks) - set(visuals), "mask", "visual", visual_dir)
    if problems:
        raise SceneError("cannot pair the scene folders:\n  - " + "\n  - ".join(problems))
    return [
        Scene(name, visuals[name], irs[name], masks[name] if masks is not None else None)
        for name in sorted(visuals)
    ]


def read_mask(path: str | Path) -> np.ndarray:
    """Read a ground-truth mask: a single-channel image, non-zero = vegetation.

    Returns
    -------
    (H, W) bool ndarray.

    Raises
    ------
    ValueError
        Unreadable file, or an image with more than one channel.
    """
    return read_mask_ids(path) != 0


def load_scene(scene: Scene, *, resize_ir: bool = False) -> LoadedScene:
    """Read a scene's frames (and mask) and check that their sizes agree.

    Parameters
    ----------
    scene : :class:`Scene`
    resize_ir : bool; resize an IR frame of another size to the visual frame's (bilinear, or
        area averaging when shrinking) instead of refusing it

    Returns
    -------
    :class:`LoadedScene`.

    Raises
    ------
    ValueError
        Unreadable files; IR size differs from the visual size (without ``resize_ir``); a mask of
        another size or with several channels.
    """
    visual = read_visual(scene.visual)
    ir = read_thermal(scene.ir)
    height, width = visual.shape[:2]
    if ir.shape != (height, width):
        if not resize_ir:
            raise ValueError(
                f"scene {scene.name!r}: visual {scene.visual} is {width}x{height} but IR "
                f"{scene.ir} is {ir.shape[1]}x{ir.shape[0]} (width x height); register the "
                "frames, or pass --resize-ir (resize_ir=True) to stretch the IR frame"
            )
        shrinking = ir.shape[0] > height or ir.shape[1] > width
        interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
        ir = cv2.resize(ir, (width, height), interpolation=interpolation)
    mask = None
    if scene.mask is not None:
        mask = read_mask(scene.mask)
        if mask.shape != (height, width):
            raise ValueError(
                f"scene {scene.name!r}: mask {scene.mask} is {mask.shape[1]}x{mask.shape[0]} but "
                f"the visual frame is {width}x{height}; masks must cover the visual frame"
            )
    return LoadedScene(scene.name, visual, ir, mask)


def write_atomic(path: str | Path, data: bytes) -> None:
    """Write bytes to ``path`` through a temporary file in the same folder and ``os.replace``.

    Kept for the callers of ``preprocessing.scene_io`` (runtime, CLI); see
    :func:`preprocessing.atomic_io.write_bytes_atomic`.
    """
    write_bytes_atomic(path, data)


def write_png(path: str | Path, image: np.ndarray) -> None:
    """Write a uint8 grey (H, W) or RGB (H, W, 3) image as PNG, atomically."""
    if image.ndim == 3:
        image = image[:, :, ::-1]  # RGB -> OpenCV's BGR
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError(f"could not encode {path} as PNG")
    write_atomic(path, encoded.tobytes())
