"""``python -m preprocessing``: outputs, metrics.json and clear errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from preprocessing.__main__ import main, parse_methods


def _scene_folder(tmp_path, n=2, ir_shape=(48, 64)):
    for number in range(n):
        visual = np.full((48, 64, 3), 140, np.uint8)
        visual[:6] = (150, 190, 240)  # sky
        visual[16:40, 8:30] = (30, 120, 30)  # leaves
        thermal = np.full((48, 64), 170, np.uint8)
        thermal[:6] = 20
        thermal[16:40, 8:30] = 90 + number
        mask = np.zeros((48, 64), np.uint8)
        mask[16:40, 8:30] = 255
        for folder, image in (("visual", visual[:, :, ::-1]), ("masks", mask)):
            (tmp_path / folder).mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(tmp_path / folder / f"s{number}.png"), image)
        (tmp_path / "ir").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(tmp_path / "ir" / f"s{number}.png"), cv2.resize(thermal, ir_shape[::-1]))
    return tmp_path


def test_cli_writes_masks_overlays_metrics_and_plots(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in")
    out = tmp_path / "out"
    code = main(
        [
            "--visual", str(root / "visual"), "--ir", str(root / "ir"),
            "--masks", str(root / "masks"), "--out", str(out),
            "--methods", "mndvi,thermal,trf,trf_union", "--time-of-day", "day",
        ]
    )  # fmt: skip
    assert code == 0
    mask = cv2.imread(str(out / "masks" / "trf" / "s0.png"), cv2.IMREAD_UNCHANGED)
    assert mask.ndim == 2 and set(np.unique(mask)) <= {0, 255}
    assert (out / "overlays" / "mndvi" / "s1.png").is_file()
    assert (out / "plots" / "roc.png").is_file()
    assert (out / "plots" / "histograms" / "s0.png").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    trf = metrics["methods"]["trf"]
    assert set(trf["pooled"]) >= {"tpr", "fpr", "precision", "iou", "f1", "fp_tp"}
    assert trf["pooled"]["iou"] == pytest.approx(1.0)
    assert set(trf["per_image"]) == {"s0", "s1"}
    assert "trf" in capsys.readouterr().out


def test_cli_size_mismatch_offers_resize_ir(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=1, ir_shape=(24, 32))
    args = [
        "--visual",
        str(root / "visual"),
        "--ir",
        str(root / "ir"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args + ["--quiet"]) == 2
    assert "--resize-ir" in capsys.readouterr().err
    assert main(args + ["--quiet", "--resize-ir"]) == 0


def test_cli_unmatched_names_and_unknown_methods(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in")
    (root / "ir" / "s1.png").unlink()
    args = [
        "--visual",
        str(root / "visual"),
        "--ir",
        str(root / "ir"),
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args) == 2
    assert "have no IR image" in capsys.readouterr().err
    with pytest.raises(ValueError, match="choose from"):
        parse_methods("mndvi,ndwi")


def test_night_thermal_roc_never_counts_the_warm_bodies_above_the_band():
    from types import SimpleNamespace

    from preprocessing.__main__ import _thermal
    from preprocessing.scene_io import LoadedScene

    ir = np.tile(np.linspace(0.0, 255.0, 64, dtype=np.float32), (16, 1))
    scene = LoadedScene(name="night", visual=np.zeros((16, 64, 3), np.uint8), ir=ir, mask=None)
    details = SimpleNamespace(time_of_day="night", band=(100.0, 150.0))
    output = _thermal(details, scene, {"thermal_classes": 3})
    assert np.all(np.isneginf(output.score[ir > 150.0]))
    np.testing.assert_array_equal(output.score[ir <= 150.0], ir[ir <= 150.0])


def test_cli_fit_thresholds_on_training_scenes_adds_and_records_the_fitted_rows(tmp_path, capsys):
    train = _scene_folder(tmp_path / "train")
    root = _scene_folder(tmp_path / "in", n=1)
    out = tmp_path / "out"
    args = ["--visual", str(root / "visual"), "--ir", str(root / "ir"), "--out", str(out)]
    code = main(
        args + ["--masks", str(root / "masks"), "--methods", "mndvi", "--max-histograms", "0",
                "--fit-thresholds-on", str(train)]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    metrics = json.loads((out / "metrics.json").read_text())
    assert sorted(metrics["methods"]) == ["dvi_fitted", "mndvi", "ndvi_fitted"]
    fitted = metrics["fitted_thresholds"]
    assert fitted["source"] == str(train.resolve()) and fitted["scenes"] == ["s0", "s1"]
    # leaves: red 30, IR 90 (NDVI 0.5); ground: red 140, IR 170 (NDVI 0.097); sky below 0
    ndvi_threshold = fitted["indices"]["ndvi"]["threshold"]
    assert 30 / 310 < ndvi_threshold < 0.5
    assert metrics["methods"]["ndvi_fitted"]["pooled"]["iou"] == 1.0
    thresholds = json.loads((out / "thresholds.json").read_text())
    assert thresholds["fitted_thresholds"] == fitted
    assert thresholds["images"]["s0"]["ndvi_fitted"] == {"ndvi": ndvi_threshold}
    written = cv2.imread(str(out / "masks" / "dvi_fitted" / "s0.png"), cv2.IMREAD_UNCHANGED)
    assert (written[16:40, 8:30] == 255).all() and written.sum() == 255 * 24 * 22
    # a fitted method without training scenes is refused before anything is written
    assert main(args[:-1] + [str(tmp_path / "o2"), "--methods", "dvi_fitted"]) == 2
    assert "--fit-thresholds-on" in capsys.readouterr().err
    assert not (tmp_path / "o2").exists()


def test_cli_thesis_methods_and_table_21_measures(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in")
    out = tmp_path / "out"
    code = main(
        [
            "--visual", str(root / "visual"), "--ir", str(root / "ir"),
            "--masks", str(root / "masks"), "--out", str(out), "--max-histograms", "0",
            "--methods", "trf,colour_thesis,mndvi_thesis,trf_thesis", "--time-of-day", "day",
        ]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    for name in ("colour_thesis", "mndvi_thesis", "trf_thesis"):
        mask = cv2.imread(str(out / "masks" / name / "s1.png"), cv2.IMREAD_UNCHANGED)
        assert mask.ndim == 2 and set(np.unique(mask)) <= {0, 255}
    metrics = json.loads((out / "metrics.json").read_text())
    thesis = metrics["methods"]["trf_thesis"]["thesis"]
    assert set(thesis) == {
        "thesis_tp_percent", "thesis_fp_percent", "thesis_fp_tp", "thesis_peak_fp_tp"
    }  # fmt: skip
    # The leaves are green and in the cooler genetic cluster: the thesis's TRF finds them all.
    assert metrics["methods"]["trf_thesis"]["pooled"]["tpr"] == pytest.approx(1.0)
    assert metrics["methods"]["colour_thesis"]["pooled"]["iou"] == pytest.approx(1.0)
    recorded = json.loads((out / "thresholds.json").read_text())["images"]["s0"]["trf_thesis"]
    assert recorded["mndvi_fixed"] == 0.9 and recorded["T1"] <= recorded["T2"]
    printed = capsys.readouterr().out
    assert "thesis Table 21 measures" in printed and "False % = FP / (TP + FN)" in printed


def test_cli_thermal_thesis_grows_from_a_seed_in_the_band_or_says_why_not(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=1)
    arguments = [
        "--visual", str(root / "visual"), "--ir", str(root / "ir"), "--masks", str(root / "masks"),
        "--max-histograms", "0", "--methods", "thermal_thesis", "--time-of-day", "day",
    ]  # fmt: skip
    # Three grey levels only: the band (between the triangle and Otsu thresholds) holds no pixel;
    # the frame is skipped with its reason (exit 1), like any frame a method cannot decide.
    assert main([*arguments, "--out", str(tmp_path / "flat")]) == 1
    assert "thermal_thesis on scene 's0'" in capsys.readouterr().err
    failed = json.loads((tmp_path / "flat" / "thresholds.json").read_text())["failed_frames"]
    assert "thermal_thesis on scene 's0'" in failed["s0"]
    # Ground warming from 110 to 200 across the frame: the band now holds ground pixels.
    thermal = np.tile(np.linspace(110, 200, 64), (48, 1)).astype(np.uint8)
    thermal[:6] = 20
    thermal[16:40, 8:30] = 90
    cv2.imwrite(str(root / "ir" / "s0.png"), thermal)
    out = tmp_path / "out"
    assert main([*arguments, "--out", str(out)]) == 0, capsys.readouterr().err
    mask = cv2.imread(str(out / "masks" / "thermal_thesis" / "s0.png"), cv2.IMREAD_UNCHANGED)
    assert set(np.unique(mask)) == {0, 255}
    recorded = json.loads((out / "thresholds.json").read_text())["images"]["s0"]["thermal_thesis"]
    assert recorded["T1"] <= recorded["T2"]


def _args(root, out, *extra):
    return ["--visual", str(root / "visual"), "--ir", str(root / "ir"), "--masks",
            str(root / "masks"), "--out", str(out), "--quiet", *extra]  # fmt: skip


def test_a_frame_auto_cannot_decide_is_skipped_and_the_others_finished(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=3)
    # s1 is green all over: the excess-green cue covers every pixel, day or night is undecidable
    cv2.imwrite(str(root / "visual" / "s1.png"), np.full((48, 64, 3), (30, 120, 30), np.uint8))
    out = tmp_path / "out"
    assert main(_args(root, out, "--time-of-day", "auto")) == 1
    err = capsys.readouterr().err
    assert "frame 's1' skipped" in err and str(root / "visual" / "s1.png") in err
    assert "cannot infer day/night" in err and "1 frame(s) failed" in err
    for name in ("s0", "s2"):
        assert (out / "masks" / "trf" / f"{name}.png").is_file()
    assert not (out / "masks" / "trf" / "s1.png").exists()
    thresholds = json.loads((out / "thresholds.json").read_text())
    assert set(thresholds["images"]) == {"s0", "s2"} and thresholds["n_images"] == 2
    assert "cannot infer day/night" in thresholds["failed_frames"]["s1"]
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["methods"]["trf"]["per_image"]) == {"s0", "s2"}
    assert list(metrics["failed_frames"]) == ["s1"]


def test_a_grey_visual_frame_given_to_mndvi_is_warned_and_recorded(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=2)
    grey = cv2.cvtColor(cv2.imread(str(root / "visual" / "s0.png")), cv2.COLOR_BGR2GRAY)
    cv2.imwrite(str(root / "visual" / "s0.png"), cv2.merge([grey, grey, grey]))
    out = tmp_path / "out"
    assert main(_args(root, out, "--time-of-day", "day")) == 0
    err = capsys.readouterr().err
    assert err.count("warning: visual frame") == 1
    assert str(root / "visual" / "s0.png") in err and "grey (R = G = B)" in err
    images = json.loads((out / "thresholds.json").read_text())["images"]
    assert "grey level instead of the red band" in images["s0"]["warnings"][0]
    assert "warnings" not in images["s1"]
    # without MNDVI among the methods nothing is said
    capsys.readouterr()
    assert main(_args(root, tmp_path / "thermal", "--time-of-day", "day", "--methods",
                      "thermal")) == 0  # fmt: skip
    assert "warning" not in capsys.readouterr().err


def test_a_colour_photograph_given_as_thermal_is_refused_naming_it(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=2)
    photo = root / "ir" / "s1.png"
    cv2.imwrite(str(photo), cv2.resize(cv2.imread(str(root / "visual" / "s1.png")), (64, 48)))
    out = tmp_path / "out"
    assert main(_args(root, out, "--time-of-day", "day")) == 2
    err = capsys.readouterr().err
    assert str(photo) in err and "colour photograph" in err
    assert not out.exists()  # s0's masks, written before s1 was read, are removed again


def test_a_refused_rerun_leaves_an_earlier_runs_out_byte_identical(tmp_path, capsys):
    root = _scene_folder(tmp_path / "in", n=2)
    out = tmp_path / "out"
    assert main(_args(root, out, "--time-of-day", "day")) == 0
    (out / "notes.txt").write_text("not this command's")
    before = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    # the rerun writes s0's files (replacing the earlier ones) before it reaches the bad s1
    cv2.imwrite(str(root / "visual" / "s0.png"), np.full((48, 64, 3), (20, 200, 20), np.uint8))
    cv2.imwrite(str(root / "ir" / "s1.png"), np.full((48, 64, 3), (0, 0, 255), np.uint8))
    assert main(_args(root, out, "--time-of-day", "day")) == 2
    assert "colour photograph" in capsys.readouterr().err
    assert {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before
    assert sorted(p.name for p in out.iterdir()) == [
        "masks", "metrics.json", "notes.txt", "overlays", "plots", "thresholds.json",
    ]  # fmt: skip
