"""Scene folders: matching by stem, every problem reported, size and channel checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from preprocessing.atomic_io import write_bytes_atomic
from preprocessing.scene_io import (
    SceneError,
    discover_scenes,
    load_scene,
    overlay,
    pair_scene_folders,
    read_mask,
    staged_folder,
    write_png,
    write_scene,
)


def _write(path, image):
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def _folders(tmp_path, names=("a", "b"), ir_shape=(16, 20), mask_channels=1):
    for name in names:
        _write(tmp_path / "visual" / f"{name}.png", np.full((16, 20, 3), 100, np.uint8))
        _write(tmp_path / "ir" / f"{name}.png", np.full(ir_shape, 50, np.uint8))
        mask = np.zeros((16, 20), np.uint8)
        mask[:8] = 255
        if mask_channels == 3:
            mask = np.repeat(mask[:, :, None], 3, axis=2)
        _write(tmp_path / "masks" / f"{name}.png", mask)
    return tmp_path / "visual", tmp_path / "ir", tmp_path / "masks"


def test_discover_matches_by_stem_across_extensions(tmp_path):
    visual, ir, masks = _folders(tmp_path)
    (ir / "b.png").rename(ir / "b.bmp")
    (visual / "notes.txt").write_text("not an image")
    scenes = pair_scene_folders(visual, ir, masks)
    assert [s.name for s in scenes] == ["a", "b"]
    assert scenes[1].ir.name == "b.bmp"
    loaded = load_scene(scenes[0])
    assert loaded.visual.shape == (16, 20, 3) and loaded.ir.dtype == np.float32
    assert loaded.mask.dtype == bool and loaded.mask.sum() == 8 * 20


def test_every_unmatched_name_is_reported_at_once(tmp_path):
    visual, ir, masks = _folders(tmp_path)
    (ir / "a.png").unlink()
    (masks / "b.png").unlink()
    _write(ir / "extra.png", np.zeros((4, 4), np.uint8))
    with pytest.raises(SceneError) as caught:
        pair_scene_folders(visual, ir, masks)
    message = str(caught.value)
    assert "1 visual image(s) have no IR image" in message and ": a" in message
    assert "1 IR image(s) have no visual image" in message and "extra" in message
    assert "no mask image" in message and "b" in message


def test_empty_and_missing_folders(tmp_path):
    (tmp_path / "visual").mkdir()
    with pytest.raises(SceneError, match="holds no images"):
        pair_scene_folders(tmp_path / "visual", tmp_path / "visual")
    with pytest.raises(SceneError, match="does not exist"):
        pair_scene_folders(tmp_path / "visual", tmp_path / "nowhere")


def test_size_mismatch_refused_unless_resize_ir(tmp_path):
    visual, ir, masks = _folders(tmp_path, names=("a",), ir_shape=(8, 10))
    scene = pair_scene_folders(visual, ir, masks)[0]
    with pytest.raises(ValueError, match="--resize-ir"):
        load_scene(scene)
    assert load_scene(scene, resize_ir=True).ir.shape == (16, 20)


def test_multichannel_mask_is_refused(tmp_path):
    visual, ir, masks = _folders(tmp_path, names=("a",), mask_channels=3)
    with pytest.raises(ValueError, match="single-channel"):
        read_mask(masks / "a.png")


def test_atomic_writes_leave_no_temporary_files(tmp_path):
    write_bytes_atomic(tmp_path / "x" / "data.bin", b"abc")
    write_png(tmp_path / "x" / "rgb.png", np.zeros((3, 4, 3), np.uint8))
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == ["data.bin", "rgb.png"]
    assert (tmp_path / "x" / "data.bin").read_bytes() == b"abc"


def test_two_images_with_one_stem_are_refused(tmp_path):
    visual, ir, masks = _folders(tmp_path)
    _write(ir / "a.bmp", np.full((16, 20), 50, np.uint8))
    with pytest.raises(
        SceneError, match=r"IR folder .*ir has two images named 'a' \(a.bmp, a.png\)"
    ):
        pair_scene_folders(visual, ir, masks)


def test_discover_scenes_of_a_scene_layout_folder(tmp_path):
    _folders(tmp_path)
    scenes = discover_scenes(tmp_path)
    assert [s.name for s in scenes] == ["a", "b"] and scenes[0].mask == tmp_path / "masks" / "a.png"
    assert all(s.mask is None for s in discover_scenes(tmp_path, require_masks=False))
    (tmp_path / "masks" / "b.png").unlink()
    with pytest.raises(
        SceneError, match=r"(?s)1 problem\(s\).*1 visual image\(s\) have no mask image.*b\.png"
    ):
        discover_scenes(tmp_path)
    assert len(discover_scenes(tmp_path, require_masks=False)) == 2  # masks/ is not read
    (tmp_path / "masks" / "a.png").unlink()
    (tmp_path / "masks").rmdir()
    with pytest.raises(SceneError, match="lacks masks/"):
        discover_scenes(tmp_path)
    with pytest.raises(SceneError, match="does not exist"):
        discover_scenes(tmp_path / "nowhere")


def test_write_png_takes_rgb_and_write_scene_round_trips(tmp_path):
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    write_png(tmp_path / "red.png", rgb)
    assert tuple(cv2.imread(str(tmp_path / "red.png"))[0, 0]) == (0, 0, 200)  # OpenCV reads BGR
    with pytest.raises(ValueError, match=r"shape \(4, 5, 2\)"):
        write_png(tmp_path / "bad.png", np.zeros((4, 5, 2), np.uint8))
    mask = np.zeros((4, 5), np.uint8)
    mask[:2] = 255
    scene = write_scene(tmp_path / "s", "one", rgb, np.full((4, 5), 300, np.uint16), mask)
    assert discover_scenes(tmp_path / "s") == [scene]
    loaded = load_scene(scene)
    np.testing.assert_array_equal(loaded.visual, rgb)
    np.testing.assert_array_equal(loaded.mask, mask != 0)
    with pytest.raises(ValueError, match="visual must be"):
        write_scene(tmp_path / "s", "two", rgb[..., 0], mask)


def test_staged_folder_replaces_only_when_complete(tmp_path):
    out = tmp_path / "out"
    with staged_folder(out, replace=False) as staging:
        (staging / "a.txt").write_text("first")
    assert (out / "a.txt").read_text() == "first" and (out.stat().st_mode & 0o777) == 0o755
    with pytest.raises(RuntimeError, match="half-way"):
        with staged_folder(out, replace=True) as staging:
            (staging / "b.txt").write_text("second")
            raise RuntimeError("half-way")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]
    with pytest.raises(OSError):
        with staged_folder(out, replace=False) as staging:
            (staging / "c.txt").write_text("third")
    with staged_folder(out, replace=True) as staging:
        (staging / "d.txt").write_text("fourth")
    assert sorted(p.name for p in out.iterdir()) == ["d.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # nothing left beside it


def test_overlay_draws_the_mask_alone_against_the_truth_and_the_truth_alone():
    frame = np.full((1, 4, 3), 100, np.uint8)
    mask = np.array([[True, True, False, False]])
    truth = np.array([[True, False, True, False]])
    tinted = overlay(frame, mask)
    np.testing.assert_array_equal(tinted[0, 0], [55, 170, 55])  # 0.55 * 100 + 0.45 * (0, 255, 0)
    np.testing.assert_array_equal(tinted[0, 2], [100, 100, 100])
    compared = overlay(frame, mask, truth)
    np.testing.assert_array_equal(compared[0], [[0, 200, 0], [230, 0, 0], [0, 90, 255], [45] * 3])
    np.testing.assert_array_equal(overlay(frame, None, truth)[0, :2], [[255] * 3, [45] * 3])
    with pytest.raises(ValueError, match="got neither"):
        overlay(frame, None)
