"""methods.add_thesis_scores: the thesis's RCA, eps_d and f of a calibration result."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.__main__ import main
from calibration.corners_io import write_corners_json
from calibration.methods import Diagnostics, add_thesis_scores
from calibration.simulator import simulate_views


def _diagnostics(image_points, residuals, center=(100.0, 100.0)):
    n = len(image_points)
    return Diagnostics(
        names=[f"b{i}" for i in range(n)],
        residuals=residuals,
        image_points=image_points,
        center=center,
        per_board_rms=np.zeros(n),
        holdout_per_board_rms=None,
        board_centres=None,
    )


def test_scores_of_a_hand_made_result():
    # board A's corners average (130, 60), board B's (100, 150) (see test_fitness.py); the
    # residuals move A's mean to (136, 52) (RR 1.2, RA 1) and B's to (60, 100) (RR 0.8, RA 1.5)
    observed = [np.array([[120.0, 50.0], [140.0, 70.0]]), np.array([[90.0, 150.0], [110.0, 150.0]])]
    residuals = [np.array([[6.0, -8.0], [6.0, -8.0]]), np.array([[-40.0, -50.0], [-40.0, -50.0]])]
    result = add_thesis_scores({"method": "x", "seconds": 2.0}, _diagnostics(observed, residuals))
    scores = result["thesis_scores"]
    assert scores["rr"] == pytest.approx(1.0) and scores["ra"] == pytest.approx(1.25)
    assert scores["rca"] == pytest.approx(1.125) and scores["rca_score"] == pytest.approx(0.125)
    assert scores["rca_mean_abs_deviation"] == pytest.approx((0.1 + 0.15) / 2)
    assert scores["eps_d_px"] == pytest.approx((10.0 + np.hypot(40.0, 50.0)) / 2)
    assert scores["f"] == pytest.approx(np.sqrt(0.125**2 + scores["eps_d_px"] ** 2 + 2.0**2))


def test_scores_need_per_corner_data():
    with pytest.raises(ValueError, match="no per-corner residuals"):
        add_thesis_scores({"method": "x", "seconds": 1.0}, _diagnostics([np.zeros((1, 2))], None))


@pytest.mark.parametrize("method", ["dsc", "scaramuzza"])
def test_cli_thesis_scores_of_every_kind_of_method(method, tmp_path):
    sim = simulate_views(6, noise_px=0.2, seed=11)
    corners_file = write_corners_json(sim.corners, tmp_path / "sim.json")
    out = tmp_path / f"{method}.json"
    args = ["--corners", str(corners_file), "--method", method, "--holdout-folds", "0"]
    assert main([*args, "--thesis-scores", "--out", str(out)]) == 0
    scores = json.loads(out.read_text())["thesis_scores"]
    # scored on all corners (dsc: poses refitted), so eps_d is the corner error, not dsc's ~0
    assert 0.1 < scores["eps_d_px"] < 1.0 and scores["rca_score"] < 0.01
