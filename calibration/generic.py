"""The thesis's Baseline 3: a generic central camera model with Fourier-series distortion terms.

The dissertation's BL3 (Table 13, Tables 17-19, text ~4395-4404) is "a generic model ... for
conventional perspective, central omnidirectional (catadioptric, fish-eye) ... cameras" that
"utilizes two Fourier series polynomial distortion terms". That is the model of Kannala and
Brandt (IEEE TPAMI 28(8), 2006, doi:10.1109/TPAMI.2006.153, eq. 6-8), built here as
``--method generic``. A ray at angle ``theta`` from the mirror axis (+z) and azimuth ``phi``
maps to::

    r(theta) = theta + k2 theta^3 + k3 theta^5 + k4 theta^7 + k5 theta^9
    dr       = sum_{p = 1, 3, 5} theta^p (r{p}_c1 cos phi + r{p}_s1 sin phi
                                          + r{p}_c2 cos 2phi + r{p}_s2 sin 2phi)
    dt       = the same with the coefficients t{p}_*
    x_d      = (r + dr) (cos phi, sin phi) + dt (-sin phi, cos phi)
    (u, v)   = (fx x_d[0] + cx, fy x_d[1] + cy)

Two departures from the paper, both for a fit that converges: its ``k1`` is fixed to 1 (``fx``
and ``fy`` carry that scale; freeing it only adds a flat direction), and its distortion terms,
products ``(l1 theta + l2 theta^3 + l3 theta^5) (i1 cos phi + ... + i4 sin 2phi)``, are expanded
into their 12 coefficients each (a superset: every product is one choice of them). The products
have a scale gauge and, where a term is ~0 (the simulator's Mei camera), flat directions that
made the solver crawl (27 s and a wandering m2 ~ 900 on a 10-board simulation). Of the
expanded terms, ``t1_s2`` is fixed to 0: at first order in theta an aspect ratio
``fx = f (1 + e), fy = f (1 - e)`` equals ``r1_c2 = e, t1_s2 = -e`` exactly, so the pair and
``fx / fy`` would be one flat direction. 31 intrinsics (:data:`GENERIC_NAMES`) plus 6 per view.

Fit: the linear initialisation of the Mei model (:func:`calibration.mei_calibration.
initialise_from_grids`, parabolic mirror), its radial curve ``gamma tan(theta / 2)`` fitted by
the odd polynomial, then Levenberg-Marquardt (MINPACK, ``scipy.optimize.least_squares``,
finite-difference Jacobian) over the radial intrinsics and the poses, then over all intrinsics
and poses, each stopped at a relative cost decrease of :data:`FTOL`. As in the Mei fit, views
whose RMS exceeds 10 x the median are deactivated and the fit repeated. Held-out error: poses of
left-out views refitted on all their corners with the intrinsics fixed
(:func:`fit_generic_poses`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from calibration.bundle_adjustment import (
    check_planar_board,
    fit_poses,
    poses_from_rays,
    rms_of,
    stack_views,
)
from calibration.corner_set import CornerSet
from calibration.mei import rodrigues
from calibration.mei_calibration import INITIAL_ERROR_LIMIT_PX, initialise_from_grids

#: Intrinsics of the generic model, in vector order.
GENERIC_NAMES = (
    "fx",
    "fy",
    "cx",
    "cy",
    *("k2", "k3", "k4", "k5"),
    *(f"r{p}_{h}" for p in (1, 3, 5) for h in ("c1", "s1", "c2", "s2")),
    *(f"t{p}_{h}" for p in (1, 3, 5) for h in ("c1", "s1", "c2", "s2") if (p, h) != (1, "s2")),
)
ALL_INTRINSICS = np.ones(len(GENERIC_NAMES), dtype=bool)
RADIAL_INTRINSICS = np.arange(len(GENERIC_NAMES)) < 8  # fx, fy, cx, cy, k2..k5
NO_INTRINSICS = np.zeros(len(GENERIC_NAMES), dtype=bool)
#: scipy least_squares method of every generic fit (MINPACK Levenberg-Marquardt).
SOLVER = "lm"
#: Relative cost decrease at which a fit stops. Tighter, the solver crawls along the flat
#: directions of the Fourier terms for hundreds of iterations (273 on the thesis preset's sparse
#: set at scipy's 1e-8, 42 s) for changes far below a pixel.
FTOL = 1e-6
#: A view whose RMS exceeds this many times the median view RMS is deactivated.
EXPLODE_FACTOR = 10.0


@dataclass
class GenericCamera:
    """Intrinsics of the generic (Kannala-Brandt) model.

    Attributes
    ----------
    vector : (31,) float64 ndarray in :data:`GENERIC_NAMES` order; fx, fy, cx, cy in pixels,
        the polynomial and Fourier coefficients dimensionless (theta in radians)
    """

    vector: np.ndarray

    def __post_init__(self) -> None:
        self.vector = np.asarray(self.vector, dtype=np.float64).ravel()
        if self.vector.shape != (len(GENERIC_NAMES),):
            raise ValueError(
                f"a generic camera has {len(GENERIC_NAMES)} intrinsics {GENERIC_NAMES}, got "
                f"{self.vector.size}"
            )

    @property
    def center(self) -> tuple[float, float]:
        """Principal point (cx, cy), pixels."""
        return float(self.vector[2]), float(self.vector[3])

    def to_dict(self) -> dict[str, float]:
        """``{name: value}`` in :data:`GENERIC_NAMES` order."""
        return {n: float(v) for n, v in zip(GENERIC_NAMES, self.vector, strict=True)}


def project_generic(camera: GenericCamera, points_in_camera: np.ndarray) -> np.ndarray:
    """Project camera-frame points to pixels through the generic model.

    Parameters
    ----------
    camera : GenericCamera
    points_in_camera : (..., 3) array_like, camera frame (+z the mirror axis), any length unit

    Returns
    -------
    (..., 2) float64 ndarray, pixels; NaN at the origin (no direction)

    Examples
    --------
    >>> cam = GenericCamera([100.0, 100.0, 320.0, 240.0] + [0.0] * 27)
    >>> project_generic(cam, [[1.0, 0.0, 1.0]]).round(3).tolist()  # theta = pi / 4
    [[398.54, 240.0]]
    """
    p = np.asarray(points_in_camera, dtype=np.float64)
    if p.shape[-1:] != (3,):
        raise ValueError(f"points_in_camera must have shape (..., 3), got {p.shape}")
    return _project(camera.vector, p)


def _project(v: np.ndarray, p: np.ndarray) -> np.ndarray:
    fx, fy, cx, cy = v[:4]
    k = v[4:8]
    norm = np.linalg.norm(p, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        theta = np.arccos(np.clip(p[..., 2] / norm, -1.0, 1.0))
    phi = np.arctan2(p[..., 1], p[..., 0])
    t2 = theta * theta
    radial = theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
    c1, s1 = np.cos(phi), np.sin(phi)
    # basis theta^p x (cos phi, sin phi, cos 2 phi, sin 2 phi), p = 1, 3, 5: (..., 12)
    harmonics = np.stack([c1, s1, c1 * c1 - s1 * s1, 2.0 * s1 * c1], axis=-1)
    powers = np.stack([theta, theta * t2, theta * t2 * t2], axis=-1)
    basis = (powers[..., :, None] * harmonics[..., None, :]).reshape(theta.shape + (12,))
    d_radial = basis @ v[8:20]
    d_tangential = basis @ np.insert(v[20:31], 3, 0.0)  # t1_s2 = 0, see the module docstring
    along = radial + d_radial
    xd = along * c1 - d_tangential * s1
    yd = along * s1 + d_tangential * c1
    return np.stack([fx * xd + cx, fy * yd + cy], axis=-1)


def _radial_rays(camera: GenericCamera, pixels: np.ndarray) -> np.ndarray:
    """(..., 3) unit rays of pixels under the radial part of the model (the Fourier terms,
    small corrections, are left out: these rays only start the pose refinement)."""
    v = camera.vector
    xd = (pixels[..., 0] - v[2]) / v[0]
    yd = (pixels[..., 1] - v[3]) / v[1]
    rho = np.hypot(xd, yd)
    grid = np.linspace(0.0, np.pi, 2049)
    t2 = grid * grid
    k = v[4:8]
    curve = grid * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
    # the monotone start of r(theta): beyond its first maximum the model folds back
    rising = np.flatnonzero(np.diff(curve) <= 0)
    end = rising[0] + 1 if rising.size else len(grid)
    theta = np.interp(rho, curve[:end], grid[:end])
    phi = np.arctan2(yd, xd)
    return np.stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=-1
    )


def _initial_camera(gamma: float, center: tuple[float, float], theta_max: float) -> GenericCamera:
    """The odd polynomial closest to the parabolic mirror's ``gamma tan(theta / 2)``."""
    theta = np.linspace(1e-3, theta_max, 200)
    A = np.stack([theta**p for p in (1, 3, 5, 7, 9)], axis=1)
    a = np.linalg.lstsq(A, gamma * np.tan(theta / 2.0), rcond=None)[0]
    vector = np.zeros(len(GENERIC_NAMES))
    vector[:4] = a[0], a[0], center[0], center[1]
    vector[4:8] = a[1:] / a[0]
    return GenericCamera(vector)


def _camera_points(obj: np.ndarray, view: np.ndarray, poses: np.ndarray) -> np.ndarray:
    R = rodrigues(poses[:, :3])[view]
    return np.einsum("mij,mj->mi", R, obj) + poses[view, 3:]


def _solve(obj, img, view, n_views, intrinsics, poses, free: np.ndarray):
    """Least squares over the ``free`` intrinsics (bool mask) and every pose."""
    free = np.asarray(free, dtype=bool)
    n_i = int(free.sum())

    def unpack(x):
        v = np.array(intrinsics, dtype=np.float64)
        v[free] = x[:n_i]
        return v, x[n_i:].reshape(n_views, 6)

    def residuals(x):
        v, p = unpack(x)
        res = _project(v, _camera_points(obj, view, p)) - img
        return np.where(np.isfinite(res), res, 1e3).ravel()

    x0 = np.concatenate([np.asarray(intrinsics, dtype=np.float64)[free], poses.ravel()])
    result = least_squares(residuals, x0, method=SOLVER, x_scale="jac", ftol=FTOL)
    v, p = unpack(result.x)
    return v, p, result


def _split(res: np.ndarray, counts: list[int]) -> list[np.ndarray]:
    return np.split(res.reshape(-1, 2), np.cumsum(counts)[:-1])


def fit_generic_poses(
    object_points: list[np.ndarray], image_points: list[np.ndarray], camera: GenericCamera
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Poses of boards seen by a generic camera of known intrinsics.

    Rays from the radial part of the model start :func:`calibration.bundle_adjustment.
    poses_from_rays`; the poses are then refined on the full model, intrinsics fixed.

    Returns
    -------
    rvecs, tvecs : (V, 3) ndarrays
    residuals : list of (N_i, 2) ndarray, projected minus observed pixels
    """
    n = len(object_points)
    poses = np.zeros((n, 6))
    counts = [len(o) for o in object_points]
    for count in sorted(set(counts)):
        idx = [i for i in range(n) if counts[i] == count]
        obj = np.stack([np.asarray(object_points[i], dtype=np.float64) for i in idx])
        img = np.stack([np.asarray(image_points[i], dtype=np.float64) for i in idx])
        rv, tv = poses_from_rays(obj, _radial_rays(camera, img))
        poses[idx, :3], poses[idx, 3:] = rv, tv
    obj, img, view = stack_views(object_points, image_points)
    _, poses, result = _solve(obj, img, view, n, camera.vector, poses, NO_INTRINSICS)
    return poses[:, :3].copy(), poses[:, 3:].copy(), _split(result.fun, counts)


@dataclass
class GenericFit:
    """Result of :func:`calibrate_generic`.

    Attributes
    ----------
    camera : fitted intrinsics
    rvecs, tvecs : (V, 3) board -> camera poses of the used views
    views_used : indices into the input CornerSet
    views_deactivated : one ``{"index", "name", "reason"}`` per view left out
    residuals : per used view (N_i, 2) projected minus observed pixels
    rms : sqrt(mean dx^2 + dy^2) over the fitted corners, pixels
    per_view_rms : (V,) pixels
    n_residuals, n_unknowns : sizes of the least-squares problem
    converged, message : the solver's status
    seconds : wall-clock time of the fit
    """

    camera: GenericCamera
    rvecs: np.ndarray
    tvecs: np.ndarray
    views_used: list[int]
    views_deactivated: list[dict] = field(default_factory=list)
    residuals: list[np.ndarray] = field(default_factory=list)
    rms: float = float("nan")
    per_view_rms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    n_residuals: int = 0
    n_unknowns: int = 0
    converged: bool = False
    message: str = ""
    seconds: float = 0.0


def calibrate_generic(
    corners: CornerSet,
    *,
    explode_factor: float = EXPLODE_FACTOR,
    initial_error_limit: float = INITIAL_ERROR_LIMIT_PX,
) -> GenericFit:
    """Full-grid calibration of the generic model (the thesis's BL3, ``--method generic``).

    Parameters
    ----------
    corners : all corners of every view (at least 3 views, planar board z = 0)
    explode_factor : views with an RMS above this many times the median view RMS are
        deactivated and the fit repeated
    initial_error_limit : views whose initial mean error (pixels) reaches this are left out

    Returns
    -------
    GenericFit

    Raises
    ------
    ValueError
        Fewer than 3 usable views, a non-planar board, or an initialisation without a usable
        focal length.
    """
    started = time.perf_counter()
    check_planar_board(corners.object_points, corners.names)
    mei, rvecs, tvecs, errors = initialise_from_grids(
        corners.object_points, corners.image_points, corners.image_size
    )
    # as the Mei fit does: a view whose linear estimate failed gets its pose from its rays
    for i in np.flatnonzero(~(errors < initial_error_limit)):
        rv, tv, res = fit_poses([corners.object_points[i]], [corners.image_points[i]], mei)
        err = np.hypot(*res[0].T)
        if np.all(np.isfinite(err)) and err.mean() < initial_error_limit:
            rvecs[i], tvecs[i], errors[i] = rv[0], tv[0], err.mean()
    deactivated = [
        {
            "index": i,
            "name": corners.names[i],
            "reason": f"initial mean reprojection error >= {initial_error_limit:g} px",
        }
        for i in range(corners.n_views)
        if not errors[i] < initial_error_limit
    ]
    used = [i for i in range(corners.n_views) if errors[i] < initial_error_limit]
    poses = {i: np.concatenate([rvecs[i], tvecs[i]]) for i in used}
    camera = None
    while True:
        if len(used) < 3:
            raise ValueError(
                f"generic calibration needs at least 3 usable views, {len(used)} left; "
                f"deactivated: {deactivated}"
            )
        obj, img, view = stack_views(
            [corners.object_points[i] for i in used], [corners.image_points[i] for i in used]
        )
        pose_array = np.stack([poses[i] for i in used])
        if camera is None:
            points = _camera_points(obj, view, pose_array)
            theta = np.arccos(np.clip(points[:, 2] / np.linalg.norm(points, axis=1), -1, 1))
            camera = _initial_camera(mei.K[0, 0], (mei.K[0, 2], mei.K[1, 2]), theta.max())
        # the radial model first: the Fourier terms then start near their minimum
        vector, pose_array, _ = _solve(
            obj, img, view, len(used), camera.vector, pose_array, RADIAL_INTRINSICS
        )
        vector, pose_array, result = _solve(
            obj, img, view, len(used), vector, pose_array, ALL_INTRINSICS
        )
        camera = GenericCamera(vector)
        counts = [len(corners.object_points[i]) for i in used]
        residuals = _split(result.fun, counts)
        view_rms = np.array([rms_of([r]) for r in residuals])
        median = float(np.median(view_rms))
        bad = [i for k, i in enumerate(used) if view_rms[k] > explode_factor * median]
        for k, i in enumerate(used):
            if i in bad:
                deactivated.append(
                    {
                        "index": i,
                        "name": corners.names[i],
                        "reason": f"RMS {view_rms[k]:.2f} px > {explode_factor:g} x median view "
                        f"RMS {median:.2f} px",
                    }
                )
        poses = {i: pose_array[k] for k, i in enumerate(used)}
        if not bad:
            break
        used = [i for i in used if i not in bad]
    return GenericFit(
        camera=camera,
        rvecs=pose_array[:, :3].copy(),
        tvecs=pose_array[:, 3:].copy(),
        views_used=used,
        views_deactivated=deactivated,
        residuals=residuals,
        rms=rms_of(residuals),
        per_view_rms=view_rms,
        n_residuals=int(result.fun.size),
        n_unknowns=int(result.x.size),
        converged=bool(result.success),
        message=str(result.message),
        seconds=time.perf_counter() - started,
    )
