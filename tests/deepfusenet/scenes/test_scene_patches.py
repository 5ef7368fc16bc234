"""Scenes to patches: split by scene, majority labels, class ids, clean output, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.scenes.scene_patches import (
    build_patches,
    label_windows,
    main,
    parse_class_names,
    parse_split_spec,
    split_by_fractions,
)
from preprocessing.scene_io import discover_scenes, write_scene

SIZE = (16, 24)  # H, W: 2 x 3 windows of 8


def make_scenes(root: Path, count: int = 6) -> Path:
    """Scenes whose left 8 columns are vegetation, the rest soil; pixel values encode the scene."""
    for number in range(1, count + 1):
        visual = np.zeros((*SIZE, 3), np.uint8)
        visual[:, :, 0] = number * 10  # red encodes the scene number
        visual[:, :, 1] = np.arange(SIZE[1], dtype=np.uint8)[None, :]  # green encodes the column
        ir = np.full(SIZE, 100 + number, np.uint8)
        mask = np.zeros(SIZE, np.uint8)
        mask[:, :8] = 255
        write_scene(root, f"{number:03d}", visual, ir, mask)
    return root


def files_of(out: Path, tree: str = "images") -> list[Path]:
    return sorted(p for p in (out / tree).rglob("*.png"))


def test_split_spec_ranges_names_and_continuations():
    names = [f"{i:03d}" for i in range(1, 21)]
    splits = parse_split_spec("train:1-14,val:15-17,test:18,19,020", names)
    assert splits["train"] == names[:14]
    assert splits["val"] == ["015", "016", "017"]
    assert splits["test"] == ["018", "019", "020"]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("train:1-3,val:3-4", "selected by both train and val"),
        ("training:1-3", "expected one of train, val, test"),
        ("1-3", "before any 'split:'"),
        ("train:30-40", "matches no scene"),
        ("train:5-2", "runs backwards"),
        ("train:abc", "neither a scene name nor a number"),
    ],
)
def test_split_spec_refusals(spec, message):
    with pytest.raises(ValueError, match=message):
        parse_split_spec(spec, ["001", "002", "003", "004", "005"])


def test_split_spec_refuses_ambiguous_numbers():
    with pytest.raises(ValueError, match="matches several scenes"):
        parse_split_spec("train:3", ["a_3", "b_3"])


def test_split_by_fractions_is_a_seeded_partition():
    names = [f"s{i}" for i in range(10)]
    splits = split_by_fractions(names, [0.6, 0.2, 0.2], seed=1)
    assert [len(splits[s]) for s in ("train", "val", "test")] == [6, 2, 2]
    assert sorted(sum(splits.values(), [])) == sorted(names)
    assert splits == split_by_fractions(names, [0.6, 0.2, 0.2], seed=1)
    assert split_by_fractions(names[:3], [0.9, 0.05, 0.05])["val"]  # every split gets one scene
    with pytest.raises(ValueError, match="summing to 1"):
        split_by_fractions(names, [0.5, 0.2])
    with pytest.raises(ValueError, match="cannot fill 3 splits"):
        split_by_fractions(names[:2], [0.5, 0.25, 0.25])


def test_binary_labels_by_majority():
    windows = np.zeros((3, 10, 10), np.uint8)
    windows[0, :6] = 255  # 60 % vegetation
    windows[1, :5] = 1  # exactly half: non_vegetation
    windows[2, :4] = 7  # 40 %
    names, purity = label_windows(windows)
    assert names == ["vegetation", "non_vegetation", "non_vegetation"]
    np.testing.assert_allclose(purity, [0.6, 0.5, 0.6])


def test_class_id_labels_and_unknown_ids():
    windows = np.zeros((2, 4, 4), np.uint8)
    windows[0, :3] = 2  # 75 % id 2
    windows[1, :2] = 1  # half id 1, half id 0: tie goes to the smaller id
    mapping = parse_class_names("0=non_vegetation,1=grass,2=trees")
    names, purity = label_windows(windows, class_ids=mapping)
    assert names == ["trees", "non_vegetation"]
    np.testing.assert_allclose(purity, [0.75, 0.5])
    with pytest.raises(ValueError, match=r"class id\(s\) \[2\] that --class-names does not name"):
        label_windows(windows, class_ids={0: "soil", 1: "grass"}, source="m.png")
    with pytest.raises(ValueError, match="is not id=name"):
        parse_class_names("grass")


def test_build_patches_splits_by_scene_and_labels(tmp_path):
    scenes = make_scenes(tmp_path / "scenes")
    splits = parse_split_spec("train:1-4,val:5,test:6", [s.name for s in discover_scenes(scenes)])
    out = tmp_path / "patches"
    manifest = build_patches(scenes, out, window=8, stride=8, splits=splits)
    # Each scene: 2 rows x 3 columns of windows, the first column vegetation.
    assert manifest["counts"]["train"] == {"non_vegetation": 16, "vegetation": 8}
    assert manifest["counts"]["test"] == {"non_vegetation": 4, "vegetation": 2}
    seen: dict[str, str] = {}
    for path in files_of(out):
        split, label = path.parts[-3], path.parts[-2]
        scene = path.name.split("_")[0]
        assert seen.setdefault(scene, split) == split, f"scene {scene} in two splits"
        col = int(path.stem.split("_c")[1])
        assert (label == "vegetation") == (col == 0)
        patch = cv2.imread(str(path))[:, :, ::-1]
        assert patch.shape == (8, 8, 3)
        assert int(patch[0, 0, 0]) == int(scene) * 10  # the right scene's pixels
        assert int(patch[0, 0, 1]) == col  # the right window
        partner = out / "IRimages" / path.relative_to(out / "images")
        assert int(cv2.imread(str(partner), cv2.IMREAD_UNCHANGED)[0, 0]) == 100 + int(scene)
    assert seen == {
        f"{i:03d}": s for i, s in zip(range(1, 7), ["train"] * 4 + ["val", "test"], strict=True)
    }
    assert json.loads((out / "patches.json").read_text())["splits"]["val"] == ["005"]


def test_purity_cap_and_resize(tmp_path):
    scenes = make_scenes(tmp_path / "scenes", count=2)
    out = tmp_path / "patches"
    # Stride 4 gives windows straddling the vegetation edge (purity 0.5): they are dropped.
    manifest = build_patches(
        scenes,
        out,
        window=8,
        stride=4,
        splits={"train": ["001"], "val": ["002"]},
        min_purity=0.9,
        max_per_class=3,
        patch_size=4,
    )
    assert manifest["counts"]["train"] == {"non_vegetation": 3, "vegetation": 3}
    assert all(cv2.imread(str(p)).shape == (4, 4, 3) for p in files_of(out))
    cols = {int(p.stem.split("_c")[1]) for p in files_of(out) if p.parts[-2] == "vegetation"}
    assert cols == {0}  # the straddling column-4 windows were dropped


def test_output_is_replaced_only_with_overwrite_and_leaves_no_temp(tmp_path):
    scenes = make_scenes(tmp_path / "scenes", count=2)
    out = tmp_path / "patches"
    build_patches(scenes, out, window=8, stride=8, splits={"train": ["001", "002"]})
    with pytest.raises(ValueError, match="exists and is not empty"):
        build_patches(scenes, out, window=8, stride=8, splits={"train": ["001"]})
    build_patches(scenes, out, window=8, stride=8, splits={"train": ["001"]}, overwrite=True)
    assert {p.name.split("_")[0] for p in files_of(out)} == {"001"}
    with pytest.raises(ValueError, match="smaller than --window 32"):
        build_patches(scenes, tmp_path / "big", window=32, stride=8, splits={"train": ["001"]})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["patches", "scenes"]  # no temp left


def test_discover_scenes_lists_every_problem(tmp_path):
    root = make_scenes(tmp_path / "scenes", count=3)
    (root / "ir" / "002.png").unlink()
    (root / "masks" / "003.png").rename(root / "masks" / "009.png")
    with pytest.raises(ValueError, match=r"3 problem\(s\)") as caught:
        discover_scenes(root)
    text = str(caught.value)
    assert "visual image(s) have no IR image in" in text and ": 002.png" in text
    assert "mask image(s) have no visual image in" in text and ": 009.png" in text
    (tmp_path / "lonely" / "visual").mkdir(parents=True)
    (tmp_path / "lonely" / "ir").mkdir()
    with pytest.raises(ValueError, match="lacks masks/"):
        discover_scenes(tmp_path / "lonely")
    with pytest.raises(ValueError, match="does not exist"):
        discover_scenes(tmp_path / "nowhere")
    twice = make_scenes(tmp_path / "twice", count=1)
    cv2.imwrite(str(twice / "ir" / "001.bmp"), np.zeros(SIZE, np.uint8))
    with pytest.raises(ValueError, match=r"has two images named '001' \(001.bmp, 001.png\)"):
        discover_scenes(twice)


def test_cli_builds_and_reports_errors(tmp_path, capsys):
    scenes = make_scenes(tmp_path / "scenes", count=3)
    out = tmp_path / "patches"
    code = main(
        ["--scenes", str(scenes), "--out", str(out), "--window", "8", "--split", "train:1-2,test:3"]
    )
    assert code == 0
    assert "train: {'non_vegetation': 8, 'vegetation': 4}" in capsys.readouterr().out
    blank = np.zeros(SIZE, np.uint8)
    write_scene(scenes, "004", np.zeros((*SIZE, 3), np.uint8), blank, blank)  # no vegetation
    code = main(
        [
            "--scenes",
            str(scenes),
            "--out",
            str(tmp_path / "p1"),
            "--window",
            "8",
            "--split",
            "train:1-3,val:4",
        ]
    )
    assert code == 0
    assert "split val has no window of class(es) ['vegetation']" in capsys.readouterr().err
    color_mask = np.zeros((*SIZE, 3), np.uint8)
    cv2.imwrite(str(scenes / "masks" / "003.png"), color_mask)
    code = main(
        [
            "--scenes",
            str(scenes),
            "--out",
            str(tmp_path / "p2"),
            "--window",
            "8",
            "--split-fractions",
            "0.5,0.5",
        ]
    )
    assert code == 2
    assert "must be single-channel" in capsys.readouterr().err


def test_label_region_labels_by_the_window_centre(tmp_path):
    # A 4-column stripe of vegetation (columns 10-13): no 8-pixel window is mostly vegetation, but
    # the window at column 8 has its central 2 columns (11-12) inside the stripe.
    mask = np.zeros(SIZE, np.uint8)
    mask[:, 10:14] = 255
    write_scene(
        tmp_path / "scenes", "001", np.zeros((*SIZE, 3), np.uint8), np.zeros(SIZE, np.uint8), mask
    )
    by_centre = build_patches(
        tmp_path / "scenes",
        tmp_path / "centre",
        window=8,
        stride=2,
        splits={"train": ["001"]},
        label_region=2,
    )
    vegetation_cols = {
        int(p.stem.split("_c")[1])
        for p in files_of(tmp_path / "centre")
        if p.parts[-2] == "vegetation"
    }
    assert vegetation_cols == {8}
    assert (
        by_centre["label_region"] == 2 and by_centre["counts"]["train"]["vegetation"] == 5
    )  # rows 0,2,..,8
    whole = build_patches(
        tmp_path / "scenes", tmp_path / "whole", window=8, stride=2, splits={"train": ["001"]}
    )
    assert "vegetation" not in whole["counts"]["train"]
    with pytest.raises(ValueError, match="--label-region 9 must lie in 1..--window"):
        build_patches(
            tmp_path / "scenes",
            tmp_path / "p2",
            window=8,
            stride=8,
            splits={"train": ["001"]},
            label_region=9,
        )


def _registration(path: Path, shift_columns: float, shape=SIZE) -> Path:
    """A fixed rig's reg.json: ``visual column = thermal column - shift_columns``."""
    from tests.preprocessing.registration_cases import rig_document

    matrix = [[1.0, 0.0, -shift_columns], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    path.write_text(json.dumps(rig_document(matrix, shape)))
    return path


def test_registration_cuts_windows_from_the_warped_thermal(tmp_path):
    for number in (1, 2):
        visual = np.zeros((*SIZE, 3), np.uint8)
        ir = np.tile((np.arange(SIZE[1]) * 10).astype(np.uint8), (SIZE[0], 1))  # column-coded
        mask = np.zeros(SIZE, np.uint8)
        mask[:, :8] = 255
        write_scene(tmp_path / "scenes", f"{number:03d}", visual, ir, mask)
    reg = _registration(tmp_path / "reg.json", 8.0)
    argv = ["--scenes", str(tmp_path / "scenes"), "--window", "8", "--split", "train:1,val:2"]
    assert main([*argv, "--out", str(tmp_path / "plain")]) == 0
    assert main([*argv, "--out", str(tmp_path / "reg"), "--registration", str(reg)]) == 0
    plain, registered = (
        tmp_path / "plain" / "IRimages" / "train",
        tmp_path / "reg" / "IRimages" / "train",
    )

    def patch(root, label, col):
        return cv2.imread(str(root / label / f"001_r00000_c{col:05d}.png"), cv2.IMREAD_UNCHANGED)

    # the registered window at column 0 shows what the thermal camera saw 8 columns right
    assert np.array_equal(patch(registered, "vegetation", 0), patch(plain, "non_vegetation", 8))
    assert not np.array_equal(patch(registered, "vegetation", 0), patch(plain, "vegetation", 0))
    # the visual patches and the labels (the mask lives in the visual frame) do not move
    assert files_of(tmp_path / "plain") == [
        tmp_path / "plain" / p.relative_to(tmp_path / "reg") for p in files_of(tmp_path / "reg")
    ]
    manifest = json.loads((tmp_path / "reg" / "patches.json").read_text())
    assert manifest["registration"]["file"] == str(reg)
    assert "registration" not in json.loads((tmp_path / "plain" / "patches.json").read_text())


def test_registration_of_other_frames_is_refused(tmp_path, capsys):
    make_scenes(tmp_path / "scenes", 2)
    reg = _registration(tmp_path / "reg.json", 0.0, shape=(32, 32))
    argv = ["--scenes", str(tmp_path / "scenes"), "--window", "8", "--split", "train:1,val:2"]
    assert main([*argv, "--out", str(tmp_path / "o"), "--registration", str(reg)]) == 2
    assert "made for thermal frames of 32x32" in capsys.readouterr().err


def test_dropped_classes_leave_their_windows_out(tmp_path):
    # class ids: left 8 columns 1 (grass), middle 8 columns 2 (unknown), right 8 columns 0
    mask = np.zeros(SIZE, np.uint8)
    mask[:, :8], mask[:, 8:16] = 1, 2
    write_scene(tmp_path / "scenes", "001", np.zeros((*SIZE, 3), np.uint8), mask * 50, mask)
    names = {0: "non_vegetation", 1: "grass", 2: "unknown"}
    kept = build_patches(tmp_path / "scenes", tmp_path / "kept", window=8, stride=8,
                         splits={"train": ["001"]}, class_ids=names)  # fmt: skip
    assert kept["counts"]["train"] == {"grass": 2, "non_vegetation": 2, "unknown": 2}
    assert "dropped_classes" not in kept
    dropped = build_patches(tmp_path / "scenes", tmp_path / "dropped", window=8, stride=8,
                            splits={"train": ["001"]}, class_ids=names,
                            drop_classes=("unknown",))  # fmt: skip
    assert dropped["counts"]["train"] == {"grass": 2, "non_vegetation": 2}
    assert dropped["dropped_classes"] == ["unknown"]
    assert not (tmp_path / "dropped" / "images" / "train" / "unknown").exists()
