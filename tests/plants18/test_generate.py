"""generate_sample: layout, counts, options, pairing, determinism, manifest, refusals."""

from __future__ import annotations

import hashlib
import json

import cv2
import numpy as np
import pytest

from plants18.generate import MANIFEST_NAME, generate_sample
from plants18.materials import CLASSES
from plants18.patch_layouts import NON_VEGETATION_KINDS
from preprocessing.image_io import read_thermal, read_visual


def _digest(root):
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != MANIFEST_NAME  # the manifest records the run time
    }


def test_layout_and_counts(tiny_sample, tiny_options):
    for tree in ("images", "IRimages"):
        for split in ("train", "val", "test"):
            folders = sorted(p.name for p in (tiny_sample / tree / split).iterdir())
            assert folders == sorted(CLASSES)
            for class_name in CLASSES:
                files = list((tiny_sample / tree / split / class_name).glob("*.png"))
                assert len(files) == tiny_options[split]
    scenes = sorted(p.stem for p in (tiny_sample / "scenes" / "visual").glob("*.png"))
    assert scenes == ["scene_000_day", "scene_000_night", "scene_001_day", "scene_001_night"]
    for folder in ("ir", "masks", "materials"):
        assert sorted(p.stem for p in (tiny_sample / "scenes" / folder).glob("*.png")) == scenes
    geometry = json.loads((tiny_sample / "omni" / "geometry.json").read_text())
    assert sorted(geometry) == ["scene_000_day", "scene_000_night"]  # first layout, both times
    for folder in ("visual", "ir", "masks"):
        assert sorted(p.stem for p in (tiny_sample / "omni" / folder).glob("*.png")) == sorted(
            geometry
        )


def test_pairs_share_stems_and_sizes(tiny_sample):
    visual = sorted(
        p.relative_to(tiny_sample / "images") for p in (tiny_sample / "images").rglob("*.png")
    )
    thermal = sorted(
        p.relative_to(tiny_sample / "IRimages") for p in (tiny_sample / "IRimages").rglob("*.png")
    )
    assert visual == thermal and len(visual) == 4 * 4
    for relative in visual:
        rgb = read_visual(tiny_sample / "images" / relative)
        ir = cv2.imread(str(tiny_sample / "IRimages" / relative), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (32, 32, 3)
        assert ir.shape == (32, 32) and ir.dtype == np.uint8  # single-channel 8-bit grey
        assert relative.stem.startswith(relative.parent.name)  # the stem names its class


def test_scene_files_are_consistent(tiny_sample):
    for path in (tiny_sample / "scenes" / "visual").glob("*.png"):
        visual = read_visual(path)
        ir = cv2.imread(str(tiny_sample / "scenes" / "ir" / path.name), cv2.IMREAD_UNCHANGED)
        mask = cv2.imread(str(tiny_sample / "scenes" / "masks" / path.name), cv2.IMREAD_UNCHANGED)
        assert visual.shape == (64, 160, 3) and ir.shape == (64, 160) and mask.shape == (64, 160)
        assert set(np.unique(mask)) <= {0, 255}


def test_non_vegetation_cycles_through_kinds_so_small_splits_see_green_paint(tmp_path):
    root = generate_sample(tmp_path / "s", patch_size=16, train=8, val=1, test=1, n_scenes=0,
                           n_donuts=0)  # fmt: skip
    stems = sorted(p.stem for p in (root / "images" / "train" / "non_vegetation").glob("*.png"))
    # stem: non_vegetation_<index>_<kind>_<time of day>
    kinds = [
        stem.removeprefix("non_vegetation_").split("_", 1)[1].rsplit("_", 1)[0] for stem in stems
    ]
    assert kinds == list(NON_VEGETATION_KINDS)
    val = next((root / "images" / "val" / "non_vegetation").glob("*.png")).stem
    assert "green_paint" in val


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path, tiny_sample, tiny_options):
    again = generate_sample(tmp_path / "again", **tiny_options)
    assert _digest(again) == _digest(tiny_sample)
    other = generate_sample(tmp_path / "other", **{**tiny_options, "seed": 4})
    a, b = _digest(tiny_sample), _digest(other)
    assert sorted(a) == sorted(b)
    assert sum(a[k] != b[k] for k in a) > 0.9 * len(a)


def test_changing_one_count_leaves_the_other_images_alone(tmp_path):
    small = {"patch_size": 16, "n_scenes": 1, "scene_shape": (32, 64), "n_donuts": 0}
    a = _digest(generate_sample(tmp_path / "a", train=1, val=1, test=1, **small))
    b = _digest(generate_sample(tmp_path / "b", train=2, val=1, test=1, **small))
    assert {k: v for k, v in b.items() if "/train/" not in k or "_0000_" in k} == a


def test_the_default_sample_is_day_and_night_and_its_day_images_are_the_day_only_ones(tmp_path):
    import inspect

    from plants18.__main__ import build_parser

    defaults = inspect.signature(generate_sample).parameters
    assert (defaults["n_scenes"].default, defaults["time_of_day"].default) == (16, "both")
    cli = build_parser().parse_args([])
    assert (cli.scenes, cli.time_of_day) == (16, "both")
    small = {"patch_size": 16, "train": 2, "val": 1, "test": 1, "n_scenes": 2,
             "scene_shape": (32, 64), "n_donuts": 1}  # fmt: skip
    day = _digest(generate_sample(tmp_path / "day", time_of_day="day", **small))
    both = _digest(generate_sample(tmp_path / "both", time_of_day="both", **small))
    shared = set(day) & set(both) - {"omni/geometry.json"}
    assert {k: both[k] for k in shared} == {k: day[k] for k in shared}  # byte-identical
    day_scenes = {k for k in day if k.startswith(("scenes/", "omni/")) and k.endswith(".png")}
    assert day_scenes <= shared and any(k.startswith("images/") for k in shared)
    assert {k.replace("_night", "_day") for k in both if k.startswith("scenes/")} == {
        k for k in day if k.startswith("scenes/")
    }


def test_manifest_records_options(tiny_sample):
    manifest = json.loads((tiny_sample / MANIFEST_NAME).read_text())
    options = manifest["options"]
    assert options["seed"] == 3 and options["patch_size"] == 32
    assert options["scene_shape"] == [64, 160] and options["time_of_day"] == "both"
    assert options["thermal_bits"] == 8
    assert manifest["classes"] == list(CLASSES)
    assert manifest["vegetation_classes"] == ["grass", "trees", "vegetation"]
    assert manifest["pairs"]["val"] == {c: 1 for c in CLASSES}
    assert "255 = vegetation" in manifest["mask_encoding"]
    assert manifest["thermal_encoding"].startswith("8-bit grey, fixed gain")


def test_sixteen_bit_thermal_is_centikelvin(tmp_path):
    root = generate_sample(tmp_path / "s16", patch_size=16, train=1, val=1, test=1, n_scenes=1,
                           scene_shape=(32, 64), n_donuts=0, thermal_bits=16)  # fmt: skip
    path = next((root / "IRimages" / "train" / "grass").glob("*.png"))
    counts = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert counts.dtype == np.uint16
    kelvin = counts.astype(float) / 100.0
    assert 290 < kelvin.mean() < 310  # grass by day: about 26-31 C
    assert read_thermal(path).max() <= 255.0  # the kit's reader stretches it
    manifest = json.loads((root / MANIFEST_NAME).read_text())
    assert "centi-kelvin" in manifest["thermal_encoding"]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"patch_size": 8}, "patch_size must be an integer >= 16"),
        ({"train": 0}, "train must be an integer >= 1"),
        ({"val": 1.5}, "val must be an integer"),
        ({"n_scenes": 1, "n_donuts": 2}, "cannot exceed n_scenes"),
        ({"scene_shape": (16, 640)}, "scene_shape"),
        ({"time_of_day": "dusk"}, "time_of_day must be one of"),
        ({"thermal_bits": 12}, "thermal_bits must be 8 or 16"),
        ({"seed": -1}, "seed must be an integer >= 0"),
    ],
)
def test_invalid_options_are_refused(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        generate_sample(tmp_path / "x", **options)
    assert not (tmp_path / "x").exists()


def test_existing_folders_are_protected(tmp_path, tiny_sample, tiny_options):
    user = tmp_path / "user"
    user.mkdir()
    (user / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="no MANIFEST.json"):
        generate_sample(user, patch_size=16, train=1, val=1, test=1, n_scenes=0, n_donuts=0,
                        overwrite=True)  # fmt: skip
    assert (user / "notes.txt").read_text() == "mine"
    with pytest.raises(ValueError, match="overwrite=True"):
        generate_sample(tiny_sample, **tiny_options)


def test_overwrite_replaces_a_generated_sample(tmp_path):
    small = {"patch_size": 16, "train": 1, "val": 1, "test": 1, "n_scenes": 0, "n_donuts": 0}
    root = generate_sample(tmp_path / "s", **small)
    generate_sample(root, **{**small, "train": 2}, overwrite=True)
    assert len(list((root / "images" / "train" / "grass").glob("*.png"))) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp left over
