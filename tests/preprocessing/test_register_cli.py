"""python -m preprocessing.register: reg.json written only when trustworthy, exit codes, O-D rigs,
and the reader / warp the consumers call."""

from __future__ import annotations

import json

import numpy as np
import pytest

from preprocessing.omni import rewrap, rewrap_maps
from preprocessing.planar_transforms import mean_corner_error
from preprocessing.register import main
from preprocessing.registration_file import aligned_pair, read_registration, warp_thermal
from preprocessing.scene_io import write_png
from tests.preprocessing.registration_cases import generator_pair, similarity, synthetic_scene

SHAPE = (180, 240)
TRUTH = similarity(SHAPE, 3.0, 1.02, (4.0, -3.0))


def _write_pairs(root, frames: dict[str, tuple[np.ndarray, np.ndarray]]):
    for name, (visual, thermal) in frames.items():
        write_png(root / "visual" / f"{name}.png", np.clip(visual, 0, 255).astype(np.uint8))
        write_png(root / "ir" / f"{name}.png", np.clip(thermal, 0, 255).astype(np.uint8))
    return ["--visual", str(root / "visual"), "--ir", str(root / "ir")]


def _synthetic_rig(count: int = 3) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    from tests.preprocessing.registration_cases import warped_thermal

    frames = {}
    for seed in range(count):
        visual = synthetic_scene(SHAPE, seed=10 + seed)
        frames[f"f{seed}"] = (visual, warped_thermal(visual, TRUTH))
    return frames


@pytest.mark.slow
def test_generator_rig_is_written_read_back_and_applied(tmp_path, capsys):
    frames, truth = {}, None
    for scene_seed in range(3):
        visual, thermal, truth, _ = generator_pair(scene_seed, 7, "day")
        frames[f"scene{scene_seed}"] = (visual, thermal)
    out = tmp_path / "reg.json"
    argv = _write_pairs(tmp_path, frames)
    assert (
        main(
            [*argv, "--model", "similarity", "--out", str(out), "--plots", str(tmp_path / "looks")]
        )
        == 0
    )
    registration = read_registration(out)
    assert registration.model == "similarity" and not registration.per_frame
    assert registration.visual_shape == registration.thermal_shape == (240, 640)
    assert mean_corner_error(registration.matrix, truth, (240, 640)) < 0.5
    document = json.loads(out.read_text())
    assert set(document["pairs"]) == set(frames)
    assert all(
        pair["trustworthy"] and pair["rig_residual_px"] < 1.0 for pair in document["pairs"].values()
    )
    assert sorted(p.name for p in (tmp_path / "looks").iterdir()) == [
        f"{n}.png" for n in sorted(frames)
    ]
    # the warp the consumers apply puts the thermal frame where the visual frame sees it
    visual, thermal = frames["scene0"]
    warped = warp_thermal(thermal, registration, visual.shape)
    assert warped.shape == visual.shape[:2] and warped.dtype == thermal.dtype
    _, same = aligned_pair(visual, thermal, registration)
    np.testing.assert_array_equal(same, warped)


def test_per_frame_keeps_every_pairs_own_matrix(tmp_path):
    out = tmp_path / "reg.json"
    argv = _write_pairs(tmp_path, _synthetic_rig(2))
    assert main([*argv, "--model", "affine", "--per-frame", "--out", str(out), "--quiet"]) == 0
    registration = read_registration(out)
    assert registration.per_frame and registration.matrix is None
    for name in ("f0", "f1"):
        assert mean_corner_error(registration.matrix_for(name), TRUTH, SHAPE) < 0.3
    with pytest.raises(ValueError, match="has no frame 'f9'"):
        registration.matrix_for("f9")


def test_an_untrustworthy_pair_is_named_and_nothing_is_written(tmp_path, capsys):
    frames = _synthetic_rig(2)
    rng = np.random.default_rng(0)
    frames["noise"] = (frames["f0"][0], rng.uniform(0, 255, SHAPE))
    argv = _write_pairs(tmp_path, frames)
    out = tmp_path / "reg.json"
    out.write_text("the old registration\n")
    for extra in ([], ["--per-frame"]):
        assert main([*argv, "--out", str(out), "--quiet", *extra]) == 1
        error = capsys.readouterr().err
        assert "noise:" in error and "f0:" not in error and "not written" in error
        assert out.read_text() == "the old registration\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ir", "reg.json", "visual"]


def test_a_pair_that_disagrees_with_the_rig_is_refused(tmp_path, capsys):
    from tests.preprocessing.registration_cases import warped_thermal

    frames = _synthetic_rig(3)
    moved = similarity(SHAPE, 3.0, 1.02, (14.0, -3.0))  # the camera moved 10 px for this one
    frames["moved"] = (frames["f0"][0], warped_thermal(frames["f0"][0], moved))
    argv = _write_pairs(tmp_path, frames)
    assert main([*argv, "--out", str(tmp_path / "reg.json"), "--quiet"]) == 1
    error = capsys.readouterr().err
    assert "moved:" in error and "from the rig's" in error
    assert not (tmp_path / "reg.json").exists()


@pytest.mark.parametrize(
    ("extra", "match"),
    [
        (["--visual-calib", "calib.json"], "both --visual-calib and --ir-calib"),
        (["--max-side", "8"], "--max-side must be >= 32"),
    ],
)
def test_bad_options_exit_2(tmp_path, capsys, extra, match):
    argv = _write_pairs(tmp_path, _synthetic_rig(1))
    assert main([*argv, "--out", str(tmp_path / "reg.json"), *extra]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "reg.json").exists()


def test_unpaired_or_missing_folders_exit_2_naming_them(tmp_path, capsys):
    argv = _write_pairs(tmp_path, _synthetic_rig(1))
    write_png(tmp_path / "visual" / "lonely.png", np.zeros((20, 20), np.uint8))
    assert main([*argv, "--out", str(tmp_path / "reg.json")]) == 2
    assert "lonely.png" in capsys.readouterr().err
    assert main(["--visual", str(tmp_path / "nowhere"), "--ir", str(tmp_path / "ir"),
                 "--out", str(tmp_path / "reg.json")]) == 2  # fmt: skip
    assert "nowhere" in capsys.readouterr().err
    assert not (tmp_path / "reg.json").exists()


def test_an_od_rig_is_unwrapped_with_each_cameras_calibration_first(tmp_path):
    panorama_shape = (60, 360)
    panorama = synthetic_scene(panorama_shape, seed=21)
    shift = np.array([[1.0, 0, 3.0], [0, 1.0, 0.0], [0, 0, 1.0]])  # residual: 3 columns of azimuth
    geometries = {"visual": ((200.0, 190.0), 30.0, 170.0), "ir": ((185.0, 205.0), 25.0, 160.0)}
    seen = {"visual": panorama,
            "ir": 255 - np.roll(panorama, -3, axis=1)}  # fmt: skip
    argv = []
    for role, (centre, r_in, r_out) in geometries.items():
        donut = rewrap(seen[role], rewrap_maps(centre, r_in, r_out, (400, 400), panorama_shape))
        write_png(tmp_path / role / "d0.png", np.clip(donut, 0, 255).astype(np.uint8))
        calib = {"K": [[300, 0, centre[0]], [0, 300, centre[1]], [0, 0, 1]],
                 "unwrap": {"r_inner": r_in, "r_outer": r_out}}  # fmt: skip
        (tmp_path / f"{role}.json").write_text(json.dumps(calib))
        argv += [
            f"--{'visual' if role == 'visual' else 'ir'}-calib",
            str(tmp_path / f"{role}.json"),
        ]
    out = tmp_path / "reg.json"
    code = main(["--visual", str(tmp_path / "visual"), "--ir", str(tmp_path / "ir"), *argv,
                 "--panorama", "60,360", "--model", "translation", "--out", str(out), "--quiet"])  # fmt: skip
    assert code == 0
    registration = read_registration(out)
    assert registration.omni["panorama_shape"] == [60, 360]
    assert registration.visual_shape == registration.thermal_shape == panorama_shape
    # away from the seam the registered shift is the azimuth offset between the cameras
    assert (
        abs(registration.matrix[0, 2] - shift[0, 2]) < 0.3 and abs(registration.matrix[1, 2]) < 0.3
    )
    visual_donut = np.zeros((400, 400, 3), np.uint8)
    visual, thermal = aligned_pair(visual_donut, np.zeros((400, 400), np.float32), registration)
    assert visual.shape[:2] == thermal.shape == panorama_shape


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("not json", "not readable JSON"),
        ('{"format": "other"}', "is not a registration file"),
        (
            '{"format": "deepfusenet-kit visual-thermal registration", "format_version": 9}',
            "format_version 9",
        ),
    ],
)
def test_read_registration_refuses_other_files(tmp_path, content, match):
    (tmp_path / "reg.json").write_text(content)
    with pytest.raises(ValueError, match=match):
        read_registration(tmp_path / "reg.json")
    with pytest.raises(ValueError, match="does not exist"):
        read_registration(tmp_path / "missing.json")


def test_warp_thermal_refuses_frames_of_another_size(tmp_path):
    argv = _write_pairs(tmp_path, _synthetic_rig(1))
    assert main([*argv, "--out", str(tmp_path / "reg.json"), "--quiet"]) == 0
    registration = read_registration(tmp_path / "reg.json")
    with pytest.raises(ValueError, match="made for thermal frames of 240x180"):
        warp_thermal(np.zeros((90, 120), np.float32), registration, SHAPE)


@pytest.mark.slow
def test_trf_on_registered_scenes_matches_trf_on_aligned_ones(tmp_path):
    from plants18.scene_layout import vegetation_mask
    from plants18.thermal_camera import ThermalCamera
    from preprocessing.__main__ import main as preprocessing_main

    rig = ThermalCamera(max_shift_px=12.0, max_rotation_deg=3.0)
    aligned = ThermalCamera(max_shift_px=0.0, max_rotation_deg=0.0)
    for name, camera in (("misregistered", rig), ("aligned", aligned)):
        for scene_seed in range(3):
            visual, thermal, _, labels = generator_pair(scene_seed, 3, "day", camera)
            stem = tmp_path / name
            write_png(stem / "visual" / f"s{scene_seed}.png", visual)
            write_png(stem / "ir" / f"s{scene_seed}.png", np.clip(thermal, 0, 255).astype(np.uint8))
            write_png(
                stem / "masks" / f"s{scene_seed}.png",
                vegetation_mask(labels).astype(np.uint8) * 255,
            )
    folders = {name: tmp_path / name for name in ("misregistered", "aligned")}
    reg = tmp_path / "reg.json"
    assert main(["--visual", str(folders["misregistered"] / "visual"), "--ir",
                 str(folders["misregistered"] / "ir"), "--out", str(reg), "--quiet"]) == 0  # fmt: skip

    def trf(folder, *extra):
        out = tmp_path / f"trf-{folder.name}-{len(extra)}"
        argv = ["--visual", str(folder / "visual"), "--ir", str(folder / "ir"), "--masks",
                str(folder / "masks"), "--out", str(out), "--methods", "trf", "--quiet",
                "--max-histograms", "0", *extra]  # fmt: skip
        assert preprocessing_main(argv) == 0
        return json.loads((out / "metrics.json").read_text())

    before = trf(folders["misregistered"])
    after = trf(folders["misregistered"], "--registration", str(reg))
    truth = trf(folders["aligned"])
    assert after["registration"]["file"] == str(reg) and "registration" not in before
    tpr = {k: m["methods"]["trf"]["pooled"]["tpr"] for k, m in
           (("before", before), ("after", after), ("aligned", truth))}  # fmt: skip
    assert abs(tpr["after"] - tpr["aligned"]) < 0.5 * abs(tpr["before"] - tpr["aligned"]), tpr
