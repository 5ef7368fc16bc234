"""The Table 24 comparison end to end on tiny scenes with tiny models."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score
from test_scene_masks import save_tiny_run  # the tiny Keras run folder of the scene-mask tests

from deepfusenet.scenes.compare import best_fpr_at_tpr, compare_scenes, main
from deepfusenet.scenes.scene_masks import WindowClassifier, vegetation_probability_map
from preprocessing import indices, metrics
from preprocessing.scene_io import write_scene

SHAPE = (32, 48)


def make_scenes(root: Path, count: int = 3) -> tuple[Path, list[np.ndarray]]:
    """Green, cool plants (low red, IR 120) on warm brown soil (IR 160), with noise."""
    rng = np.random.default_rng(7)
    truths = []
    for number in range(count):
        truth = np.zeros(SHAPE, bool)
        truth[4 + 2 * number : 20 + 2 * number, 6 + 8 * number : 22 + 8 * number] = True
        visual = np.where(truth[..., None], [40, 160, 40], [150, 120, 90]).astype(np.float64)
        visual += rng.normal(0, 8, visual.shape)
        ir = np.where(truth, 120.0, 160.0) + rng.normal(0, 4, SHAPE)
        write_scene(
            root,
            f"scene_{number}",
            np.clip(visual, 0, 255).astype(np.uint8),
            np.clip(ir, 0, 255).astype(np.uint8),
            np.where(truth, 255, 0).astype(np.uint8),
        )
        truths.append(truth)
    return root, truths


def low_red_classifier() -> WindowClassifier:
    def predict(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        share = (visual[..., 0] < 100).mean(axis=(1, 2))
        return np.stack([share, 1.0 - share], axis=1)

    return WindowClassifier(
        predict, ["vegetation", "non_vegetation"], ["vegetation"], 8, "low-red stand-in"
    )


def strict_json(path: Path) -> dict:
    def refuse(token: str):
        raise ValueError(f"non-standard JSON constant {token}")

    return json.loads(path.read_text(), parse_constant=refuse)


def test_comparison_end_to_end_matches_independent_metrics(tmp_path):
    scenes, truths = make_scenes(tmp_path / "scenes")
    classifier = low_red_classifier()
    out = tmp_path / "out"
    started = time.perf_counter()
    result = compare_scenes(
        classifier, scenes, out, window=8, stride=4, index_threshold=0.3, n_overlays=2
    )
    wall_s = time.perf_counter() - started
    assert sorted(result["methods"]) == ["deepfusenet", "index_fixed", "mndvi", "trf"]
    for name in (
        "table.md",
        "table.json",
        "roc.png",
        "overlays/scene_0.png",
        "overlays/scene_1.png",
    ):
        assert (out / name).is_file(), name
    assert not (out / "overlays" / "scene_2.png").exists()
    written = strict_json(out / "table.json")
    assert written["scene_names"] == ["scene_0", "scene_1", "scene_2"]

    # DeepFuseNet row recomputed independently from the probability maps.
    from preprocessing.image_io import read_thermal, read_visual

    preds, index_preds, probabilities = [], [], []
    for name in written["scene_names"]:
        visual = read_visual(scenes / "visual" / f"{name}.png")
        thermal = read_thermal(scenes / "ir" / f"{name}.png")
        probabilities.append(
            vegetation_probability_map(classifier, visual, thermal, window=8, stride=4)
        )
        preds.append(probabilities[-1] > 0.5)
        index_preds.append(indices.mndvi(visual[:, :, 0], thermal) > 0.3)
    expected = metrics.pooled_metrics(preds, truths)
    for key in ("tp", "fp", "tn", "fn"):
        assert written["methods"]["deepfusenet"]["pooled"][key] == expected[key]
        assert (
            written["methods"]["index_fixed"]["pooled"][key]
            == metrics.pooled_metrics(index_preds, truths)[key]
        )
    per_scene = [
        metrics.metrics_from_counts(metrics.confusion_counts(p, t))
        for p, t in zip(preds, truths, strict=True)
    ]
    spread = written["methods"]["deepfusenet"]["per_scene_spread"]["iou"]
    assert spread["mean"] == pytest.approx(np.mean([row["iou"] for row in per_scene]))
    assert spread["min"] == pytest.approx(min(row["iou"] for row in per_scene))
    # These plants are easy for the index and for the stand-in (TRF's quality is its own tests').
    for method in ("mndvi", "index_fixed", "deepfusenet"):
        assert result["methods"][method]["pooled"]["tpr"] > 0.6
    assert all(row["seconds_per_frame"]["mean"] > 0 for row in result["methods"].values())
    # seconds per frame, measured inside this call: the frames of all methods fit in its time
    frames = len(written["scene_names"])
    timed = sum(row["seconds_per_frame"]["mean"] for row in result["methods"].values())
    assert timed * frames <= wall_s
    roc = written["roc"]["deepfusenet"]
    assert len(roc["tpr"]) == len(roc["thresholds"]) == 201
    assert 0.5 < roc["auc"] <= 1.0
    # the area, on its 201 thresholds, against scikit-learn's exact AUC of the same maps
    exact = roc_auc_score(
        np.concatenate([t.ravel() for t in truths]),
        np.concatenate([p.ravel() for p in probabilities]),
    )
    assert roc["auc"] == pytest.approx(exact, abs=1e-3), exact
    # The ordering flag says what the numbers say.
    deep, trf_row, mndvi_row = (
        written["methods"][m]["pooled"] for m in ("deepfusenet", "trf", "mndvi")
    )
    holds = deep["tpr"] >= trf_row["tpr"] and deep["fpr"] < min(trf_row["fpr"], mndvi_row["fpr"])
    assert written["ordering"]["at_operating_point"] == holds
    table = (out / "table.md").read_text()
    assert "| DeepFuseNet (p > 0.5) |" in table and "| MNDVI > 0.3 (fixed) |" in table


def test_best_fpr_at_tpr_picks_the_lowest_fpr_meeting_the_tpr():
    roc = {
        "thresholds": np.array([0.1, 0.5, 0.9]),
        "tpr": np.array([0.9, 0.8, 0.4]),
        "fpr": np.array([0.5, 0.1, 0.01]),
    }
    assert best_fpr_at_tpr(roc, 0.75) == {"fpr": 0.1, "tpr": 0.8, "threshold": 0.5}
    assert np.isnan(best_fpr_at_tpr(roc, 0.95)["fpr"])


def test_cli_via_compare_alias_with_a_keras_run(tmp_path, capsys):
    scenes, _ = make_scenes(tmp_path / "scenes", count=2)
    run = save_tiny_run(tmp_path / "run")
    code = main(
        ["--compare", str(run), "--scenes", str(scenes), "--window", "8", "--overlays", "1"]
    )
    assert code == 0, capsys.readouterr().err
    assert (run / "compare" / "table.md").is_file() and (
        run / "compare" / "overlays" / "scene_0.png"
    ).is_file()
    assert "| TRF (intersection) |" in capsys.readouterr().out


def test_cli_errors(tmp_path, capsys):
    scenes, _ = make_scenes(tmp_path / "scenes", count=1)
    assert main(["--run", str(tmp_path / "nowhere"), "--scenes", str(scenes)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["--compare", str(tmp_path), "--scenes", str(scenes), "--epochs", "3"]) == 2
    assert "does not take --epochs 3" in capsys.readouterr().err
    write_scene(
        scenes,
        "odd",
        np.zeros((8, 8, 3), np.uint8),
        np.zeros((8, 8), np.uint8),
        np.zeros((8, 8), np.uint8),
    )
    (scenes / "masks" / "odd.png").write_bytes((scenes / "masks" / "scene_0.png").read_bytes())
    with pytest.raises(ValueError, match="scene odd: .* differ in size"):
        compare_scenes(low_red_classifier(), scenes, tmp_path / "out", window=8)
    with pytest.raises(ValueError, match="must be a probability"):
        compare_scenes(low_red_classifier(), scenes, tmp_path / "out", threshold=2.0)


def tiny_segmenter_run(folder: Path) -> Path:
    """A weights-none one-block segmenter saved as RUN/segmenter.keras (no run.json)."""
    import keras

    from deepfusenet.models.model_io import save_model
    from deepfusenet.models.segmenter import build_segmenter

    keras.utils.set_random_seed(0)
    save_model(build_segmenter(weights="none", encoder_blocks=1), folder / "segmenter.keras")
    return folder


def test_missing_stream_rows_feed_the_fill_frame(tmp_path):
    from deepfusenet.data.modality_dropout import missing_stream_frame
    from deepfusenet.scenes.compare import Segmenter

    scenes, truths = make_scenes(tmp_path / "scenes", count=2)
    fill = missing_stream_frame(*SHAPE)
    fed = []

    def predict(inputs):
        fed.append(inputs)
        down_visual = np.array_equal(inputs["visual"][0], fill)
        down_thermal = np.array_equal(inputs["thermal"][0], fill)
        # a stand-in that marks everything when the visual camera is down, nothing when the
        # thermal one is, and the low-red pixels with both
        if down_visual:
            return np.ones(SHAPE, np.float32)
        if down_thermal:
            return np.zeros(SHAPE, np.float32)
        return (inputs["visual"][0, ..., 0] < 100).astype(np.float32)

    result = compare_scenes(
        None, scenes, tmp_path / "out", segmenter=Segmenter(predict, 0.5, "stub"), n_overlays=1
    )
    assert len(fed) == 3 * 2  # three camera conditions per scene
    assert [np.array_equal(f["thermal"][0], fill) for f in fed[:3]] == [False, True, False]
    assert [np.array_equal(f["visual"][0], fill) for f in fed[:3]] == [False, False, True]
    assert fed[0]["visual"].shape == fed[0]["thermal"].shape == (1, *SHAPE, 3)
    rows = result["methods"]
    assert "deepfusenet" not in rows and result["ordering"] is None
    assert rows["segmenter_visual_missing"]["pooled"]["tpr"] == 1.0
    assert rows["segmenter_visual_missing"]["pooled"]["fpr"] == 1.0
    assert rows["segmenter_thermal_missing"]["pooled"]["tp"] == 0
    low_red = [
        indices.as_band(read_frame(scenes, name)[:, :, 0]) < 100 for name in result["scene_names"]
    ]
    assert rows["segmenter"]["pooled"]["tp"] == metrics.pooled_metrics(low_red, truths)["tp"]
    check = result["segmenter_check"]
    assert check["holds"] == (check["iou"] > max(
        row["pooled"]["iou"] for name, row in rows.items() if not name.startswith("segmenter")
    ))  # fmt: skip


def read_frame(scenes: Path, name: str) -> np.ndarray:
    from preprocessing.image_io import read_visual

    return read_visual(scenes / "visual" / f"{name}.png")


def test_cli_scores_a_keras_segmenter_with_fitted_thresholds(tmp_path, capsys):
    from deepfusenet.data.modality_dropout import missing_stream_frame
    from deepfusenet.models.model_io import load_model
    from preprocessing.image_io import read_thermal, read_visual, thermal_to_rgb

    scenes, truths = make_scenes(tmp_path / "scenes", count=2)
    train, _ = make_scenes(tmp_path / "train", count=3)
    run = tiny_segmenter_run(tmp_path / "run")
    code = main(
        ["--compare", str(run), "--scenes", str(scenes), "--segment-threshold", "0.5",
         "--fit-thresholds-on", str(train), "--index-threshold", "0.3", "--overlays", "1"]
    )  # fmt: skip
    printed = capsys.readouterr()
    assert code == 0, printed.err
    written = strict_json(run / "compare" / "table.json")
    assert list(written["methods"]) == [
        "mndvi", "index_fixed", "ndvi_fitted", "dvi_fitted", "trf",
        "segmenter", "segmenter_thermal_missing", "segmenter_visual_missing",
    ]  # fmt: skip
    fitted = written["fitted_thresholds"]
    assert fitted["source"] == str(train.resolve())
    assert fitted["scenes"] == ["scene_0", "scene_1", "scene_2"]
    assert written["settings"]["segment_threshold"] == 0.5
    assert "--segment-threshold" in written["settings"]["segment_threshold_source"]
    # the fitted rows apply the recorded thresholds; the visual-zeroed row is the model fed the
    # missing-stream frame as its visual input
    model = load_model(run / "segmenter.keras", compile=False)
    dvi_preds, zeroed = [], []
    for name in written["scene_names"]:
        visual = read_visual(scenes / "visual" / f"{name}.png")
        thermal = read_thermal(scenes / "ir" / f"{name}.png")
        dvi_preds.append(
            indices.dvi(visual[:, :, 0], thermal) > fitted["indices"]["dvi"]["threshold"]
        )
        inputs = {
            "visual": missing_stream_frame(*SHAPE)[None],
            "thermal": thermal_to_rgb(thermal)[None].astype(np.float32),
        }
        zeroed.append(model.predict(inputs, verbose=0)[0, ..., 0] > 0.5)
    for method, preds in (("dvi_fitted", dvi_preds), ("segmenter_visual_missing", zeroed)):
        expected = metrics.pooled_metrics(preds, truths)
        assert {k: written["methods"][method]["pooled"][k] for k in ("tp", "fp", "fn")} == {
            k: expected[k] for k in ("tp", "fp", "fn")
        }, method
    assert written["methods"]["ndvi_fitted"]["label"].startswith("MNDVI > ")
    assert "thermal stream zeroed" in printed.out and "Fitted thresholds" in printed.out


def test_cli_segmenter_threshold_from_val_scenes_or_refused(tmp_path, capsys):
    scenes, _ = make_scenes(tmp_path / "scenes", count=1)
    val, _ = make_scenes(tmp_path / "val", count=2)
    run = tiny_segmenter_run(tmp_path / "run")
    args = ["--segmenter", str(run), "--scenes", str(scenes), "--out", str(tmp_path / "out")]
    assert main(args) == 2
    assert "--segment-val-scenes" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert main(args + ["--segment-val-scenes", str(val), "--overlays", "0"]) == 0
    settings = strict_json(tmp_path / "out" / "table.json")["settings"]
    assert f"chosen on {val.resolve()}" in settings["segment_threshold_source"]
    assert 0.05 <= settings["segment_threshold"] <= 0.95


def test_registration_aligns_the_ir_frames_for_every_method(tmp_path, capsys):
    from preprocessing.image_io import read_thermal
    from preprocessing.registration_file import read_registration
    from tests.preprocessing.registration_cases import rig_document

    scenes, _ = make_scenes(tmp_path / "scenes", count=2)
    for path in sorted((scenes / "ir").iterdir()):  # the thermal camera sees everything 6 px right
        ir = read_thermal(path)
        shifted = np.concatenate([ir[:, :6], ir[:, :-6]], axis=1)
        write_scene(tmp_path / "tmp", path.stem, np.zeros((*SHAPE, 3), np.uint8),
                    np.clip(shifted, 0, 255).astype(np.uint8), np.zeros(SHAPE, np.uint8))  # fmt: skip
        (tmp_path / "tmp" / "ir" / path.name).replace(path)
    matrix = [[1.0, 0.0, -6.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    reg = tmp_path / "reg.json"
    reg.write_text(json.dumps(rig_document(matrix, SHAPE)))
    run = save_tiny_run(tmp_path / "run")
    argv = ["--run", str(run), "--scenes", str(scenes), "--window", "8", "--overlays", "0"]
    assert main([*argv, "--out", str(tmp_path / "raw")]) == 0
    assert main([*argv, "--out", str(tmp_path / "reg"), "--registration", str(reg)]) == 0
    raw, registered = (
        strict_json(tmp_path / "raw" / "table.json"),
        strict_json(tmp_path / "reg" / "table.json"),
    )
    assert registered["settings"]["registration"]["file"] == str(reg)
    assert "registration" not in raw["settings"]

    # a classifier that sees the plants in the thermal frame only: right again once aligned
    def cool_share(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        share = (thermal[..., 0] < 140).mean(axis=(1, 2))
        return np.stack([share, 1.0 - share], axis=1)

    cool = WindowClassifier(cool_share, ["vegetation", "non_vegetation"], ["vegetation"], 8, "cool")
    ious = [
        compare_scenes(cool, scenes, tmp_path / name, window=8, stride=2, n_overlays=0,
                       registration=registration)["methods"]["deepfusenet"]["pooled"]["iou"]
        for name, registration in (("a", None), ("b", read_registration(reg)))
    ]  # fmt: skip
    assert ious[1] > ious[0] + 0.1, ious


def test_a_grey_visual_frame_is_warned_and_recorded_in_table_json(tmp_path, capsys):
    import cv2

    from preprocessing.image_io import read_visual
    from preprocessing.scene_io import discover_scenes

    scenes, _ = make_scenes(tmp_path / "scenes", count=2)
    grey_scene = discover_scenes(scenes)[1]
    grey = read_visual(grey_scene.visual).mean(axis=2).astype(np.uint8)
    cv2.imwrite(str(grey_scene.visual), cv2.merge([grey, grey, grey]))
    out = tmp_path / "out"
    compare_scenes(low_red_classifier(), scenes, out, window=8, stride=4, n_overlays=0)
    err = capsys.readouterr().err
    assert err.count("warning: visual frame") == 1 and str(grey_scene.visual) in err
    warnings = strict_json(out / "table.json")["warnings"]
    assert list(warnings) == [grey_scene.name] and "grey (R = G = B)" in warnings[grey_scene.name]
