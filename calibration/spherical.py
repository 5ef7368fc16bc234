"""Spherical coordinates: the dissertation's pixel polar coordinates (``Spherical_s.m``, A.3) and
the kit's camera-frame conversion.

``Spherical_s.m`` (listing A.3, ``dissertation.txt`` line ~7107) converts *pixel offsets from the
principal point*, not camera-frame points: with ``x = u - cx`` and ``y = -(v - cy)`` (image up
positive), ``r = sqrt(x^2 + y^2)`` pixels, ``theta = atand(x / y)`` moved into [0, 360) by its
quadrant branches (a compass bearing: 0 straight up in the image, 90 to the right) and
``phi = atand(r / z)`` with ``z = 1``, so phi is ~90 degrees for every board ("phi was nominally
90 degrees", line ~4592). :func:`pixel_polar` follows it, with ``atan2(x, y)`` in place of the
branches; on the axes, where the listing falls through its branches, it returns the bearing
itself (x < 0, y = 0: 270 where the listing leaves -90; x = 0, y < 0: 180 where it leaves 0;
the centre: 0 where it gives NaN). These are the coordinates of RCA (eq. 13,
:mod:`calibration.fitness`).

:func:`rect2sphere` / :func:`sphere2rect` are the kit's own conversion of camera-frame points
(ISO 80000-2 "physics" order), which the thesis's eq. 8-10 write as
``X = r sin(phi) cos(theta)``, ``Y = r sin(phi) sin(theta)``, ``Z = r cos(phi)``; in the camera
frame of this package (x right, y down in the image, z along the mirror's axis)::

    r     = sqrt(x^2 + y^2 + z^2)
    theta = atan2(y, x)          azimuth about z,      in (-pi, pi]
    phi   = arccos(z / r)        polar angle from +z,  in [0, pi]

and the inverse ``(x, y, z) = r (sin(phi) cos(theta), sin(phi) sin(theta), cos(phi))``. Angles
in radians. At the origin (``r = 0``) both angles are undefined; they are returned as 0 (an
explicit convention, not an estimate). On the axis (``x = y = 0``) ``theta`` is 0.
"""

from __future__ import annotations

import numpy as np

__all__ = ["pixel_polar", "rect2sphere", "sphere2rect"]


def pixel_polar(
    pixels: np.ndarray, center, *, z: float = 1.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel polar coordinates of ``Spherical_s.m`` (A.3) around ``center``.

    Parameters
    ----------
    pixels : (..., 2) array_like, (u, v) pixels
    center : (cx, cy), pixels (the listing's ``gen_KK_est(1:2, 3)``)
    z : the listing's ``z`` (1.0), pixels

    Returns
    -------
    r : (...) float64 ndarray, distance from ``center``, pixels
    theta : (...) float64 ndarray, bearing in degrees, [0, 360): 0 up in the image, 90 right
    phi : (...) float64 ndarray, ``atand(r / z)`` in degrees

    Raises
    ------
    ValueError
        When the last axis is not of length 2, ``center`` is not 2 numbers, ``z`` is not
        positive, or a value is NaN or infinite.

    Examples
    --------
    >>> r, theta, phi = pixel_polar([[13.0, 6.0], [10.0, 14.0]], (10.0, 10.0))
    >>> r.tolist(), theta.tolist()
    ([5.0, 4.0], [36.86989764584402, 180.0])
    """
    p = np.asarray(pixels, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    if p.ndim == 0 or p.shape[-1] != 2:
        raise ValueError(f"pixels must have shape (..., 2), got {p.shape}")
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"center must be 2 finite numbers (cx, cy), got {center!r}")
    if not np.all(np.isfinite(p)):
        raise ValueError("pixels contain NaN or infinity; remove those points first")
    if not z > 0:
        raise ValueError(f"z must be positive, got {z!r}")
    x = p[..., 0] - c[0]
    y = -(p[..., 1] - c[1])
    r = np.hypot(x, y)
    theta = np.degrees(np.arctan2(x, y)) % 360.0
    phi = np.degrees(np.arctan(r / z))
    return r, theta, phi


def rect2sphere(points_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-frame Cartesian to spherical coordinates (the kit's, not ``Spherical_s.m``'s).

    Parameters
    ----------
    points_xyz : (..., 3) array_like, camera frame, any length unit

    Returns
    -------
    r : (...) float64 ndarray, distance from the origin (input unit)
    theta : (...) float64 ndarray, azimuth ``atan2(y, x)`` in radians, (-pi, pi]
    phi : (...) float64 ndarray, polar angle from +z in radians, [0, pi]; 0 at the origin

    Raises
    ------
    ValueError
        When the last axis is not of length 3 or a coordinate is NaN or infinite.

    Examples
    --------
    >>> r, theta, phi = rect2sphere([0.0, 2.0, 0.0])
    >>> float(r), float(np.degrees(theta)), float(np.degrees(phi))
    (2.0, 90.0, 90.0)
    """
    points = np.asarray(points_xyz, dtype=np.float64)
    if points.ndim == 0 or points.shape[-1] != 3:
        raise ValueError(f"points_xyz must have shape (..., 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points_xyz contains NaN or infinity; remove those points first")
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    r = np.sqrt(x**2 + y**2 + z**2)
    theta = np.arctan2(y, x)
    theta = np.where(theta == -np.pi, np.pi, theta)  # keep the half-open range (-pi, pi]
    safe_r = np.where(r > 0, r, 1.0)
    phi = np.where(r > 0, np.arccos(np.clip(z / safe_r, -1.0, 1.0)), 0.0)
    return r, theta, phi


def sphere2rect(r: np.ndarray, theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Spherical to Cartesian coordinates, the inverse of ``rect2sphere``.

    Parameters
    ----------
    r : (...) array_like, distance (>= 0)
    theta : (...) array_like, azimuth about z, radians
    phi : (...) array_like, polar angle from +z, radians

    Returns
    -------
    points_xyz : (..., 3) float64 ndarray (the three inputs broadcast together)

    Raises
    ------
    ValueError
        When ``r`` is negative or an input is NaN or infinite.
    """
    r, theta, phi = np.broadcast_arrays(
        np.asarray(r, dtype=np.float64),
        np.asarray(theta, dtype=np.float64),
        np.asarray(phi, dtype=np.float64),
    )
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(theta)) and np.all(np.isfinite(phi))):
        raise ValueError("r, theta and phi must be finite")
    if np.any(r < 0):
        raise ValueError(f"r must be >= 0, got a minimum of {float(r.min())}")
    sin_phi = np.sin(phi)
    return np.stack([r * sin_phi * np.cos(theta), r * sin_phi * np.sin(theta), r * np.cos(phi)], -1)
