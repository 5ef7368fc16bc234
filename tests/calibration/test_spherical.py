"""rect2sphere / sphere2rect: known points, round trips, the stated degenerate conventions;
pixel_polar against a port of Spherical_s.m (A.3)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.spherical import pixel_polar, rect2sphere, sphere2rect


@pytest.mark.parametrize(
    ("point", "expected"),
    [
        ([1.0, 0.0, 0.0], (1.0, 0.0, np.pi / 2)),
        ([0.0, 2.0, 0.0], (2.0, np.pi / 2, np.pi / 2)),
        ([0.0, 0.0, 3.0], (3.0, 0.0, 0.0)),  # on the axis: theta is 0 by convention
        ([0.0, 0.0, -1.0], (1.0, 0.0, np.pi)),
        ([-1.0, 0.0, 0.0], (1.0, np.pi, np.pi / 2)),  # theta in (-pi, pi]: +pi, not -pi
        ([-1.0, -0.0, 0.0], (1.0, np.pi, np.pi / 2)),
        ([1.0, 1.0, np.sqrt(2.0)], (2.0, np.pi / 4, np.pi / 4)),
        ([0.0, 0.0, 0.0], (0.0, 0.0, 0.0)),  # the origin: both angles 0 by convention
    ],
)
def test_known_points(point, expected):
    r, theta, phi = rect2sphere(point)
    np.testing.assert_allclose([r, theta, phi], expected, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64, np.int64])
def test_round_trip_and_shapes(dtype):
    rng = np.random.default_rng(0)
    points = (rng.normal(size=(4, 5, 3)) * 10).astype(dtype)
    r, theta, phi = rect2sphere(points)
    assert r.shape == theta.shape == phi.shape == (4, 5) and r.dtype == np.float64
    assert np.all((theta > -np.pi) & (theta <= np.pi)) and np.all((phi >= 0) & (phi <= np.pi))
    np.testing.assert_allclose(sphere2rect(r, theta, phi), points.astype(np.float64), atol=1e-9)


def test_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        rect2sphere(np.ones((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        rect2sphere([np.nan, 0.0, 1.0])
    with pytest.raises(ValueError, match="r must be >= 0"):
        sphere2rect(-1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="finite"):
        sphere2rect(1.0, np.inf, 0.0)


def _listing_theta(x: float, y: float) -> float:
    """theta of Spherical_s.m (A.3), ported line by line (atand, then its quadrant branches)."""
    theta = float(np.degrees(np.arctan(x / y)))
    if x >= 0 and y >= 0:
        pass
    elif x > 0 and y < 0:
        theta += 180
    elif x < 0 and y < 0:
        theta += 180
    elif x < 0 and y > 0:
        theta += 360
    return theta


def test_pixel_polar_matches_the_listing_off_the_axes():
    rng = np.random.default_rng(3)
    center = (320.0, 240.0)
    pixels = rng.uniform([0, 0], [640, 480], size=(200, 2))
    r, theta, phi = pixel_polar(pixels, center)
    x, y = pixels[:, 0] - center[0], -(pixels[:, 1] - center[1])  # image up is +y
    np.testing.assert_allclose(theta, [_listing_theta(a, b) for a, b in zip(x, y, strict=True)])
    np.testing.assert_allclose(r, np.hypot(x, y))
    np.testing.assert_allclose(phi, np.degrees(np.arctan(r / 1.0)))  # z = 1: ~90 deg


@pytest.mark.parametrize(
    ("pixel", "bearing"),
    [((11.0, 9.0), 45.0), ((11.0, 11.0), 135.0), ((9.0, 11.0), 225.0), ((9.0, 9.0), 315.0)]
    + [((10.0, 9.0), 0.0), ((11.0, 10.0), 90.0), ((10.0, 11.0), 180.0), ((9.0, 10.0), 270.0)],
)
def test_pixel_polar_bearing_is_clockwise_from_image_up(pixel, bearing):
    _, theta, _ = pixel_polar(np.array([pixel]), (10.0, 10.0))
    assert theta[0] == pytest.approx(bearing)


def test_pixel_polar_errors():
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        pixel_polar(np.zeros((3, 3)), (0.0, 0.0))
    with pytest.raises(ValueError, match="center"):
        pixel_polar(np.zeros((3, 2)), (0.0,))
    with pytest.raises(ValueError, match="NaN"):
        pixel_polar(np.array([[np.nan, 0.0]]), (0.0, 0.0))
