"""dataset: discovery of pairs, every validation problem reported by name, fingerprints."""

from __future__ import annotations

import os
import re
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from deepfusenet.data.dataset import (
    DatasetError,
    Pair,
    PairedDataset,
    discover,
    fingerprint,
    inspect_image,
    scan,
)

GREY = np.tile(np.arange(0, 256, 8, dtype=np.uint8), (32, 1))  # (32, 32) uint8


def _write(path: Path, pixels: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), pixels):
        raise RuntimeError(f"could not write {path}")
    return path


def _make_tree(root: Path, counts: dict[str, dict[str, int]], thermal_suffix=".png") -> Path:
    """images/ as JPEG colour, IRimages/ as grey; ``counts[split][class]`` pairs each."""
    for split, per_class in counts.items():
        for class_name, n in per_class.items():
            for index in range(n):
                stem = f"{class_name}_{index:03d}"
                colour = np.dstack([GREY, GREY, np.full_like(GREY, 10 * index)])
                _write(root / "images" / split / class_name / f"{stem}.jpg", colour)
                _write(root / "IRimages" / split / class_name / f"{stem}{thermal_suffix}", GREY)
    return root


STANDARD = {"train": {"trees": 3, "grass": 2}, "val": {"trees": 1, "grass": 1}}
STANDARD["test"] = {"trees": 1, "grass": 2}


def _problems(root: Path) -> list[str]:
    with pytest.raises(DatasetError) as caught:
        discover(root)
    return caught.value.problems


def test_discover_pairs_sorted_classes_and_labels(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    ds = discover(root)
    assert isinstance(ds, PairedDataset)
    assert ds.classes == ["grass", "trees"]
    assert sorted(ds.splits) == ["test", "train", "val"]
    assert ds.counts() == {
        "train": {"grass": 2, "trees": 3},
        "val": {"grass": 1, "trees": 1},
        "test": {"grass": 2, "trees": 1},
    }
    for pairs in ds.splits.values():
        for pair in pairs:
            assert isinstance(pair, Pair)
            assert pair.visual.suffix == ".jpg" and pair.thermal.suffix == ".png"
            assert pair.visual.stem == pair.thermal.stem
            assert pair.visual.parent.name == pair.thermal.parent.name == pair.class_name
            assert pair.label == ds.classes.index(pair.class_name)
            assert pair.visual.is_absolute()


def test_val_is_optional_train_and_test_are_required(tmp_path):
    ds = discover(_make_tree(tmp_path / "a", {"train": {"x": 1}, "test": {"x": 1}}))
    assert sorted(ds.splits) == ["test", "train"]
    problems = _problems(_make_tree(tmp_path / "b", {"train": {"x": 1}, "val": {"x": 1}}))
    assert problems == [
        "split 'test' is missing: create images/test/ and IRimages/test/ "
        "(required splits: train, test; optional: val)"
    ]


def test_junk_files_and_hidden_folders_are_ignored(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    for folder in ("images", "images/train", "images/train/grass", "IRimages/test/trees"):
        (root / folder / ".DS_Store").write_bytes(b"\0\1")
        (root / folder / "Thumbs.db").write_bytes(b"\0\1")
        (root / folder / "notes.txt").write_text("patches from run 3")
    (root / "images/train/grass/.ipynb_checkpoints").mkdir()
    (root / "IRimages/__MACOSX").mkdir()
    assert discover(root).counts() == discover(_make_tree(tmp_path / "clean", STANDARD)).counts()


@pytest.mark.parametrize("tree", ["images", "IRimages"])
def test_missing_tree(tmp_path, tree):
    root = _make_tree(tmp_path, STANDARD)
    os.rename(root / tree, root / "elsewhere")
    with pytest.raises(DatasetError, match=rf"{tree}/ is missing"):
        discover(root)


def test_not_a_folder(tmp_path):
    with pytest.raises(DatasetError, match="is not a folder"):
        discover(tmp_path / "absent")


def test_file_without_partner_is_named_in_both_directions(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "images/train/grass/lonely.png", GREY)
    _write(root / "IRimages/val/trees/orphan.tif", GREY)
    problems = _problems(root)
    assert problems == [
        "images/train/grass/lonely.png has no thermal partner IRimages/train/grass/lonely.*",
        "IRimages/val/trees/orphan.tif has no visual partner images/val/trees/orphan.*",
    ]


def test_different_class_folders_in_the_two_trees(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "IRimages/train/shrubs/s.png", GREY)
    with pytest.raises(
        DatasetError, match=r"IRimages/train/shrubs/ has no counterpart images/train/shrubs/"
    ):
        discover(root)


def test_class_missing_from_a_split(tmp_path):
    counts = {"train": {"a": 1, "b": 1}, "test": {"a": 1}}
    with pytest.raises(DatasetError, match=r"class 'b' is missing from split 'test'"):
        discover(_make_tree(tmp_path, counts))


def test_empty_class_and_empty_split(tmp_path):
    root = _make_tree(tmp_path, {"train": {"a": 1, "b": 1}, "test": {"a": 1, "b": 1}})
    for tree in ("images", "IRimages"):
        for path in (root / tree / "train/b").iterdir():
            path.unlink()
        (root / tree / "train/b/notes.txt").write_text("to do")
    (root / "images/val").mkdir()
    (root / "IRimages/val").mkdir()
    problems = _problems(root)
    assert "class folders images/train/b/ and IRimages/train/b/ are empty" in problems
    assert "images/val/ has no class folders" in problems
    assert "IRimages/val/ has no class folders" in problems
    assert "split 'val' has no pairs" in problems


def test_split_in_one_tree_only_and_unknown_split_folder(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "images/validation/grass/x.jpg", GREY)
    for path in sorted((root / "IRimages/val").rglob("*"), reverse=True):
        path.unlink() if path.is_file() else path.rmdir()
    (root / "IRimages/val").rmdir()
    problems = _problems(root)
    assert "images/validation/ is not a split folder (expected train, val, test)" in problems
    assert "images/val/ exists but IRimages/val/ does not" in problems


def test_stray_images_and_nested_folders_are_reported(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "images/train/loose.png", GREY)
    _write(root / "IRimages/test/grass/sub/deep.png", GREY)
    problems = _problems(root)
    assert any(p.startswith("images/train/loose.png is outside any class folder") for p in problems)
    assert "IRimages/test/grass/sub/ is a folder inside a class folder (not read)" in problems


def test_two_files_with_one_stem_are_ambiguous(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "images/train/grass/grass_000.png", GREY)
    with pytest.raises(DatasetError, match=r"grass_000\.jpg and .*grass_000\.png share the stem"):
        discover(root)


def test_unreadable_and_truncated_images(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    (root / "images/train/grass/grass_000.jpg").write_bytes(b"this is not a jpeg")
    (root / "IRimages/train/trees/trees_000.png").write_bytes(b"")
    whole = (root / "IRimages/test/grass/grass_001.png").read_bytes()
    (root / "IRimages/test/grass/grass_001.png").write_bytes(whole[: len(whole) // 2])
    problems = _problems(root)
    assert len(problems) == 3
    assert re.search(r"images/train/grass/grass_000\.jpg cannot be read as an image", problems[0])
    assert problems[1] == "IRimages/train/trees/trees_000.png is empty (0 bytes)"
    assert "IRimages/test/grass/grass_001.png: PNG stream has no IEND chunk" in problems[2]


def test_truncated_tiff_is_found_from_its_strip_table(tmp_path):
    path = tmp_path / "t.tif"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (40, 40), dtype=np.uint8)).save(path)
    assert inspect_image(path, "thermal").format == "TIFF"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 600])  # Pillow writes the directory first: strips cut
    with pytest.raises(ValueError, match=r"t\.tif: TIFF pixel data ends at byte 1722 .*truncated"):
        inspect_image(path, "thermal")


def _save_pillow(path: Path, image: Image.Image) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path)
    return path


@pytest.mark.parametrize(
    ("name", "make", "message"),
    [
        (
            "palette.png",
            lambda: Image.fromarray(np.dstack([GREY, 255 - GREY, GREY // 2])).convert("P"),
            "false-colour palette",
        ),
        ("rgb16.png", lambda: None, "16-bit RGB thermal image"),
        ("float.tif", lambda: Image.fromarray(GREY.astype(np.float32)), "32-bit floating-point"),
        ("bilevel.png", lambda: Image.fromarray(GREY).convert("1"), "bilevel"),
        ("cmyk.jpg", lambda: Image.fromarray(np.dstack([GREY] * 3)).convert("CMYK"), "CMYK"),
    ],
)
def test_unsupported_thermal_kinds(tmp_path, name, make, message):
    path = tmp_path / name
    if name == "rgb16.png":
        _write(path, np.zeros((8, 8, 3), np.uint16))
    else:
        _save_pillow(path, make())
    with pytest.raises(ValueError, match=rf"{re.escape(name)}: .*{message}"):
        inspect_image(path, "thermal")


@pytest.mark.parametrize(
    ("name", "pixels", "kind"),
    [
        ("grey8.png", GREY, "8-bit grey"),
        ("rgbgrey.png", np.dstack([GREY] * 3), "8-bit RGB-encoded grey"),
        ("grey16.png", GREY.astype(np.uint16) * 250, "16-bit grey"),
        ("grey16.tif", GREY.astype(np.uint16) * 250, "16-bit grey"),
        ("grey16.tiff", GREY.astype(np.uint16) * 250, "16-bit grey"),
    ],
)
def test_supported_thermal_kinds(tmp_path, name, pixels, kind):
    info = inspect_image(_write(tmp_path / name, pixels), "thermal")
    assert (info.width, info.height) == (32, 32)
    assert info.thermal_kind() == kind


def test_grey_palette_thermal_is_accepted(tmp_path):
    path = _save_pillow(tmp_path / "p.png", Image.fromarray(GREY).convert("P"))
    assert inspect_image(path, "thermal").thermal_kind() == "8-bit grey palette"


@pytest.mark.parametrize(
    ("name", "pixels"),
    [
        ("rgb16.png", np.zeros((8, 8, 3), np.uint16)),
        ("grey.bmp", GREY),
        ("rgb.tif", np.dstack([GREY] * 3)),
    ],
)
def test_visual_accepts_16_bit_colour_and_other_formats(tmp_path, name, pixels):
    assert inspect_image(_write(tmp_path / name, pixels), "visual").width in (8, 32)


def test_every_problem_is_listed_together(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    _write(root / "images/train/grass/lonely.png", GREY)
    _save_pillow(
        root / "IRimages/test/trees/trees_000.png",
        Image.fromarray(np.dstack([GREY, 255 - GREY, GREY])).convert("P"),
    )
    (root / "images/val/grass/grass_000.jpg").write_bytes(b"garbage")
    with pytest.raises(DatasetError) as caught:
        discover(root)
    error = caught.value
    assert isinstance(error, ValueError) and len(error.problems) == 3
    text = str(error)
    assert "3 problem(s)" in text
    for fragment in (
        "lonely.png",
        "IRimages/test/trees/trees_000.png",
        "images/val/grass/grass_000.jpg",
    ):
        assert fragment in text


def test_decode_finds_what_headers_cannot(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    colour = np.dstack([GREY, 255 - GREY, np.zeros_like(GREY)])  # RGB false colour, no palette
    _write(root / "IRimages/train/trees/trees_001.png", colour)
    assert scan(root).problems == []
    with pytest.raises(
        DatasetError,
        match=r"IRimages/train/trees/trees_001\.png: thermal frame has 3 different channels",
    ):
        discover(root, decode=True)


def test_fingerprint_is_stable_and_tracks_changes(tmp_path):
    root = _make_tree(tmp_path, STANDARD)
    first = fingerprint(discover(root))
    assert re.fullmatch(r"[0-9a-f]{16}", first)
    assert fingerprint(discover(root)) == first
    target = root / "IRimages/train/grass/grass_000.png"
    stat = target.stat()
    os.utime(target, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    touched = fingerprint(discover(root))
    assert touched != first
    _write(root / "images/test/trees/new.jpg", GREY)
    _write(root / "IRimages/test/trees/new.png", GREY)
    assert fingerprint(discover(root)) not in (first, touched)


def test_fingerprint_ignores_where_the_root_is(tmp_path):
    root = _make_tree(tmp_path / "one", STANDARD)
    moved = tmp_path / "two"
    os.rename(root, moved)
    ds = discover(moved)
    assert ds.root == moved.resolve()
    assert fingerprint(ds) == fingerprint(discover(moved))


def test_dataset_module_does_not_import_tensorflow():
    assert "deepfusenet.data.dataset" in sys.modules
    code = "import sys, deepfusenet.data.dataset, deepfusenet.data.check_data; print('tensorflow' in sys.modules)"
    import subprocess

    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.strip() == "False"
