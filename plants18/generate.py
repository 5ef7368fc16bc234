"""Generate the plants18 sample: paired patches per class and split, scenes, O-D donuts.

Layout written under ``out`` (see README.md)::

    images/{train,val,test}/<class>/<stem>.png     colour patches, RGB
    IRimages/{train,val,test}/<class>/<stem>.png   thermal patches, same stem (8- or 16-bit grey)
    scenes/{visual,ir,masks,materials}/<name>.png  full scenes; masks 255 = vegetation;
                                                   materials = material ids (plants18.materials)
    omni/{visual,ir,masks}/<name>.png              donut renderings of the first scenes
    omni/geometry.json                             {"<name>": {"center", "r_inner", "r_outer"}}
    MANIFEST.json                                  options, counts, materials, encodings

Deterministic: every image draws from its own generator seeded by ``(seed, what, index...)``,
so the same options give byte-identical files (all but MANIFEST.json, which records the run
time), and changing one count does not change the other images. The folder is written beside ``out`` and renamed into place at the end, so a
half-written sample never looks complete.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from plants18 import materials as mat
from plants18.donut import DONUT_SHAPE, donut_geometry, render_donut
from plants18.patch_layouts import NON_VEGETATION_KINDS, patch_labels
from plants18.render import render_pair
from plants18.scene_layout import compose_scene, vegetation_mask
from plants18.shadows import patch_shade
from plants18.surface_temperature import material_temperature
from plants18.thermal_camera import ENCODINGS, THERMAL_BITS, ThermalCamera
from preprocessing.scene_io import staged_folder, write_png, write_scene

GENERATOR_VERSION = 3
MANIFEST_NAME = "MANIFEST.json"
SPLITS = ("train", "val", "test")
TIMES_OF_DAY = ("day", "night", "both")
_SEED_TAGS = {"patch": 1, "scene": 2, "donut": 3}

__all__ = ["generate_sample", "GENERATOR_VERSION", "MANIFEST_NAME", "read_manifest"]


def generate_sample(
    out: Path,
    *,
    patch_size: int = 224,
    train: int = 16,
    val: int = 4,
    test: int = 4,
    n_scenes: int = 16,
    scene_shape: tuple[int, int] = (240, 640),
    n_donuts: int = 4,
    time_of_day: str = "both",
    seed: int = 0,
    thermal_bits: int = 8,
    overwrite: bool = False,
) -> Path:
    """Write a sample plants18 dataset to ``out`` (atomically) and return ``out``.

    Parameters
    ----------
    out : folder to create (must not exist, or be empty, unless ``overwrite``)
    patch_size : side of the square patches, pixels (>= 16)
    train, val, test : pairs per class in each split (>= 1 each)
    n_scenes : number of scene layouts (>= 0); with ``time_of_day="both"`` (the default) each is
        rendered by day and by night, so 2 x n_scenes scenes: the default 32 train the dense
        segmenter of ``train.py`` (split by layout number)
    scene_shape : (H, W) of the scenes, pixels (H >= 32, W >= 64)
    n_donuts : how many of the scene layouts also get an O-D donut rendering (<= n_scenes)
    time_of_day : ``"day"``, ``"night"`` or ``"both"`` (patches alternate day/night; a day
        image is the same file whichever of ``"day"`` and ``"both"`` made it)
    seed : seed of everything random
    thermal_bits : 8 (grey, fixed gain -20..50 C) or 16 (radiometric centi-kelvin PNG)
    overwrite : replace an existing ``out`` that holds a generated sample (a MANIFEST.json)

    Returns
    -------
    out : the folder written.

    Raises
    ------
    ValueError
        Invalid options, or ``out`` exists and is not an empty folder (and not a sample to
        overwrite).
    """
    options = _check_options(
        patch_size=patch_size, train=train, val=val, test=test, n_scenes=n_scenes,
        scene_shape=scene_shape, n_donuts=n_donuts, time_of_day=time_of_day, seed=seed,
        thermal_bits=thermal_bits,
    )  # fmt: skip
    out = Path(out)
    _check_destination(out, overwrite)
    started = time.perf_counter()
    try:
        with staged_folder(out, replace=overwrite and (out / MANIFEST_NAME).is_file()) as temp:
            manifest = _write_all(temp, options)
            manifest["seconds"] = round(time.perf_counter() - started, 2)
            (temp / MANIFEST_NAME).write_text(
                json.dumps(manifest, indent=2) + "\n", encoding="utf-8"
            )
    except FileExistsError as error:
        if (out / MANIFEST_NAME).is_file():
            raise ValueError(
                f"{out} was completed by another process while this one was generating; "
                "this copy was discarded"
            ) from error
        raise
    return out


def read_manifest(root: Path) -> dict | None:
    """The MANIFEST.json of a generated sample, or None when there is none (not complete)."""
    path = Path(root) / MANIFEST_NAME
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None


def _check_options(**options) -> dict:
    def positive_int(name, minimum):
        value = options[name]
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
            raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")

    positive_int("patch_size", 16)
    for name in SPLITS:
        positive_int(name, 1)
    positive_int("n_scenes", 0)
    positive_int("n_donuts", 0)
    positive_int("seed", 0)
    shape = options["scene_shape"]
    if (
        not isinstance(shape, tuple | list)
        or len(shape) != 2
        or not all(isinstance(s, int | np.integer) for s in shape)
        or shape[0] < 32
        or shape[1] < 64
    ):
        raise ValueError(
            f"scene_shape must be (H, W) integers with H >= 32, W >= 64, got {shape!r}"
        )
    if options["n_donuts"] > options["n_scenes"]:
        raise ValueError(
            f"n_donuts ({options['n_donuts']}) cannot exceed n_scenes ({options['n_scenes']}): "
            "donuts are renderings of the first scenes"
        )
    if options["time_of_day"] not in TIMES_OF_DAY:
        raise ValueError(
            f"time_of_day must be one of {TIMES_OF_DAY}, got {options['time_of_day']!r}"
        )
    if options["thermal_bits"] not in THERMAL_BITS:
        raise ValueError(f"thermal_bits must be 8 or 16, got {options['thermal_bits']!r}")
    cleaned = {k: (int(v) if isinstance(v, np.integer) else v) for k, v in options.items()}
    cleaned["scene_shape"] = [int(s) for s in shape]
    return cleaned


def _check_destination(out: Path, overwrite: bool) -> None:
    if not out.exists():
        return
    if not out.is_dir():
        raise ValueError(f"output {out} exists and is not a folder; choose another --out")
    if overwrite and (out / MANIFEST_NAME).is_file():
        return
    if any(out.iterdir()):
        hint = (
            "pass overwrite=True (--overwrite)"
            if (out / MANIFEST_NAME).is_file()
            else ("it does not hold a generated sample (no MANIFEST.json), so it is never replaced")
        )
        raise ValueError(f"output folder {out} exists and is not empty; choose another, or {hint}")


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(k) for k in key]))


def _times(time_of_day: str) -> tuple[str, ...]:
    return ("day", "night") if time_of_day == "both" else (time_of_day,)


def _write_all(root: Path, options: dict) -> dict:
    seed, bits = options["seed"], options["thermal_bits"]
    counts = _write_patches(root, options)
    scene_names, geometry = [], {}
    times = _times(options["time_of_day"])
    for index in range(options["n_scenes"]):
        scene = compose_scene(tuple(options["scene_shape"]), _rng(seed, _SEED_TAGS["scene"], index))
        labels, mask = scene.labels, vegetation_mask(scene.labels)
        for time_index, time_of_day in enumerate(times):
            name = f"scene_{index:03d}_{time_of_day}"
            rng = _rng(seed, _SEED_TAGS["scene"], index, 1 + time_index)
            visual, thermal = render_pair(
                labels, rng, time_of_day=time_of_day, thermal_bits=bits, shade=scene.shade
            )
            write_scene(root / "scenes", name, visual, thermal, mask)
            write_png(root / "scenes" / "materials" / f"{name}.png", labels)
            scene_names.append(name)
            if index < options["n_donuts"]:
                geometry[name] = donut_geometry(_rng(seed, _SEED_TAGS["donut"], index))
                _write_donut(root, name, geometry[name], visual, thermal, mask)
    if geometry:
        (root / "omni" / "geometry.json").write_text(json.dumps(geometry, indent=2) + "\n")
    return {
        "generator": "plants18.generate.generate_sample",
        "generator_version": GENERATOR_VERSION,
        "options": options,
        "classes": list(mat.CLASSES),
        "vegetation_classes": list(mat.VEGETATION_CLASSES),
        "pairs": counts,
        "scenes": scene_names,
        "donuts": sorted(geometry),
        "donut_shape": list(DONUT_SHAPE),
        "thermal_encoding": ENCODINGS[bits],
        "thermal_camera": vars(ThermalCamera()),
        "materials": {
            str(m.id): {
                "name": m.name,
                "class": m.class_name,
                "model_temperature_c": {
                    t: round(material_temperature(m.id, t), 2) for t in ("day", "night")
                },
            }
            for m in mat.MATERIALS
        },
        "mask_encoding": "single-channel PNG, 255 = vegetation (grass, trees, bushes), 0 = not",
    }


def _write_patches(root: Path, options: dict) -> dict:
    seed, size, bits = options["seed"], options["patch_size"], options["thermal_bits"]
    times = _times(options["time_of_day"])
    counts: dict[str, dict[str, int]] = {}
    for split_index, split in enumerate(SPLITS):
        counts[split] = {}
        for class_index, class_name in enumerate(mat.CLASSES):
            for index in range(options[split]):
                rng = _rng(seed, _SEED_TAGS["patch"], split_index, class_index, index)
                cycle = NON_VEGETATION_KINDS[index % len(NON_VEGETATION_KINDS)]
                kind = cycle if class_name == "non_vegetation" else None
                labels, kind = patch_labels(class_name, size, rng, kind=kind)
                # Alternate day/night, shifted every cycle of kinds so no kind is always "day".
                time_of_day = times[(index + index // len(NON_VEGETATION_KINDS)) % len(times)]
                shade = patch_shade(labels, rng)
                visual, thermal = render_pair(
                    labels, rng, time_of_day=time_of_day, thermal_bits=bits, shade=shade
                )
                stem = f"{class_name}_{index:04d}_{kind}_{time_of_day}"
                write_png(root / "images" / split / class_name / f"{stem}.png", visual)
                write_png(root / "IRimages" / split / class_name / f"{stem}.png", thermal)
            counts[split][class_name] = options[split]
    return counts


def _write_donut(root: Path, name: str, geometry: dict, visual, thermal, mask) -> None:
    write_png(root / "omni" / "visual" / f"{name}.png", render_donut(visual, geometry))
    write_png(root / "omni" / "ir" / f"{name}.png", render_donut(thermal, geometry))
    write_png(root / "omni" / "masks" / f"{name}.png", render_donut(mask, geometry, nearest=True))
