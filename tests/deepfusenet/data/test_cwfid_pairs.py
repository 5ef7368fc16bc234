"""CWFID patch pairs: annotation colours to class ids, split by image, the plants18 layout."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.data.check_data import check_data
from deepfusenet.data.cwfid_pairs import (
    CLASS_IDS,
    build_cwfid_pairs,
    main,
    parse_max_per_class,
    read_class_ids,
)
from deepfusenet.data.dataset import discover

SHAPE = (64, 96)  # H, W of the fake CWFID images


def fake_cwfid(root: Path, count: int = 5) -> Path:
    """CWFID-like files: crop in columns 0-31, weed in 32-63, soil in 64-95 (unannotated plant
    in rows 0-15 of the soil); the composite's red encodes the image number, NIR the class."""
    for number in range(1, count + 1):
        name = f"{number:03d}"
        nir = np.zeros(SHAPE, np.uint8)
        nir[:, :32], nir[:, 32:64], nir[:, 64:] = 200, 150, 40
        composite = np.stack([np.full(SHAPE, number * 10, np.uint8), nir, nir * 0], axis=2)
        mask = np.full(SHAPE, 255, np.uint8)  # CWFID: 0 = vegetation
        mask[:, :64] = 0
        mask[:16, 64:] = 0
        annotation = np.zeros((*SHAPE, 3), np.uint8)  # RGB
        annotation[:, :32] = (0, 255, 0)
        annotation[:, 32:64] = (255, 0, 0)
        for folder, suffix, image in (
            ("images", "image", composite),
            ("masks", "mask", mask),
            ("annotations", "annotation", annotation),
        ):
            (root / folder).mkdir(parents=True, exist_ok=True)
            pixels = image[:, :, ::-1] if image.ndim == 3 else image  # cv2 writes BGR
            assert cv2.imwrite(str(root / folder / f"{name}_{suffix}.png"), pixels)
    return root


SMALL = {"scale": 1.0, "window": 16, "stride": 16, "label_region": 8, "min_purity": 0.6,
         "split": "train:1-3,val:4,test:5"}  # fmt: skip


def test_annotation_colours_become_class_ids(tmp_path):
    source = fake_cwfid(tmp_path / "cwfid", count=1)
    ids = read_class_ids(source, "001")
    assert ids.dtype == np.uint8 and ids.shape == SHAPE
    assert CLASS_IDS[int(ids[40, 0])] == "crop" and CLASS_IDS[int(ids[40, 40])] == "weed"
    assert CLASS_IDS[int(ids[40, 80])] == "non_vegetation"
    assert CLASS_IDS[int(ids[0, 80])] == "unannotated_vegetation"
    bad = cv2.imread(str(source / "annotations" / "001_annotation.png"))
    bad[0, 0] = (255, 0, 255)
    cv2.imwrite(str(source / "annotations" / "001_annotation.png"), bad)
    with pytest.raises(ValueError, match=r"001_annotation.png holds colours \[\[255, 0, 255\]\]"):
        read_class_ids(source, "001")
    with pytest.raises(ValueError, match="002_annotation.png is missing"):
        read_class_ids(source, "002")


def test_pairs_are_split_by_image_and_labelled_by_their_centre(tmp_path):
    source, out = fake_cwfid(tmp_path / "cwfid"), tmp_path / "pairs"
    manifest = build_cwfid_pairs(out, source=source, max_per_class={"train": 100}, **SMALL)
    # 4 x 6 windows of 16 per image: 2 columns each crop and weed; soil below the unannotated rows
    assert manifest["counts"] == {
        "train": {"crop": 24, "non_vegetation": 18, "weed": 24},
        "val": {"crop": 8, "non_vegetation": 6, "weed": 8},
        "test": {"crop": 8, "non_vegetation": 6, "weed": 8},
    }
    assert manifest["dropped_classes"] == ["unannotated_vegetation"]
    assert manifest["source"]["images"] == ["001", "002", "003", "004", "005"]
    dataset = discover(out)
    assert dataset.classes == ["crop", "non_vegetation", "weed"]
    for split, images in (("train", {"001", "002", "003"}), ("val", {"004"}), ("test", {"005"})):
        pairs = dataset.splits[split]
        assert {pair.visual.name[:3] for pair in pairs} == images
        for pair in pairs:
            visual = cv2.imread(str(pair.visual))[:, :, ::-1]
            thermal = cv2.imread(str(pair.thermal), cv2.IMREAD_UNCHANGED)
            assert visual.shape == (16, 16, 3) and thermal.shape == (16, 16)
            assert visual[0, 0, 0] == int(pair.visual.name[:3]) * 10  # the right image
            expected = {"crop": 200, "weed": 150, "non_vegetation": 40}[dataset.classes[pair.label]]
            assert (thermal == expected).all()  # NIR of the labelled class, in the right tree
    assert (out / "scenes" / "masks" / "001.png").is_file()
    assert not list(tmp_path.glob(".pairs*"))  # no staging folder left


def test_refusals_leave_no_output(tmp_path, capsys):
    source = fake_cwfid(tmp_path / "cwfid")
    # the test split's only image without crop: the dataset would lack a class, so none is made
    annotation = source / "annotations" / "005_annotation.png"
    weed_only = cv2.imread(str(annotation))
    weed_only[:, :32] = (0, 0, 255)  # BGR red
    cv2.imwrite(str(annotation), weed_only)
    with pytest.raises(ValueError, match="class 'crop' is missing from split 'test'"):
        build_cwfid_pairs(tmp_path / "x", source=source, **SMALL)
    assert not (tmp_path / "x").exists() and not list(tmp_path.glob(".x*"))
    assert main(["--out", str(tmp_path / "y"), "--source", str(tmp_path)]) == 2
    assert "has no annotations/ folder" in capsys.readouterr().err
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "keep.txt").write_text("x")
    assert main(["--out", str(tmp_path / "z"), "--source", str(source)]) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    with pytest.raises(ValueError, match="one positive integer, or three"):
        parse_max_per_class("10,0,5")
    assert parse_max_per_class("7") == {"train": 7, "val": 7, "test": 7}


@pytest.mark.shared
def test_cwfid_pairs_of_the_real_images(shared, tmp_path, capsys):
    """The documented command on CWFID 001-020 (small caps to stay quick)."""
    out = tmp_path / "cwfid_pairs"
    argv = ["--out", str(out), "--source", str(shared / "data" / "cwfid"), "--max-per-class",
            "40,12,12"]  # fmt: skip
    assert main(argv) == 0
    manifest = json.loads((out / "patches.json").read_text())
    splits = manifest["splits"]
    assert splits == {
        "train": [f"{n:03d}" for n in range(1, 15)],
        "val": ["015", "016", "017"],
        "test": ["018", "019", "020"],
    }
    assert manifest["counts"] == {
        split: {
            "crop": 40 if split == "train" else 12,
            "non_vegetation": 40 if split == "train" else 12,
            "weed": 40 if split == "train" else 12,
        }  # fmt: skip
        for split in splits
    }
    dataset = discover(out)
    for split, images in splits.items():
        # split by image: every pair's image is one of its split's images, none in two splits
        assert {pair.visual.name[:3] for pair in dataset.splits[split]} <= set(images)
        assert len(dataset.splits[split]) == sum(manifest["counts"][split].values())
    pair = dataset.splits["test"][0]
    visual = cv2.imread(str(pair.visual), cv2.IMREAD_COLOR)
    thermal = cv2.imread(str(pair.thermal), cv2.IMREAD_UNCHANGED)
    assert visual.shape == (48, 48, 3) and thermal.shape == (48, 48)
    np.testing.assert_array_equal(visual[:, :, 1], thermal)  # the NIR is the composite's G
    np.testing.assert_array_equal(visual[:, :, 0], visual[:, :, 2])  # R == B == red
    capsys.readouterr()
    assert check_data(out) == 0
    assert "classes (3): crop, non_vegetation, weed" in capsys.readouterr().out
