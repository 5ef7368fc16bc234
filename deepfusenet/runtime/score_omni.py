"""Score the runtime's masks of O-D donut frames against the donuts' ground-truth masks.

The runtime (``python -m deepfusenet.runtime ... --geometry geometry.json``) unwraps each donut
to a panorama and writes ``<name>_mask.png`` of the panorama. Here each ground-truth donut mask
is unwrapped with the same geometry and panorama shape (nearest neighbour: labels are not
blended), and the two are compared pixel by pixel; the pooled TPR, FPR, precision, IoU and F1
over all frames are printed, with each frame's IoU::

    python -m deepfusenet.runtime --model M.onnx --visual omni/visual --thermal omni/ir \\
        --geometry omni/geometry.json --panorama 240,640 --out OUT
    python -m deepfusenet.runtime.score_omni --predicted OUT --masks omni/masks \\
        --geometry omni/geometry.json --panorama 240,640

Exit status 0 scored, 2 bad input (a frame without its runtime mask, sizes that disagree).
NumPy and OpenCV only.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from preprocessing import metrics, omni
from preprocessing.image_io import images_by_stem
from preprocessing.scene_io import read_mask


def read_geometry(path: Path) -> dict:
    """``geometry.json``: one ``{center, r_inner, r_outer}``, or one per frame name."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as error:
        raise ValueError(f"geometry file {path} is not readable JSON: {error}") from None


def unwrapped_truth(mask: np.ndarray, geometry: dict, panorama: Sequence[int]) -> np.ndarray:
    """(H, W) bool panorama of a donut mask, unwrapped as the runtime unwraps its frames."""
    maps = omni.unwrap_maps(geometry["center"], geometry["r_inner"], geometry["r_outer"], panorama)
    labels = mask.astype(np.uint8)
    return omni.unwrap(labels, maps, interpolation=cv2.INTER_NEAREST) > 0


def score_folder(
    predicted: Path, masks: Path, geometry: dict, panorama: Sequence[int]
) -> tuple[dict[str, float], list[tuple[str, float]]]:
    """Pooled metrics and per-frame IoU of the runtime's masks against the donut masks.

    Parameters
    ----------
    predicted : the runtime's ``--out`` folder (``<name>_mask.png``, 255 = vegetation)
    masks : folder of donut ground-truth masks (``<name>.png``, non-zero = vegetation)
    geometry : one geometry, or ``{name: geometry}`` (the file the runtime was given)
    panorama : (rows, columns) the runtime unwrapped to

    Raises
    ------
    ValueError
        No masks, a frame without geometry or without its runtime mask, a runtime mask whose
        size is not the panorama's.
    """
    truths_by_name, _ = images_by_stem(masks)
    if not truths_by_name:
        raise ValueError(f"{masks} holds no masks")
    preds, truths, per_frame = [], [], []
    for name, path in sorted(truths_by_name.items()):
        frame_geometry = geometry if "center" in geometry else geometry.get(name)
        if frame_geometry is None:
            raise ValueError(f"the geometry has no entry for frame {name!r}")
        mask_path = predicted / f"{name}_mask.png"
        if not mask_path.is_file():
            raise ValueError(f"{mask_path} is missing: run the runtime on {name} first")
        pred = read_mask(mask_path)
        truth = unwrapped_truth(read_mask(path), frame_geometry, panorama)
        if pred.shape != truth.shape:
            raise ValueError(
                f"{mask_path} is {pred.shape[1]}x{pred.shape[0]} but the panorama is "
                f"{truth.shape[1]}x{truth.shape[0]}; pass the runtime's --panorama"
            )
        preds.append(pred)
        truths.append(truth)
        per_frame.append((name, metrics.pooled_metrics([pred], [truth])["iou"]))
    return metrics.pooled_metrics(preds, truths), per_frame


def _shape(text: str) -> tuple[int, int]:
    try:
        rows, cols = (int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--panorama expects 'rows,cols', got {text!r}") from None
    return rows, cols


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point (module docstring)."""
    parser = argparse.ArgumentParser(prog="python -m deepfusenet.runtime.score_omni")
    parser.add_argument("--predicted", required=True, type=Path, help="the runtime's --out")
    parser.add_argument("--masks", required=True, type=Path, help="donut ground-truth masks")
    parser.add_argument("--geometry", required=True, type=Path, help="geometry.json")
    parser.add_argument(
        "--panorama", type=_shape, default=omni.PANORAMA_SHAPE, help="rows,cols (the runtime's)"
    )
    args = parser.parse_args(argv)
    try:
        pooled, per_frame = score_folder(
            args.predicted, args.masks, read_geometry(args.geometry), args.panorama
        )
    except ValueError as error:
        print(f"score_omni: error: {error}", file=sys.stderr)
        return 2
    for name, iou in per_frame:
        print(f"{name}: IoU {iou:.4f}")
    print(
        f"pooled over {len(per_frame)} O-D frames: IoU {pooled['iou']:.4f}  TPR {pooled['tpr']:.4f}"
        f"  FPR {pooled['fpr']:.4f}  precision {pooled['precision']:.4f}  F1 {pooled['f1']:.4f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
