"""image_io: visual/thermal readers, the thermal normalisation, truncation and resizing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from preprocessing import image_io


def _gradient(shape=(32, 40), high=255, dtype=np.uint8) -> np.ndarray:
    row = np.linspace(0, high, shape[1]).astype(dtype)
    return np.tile(row, (shape[0], 1))


def test_read_visual_returns_rgb_order(tmp_path):
    bgr = np.zeros((8, 8, 3), np.uint8)
    bgr[..., 2] = 200  # red in OpenCV's BGR order
    cv2.imwrite(str(tmp_path / "red.png"), bgr)
    rgb = image_io.read_visual(tmp_path / "red.png")
    assert rgb.shape == (8, 8, 3) and rgb.dtype == np.uint8
    assert (rgb[..., 0] == 200).all() and (rgb[..., 1:] == 0).all()


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_read_visual_scales_16_bit_to_8(tmp_path, suffix):
    path = tmp_path / f"v{suffix}"
    cv2.imwrite(str(path), np.full((8, 8, 3), 0x8000, np.uint16))
    assert (image_io.read_visual(path) == 0x80).all()


def test_read_visual_repeats_grey(tmp_path):
    grey = _gradient()
    cv2.imwrite(str(tmp_path / "g.png"), grey)
    rgb = image_io.read_visual(tmp_path / "g.png")
    np.testing.assert_array_equal(rgb, np.repeat(grey[:, :, None], 3, axis=2))


def test_thermal_8_bit_grey_is_used_as_is(tmp_path):
    grey = _gradient()
    cv2.imwrite(str(tmp_path / "t.png"), grey)
    thermal = image_io.read_thermal(tmp_path / "t.png")
    assert thermal.dtype == np.float32 and thermal.shape == grey.shape
    np.testing.assert_array_equal(thermal, grey.astype(np.float32))


def test_thermal_rgb_encoded_grey_is_channel_mean(tmp_path):
    grey = _gradient(high=240)
    encoded = np.dstack([grey, grey + 3, grey + 6])  # within RGB_GREY_TOLERANCE
    cv2.imwrite(str(tmp_path / "t.png"), encoded)
    np.testing.assert_allclose(image_io.read_thermal(tmp_path / "t.png"), grey + 3.0)


def test_thermal_false_colour_is_refused(tmp_path):
    colour = np.zeros((8, 8, 3), np.uint8)
    colour[..., 0] = 255
    cv2.imwrite(str(tmp_path / "palette.png"), colour)
    with pytest.raises(ValueError, match=r"palette\.png.*false-colour palette"):
        image_io.read_thermal(tmp_path / "palette.png")


@pytest.mark.parametrize("suffix", [".png", ".tif", ".tiff"])
def test_thermal_16_bit_is_stretched_between_percentiles(tmp_path, suffix):
    raw = _gradient((20, 201), high=20000, dtype=np.uint16) + 10000
    path = tmp_path / f"t{suffix}"
    cv2.imwrite(str(path), raw)
    thermal = image_io.read_thermal(path)
    low, high = np.percentile(raw, image_io.STRETCH_PERCENTILES)
    expected = np.clip((raw.astype(np.float64) - low) * 255.0 / (high - low), 0, 255)
    np.testing.assert_allclose(thermal, expected, atol=1e-3)
    assert thermal.min() == 0.0 and thermal.max() == 255.0
    assert image_io.thermal_bit_depth(path) == 16


def test_16_bit_colour_thermal_is_refused(tmp_path):
    cv2.imwrite(str(tmp_path / "t.png"), np.zeros((8, 8, 3), np.uint16))
    with pytest.raises(ValueError, match="must be 8-bit"):
        image_io.read_thermal(tmp_path / "t.png")


def test_missing_and_undecodable_files_are_named(tmp_path):
    with pytest.raises(ValueError, match=r"nope\.png does not exist"):
        image_io.read_visual(tmp_path / "nope.png")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    with pytest.raises(ValueError, match=r"junk\.png cannot be decoded"):
        image_io.read_visual(tmp_path / "junk.png")


@pytest.mark.parametrize("suffix", [".png", ".jpg"])
def test_truncated_files_are_refused_not_half_decoded(tmp_path, suffix):
    rng = np.random.default_rng(0)
    path = tmp_path / f"whole{suffix}"
    cv2.imwrite(str(path), rng.integers(0, 256, (48, 48, 3), dtype=np.uint8))
    data = path.read_bytes()
    assert image_io.find_truncation(data) is None
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: len(data) * 2 // 3])
    assert image_io.find_truncation(cut.read_bytes()) is not None
    with pytest.raises(ValueError, match=r"cut\.(png|jpg).*truncated"):
        image_io.read_visual(cut)


@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
@pytest.mark.parametrize("shape", [(64, 80), (16, 16), (64, 80, 3), (64, 64, 1)])
def test_resize_square(shape, dtype):
    image = np.full(shape, 100, dtype)
    resized = image_io.resize_square(image, 32)
    assert resized.shape == (32, 32) + shape[2:] and resized.dtype == dtype
    np.testing.assert_allclose(resized, 100)


def test_resize_square_keeps_an_image_of_the_right_size_untouched():
    image = np.arange(32 * 32, dtype=np.float32).reshape(32, 32)
    assert image_io.resize_square(image, 32) is image
    with pytest.raises(ValueError, match="positive"):
        image_io.resize_square(image, 0)


def test_is_image_file_ignores_junk():
    assert image_io.is_image_file("a/b/x.PNG") and image_io.is_image_file("x.tiff")
    for name in (".DS_Store", "Thumbs.db", "notes.txt", "._x.png"):
        assert not image_io.is_image_file(name)


def test_images_by_stem_keeps_the_first_and_lists_the_rest(tmp_path):
    for name in ("b.png", "a.png", "a.jpg", "a.tif", "c.txt", ".hidden.png", "Thumbs.db"):
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "d.png").mkdir()  # a folder with an image-like name is not an image
    by_stem, duplicates = image_io.images_by_stem(tmp_path)
    assert by_stem == {"a": tmp_path / "a.jpg", "b": tmp_path / "b.png"}
    assert duplicates == [
        (tmp_path / "a.jpg", tmp_path / "a.png"),
        (tmp_path / "a.jpg", tmp_path / "a.tif"),
    ]
    assert image_io.images_by_stem(tmp_path / "d.png") == ({}, [])


def test_read_mask_ids_keeps_stored_values_and_refuses_colour(tmp_path):
    from preprocessing.image_io import read_mask_ids

    ids = np.array([[0, 1], [2, 300]], dtype=np.uint16)
    cv2.imwrite(str(tmp_path / "ids.png"), ids)
    np.testing.assert_array_equal(read_mask_ids(tmp_path / "ids.png"), ids)
    cv2.imwrite(str(tmp_path / "rgb.png"), np.zeros((2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="rgb.png has shape .* single-channel"):
        read_mask_ids(tmp_path / "rgb.png")
    with pytest.raises(ValueError, match="gone.png is missing"):
        read_mask_ids(tmp_path / "gone.png")
