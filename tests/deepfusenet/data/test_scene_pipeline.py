"""Scene pipeline: split by scene, crops, one geometry for images and mask, full frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.data.augment import AugmentParams
from deepfusenet.data.scene_pipeline import load_scene_frames, split_scene_frames, training_dataset


def blocky(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """(H, W) uint8 of 8 x 8 blocks, each 30 or 220: a mask follows from it exactly."""
    cells = rng.choice(np.array([30, 220], np.uint8), size=(-(-height // 8), -(-width // 8)))
    return np.kron(cells, np.ones((8, 8), np.uint8))[:height, :width]


def write_scenes(root: Path, count: int = 6, height: int = 40, width: int = 48) -> Path:
    rng = np.random.default_rng(0)
    for kind in ("visual", "ir", "masks"):
        (root / kind).mkdir(parents=True)
    for number in range(1, count + 1):
        grey = blocky(rng, height, width)
        name = f"{number:03d}.png"
        cv2.imwrite(str(root / "visual" / name), np.dstack([grey, 255 - grey, grey]))
        cv2.imwrite(str(root / "ir" / name), grey)
        cv2.imwrite(str(root / "masks" / name), np.where(grey > 128, 255, 0).astype(np.uint8))
    return root


def test_split_by_scene_gives_full_frames(tmp_path):
    split = split_scene_frames(write_scenes(tmp_path), "train:1-4,val:5,test:6")
    assert [frame.name for frame in split["train"]] == ["001", "002", "003", "004"]
    assert [frame.name for frame in split["test"]] == ["006"]
    frame = split["val"][0]
    assert frame.visual.shape == (40, 48, 3) and frame.thermal.shape == (40, 48, 3)
    assert set(np.unique(frame.mask)) <= {0, 1}
    assert frame.inputs()["thermal"].shape == (1, 40, 48, 3)


def test_augmentation_keeps_mask_and_images_aligned(tmp_path):
    train = split_scene_frames(write_scenes(tmp_path), "train:1-6")["train"]
    params = AugmentParams(brightness=0.0, contrast=0.0)  # geometry only: the mask is recomputable
    dataset = training_dataset(train, crop=32, batch_size=16, seed=3, augment=params)
    inputs, mask = next(iter(dataset))
    visual, thermal, mask = (np.asarray(a) for a in (inputs["visual"], inputs["thermal"], mask))
    assert visual.shape == (16, 32, 32, 3) and mask.shape == (16, 32, 32, 1)
    assert set(np.unique(mask)) <= {0.0, 1.0}  # nearest neighbour: labels stay labels
    from_visual = visual[..., 0] > 125
    from_thermal = thermal[..., 0] > 125
    # bilinear edges may differ from nearest-neighbour labels by a pixel; the rest must agree
    assert np.mean(from_visual == (mask[..., 0] == 1)) > 0.97
    assert np.mean(from_thermal == (mask[..., 0] == 1)) > 0.97
    # and the geometry did change the crops (otherwise this test proves nothing)
    unaugmented = training_dataset(train, crop=32, batch_size=16, seed=3, augment=None)
    plain = np.asarray(next(iter(unaugmented))[0]["visual"])
    assert np.mean(np.abs(plain - visual)) > 5.0


def test_photometry_is_drawn_per_stream(tmp_path):
    train = split_scene_frames(write_scenes(tmp_path), "train:1-6")["train"]
    params = AugmentParams(
        rotation_deg=0, shift=0, shear=0, zoom=0, horizontal_flip=False, brightness=0.3
    )
    augmented = next(iter(training_dataset(train, crop=32, batch_size=8, seed=1, augment=params)))
    plain = next(iter(training_dataset(train, crop=32, batch_size=8, seed=1, augment=None)))
    shift_visual = np.mean(
        np.asarray(augmented[0]["visual"]) - np.asarray(plain[0]["visual"]), (1, 2, 3)
    )
    shift_thermal = np.mean(
        np.asarray(augmented[0]["thermal"]) - np.asarray(plain[0]["thermal"]), (1, 2, 3)
    )
    np.testing.assert_array_equal(augmented[1], plain[1])  # no geometry: masks untouched
    assert not np.allclose(shift_visual, shift_thermal, atol=1.0)


def test_same_seed_same_batches(tmp_path):
    train = split_scene_frames(write_scenes(tmp_path), "train:1-6")["train"]
    first = next(iter(training_dataset(train, crop=16, batch_size=4, seed=7)))
    second = next(iter(training_dataset(train, crop=16, batch_size=4, seed=7)))
    np.testing.assert_array_equal(first[0]["visual"], second[0]["visual"])
    np.testing.assert_array_equal(first[1], second[1])


@pytest.mark.parametrize("dropout", [0.0, 0.5])
def test_a_number_of_steps_gives_the_first_batches_of_the_endless_sequence(tmp_path, dropout):
    train = split_scene_frames(write_scenes(tmp_path), "train:1-6")["train"]
    options = dict(crop=16, batch_size=4, seed=7, modality_dropout=dropout)
    endless = list(training_dataset(train, **options).take(3))
    drawn = list(training_dataset(train, **options, steps=3))
    assert len(drawn) == 3
    for (x_endless, y_endless), (x_drawn, y_drawn) in zip(endless, drawn, strict=True):
        for stream in ("visual", "thermal"):
            np.testing.assert_array_equal(x_endless[stream], x_drawn[stream])
        np.testing.assert_array_equal(y_endless, y_drawn)
    with pytest.raises(ValueError, match="steps=0"):
        training_dataset(train, crop=16, steps=0)


def test_bad_crop_and_split_are_refused(tmp_path):
    root = write_scenes(tmp_path)
    train = split_scene_frames(root, "train:1-6")["train"]
    with pytest.raises(ValueError, match="--crop 64 is larger than training scene"):
        training_dataset(train, crop=64)
    with pytest.raises(ValueError, match="selects no train scenes"):
        split_scene_frames(root, "val:1-6")


def test_a_mask_of_another_size_names_the_file(tmp_path):
    root = write_scenes(tmp_path)
    cv2.imwrite(str(root / "masks" / "002.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(ValueError, match="002.png"):
        split_scene_frames(root, "train:1-6")


def test_a_mask_with_more_than_two_values_names_the_file(tmp_path):
    for folder in ("visual", "ir", "masks"):
        (tmp_path / folder).mkdir()
    cv2.imwrite(str(tmp_path / "visual" / "s0.png"), np.zeros((16, 16, 3), np.uint8))
    cv2.imwrite(str(tmp_path / "ir" / "s0.png"), np.zeros((16, 16), np.uint8))
    grey = (np.arange(256).reshape(16, 16) % 3 * 100).astype(np.uint8)  # 0, 100, 200
    cv2.imwrite(str(tmp_path / "masks" / "s0.png"), grey)
    with pytest.raises(ValueError, match=r"mask .*s0.png holds 3 values \(0, 100, 200\)"):
        load_scene_frames(tmp_path)
    cv2.imwrite(str(tmp_path / "masks" / "s0.png"), (grey > 0).astype(np.uint8) * 255)
    assert load_scene_frames(tmp_path)[0].mask.max() == 1


def test_a_registration_warps_the_thermal_frames_before_any_crop(tmp_path):
    import json

    from preprocessing.image_io import read_thermal
    from preprocessing.registration_file import read_registration
    from tests.preprocessing.registration_cases import rig_document

    root = write_scenes(tmp_path / "scenes", count=3)
    matrix = [[1.0, 0.0, -5.0], [0.0, 1.0, 3.0], [0.0, 0.0, 1.0]]
    (tmp_path / "reg.json").write_text(json.dumps(rig_document(matrix, (40, 48))))
    registration = read_registration(tmp_path / "reg.json")
    plain = split_scene_frames(root, "train:1-2,val:3")
    warped = split_scene_frames(root, "train:1-2,val:3", registration=registration)
    thermal = read_thermal(root / "ir" / "003.png")
    expected = cv2.warpPerspective(thermal, np.array(matrix), (48, 40), flags=cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)  # fmt: skip
    frame = warped["val"][0]
    assert np.allclose(frame.thermal[..., 0], expected) and np.allclose(
        frame.thermal[..., 2], expected
    )
    assert not np.allclose(frame.thermal, plain["val"][0].thermal)
    assert np.array_equal(frame.visual, plain["val"][0].visual)  # visual and mask stay as stored
    assert np.array_equal(frame.mask, plain["val"][0].mask)
    other = tmp_path / "other.json"
    other.write_text((tmp_path / "reg.json").read_text().replace("[40, 48]", "[20, 24]"))
    with pytest.raises(ValueError, match="made for thermal frames of 24x20"):
        split_scene_frames(root, "train:1-2,val:3", registration=read_registration(other))
