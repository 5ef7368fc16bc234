"""The simulated O-D IR camera: thesis board sets, exact noise-free corners, occlusion, rendering,
the thesis preset (Tables 12, 16, 20)."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.mei import project_points, rodrigues
from calibration.simulator import (
    IR_CAMERA,
    IR_IMAGE_SIZE,
    PRESETS,
    SUPPORT_BARS,
    THESIS_BOARD_SIZE,
    THESIS_IMAGE_SIZE,
    THESIS_OBSCURED,
    THESIS_SETS,
    board_points,
    occluded_by_bars,
    render_view,
    simulate_preset,
    simulate_views,
)


@pytest.mark.parametrize("name", sorted(THESIS_SETS))
def test_thesis_sets_have_their_sizes(name):
    sim = simulate_views(THESIS_SETS[name], seed=0)
    assert sim.corners.n_views == THESIS_SETS[name] == len(sim.rvecs)
    assert THESIS_SETS == {"sparse": 10, "moderate": 25, "dense": 47}


def test_noise_free_corners_are_the_true_projections():
    sim = simulate_views(5, noise_px=0.0, seed=1)
    for obj, img, rv, tv in zip(
        sim.corners.object_points, sim.corners.image_points, sim.rvecs, sim.tvecs, strict=True
    ):
        expected, valid = project_points(IR_CAMERA, obj @ rodrigues(rv).T + tv)
        assert valid.all()
        np.testing.assert_allclose(img, expected, atol=1e-9)
        assert np.all((img >= 0) & (img < IR_IMAGE_SIZE))


def test_noise_level_and_blur():
    clean = simulate_views(10, noise_px=0.0, seed=2, support_bars=())
    noisy = simulate_views(10, noise_px=0.5, blur_px=2.0, seed=2, support_bars=())
    diff = np.concatenate(noisy.corners.image_points) - np.concatenate(clean.corners.image_points)
    expected = np.hypot(0.5, 0.15 * 2.0)
    assert np.std(diff) == pytest.approx(expected, rel=0.1)


def test_support_bars_hide_corners():
    sim = simulate_views(25, seed=3)
    assert sim.n_occluded.sum() > 0
    center = (IR_CAMERA.K[0, 2], IR_CAMERA.K[1, 2])
    for img in sim.corners.image_points:
        assert not occluded_by_bars(img, center, SUPPORT_BARS).any()
    board_size = sim.corners.board_size
    counts = np.array([len(o) for o in sim.corners.object_points])
    np.testing.assert_array_equal(counts + sim.n_occluded, board_size[0] * board_size[1])


def test_same_seed_same_boards():
    a, b = simulate_views(4, seed=7), simulate_views(4, seed=7)
    np.testing.assert_array_equal(a.tvecs, b.tvecs)
    assert not np.array_equal(a.tvecs, simulate_views(4, seed=8).tvecs)


def test_board_points_layout():
    pts = board_points((6, 9), 0.2)
    assert pts.shape == (54, 3)
    np.testing.assert_allclose(
        pts[[0, 1, 6, 53]], [[0, 0, 0], [0.2, 0, 0], [0, 0.2, 0], [1.0, 1.6, 0]]
    )


def test_render_view_draws_the_board_at_its_corners():
    sim = simulate_views(1, noise_px=0.0, support_bars=(), seed=4)
    image = render_view(sim.rvecs[0], sim.tvecs[0], blur_px=0.0, noise_level=0.0, support_bars=())
    assert image.shape == (IR_IMAGE_SIZE[1], IR_IMAGE_SIZE[0]) and image.dtype == np.uint8
    assert set(np.unique(image)) <= {40, 110, 210}
    # around every inner corner, warm and cold squares meet
    for u, v in sim.corners.image_points[0]:
        patch = image[int(round(v)) - 2 : int(round(v)) + 3, int(round(u)) - 2 : int(round(u)) + 3]
        assert {40, 210} <= set(np.unique(patch)), (u, v)
    # and far from the board there is only background
    assert image[5, 5] == 110


def test_refusals():
    with pytest.raises(ValueError, match="at least 1"):
        simulate_views(0)


@pytest.mark.parametrize("board_set", sorted(THESIS_SETS))
def test_thesis_preset_follows_the_thesis_rig(board_set):
    sim = simulate_preset("thesis", board_set, noise_px=0.0, seed=0)
    rig = PRESETS["thesis"]
    assert rig.image_size == THESIS_IMAGE_SIZE == (640, 480)  # Table 20
    assert sim.corners.n_views == THESIS_SETS[board_set]
    # 7 x 5 squares: all 48 corners of the board (Table 12)
    assert sim.corners.board_size == THESIS_BOARD_SIZE and np.prod(THESIS_BOARD_SIZE) == 48
    # Table 16: exactly this many boards partly hidden by the support bars, the others whole
    obscured = sim.n_occluded > 0
    assert (
        obscured.sum()
        == THESIS_OBSCURED[board_set]
        == {"sparse": 4, "moderate": 5, "dense": 14}[board_set]
    )
    assert all(
        len(o) == 48
        for o, hidden in zip(sim.corners.object_points, obscured, strict=True)
        if not hidden
    )
    assert all(
        len(o) < 48 for o, hidden in zip(sim.corners.object_points, obscured, strict=True) if hidden
    )
    for img in sim.corners.image_points:
        assert np.all((img >= 0) & (img < THESIS_IMAGE_SIZE))
    K = sim.camera.K
    assert (K[0, 2], K[1, 2], sim.camera.xi) == (324.0, 241.0, 1.0)


def test_default_preset_is_todays_simulation():
    via_preset = simulate_preset("default", "sparse", seed=3)
    direct = simulate_views(THESIS_SETS["sparse"], seed=3)
    for a, b in zip(via_preset.corners.image_points, direct.corners.image_points, strict=True):
        np.testing.assert_array_equal(a, b)


def test_unclear_boards_are_noisier():
    sim = simulate_views(
        12, noise_px=0.0, unclear_boards=6, unclear_blur_px=4.0, support_bars=(), seed=2
    )
    clean = [
        project_points(IR_CAMERA, o @ rodrigues(r).T + t)[0]
        for o, r, t in zip(sim.corners.object_points, sim.rvecs, sim.tvecs, strict=True)
    ]
    errors = [np.abs(p - c).max() for p, c in zip(sim.corners.image_points, clean, strict=True)]
    assert max(errors[:6]) < 1e-9 < min(errors[6:])  # sigma 0.15 x 4 px on the last six


def test_preset_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        simulate_preset("nope", "sparse")
    with pytest.raises(ValueError, match="unknown board set"):
        simulate_preset("thesis", "huge")
    with pytest.raises(ValueError, match="obscured_boards must lie"):
        simulate_views(3, obscured_boards=4)
    with pytest.raises(ValueError, match="needs support_bars"):
        simulate_views(3, obscured_boards=1, support_bars=())


def test_simulator_command_writes_a_corner_file(tmp_path, capsys):
    from calibration.corners_io import read_corners
    from calibration.simulator import main

    out = tmp_path / "sparse.json"
    assert main(["--preset", "thesis", "--set", "sparse", "--out", str(out)]) == 0
    corners = read_corners(out)
    assert corners.n_views == 10 and tuple(corners.image_size) == (640, 480)
    assert "4 partly obscured" in capsys.readouterr().out
