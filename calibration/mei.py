"""The Mei unified omnidirectional camera model: projection, lifting back to rays, Jacobians.

Conventions follow OpenCV's ``cv::omnidir`` (so results compare with ``cv2.omnidir``):

1. a board point ``X`` (board frame) goes to the camera frame: ``points_in_camera = R(rvec) X + tvec``;
2. it is projected on the unit sphere, ``Xs = Xc / ||Xc||``;
3. the sphere point is projected from ``(0, 0, -xi)`` on the normalised plane:
   ``x = Xs_x / (Xs_z + xi)``, ``y = Xs_y / (Xs_z + xi)``;
4. radial-tangential distortion ``D = (k1, k2, p1, p2[, k3])`` with ``r2 = x^2 + y^2``:
   ``xd = x (1 + k1 r2 + k2 r2^2 + k3 r2^3) + 2 p1 x y + p2 (r2 + 2 x^2)``,
   ``yd = y (1 + k1 r2 + k2 r2^2 + k3 r2^3) + p1 (r2 + 2 y^2) + 2 p2 x y``;
   (4 terms as in OpenCV's omnidir, 5 as in Mei's toolbox and the dissertation's model, whose A.2
   fit estimates the first four only);
5. pixels: ``u = fx xd + skew yd + cx``, ``v = fy yd + cy`` (``K = [[fx, skew, cx], [0, fy, cy],
   [0, 0, 1]]``).

Degenerate geometry is handled explicitly: a camera-frame point at the centre of the sphere or
behind the mirror's single viewpoint (``Xs_z + xi <= 0``, not imaged) projects to NaN with
``valid = False``; a pixel whose normalised radius lies outside the model's image disc (possible
for ``xi > 1``) lifts to NaN with ``valid = False``. ``r ~ 0`` (the principal point) is regular
in both directions and lifts to the optical axis ``(0, 0, 1)``.

References
----------
C. Mei and P. Rives, "Single view point omnidirectional camera calibration from planar grids",
ICRA 2007, doi:10.1109/ROBOT.2007.364084.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

#: Names of the intrinsic parameters in the order used by every parameter vector of the package.
INTRINSIC_NAMES = ("fx", "fy", "skew", "cx", "cy", "xi", "k1", "k2", "p1", "p2", "k3")
#: Tolerance below which a denominator of the projection counts as zero (point not imaged).
BEHIND_MIRROR_EPS = 1e-9


@dataclass
class MeiCamera:
    """Intrinsics of a Mei unified camera.

    Attributes
    ----------
    K : (3, 3) float64 ndarray, camera matrix ``[[fx, skew, cx], [0, fy, cy], [0, 0, 1]]``, pixels
    xi : mirror parameter (0 = pinhole, 1 = parabolic mirror), unitless
    D : (4,) or (5,) float64 ndarray, distortion ``(k1, k2, p1, p2[, k3])``
    """

    K: np.ndarray
    xi: float
    D: np.ndarray = field(default_factory=lambda: np.zeros(4))

    def __post_init__(self) -> None:
        self.K = np.asarray(self.K, dtype=np.float64).reshape(3, 3)
        self.xi = float(self.xi)
        self.D = np.asarray(self.D, dtype=np.float64).ravel()
        if self.D.size not in (4, 5):
            raise ValueError(
                f"D must hold 4 (k1, k2, p1, p2) or 5 (k1, k2, p1, p2, k3) terms, got {self.D.size}"
            )

    @property
    def vector(self) -> np.ndarray:
        """(11,) intrinsics in :data:`INTRINSIC_NAMES` order (k3 = 0 when D has 4 terms)."""
        d5 = np.zeros(5)
        d5[: self.D.size] = self.D
        K = self.K
        return np.array([K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2], self.xi, *d5])

    @classmethod
    def from_vector(cls, vector: np.ndarray, distortion_terms: int = 5) -> MeiCamera:
        """Build from an (11,) vector in :data:`INTRINSIC_NAMES` order."""
        v = np.asarray(vector, dtype=np.float64)
        K = np.array([[v[0], v[2], v[3]], [0.0, v[1], v[4]], [0.0, 0.0, 1.0]])
        return cls(K=K, xi=v[5], D=v[6 : 6 + distortion_terms].copy())


def _skew_matrices(v: np.ndarray) -> np.ndarray:
    """(..., 3, 3) cross-product matrices ``[v]_x`` of (..., 3) vectors."""
    S = np.zeros(v.shape[:-1] + (9,))
    S[..., _SKEW_AT] = v[..., _SKEW_FROM] * _SKEW_SIGN
    return S.reshape(v.shape[:-1] + (3, 3))


#: Where (row-major, diagonal left out), from which component and with which sign ``[v]_x``
#: takes its entries.
_SKEW_AT = np.array([1, 2, 3, 5, 6, 7])
_SKEW_FROM = np.array([2, 1, 2, 0, 1, 0])
_SKEW_SIGN = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def _rotation_coefficients(rvecs: np.ndarray) -> np.ndarray:
    """(3, ...) sin(t)/t, (1-cos t)/t^2, (t-sin t)/t^3 of t = |rvec|, Taylor series near t = 0."""
    theta2 = np.einsum("...i,...i->...", rvecs, rvecs)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    coef = np.empty((3,) + theta.shape)
    if not small.any():
        sin = np.sin(theta)
        np.divide(sin, theta, out=coef[0, ...])
        np.divide(1.0 - np.cos(theta), theta**2, out=coef[1, ...])
        np.divide(theta - sin, theta**3, out=coef[2, ...])
        return coef
    safe = np.where(small, 1.0, theta)
    coef[0, ...] = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    coef[1, ...] = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    coef[2, ...] = np.where(small, 1.0 / 6.0 - theta2 / 120.0, (safe - np.sin(safe)) / safe**3)
    return coef


def rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices of axis-angle vectors (OpenCV's ``Rodrigues``, vectorised).

    Parameters
    ----------
    rvecs : (..., 3) ndarray, axis * angle in radians

    Returns
    -------
    R : (..., 3, 3) ndarray
    """
    rvecs = np.asarray(rvecs, dtype=np.float64)
    a, b, _ = _rotation_coefficients(rvecs)
    S = _skew_matrices(rvecs)
    eye = np.broadcast_to(np.eye(3), S.shape)
    return eye + a[..., None, None] * S + b[..., None, None] * (S @ S)


def rotation_and_left_jacobian(rvecs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rodrigues` and the left Jacobian of SO(3) of the same vectors, sharing work.

    The left Jacobian ``J_l`` (..., 3, 3) is such that ``R(r + d) ~ exp([J_l d]_x) R(r)``, so
    ``d(R X)/d rvec = -[R X]_x J_l(rvec)``.
    """
    rvecs = np.asarray(rvecs, dtype=np.float64)
    coef = _rotation_coefficients(rvecs)[..., None, None]  # a, b, c
    S = _skew_matrices(rvecs)
    # both at once: [R, J] = I + [a, b] S + [b, c] S^2
    RJ = coef[:2] * S
    RJ += coef[1:] * (S @ S)
    RJ += _EYE3
    return RJ[0], RJ[1]


#: The 3x3 identity (not to be modified).
_EYE3 = np.eye(3)
_EYE3.flags.writeable = False


def rotation_to_rvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vectors (..., 3) of rotation matrices (..., 3, 3) (inverse of :func:`rodrigues`).

    Angles near pi, where the antisymmetric part vanishes, go through ``cv2.Rodrigues``.
    """
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin = np.sin(theta)
    regular = (sin > 1e-6) | (cos > 0)
    factor = np.where(sin > 1e-6, theta / np.where(sin > 1e-6, 2.0 * sin, 1.0), 0.5)
    rvec = w * factor[..., None]
    if not np.all(regular):
        flat_R = R.reshape(-1, 3, 3)
        flat_rvec = rvec.reshape(-1, 3)
        for i in np.flatnonzero(~np.atleast_1d(regular).ravel()):
            flat_rvec[i] = cv2.Rodrigues(flat_R[i])[0].ravel()
        rvec = flat_rvec.reshape(R.shape[:-1])
    return rvec


def _distort(x: np.ndarray, y: np.ndarray, D: np.ndarray, derivatives: str = "all"):
    """Distorted normalised coordinates and their partial derivatives (see module docstring).

    ``derivatives``: ``"all"``, ``"points"`` (no d/dD) or ``"none"``.
    """
    k1, k2, p1, p2 = D[0], D[1], D[2], D[3]
    k3 = D[4] if D.size > 4 else 0.0
    r2 = x * x + y * y
    r4 = r2 * r2
    radial = 1.0 + k1 * r2 + k2 * r4 + k3 * r4 * r2
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    if derivatives == "none":
        return xd, yd, None, None
    dradial_dr2 = k1 + 2.0 * k2 * r2 + 3.0 * k3 * r4
    dxd_dx = radial + 2.0 * x * x * dradial_dr2 + 2.0 * p1 * y + 6.0 * p2 * x
    dxd_dy = 2.0 * x * y * dradial_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dx = 2.0 * x * y * dradial_dr2 + 2.0 * p1 * x + 2.0 * p2 * y
    dyd_dy = radial + 2.0 * y * y * dradial_dr2 + 6.0 * p1 * y + 2.0 * p2 * x
    dxy = np.empty(np.shape(x) + (2, 2))
    dxy[..., 0, 0], dxy[..., 0, 1] = dxd_dx, dxd_dy
    dxy[..., 1, 0], dxy[..., 1, 1] = dyd_dx, dyd_dy
    if derivatives == "points":
        return xd, yd, dxy, None
    # derivatives w.r.t. (k1, k2, p1, p2, k3): (..., 2, 5)
    dD = np.empty(np.shape(x) + (2, 5))
    xy2 = 2.0 * x * y
    dD[..., 0, 0], dD[..., 0, 1], dD[..., 0, 4] = x * r2, x * r4, x * r4 * r2
    dD[..., 1, 0], dD[..., 1, 1], dD[..., 1, 4] = y * r2, y * r4, y * r4 * r2
    dD[..., 0, 2], dD[..., 0, 3] = xy2, r2 + 2.0 * x * x
    dD[..., 1, 2], dD[..., 1, 3] = r2 + 2.0 * y * y, xy2
    return xd, yd, dxy, dD


def project_points(
    camera: MeiCamera,
    points_in_camera: np.ndarray,
    *,
    return_jacobians: bool = False,
):
    """Project camera-frame points to pixels through the Mei model.

    Parameters
    ----------
    camera : MeiCamera
        The intrinsics: ``camera.K`` (3, 3) camera matrix in pixels, ``camera.xi`` the mirror
        parameter, ``camera.D`` (4,) or (5,) distortion ``(k1, k2, p1, p2[, k3])``.
    points_in_camera : (..., 3) ndarray
        Points in the camera frame, any length unit. A board point ``X`` seen from the pose
        ``(rvec, tvec)`` is ``X @ rodrigues(rvec).T + tvec``.
    return_jacobians : bool, default False
        Also return the derivatives below.

    Returns
    -------
    image_points : (..., 2) ndarray
        Pixels; NaN where not imaged.
    valid : (...,) bool ndarray
        False at the sphere centre or behind the mirror (``Xs_z + xi <= 0``).
    d_points : (..., 2, 3) ndarray
        d(u, v)/d(points_in_camera) (only with ``return_jacobians``).
    d_intrinsics : (..., 2, 11) ndarray
        d(u, v)/d(fx, fy, skew, cx, cy, xi, k1, k2, p1, p2, k3) (only with ``return_jacobians``;
        the k3 column is filled even when D has 4 terms).

    Examples
    --------
    >>> camera = MeiCamera(K=[[100, 0, 64], [0, 100, 48], [0, 0, 1]], xi=1.0)
    >>> pixels, valid = project_points(camera, np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    >>> pixels.tolist(), valid.tolist()
    ([[64.0, 48.0], [164.0, 48.0]], [True, True])
    """
    Xc = np.asarray(points_in_camera, dtype=np.float64)
    K, xi, D = camera.K, camera.xi, camera.D
    fx, fy, skew, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    norm = np.sqrt(np.sum(Xc * Xc, axis=-1))
    denom = Xc[..., 2] + xi * norm
    valid = (norm > 0) & (denom > BEHIND_MIRROR_EPS * np.maximum(norm, 1.0))
    safe_denom = np.where(valid, denom, 1.0)
    x = np.where(valid, Xc[..., 0] / safe_denom, np.nan)
    y = np.where(valid, Xc[..., 1] / safe_denom, np.nan)
    xd, yd, dxy, dD = _distort(x, y, D, "all" if return_jacobians else "none")
    u = fx * xd + skew * yd + cx
    v = fy * yd + cy
    image_points = np.stack([u, v], -1)
    if not return_jacobians:
        return image_points, valid

    A = np.array([[fx, skew], [0.0, fy]])
    safe_norm = np.where(valid, norm, 1.0)
    # d denom / d Xc = e_z + xi Xc / |Xc|
    g = xi * Xc / safe_norm[..., None]
    g[..., 2] += 1.0
    dx_dX = -x[..., None] * g
    dx_dX[..., 0] += 1.0
    dy_dX = -y[..., None] * g
    dy_dX[..., 1] += 1.0
    dxy_dX = np.stack([dx_dX, dy_dX], -2) / safe_denom[..., None, None]
    d_points = A @ dxy @ dxy_dX
    # intrinsics
    d_intr = np.zeros(Xc.shape[:-1] + (2, 11))
    d_intr[..., 0, 0] = xd
    d_intr[..., 1, 1] = yd
    d_intr[..., 0, 2] = yd
    d_intr[..., 0, 3] = 1.0
    d_intr[..., 1, 4] = 1.0
    dxy_dxi = np.stack([-x * safe_norm / safe_denom, -y * safe_norm / safe_denom], -1)
    d_intr[..., :, 5] = np.einsum("ij,...jk,...k->...i", A, dxy, dxy_dxi)
    d_intr[..., :, 6:11] = A @ dD[..., :, [0, 1, 2, 3, 4]]
    return image_points, valid, d_points, d_intr


def _undistort_normalised(
    xd: np.ndarray, yd: np.ndarray, D: np.ndarray, iterations: int = 20
) -> tuple[np.ndarray, np.ndarray]:
    """Invert the distortion of normalised coordinates by Newton's method (vectorised).

    Returns
    -------
    x, y : ndarrays shaped like ``xd``; NaN where Newton's method did not converge (relative 1e-9)
    """
    D = np.asarray(D, dtype=np.float64).ravel()
    x = np.array(xd, dtype=np.float64, copy=True)
    y = np.array(yd, dtype=np.float64, copy=True)
    if not np.any(D):
        return x, y
    scale = 1e-12 * np.maximum(1.0, np.hypot(xd, yd))
    for _ in range(iterations):
        fx_, fy_, J, _ = _distort(x, y, D, "points")
        ex, ey = fx_ - xd, fy_ - yd
        if np.all(np.hypot(ex, ey) <= scale):
            break
        det = J[..., 0, 0] * J[..., 1, 1] - J[..., 0, 1] * J[..., 1, 0]
        det = np.where(np.abs(det) < 1e-12, 1e-12, det)
        x = x - (J[..., 1, 1] * ex - J[..., 0, 1] * ey) / det
        y = y - (-J[..., 1, 0] * ex + J[..., 0, 0] * ey) / det
    fx_, fy_, _, _ = _distort(x, y, D, "none")
    bad = ~(np.hypot(fx_ - xd, fy_ - yd) <= 1e-9 * np.maximum(1.0, np.hypot(xd, yd)))
    return np.where(bad, np.nan, x), np.where(bad, np.nan, y)


def unproject_points(camera: MeiCamera, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lift pixels to unit rays (points on the unit sphere) through the Mei model.

    Parameters
    ----------
    camera : MeiCamera
        The intrinsics: ``camera.K`` (3, 3) camera matrix in pixels, ``camera.xi`` the mirror
        parameter, ``camera.D`` (4,) or (5,) distortion ``(k1, k2, p1, p2[, k3])``.
    pixels : (..., 2) ndarray
        Image points ``(u, v)``, pixels.

    Returns
    -------
    rays : (..., 3) ndarray
        Unit vectors in the camera frame; NaN where ``valid`` is False.
    valid : (...,) bool ndarray
        False where the normalised radius is outside the model's image
        (``1 + (1 - xi^2) r^2 < 0``), the ray would lie behind the mirror, or undistortion
        failed.

    Examples
    --------
    >>> camera = MeiCamera(K=[[100, 0, 64], [0, 100, 48], [0, 0, 1]], xi=1.0)
    >>> rays, valid = unproject_points(camera, np.array([[64.0, 48.0], [164.0, 48.0]]))
    >>> np.round(rays, 12).tolist(), valid.tolist()
    ([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], [True, True])
    """
    p = np.asarray(pixels, dtype=np.float64)
    K, xi, D = camera.K, camera.xi, camera.D
    fx, fy, skew, cx, cy = K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]
    yd = (p[..., 1] - cy) / fy
    xd = (p[..., 0] - cx - skew * yd) / fx
    x, y = _undistort_normalised(xd, yd, D)
    r2 = x * x + y * y
    disc = 1.0 + (1.0 - xi * xi) * r2
    valid = np.isfinite(r2) & (disc >= 0)
    factor = (xi + np.sqrt(np.where(valid, disc, 0.0))) / (r2 + 1.0)
    rays = np.stack([factor * x, factor * y, factor - xi], -1)
    # the lifted point must project back from the side of the mirror's viewpoint
    valid &= rays[..., 2] + xi > 0
    rays = np.where(valid[..., None], rays, np.nan)
    return rays, valid


def _project_vectorised(
    points_in_camera: np.ndarray,
    intrinsics: np.ndarray,
    intrinsic_columns: np.ndarray | None = None,
):
    """:func:`project_points` in a point-contiguous layout, lean on small arrays.

    The same values and derivatives (to rounding), laid out component-major: every array ends
    with the point axis, so each NumPy operation runs one contiguous loop over the points (the
    bundle adjustment's inner loop calls this on a few hundred points, where the per-operation
    overhead and short inner loops of a trailing (..., 2) or (..., 3) axis dominate). Only the
    requested intrinsic derivatives are formed, zero distortion terms are skipped, and nothing is
    masked when every point is imaged.

    Parameters
    ----------
    points_in_camera : (3, M) ndarray, camera frame (rows X, Y, Z)
    intrinsics : (11,) ndarray in :data:`INTRINSIC_NAMES` order
    intrinsic_columns : (nf,) indices into :data:`INTRINSIC_NAMES` of the derivatives wanted,
        or None for no Jacobians

    Returns
    -------
    image_points : (2, M) ndarray, pixels (rows u, v); NaN where not imaged
    valid : (M,) bool
    d_points : (3, 2, M) ndarray, ``d_points[j, i, m] = d(u, v)_i / d Xc_j`` of point m
        (only with intrinsic_columns)
    d_intrinsics : (nf, 2, M) ndarray, ``d(u, v)_i / d intrinsics[intrinsic_columns[k]]``
        (only with intrinsic_columns)
    """
    fx, fy, skew, cx, cy, xi, k1, k2, p1, p2, k3 = np.asarray(intrinsics, dtype=np.float64).tolist()
    X, Y, Z = points_in_camera
    norm = np.sqrt(X * X + Y * Y + Z * Z)
    denom = Z + xi * norm
    valid = (norm > 0) & (denom > BEHIND_MIRROR_EPS * np.maximum(norm, 1.0))
    if valid.all():
        inv_denom = 1.0 / denom
        x, y = X * inv_denom, Y * inv_denom
        safe_norm = norm
    else:
        inv_denom = 1.0 / np.where(valid, denom, 1.0)
        x = np.where(valid, X * inv_denom, np.nan)
        y = np.where(valid, Y * inv_denom, np.nan)
        safe_norm = np.where(valid, norm, 1.0)
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    r4 = r2 * r2
    radial = 1.0 + k1 * r2 + k2 * r4
    if k3:
        radial += k3 * r4 * r2
    r2_2xx, r2_2yy, xy2 = r2 + 2.0 * xx, r2 + 2.0 * yy, 2.0 * xy
    xd = x * radial + p1 * xy2 + p2 * r2_2xx
    yd = y * radial + p1 * r2_2yy + p2 * xy2
    m = len(x)
    image_points = np.empty((2, m))
    np.multiply(fx, xd, out=image_points[0])
    if skew:
        image_points[0] += skew * yd
    image_points[0] += cx
    np.multiply(fy, yd, out=image_points[1])
    image_points[1] += cy
    if intrinsic_columns is None:
        return image_points, valid
    # d(xd, yd)/d(x, y), then through A = [[fx, skew], [0, fy]]: P = A d(xd, yd)/d(x, y)
    dradial2 = 2.0 * k1 + 4.0 * k2 * r2
    if k3:
        dradial2 += 6.0 * k3 * r4
    dxy = xy * dradial2 + 2.0 * (p1 * x + p2 * y)
    dxx = radial + xx * dradial2 + 2.0 * p1 * y + 6.0 * p2 * x
    dyy = radial + yy * dradial2 + 6.0 * p1 * y + 2.0 * p2 * x
    pxx, pxy = fx * dxx, fx * dxy
    if skew:
        pxx += skew * dxy
        pxy += skew * dyy
    pyx, pyy = fy * dxy, fy * dyy
    # d(x, y)/d Xc = (I_2x3 - (x, y) g^T) / denom with g = xi Xc / |Xc| + e_z, so
    # d(u, v)/d Xc = (P I_2x3 - q g^T) / denom with q = P (x, y)
    qu = (pxx * x + pxy * y) * inv_denom
    qv = (pyx * x + pyy * y) * inv_denom
    xi_over_norm = xi / safe_norm
    d_points = np.empty((3, 2, m))
    for j, (component, pu, pv) in enumerate(((X, pxx, pyx), (Y, pxy, pyy), (Z, None, None))):
        g = component * xi_over_norm
        if j == 2:
            g += 1.0
            np.multiply(qu, g, out=d_points[j, 0])
            np.multiply(qv, g, out=d_points[j, 1])
            d_points[j] *= -1.0
        else:
            d_points[j, 0] = pu * inv_denom - qu * g
            d_points[j, 1] = pv * inv_denom - qv * g
    columns = [int(c) for c in intrinsic_columns]
    d_intr = np.zeros((len(columns), 2, m))
    for k, c in enumerate(columns):
        if c == 0:
            d_intr[k, 0] = xd
        elif c == 1:
            d_intr[k, 1] = yd
        elif c == 2:
            d_intr[k, 0] = yd
        elif c == 3:
            d_intr[k, 0] = 1.0
        elif c == 4:
            d_intr[k, 1] = 1.0
        elif c == 5:  # d(x, y)/d xi = -(x, y) |Xc| / denom
            np.multiply(qu, -safe_norm, out=d_intr[k, 0])
            np.multiply(qv, -safe_norm, out=d_intr[k, 1])
        else:  # d(xd, yd)/d(k1, k2, p1, p2, k3), then through A
            if c == 6:
                ddx, ddy = x * r2, y * r2
            elif c == 7:
                ddx, ddy = x * r4, y * r4
            elif c == 8:
                ddx, ddy = xy2, r2_2yy
            elif c == 9:
                ddx, ddy = r2_2xx, xy2
            else:
                ddx, ddy = x * r4 * r2, y * r4 * r2
            np.multiply(fx, ddx, out=d_intr[k, 0])
            if skew:
                d_intr[k, 0] += skew * ddy
            np.multiply(fy, ddy, out=d_intr[k, 1])
    return image_points, valid, d_points, d_intr
