"""Benchmark of the Scaramuzza baseline (not collected by pytest).

Run: ``python tests/bench/bench_scaramuzza.py [path/to/omni_calib_data.xml]``

Prints ratios measured in this run:
1. projection root finding: grid-bracketed Newton (used) vs companion-matrix eigenvalues
   (OCamCalib's ``roots``-style world2cam), same points;
2. refinement: Levenberg-Marquardt with the block finite-difference Jacobian (used) vs scipy's
   'trf' with ``jac_sparsity``, same start (the linear estimate), same residuals;
3. the whole Scaramuzza fit vs cv2.omnidir's Mei fit on the same corners, timed in this run when
   ``cv2.omnidir`` is importable (the contrib build: see ``bench_calibration.py``), otherwise
   said so and no ratio (another model, so only an order of magnitude).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from bench_calibration import omnidir_calibrate  # noqa: E402

from calibration import scaramuzza as sc  # noqa: E402
from calibration.corners_io import read_corners  # noqa: E402


def _best_of(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    xml = (
        Path(sys.argv[1])
        if len(sys.argv) > 1
        else REPO.parent / "shared" / "data" / "omnicalib" / "omni_calib_data.xml"
    )
    corners = read_corners(xml)
    boards, pixels = sc._check_corners(corners)
    fit = sc.calibrate_scaramuzza(corners, holdout_folds=0)
    params = sc.as_params(fit)

    # 1. root finding
    rng = np.random.default_rng(0)
    rays = sc.unproject(rng.uniform([0, 0], corners.image_size, size=(810, 2)), params)
    slopes = rays[:, 2] / np.hypot(rays[:, 0], rays[:, 1])
    t_newton = _best_of(lambda: sc._smallest_positive_root(slopes, params.poly), 50)
    t_eig = _best_of(lambda: sc._companion_root(slopes, params.poly), 50)
    agree = np.nanmax(
        np.abs(
            sc._smallest_positive_root(slopes, params.poly)
            - sc._companion_root(slopes, params.poly)
        )
    )
    print(
        f"1. roots of 810 points: bracketed Newton {t_newton * 1e3:.3f} ms, companion eig {t_eig * 1e3:.3f} ms, eig / Newton = {t_eig / t_newton:.2f}x (max |difference| {agree:.1e} px)"
    )

    # 2. refinement
    linear = sc.linear_estimate(corners)
    rho_scale = 0.5 * max(corners.image_size)
    start = time.perf_counter()
    _, _, ours, _ = sc._refine(
        boards, pixels, linear["params"], linear["rotations"], linear["translations"], rho_scale
    )
    t_ours = time.perf_counter() - start
    layout = sc._Packing(len(linear["params"].poly) - 1, len(boards), rho_scale)
    x0 = layout.pack(linear["params"], linear["rotations"], linear["translations"])
    flat = np.vstack(pixels)
    sparsity = lil_matrix((flat.size, x0.size), dtype=int)
    row = 0
    for j, p in enumerate(pixels):
        sparsity[row : row + p.size, : layout.n_intrinsics] = 1
        sparsity[
            row : row + p.size, layout.n_intrinsics + 6 * j : layout.n_intrinsics + 6 * j + 6
        ] = 1
        row += p.size

    def residuals(x):
        return sc._residuals_all(
            layout.unpack_intrinsics(x), boards, flat, x[layout.n_intrinsics :].reshape(-1, 6)
        )

    start = time.perf_counter()
    trf = least_squares(
        residuals,
        x0,
        jac_sparsity=sparsity,
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        max_nfev=300,
    )
    t_trf = time.perf_counter() - start

    def rms(result):
        return sc._rms(result.fun.reshape(-1, 2))

    print(
        f"2. refinement from the linear estimate ({linear['rms']:.3f} px): LM + block Jacobian {t_ours * 1e3:.0f} ms, {ours.nfev} evaluations, {rms(ours):.4f} px; trf + jac_sparsity {t_trf * 1e3:.0f} ms, {trf.nfev} evaluations, {rms(trf):.4f} px; trf / LM time = {t_trf / t_ours:.2f}x"
    )

    # 3. whole fit
    t_fit = _best_of(lambda: sc.calibrate_scaramuzza(corners, holdout_folds=0), 3)
    reference = omnidir_calibrate(corners)
    if reference is None:
        comparison = "cv2.omnidir not importable (no contrib build here): no reference, no ratio"
    else:
        t_reference = _best_of(reference, 3)
        comparison = (
            f"cv2.omnidir Mei fit {t_reference * 1e3:.0f} ms in this run "
            f"(ratio {t_fit / t_reference:.2f}x; a different model)"
        )
    print(
        f"3. Scaramuzza fit (linear + centre search + refinement), {corners.n_views} views: "
        f"{t_fit * 1e3:.0f} ms, rms {fit['rms']:.3f} px; {comparison}"
    )


if __name__ == "__main__":
    main()
