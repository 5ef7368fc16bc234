"""Omnidirectional camera calibration: the Mei unified model, the thesis's Direct Spherical
Calibration (DSC), the well-posed four-corner DSC (dsc4) and the Scaramuzza / Mei / generic
(Kannala-Brandt) full-grid baselines, with held-out accuracy. NumPy/SciPy only (no TensorFlow)."""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "MeiCamera": "mei",
        "project_points": "mei",
        "unproject_points": "mei",
        "CornerSet": "corner_set",
        "read_corners": "corners_io",
        "validate_corners": "corners_io",
        "write_corners_json": "corners_io",
        "detect_chessboards": "detection",
        "load_clicks": "detection",
        "board_points": "detection",
        "calibrate": "methods",
        "calibrate_mei": "mei_calibration",
        "calibrate_dsc": "dsc",
        "calibrate_dsc4": "dsc",
        "calibrate_scaramuzza": "scaramuzza",
        "holdout_rms": "holdout",
        "bundle_adjust": "bundle_adjustment",
        "fit_poses": "bundle_adjustment",
        "fit_uncertainty": "uncertainty",
        "split_half_cross_check": "cross_check",
        "flag_outliers": "outliers",
        "reject_corner_outliers": "outliers",
        "rca": "fitness",
        "eps_d": "fitness",
        "fitness_f": "fitness",
        "weighted_fitness": "fitness",
        "mean_relative_distance_error": "fitness",
        "calibrate_generic": "generic",
        "rect2sphere": "spherical",
        "sphere2rect": "spherical",
        "write_calibration_json": "result",
        "simulate_views": "simulator",
        "plot_calibration": "plots",
    },
)
