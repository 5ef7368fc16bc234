"""python -m calibration: every input kind, every method, the summary, the errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from calibration.__main__ import main
from calibration.corner_set import CornerSet
from calibration.corners_io import write_corners_json
from calibration.dsc import outer_corners
from calibration.methods import board_centres_in_camera
from calibration.simulator import IR_CAMERA, render_view, simulate_views


@pytest.fixture(scope="module")
def sim():
    return simulate_views(8, noise_px=0.2, seed=11)


@pytest.fixture(scope="module")
def sim_file(sim, tmp_path_factory):
    return write_corners_json(sim.corners, tmp_path_factory.mktemp("corners") / "sim.json")


@pytest.mark.shared
def test_mei_on_real_corners_with_plots(shared, tmp_path, capsys):
    out = tmp_path / "calib.json"
    code = main(
        [
            "--corners",
            str(shared / "data/omnicalib/omni_calib_data.xml"),
            "--method",
            "mei",
            "--out",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert data["rms"] == pytest.approx(0.8143, rel=0.02) and data["views_used"] == 15
    assert data["holdout_rms"] > data["rms"] * 0.9 and data["underdetermined"] is False
    # 5 folds of 3 views left out: a little above the fit (measured 0.8342 px vs 0.8143 px), and
    # the RMS over every view's held-out error (54 corners each), each view held out once
    assert data["rms"] < data["holdout_rms"] < 1.1 * data["rms"]
    assert data["holdout_rms"] == pytest.approx(0.8342, rel=0.02)
    held_out = data["holdout_per_view_rms"]
    assert len(held_out) == 15 and not data["holdout_failures"]
    assert data["holdout_rms"] == pytest.approx(np.sqrt(np.mean(np.square(held_out))), rel=1e-9)
    assert sorted(sum(data["holdout_folds"], [])) == sorted(data["view_names"])
    printed = capsys.readouterr().out
    assert "rms (fitted points)" in printed and "holdout_rms (all corners)" in printed
    assert "UNDERDETERMINED" not in printed
    assert len(list((tmp_path / "plots").glob("*.png"))) == 5  # + projection_uncertainty.png
    assert data["uncertainty"]["derived"]["cx"]["3sigma"] > 0 and "cross_check" not in data
    assert "projection 3-sigma: centre" in printed


def test_dsc_is_flagged_and_holdout_printed_beside_it(sim_file, tmp_path, capsys):
    out = tmp_path / "dsc.json"
    assert (
        main(
            [
                "--corners",
                str(sim_file),
                "--method",
                "dsc",
                "--out",
                str(out),
                "--holdout-folds",
                "4",
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["underdetermined"] is True and data["rms"] < 1e-6
    assert data["holdout_rms"] > 100 * data["rms"]
    printed = capsys.readouterr().out
    assert "UNDERDETERMINED" in printed and "NOT accuracy" in printed
    assert printed.index("rms (fitted points)") < printed.index("holdout_rms")


def test_dsc4_with_board_positions_gives_the_board_distance_error(sim, sim_file, tmp_path):
    truth = board_centres_in_camera(sim.corners.object_points, sim.rvecs, sim.tvecs)
    positions = tmp_path / "positions.json"
    positions.write_text(
        json.dumps({n: p.tolist() for n, p in zip(sim.corners.names, truth, strict=True)})
    )
    out = tmp_path / "dsc4.json"
    code = main(
        [
            "--corners",
            str(sim_file),
            "--method",
            "dsc4",
            "--distortion-terms",
            "5",
            "--out",
            str(out),
            "--board-positions",
            str(positions),
            "--holdout-folds",
            "4",
        ]
    )
    assert code == 0
    data = json.loads(out.read_text())
    assert len(data["D"]) == 5 and data["board_distance_error"] < 0.05
    assert data["weighted_fitness"] > 0
    assert data["board_distance_error_method_poses"] < 0.05
    assert set(data["board_distance_views"]) <= set(sim.corners.names)
    # the kit's scores no longer carry the thesis's names (eq. 12-13 are thesis_scores)
    assert "rca" not in data and "pareto_fitness" not in data


def test_clicks_input(sim, tmp_path):
    views = []
    for name, obj, img in zip(
        sim.corners.names, sim.corners.object_points, sim.corners.image_points, strict=True
    ):
        found = outer_corners(obj, img)
        if found is not None:
            views.append({"image": name, "corners": found[1].tolist()})
    clicks = tmp_path / "clicks.json"
    clicks.write_text(
        json.dumps(
            {"board_size": [6, 9], "square_size": 0.1, "image_size": [640, 512], "views": views}
        )
    )
    out = tmp_path / "clicked.json"
    assert (
        main(
            ["--clicks", str(clicks), "--method", "dsc4", "--out", str(out), "--holdout-folds", "3"]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["views_used"] == len(views) and data["rms"] < 1.0


def _calibrate_images(folder, square: float, out) -> dict:
    argv = ["--images", str(folder), "--board", "6x9", "--square", str(square), "--method", "mei"]
    assert main([*argv, "--out", str(out), "--holdout-folds", "0"]) == 0
    return json.loads(out.read_text())


@pytest.mark.slow
def test_images_input_detects_and_calibrates(tmp_path, capsys):
    scenes = simulate_views(5, noise_px=0.0, support_bars=(), seed=3, distance_range=(0.7, 1.0))
    for i, (rv, tv) in enumerate(zip(scenes.rvecs, scenes.tvecs, strict=True)):
        cv2.imwrite(
            str(tmp_path / f"{i}.png"),
            render_view(rv, tv, support_bars=(), blur_px=0.8, noise_level=2.0, seed=i),
        )
    data = _calibrate_images(tmp_path, 0.1, tmp_path / "img.json")
    assert data["views_used"] == 5 and data["rms"] < 0.5
    K = np.array(data["K"])
    assert abs(K[0, 2] - IR_CAMERA.K[0, 2]) < 2.0 and abs(K[1, 2] - IR_CAMERA.K[1, 2]) < 2.0


@pytest.mark.slow
@pytest.mark.shared
def test_raw_catadioptric_images_detect_and_calibrate(shared, tmp_path):
    images = shared / "data" / "omnicalib" / "catadioptric_images"
    data = _calibrate_images(images, 0.2, tmp_path / "raw.json")
    assert data["views_used"] >= 10 and data["rms"] < 1.0
    K = np.array(data["K"])
    # the same camera as the OpenCV corner file (cv2.omnidir: cx 630.66, cy 431.52)
    assert K[0, 2] == pytest.approx(630.66, abs=5.0) and K[1, 2] == pytest.approx(431.52, abs=5.0)


def test_scaramuzza_branch(sim_file, tmp_path):
    out = tmp_path / "scara.json"
    assert (
        main(
            [
                "--corners",
                str(sim_file),
                "--method",
                "scaramuzza",
                "--out",
                str(out),
                "--holdout-folds",
                "0",
            ]
        )
        == 0
    )
    data = json.loads(out.read_text())
    assert data["method"] == "scaramuzza" and "unwrap" in data and data["rms"] < 1.0


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--corners", "missing.xml"], "no such corner file"),
        ([], "give exactly one input"),
        (["--images", "somewhere"], "needs --board"),
    ],
)
def test_input_errors_exit_2(tmp_path, capsys, argv, message):
    code = main([*argv, "--method", "mei", "--out", str(tmp_path / "x.json")])
    assert code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_failed_convergence_names_the_views(sim_file, tmp_path, capsys, monkeypatch):
    import calibration.methods as methods

    real = methods.calibrate_mei

    def stalled(corners, **kwargs):
        fit = real(corners, **kwargs)
        fit.converged, fit.message = False, "reached 200 iterations"
        fit.per_view_rms[2] = 9.0
        return fit

    monkeypatch.setattr(methods, "calibrate_mei", stalled)
    code = main(["--corners", str(sim_file), "--method", "mei", "--out", str(tmp_path / "x.json")])
    err = capsys.readouterr().err
    assert code == 2 and "did not converge (reached 200 iterations)" in err
    assert "board_02 (9.00 px)" in err


def test_board_size_parsing(capsys):
    with pytest.raises(SystemExit):
        main(
            [
                "--images",
                "x",
                "--board",
                "six",
                "--square",
                "1",
                "--method",
                "mei",
                "--out",
                "x.json",
            ]
        )
    assert "must look like 6x9" in capsys.readouterr().err


def test_reject_outliers_and_cross_check(sim, tmp_path, capsys):
    missed = [p.copy() for p in sim.corners.image_points]
    missed[2][5] += (8.0, 5.0)
    corners = CornerSet(sim.corners.object_points, missed, sim.corners.image_size)
    path = write_corners_json(corners, tmp_path / "missed.json")
    out = tmp_path / "calib.json"
    argv = ["--corners", str(path), "--method", "mei", "--out", str(out), "--holdout-folds", "0"]
    assert main(argv) == 0
    flagged_only = json.loads(out.read_text())
    assert [(d["view"], d["corner"]) for d in flagged_only["outliers"]["flagged"]] == [
        ("view_2", 5)
    ]
    assert flagged_only["outliers"]["rejected"] is None
    assert main([*argv, "--reject-outliers", "--cross-check", "3"]) == 0
    data = json.loads(out.read_text())
    assert [(d["view"], d["corner"]) for d in data["outliers"]["rejected"]] == [("view_2", 5)]
    assert data["outliers"]["flagged"] == [] and data["rms"] < flagged_only["rms"]
    assert data["cross_check"]["n_splits"] == 3 and len(data["cross_check"]["cases"]) == 12
    printed = capsys.readouterr().out
    assert "1 rejected" in printed and "split-half cross-check" in printed
    assert "view_2 corner 5" in printed
    assert main([*argv[:3], "dsc4", *argv[4:], "--cross-check"]) == 2
    assert "--method mei" in capsys.readouterr().err
