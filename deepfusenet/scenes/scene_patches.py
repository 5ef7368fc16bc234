"""Labelled scenes to a plants18-layout patch dataset: users label scenes, not patches.

A scene folder has the scene layout of ``../shared/GUIDE.md``: ``visual/<name>``, ``ir/<name>``,
``masks/<name>`` (single-channel PNG, non-zero = vegetation), matched by file stem. This module cuts
every scene into square windows, labels each window by its mask and writes the pairs to
``OUT/images/<split>/<class>/`` and ``OUT/IRimages/<split>/<class>/`` (PNG), plus
``OUT/patches.json`` saying which scene went to which split and how many windows each class got.

Labels
------
- Binary masks (the default): a window is ``vegetation`` when more than half of its pixels are
  non-zero in the mask, else ``non_vegetation`` (exactly half counts as ``non_vegetation``).
- Masks carrying class ids (``--class-ids``): each pixel value is a class id and a window takes the
  id that covers most of its pixels (a tie goes to the smaller id). Ids map to names by
  ``--class-names 0=non_vegetation,1=grass,2=trees``; without it id 0 is ``non_vegetation`` and id
  ``k`` is ``class_k``. An id found in a mask but absent from ``--class-names`` is an error.
- ``--label-region K`` labels a window by its central K x K pixels instead of all of it (a
  window then says what is at its centre). ``patches.json`` records it; training copies it into
  ``run.json`` and export into the ONNX metadata, and scene masks and the robot runtime pool such a
  model's answers over the same centres (masks at the resolution of the stride) without being
  told again.
- ``--min-purity P`` drops windows whose winning class covers less than the fraction ``P`` of the
  window (mixed windows teach the network little and blur its decision).

Splits are made by scene, never by patch, so no scene's windows are in two splits:
``--split train:1-14,val:15-17,test:18-20`` selects scenes by the number in their name (the last run
of digits: ``003`` and ``scene_003`` are scene 3) or by exact name (``train:a,b,val:c``);
``--split-fractions 0.7,0.15,0.15`` shuffles the sorted scene names with ``--seed`` and cuts them.

Thermal patches are cut from the thermal frame normalised once per scene
(:func:`preprocessing.image_io.read_thermal`) and written as 8-bit grey, so a 16-bit frame is
stretched over the whole scene, as at inference, not per patch.

``--registration reg.json`` (from ``python -m preprocessing.register``) warps every thermal frame
onto its visual frame before windows are cut
(:func:`preprocessing.registration_file.load_registered_scene`; an O-D rig's frames and binary
masks are unwrapped to its panorama first), so a window's two patches show the same ground.
``patches.json`` then records the registration applied (``registration``: file, model, matrix).

The dataset is built in a temporary folder beside ``OUT`` and moved into place only when complete;
an existing ``OUT`` is replaced only with ``--overwrite``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from deepfusenet.runtime.windows import extract_windows, window_origins
from preprocessing.image_io import read_mask_ids, resize_square
from preprocessing.registration_file import Registration, load_registered_scene, read_registration
from preprocessing.scene_io import Scene, discover_scenes, load_scene, staged_folder, write_png

SPLITS = ("train", "val", "test")
VEGETATION = "vegetation"
NON_VEGETATION = "non_vegetation"
MANIFEST = "patches.json"


def scene_numbers(names: list[str]) -> dict[str, int]:
    """The number of each scene name: its last run of digits (``scene_003`` -> 3); names without one are left out."""
    numbers = {}
    for name in names:
        runs = re.findall(r"\d+", name)
        if runs:
            numbers[name] = int(runs[-1])
    return numbers


def parse_split_spec(spec: str, names: list[str]) -> dict[str, list[str]]:
    """Scenes per split from ``train:1-14,val:15-17,test:18-20`` (numbers, ranges or exact names).

    Parameters
    ----------
    spec : comma-separated selectors; ``split:`` starts a split's list, later selectors without a
        colon add to it. A selector is a number ``n``, an inclusive range ``a-b`` (matched against
        :func:`scene_numbers`), or an exact scene name.
    names : the scene names available

    Returns
    -------
    dict split -> sorted scene names (only splits named in ``spec``).

    Raises
    ------
    ValueError
        Unknown split names, a selector before any split, a selector matching no scene, a number
        shared by two scenes, or a scene selected by two splits.
    """
    numbers = scene_numbers(names)
    by_number: dict[int, list[str]] = {}
    for name, number in numbers.items():
        by_number.setdefault(number, []).append(name)
    chosen: dict[str, list[str]] = {}
    owner: dict[str, str] = {}
    current: str | None = None
    for raw in spec.split(","):
        token = raw.strip()
        if not token:
            continue
        if ":" in token:
            current, token = (part.strip() for part in token.split(":", 1))
            if current not in SPLITS:
                raise ValueError(
                    f"--split names split {current!r}; expected one of {', '.join(SPLITS)} (e.g. train:1-14,val:15-17,test:18-20)"
                )
            chosen.setdefault(current, [])
            if not token:
                continue
        if current is None:
            raise ValueError(
                f"--split {spec!r}: selector {token!r} comes before any 'split:'; write e.g. train:1-14"
            )
        if token in names:
            selected = [token]
        else:
            match = re.fullmatch(r"(\d+)(?:-(\d+))?", token)
            if match is None:
                raise ValueError(
                    f"--split selector {token!r} is neither a scene name nor a number or range a-b; scenes: {', '.join(names[:10])}{' ...' if len(names) > 10 else ''}"
                )
            low = int(match.group(1))
            high = int(match.group(2) or low)
            if high < low:
                raise ValueError(f"--split range {token!r} runs backwards; write {high}-{low}")
            selected = []
            for number in range(low, high + 1):
                holders = by_number.get(number, [])
                if len(holders) > 1:
                    raise ValueError(
                        f"--split number {number} matches several scenes ({', '.join(holders)}); select them by name"
                    )
                selected += holders
            if not selected:
                raise ValueError(
                    f"--split selector {token!r} matches no scene; scene numbers run {min(by_number, default='-')}..{max(by_number, default='-')}"
                )
        for name in selected:
            if name in owner and owner[name] != current:
                raise ValueError(
                    f"scene {name!r} is selected by both {owner[name]} and {current}; a scene must be in one split only"
                )
            if name not in owner:
                owner[name] = current
                chosen[current].append(name)
    return {split: sorted(members) for split, members in chosen.items()}


def split_by_fractions(
    names: list[str], fractions: list[float], seed: int = 0
) -> dict[str, list[str]]:
    """Shuffle ``names`` with ``seed`` and cut them into train/val/test by ``fractions``.

    Every split with a positive fraction gets at least one scene; the rounding remainder goes to
    train.

    Raises
    ------
    ValueError
        Not 2 or 3 non-negative fractions summing to 1, or fewer scenes than non-empty splits.
    """
    if (
        len(fractions) not in (2, 3)
        or any(f < 0 for f in fractions)
        or abs(sum(fractions) - 1) > 1e-6
    ):
        raise ValueError(
            f"--split-fractions {fractions} must be 2 or 3 non-negative numbers summing to 1 (train,val[,test]), e.g. 0.7,0.15,0.15"
        )
    wanted = [i for i, f in enumerate(fractions) if f > 0]
    if len(names) < len(wanted):
        raise ValueError(
            f"{len(names)} scene(s) cannot fill {len(wanted)} splits: splits are made by scene, so each needs at least one"
        )
    order = sorted(names)
    np.random.default_rng(seed).shuffle(order)
    counts = [max(1, int(round(f * len(order)))) if f > 0 else 0 for f in fractions]
    while sum(counts) > len(order):
        largest = int(np.argmax(counts))
        counts[largest] -= 1
    counts[0] += len(order) - sum(counts)
    result, start = {}, 0
    for split, count in zip(SPLITS, counts, strict=False):
        if count:
            result[split] = sorted(order[start : start + count])
        start += count
    return result


def parse_class_names(text: str) -> dict[int, str]:
    """``0=non_vegetation,1=grass`` -> {0: 'non_vegetation', 1: 'grass'}.

    Raises
    ------
    ValueError
        An item that is not ``id=name``, a repeated id or name.
    """
    mapping: dict[int, str] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        match = re.fullmatch(r"(\d+)\s*=\s*([A-Za-z0-9_\-]+)", item)
        if match is None:
            raise ValueError(
                f"--class-names item {item!r} is not id=name (e.g. 0=non_vegetation,1=grass,2=trees)"
            )
        class_id, name = int(match.group(1)), match.group(2)
        if class_id in mapping or name in mapping.values():
            raise ValueError(f"--class-names repeats id {class_id} or name {name!r}")
        mapping[class_id] = name
    if not mapping:
        raise ValueError(
            "--class-names is empty; give id=name pairs, e.g. 0=non_vegetation,1=grass"
        )
    return mapping


def label_windows(
    mask_windows: np.ndarray, *, class_ids: dict[int, str] | None = None, source: str = "mask"
) -> tuple[list[str], np.ndarray]:
    """Label windows by the class covering most of their pixels.

    Parameters
    ----------
    mask_windows : (N, w, w) integer ndarray, windows cut from one mask
    class_ids : None for binary masks (non-zero = vegetation), else id -> class name
    source : name for error messages (the mask file)

    Returns
    -------
    names : list of N class names
    purity : (N,) float64, the fraction of each window covered by its winning class

    Raises
    ------
    ValueError
        ``class_ids`` is given and a window holds an id it does not name.
    """
    flat = mask_windows.reshape(len(mask_windows), -1)
    if class_ids is None:
        vegetation_share = (flat != 0).mean(axis=1)
        is_vegetation = vegetation_share > 0.5
        names = [VEGETATION if v else NON_VEGETATION for v in is_vegetation]
        return names, np.where(is_vegetation, vegetation_share, 1.0 - vegetation_share)
    present = np.unique(flat)
    unknown = sorted(int(v) for v in present if int(v) not in class_ids)
    if unknown:
        raise ValueError(
            f"{source} holds class id(s) {unknown} that --class-names does not name (named: {sorted(class_ids)})"
        )
    ids = np.array(sorted(class_ids), dtype=np.int64)
    counts = np.stack([(flat == i).sum(axis=1) for i in ids], axis=1)
    winners = counts.argmax(axis=1)
    purity = counts[np.arange(len(flat)), winners] / flat.shape[1]
    return [class_ids[int(ids[w])] for w in winners], purity


def _auto_class_ids(scenes: list[Scene]) -> dict[int, str]:
    ids: set[int] = set()
    for scene in scenes:
        ids.update(int(v) for v in np.unique(read_mask_ids(scene.mask)))
    return {i: (NON_VEGETATION if i == 0 else f"class_{i}") for i in sorted(ids | {0})}


def build_patches(
    scenes_root: str | Path,
    out: str | Path,
    *,
    window: int,
    stride: int,
    splits: dict[str, list[str]],
    class_ids: dict[int, str] | None = None,
    min_purity: float = 0.0,
    label_region: int | None = None,
    max_per_class: int | dict[str, int] | None = None,
    patch_size: int | None = None,
    seed: int = 0,
    overwrite: bool = False,
    registration: Registration | None = None,
    drop_classes: tuple[str, ...] = (),
) -> dict:
    """Cut labelled scenes into a plants18-layout patch dataset (see module docstring).

    Parameters
    ----------
    scenes_root : scene-layout folder (visual/, ir/, masks/)
    out : dataset folder to create (``images/``, ``IRimages/``, ``patches.json``)
    window, stride : window side and step in scene pixels
    splits : split -> scene names (from :func:`parse_split_spec` or :func:`split_by_fractions`)
    class_ids : None for binary masks, else mask id -> class name
    min_purity : drop windows whose winning class covers less than this fraction (0..1)
    label_region : label each window by its central ``label_region x label_region`` pixels only
        (None: the whole window), recorded in ``patches.json`` for the models trained on it
    max_per_class : keep at most this many windows per class and split (seeded random choice);
        a dict gives the number per split (a split it does not name is not capped)
    patch_size : resize written patches to this side (None: keep ``window``)
    seed : seed of the ``max_per_class`` choice
    overwrite : replace an existing ``out``
    registration : warp each thermal frame onto its visual frame before cutting
        (:func:`preprocessing.registration_file.read_registration`); None: the frames as stored
    drop_classes : class names whose windows are left out (e.g. pixels of unknown class), listed
        in ``patches.json`` as ``dropped_classes`` when given

    Returns
    -------
    manifest : dict written to ``out/patches.json`` (scenes per split, class counts, settings).

    Raises
    ------
    ValueError
        Bad scenes (see :func:`discover_scenes`), unknown scene names in ``splits``, a scene smaller
        than the window, a mask/visual/IR size mismatch, an existing ``out`` without ``overwrite``;
        frames other than those registered, or class ids with an O-D rig's registration.
    """
    out = Path(out)
    if window <= 0 or stride <= 0:
        raise ValueError(
            f"--window ({window}) and --stride ({stride}) must be positive pixel counts"
        )
    if label_region is not None and not 0 < label_region <= window:
        raise ValueError(f"--label-region {label_region} must lie in 1..--window ({window})")
    inset = (window - label_region) // 2 if label_region else 0
    region = label_region or window
    if not 0.0 <= min_purity <= 1.0:
        raise ValueError(f"--min-purity {min_purity} must lie in [0, 1]")
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ValueError(
            f"output folder {out} exists and is not empty; choose another --out or pass --overwrite"
        )
    scenes = {scene.name: scene for scene in discover_scenes(scenes_root)}
    unknown = sorted({n for members in splits.values() for n in members} - set(scenes))
    if unknown:
        raise ValueError(f"split names scene(s) {unknown} that {scenes_root} does not hold")
    if "train" not in splits or not splits["train"]:
        raise ValueError(
            "no scene is in the train split; give --split train:... or --split-fractions"
        )
    unwraps = registration is not None and registration.omni is not None
    if unwraps and class_ids is not None:
        raise ValueError(
            f"--registration {registration.path} unwraps O-D frames and --class-ids masks are not "
            "unwrapped; use binary masks, or register frames already unwrapped"
        )
    rng = np.random.default_rng(seed)
    with staged_folder(out, replace=True) as staging:
        counts: dict[str, dict[str, int]] = {}
        for split, members in splits.items():
            chosen: dict[str, list[tuple[Scene, int, int]]] = {}
            for name in members:
                scene = scenes[name]
                mask = (
                    load_registered_scene(scene, registration).mask.astype(np.uint8)
                    if unwraps  # the mask in the panorama the windows are cut from
                    else read_mask_ids(scene.mask)
                )
                height, width = mask.shape
                origins = (
                    window_origins(height, width, window, stride)
                    if min(height, width) >= window
                    else None
                )
                if origins is None:
                    raise ValueError(
                        f"scene {scene.visual} is {height}x{width}, smaller than --window {window}; choose a smaller window"
                    )
                labels, purity = label_windows(
                    extract_windows(mask, origins + inset, region),
                    class_ids=class_ids,
                    source=str(scene.mask),
                )
                for (row, col), label, pure in zip(origins, labels, purity, strict=True):
                    if pure >= min_purity and label not in drop_classes:
                        chosen.setdefault(label, []).append((scene, int(row), int(col)))
            counts[split] = {}
            for label in sorted(chosen):
                picks = chosen[label]
                cap = max_per_class.get(split) if isinstance(max_per_class, dict) else max_per_class
                if cap is not None and len(picks) > cap:
                    keep = np.sort(rng.choice(len(picks), size=cap, replace=False))
                    picks = [picks[i] for i in keep]
                counts[split][label] = len(picks)
                chosen[label] = picks
            _write_split(staging, split, chosen, window, patch_size, registration)
        class_names = sorted({label for split in counts.values() for label in split})
        manifest = {
            "scenes": str(Path(scenes_root).resolve()),
            "window": window,
            "stride": stride,
            "patch_size": patch_size or window,
            "labels": "binary: vegetation when > 50% of the window is non-zero in the mask"
            if class_ids is None
            else {"class_ids": {str(k): v for k, v in class_ids.items()}, "rule": "majority id"},
            "min_purity": min_purity,
            "label_region": label_region or window,
            "max_per_class": max_per_class,
            "seed": seed,
            "splits": {split: list(members) for split, members in splits.items()},
            "unused_scenes": sorted(set(scenes) - {n for m in splits.values() for n in m}),
            "classes": class_names,
            "counts": counts,
        }
        if drop_classes:
            manifest["dropped_classes"] = sorted(drop_classes)
        if registration is not None:
            document = json.loads(Path(registration.path).read_text(encoding="utf-8"))
            manifest["registration"] = {**registration.summary(), "document": document}
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


def _write_split(
    staging: Path,
    split: str,
    chosen: dict,
    window: int,
    patch_size: int | None,
    registration: Registration | None,
) -> None:
    """Write the chosen windows of one split, reading each scene once."""
    by_scene: dict[str, list[tuple[str, int, int]]] = {}
    scenes: dict[str, Scene] = {}
    for label, picks in chosen.items():
        for scene, row, col in picks:
            by_scene.setdefault(scene.name, []).append((label, row, col))
            scenes[scene.name] = scene
    for name, picks in sorted(by_scene.items()):
        loaded = (
            load_scene(scenes[name])
            if registration is None
            else load_registered_scene(scenes[name], registration)
        )
        visual = loaded.visual
        thermal = np.clip(np.rint(loaded.ir), 0, 255).astype(np.uint8)
        for label, row, col in picks:
            v = visual[row : row + window, col : col + window]
            t = thermal[row : row + window, col : col + window]
            if patch_size:
                v, t = resize_square(v, patch_size), resize_square(t, patch_size)
            stem = f"{name}_r{row:05d}_c{col:05d}.png"
            write_png(staging / "images" / split / label / stem, v)
            write_png(staging / "IRimages" / split / label / stem, t)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.scenes.scene_patches",
        description="Cut labelled scenes (visual/, ir/, masks/) into a plants18-layout patch dataset, split by scene.",
    )
    parser.add_argument("--scenes", required=True, type=Path, help="scene-layout folder")
    parser.add_argument("--out", required=True, type=Path, help="dataset folder to create")
    parser.add_argument("--window", required=True, type=int, help="window side in scene pixels")
    parser.add_argument(
        "--stride", type=int, help="window step in pixels (default: window, no overlap)"
    )
    split = parser.add_mutually_exclusive_group(required=True)
    split.add_argument(
        "--split", help="e.g. train:1-14,val:15-17,test:18-20 (scene numbers or names)"
    )
    split.add_argument(
        "--split-fractions", help="e.g. 0.7,0.15,0.15 of the scenes (shuffled with --seed)"
    )
    labels = parser.add_argument_group("labels")
    labels.add_argument(
        "--class-ids",
        action="store_true",
        help="masks hold class ids, not vegetation/non-vegetation",
    )
    labels.add_argument(
        "--class-names", help="id=name list for --class-ids, e.g. 0=non_vegetation,1=grass,2=trees"
    )
    labels.add_argument(
        "--min-purity",
        type=float,
        default=0.0,
        help="drop windows whose winning class covers less than this fraction",
    )
    labels.add_argument(
        "--label-region",
        type=int,
        help="label windows by their central N x N pixels (default: the whole window)",
    )
    labels.add_argument(
        "--max-per-class", type=int, help="keep at most this many windows per class and split"
    )
    parser.add_argument(
        "--patch-size", type=int, help="resize written patches to this side (default: window)"
    )
    parser.add_argument(
        "--registration",
        type=Path,
        help="reg.json of python -m preprocessing.register: warp thermal frames onto visual ones",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    return parser


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 on a user error, message on stderr)."""
    args = build_parser().parse_args(argv)
    try:
        if args.class_names and not args.class_ids:
            raise ValueError("--class-names needs --class-ids (binary masks need no names)")
        names = [scene.name for scene in discover_scenes(args.scenes)]
        if args.split:
            splits = parse_split_spec(args.split, names)
        else:
            try:
                fractions = [float(f) for f in args.split_fractions.split(",")]
            except ValueError:
                raise ValueError(
                    f"--split-fractions {args.split_fractions!r} must be numbers, e.g. 0.7,0.15,0.15"
                ) from None
            splits = split_by_fractions(names, fractions, args.seed)
        class_ids = None
        if args.class_ids:
            class_ids = (
                parse_class_names(args.class_names)
                if args.class_names
                else _auto_class_ids(discover_scenes(args.scenes))
            )
        manifest = build_patches(
            args.scenes,
            args.out,
            window=args.window,
            stride=args.stride or args.window,
            splits=splits,
            class_ids=class_ids,
            min_purity=args.min_purity,
            label_region=args.label_region,
            max_per_class=args.max_per_class,
            patch_size=args.patch_size,
            seed=args.seed,
            overwrite=args.overwrite,
            registration=None
            if args.registration is None
            else read_registration(args.registration),
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    for split, per_class in manifest["counts"].items():
        scenes = ", ".join(manifest["splits"][split])
        print(f"{split}: {per_class} from scenes {scenes}")
        missing = [name for name in manifest["classes"] if name not in per_class]
        if missing:
            print(
                f"warning: split {split} has no window of class(es) {missing}; training and its "
                "metrics need every class in every split: move scenes between splits or use a "
                "smaller --stride",
                file=sys.stderr,
            )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
