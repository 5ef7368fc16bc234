"""Corner outliers: flagged by their residual, rejected by refitting, listed by view and corner."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.corner_set import CornerSet
from calibration.detection import detect_chessboards
from calibration.mei_calibration import calibrate_mei
from calibration.outliers import (
    OUTLIER_FACTOR,
    flag_outliers,
    outlier_report,
    reject_corner_outliers,
)
from calibration.simulator import simulate_views


def _with_misses(corners: CornerSet, misses: dict[tuple[int, int], tuple[float, float]]):
    image_points = [p.copy() for p in corners.image_points]
    for (view, corner), offset in misses.items():
        image_points[view][corner] += offset
    return CornerSet(corners.object_points, image_points, corners.image_size, list(corners.names))


@pytest.fixture(scope="module")
def sim():
    return simulate_views(10, noise_px=0.2, seed=4)


def test_gaussian_corners_are_not_flagged(sim):
    report = outlier_report(calibrate_mei(sim.corners), sim.corners)
    assert report.flagged == []
    # 5 x the median residual length (Rayleigh median 1.18 sigma, sigma 0.2 px)
    assert report.threshold_px == pytest.approx(OUTLIER_FACTOR * 1.18 * 0.2, rel=0.15)


def test_a_missed_corner_is_flagged_and_rejected(sim):
    corners = _with_misses(sim.corners, {(3, 7): (9.0, -6.0), (6, 20): (0.0, 4.0)})
    flagged = outlier_report(calibrate_mei(corners), corners).flagged
    assert [(d["view"], d["corner"]) for d in flagged] == [("board_03", 7), ("board_06", 20)]
    assert flagged[0]["residual_px"] > 8.0
    rejection = reject_corner_outliers(corners, calibrate_mei)
    assert {(d["view"], d["corner"]) for d in rejection.rejected} == {
        ("board_03", 7),
        ("board_06", 20),
    }
    assert len(rejection.corners.image_points[3]) == len(corners.image_points[3]) - 1
    clean = calibrate_mei(sim.corners)
    assert rejection.fit.rms < 1.05 * clean.rms
    np.testing.assert_allclose(rejection.fit.camera.vector, clean.camera.vector, rtol=0.01)


def test_corner_indices_are_those_of_the_view_as_given():
    residuals = [np.zeros((5, 2)) + 0.1, np.array([[0.1, 0.0]] * 3 + [[30.0, 0.0]])]
    report = flag_outliers(residuals, ["a", "b"], [np.arange(5), np.array([0, 2, 3, 8])])
    assert report.flagged == [{"view": "b", "corner": 8, "residual_px": 30.0}]
    with pytest.raises(ValueError, match="names"):
        flag_outliers(residuals, ["a"])


@pytest.fixture(scope="module")
def raw_corners(shared):
    """Corners detected on the 18 shared raw images (real life: one corner misses)."""
    return detect_chessboards(shared / "data/omnicalib/catadioptric_images", (6, 9), 0.2)


@pytest.mark.shared
@pytest.mark.slow
def test_the_missed_corner_of_the_raw_images_is_flagged(raw_corners):
    corners = raw_corners
    flagged = outlier_report(calibrate_mei(corners), corners).flagged
    # measured: 12.jpg corner 11 misses by 12.0 px; the next largest residual is 2.8 px
    assert (flagged[0]["view"], flagged[0]["corner"]) == ("12.jpg", 11)
    assert flagged[0]["residual_px"] == pytest.approx(12.0, abs=1.0)


@pytest.mark.shared
@pytest.mark.slow
def test_the_missed_corner_of_the_raw_images_is_listed_as_rejected(raw_corners, tmp_path, capsys):
    import json

    from calibration.__main__ import main
    from calibration.corners_io import write_corners_json

    corner_file = write_corners_json(raw_corners, tmp_path / "raw.json")
    out = tmp_path / "calib.json"
    assert (
        main(
            [
                "--corners",
                str(corner_file),
                "--method",
                "mei",
                "--reject-outliers",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    outliers = json.loads(out.read_text())["outliers"]
    # measured: 3 corners rejected in one round (12.jpg 11 at 12.0 px, 9.jpg 2 and 1 at 2.8 and
    # 2.4 px), none flagged after the refit, rms 0.56 -> 0.37 px
    first = outliers["rejected"][0]
    assert (first["view"], first["corner"], first["round"]) == ("12.jpg", 11, 1)
    assert first["residual_px"] == pytest.approx(12.0, abs=1.0)
    assert outliers["flagged"] == []
    assert "12.jpg corner 11: 12.01 px" in capsys.readouterr().out
