"""Uncertainty of a Mei calibration that holds up when the camera is calibrated twice.

1. **Noise from the residuals.** Per view ``s_v^2 = SSE_v / dof_v`` with ``dof_v = n_v - 6 -
   tr(S^-1 S_v)`` (the view's residual components minus its share of the fitted parameters, the
   trace of its block of the hat matrix; the ``dof_v`` sum to ``n_residuals - n_params``), pooled
   ``sigma^2 = SSE / (n_residuals - n_params)``. Bartlett's test decides whether the views differ
   (p < :data:`HOMOGENEITY_P`); if they do, each view's rows carry its own ``s_v``.
2. **Poses marginalised.** With ``J^T J = [[A, B], [B^T, D]]`` (intrinsics, poses), the pose
   blocks are eliminated by the Schur complement ``S = A - B D^-1 B^T = sum_v S_v``. Pooled
   noise: ``Cov = sigma^2 S^-1``; per-view noise (the unweighted fit's sandwich):
   ``Cov = S^-1 (sum_v s_v^2 S_v) S^-1``, which is ``sigma^2 S^-1`` when every ``s_v`` is equal.
   Real corner errors are often shared by neighbouring corners of a board (blur, a bent board,
   the detector's bias): :func:`within_view_correlation` tests the residuals of grid neighbours
   against the correlation independent noise would leave, and where it is exceeded
   (p < :data:`CORRELATION_P`) the views are treated as independent clusters (the
   cluster-robust sandwich ``Cov = S^-1 (V / (V - 1) sum_v g_v g_v^T) S^-1`` with ``g_v`` the
   view's gradient over the intrinsics, poses eliminated; of rank at most ``V - 1``, so with
   fewer views than free intrinsics some combinations of them get no variance).
3. **The flat valley.** fx, fy, xi and k1 trade off along a nearly flat direction. The
   correlation matrix of the intrinsics, its condition number and its weakest direction show
   it; a profile check steps the intrinsics by the predicted 3 sigma along that direction, refits
   the poses and compares the rise of the SSE with the Gauss-Newton prediction. Parameters that
   load on such a direction are reported as poorly determined instead of by a number.
4. **What the data determine.** ``gamma_x = fx / (1 + xi)``, ``gamma_y``, ``cx``, ``cy`` with their
   3 sigma (propagated through the Jacobian of those functions), and the projection uncertainty
   (mrcal's): a pixel is lifted to its ray with the fitted camera and reprojected under the
   perturbed intrinsics, ``Cov_pix = J_pix Cov J_pix^T``; its 3-sigma radius
   ``3 sqrt(lambda_max(Cov_pix))`` is mapped across the image. The ray is held fixed in the camera
   frame (a direction on the unit sphere: the Mei projection does not depend on the distance).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.stats

from calibration.bundle_adjustment import ViewBlocks, bundle_adjust, view_blocks
from calibration.corner_set import CornerSet, subset
from calibration.mei import INTRINSIC_NAMES, MeiCamera, project_points, unproject_points
from calibration.mei_calibration import MeiFit

#: Bartlett's test of equal per-view noise below this p-value: the per-view noise model is used.
HOMOGENEITY_P = 0.01
#: The test of uncorrelated neighbouring residuals below this p-value: the clustered model is used.
CORRELATION_P = 0.01
#: A direction of the intrinsics' correlation matrix this much weaker than the strongest (its
#: condition number) is a flat valley: a pose-compensated trade-off the data barely constrain.
VALLEY_CONDITION = 1e3
#: A parameter whose variance lies at least this much along a flat weakest direction is poorly
#: determined.
VALLEY_SHARE = 0.5
#: The profile check passes when the refitted SSE rise is within this factor of the prediction.
GAUSS_NEWTON_FACTOR = 2.0
#: Quantities the data determine well, reported with their 3 sigma and compared by cross-checks.
DERIVED_NAMES = ("gamma_x", "gamma_y", "cx", "cy")


@dataclass
class NoiseEstimate:
    """Noise of the corner positions, estimated from the fit's residuals.

    Attributes
    ----------
    sigma_px : pooled sigma per residual component (u or v), pixels
    dof : n_residuals - n_params
    per_view_sigma_px : (V,) ndarray, each view's sigma, pixels
    per_view_dof : (V,) ndarray, each view's degrees of freedom (sum = ``dof``)
    homogeneity_p : Bartlett's p-value of equal per-view noise
    per_view : the per-view model is used (``homogeneity_p < HOMOGENEITY_P``)
    """

    sigma_px: float
    dof: float
    per_view_sigma_px: np.ndarray
    per_view_dof: np.ndarray
    homogeneity_p: float
    per_view: bool


@dataclass
class CorrelationTest:
    """Are the residuals of neighbouring corners of a board correlated?

    Attributes
    ----------
    correlation : observed correlation of the residual components (u with u, v with v) of
        grid-neighbour corners, pooled over the views
    expected : the same expected of independent corner noise (the fit's own, slightly negative,
        correlation: ``-s_v^2 H_ab`` with ``H`` the hat matrix)
    z : standardised excess of the observed over the expected (N(0, 1) for independent noise)
    p : one-sided p-value of ``z``
    n_pairs : neighbour pairs (times 2 components) tested
    """

    correlation: float
    expected: float
    z: float
    p: float
    n_pairs: int


@dataclass
class ValleyCheck:
    """The weakest direction of the intrinsics and how well Gauss-Newton describes it.

    Attributes
    ----------
    condition_number : of the intrinsics' correlation matrix
    direction : name -> component of the weakest direction (unit vector, correlation scale)
    members : parameters whose variance lies mostly (>= VALLEY_SHARE) along the weakest
        direction, when that direction is flat (condition number above VALLEY_CONDITION) or
        the Gauss-Newton check fails along it; else empty
    predicted_rise_px2 : Gauss-Newton rise of the SSE at the 3-sigma step, poses refitted, px^2
    actual_rise_px2 : (rise at +3 sigma, rise at -3 sigma), poses refitted, px^2
    gauss_newton_adequate : both rises within GAUSS_NEWTON_FACTOR of the prediction
    """

    condition_number: float
    direction: dict[str, float]
    members: list[str]
    predicted_rise_px2: float
    actual_rise_px2: tuple[float, float]
    gauss_newton_adequate: bool

    @property
    def label(self) -> str:
        """``"poorly determined (flat valley along fx/xi/k1)"`` for the members."""
        return f"poorly determined (flat valley along {'/'.join(self.members)})"


@dataclass
class ProjectionUncertainty:
    """3-sigma radius of the projection uncertainty across the image, pixels.

    Attributes
    ----------
    u, v : (nu,), (nv,) pixel coordinates of the grid
    radius_3sigma : (nv, nu) ndarray, px; NaN where a pixel lifts to no ray of the model
    centre : at the principal point, px
    edge : median on the circle through the outermost observed corner, px
    observed_worst : largest on the grid within the observed corners' radii, px
    worst : largest on the grid, px
    r_inner, r_outer : radii of the observed corners around the principal point, px
    centre_pixel : (cx, cy) the principal point, px
    """

    u: np.ndarray
    v: np.ndarray
    radius_3sigma: np.ndarray
    centre: float
    edge: float
    observed_worst: float
    worst: float
    r_inner: float
    r_outer: float
    centre_pixel: tuple[float, float]


@dataclass
class MeiUncertainty:
    """Everything :func:`mei_uncertainty` finds (see the module docstring)."""

    names: list[str]
    values: np.ndarray
    covariance: np.ndarray
    noise: NoiseEstimate
    correlation: CorrelationTest
    model: str
    valley: ValleyCheck
    derived: dict[str, tuple[float, float]]
    projection: ProjectionUncertainty | None

    def sigma3(self) -> dict[str, float]:
        """name -> linearised 3 sigma of every free intrinsic (valley members included)."""
        return dict(zip(self.names, 3.0 * np.sqrt(np.diag(self.covariance)), strict=True))

    def to_json(self) -> dict:
        """The ``uncertainty`` block of calib.json (docs/formats.md)."""
        sigma3 = self.sigma3()
        parameters = {}
        for name, value in zip(self.names, self.values, strict=True):
            poorly = name in self.valley.members
            parameters[name] = {
                "value": float(value),
                "3sigma": None if poorly else float(sigma3[name]),
                "status": self.valley.label if poorly else "well determined",
            }
        valley = self.valley
        block = {
            "noise": {
                "sigma_px": self.noise.sigma_px,
                "dof": self.noise.dof,
                "model": self.model,
                "homogeneity_p": self.noise.homogeneity_p,
                "neighbour_correlation": self.correlation.correlation,
                "neighbour_correlation_expected": self.correlation.expected,
                "correlation_p": self.correlation.p,
                "per_view_sigma_px": self.noise.per_view_sigma_px.tolist(),
            },
            "parameters": parameters,
            "derived": {
                name: {"value": value, "3sigma": s3} for name, (value, s3) in self.derived.items()
            },
            "valley": {
                "condition_number": valley.condition_number,
                "direction": valley.direction,
                "members": valley.members,
                "predicted_rise_px2": valley.predicted_rise_px2,
                "actual_rise_px2": list(valley.actual_rise_px2),
                "gauss_newton_adequate": valley.gauss_newton_adequate,
                "linearised_3sigma": {n: float(sigma3[n]) for n in valley.members},
            },
        }
        if self.projection is not None:
            p = self.projection
            block["projection_3sigma_px"] = {
                "centre": p.centre,
                "edge": p.edge,
                "observed_worst": p.observed_worst,
                "worst": p.worst,
                "r_inner": p.r_inner,
                "r_outer": p.r_outer,
            }
        return block


def _schur_parts(blocks) -> tuple[np.ndarray, np.ndarray]:
    """(V, nf, nf) per-view Schur complements ``S_v`` and their sum ``S``."""
    S_v = blocks.U - blocks.W @ np.linalg.solve(blocks.V, blocks.W.transpose(0, 2, 1))
    return S_v, S_v.sum(axis=0)


def within_view_correlation(
    blocks: ViewBlocks,
    object_points: list[np.ndarray],
    S_inv: np.ndarray,
    view_sigma: np.ndarray,
) -> CorrelationTest:
    """Test the residuals of grid-neighbour corners for correlation (see :class:`CorrelationTest`).

    Neighbours are the corner pairs of a view whose board points lie at the smallest spacing of
    that view. For independent noise of sigma ``s_v``, ``E[r_a r_b] = -s_v^2 H_ab`` (``H_ab`` from
    the local block of ``(J^T J)^-1``: the poses marginalised as in the covariance) and the
    products of distinct pairs are uncorrelated with variance ``~s_v^4``.
    """
    excess = observed = expected = variance = norm = 0.0
    n_pairs = 0
    starts = np.flatnonzero(np.r_[True, np.diff(blocks.view_of_point) != 0])
    for v, start in enumerate(starts):
        board = np.asarray(object_points[v], dtype=np.float64)[:, :2]
        distance = np.linalg.norm(board[:, None] - board[None], axis=-1)
        spacing = distance[distance > 0].min() if np.any(distance > 0) else 0.0
        i, j = np.nonzero(np.triu(np.abs(distance - spacing) <= 1e-6 * spacing, 1))
        if i.size == 0:
            continue
        V_inv = np.linalg.inv(blocks.V[v])
        X = S_inv @ blocks.W[v] @ V_inv
        K = np.block([[S_inv, -X], [-X.T, V_inv + V_inv @ blocks.W[v].T @ X]])
        J = blocks.jacobian[start : start + len(board)]  # (n_v, 2, nf + 6)
        r = blocks.residuals[start : start + len(board)]  # (n_v, 2)
        H = np.einsum("pck,pck->pc", J[i] @ K, J[j])  # (pairs, 2)
        s2 = float(view_sigma[v]) ** 2
        products = r[i] * r[j]
        observed += products.sum()
        expected -= s2 * H.sum()
        excess += (products + s2 * H).sum()
        variance += products.size * s2 * s2
        norm += products.size * s2
        n_pairs += products.size
    if n_pairs == 0 or variance <= 0:
        return CorrelationTest(float("nan"), float("nan"), float("nan"), float("nan"), 0)
    z = excess / np.sqrt(variance)
    return CorrelationTest(
        correlation=float(observed / norm),
        expected=float(expected / norm),
        z=float(z),
        p=float(scipy.stats.norm.sf(z)),
        n_pairs=int(n_pairs),
    )


def estimate_noise(sse: np.ndarray, per_view_dof: np.ndarray) -> NoiseEstimate:
    """Pooled and per-view noise and Bartlett's test of their equality.

    Parameters
    ----------
    sse : (V,) sum of squared residuals of each view, px^2
    per_view_dof : (V,) degrees of freedom of each view (residuals minus parameter share)

    Returns
    -------
    NoiseEstimate
    """
    sse = np.asarray(sse, dtype=np.float64)
    dof_v = np.asarray(per_view_dof, dtype=np.float64)
    dof = float(dof_v.sum())
    if dof <= 0:
        raise ValueError(
            f"no degrees of freedom left for a noise estimate ({dof:g}): more residuals needed"
        )
    pooled = float(sse.sum() / dof)
    usable = bool(np.all(dof_v > 1.0)) and len(dof_v) > 1 and pooled > 0
    s2_v = np.where(dof_v > 0, sse / np.where(dof_v > 0, dof_v, 1.0), np.nan)
    p_value = float("nan")
    if usable and np.all(s2_v > 0):
        k = len(dof_v)
        statistic = (dof * np.log(pooled) - np.sum(dof_v * np.log(s2_v))) / (
            1.0 + (np.sum(1.0 / dof_v) - 1.0 / dof) / (3.0 * (k - 1))
        )
        p_value = float(scipy.stats.chi2.sf(statistic, k - 1))
    return NoiseEstimate(
        sigma_px=float(np.sqrt(pooled)),
        dof=dof,
        per_view_sigma_px=np.sqrt(s2_v),
        per_view_dof=dof_v,
        homogeneity_p=p_value,
        per_view=bool(p_value < HOMOGENEITY_P),
    )


def derived_quantities(
    camera: MeiCamera, names: list[str], covariance: np.ndarray
) -> dict[str, tuple[float, float]]:
    """gamma_x = fx / (1 + xi), gamma_y = fy / (1 + xi), cx, cy and their 3 sigma.

    Parameters
    ----------
    camera : the fitted intrinsics
    names : the free intrinsics (rows of ``covariance``), in :data:`INTRINSIC_NAMES` order
    covariance : (nf, nf) covariance of the free intrinsics

    Returns
    -------
    name -> (value, 3 sigma); units px (a fixed parameter contributes no uncertainty)
    """
    fx, fy, _, cx, cy, xi = camera.vector[:6]
    column = {name: k for k, name in enumerate(names)}
    values = {"gamma_x": fx / (1 + xi), "gamma_y": fy / (1 + xi), "cx": cx, "cy": cy}
    partials = {
        "gamma_x": {"fx": 1 / (1 + xi), "xi": -fx / (1 + xi) ** 2},
        "gamma_y": {"fy": 1 / (1 + xi), "xi": -fy / (1 + xi) ** 2},
        "cx": {"cx": 1.0},
        "cy": {"cy": 1.0},
    }
    out = {}
    for name in DERIVED_NAMES:
        gradient = np.zeros(len(names))
        for parameter, d in partials[name].items():
            if parameter in column:
                gradient[column[parameter]] = d
        out[name] = (float(values[name]), float(3.0 * np.sqrt(gradient @ covariance @ gradient)))
    return out


def _moved_camera(camera: MeiCamera, free: np.ndarray, step: np.ndarray) -> MeiCamera:
    vector = camera.vector
    vector[np.flatnonzero(free)] += step
    return MeiCamera.from_vector(vector, distortion_terms=camera.D.size)


def valley_check(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    free: np.ndarray,
    covariance: np.ndarray,
    schur: np.ndarray,
    sse: float,
) -> ValleyCheck:
    """Condition, weakest direction and profile check of the intrinsics' covariance.

    The step is ``3 sqrt(lambda) e`` along the weakest eigenvector ``e`` (eigenvalue ``lambda``) of
    the correlation matrix, scaled back to parameter units; the poses are refitted with those
    intrinsics fixed, and the SSE rise compared with the Gauss-Newton ``step^T S step``.
    """
    names = [n for n, f in zip(INTRINSIC_NAMES, free, strict=True) if f]
    scale = np.sqrt(np.diag(covariance))
    correlation = covariance / np.outer(scale, scale)
    eigenvalues, eigenvectors = np.linalg.eigh(correlation)
    # a clustered covariance from fewer views than parameters is singular: infinite condition
    singular = eigenvalues[0] <= eigenvalues[-1] * 1e-15
    condition = float("inf") if singular else float(eigenvalues[-1] / eigenvalues[0])
    weakest = eigenvectors[:, -1]
    weakest = weakest * np.sign(weakest[np.argmax(np.abs(weakest))])
    share = eigenvalues[-1] * weakest**2  # of each parameter's variance (diag(C) = 1)
    step = 3.0 * np.sqrt(eigenvalues[-1]) * weakest * scale
    predicted = float(step @ schur @ step)
    rises = []
    for sign in (1.0, -1.0):
        moved = _moved_camera(camera, free, sign * step)
        _, _, _, result, _ = bundle_adjust(
            object_points, image_points, moved, rvecs, tvecs, np.zeros(11, dtype=bool)
        )
        rises.append(float(2.0 * result.cost - sse))
    adequate = all(
        predicted / GAUSS_NEWTON_FACTOR <= rise <= predicted * GAUSS_NEWTON_FACTOR for rise in rises
    )
    members = []
    if condition > VALLEY_CONDITION or not adequate:
        members = [n for n, s in zip(names, share, strict=True) if s >= VALLEY_SHARE]
    return ValleyCheck(
        condition_number=condition,
        direction={n: float(c) for n, c in zip(names, weakest, strict=True)},
        members=members,
        predicted_rise_px2=predicted,
        actual_rise_px2=(rises[0], rises[1]),
        gauss_newton_adequate=bool(adequate),
    )


def projection_uncertainty(
    camera: MeiCamera,
    free: np.ndarray,
    covariance: np.ndarray,
    image_size: tuple[int, int],
    observed_radii: tuple[float, float],
    *,
    grid_step_px: float | None = None,
) -> ProjectionUncertainty:
    """3-sigma projection uncertainty on a grid of pixels (see the module docstring).

    Parameters
    ----------
    camera : the fitted intrinsics
    free : (11,) bool, the free intrinsics (rows of ``covariance``)
    covariance : (nf, nf) covariance of the free intrinsics
    image_size : (width, height), px
    observed_radii : (r_inner, r_outer) of the observed corners around the principal point, px
    grid_step_px : grid spacing; None: the longer image side / 64

    Returns
    -------
    ProjectionUncertainty
    """
    width, height = image_size
    step = grid_step_px or max(width, height) / 64.0
    u = np.arange(step / 2.0, width, step)
    v = np.arange(step / 2.0, height, step)
    grid = np.stack(np.meshgrid(u, v), -1)
    cx, cy = camera.K[0, 2], camera.K[1, 2]
    r_inner, r_outer = observed_radii
    angles = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    ring = np.stack([cx + r_outer * np.cos(angles), cy + r_outer * np.sin(angles)], -1)
    pixels = np.concatenate([grid.reshape(-1, 2), [[cx, cy]], ring])
    rays, valid = unproject_points(camera, pixels)
    _, _, _, d_intrinsics = project_points(
        camera, np.where(valid[:, None], rays, [0.0, 0.0, 1.0]), return_jacobians=True
    )
    J = d_intrinsics[:, :, np.flatnonzero(free)]
    cov_pix = J @ covariance @ J.transpose(0, 2, 1)
    radius = 3.0 * np.sqrt(np.maximum(np.linalg.eigvalsh(cov_pix)[:, -1], 0.0))
    radius[~valid] = np.nan
    n_grid = grid.shape[0] * grid.shape[1]
    grid_radius = radius[:n_grid].reshape(grid.shape[:2])
    distance = np.hypot(grid[..., 0] - cx, grid[..., 1] - cy)
    observed = (distance >= r_inner) & (distance <= r_outer) & np.isfinite(grid_radius)
    return ProjectionUncertainty(
        u=u,
        v=v,
        radius_3sigma=grid_radius,
        centre=float(radius[n_grid]),
        edge=float(np.nanmedian(radius[n_grid + 1 :])),
        observed_worst=float(grid_radius[observed].max()) if observed.any() else float("nan"),
        worst=float(np.nanmax(grid_radius)),
        r_inner=float(r_inner),
        r_outer=float(r_outer),
        centre_pixel=(float(cx), float(cy)),
    )


def mei_uncertainty(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    free: np.ndarray,
    image_size: tuple[int, int] | None = None,
) -> MeiUncertainty:
    """Uncertainty of a full-grid Mei fit (see the module docstring).

    Parameters
    ----------
    object_points, image_points : per view (N_i, 3) board points and (N_i, 2) pixels, the fitted
        points of the views the fit used
    camera, rvecs, tvecs : the fit (intrinsics, (V, 3) poses)
    free : (11,) bool, the intrinsics that were estimated
    image_size : (width, height) px for the projection map; None skips it

    Returns
    -------
    MeiUncertainty

    Raises
    ------
    ValueError
        the normal matrix is singular (too few residuals, a degenerate view) or no degrees of
        freedom remain for the noise estimate.
    """
    free = np.asarray(free, dtype=bool)
    blocks = view_blocks(object_points, image_points, camera, rvecs, tvecs, free)
    try:
        S_v, S = _schur_parts(blocks)
        S_inv = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        raise ValueError(
            "the normal matrix of the fit is singular: no uncertainty can be given (add views "
            "at other poses)"
        ) from None
    leverage = 6.0 + np.einsum("ij,vji->v", S_inv, S_v)
    noise = estimate_noise(blocks.sse, blocks.n_residuals - leverage)
    view_sigma = noise.per_view_sigma_px if noise.per_view else np.full(len(S_v), noise.sigma_px)
    correlation = within_view_correlation(blocks, object_points, S_inv, view_sigma)
    if correlation.p < CORRELATION_P and len(S_v) > 1:
        # errors shared by a board's corners: each view's score is one independent sample
        model = "clustered"
        score = blocks.g_a - np.einsum("vij,vj->vi", blocks.W @ np.linalg.inv(blocks.V), blocks.g_b)
        middle = len(score) / (len(score) - 1.0) * score.T @ score
        covariance = S_inv @ middle @ S_inv
    elif noise.per_view:
        model = "per_view"
        middle = np.einsum("v,vij->ij", noise.per_view_sigma_px**2, S_v)
        covariance = S_inv @ middle @ S_inv
    else:
        model = "pooled"
        covariance = noise.sigma_px**2 * S_inv
    covariance = (covariance + covariance.T) / 2.0
    names = [n for n, f in zip(INTRINSIC_NAMES, free, strict=True) if f]
    valley = valley_check(
        object_points, image_points, camera, rvecs, tvecs, free, covariance, S, blocks.sse.sum()
    )
    projection = None
    if image_size is not None:
        pts = np.concatenate([np.asarray(p, dtype=np.float64) for p in image_points])
        radii = np.hypot(pts[:, 0] - camera.K[0, 2], pts[:, 1] - camera.K[1, 2])
        projection = projection_uncertainty(
            camera, free, covariance, image_size, (float(radii.min()), float(radii.max()))
        )
    return MeiUncertainty(
        names=names,
        values=camera.vector[free],
        covariance=covariance,
        noise=noise,
        correlation=correlation,
        model=model,
        valley=valley,
        derived=derived_quantities(camera, names, covariance),
        projection=projection,
    )


def fit_uncertainty(fit: MeiFit, corners: CornerSet, *, with_projection: bool = True):
    """:func:`mei_uncertainty` of a full-grid fit of ``corners`` (the views it used).

    Parameters
    ----------
    fit : a fit of ``corners`` (e.g. :func:`calibration.mei_calibration.calibrate_mei`)
    corners : the views given to the fit
    with_projection : also map the projection uncertainty (the costly part)

    Returns
    -------
    MeiUncertainty
    """
    used = subset(corners, fit.views_used)
    return mei_uncertainty(
        used.object_points,
        used.image_points,
        fit.camera,
        fit.rvecs,
        fit.tvecs,
        np.isin(INTRINSIC_NAMES, fit.free_parameters),
        corners.image_size if with_projection else None,
    )
