"""The thesis's BL3 (generic model, Fourier-series distortion terms): projection, recovery of a
known camera, held-out error, the command line."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calibration.__main__ import main
from calibration.corner_set import CornerSet
from calibration.corners_io import write_corners_json
from calibration.generic import (
    GENERIC_NAMES,
    GenericCamera,
    calibrate_generic,
    fit_generic_poses,
    project_generic,
)
from calibration.mei import project_points, rodrigues
from calibration.methods import calibrate
from calibration.simulator import IR_CAMERA, simulate_views

NOISE_PX = 0.2
#: RMS of 2-D Gaussian noise of NOISE_PX per axis.
NOISE_RMS = np.sqrt(2.0) * NOISE_PX


def _truth() -> GenericCamera:
    v = dict.fromkeys(GENERIC_NAMES, 0.0)
    v.update(fx=101.0, fy=102.0, cx=333.0, cy=279.0, k2=0.05, k3=0.01)
    v.update(r1_c1=0.01, r1_s1=-0.02, t1_c2=0.01, r3_s2=0.004)
    return GenericCamera(np.array([v[n] for n in GENERIC_NAMES]))


@pytest.fixture(scope="module")
def generic_sim():
    """Boards of the simulator re-imaged through a known generic camera, 0.2 px noise."""
    sim = simulate_views(10, noise_px=NOISE_PX, seed=5)
    rng = np.random.default_rng(1)
    truth = _truth()
    image_points = []
    for obj, rvec, tvec in zip(sim.corners.object_points, sim.rvecs, sim.tvecs, strict=True):
        pixels = project_generic(truth, obj @ rodrigues(rvec).T + tvec)
        image_points.append(pixels + rng.normal(scale=NOISE_PX, size=pixels.shape))
    corners = CornerSet(
        sim.corners.object_points, image_points, sim.corners.image_size, list(sim.corners.names)
    )
    return corners, truth, sim


def test_projection_of_the_radial_model():
    cam = GenericCamera([100.0, 120.0, 320.0, 240.0] + [0.0] * 27)
    # theta = 45 deg along +x and 90 deg along +y: r(theta) = theta without distortion
    pixels = project_generic(cam, [[1.0, 0.0, 1.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(pixels, [[320 + 100 * np.pi / 4, 240], [320, 240 + 120 * np.pi / 2]])
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        project_generic(cam, [[1.0, 2.0]])
    with pytest.raises(ValueError, match="31 intrinsics"):
        GenericCamera([1.0, 2.0])


def test_generic_recovers_a_known_generic_camera(generic_sim):
    corners, truth, sim = generic_sim
    fit = calibrate_generic(corners)
    assert fit.converged and fit.views_deactivated == []
    assert fit.rms == pytest.approx(NOISE_RMS, rel=0.15)
    # the image of every board point from the fitted poses against the truth's noise-free
    # image (the camera frame itself is only fixed up to a small tilt): a fit of 91 unknowns to
    # 1080 residuals leaves ~sqrt(91 / 1080) = 0.29 x the noise; 0.45 x allows for the draw
    truth_pixels = np.concatenate(
        [
            project_generic(truth, o @ rodrigues(r).T + t)
            for o, r, t in zip(corners.object_points, sim.rvecs, sim.tvecs, strict=True)
        ]
    )
    fitted = np.concatenate(
        [p + r for p, r in zip(corners.image_points, fit.residuals, strict=True)]
    )
    assert np.sqrt(np.mean(np.sum((fitted - truth_pixels) ** 2, axis=1))) < 0.45 * NOISE_RMS
    # the principal point is weakly determined: a small tilt of the camera frame trades against
    # it and the first-harmonic terms (measured 6.3 px off while the image is 0.09 px off)
    assert np.hypot(*(np.array(fit.camera.center) - truth.center)) < 10.0
    assert (fit.camera.vector[0] + fit.camera.vector[1]) / 2 == pytest.approx(101.5, rel=0.01)


def test_generic_recovers_the_simulators_mei_camera(generic_sim):
    _, _, sim = generic_sim
    result, diagnostics = calibrate(sim.corners, "generic", holdout_folds=4)
    # a Mei camera is not in the generic family, yet fits to the noise floor; held out, its 31
    # intrinsics fitted on 7-8 boards overfit (measured 0.40 px, Mei's own model 0.27 px)
    assert result["rms"] < 1.1 * NOISE_RMS
    assert result["holdout_rms"] < 2.0 * NOISE_RMS
    assert result["K"] is None and set(result["generic"]) == set(GENERIC_NAMES)
    # the true camera's image of the board points, and the fitted one from its own poses
    true_pixels = np.concatenate(
        [
            project_points(IR_CAMERA, o @ rodrigues(r).T + t)[0]
            for o, r, t in zip(sim.corners.object_points, sim.rvecs, sim.tvecs, strict=True)
        ]
    )
    fitted = np.concatenate(
        [p + r for p, r in zip(diagnostics.image_points, diagnostics.residuals, strict=True)]
    )
    assert np.sqrt(np.mean(np.sum((fitted - true_pixels) ** 2, axis=1))) < 0.5 * NOISE_RMS
    # the principal point within 3 px of the truth (334, 278)
    assert np.hypot(*(np.array(diagnostics.center) - IR_CAMERA.K[:2, 2])) < 3.0


def test_fit_generic_poses_refits_a_held_out_board(generic_sim):
    corners, truth, _ = generic_sim
    _, _, residuals = fit_generic_poses(corners.object_points[:3], corners.image_points[:3], truth)
    rms = np.sqrt(np.mean(np.concatenate(residuals) ** 2) * 2)
    assert rms == pytest.approx(NOISE_RMS, rel=0.25)


def test_cli_generic_with_thesis_scores(generic_sim, tmp_path, capsys):
    _, _, sim = generic_sim
    corners_file = write_corners_json(sim.corners, tmp_path / "sim.json")
    out = tmp_path / "generic.json"
    code = main(
        [
            "--corners",
            str(corners_file),
            "--method",
            "generic",
            "--holdout-folds",
            "0",
            "--thesis-scores",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["method"] == "generic" and data["xi"] is None and data["holdout_rms"] is None
    scores = data["thesis_scores"]
    assert abs(scores["rca"] - 1.0) < 0.01 and scores["rca_score"] < 0.01
    assert scores["eps_d_px"] < data["rms"]  # a mean distance is below the RMS
    assert scores["f"] == pytest.approx(
        np.sqrt(scores["rca_score"] ** 2 + scores["eps_d_px"] ** 2 + scores["t_s"] ** 2)
    )
    assert "thesis: RCA" in capsys.readouterr().out


@pytest.mark.shared
@pytest.mark.slow
def test_generic_on_the_shared_corners(shared):
    from calibration.corners_io import read_corners

    corners = read_corners(shared / "data/omnicalib/omni_calib_data.xml")
    result, _ = calibrate(corners, "generic")
    # measured (docs/thesis.md): rms 0.7646 px, holdout_rms 0.8005 px, all 15 views
    assert result["views_used"] == 15
    assert result["rms"] == pytest.approx(0.7646, abs=0.01)
    assert result["holdout_rms"] == pytest.approx(0.8005, abs=0.02)
