"""The calibration result file (``calib.json``) of ``../shared/GUIDE.md``, written atomically.

Keys (every method): ``method``, ``rms`` (on the points fitted), ``holdout_rms`` (intrinsics fitted
without a view, its pose refitted on all its corners), ``K`` (3x3), ``xi``, ``D``, ``image_size``
[w, h], ``views_used`` (count), ``view_names``, ``views_deactivated`` [{"name", "reason"}],
``seconds``, ``underdetermined`` (unknowns exceed residuals), ``uncertainties_3sigma``,
``per_view_rms``, ``unwrap`` {"center": [cx, cy], "r_inner", "r_outer"} (radial extent of the
observed corners around the principal point, pixels; what ``preprocessing.omni`` reads).
Mei-model methods add ``refit_rms``, ``refit_per_view_rms``, ``holdout_per_view_rms``,
``holdout_folds``, ``distortion_terms``, ``rvecs``, ``tvecs``, ``n_residuals``, ``n_unknowns``,
``converged``, ``message`` and ``notes``; ``mei`` adds ``uncertainty``, ``outliers`` and, with
``--cross-check``, ``cross_check`` (:mod:`calibration.methods`). NaN is written as null (strict
JSON).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from calibration.corner_set import CornerSet
from calibration.holdout import HoldoutResult
from calibration.mei_calibration import MeiFit
from preprocessing.atomic_io import write_json_atomic

#: Keys every calib.json must have (the shared contract).
REQUIRED_KEYS = (
    "method",
    "rms",
    "holdout_rms",
    "K",
    "xi",
    "D",
    "image_size",
    "views_used",
    "seconds",
    "underdetermined",
)

UNDERDETERMINED_NOTE = (
    "under-determined fit: more unknowns than residuals, so its residual (rms) is ~0 whatever the "
    "intrinsics and is NOT an accuracy figure; compare methods on holdout_rms"
)


def unwrap_block(center: tuple[float, float], corners: CornerSet) -> dict:
    """Radial extent of the observed corners around ``center`` (pixels)."""
    pts = np.concatenate(
        [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in corners.image_points]
    )
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    r = np.hypot(pts[:, 0] - center[0], pts[:, 1] - center[1])
    return {
        "center": [float(center[0]), float(center[1])],
        "r_inner": float(r.min()),
        "r_outer": float(r.max()),
    }


def mei_result(
    method: str,
    fit: MeiFit,
    corners: CornerSet,
    *,
    holdout: HoldoutResult | None,
    refit: tuple[float, np.ndarray] | None,
    seconds: float,
    distortion_terms: int,
    notes: list[str] | None = None,
) -> dict:
    """The calib.json dictionary of a Mei-model method (mei, dsc, dsc4).

    Parameters
    ----------
    fit : the fit on all views
    corners : the views given to the method (all corners; used for names and the unwrap block)
    holdout : k-fold result over the views the fit used (None when it could not be run, with
        the reason in ``notes``)
    refit : (rms, per-view rms of the used views) with poses refitted on all corners
    seconds : wall-clock time of the fit on all views
    """
    K = fit.camera.K
    notes = list(notes or [])
    if fit.underdetermined:
        notes.insert(0, UNDERDETERMINED_NOTE)
    used_names = [corners.names[i] for i in fit.views_used]
    result = {
        "method": method,
        "rms": fit.rms,
        "holdout_rms": None if holdout is None else holdout.rms,
        "refit_rms": None if refit is None else refit[0],
        "K": K.tolist(),
        "xi": fit.camera.xi,
        "D": fit.camera.D.tolist(),
        "distortion_terms": distortion_terms,
        "image_size": [int(corners.image_size[0]), int(corners.image_size[1])],
        "views_used": len(fit.views_used),
        "view_names": used_names,
        "views_deactivated": [
            {"name": d["name"], "reason": d["reason"]}
            for d in corners.dropped + fit.views_deactivated
        ],
        "seconds": seconds,
        "underdetermined": fit.underdetermined,
        "n_residuals": fit.n_residuals,
        "n_unknowns": fit.n_unknowns,
        "converged": fit.converged,
        "message": fit.message,
        "uncertainties_3sigma": fit.uncertainties_3sigma,
        "per_view_rms": fit.per_view_rms.tolist(),
        "refit_per_view_rms": None if refit is None else np.asarray(refit[1]).tolist(),
        "holdout_per_view_rms": None if holdout is None else holdout.per_view_rms.tolist(),
        "holdout_folds": None
        if holdout is None
        else [[used_names[i] for i in fold] for fold in holdout.folds],
        "holdout_failures": None if holdout is None else holdout.failures,
        "all_view_names": list(corners.names),
        "rvecs": fit.rvecs.tolist(),
        "tvecs": fit.tvecs.tolist(),
        "unwrap": unwrap_block((K[0, 2], K[1, 2]), corners),
        "notes": notes,
    }
    return result


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_ | bool):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(float(value)) else float(value)
    return value


def write_calibration_json(
    result: dict, path: str | Path, corners: CornerSet | None = None
) -> Path:
    """Write a calib.json atomically (temporary file in the same folder, then ``os.replace``).

    Parameters
    ----------
    result : the dictionary of a method (must hold :data:`REQUIRED_KEYS`)
    path : destination
    corners : when ``result`` has no ``unwrap`` block, it is computed from these corners around
        ``K``'s principal point (or ``scaramuzza.center``)

    Raises
    ------
    ValueError
        a required key is missing, or no unwrap block can be made.
    """
    missing = [k for k in REQUIRED_KEYS if k not in result]
    if missing:
        raise ValueError(f"calibration result lacks the key(s) {missing} required in calib.json")
    result = dict(result)
    if "unwrap" not in result:
        if corners is None:
            raise ValueError("result has no 'unwrap' block; pass the corners to compute it")
        if result.get("K") is not None:
            center = (result["K"][0][2], result["K"][1][2])
        elif result.get("scaramuzza", {}).get("center") is not None:
            center = tuple(result["scaramuzza"]["center"])
        else:
            raise ValueError(
                "result has neither K nor scaramuzza.center to centre the unwrap block"
            )
        result["unwrap"] = unwrap_block(center, corners)
    return write_json_atomic(path, _jsonable(result), indent=2, allow_nan=False)
