"""The calibration figures of the dissertation (Fig. 36-41), drawn on Matplotlib Figure objects.

- ``error_scatter.png``: reprojection errors (dx, dy) of every corner, one colour per board;
- ``error_vs_radius.png``: error magnitude against the corner's distance from the principal point
  (where in the donut the model fits worst);
- ``polar_r_theta.png``: board centres around the camera, azimuth theta and polar angle phi of
  :func:`calibration.spherical.rect2sphere`, coloured by each board's error;
- ``per_board_errors.png``: per-board RMS, the method's own residual beside the held-out one;
- ``projection_uncertainty.png`` (``mei``): the 3-sigma projection uncertainty across the image
  (:mod:`calibration.uncertainty`), the observed corners' radii drawn as circles.

The residuals plotted are the ones given by the caller; the CLI passes the all-corner residuals
(intrinsics fixed, poses refitted on every corner) so that dsc's ~0 residual is not what is shown.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from preprocessing.figures import save_figure


def _save(fig, path: Path) -> Path:
    return save_figure(fig, path, dpi=110, bbox_inches="tight")


def plot_error_scatter(
    residuals: list[np.ndarray], names: list[str], path: Path, title: str
) -> Path:
    """Scatter of (dx, dy) per corner, one colour per board."""
    fig = Figure(figsize=(5.5, 5))
    ax = fig.subplots()
    colours = matplotlib.colormaps["tab20"](np.linspace(0, 1, max(len(residuals), 1)))
    for res, name, colour in zip(residuals, names, colours, strict=True):
        ax.scatter(res[:, 0], res[:, 1], s=6, color=colour, label=name)
    ax.axhline(0, color="grey", lw=0.5)
    ax.axvline(0, color="grey", lw=0.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("dx (pixels)")
    ax.set_ylabel("dy (pixels)")
    ax.set_title(title)
    if len(names) <= 20:
        ax.legend(fontsize=6, markerscale=2, ncol=2)
    return _save(fig, path)


def plot_error_vs_radius(
    residuals: list[np.ndarray],
    image_points: list[np.ndarray],
    center: tuple[float, float],
    path: Path,
    title: str,
) -> Path:
    """Error magnitude of each corner against its radius around the principal point."""
    pts = np.concatenate(image_points)
    err = np.hypot(*np.concatenate(residuals).T)
    radius = np.hypot(pts[:, 0] - center[0], pts[:, 1] - center[1])
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
    ax.scatter(radius, err, s=5, alpha=0.6)
    ax.set_xlabel("radius from the principal point (pixels)")
    ax.set_ylabel("reprojection error (pixels)")
    ax.set_title(title)
    return _save(fig, path)


def plot_polar_board_centres(
    board_centres: np.ndarray, per_board_rms: np.ndarray, path: Path, title: str
) -> Path:
    """Board centres (camera frame) in polar axes: azimuth theta, radius = polar angle phi (deg)."""
    from calibration.spherical import rect2sphere

    _, theta, phi = rect2sphere(np.asarray(board_centres, dtype=np.float64))
    fig = Figure(figsize=(5.5, 5))
    ax = fig.add_subplot(projection="polar")
    points = ax.scatter(theta, np.degrees(phi), c=per_board_rms, cmap="viridis", s=30)
    fig.colorbar(points, ax=ax, label="board RMS (pixels)", shrink=0.8)
    ax.set_title(f"{title}\nazimuth theta; radius: polar angle phi from the mirror axis (deg)")
    return _save(fig, path)


def plot_per_board(
    names: list[str],
    fitted_rms: np.ndarray,
    holdout_rms: np.ndarray | None,
    path: Path,
    title: str,
    fitted_label: str = "fitted points",
) -> Path:
    """Bar chart of per-board RMS: the method's own residual and, beside it, the held-out one."""
    x = np.arange(len(names))
    fig = Figure(figsize=(max(6, 0.3 * len(names)), 4))
    ax = fig.subplots()
    width = 0.4 if holdout_rms is not None else 0.8
    ax.bar(x - (width / 2 if holdout_rms is not None else 0), fitted_rms, width, label=fitted_label)
    if holdout_rms is not None:
        ax.bar(x + width / 2, holdout_rms, width, label="held out (all corners)")
    ax.set_xticks(x, names, rotation=90, fontsize=7)
    ax.set_ylabel("RMS (pixels)")
    ax.set_title(title)
    ax.legend()
    return _save(fig, path)


def plot_projection_uncertainty(projection, path: Path, title: str) -> Path:
    """Map of the 3-sigma projection uncertainty (px) with the observed region's circles.

    ``projection`` is a :class:`calibration.uncertainty.ProjectionUncertainty`. The colour scale
    stops at twice the worst value inside the observed region, where the calibration is
    meant to be used; outside it the model extrapolates and the values grow.
    """
    fig = Figure(figsize=(7, 5.5))
    ax = fig.subplots()
    u, v = projection.u, projection.v
    step_u = u[1] - u[0] if len(u) > 1 else 1.0
    step_v = v[1] - v[0] if len(v) > 1 else 1.0
    extent = (u[0] - step_u / 2, u[-1] + step_u / 2, v[-1] + step_v / 2, v[0] - step_v / 2)
    vmax = 2.0 * projection.observed_worst
    if not np.isfinite(vmax):
        vmax = projection.worst
    image = ax.imshow(projection.radius_3sigma, extent=extent, cmap="magma", vmin=0, vmax=vmax)
    fig.colorbar(image, ax=ax, label="3-sigma projection uncertainty (pixels)", extend="max")
    centre = projection.centre_pixel
    angles = np.linspace(0, 2 * np.pi, 200)
    for k, radius in enumerate((projection.r_inner, projection.r_outer)):
        ax.plot(
            centre[0] + radius * np.cos(angles),
            centre[1] + radius * np.sin(angles),
            "--",
            color="cyan",
            lw=1,
            label="observed corners' radii" if k == 0 else None,
        )
    ax.plot(*centre, "+", color="cyan", ms=10)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("u (pixels)")
    ax.set_ylabel("v (pixels)")
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(
        f"{title}\ncentre {projection.centre:.2f} px, edge {projection.edge:.2f} px, "
        f"worst observed {projection.observed_worst:.2f} px"
    )
    return _save(fig, path)


def plot_calibration(
    out_dir: str | Path,
    *,
    method: str,
    names: list[str],
    residuals: list[np.ndarray] | None,
    image_points: list[np.ndarray] | None,
    center: tuple[float, float],
    per_board_rms: np.ndarray,
    holdout_per_board_rms: np.ndarray | None,
    board_centres: np.ndarray | None,
    projection_uncertainty=None,
    fitted_label: str = "fitted points",
) -> list[Path]:
    """Draw every figure whose data is available; return the files written.

    Parameters
    ----------
    names : one per board
    residuals, image_points : per board (N_i, 2) errors and pixels (None: skip the corner plots)
    center : principal point (pixels)
    per_board_rms : (V,) the method's RMS per board; holdout_per_board_rms : (V,) or None
    board_centres : (V, 3) board centres in the camera frame, or None
    projection_uncertainty : a :class:`calibration.uncertainty.ProjectionUncertainty`, or None
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if residuals is not None and image_points is not None:
        written.append(
            plot_error_scatter(
                residuals, names, out / "error_scatter.png", f"{method}: corner errors"
            )
        )
        written.append(
            plot_error_vs_radius(
                residuals,
                image_points,
                center,
                out / "error_vs_radius.png",
                f"{method}: error vs radius",
            )
        )
    if board_centres is not None:
        written.append(
            plot_polar_board_centres(
                board_centres, per_board_rms, out / "polar_r_theta.png", f"{method}: board centres"
            )
        )
    written.append(
        plot_per_board(
            names,
            per_board_rms,
            holdout_per_board_rms,
            out / "per_board_errors.png",
            f"{method}: per-board RMS",
            fitted_label,
        )
    )
    if projection_uncertainty is not None:
        written.append(
            plot_projection_uncertainty(
                projection_uncertainty,
                out / "projection_uncertainty.png",
                f"{method}: projection uncertainty",
            )
        )
    return written
