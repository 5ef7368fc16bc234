"""Bundle adjustment of the Mei model: intrinsics and board poses from point correspondences.

The parameter vector is ``[free intrinsics (see calibration.mei.INTRINSIC_NAMES), rvec_0, tvec_0,
rvec_1, tvec_1, ...]``; residuals are projected minus observed pixels, ordered
``(u_0, v_0, u_1, v_1, ...)``. Every residual depends on the intrinsics and on its own view's 6
pose parameters only: the Jacobian is block-sparse (:func:`jacobian_sparsity`).

Solvers (:func:`bundle_adjust`):

- ``"schur"`` (default): Levenberg-Marquardt on the normal equations, the 6x6 pose blocks
  eliminated by the Schur complement (the standard bundle-adjustment reduction), so a step costs
  a handful of vectorised NumPy operations over the points plus one small dense solve. It also
  copes with fewer residuals than unknowns (``dsc``), the damping keeping the steps bounded.
- ``"lm"``: ``scipy.optimize.least_squares(method="lm")`` (MINPACK) with the analytic Jacobian,
  dense; needs at least as many residuals as unknowns (else ``"trf"`` is used).
- ``"trf"``: ``scipy.optimize.least_squares(method="trf")`` with the analytic Jacobian, or with
  ``jacobian="numeric"`` finite differences grouped by ``jac_sparsity`` (slow, for checking).

All three reach the same minimum on the OpenCV catadioptric data (tests/calibration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.optimize import OptimizeResult, least_squares

from calibration.mei import (
    MeiCamera,
    _project_vectorised,
    rodrigues,
    rotation_and_left_jacobian,
    rotation_to_rvec,
    unproject_points,
)

#: Residual (pixels) given to a point that falls behind the mirror during the optimisation.
NOT_IMAGED_RESIDUAL_PX = 1e3
SOLVERS = ("schur", "lm", "trf")
#: Inner-solver settings of trf with a sparse Jacobian: lsmr's default 1e-6 tolerances make
#: the outer iteration crawl (thousands of steps); tight ones let it converge in ~20.
LSMR_OPTIONS = {"atol": 1e-14, "btol": 1e-14, "maxiter": 2000}


@dataclass
class _Problem:
    object_points: np.ndarray  # (M, 3)
    image_points: np.ndarray  # (M, 2)
    view_of_point: np.ndarray  # (M,) int
    n_views: int
    base_intrinsics: np.ndarray  # (11,)
    free: np.ndarray  # (11,) bool
    optimise_poses: bool = True
    fixed_rvecs: np.ndarray | None = None
    fixed_tvecs: np.ndarray | None = None

    def __post_init__(self) -> None:
        # cached for the inner loop of the solvers
        self.free_index = np.flatnonzero(self.free)
        # N when every view holds N points, grouped by view (then per-view sums are reshapes)
        counts = np.bincount(self.view_of_point, minlength=self.n_views)
        grouped = len(counts) == self.n_views and np.all(np.diff(self.view_of_point) >= 0)
        uniform = grouped and counts.size and np.all(counts == counts[0]) and counts[0] > 0
        self.points_per_view = int(counts[0]) if uniform else 0
        # point-contiguous copies for _project_vectorised
        self.object_points_t = np.ascontiguousarray(self.object_points.T)  # (3, M)
        self.image_points_t = np.ascontiguousarray(self.image_points.T)  # (2, M)

    @property
    def n_free_intrinsics(self) -> int:
        return len(self.free_index)

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        intr = self.base_intrinsics.copy()
        nf = len(self.free_index)
        intr[self.free_index] = x[:nf]
        if self.optimise_poses:
            poses = x[nf:].reshape(self.n_views, 6)
            return intr, poses[:, :3], poses[:, 3:]
        return intr, self.fixed_rvecs, self.fixed_tvecs

    def pack(self, intr: np.ndarray, rvecs: np.ndarray, tvecs: np.ndarray) -> np.ndarray:
        parts = [np.asarray(intr, dtype=np.float64)[self.free]]
        if self.optimise_poses:
            parts.append(np.hstack([rvecs, tvecs]).ravel())
        return np.concatenate(parts)


def stack_views(
    object_points: list[np.ndarray], image_points: list[np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stack per-view points: (M, 3) object, (M, 2) image, (M,) view index."""
    counts = [len(o) for o in object_points]
    shapes = {np.shape(o) for o in object_points} | {np.shape(p) for p in image_points}
    if len(shapes) == 2 and len(object_points) == len(image_points) and counts and counts[0]:
        # every view the same size: one stacking call each
        obj = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
        img = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
        return obj, img, np.repeat(np.arange(len(counts)), counts[0])
    obj = np.concatenate([np.asarray(o, dtype=np.float64).reshape(-1, 3) for o in object_points])
    img = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in image_points])
    view = np.repeat(np.arange(len(object_points)), counts)
    return obj, img, view


def _camera_points(problem: _Problem, x: np.ndarray, want_jacobian: bool):
    """Intrinsics (11,), board points in the camera frame (3, M), and for the Jacobian the
    rotated points R X (3, M) and each point's view's left Jacobian of SO(3), (3, 3, M)."""
    intr, rvecs, tvecs = problem.unpack(x)
    if want_jacobian:
        R, J_left = rotation_and_left_jacobian(rvecs)
    else:
        R, J_left = rodrigues(rvecs), None
    v = problem.view_of_point
    n = problem.points_per_view
    if n:
        RX = (problem.object_points.reshape(-1, n, 3) @ R.transpose(0, 2, 1)).reshape(-1, 3).T
    else:
        RX = np.einsum("ijm,jm->im", R.transpose(1, 2, 0)[:, :, v], problem.object_points_t)
    Xc = RX + tvecs.T[:, v]
    return intr, Xc, RX, None if J_left is None else J_left.transpose(1, 2, 0)[:, :, v]


def _jacobian_rows(problem: _Problem, x: np.ndarray):
    """Projections, validity, residuals and the Jacobian, point-contiguous.

    Returns
    -------
    proj (2, M), valid (M,), and Jr (nf [+ 6] + 1, 2, M): ``Jr[k, i, m]`` = d(u, v)_i of point
    m / d(free intrinsic k [, then rvec, tvec of the point's view]), zero for points not imaged,
    then (``Jr[-1]``) the residuals, projected minus observed (rows u, v;
    :data:`NOT_IMAGED_RESIDUAL_PX` where not imaged)
    """
    intr, Xc, RX, J_left = _camera_points(problem, x, True)
    proj, valid, d_points, d_intr = _project_vectorised(Xc, intr, problem.free_index)
    res = (proj - problem.image_points_t)[None]
    if problem.optimise_poses:
        # d(R X)/d rvec = -[R X]_x J_l, and a row a times -[b]_x is b x a
        a0, a1, a2 = d_points
        b0, b1, b2 = RX[:, None, :]
        w = np.stack([b1 * a2 - b2 * a1, b2 * a0 - b0 * a2, b0 * a1 - b1 * a0])
        d_rvec = (w[:, None] * J_left[:, :, None]).sum(axis=0)  # w^T J_l
        Jr = np.concatenate([d_intr, d_rvec, d_points, res])
    else:
        Jr = np.concatenate([d_intr, res])
    if not valid.all():
        Jr[:-1, :, ~valid] = 0.0
        Jr[-1, :, ~valid] = NOT_IMAGED_RESIDUAL_PX
    return proj, valid, Jr


def _evaluate(problem: _Problem, x: np.ndarray, want_jacobian: bool):
    """(M, 2) projections, (M,) validity, and the Jacobian as (M, 2, nf), (M, 2, 6) blocks."""
    if not want_jacobian:
        intr, Xc, _, _ = _camera_points(problem, x, False)
        proj, valid = _project_vectorised(Xc, intr)
        return proj.T, valid
    proj, valid, Jr = _jacobian_rows(problem, x)
    nf = problem.n_free_intrinsics
    return proj.T, valid, Jr[:nf].transpose(2, 1, 0), Jr[nf:-1].transpose(2, 1, 0)


def _residual_vector(problem: _Problem, proj: np.ndarray, valid: np.ndarray) -> np.ndarray:
    res = proj - problem.image_points
    if not valid.all():
        res[~valid] = NOT_IMAGED_RESIDUAL_PX
    return res.ravel()


def jacobian_sparsity(
    view_of_point: np.ndarray, n_views: int, n_free_intrinsics: int
) -> scipy.sparse.csr_matrix:
    """Structure of the Jacobian: every residual depends on the free intrinsics and its own pose.

    Returns
    -------
    (2 M, n_free_intrinsics + 6 V) sparse 0/1 matrix, rows ordered (u_0, v_0, u_1, v_1, ...)
    """
    m = len(view_of_point)
    rows_i = np.repeat(np.arange(2 * m), n_free_intrinsics)
    cols_i = np.tile(np.arange(n_free_intrinsics), 2 * m)
    pose_cols = n_free_intrinsics + 6 * np.repeat(view_of_point, 2)[:, None] + np.arange(6)
    rows_p = np.repeat(np.arange(2 * m), 6)
    rows = np.concatenate([rows_i, rows_p])
    cols = np.concatenate([cols_i, pose_cols.ravel()])
    shape = (2 * m, n_free_intrinsics + 6 * n_views)
    return scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=shape)


def _jacobian(problem: _Problem, d_intr: np.ndarray, d_pose: np.ndarray, sparse: bool):
    m = len(problem.view_of_point)
    nf = problem.n_free_intrinsics
    n_cols = nf + (6 * problem.n_views if problem.optimise_poses else 0)
    if not sparse:
        J = np.zeros((m, 2, n_cols))
        J[:, :, :nf] = d_intr
        if problem.optimise_poses:
            cols = nf + 6 * problem.view_of_point[:, None] + np.arange(6)
            J[np.arange(m)[:, None, None], np.arange(2)[None, :, None], cols[:, None, :]] = d_pose
        return J.reshape(2 * m, n_cols)
    rows_i = np.repeat(np.arange(2 * m), nf)
    cols_i = np.tile(np.arange(nf), 2 * m)
    data = [d_intr.reshape(-1)]
    rows = [rows_i]
    cols = [cols_i]
    if problem.optimise_poses:
        pose_cols = nf + 6 * np.repeat(problem.view_of_point, 2)[:, None] + np.arange(6)
        rows.append(np.repeat(np.arange(2 * m), 6))
        cols.append(pose_cols.ravel())
        data.append(d_pose.reshape(-1))
    return scipy.sparse.csr_matrix(
        (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * m, n_cols)
    )


def _make_problem(
    object_points, image_points, camera, rvecs, tvecs, free, optimise_poses=True
) -> tuple[_Problem, np.ndarray]:
    obj, img, view = stack_views(object_points, image_points)
    problem = _Problem(
        object_points=obj,
        image_points=img,
        view_of_point=view,
        n_views=len(object_points),
        base_intrinsics=camera.vector,
        free=np.asarray(free, dtype=bool),
        optimise_poses=optimise_poses,
        fixed_rvecs=None if optimise_poses else np.asarray(rvecs, dtype=np.float64),
        fixed_tvecs=None if optimise_poses else np.asarray(tvecs, dtype=np.float64),
    )
    x0 = problem.pack(camera.vector, np.asarray(rvecs, float), np.asarray(tvecs, float))
    return problem, x0


def free_intrinsics_mask(
    distortion_terms: int = 4,
    *,
    fix_skew: bool = True,
    fix_xi: bool = False,
    fix_distortion: bool = False,
    fix_principal_point: bool = False,
) -> np.ndarray:
    """(11,) bool: which of :data:`INTRINSIC_NAMES` are estimated.

    Raises
    ------
    ValueError
        ``distortion_terms`` is not 4 or 5.
    """
    if distortion_terms not in (4, 5):
        raise ValueError(
            f"distortion_terms must be 4 or 5 (4: k1, k2, p1, p2 as OpenCV's omnidir; 5: + k3 "
            f"as Mei's toolbox), got {distortion_terms!r}"
        )
    free = np.ones(11, dtype=bool)
    free[2] = not fix_skew
    free[3:5] = not fix_principal_point
    free[5] = not fix_xi
    free[6:11] = not fix_distortion
    if distortion_terms == 4:
        free[10] = False
    return free


def bundle_adjust(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    free: np.ndarray,
    *,
    optimise_poses: bool = True,
    solver: str = "schur",
    jacobian: str = "analytic",
    max_evaluations: int | None = None,
) -> tuple[MeiCamera, np.ndarray, np.ndarray, OptimizeResult, _Problem]:
    """Minimise the reprojection error over the free intrinsics (and the poses).

    Parameters
    ----------
    object_points, image_points : per view (N_i, 3) board points and (N_i, 2) pixels
    camera : starting intrinsics (also the values of the fixed ones)
    rvecs, tvecs : (V, 3) starting poses
    free : (11,) bool, see :func:`free_intrinsics_mask`
    optimise_poses : False keeps the poses fixed (only intrinsics move)
    solver : ``"schur"``, ``"lm"`` or ``"trf"`` (see the module docstring)
    jacobian : ``"analytic"``, or ``"numeric"`` (finite differences grouped by
        :func:`jacobian_sparsity`; ``trf`` only)
    max_evaluations : limit on residual evaluations (None: the solver's default)

    Returns
    -------
    camera, rvecs, tvecs, scipy OptimizeResult, the stacked problem
    """
    problem, x0 = _make_problem(
        object_points, image_points, camera, rvecs, tvecs, free, optimise_poses
    )
    n_res = 2 * len(problem.view_of_point)
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
    if jacobian not in ("analytic", "numeric"):
        raise ValueError(f"jacobian must be 'analytic' or 'numeric', got {jacobian!r}")
    if jacobian == "numeric" and solver != "trf":
        raise ValueError("jacobian='numeric' uses jac_sparsity, which needs solver='trf'")
    if solver == "schur":
        result = schur_levenberg_marquardt(
            problem, x0, max_iterations=200 if max_evaluations is None else max_evaluations
        )
        return _unpacked(problem, result, camera)
    if solver == "lm" and n_res < x0.size:
        solver = "trf"  # MINPACK cannot take fewer residuals than unknowns

    def fun(x):
        proj, valid = _evaluate(problem, x, False)
        return _residual_vector(problem, proj, valid)

    # a dense Jacobian is cheaper below a few thousand unknowns; above, the block structure pays
    sparse = solver == "trf" and x0.size > 3000

    def jac(x):
        _, _, d_intr, d_pose = _evaluate(problem, x, True)
        return _jacobian(problem, d_intr, d_pose, sparse=sparse)

    kwargs: dict = {"method": solver, "x_scale": "jac"}
    if max_evaluations is not None:
        kwargs["max_nfev"] = max_evaluations
    if jacobian == "numeric":
        kwargs["jac"] = "2-point"
        pattern = jacobian_sparsity(
            problem.view_of_point, problem.n_views, problem.n_free_intrinsics
        )
        if not optimise_poses:
            pattern = None
        kwargs["jac_sparsity"] = pattern
        kwargs["tr_solver"] = "lsmr"
        kwargs["tr_options"] = LSMR_OPTIONS
    else:
        kwargs["jac"] = jac
        if solver == "trf":
            kwargs["tr_solver"] = "lsmr" if sparse else "exact"
            if sparse:
                kwargs["tr_options"] = LSMR_OPTIONS
    # MINPACK stops cleanly at 1e-12; trf's iterative solver needs a looser 1e-10
    tol = 1e-12 if solver == "lm" else 1e-10
    result = least_squares(fun, x0, ftol=tol, xtol=tol, gtol=tol, **kwargs)
    return _unpacked(problem, result, camera)


def _unpacked(problem: _Problem, result: OptimizeResult, camera: MeiCamera):
    intr, rv, tv = problem.unpack(result.x)
    fitted = MeiCamera.from_vector(intr, distortion_terms=camera.D.size)
    return fitted, np.array(rv, copy=True), np.array(tv, copy=True), result, problem


# --------------------------------------------------------------------------------------------
# poses


def _smallest_eigenvectors(A: np.ndarray, iterations: int = 4) -> np.ndarray:
    """(V, n) unit eigenvectors of the smallest eigenvalue of symmetric PSD (V, n, n) matrices.

    Shifted inverse iteration (a batched linear solve is several times cheaper than a batched
    ``eigh`` for many small matrices); the shift keeps exactly singular matrices solvable.
    """
    n = A.shape[-1]
    shift = 1e-12 * np.trace(A, axis1=-2, axis2=-1)[:, None, None] * np.eye(n)
    v = np.broadcast_to(np.linspace(1.0, 2.0, n), A.shape[:-1]).copy()
    B = A + shift
    for _ in range(iterations):
        v = np.linalg.solve(B, v[..., None])[..., 0]
        v /= np.linalg.norm(v, axis=-1, keepdims=True)
    return v


def poses_from_rays(object_points: np.ndarray, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Planar-board poses from the rays of its points (homography DLT on the unit sphere).

    Each ray ``s`` of a board point ``(X, Y, 0)`` is parallel to ``H (X, Y, 1)`` with
    ``H = [r1 r2 t]``; ``s x H p = 0`` is solved linearly per view (normalised coordinates),
    then ``[r1 r2 r1 x r2]`` is projected on SO(3).

    Parameters
    ----------
    object_points : (V, N, 3) ndarray, board frame with z = 0, N >= 4 non-collinear
    rays : (V, N, 3) ndarray, camera-frame directions (any length)

    Returns
    -------
    rvecs, tvecs : (V, 3) ndarrays
    """
    obj = np.asarray(object_points, dtype=np.float64)
    s = np.asarray(rays, dtype=np.float64)
    mean = obj[..., :2].mean(axis=1, keepdims=True)
    scale = np.sqrt(np.mean(np.sum((obj[..., :2] - mean) ** 2, axis=-1), axis=1))[:, None, None]
    q = (obj[..., :2] - mean) / scale
    p = np.concatenate([q, np.ones(q.shape[:-1] + (1,))], axis=-1)  # (V, N, 3)
    z = np.zeros_like(p)
    sx, sy, sz = s[..., 0:1], s[..., 1:2], s[..., 2:3]
    rows = np.concatenate(
        [
            np.concatenate([z, -sz * p, sy * p], -1),
            np.concatenate([sz * p, z, -sx * p], -1),
            np.concatenate([-sy * p, sx * p, z], -1),
        ],
        axis=1,
    )  # (V, 3N, 9)
    Hn = _smallest_eigenvectors(np.einsum("vki,vkj->vij", rows, rows)).reshape(-1, 3, 3)
    # undo the normalisation: p_norm = T p_board
    T = np.zeros((len(obj), 3, 3))
    T[:, 0, 0] = T[:, 1, 1] = 1.0 / scale[:, 0, 0]
    T[:, 0, 2] = -mean[:, 0, 0] / scale[:, 0, 0]
    T[:, 1, 2] = -mean[:, 0, 1] / scale[:, 0, 0]
    T[:, 2, 2] = 1.0
    H = Hn @ T
    lam = 2.0 / (np.linalg.norm(H[:, :, 0], axis=1) + np.linalg.norm(H[:, :, 1], axis=1))
    H = H * lam[:, None, None]
    # sign: the board must lie along its rays, not opposite
    board_h = np.concatenate([obj[..., :2], np.ones(obj.shape[:-1] + (1,))], -1)
    along = np.einsum("vij,vnj,vni->v", H, board_h, s)
    H = H * np.where(along < 0, -1.0, 1.0)[:, None, None]
    r1, r2 = H[:, :, 0], H[:, :, 1]
    M = np.stack([r1, r2, np.cross(r1, r2)], axis=-1)
    u, _, vt = np.linalg.svd(M)
    det = np.linalg.det(u @ vt)
    u[:, :, -1] *= det[:, None]
    R = u @ vt
    return rotation_to_rvec(R), H[:, :, 2].copy()


def check_planar_board(object_points: list[np.ndarray], names: list[str]) -> None:
    if len(object_points) != len(names):
        raise ValueError(f"{len(object_points)} views but {len(names)} names")
    counts = [len(o) for o in object_points]
    if counts and min(counts) > 0:  # every view at once: per-view maxima by reduceat
        stacked = np.abs(np.concatenate([np.asarray(o, dtype=np.float64) for o in object_points]))
        starts = np.cumsum([0] + counts[:-1])
        z = np.maximum.reduceat(stacked[:, 2], starts)
        scale = np.maximum.reduceat(
            np.maximum(np.maximum(stacked[:, 0], stacked[:, 1]), stacked[:, 2]), starts
        )
        planar = ~(z > 1e-9 * np.maximum(1.0, scale))
    else:
        planar = (
            not np.max(np.abs(np.asarray(o)[:, 2])) > 1e-9 * max(1.0, np.max(np.abs(o)))
            for o in object_points
        )
    for ok, name in zip(planar, names, strict=True):
        if not ok:
            raise ValueError(
                f"view {name!r}: object points have z != 0; the initialisation needs a planar "
                "board given in its own frame (z = 0)"
            )


def fit_poses(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    *,
    refine: bool = True,
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Poses of boards seen by a camera of known intrinsics.

    Lifts the corners to rays, solves :func:`poses_from_rays` per view, then (``refine``)
    minimises the reprojection error over the poses alone, intrinsics fixed.

    Returns
    -------
    rvecs, tvecs : (V, 3) ndarrays
    residuals : list of (N_i, 2) ndarray, projected minus observed pixels
    """
    rvecs = np.zeros((len(object_points), 3))
    tvecs = np.zeros((len(object_points), 3))
    counts = np.array([len(o) for o in object_points])
    for n in np.unique(counts):
        idx = np.flatnonzero(counts == n)
        obj = np.stack([np.asarray(object_points[i], dtype=np.float64) for i in idx])
        img = np.stack([np.asarray(image_points[i], dtype=np.float64) for i in idx])
        rays, valid = unproject_points(camera, img)
        rays = np.where(valid[..., None], rays, 0.0)  # an unliftable pixel gives no equation
        rvecs[idx], tvecs[idx] = poses_from_rays(obj, rays)
    if refine:
        camera, rvecs, tvecs, _, _ = bundle_adjust(
            object_points, image_points, camera, rvecs, tvecs, np.zeros(11, dtype=bool)
        )
    residuals = view_residuals(object_points, image_points, camera, rvecs, tvecs)
    return rvecs, tvecs, residuals


def view_residuals(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
) -> list[np.ndarray]:
    """Per view (N_i, 2) projected minus observed pixels (NaN for points not imaged)."""
    obj, img, view = stack_views(object_points, image_points)
    R = rodrigues(np.asarray(rvecs, dtype=np.float64)).transpose(1, 2, 0)[:, :, view]
    Xc = np.einsum("ijm,jm->im", R, obj.T) + np.asarray(tvecs, dtype=np.float64).T[:, view]
    proj, _ = _project_vectorised(Xc, camera.vector)
    counts = [len(o) for o in object_points]
    if counts and counts.count(counts[0]) == len(counts):
        return list((proj.T - img).reshape(len(counts), counts[0], 2))
    return np.split(proj.T - img, np.cumsum(counts)[:-1])


def rms_of(residuals: list[np.ndarray]) -> float:
    """sqrt(mean over points of dx^2 + dy^2); NaN residuals (points not imaged) propagate."""
    if len(residuals) == 1:
        stacked = residuals[0].reshape(-1, 2)
    else:
        stacked = np.concatenate([r.reshape(-1, 2) for r in residuals])
    if len(stacked) < 8:  # a handful of points (a four-corner view): plain floats are faster
        total = 0.0
        for dx, dy in stacked.tolist():
            total += dx * dx + dy * dy
        return math.sqrt(total / len(stacked)) if len(stacked) else float("nan")
    squared = stacked * stacked
    # the mean as np.mean computes it (sum, then divide), without its per-call overhead
    return float(np.sqrt(np.add.reduce(squared[:, 0] + squared[:, 1]) / len(stacked)))


def pose_conditioning(problem: _Problem, x: np.ndarray) -> np.ndarray:
    """(V,) condition number of each view's 6x6 pose normal matrix (``check_cond``)."""
    n = _normal_at(problem, x)
    eig = np.linalg.eigvalsh(n.V)
    with np.errstate(divide="ignore"):
        return np.where(eig[:, 0] > 0, eig[:, -1] / np.where(eig[:, 0] > 0, eig[:, 0], 1.0), np.inf)


def uncertainties_3sigma(
    problem: _Problem, x: np.ndarray, residuals: np.ndarray, names: list[str]
) -> dict[str, float] | None:
    """3 sigma of the free intrinsics, as ``cv::omnidir::internal::estimateUncertainties``.

    ``3 * s * sqrt(diag((J^T J)^-1))`` (intrinsic block, from the Schur complement) with ``s``
    the standard deviation of the residual components. None when ``J^T J`` is singular (fewer
    residuals than unknowns, or a rank deficiency): no uncertainty can then be given.
    """
    cov = intrinsic_covariance(problem, x)
    if cov is None:
        return None
    r = np.asarray(residuals, dtype=np.float64).reshape(-1)
    s = float(np.std(r) * np.sqrt(r.size / (r.size - 1.0)))
    sigma = 3.0 * s * np.sqrt(np.abs(np.diag(cov)))
    return {name: float(sigma[k]) for k, name in enumerate(names)}


# --------------------------------------------------------------------------------------------
# Levenberg-Marquardt with the Schur complement


@dataclass
class _Normal:
    cost: float
    residuals: np.ndarray  # (2M,)
    U: np.ndarray  # (nf, nf)
    V: np.ndarray  # (n_views, 6, 6)
    W: np.ndarray  # (n_views, nf, 6)
    g_a: np.ndarray  # (nf,)
    g_b: np.ndarray  # (n_views, 6)

    @property
    def W_flat(self) -> np.ndarray:
        """(nf, 6 n_views): the W blocks side by side, ``W_flat @ db.ravel() = sum_v W_v db_v``."""
        if not hasattr(self, "_W_flat"):
            nf, cols = self.W.shape[1], 6 * self.W.shape[0]
            self._W_flat = self.W.transpose(1, 0, 2).reshape(nf, cols)
        return self._W_flat


def _view_starts(problem: _Problem) -> np.ndarray:
    v = problem.view_of_point
    steps = np.diff(v)
    # sorted, so the distinct views are the changes plus one
    if len(v) == 0 or np.any(steps < 0) or np.count_nonzero(steps) + 1 != problem.n_views:
        raise ValueError("points must be grouped by view, every view holding at least one point")
    return np.flatnonzero(np.r_[True, np.diff(v) != 0])


def _normal_at(problem: _Problem, x: np.ndarray) -> _Normal:
    """The normal equations at ``x``: those the Schur solver ended on when ``x`` is its result
    (kept on the problem), else computed."""
    cached = getattr(problem, "final_normal", None)
    if cached is not None and np.array_equal(cached[0], x):
        return cached[1]
    starts = _view_starts(problem) if problem.optimise_poses else np.zeros(0, int)
    return _normal_equations(problem, x, starts)


def _normal_equations(problem: _Problem, x: np.ndarray, starts: np.ndarray) -> _Normal:
    _, _, Jr = _jacobian_rows(problem, x)  # (n + 1, 2, M): [J | r]
    nf = problem.n_free_intrinsics
    flat_res = Jr[-1].ravel()
    cost = 0.5 * float(flat_res @ flat_res)
    residuals = Jr[-1].T.ravel()  # (u_0, v_0, u_1, v_1, ...)
    # [J | r] [J | r]^T summed per view: J^T J and J^T r in one product
    n = len(Jr) - 1
    if not problem.optimise_poses:
        flat = Jr.reshape(n + 1, -1)
        G = flat @ flat.T
        return _Normal(
            cost,
            residuals,
            G[:nf, :nf],
            np.zeros((0, 6, 6)),
            np.zeros((0, nf, 6)),
            G[:nf, n],
            np.zeros((0, 6)),
        )
    blocks = _per_view_products(problem, Jr, starts)
    # contiguous blocks: the damped steps multiply them several times
    return _Normal(
        cost,
        residuals,
        blocks[:, :nf, :nf].sum(axis=0),
        np.ascontiguousarray(blocks[:, nf:n, nf:n]),
        np.ascontiguousarray(blocks[:, :nf, nf:n]),
        blocks[:, :nf, n].sum(axis=0),
        np.ascontiguousarray(blocks[:, nf:n, n]),
    )


def _per_view_products(problem: _Problem, Jr: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """(V, n + 1, n + 1) ``[J | r]^T [J | r]`` of each view's rows, from :func:`_jacobian_rows`."""
    n = len(Jr) - 1
    if problem.points_per_view:
        Jv = Jr.reshape(n + 1, 2, problem.n_views, -1).transpose(2, 0, 1, 3)
        Jv = Jv.reshape(problem.n_views, n + 1, -1)
        return Jv @ Jv.transpose(0, 2, 1)
    Jp = Jr.transpose(2, 0, 1)  # (M, n + 1, 2)
    return np.add.reduceat(Jp @ Jp.transpose(0, 2, 1), starts, axis=0)


@dataclass
class ViewBlocks:
    """Per-view pieces of the normal equations at a point of a bundle adjustment with poses.

    Attributes
    ----------
    U : (V, nf, nf) ndarray, ``J_a,v^T J_a,v`` (intrinsic rows of view v)
    W : (V, nf, 6) ndarray, ``J_a,v^T J_b,v`` (intrinsics x the view's pose)
    V : (V, 6, 6) ndarray, ``J_b,v^T J_b,v``
    sse : (V,) ndarray, the view's sum of squared residuals, px^2
    n_residuals : (V,) int ndarray, residual components of the view (2 per point)
    g_a : (V, nf) ndarray, ``J_a,v^T r_v``, the view's gradient over the intrinsics
    g_b : (V, 6) ndarray, ``J_b,v^T r_v``, over its pose (~0 at a converged fit)
    jacobian : (M, 2, nf + 6) ndarray, each point's rows: d(u, v) / d(free intrinsics, its
        view's rvec and tvec)
    residuals : (M, 2) ndarray, projected minus observed, px
    view_of_point : (M,) int ndarray
    """

    U: np.ndarray
    W: np.ndarray
    V: np.ndarray
    sse: np.ndarray
    n_residuals: np.ndarray
    g_a: np.ndarray
    g_b: np.ndarray
    jacobian: np.ndarray
    residuals: np.ndarray
    view_of_point: np.ndarray


def view_blocks(
    object_points: list[np.ndarray],
    image_points: list[np.ndarray],
    camera: MeiCamera,
    rvecs: np.ndarray,
    tvecs: np.ndarray,
    free: np.ndarray,
) -> ViewBlocks:
    """The per-view blocks of ``J^T J`` and the per-view residual sums at a fitted solution.

    Parameters
    ----------
    object_points, image_points : per view (N_i, 3) board points and (N_i, 2) pixels
    camera : intrinsics (the free ones are the columns of U and W)
    rvecs, tvecs : (V, 3) poses
    free : (11,) bool, see :func:`free_intrinsics_mask`

    Returns
    -------
    ViewBlocks
    """
    problem, x = _make_problem(object_points, image_points, camera, rvecs, tvecs, free)
    _, _, Jr = _jacobian_rows(problem, x)
    blocks = _per_view_products(problem, Jr, _view_starts(problem))
    nf, n = problem.n_free_intrinsics, len(Jr) - 1
    return ViewBlocks(
        U=blocks[:, :nf, :nf],
        W=blocks[:, :nf, nf:n],
        V=blocks[:, nf:n, nf:n],
        sse=blocks[:, n, n].copy(),
        n_residuals=2 * np.bincount(problem.view_of_point, minlength=problem.n_views),
        g_a=blocks[:, :nf, n].copy(),
        g_b=blocks[:, nf:n, n].copy(),
        jacobian=Jr[:n].transpose(2, 1, 0).copy(),
        residuals=Jr[n].T.copy(),
        view_of_point=problem.view_of_point,
    )


def _damped(A: np.ndarray, lam: float) -> np.ndarray:
    """(..., n, n) ``A`` with Marquardt's damping, ``lam * max(diag(A), 1e-12)``, on its diagonal."""
    n = A.shape[-1]
    out = A.reshape(A.shape[:-2] + (n * n,)).copy()
    diagonal = out[..., :: n + 1]  # a view
    diagonal += lam * np.maximum(diagonal, 1e-12)
    return out.reshape(A.shape)


def _damped_step(n: _Normal, lam: float) -> np.ndarray | None:
    nf = n.U.shape[0]
    Ud = _damped(n.U, lam)
    if n.V.shape[0] == 0:
        try:
            return np.linalg.solve(Ud, -n.g_a)
        except np.linalg.LinAlgError:
            return None
    Vd = _damped(n.V, lam)
    try:
        Vinv = np.linalg.inv(Vd)
    except np.linalg.LinAlgError:
        return None
    if nf:
        WVinv_flat = (n.W @ Vinv).transpose(1, 0, 2).reshape(nf, -1)  # (nf, 6 V)
        S = Ud - WVinv_flat @ n.W_flat.T
        rhs = WVinv_flat @ n.g_b.ravel() - n.g_a
        try:
            da = np.linalg.solve(S, rhs)
        except np.linalg.LinAlgError:
            return None
        db = -(Vinv @ (n.g_b + da @ n.W)[:, :, None])
    else:
        da = np.zeros(0)
        db = -(Vinv @ n.g_b[:, :, None])
    return np.concatenate([da, db.ravel()])


def schur_levenberg_marquardt(
    problem: _Problem,
    x0: np.ndarray,
    *,
    max_iterations: int = 200,
    ftol: float = 1e-12,
    xtol: float = 1e-12,
) -> OptimizeResult:
    """Levenberg-Marquardt (Marquardt's diagonal damping, Nielsen's update of the damping)
    with the pose blocks eliminated by the Schur complement.

    Stops when an accepted step lowers the cost by less than ``ftol`` relatively, or moves the
    parameters by less than ``xtol`` relatively, or after ``max_iterations`` accepted or
    rejected steps.

    Returns
    -------
    scipy.optimize.OptimizeResult with x, fun (residuals), cost, success, message, nfev, njev
    """
    starts = _view_starts(problem) if problem.optimise_poses else np.zeros(0, int)
    x = np.asarray(x0, dtype=np.float64).copy()
    normal = _normal_equations(problem, x, starts)
    lam, nu = 1e-3, 2.0
    nfev, njev = 1, 1
    success, message = False, f"reached {max_iterations} iterations"
    for _ in range(max_iterations):
        if normal.cost == 0.0:
            success, message = True, "zero residual"
            break
        step = _damped_step(normal, lam)
        if step is None or not np.all(np.isfinite(step)):
            lam *= nu
            nu *= 2.0
            continue
        x_new = x + step
        # most steps are accepted: linearise at the trial point at once (its cost comes with it)
        trial = _normal_equations(problem, x_new, starts)
        cost_new = trial.cost
        nfev += 1
        # predicted decrease of the linear model, for the gain ratio
        nf = normal.g_a.size
        grad_step = normal.g_a @ step[:nf] + normal.g_b.ravel() @ step[nf:]
        predicted = -grad_step - 0.5 * _jacobian_times(normal, step)
        rho = (normal.cost - cost_new) / predicted if predicted > 0 else -1.0
        if np.isfinite(cost_new) and rho > 0:
            small_f = normal.cost - cost_new <= ftol * normal.cost
            small_x = np.sqrt(step @ step) <= xtol * (np.sqrt(x @ x) + xtol)
            x = x_new
            normal = trial
            njev += 1
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            if small_f or small_x:
                success = True
                message = "cost reduction below ftol" if small_f else "step below xtol"
                break
        else:
            lam *= nu
            nu *= 2.0
            if lam > 1e16:
                success, message = True, "no further decrease possible (damping saturated)"
                break
    problem.final_normal = (x.copy(), normal)  # for the uncertainties and conditioning
    return OptimizeResult(
        x=x,
        fun=normal.residuals,
        cost=normal.cost,
        success=success,
        message=message,
        nfev=nfev,
        njev=njev,
    )


def _jacobian_times(n: _Normal, step: np.ndarray) -> float:
    """step^T (J^T J) step from the blocks."""
    nf = n.U.shape[0]
    da, db = step[:nf], step[nf:]
    value = da @ n.U @ da
    if db.size:
        Vdb = n.V @ db.reshape(-1, 6, 1)
        value += db @ Vdb.ravel()
        if nf:
            value += 2.0 * (da @ (n.W_flat @ db))
    return float(value)


def _inverse_if_well_conditioned(V: np.ndarray) -> np.ndarray | None:
    """Inverses of symmetric PSD (n_views, 6, 6) pose blocks, or None when one is singular:
    its smallest eigenvalue at most 1e-14 times its largest.

    For such matrices ``cond <= ||V||_inf ||V^-1||_inf``; when that bound is below 1e12 for every
    view (the usual case) no eigenvalues are needed; otherwise they decide, as ever.
    """
    try:
        Vinv = np.linalg.inv(V)
    except np.linalg.LinAlgError:
        Vinv = None
    if Vinv is not None:
        bound = np.abs(V).sum(axis=-1).max(axis=-1) * np.abs(Vinv).sum(axis=-1).max(axis=-1)
        if np.all(bound < 1e12):
            return Vinv
    eig = np.linalg.eigvalsh(V)
    if np.any(eig[:, 0] <= eig[:, -1] * 1e-14):
        return None
    return Vinv if Vinv is not None else np.linalg.inv(V)


def intrinsic_covariance(problem: _Problem, x: np.ndarray) -> np.ndarray | None:
    """(nf, nf) block of (J^T J)^-1 for the free intrinsics (Schur complement), or None when
    the normal matrix is singular (fewer residuals than unknowns, or rank deficiency)."""
    if 2 * len(problem.view_of_point) <= x.size:
        return None
    n = _normal_at(problem, x)
    if n.V.shape[0]:
        Vinv = _inverse_if_well_conditioned(n.V)
        if Vinv is None:
            return None
        nf = n.U.shape[0]
        WVinv_flat = (n.W @ Vinv).transpose(1, 0, 2).reshape(nf, -1)
        S = n.U - WVinv_flat @ n.W_flat.T
    else:
        S = n.U
    if S.shape[0] == 0:
        return S
    eig = np.linalg.eigvalsh(S)
    if eig[0] <= eig[-1] * 1e-15:
        return None
    return np.linalg.inv(S)
