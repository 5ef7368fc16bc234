"""Omnidirectional (O-D) "donut" images: unwrapping to a panorama, the inverse, and the
polar / spherical coordinates of pixels (dissertation sections 3.1.1 and 3.2.1, eq. 1-3 and 8-10).

NumPy/OpenCV only. The remapping tables are computed once per camera geometry
(:func:`unwrap_maps`, :func:`rewrap_maps`) and reused for every frame (:func:`unwrap`,
:func:`rewrap` are one ``cv2.remap`` each).

The equation numbers name the dissertation's steps these functions stand for (the pixel's polar
coordinates, the lift to the viewing sphere); the conventions below
are this module's own, stated in full so that nothing depends on reading the thesis.

Conventions (shared by every function here)
-------------------------------------------
Image coordinates are ``(u, v)`` = (column, row) in pixels, ``u`` to the right, ``v`` down; the
donut's centre ``(cx, cy)`` is the mirror axis' image (the principal point of ``K``).

- Polar coordinates of a donut pixel (eq. 1-2): ``r = hypot(u - cx, v - cy)`` (pixels) and the
  azimuth ``theta = atan2(cy - v, u - cx)`` wrapped to ``[0, 2 pi)``: ``theta = 0`` points to the
  right of the centre (+u) and ``theta`` grows **counter-clockwise as the image is displayed**
  (towards the top of the image first), unless ``clockwise=True``.
- Panorama of shape ``(H, W)`` (181 x 1760 by default, Table 20; not an equation of the thesis):
  row ``i`` samples the radius ``r_i = r_outer - (r_outer - r_inner) * i / (H - 1)``, so
  **row 0 is the outer radius** (farthest from the centre: the top of the panorama for a camera
  looking up at its mirror) and row ``H - 1`` is the inner radius; column ``j`` samples the
  azimuth ``theta_j = 2 pi j / W``, so **column 0 is theta = 0** (the +u direction) and the
  columns run in the direction of increasing ``theta``; column ``W`` would be column 0 again.
- Spherical coordinates of a pixel (eq. 8-10) under the unified (Mei) mirror model with mirror
  parameter ``xi``: the pixel is lifted to the unit viewing sphere; ``theta`` is the same azimuth
  as above and ``phi`` is the angle between the viewing ray and the mirror axis (the camera's +z,
  pointing from the camera towards the mirror), in radians: ``phi = 0`` on the axis,
  ``phi = pi/2`` on the mirror's horizontal plane. ``r`` is the pixel's image radius (pixels).

References
----------
C. Mei and P. Rives, "Single view point omnidirectional camera calibration from planar grids",
ICRA 2007, doi:10.1109/ROBOT.2007.364084 (the unified model used by the spherical lift).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

PANORAMA_SHAPE = (181, 1760)
"""The dissertation's unwrapped panorama size (rows, columns)."""

Maps = tuple[np.ndarray, np.ndarray]


def _check_geometry(center: Sequence[float], r_inner: float, r_outer: float) -> tuple[float, ...]:
    try:
        cx, cy = (float(c) for c in center)
    except (TypeError, ValueError):
        raise ValueError(
            f"center must be two numbers (cx, cy) in pixels, got {center!r}; pass e.g. "
            "center=(320.0, 240.0) or take it from K with geometry_from_calibration()"
        ) from None
    try:
        r_in, r_out = float(r_inner), float(r_outer)
    except (TypeError, ValueError):
        raise ValueError(
            f"r_inner and r_outer must be numbers in pixels, got {r_inner!r} and {r_outer!r}"
        ) from None
    values = (cx, cy, r_in, r_out)
    if not all(math.isfinite(x) for x in values):
        raise ValueError(f"center {center!r} and radii ({r_inner!r}, {r_outer!r}) must be finite")
    if r_in < 0 or r_out <= r_in:
        raise ValueError(
            f"need 0 <= r_inner < r_outer, got r_inner={r_in} and r_outer={r_out}; the ring "
            "between them is what gets unwrapped (r_inner may be 0 for a full disc)"
        )
    return values


def _check_shape(shape: Sequence[int], name: str, min_rows: int, min_cols: int) -> tuple[int, int]:
    try:
        rows, cols = (int(s) for s in tuple(shape)[:2])
        exact = all(float(s) == int(s) for s in tuple(shape)[:2]) and len(tuple(shape)) >= 2
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (rows, columns) integers, got {shape!r}") from None
    if not exact or rows < min_rows or cols < min_cols:
        raise ValueError(
            f"{name} must be (rows, columns) integers with rows >= {min_rows} and columns >= "
            f"{min_cols}, got {shape!r}"
        )
    return rows, cols


def _check_maps(maps: Maps, *, allow_fixed_point: bool = False) -> tuple[np.ndarray, np.ndarray]:
    if not isinstance(maps, tuple | list) or len(maps) != 2:
        raise TypeError(
            "maps must be the (map_x, map_y) pair returned by unwrap_maps()/rewrap_maps(), got "
            f"{type(maps).__name__}"
        )
    first, second = maps
    if (
        allow_fixed_point
        and isinstance(first, np.ndarray)
        and first.dtype == np.int16
        and first.ndim == 3
        and first.shape[2] == 2
        and isinstance(second, np.ndarray)
        and second.dtype == np.uint16
        and second.shape == first.shape[:2]
    ):
        return first, second
    for name, m in (("map_x", first), ("map_y", second)):
        if not isinstance(m, np.ndarray) or m.dtype != np.float32 or m.ndim != 2:
            kinds = "float32 (map_x, map_y)" + (
                " or the fixed-point pair from fixed_point_maps()" if allow_fixed_point else ""
            )
            raise TypeError(
                f"{name} must be a 2-D float32 ndarray ({kinds}), got "
                f"{getattr(m, 'dtype', type(m).__name__)} with shape {getattr(m, 'shape', None)}"
            )
    if first.shape != second.shape:
        raise ValueError(f"map_x {first.shape} and map_y {second.shape} differ in shape")
    return first, second


def fixed_point_maps(maps: Maps) -> tuple[np.ndarray, np.ndarray]:
    """Convert float32 unwrapping maps to OpenCV's fixed-point form (faster ``remap``).

    ``cv2.convertMaps(..., cv2.CV_16SC2)``: integer coordinates plus a 5-bit sub-pixel index,
    i.e. 1/32-pixel precision, which is below the interpolation error of any real frame. On
    3-channel frames ``remap`` with these runs about twice as fast (``tests/bench/bench_omni.py``).

    Returns
    -------
    (int16 (H, W, 2), uint16 (H, W)) pair accepted by :func:`unwrap`.
    """
    map_x, map_y = _check_maps(maps)
    return cv2.convertMaps(map_x, map_y, cv2.CV_16SC2)


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name} must be a NumPy array, got {type(image).__name__}")
    if image.ndim not in (2, 3) or image.shape[0] < 1 or image.shape[1] < 1:
        raise ValueError(f"{name} must be (H, W) or (H, W, C), got shape {image.shape}")
    if image.dtype == np.bool_:
        raise TypeError(f"{name} is boolean; convert it first, e.g. mask.astype(np.uint8) * 255")
    return image


def pixel_polar(
    u: np.ndarray, v: np.ndarray, center: Sequence[float], *, clockwise: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Polar coordinates of donut pixels around the centre (eq. 1-2).

    Parameters
    ----------
    u, v : (...) array_like, pixel column and row (broadcast together)
    center : (cx, cy) in pixels
    clockwise : azimuth grows clockwise as displayed instead of counter-clockwise

    Returns
    -------
    r : (...) float64 ndarray, radius in pixels
    theta : (...) float64 ndarray, azimuth in ``[0, 2 pi)`` radians (0 = +u)

    Examples
    --------
    >>> r, t = pixel_polar(np.array([15.0]), np.array([0.0]), (10.0, 5.0))
    >>> round(float(r[0]), 6), round(float(t[0]), 6)
    (7.071068, 0.785398)
    """
    cx, cy, _, _ = _check_geometry(center, 0.0, 1.0)
    du = np.asarray(u, dtype=np.float64) - cx
    dv = np.asarray(v, dtype=np.float64) - cy
    r = np.hypot(du, dv)
    theta = np.arctan2(dv if clockwise else -dv, du)
    return r, np.mod(theta, 2.0 * np.pi)


def panorama_polar(
    r_inner: float, r_outer: float, out_shape: Sequence[int] = PANORAMA_SHAPE
) -> tuple[np.ndarray, np.ndarray]:
    """Radius of each panorama row and azimuth of each panorama column (the kit's sampling).

    Returns
    -------
    radii : (H,) float64 ndarray, pixels; ``radii[0] == r_outer``, ``radii[-1] == r_inner``
    thetas : (W,) float64 ndarray, radians; ``thetas[j] = 2 pi j / W``
    """
    _, _, r_in, r_out = _check_geometry((0.0, 0.0), r_inner, r_outer)
    rows, cols = _check_shape(out_shape, "out_shape", 2, 3)
    radii = r_out - (r_out - r_in) * np.arange(rows, dtype=np.float64) / (rows - 1)
    thetas = 2.0 * np.pi * np.arange(cols, dtype=np.float64) / cols
    return radii, thetas


def unwrap_maps(
    center: Sequence[float],
    r_inner: float,
    r_outer: float,
    out_shape: Sequence[int] = PANORAMA_SHAPE,
    *,
    clockwise: bool = False,
) -> Maps:
    """Remapping tables that turn a donut image into a panorama (compute once, reuse).

    Parameters
    ----------
    center : (cx, cy), the donut's centre in pixels
    r_inner, r_outer : radii of the ring to unwrap, pixels, ``0 <= r_inner < r_outer``
    out_shape : (H, W) of the panorama; default the dissertation's (181, 1760)
    clockwise : azimuth grows clockwise as displayed (see the module's conventions)

    Returns
    -------
    map_x, map_y : (H, W) float32 ndarrays: donut column / row sampled by each panorama pixel,
        for ``cv2.remap``. Row 0 is ``r_outer``, column 0 is ``theta = 0`` (+u).

    Raises
    ------
    ValueError
        A centre or radius that is not finite, ``r_outer <= r_inner``, a negative radius, or an
        ``out_shape`` with fewer than 2 rows or 3 columns.

    Examples
    --------
    >>> mx, my = unwrap_maps((50, 40), 10, 30, out_shape=(3, 4))
    >>> mx[0].round(3).tolist(), my[0].round(3).tolist()
    ([80.0, 50.0, 20.0, 50.0], [40.0, 10.0, 40.0, 70.0])
    """
    cx, cy, _, _ = _check_geometry(center, r_inner, r_outer)
    radii, thetas = panorama_polar(r_inner, r_outer, out_shape)
    sign = 1.0 if clockwise else -1.0
    map_x = cx + radii[:, None] * np.cos(thetas)[None, :]
    map_y = cy + sign * radii[:, None] * np.sin(thetas)[None, :]
    return map_x.astype(np.float32), map_y.astype(np.float32)


def unwrap(
    image: np.ndarray, maps: Maps, *, interpolation: int = cv2.INTER_LINEAR, fill: float = 0
) -> np.ndarray:
    """Unwrap one donut image with tables from :func:`unwrap_maps` (one ``cv2.remap``).

    Parameters
    ----------
    image : (h, w) or (h, w, C) ndarray (uint8, uint16, float32, ...), the donut frame
    maps : (map_x, map_y) from :func:`unwrap_maps`, or their :func:`fixed_point_maps`
    interpolation : ``cv2.INTER_LINEAR`` (default) or ``cv2.INTER_NEAREST`` (for label masks)
    fill : value of panorama pixels whose ring sample falls outside the image

    Returns
    -------
    panorama : (H, W) or (H, W, C) ndarray, same dtype as ``image``.
    """
    image = _check_image(image, "image")
    map_x, map_y = _check_maps(maps, allow_fixed_point=True)
    return cv2.remap(
        image, map_x, map_y, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=fill
    )


def rewrap_maps(
    center: Sequence[float],
    r_inner: float,
    r_outer: float,
    image_shape: Sequence[int],
    pano_shape: Sequence[int] = PANORAMA_SHAPE,
    *,
    clockwise: bool = False,
) -> Maps:
    """Inverse tables: which panorama pixel each donut pixel shows (panorama -> donut).

    The exact inverse of :func:`unwrap_maps` with the same geometry: unwrapping a rewrapped
    panorama returns the panorama (up to interpolation).

    Parameters
    ----------
    center, r_inner, r_outer, clockwise : as for :func:`unwrap_maps`
    image_shape : (h, w) of the donut image to make
    pano_shape : (H, W) of the panorama that will be rewrapped

    Returns
    -------
    map_x, map_y : (h, w) float32 ndarrays: panorama column in ``[0, W]`` (``W`` is column 0
        again; :func:`rewrap` handles the wrap) and row in ``[0, H - 1]`` of each donut pixel;
        ``-1`` outside the ring ``r_inner <= r <= r_outer`` (those pixels get ``fill``).

    Raises
    ------
    ValueError
        Bad geometry (see :func:`unwrap_maps`) or shapes.
    """
    _, _, r_in, r_out = _check_geometry(center, r_inner, r_outer)
    height, width = _check_shape(image_shape, "image_shape", 1, 1)
    rows, cols = _check_shape(pano_shape, "pano_shape", 2, 3)
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    r, theta = pixel_polar(u, v, center, clockwise=clockwise)
    map_x = theta * cols / (2.0 * np.pi)
    map_y = (r_out - r) / (r_out - r_in) * (rows - 1)
    outside = (r < r_in) | (r > r_out)
    map_x[outside] = -1.0
    map_y[outside] = -1.0
    return map_x.astype(np.float32), map_y.astype(np.float32)


def rewrap(
    pano: np.ndarray, maps: Maps, *, interpolation: int = cv2.INTER_LINEAR, fill: float = 0
) -> np.ndarray:
    """Render a panorama as a donut image with tables from :func:`rewrap_maps`.

    Parameters
    ----------
    pano : (H, W) or (H, W, C) ndarray, the panorama the maps were made for
    maps : (map_x, map_y) from :func:`rewrap_maps`
    interpolation : ``cv2.INTER_LINEAR`` (default) or ``cv2.INTER_NEAREST`` (for label masks)
    fill : value of donut pixels outside the ring

    Returns
    -------
    donut : (h, w) or (h, w, C) ndarray, same dtype as ``pano``.
    """
    pano = _check_image(pano, "pano")
    map_x, map_y = _check_maps(maps)
    # Column W is column 0 again: append it so the seam interpolates across the wrap.
    wrapped = np.concatenate([pano, pano[:, :1]], axis=1)
    donut = cv2.remap(
        wrapped, map_x, map_y, interpolation, borderMode=cv2.BORDER_CONSTANT, borderValue=fill
    )
    donut[map_x < 0] = fill
    return donut


def spherical_coordinates(
    u: np.ndarray, v: np.ndarray, K: np.ndarray, xi: float, *, clockwise: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spherical coordinates (r, theta, phi) of pixels, unified model, not eq. 4's mirror (eq. 2-3).

    The pixel is normalised with ``K`` (``m = K^-1 [u, v, 1]``) and lifted to the unit viewing
    sphere centred on the mirror's single viewpoint::

        lam = (xi + sqrt(1 + (1 - xi^2) (mx^2 + my^2))) / (mx^2 + my^2 + 1)
        Xs = (lam mx, lam my, lam - xi)

    Lens distortion ``D`` is not undone here (undistort the points first if it matters).

    Parameters
    ----------
    u, v : (...) array_like, pixel column and row
    K : (3, 3) array_like, camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``
    xi : mirror parameter of the unified model (0 = pinhole, 1 = parabolic mirror)
    clockwise : azimuth convention, as for :func:`pixel_polar`

    Returns
    -------
    r : (...) float64, image radius from the principal point, pixels
    theta : (...) float64, azimuth in ``[0, 2 pi)``, same convention as :func:`pixel_polar`
    phi : (...) float64, angle between the viewing ray and the mirror axis (+z), radians

    Raises
    ------
    ValueError
        ``K`` not 3 x 3 with non-zero focal lengths, or ``xi`` negative / not finite; also
        pixels outside the model's valid disc (``1 + (1 - xi^2)(mx^2 + my^2) < 0``, possible
        when ``xi > 1``).
    """
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] == 0 or K[1, 1] == 0:
        raise ValueError(f"K must be a finite 3x3 camera matrix with fx, fy != 0, got {K.tolist()}")
    if not math.isfinite(float(xi)) or float(xi) < 0:
        raise ValueError(f"xi must be a finite number >= 0, got {xi!r}")
    xi = float(xi)
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    my = (v - cy) / fy
    mx = (u - cx - s * my) / fx
    rho2 = mx * mx + my * my
    disc = 1.0 + (1.0 - xi * xi) * rho2
    if np.any(disc < 0):
        raise ValueError(
            f"{int(np.count_nonzero(disc < 0))} pixel(s) lie outside the unified model's valid "
            f"disc for xi={xi}; they have no viewing ray"
        )
    lam = (xi + np.sqrt(disc)) / (rho2 + 1.0)
    xs, ys, zs = lam * mx, lam * my, lam - xi
    phi = np.arccos(np.clip(zs, -1.0, 1.0))
    r, theta = pixel_polar(u, v, (cx, cy), clockwise=clockwise)
    # theta from the sphere equals the image azimuth for s == 0; keep the sphere's when skewed.
    theta = np.mod(np.arctan2(ys if clockwise else -ys, xs), 2.0 * np.pi)
    return r, theta, phi


def geometry_from_calibration(
    path: str | Path, *, r_inner: float | None = None, r_outer: float | None = None
) -> dict:
    """Unwrapping geometry from a calibration JSON (``calib.json``).

    The centre is the principal point of ``K`` (``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``), or
    ``unwrap.center`` when ``K`` is null (the Scaramuzza model has no ``K``); the radii come from the optional ``"unwrap"`` block ``{"center", "r_inner", "r_outer"}`` unless
    given here (explicit radii win).

    Parameters
    ----------
    path : the calibration JSON
    r_inner, r_outer : radii in pixels, overriding / supplying the file's

    Returns
    -------
    dict(center=(cx, cy), r_inner=float, r_outer=float), ready for
    ``unwrap_maps(**geometry)``.

    Raises
    ------
    ValueError
        The file is missing or not JSON, has no valid ``K``, or has no radii and none were
        given (the message says to pass them explicitly), or the radii are invalid.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"calibration file {path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"calibration file {path} is not readable JSON: {error}") from None
    if not isinstance(data, dict):
        raise ValueError(f"calibration file {path} must hold a JSON object, got {type(data)}")
    block = data.get("unwrap") or {}
    if not isinstance(block, dict):
        raise ValueError(f"calibration file {path}: 'unwrap' must be an object, got {block!r}")
    if data.get("K") is None and block.get("center") is not None:
        # Models without a camera matrix (Scaramuzza) give their centre in the unwrap block.
        center_xy = np.asarray(block["center"], dtype=np.float64)
        if center_xy.shape != (2,) or not np.all(np.isfinite(center_xy)):
            raise ValueError(f"calibration file {path}: 'unwrap.center' must be [cx, cy]")
        center = (float(center_xy[0]), float(center_xy[1]))
    else:
        try:
            K = np.asarray(data["K"], dtype=np.float64)
        except KeyError:
            raise ValueError(f"calibration file {path} has no 'K' camera matrix") from None
        except (TypeError, ValueError):
            raise ValueError(f"calibration file {path}: 'K' is not a 3x3 list of numbers") from None
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ValueError(
                f"calibration file {path}: 'K' must be 3x3 finite numbers, got {K.shape}"
            )
        center = (float(K[0, 2]), float(K[1, 2]))
    r_in = r_inner if r_inner is not None else block.get("r_inner")
    r_out = r_outer if r_outer is not None else block.get("r_outer")
    if r_in is None or r_out is None:
        raise ValueError(
            f"calibration file {path} gives the centre (from K) but no unwrapping radii "
            "(no 'unwrap' block with 'r_inner' and 'r_outer'); pass them explicitly, e.g. "
            "geometry_from_calibration(path, r_inner=40, r_outer=230)"
        )
    try:
        _, _, r_in, r_out = _check_geometry(center, r_in, r_out)
    except ValueError as error:
        raise ValueError(f"calibration file {path}: {error}") from None
    return {"center": center, "r_inner": r_in, "r_outer": r_out}
