"""A real, small two-stream classification set: CWFID crop / weed / soil patch pairs, split by image.

Source: ``../shared/data/cwfid`` (images 001-020, see its ``README.md``): ``images/NNN_image.png``
red + NIR composites (R = B = red, G = near-infrared), ``masks/NNN_mask.png`` (0 = vegetation,
255 = soil) and ``annotations/NNN_annotation.png``, the plant type of every vegetation pixel
inside an annotated plant: green (0, 255, 0) = crop, red (255, 0, 0) = weed, black elsewhere
(``NNN_annotation.yaml`` holds the same plants as polygons; the PNG, already intersected with the
vegetation mask, is what is read here).

Steps (all inside a staging folder beside ``OUT``, moved into place only when complete):

1. ``OUT/scenes/``: each image in the scene layout, shrunk by ``scale`` like
   :func:`deepfusenet.scenes.cwfid_experiment.read_cwfid_image` (``visual`` = the composite as
   it is, ``ir`` = its NIR channel as 8-bit grey) with a class-id mask (:data:`CLASS_IDS`):
   0 = soil, 1 = crop, 2 = weed, 3 = vegetation that no annotation names.
2. ``OUT/images``, ``OUT/IRimages``, ``OUT/patches.json``: the scenes cut into ``window`` x
   ``window`` pairs by :func:`deepfusenet.scenes.scene_patches.build_patches`, each labelled by
   the class covering most of its central ``label_region`` x ``label_region`` pixels, windows
   whose winner covers less than ``min_purity`` of that centre dropped, and windows whose centre
   is mostly unannotated vegetation left out. At most ``max_per_class`` windows per class and
   split are kept (a seeded random choice), so the classes are roughly balanced.

Classes: ``crop``, ``weed``, ``non_vegetation`` (soil). Three, not two: the soil class makes the
run's image-level vegetation TPR/FPR meaningful (train.py's default vegetation classes are all
but ``non_vegetation``, i.e. crop and weed) and it is what a sliding window mostly sees in a field.

Splits are by image, never by patch (:data:`SPLIT`: train 001-014, val 015-017, test 018-020,
the split of :mod:`deepfusenet.scenes.cwfid_experiment`), so no image has windows in two splits.

CLI::

    python -m deepfusenet.data.cwfid_pairs --out data/cwfid_pairs [--source DIR --scale 0.5
        --window 48 --stride 16 --label-region 16 --min-purity 0.6 --max-per-class 200,60,60
        --overwrite]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from deepfusenet.data.dataset import discover
from deepfusenet.scenes.cwfid_experiment import CWFID, SPLIT, read_cwfid_image, scaled_size
from deepfusenet.scenes.scene_patches import MANIFEST, build_patches, parse_split_spec
from preprocessing.atomic_io import write_json_atomic
from preprocessing.scene_io import staged_folder, write_scene

NON_VEGETATION = "non_vegetation"
UNANNOTATED = "unannotated_vegetation"
#: Mask ids of the scenes: soil, the two annotated plant types, vegetation no annotation names.
CLASS_IDS = {0: NON_VEGETATION, 1: "crop", 2: "weed", 3: UNANNOTATED}
#: Annotation PNG colours (RGB) -> mask id.
ANNOTATION_COLOURS = {(0, 255, 0): 1, (255, 0, 0): 2}
IMAGES = tuple(f"{number:03d}" for number in range(1, 21))
SCENES = "scenes"
DEFAULTS = {
    "scale": 0.5,
    "window": 48,
    "stride": 16,
    "label_region": 16,
    "min_purity": 0.6,
    "max_per_class": {"train": 200, "val": 60, "test": 60},
    "seed": 0,
}


def read_class_ids(source: Path, name: str) -> np.ndarray:
    """The class-id mask of one CWFID image at full resolution (ids of :data:`CLASS_IDS`).

    Parameters
    ----------
    source : the CWFID folder (``masks/``, ``annotations/``)
    name : the image number as in the file names, e.g. ``"001"``

    Returns
    -------
    (H, W) uint8 ndarray: 0 soil, 1 crop, 2 weed, 3 vegetation outside every annotated plant.
    An annotated pixel keeps its plant type even where the vegetation mask says soil.

    Raises
    ------
    ValueError
        A missing or unreadable mask or annotation, sizes that differ, or an annotation colour
        other than black, green (crop) and red (weed); the message names the file.
    """
    mask_path = source / "masks" / f"{name}_mask.png"
    annotation_path = source / "annotations" / f"{name}_annotation.png"
    mask = cv2.imread(str(mask_path), cv2.IMREAD_GRAYSCALE)
    annotation = cv2.imread(str(annotation_path), cv2.IMREAD_COLOR)
    if mask is None or annotation is None:
        raise ValueError(
            f"CWFID mask {mask_path} or annotation {annotation_path} is missing or unreadable; "
            f"see {source / 'README.md'}"
        )
    if annotation.shape[:2] != mask.shape:
        raise ValueError(
            f"{annotation_path} is {annotation.shape[:2]}, its mask {mask_path} {mask.shape}"
        )
    rgb = annotation[:, :, ::-1]
    ids = np.where(mask == 0, 3, 0).astype(np.uint8)
    known = np.all(rgb == 0, axis=2)
    for colour, class_id in ANNOTATION_COLOURS.items():
        here = np.all(rgb == colour, axis=2)
        ids[here] = class_id
        known |= here
    if not known.all():
        odd = np.unique(rgb[~known].reshape(-1, 3), axis=0)[:3].tolist()
        raise ValueError(
            f"{annotation_path} holds colours {odd} besides black, green (crop) and red (weed); "
            "is it a CWFID annotation?"
        )
    return ids


def write_cwfid_scenes(
    source: Path, scenes: Path, names: tuple[str, ...] = IMAGES, *, scale: float = 1.0
) -> list[str]:
    """Write CWFID images in the scene layout with class-id masks (module docstring, step 1).

    Returns
    -------
    the scene names written (``001`` ...).

    Raises
    ------
    ValueError
        See :func:`read_class_ids` and :func:`~deepfusenet.scenes.cwfid_experiment.read_cwfid_image`.
    """
    for name in names:
        visual, nir, _ = read_cwfid_image(source, name, scale=scale)
        ids = read_class_ids(source, name)
        if scale < 1:
            ids = cv2.resize(ids, scaled_size(ids.shape, scale), interpolation=cv2.INTER_NEAREST)
        write_scene(scenes, name, visual, nir, ids)
    return list(names)


def parse_max_per_class(text: str) -> dict[str, int]:
    """``200,60,60`` -> ``{"train": 200, "val": 60, "test": 60}``; one number caps every split.

    Raises
    ------
    ValueError
        Not one or three positive integers.
    """
    try:
        values = [int(part) for part in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (1, 3) or min(values, default=0) < 1:
        raise ValueError(
            f"--max-per-class {text!r}: give one positive integer, or three for train,val,test "
            "(e.g. 200,60,60)"
        )
    return dict(
        zip(("train", "val", "test"), values * 3 if len(values) == 1 else values, strict=True)
    )


def build_cwfid_pairs(
    out: str | Path,
    *,
    source: str | Path = CWFID,
    split: str = SPLIT,
    scale: float = DEFAULTS["scale"],
    window: int = DEFAULTS["window"],
    stride: int = DEFAULTS["stride"],
    label_region: int = DEFAULTS["label_region"],
    min_purity: float = DEFAULTS["min_purity"],
    max_per_class: dict[str, int] | None = None,
    seed: int = DEFAULTS["seed"],
    overwrite: bool = False,
) -> dict:
    """Build the CWFID patch-pair dataset in the plants18 layout (see module docstring).

    Parameters
    ----------
    out : dataset folder to create
    source : the CWFID folder (images 001-020 with masks and annotations)
    split : images per split, ``train:1-14,val:15-17,test:18-20`` (image numbers)
    scale : shrink factor of the images before windows are cut, in (0, 1]
    window, stride, label_region : window side, step and labelled centre, in shrunk pixels
    min_purity : drop windows whose class covers less than this fraction of their centre
    max_per_class : ``{split: cap}`` of windows per class (None: :data:`DEFAULTS`)
    seed : seed of the capped choice
    overwrite : replace an existing ``out``

    Returns
    -------
    dict : ``patches.json`` as written, with ``source`` (the CWFID folder, images, scale, class
    ids) and ``scenes`` (``OUT/scenes``).

    Raises
    ------
    ValueError
        A missing CWFID file, an unreadable annotation, a bad split or setting (the message
        says which), an existing non-empty ``out`` without ``overwrite``;
        :class:`~deepfusenet.data.dataset.DatasetError` when the windows kept leave a split
        without some class (``out`` is then not written).
    """
    out, source = Path(out), Path(source)
    if not (source / "annotations").is_dir():
        raise ValueError(
            f"--source {source} has no annotations/ folder; pass the CWFID folder "
            "(../shared/data/cwfid: images/, masks/, annotations/)"
        )
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ValueError(
            f"output folder {out} exists and is not empty; choose another --out or pass --overwrite"
        )
    caps = dict(DEFAULTS["max_per_class"] if max_per_class is None else max_per_class)
    splits = parse_split_spec(split, list(IMAGES))
    used = tuple(name for name in IMAGES if any(name in members for members in splits.values()))
    with staged_folder(out, replace=overwrite) as staging:
        scenes = staging / SCENES
        write_cwfid_scenes(source, scenes, used, scale=scale)
        pairs = staging / "pairs"
        manifest = build_patches(
            scenes,
            pairs,
            window=window,
            stride=stride,
            splits=splits,
            class_ids=CLASS_IDS,
            min_purity=min_purity,
            label_region=label_region,
            max_per_class=caps,
            seed=seed,
            drop_classes=(UNANNOTATED,),
        )
        for part in ("images", "IRimages"):
            (pairs / part).rename(staging / part)
        (pairs / MANIFEST).unlink()
        pairs.rmdir()
        manifest["scenes"] = str((out / SCENES).resolve())
        manifest["source"] = {
            "dataset": "CWFID (Haug & Ostermann 2014, doi 10.1007/978-3-319-16220-1_8)",
            "path": str(source.resolve()),
            "images": list(used),
            "scale": scale,
            "visual": "the red + NIR composite as it is (R = B = red, G = NIR)",
            "ir": "the composite's G channel (near-infrared), 8-bit grey",
            "mask_ids": {str(k): v for k, v in CLASS_IDS.items()},
            "split": split,
        }
        write_json_atomic(staging / MANIFEST, manifest, indent=2)
        discover(staging)  # every split has every class, every pair its partner, or nothing moves
    return manifest


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.data.cwfid_pairs",
        description=(
            "CWFID crop / weed / soil patch pairs (red+NIR composite + NIR), split by image, in "
            "the plants18 layout that train.py --data reads."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", required=True, type=Path, help="dataset folder to create")
    parser.add_argument("--source", type=Path, default=CWFID, help="the CWFID folder")
    parser.add_argument("--split", default=SPLIT, help="image numbers per split")
    parser.add_argument("--scale", type=float, default=DEFAULTS["scale"], help="shrink factor")
    parser.add_argument("--window", type=int, default=DEFAULTS["window"], help="pixels")
    parser.add_argument("--stride", type=int, default=DEFAULTS["stride"], help="pixels")
    parser.add_argument(
        "--label-region",
        type=int,
        default=DEFAULTS["label_region"],
        help="label windows by their central N x N pixels",
    )
    parser.add_argument(
        "--min-purity",
        type=float,
        default=DEFAULTS["min_purity"],
        help="drop windows whose class covers less than this fraction of the centre",
    )
    parser.add_argument(
        "--max-per-class",
        default=",".join(str(v) for v in DEFAULTS["max_per_class"].values()),
        help="windows kept per class: train,val,test (or one number for all)",
    )
    parser.add_argument("--seed", type=int, default=DEFAULTS["seed"])
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 on a user error, message on stderr)."""
    args = build_parser().parse_args(argv)
    try:
        manifest = build_cwfid_pairs(
            args.out,
            source=args.source,
            split=args.split,
            scale=args.scale,
            window=args.window,
            stride=args.stride,
            label_region=args.label_region,
            min_purity=args.min_purity,
            max_per_class=parse_max_per_class(args.max_per_class),
            seed=args.seed,
            overwrite=args.overwrite,
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: pairs per split and class {json.dumps(manifest['counts'])}")
    print(
        f"images per split {json.dumps(manifest['splits'])}; check: python train.py --check-data --data {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
