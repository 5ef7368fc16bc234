"""pipeline: pairs and labels stay together through shuffling, augmentation, caching, batching.

The synthetic set encodes everything in the pixels: the visual red channel is the label
(``RED_OF_LABEL``), blue is the pair's id, green a random texture, and the thermal image is
255 - green. So a batch proves by itself that each thermal image belongs to its visual image (the
relation holds pixel by pixel after the shared warp) and that each label belongs to its pair.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest
import tensorflow as tf

from deepfusenet.data.augment import AugmentParams
from deepfusenet.data.dataset import Pair, discover
from deepfusenet.data.pipeline import load_pair_arrays, make_paired_dataset

STORED = 40  # pixels on disk: the pipeline resizes to SIZE
SIZE = 32
CLASSES = ["a", "b", "c"]
PER_CLASS = 6
RED_OF_LABEL = (30.0, 120.0, 210.0)
ID_STEP = 10  # blue = ID_STEP * pair id
NO_PHOTOMETRY = AugmentParams(brightness=0.0, contrast=0.0)
# resizing the uint8 visual rounds, the float thermal does not: half a grey level at most
RESIZE_TOLERANCE = 0.5 + 1e-3


def _texture(rng: np.random.Generator) -> np.ndarray:
    noise = rng.uniform(0, 255, (STORED // 4, STORED // 4)).astype(np.float32)
    return (
        cv2.resize(noise, (STORED, STORED), interpolation=cv2.INTER_CUBIC)
        .clip(0, 255)
        .astype(np.uint8)
    )


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("paired")
    rng = np.random.default_rng(42)
    for split in ("train", "test"):
        pair_id = 0  # ids restart per split
        for label, class_name in enumerate(CLASSES):
            for tree in ("images", "IRimages"):
                (root / tree / split / class_name).mkdir(parents=True)
            for index in range(PER_CLASS):
                green = _texture(rng)
                red = np.full_like(green, int(RED_OF_LABEL[label]))
                blue = np.full_like(green, ID_STEP * pair_id)
                stem = f"{index:02d}"
                cv2.imwrite(
                    str(root / "images" / split / class_name / f"{stem}.png"),
                    np.dstack([blue, green, red]),
                )
                cv2.imwrite(
                    str(root / "IRimages" / split / class_name / f"{stem}.png"), 255 - green
                )
                pair_id += 1
    return root


@pytest.fixture(scope="module")
def train_pairs(dataset_root) -> list[Pair]:
    return discover(dataset_root).splits["train"]


def _epoch(dataset: tf.data.Dataset):
    visual, thermal, labels = [], [], []
    for inputs, label in dataset:
        visual.append(inputs["visual"].numpy())
        thermal.append(inputs["thermal"].numpy())
        labels.append(label.numpy())
    return np.concatenate(visual), np.concatenate(thermal), np.concatenate(labels)


def _pair_ids(visual: np.ndarray) -> np.ndarray:
    return np.rint(visual[:, :, :, 2].mean(axis=(1, 2)) / ID_STEP).astype(int)


def _assert_pairs_intact(visual, thermal, labels, tolerance=RESIZE_TOLERANCE):
    assert visual.dtype == thermal.dtype == np.float32 and labels.dtype == np.int32
    np.testing.assert_allclose(thermal[..., 0], 255.0 - visual[..., 1], atol=tolerance)
    np.testing.assert_array_equal(thermal[..., 0], thermal[..., 1])
    np.testing.assert_array_equal(thermal[..., 0], thermal[..., 2])
    expected_red = np.array(RED_OF_LABEL, np.float32)[labels]
    np.testing.assert_allclose(
        visual[..., 0], np.broadcast_to(expected_red[:, None, None], visual.shape[:3]), atol=1e-3
    )


def test_output_signature(train_pairs):
    dataset = make_paired_dataset(train_pairs, SIZE, 4, shuffle=False, augment=False)
    inputs_spec, label_spec = dataset.element_spec
    assert sorted(inputs_spec) == ["thermal", "visual"]
    for spec in inputs_spec.values():
        assert spec.shape.as_list() == [None, SIZE, SIZE, 3] and spec.dtype == tf.float32
    assert label_spec.shape.as_list() == [None] and label_spec.dtype == tf.int32


def test_unshuffled_unaugmented_equals_load_pair_arrays(train_pairs):
    visual, thermal, labels = _epoch(
        make_paired_dataset(train_pairs, SIZE, 5, shuffle=False, augment=False)
    )
    expected = load_pair_arrays(train_pairs, SIZE)
    for got, want in zip((visual, thermal, labels), expected, strict=True):
        np.testing.assert_array_equal(got, want)
    assert visual.shape == (len(train_pairs), SIZE, SIZE, 3)
    np.testing.assert_array_equal(labels, [p.label for p in train_pairs])
    assert visual.min() >= 0 and visual.max() <= 255


def test_pairing_and_labels_survive_shuffle_and_augmentation(train_pairs):
    dataset = make_paired_dataset(train_pairs, SIZE, 4, shuffle=True, augment=NO_PHOTOMETRY, seed=3)
    plain = load_pair_arrays(train_pairs, SIZE)[0]
    for _ in range(2):  # two epochs: reshuffled and re-augmented
        visual, thermal, labels = _epoch(dataset)
        _assert_pairs_intact(visual, thermal, labels)
        ids = _pair_ids(visual)
        assert sorted(ids) == list(range(len(train_pairs)))  # every pair exactly once
        assert list(ids) != sorted(ids)  # shuffled
        moved = np.abs(visual - plain[ids]).mean(axis=(1, 2, 3))
        assert (moved > 2.0).mean() > 0.8  # augmentation really changed the geometry


def test_photometric_augmentation_breaks_the_relation_so_the_check_can_fail(train_pairs):
    dataset = make_paired_dataset(train_pairs, SIZE, 6, shuffle=True, augment=True, seed=3)
    visual, thermal, labels = _epoch(dataset)
    assert np.abs(thermal[..., 0] - (255.0 - visual[..., 1])).max() > 5.0
    with pytest.raises(AssertionError):
        _assert_pairs_intact(visual, thermal, labels)


def test_seeded_shuffles_are_deterministic(train_pairs):
    def orders(seed: int) -> list[list[int]]:
        dataset = make_paired_dataset(train_pairs, SIZE, 6, shuffle=True, augment=False, seed=seed)
        return [list(_pair_ids(_epoch(dataset)[0])) for _ in range(2)]

    first = orders(1)
    assert first == orders(1)
    assert first[0] != first[1]  # each epoch reshuffles
    assert orders(2) != first


def test_seeded_augmentation_is_deterministic(train_pairs):
    def run(seed: int) -> np.ndarray:
        dataset = make_paired_dataset(
            train_pairs[:8], SIZE, 4, shuffle=False, augment=True, seed=seed
        )
        return _epoch(dataset)[0]

    np.testing.assert_array_equal(run(5), run(5))
    assert np.abs(run(5) - run(6)).mean() > 1.0


@pytest.mark.parametrize("cache", ["memory", "file"])
def test_cache_keeps_pairs_and_reshuffles(train_pairs, tmp_path, cache):
    cache_arg = True if cache == "memory" else str(tmp_path / "pairs.cache")
    dataset = make_paired_dataset(
        train_pairs, SIZE, 4, shuffle=True, augment=NO_PHOTOMETRY, cache=cache_arg
    )
    epochs = [_epoch(dataset) for _ in range(2)]
    for visual, thermal, labels in epochs:
        _assert_pairs_intact(visual, thermal, labels)
        assert sorted(_pair_ids(visual)) == list(range(len(train_pairs)))
    assert list(_pair_ids(epochs[0][0])) != list(_pair_ids(epochs[1][0]))
    if cache == "file":
        assert any(tmp_path.glob("pairs.cache*"))


def test_repeat_and_drop_remainder(train_pairs):
    dataset = make_paired_dataset(
        train_pairs, SIZE, 5, shuffle=True, augment=False, repeat=True, drop_remainder=True
    )
    batches = list(dataset.take(8))
    assert all(inputs["visual"].shape[0] == 5 for inputs, _ in batches)
    ids = np.concatenate([_pair_ids(inputs["visual"].numpy()) for inputs, _ in batches])
    assert len(ids) == 40 > len(train_pairs) and set(ids) == set(range(len(train_pairs)))


def test_pipeline_streams_from_disk(tmp_path, train_pairs):
    """Images are read when iterated, not when the dataset is built: nothing is preloaded."""
    pair = train_pairs[0]
    visual_copy, thermal_copy = tmp_path / "v.png", tmp_path / "t.png"
    visual_copy.write_bytes(pair.visual.read_bytes())
    thermal_copy.write_bytes(pair.thermal.read_bytes())
    dataset = make_paired_dataset(
        [Pair(visual_copy, thermal_copy, 0, "a")], SIZE, 1, shuffle=False, augment=False
    )
    cv2.imwrite(str(thermal_copy), np.full((STORED, STORED), 77, np.uint8))
    inputs, _ = next(iter(dataset))
    np.testing.assert_array_equal(inputs["thermal"].numpy(), 77.0)
    thermal_copy.write_bytes(b"broken")
    with pytest.raises(tf.errors.OpError, match=r"t\.png cannot be decoded"):
        next(iter(dataset))


@pytest.mark.parametrize("kind", ["grey8", "rgbgrey8", "grey16png", "grey16tiff"])
def test_thermal_kinds_arrive_as_three_equal_channels(tmp_path, train_pairs, kind):
    ramp = np.tile(np.linspace(0, 1, STORED, dtype=np.float32), (STORED, 1))
    files = {
        "grey8": ("t.png", (ramp * 255).astype(np.uint8)),
        "rgbgrey8": ("t.png", np.dstack([(ramp * 255).astype(np.uint8)] * 3)),
        "grey16png": ("t.png", (ramp * 40000 + 5000).astype(np.uint16)),
        "grey16tiff": ("t.tiff", (ramp * 40000 + 5000).astype(np.uint16)),
    }
    name, pixels = files[kind]
    cv2.imwrite(str(tmp_path / name), pixels)
    pair = Pair(train_pairs[0].visual, tmp_path / name, 1, "b")
    inputs, labels = next(iter(make_paired_dataset([pair], SIZE, 1, shuffle=False, augment=False)))
    thermal = inputs["thermal"].numpy()[0]
    assert thermal.shape == (SIZE, SIZE, 3) and labels.numpy().tolist() == [1]
    np.testing.assert_array_equal(thermal[..., 0], thermal[..., 2])
    assert thermal.min() >= 0.0 and thermal.max() <= 255.0
    assert thermal[:, -1, 0].mean() - thermal[:, 0, 0].mean() > 200  # the ramp spans the range
    _, arrays_thermal, _ = load_pair_arrays([pair], SIZE)
    np.testing.assert_array_equal(arrays_thermal[0], thermal)


@pytest.mark.parametrize(
    ("kwargs", "error", "message"),
    [
        ({"pairs": []}, ValueError, "no pairs given"),
        (
            {"pairs": ["a.png"]},
            TypeError,
            r"pairs\[0\] is a str; expected deepfusenet.data.dataset.Pair",
        ),
        ({"image_size": 4}, ValueError, "image_size must be >= 8, got 4"),
        ({"batch_size": 0}, ValueError, "batch_size must be >= 1"),
        ({"batch_size": 2.5}, TypeError, "batch_size must be an integer"),
        ({"augment": "yes"}, TypeError, "augment must be a bool or AugmentParams"),
        ({"cache": 3}, TypeError, "cache must be False, True or a file path"),
    ],
)
def test_bad_arguments_are_refused(train_pairs, kwargs, error, message):
    arguments = {
        "pairs": train_pairs,
        "image_size": SIZE,
        "batch_size": 2,
        "shuffle": False,
        "augment": False,
    }
    arguments.update(kwargs)
    with pytest.raises(error, match=message):
        make_paired_dataset(**arguments)


def test_flip_only_pipeline_mirrors_or_keeps_each_pair(train_pairs):
    params = AugmentParams(rotation_deg=0, shift=0, shear=0, zoom=0, brightness=0, contrast=0)
    params = dataclasses.replace(params, horizontal_flip=True)
    visual, thermal, _ = _epoch(
        make_paired_dataset(train_pairs, SIZE, 6, shuffle=False, augment=params)
    )
    plain_visual, plain_thermal, _ = load_pair_arrays(train_pairs, SIZE)
    for index in range(len(train_pairs)):
        mirrored = np.array_equal(visual[index], plain_visual[index][:, ::-1])
        assert mirrored or np.array_equal(visual[index], plain_visual[index])
        want = plain_thermal[index][:, ::-1] if mirrored else plain_thermal[index]
        np.testing.assert_array_equal(thermal[index], want)
