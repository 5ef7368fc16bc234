"""check_data: a summary and exit code 0, or every problem and exit code 1."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.data.check_data import check_data, main
from deepfusenet.data.dataset import discover, fingerprint

REPO_ROOT = Path(__file__).resolve().parents[3]


def _make_dataset(root: Path) -> Path:
    """2 classes; visual 48x40 JPEG, thermal 32x32 8-bit PNG, except 16-bit TIFF in test/."""
    ramp = np.tile(np.arange(32, dtype=np.uint8) * 8, (32, 1))
    counts = {"train": 3, "val": 1, "test": 2}
    for split, n in counts.items():
        for class_name in ("grass", "pavement"):
            for tree in ("images", "IRimages"):
                (root / tree / split / class_name).mkdir(parents=True)
            for index in range(n):
                visual = np.full((40, 48, 3), 60 * index, np.uint8)
                cv2.imwrite(str(root / "images" / split / class_name / f"{index}.jpg"), visual)
                thermal_dir = root / "IRimages" / split / class_name
                if split == "test":
                    cv2.imwrite(str(thermal_dir / f"{index}.tif"), ramp.astype(np.uint16) * 200)
                else:
                    cv2.imwrite(str(thermal_dir / f"{index}.png"), ramp)
    (root / "images" / "train" / "grass" / "Thumbs.db").write_bytes(b"\0")
    return root


def test_summary_of_a_valid_dataset(tmp_path, capsys):
    root = _make_dataset(tmp_path)
    assert check_data(root) == 0
    out = capsys.readouterr().out
    assert f"dataset {root.resolve()}: OK" in out
    assert "classes (2): grass, pavement" in out
    lines = out.splitlines()
    assert [line.split() for line in lines if line.split()[0] in ("train", "val", "test")] == [
        ["train", "6", "3", "3"],
        ["val", "2", "1", "1"],
        ["test", "4", "2", "2"],
    ]
    assert "visual image sizes (W x H): 48x40 (12 files)" in out
    assert "thermal image sizes (W x H): 32x32 (12 files)" in out
    assert "thermal bit depth / encoding: 8-bit grey (8 files), 16-bit grey (4 files)" in out
    assert f"fingerprint: {fingerprint(discover(root))}" in out


def test_every_problem_is_printed_including_decode_only_ones(tmp_path, capsys):
    root = _make_dataset(tmp_path)
    cv2.imwrite(str(root / "images/val/grass/extra.jpg"), np.zeros((8, 8, 3), np.uint8))
    colour = np.dstack([np.zeros((32, 32), np.uint8), np.full((32, 32), 200, np.uint8)] * 2)[
        ..., :3
    ]
    cv2.imwrite(str(root / "IRimages/train/pavement/1.png"), colour)  # false colour, no palette
    assert check_data(root) == 2
    out = capsys.readouterr().out
    assert "2 problem(s)" in out
    assert "  - images/val/grass/extra.jpg has no thermal partner IRimages/val/grass/extra.*" in out
    assert "thermal image file IRimages/train/pavement/1.png: thermal frame has 3 different" in out


def test_missing_trees_are_reported(tmp_path, capsys):
    assert check_data(tmp_path) == 2
    out = capsys.readouterr().out
    assert "images/ is missing" in out and "IRimages/ is missing" in out


def test_main_parses_data_argument(tmp_path, capsys):
    assert main(["--data", str(_make_dataset(tmp_path))]) == 0
    assert "OK" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exit_info:
        main([])
    assert exit_info.value.code == 2


def test_module_command_line_exit_codes(tmp_path):
    good = _make_dataset(tmp_path / "good")
    command = [sys.executable, "-m", "deepfusenet.data.check_data", "--data"]
    ok = subprocess.run([*command, str(good)], capture_output=True, text=True, cwd=REPO_ROOT)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    (good / "IRimages/test/grass/0.tif").unlink()
    bad = subprocess.run([*command, str(good)], capture_output=True, text=True, cwd=REPO_ROOT)
    assert bad.returncode == 2
    assert "images/test/grass/0.jpg has no thermal partner" in bad.stdout
