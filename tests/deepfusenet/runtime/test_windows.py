import numpy as np
import pytest

from deepfusenet.runtime.windows import extract_windows, pool_to_pixels, window_origins


@pytest.mark.parametrize(
    ("height", "width", "window", "stride"), [(8, 8, 4, 4), (10, 13, 4, 3), (5, 5, 5, 1)]
)
def test_windows_cover_every_pixel(height, width, window, stride):
    origins = window_origins(height, width, window, stride)
    covered = np.zeros((height, width), dtype=bool)
    for r, c in origins:
        assert 0 <= r <= height - window and 0 <= c <= width - window
        covered[r : r + window, c : c + window] = True
    assert covered.all()


def test_extract_windows_returns_the_pixels_under_each_window():
    image = np.arange(6 * 7 * 3).reshape(6, 7, 3)
    origins = window_origins(6, 7, 4, 3)
    windows = extract_windows(image, origins, 4)
    assert windows.shape == (len(origins), 4, 4, 3)
    for (r, c), win in zip(origins, windows, strict=True):
        np.testing.assert_array_equal(win, image[r : r + 4, c : c + 4])


def test_pool_averages_overlapping_scores():
    origins = np.array([[0, 0], [0, 2]])
    pooled = pool_to_pixels(np.array([1.0, 0.0]), origins, 4, (4, 6))
    np.testing.assert_allclose(pooled[:, :2], 1.0)
    np.testing.assert_allclose(pooled[:, 2:4], 0.5)
    np.testing.assert_allclose(pooled[:, 4:], 0.0)


def test_uncovered_pixels_are_nan():
    pooled = pool_to_pixels(np.array([1.0]), np.array([[0, 0]]), 2, (3, 3))
    assert np.isnan(pooled[2, 2]) and pooled[0, 0] == 1.0


def test_frame_smaller_than_window_is_refused():
    with pytest.raises(ValueError, match="smaller than the 8x8 window"):
        window_origins(4, 10, 8, 2)
    with pytest.raises(ValueError, match="must be positive"):
        window_origins(4, 10, 2, 0)
