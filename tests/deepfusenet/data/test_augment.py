"""augment: one affine map per pair applied to both images, photometry per stream, seeded."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import tensorflow as tf

from deepfusenet.data.augment import (
    AugmentParams,
    adjust_photometric,
    augment_pair,
    random_affine_transforms,
    warp,
)

SIZE = 32
NO_PHOTOMETRY = AugmentParams(brightness=0.0, contrast=0.0)
OFF = AugmentParams(
    rotation_deg=0, shift=0, shear=0, zoom=0, horizontal_flip=False, brightness=0, contrast=0
)


def _seed(value: int) -> tf.Tensor:
    return tf.constant([value, 7], tf.int64)


def _textured_batch(batch: int = 16, seed: int = 0) -> tuple[tf.Tensor, tf.Tensor]:
    """Visual: random green texture; thermal = 255 - green (a known function of the visual)."""
    rng = np.random.default_rng(seed)
    green = rng.uniform(0, 255, (batch, SIZE, SIZE)).astype(np.float32)
    visual = np.stack([np.full_like(green, 100.0), green, np.full_like(green, 20.0)], axis=-1)
    return tf.constant(visual), tf.constant((255.0 - green)[..., None])


def test_defaults_are_the_thesis_geometry():
    params = AugmentParams()
    assert (params.rotation_deg, params.shift, params.shear, params.zoom) == (30, 0.1, 0.2, 0.2)
    assert params.horizontal_flip and params.fill_mode == "nearest"
    assert params.geometric and params.photometric
    assert not OFF.geometric and not OFF.photometric


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("rotation_deg", -1.0, r"rotation_deg must be in \[0, 180\], got -1"),
        ("shift", 1.5, r"shift must be in \[0, 1\]"),
        ("zoom", 1.0, r"zoom must be in \[0, 0.99\]"),
        ("fill_mode", "edge", r"fill_mode must be one of"),
    ],
)
def test_params_are_validated(field, value, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(AugmentParams(), **{field: value})


def test_warp_convention_is_output_to_input_with_x_the_column():
    image = np.zeros((1, 8, 8, 1), np.float32)
    image[0, 2, 5, 0] = 1.0  # row 2, column 5
    shift_left = tf.constant([[1, 0, 3, 0, 1, 0, 0, 0]], tf.float32)  # out(x, y) = in(x + 3, y)
    out = warp(tf.constant(image), shift_left, "constant").numpy()
    assert out[0, 2, 2, 0] == 1.0 and out.sum() == 1.0


def test_flip_only_mirrors_both_images_the_same_way():
    params = dataclasses.replace(OFF, horizontal_flip=True)
    visual, thermal = _textured_batch(32)
    out_visual, out_thermal = augment_pair(visual, thermal, _seed(3), params)
    flipped = []
    for index in range(32):
        mirrored = np.array_equal(out_visual[index].numpy(), visual[index].numpy()[:, ::-1])
        kept = np.array_equal(out_visual[index].numpy(), visual[index].numpy())
        assert mirrored != kept
        expected_thermal = thermal[index].numpy()[:, ::-1] if mirrored else thermal[index].numpy()
        np.testing.assert_array_equal(out_thermal[index].numpy(), expected_thermal)
        flipped.append(mirrored)
    assert 4 < sum(flipped) < 28  # both outcomes occur, about half each


def test_all_ranges_zero_is_the_identity():
    visual, thermal = _textured_batch(4)
    out_visual, out_thermal = augment_pair(visual, thermal, _seed(0), OFF)
    np.testing.assert_array_equal(out_visual.numpy(), visual.numpy())
    np.testing.assert_array_equal(out_thermal.numpy(), thermal.numpy())


def test_transforms_stay_within_the_ranges():
    params = AugmentParams()
    rows = random_affine_transforms(_seed(1), 512, SIZE, params).numpy()
    assert rows.shape == (512, 8) and np.all(rows[:, 6:] == 0)
    linear = rows[:, [0, 1, 3, 4]].reshape(-1, 2, 2)
    # A = R(theta) Sh(phi) Z F: |det A| = zx * zy * cos(phi)
    determinant = np.abs(np.linalg.det(linear))
    assert determinant.min() >= 0.8**2 * math.cos(0.2) - 1e-5
    assert determinant.max() <= 1.2**2 + 1e-5
    # the centre moves by the shift only: |shift| <= 0.1 * SIZE on each axis
    centre = (SIZE - 1) / 2
    moved = linear @ np.array([centre, centre]) + rows[:, [2, 5]]
    assert np.abs(moved - centre).max() <= 0.1 * SIZE + 1e-4
    assert np.abs(moved - centre).max() > 0.05 * SIZE  # shifts are drawn, not all zero
    assert (np.sign(np.linalg.det(linear)) < 0).mean() == pytest.approx(0.5, abs=0.1)


def test_rotation_only_gives_rotations_up_to_30_degrees():
    params = dataclasses.replace(OFF, rotation_deg=30.0)
    rows = random_affine_transforms(_seed(2), 256, SIZE, params).numpy()
    angles = np.degrees(np.arctan2(rows[:, 3], rows[:, 0]))
    np.testing.assert_allclose(rows[:, 0], rows[:, 4], atol=1e-6)
    np.testing.assert_allclose(rows[:, 1], -rows[:, 3], atol=1e-6)
    assert np.abs(angles).max() <= 30.0 + 1e-4 and np.abs(angles).max() > 25.0


def test_geometry_is_identical_for_both_images_of_a_pair():
    visual, thermal = _textured_batch(16)
    out_visual, out_thermal = augment_pair(visual, thermal, _seed(5), NO_PHOTOMETRY)
    # bilinear warping is linear and the fill copies edge pixels: thermal = 255 - green survives
    np.testing.assert_allclose(
        out_thermal.numpy()[..., 0], 255.0 - out_visual.numpy()[..., 1], atol=1e-3
    )
    np.testing.assert_allclose(out_visual.numpy()[..., 0], 100.0, atol=1e-3)
    changed = np.abs(out_visual.numpy() - visual.numpy()).mean(axis=(1, 2, 3))
    assert (changed > 5.0).all()  # every pair was really moved


def test_photometry_is_drawn_independently_per_stream():
    visual, thermal = _textured_batch(16)
    params = dataclasses.replace(OFF, brightness=0.2, contrast=0.2)
    out_visual, out_thermal = augment_pair(visual, thermal, _seed(6), params)
    relation_error = np.abs(out_thermal.numpy()[..., 0] - (255.0 - out_visual.numpy()[..., 1]))
    assert relation_error.max() > 5.0  # the streams got different brightness/contrast
    assert out_visual.numpy().min() >= 0.0 and out_visual.numpy().max() <= 255.0


def test_brightness_only_adds_one_offset_per_image_within_range():
    images = tf.fill([64, 4, 4, 1], 128.0)
    params = dataclasses.replace(OFF, brightness=0.1)
    out = adjust_photometric(images, _seed(8), params).numpy()
    offsets = out[:, 0, 0, 0] - 128.0
    np.testing.assert_allclose(
        out - 128.0, np.broadcast_to(offsets[:, None, None, None], out.shape)
    )
    assert np.abs(offsets).max() <= 25.5 + 1e-4 and np.abs(offsets).max() > 15.0


def test_same_seed_same_augmentation_other_seed_other():
    visual, thermal = _textured_batch(4)
    first = augment_pair(visual, thermal, _seed(9), AugmentParams())[0].numpy()
    again = augment_pair(visual, thermal, _seed(9), AugmentParams())[0].numpy()
    other = augment_pair(visual, thermal, _seed(10), AugmentParams())[0].numpy()
    np.testing.assert_array_equal(first, again)
    assert np.abs(first - other).mean() > 1.0


def test_pair_images_must_have_the_same_size():
    visual, _ = _textured_batch(2)
    with pytest.raises(ValueError, match="same size"):
        augment_pair(visual, tf.zeros([2, 16, 16, 1]), _seed(0), AugmentParams())
