"""The scene layer: scene folders found, read and written, results drawn and written safely.

Scene layout (``../shared/GUIDE.md``): ``visual/<name>``, ``ir/<name>``, ``masks/<name>``; files
are matched by stem (``a.jpg`` in ``visual/`` pairs with ``a.png`` in ``ir/``). Masks are
single-channel images, non-zero = vegetation. Visual frames are read with
``preprocessing.image_io.read_visual`` (RGB uint8) and IR frames with ``read_thermal`` (the kit's
thermal normalisation, (H, W) float32 0-255), so a frame means the same as everywhere in the kit.

- finding scenes: :func:`discover_scenes` (a scene-layout folder) and :func:`pair_scene_folders`
  (three folders given one by one); every problem is collected and reported at once in one
  :class:`SceneError`;
- reading: :func:`load_scene` (frames and mask, sizes checked), :func:`read_mask`;
- writing: :func:`write_png` (RGB arrays, atomic), :func:`write_scene`, :func:`staged_folder`
  (a whole folder built aside and moved into place);
- drawing: :func:`overlay`, the one picture of a mask over its frame.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from preprocessing.atomic_io import write_bytes_atomic
from preprocessing.image_io import images_by_stem, read_mask_ids, read_thermal, read_visual

TINT = (0, 255, 0)  # RGB: vegetation over the undimmed frame
TINT_ALPHA = 0.45
DIM = 0.45  # the frame's brightness under a comparison with the ground truth
COLOURS = {"tp": (0, 200, 0), "fp": (230, 0, 0), "fn": (0, 90, 255)}  # RGB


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


def _unmatched(
    files: dict[str, Path], others: dict[str, Path], role: str, other: str, folder: Path
) -> list[str]:
    names = sorted(set(files) - set(others))
    if not names:
        return []
    shown = ", ".join(files[name].name for name in names[:10]) + (" ..." if len(names) > 10 else "")
    return [f"{len(names)} {role} image(s) have no {other} image in {folder}: {shown}"]


def pair_scene_folders(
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
        Missing or empty folders, duplicate stems, or images without a partner (all listed, with
        their count).
    """
    problems: list[str] = []
    visual_dir, ir_dir = Path(visual_dir), Path(ir_dir)
    visuals = _images_by_stem(visual_dir, "visual", problems)
    irs = _images_by_stem(ir_dir, "IR", problems)
    masks = _images_by_stem(Path(masks_dir), "masks", problems) if masks_dir is not None else None
    if visuals and irs:
        problems += _unmatched(visuals, irs, "visual", "IR", ir_dir)
        problems += _unmatched(irs, visuals, "IR", "visual", visual_dir)
    if masks and visuals:
        problems += _unmatched(visuals, masks, "visual", "mask", Path(masks_dir))
        problems += _unmatched(masks, visuals, "mask", "visual", visual_dir)
    if problems:
        raise SceneError(
            f"cannot pair the scene folders ({len(problems)} problem(s)):\n  - "
            + "\n  - ".join(problems)
        )
    return [
        Scene(name, visuals[name], irs[name], masks[name] if masks is not None else None)
        for name in sorted(visuals)
    ]


def discover_scenes(root: str | Path, *, require_masks: bool = True) -> list[Scene]:
    """The scenes of a scene-layout folder (``visual/``, ``ir/``, ``masks/``), matched by stem.

    Parameters
    ----------
    root : folder holding ``visual/``, ``ir/`` and (when ``require_masks``) ``masks/``
    require_masks : whether every scene must have a mask; without it ``masks/`` is not read and
        every scene's ``mask`` is None

    Returns
    -------
    list of :class:`Scene`, sorted by name.

    Raises
    ------
    SceneError
        A missing ``root`` or sub-folder, and every problem :func:`pair_scene_folders` finds.
    """
    root = Path(root)
    needed = ["visual", "ir"] + (["masks"] if require_masks else [])
    if not root.is_dir():
        raise SceneError(
            f"scene folder {root} does not exist; expected a folder with "
            + ", ".join(f"{name}/" for name in needed)
        )
    missing = [name for name in needed if not (root / name).is_dir()]
    if missing:
        raise SceneError(
            f"scene folder {root} lacks {', '.join(m + '/' for m in missing)}; the scene layout is "
            "visual/<name>, ir/<name>, masks/<name> (single-channel PNG, non-zero = vegetation)"
        )
    return pair_scene_folders(
        root / "visual", root / "ir", root / "masks" if require_masks else None
    )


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
                f"scene {scene.name}: visual {scene.visual} ({width}x{height}) and IR {scene.ir} "
                f"({ir.shape[1]}x{ir.shape[0]}, width x height) differ in size; register the "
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
                f"scene {scene.name}: visual {scene.visual} ({width}x{height}) and mask "
                f"{scene.mask} ({mask.shape[1]}x{mask.shape[0]}, width x height) differ in size; "
                "masks must cover the visual frame"
            )
    return LoadedScene(scene.name, visual, ir, mask)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an image as PNG, atomically (missing parent folders are created).

    Parameters
    ----------
    path : destination file
    image : (H, W) grey or (H, W, 3) **RGB** image, uint8 or uint16 (the one channel order of the
        kit's arrays; it is turned into OpenCV's BGR here)

    Returns
    -------
    ``path``.

    Raises
    ------
    ValueError
        An image of another shape, or one OpenCV cannot encode as PNG.
    """
    image = np.asarray(image)
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
        raise ValueError(
            f"{path}: cannot write an image of shape {image.shape} as PNG; expected (H, W) grey "
            "or (H, W, 3) RGB"
        )
    if image.ndim == 3:
        image = image[:, :, ::-1]  # RGB -> OpenCV's BGR
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise ValueError(f"could not encode an image of shape {image.shape} as PNG for {path}")
    return write_bytes_atomic(path, encoded.tobytes())


def write_scene(
    root: str | Path,
    name: str,
    visual_rgb: np.ndarray,
    ir: np.ndarray,
    mask: np.ndarray | None = None,
) -> Scene:
    """Write one scene in the scene layout (``visual/``, ``ir/``, ``masks/`` PNG files named ``name``).

    Parameters
    ----------
    root : scene-layout folder (created)
    name : file stem
    visual_rgb : (H, W, 3) uint8 RGB frame
    ir : (H, W) uint8 or uint16 IR frame, written as it is
    mask : (H, W) uint8 mask (non-zero = vegetation, or class ids), optional

    Returns
    -------
    the :class:`Scene` of the files written.

    Raises
    ------
    ValueError
        Frames of other dtypes, shapes or sizes.
    """
    root = Path(root)
    if visual_rgb.dtype != np.uint8 or visual_rgb.ndim != 3 or visual_rgb.shape[2] != 3:
        raise ValueError(
            f"scene {name}: visual must be (H, W, 3) uint8 RGB, got {visual_rgb.shape} {visual_rgb.dtype}"
        )
    if ir.ndim != 2 or ir.shape != visual_rgb.shape[:2] or ir.dtype not in (np.uint8, np.uint16):
        raise ValueError(
            f"scene {name}: IR must be (H, W) uint8/uint16 of the visual's size, got {ir.shape} {ir.dtype}"
        )
    if mask is not None and (mask.shape != ir.shape or mask.dtype != np.uint8):
        raise ValueError(
            f"scene {name}: mask must be (H, W) uint8 of the visual's size, got {mask.shape} {mask.dtype}"
        )
    scene = Scene(
        name,
        root / "visual" / f"{name}.png",
        root / "ir" / f"{name}.png",
        root / "masks" / f"{name}.png" if mask is not None else None,
    )
    write_png(scene.visual, visual_rgb)
    write_png(scene.ir, ir)
    if mask is not None:
        write_png(scene.mask, mask)
    return scene


@contextmanager
def staged_folder(out: str | Path, *, replace: bool) -> Iterator[Path]:
    """Yield an empty folder beside ``out`` to fill; on success it takes ``out``'s place at once.

    A reader (or a crash) never sees a half-written ``out``: the folder is built under a hidden
    temporary name in ``out``'s parent (same file system) and renamed onto ``out`` when the
    ``with`` body ends without error; on any error (``KeyboardInterrupt`` included) it is removed
    and ``out`` is left as it was.

    Parameters
    ----------
    out : the folder to create or replace (missing parent folders are created)
    replace : replace an existing ``out``; it is moved aside first and removed only once the new
        folder is in place (put back if the rename fails). Without it an existing empty ``out`` is
        replaced and a non-empty one makes the rename fail with ``FileExistsError``.

    Yields
    ------
    Path
        The staging folder, mode 0755 like a folder made with ``mkdir``.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    os.chmod(staging, 0o755)  # mkdtemp makes it private
    try:
        yield staging
        _swap_folder(staging, out, replace=replace)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise


def _swap_folder(staging: Path, out: Path, *, replace: bool) -> None:
    old = None
    if out.exists():
        if replace:
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.replaced-", dir=out.parent))
            os.replace(out, old / out.name)
        elif out.is_dir() and not any(out.iterdir()):
            out.rmdir()
    try:
        os.replace(staging, out)
    except OSError as error:
        if old is not None and not out.exists():
            os.replace(old / out.name, out)  # put the replaced folder back
        if old is None and out.exists():
            raise FileExistsError(
                f"{out} exists and is not empty (another process may have made it meanwhile); "
                "the new folder was discarded"
            ) from error
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)


def overlay(
    visual_rgb: np.ndarray, mask: np.ndarray | None, truth: np.ndarray | None = None
) -> np.ndarray:
    """The vegetation mask drawn over the visual frame.

    Parameters
    ----------
    visual_rgb : (H, W, 3) uint8 RGB frame
    mask : (H, W) bool predicted vegetation, or None to draw ``truth`` alone
    truth : (H, W) bool ground-truth vegetation, optional

    Returns
    -------
    (H, W, 3) uint8 RGB:

    - ``mask`` alone: the frame with vegetation tinted green (``TINT``, weight ``TINT_ALPHA``);
    - ``mask`` and ``truth``: the frame dimmed to ``DIM``, true positives ``COLOURS["tp"]``
      (green), false positives ``COLOURS["fp"]`` (red), missed vegetation ``COLOURS["fn"]`` (blue);
    - ``truth`` alone: the dimmed frame with the true vegetation white.

    Raises
    ------
    ValueError
        Neither ``mask`` nor ``truth`` given.
    """
    if mask is None and truth is None:
        raise ValueError("overlay needs a mask, a ground truth or both; got neither")
    if truth is None:
        out = visual_rgb.astype(np.float32).copy()
        out[mask] = (1.0 - TINT_ALPHA) * out[mask] + TINT_ALPHA * np.float32(TINT)
        return np.clip(out + 0.5, 0, 255).astype(np.uint8)
    panel = (visual_rgb.astype(np.float32) * DIM).astype(np.uint8)
    if mask is None:
        panel[truth] = (255, 255, 255)
        return panel
    panel[mask & truth] = COLOURS["tp"]
    panel[mask & ~truth] = COLOURS["fp"]
    panel[~mask & truth] = COLOURS["fn"]
    return panel
