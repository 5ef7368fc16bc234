"""CWFID to the scene layout, exactly as ../shared/data/cwfid/README.md says."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_scene_masks import red_fraction_classifier  # the NumPy stand-in classifier

from deepfusenet.scenes.cwfid_experiment import choose_threshold, convert_cwfid, link_subset
from preprocessing.scene_io import discover_scenes, write_scene


@pytest.mark.shared
def test_conversion_follows_the_readme(shared, tmp_path):
    source = shared / "data" / "cwfid"
    names = convert_cwfid(source, tmp_path / "scenes", numbers=[18])
    assert names == ["018"]
    image = cv2.imread(str(source / "images" / "018_image.png"), cv2.IMREAD_COLOR)
    cwfid_mask = cv2.imread(str(source / "masks" / "018_mask.png"), cv2.IMREAD_GRAYSCALE)
    visual = cv2.imread(str(tmp_path / "scenes" / "visual" / "018.png"), cv2.IMREAD_COLOR)
    ir = cv2.imread(str(tmp_path / "scenes" / "ir" / "018.png"), cv2.IMREAD_UNCHANGED)
    mask = cv2.imread(str(tmp_path / "scenes" / "masks" / "018.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(visual, image)  # the composite as it is
    np.testing.assert_array_equal(ir, image[:, :, 1])  # G = NIR, 8-bit grey
    np.testing.assert_array_equal(mask, np.where(cwfid_mask == 0, 255, 0))  # 0 = vegetation
    half = convert_cwfid(source, tmp_path / "half", scale=0.5, numbers=[18])
    assert cv2.imread(str(tmp_path / "half" / "masks" / f"{half[0]}.png")).shape[:2] == (483, 648)
    subset = link_subset(tmp_path / "scenes", tmp_path / "test", ["018"])
    assert [scene.name for scene in discover_scenes(subset)] == ["018"]
    with pytest.raises(ValueError, match=r"--scale 0 must lie in \(0, 1\]"):
        convert_cwfid(source, tmp_path / "x", scale=0)
    with pytest.raises(ValueError, match="is missing or unreadable"):
        convert_cwfid(source, tmp_path / "x", numbers=[99])


def test_choose_threshold_known_answer(tmp_path):
    visual = np.zeros((8, 16, 3), np.uint8)
    visual[:, :8, 0] = 255  # the stand-in says probability 1 on the left tile, 0 on the right
    left = np.zeros((8, 16), np.uint8)
    left[:, :8] = 255
    write_scene(tmp_path / "exact", "a", visual, np.zeros((8, 16), np.uint8), left)
    write_scene(
        tmp_path / "wide", "a", visual, np.zeros((8, 16), np.uint8), np.full((8, 16), 255, np.uint8)
    )
    classifier = red_fraction_classifier(8)
    exact = choose_threshold(classifier, tmp_path / "exact", window=8, stride=8, batch_size=4)
    assert exact["threshold"] == 0.05 and exact["val_iou"] == 1.0  # every threshold ties: first
    assert len(exact["grid"]) == 19 and exact["grid"][-1] == 0.95
    wide = choose_threshold(classifier, tmp_path / "wide", window=8, stride=8, batch_size=4)
    assert wide["val_ious"] == [0.5] * 19  # half of the true vegetation is found


def test_training_config_is_the_old_train_command(tmp_path):
    import train
    from deepfusenet.scenes.cwfid_experiment import build_parser, train_config

    work = tmp_path / "work"
    config = train_config(build_parser().parse_args(["--work", str(work), "--weights", "W.h5"]))
    # what the experiment used to run as `python train.py ...` in a subprocess (train.py's recipe
    # then is today's --recipe legacy)
    old = ["--recipe", "legacy", "--data", str(work / "patches"), "--out", str(work / "run"),
           "--weights", "W.h5",
           "--image-size", "32", "--batch-size", "32", "--stages", "bottleneck", "finetune",
           "fuse", "--bottleneck-epochs", "8", "--finetune-epochs", "2", "--fuse-epochs", "4",
           "--augmented-copies", "1"]  # fmt: skip
    assert config == train.config_from_args(train.build_parser().parse_args(old))


def test_training_runs_in_this_process(tmp_path, monkeypatch, capsys):
    from deepfusenet.scenes.cwfid_experiment import build_parser, train, train_config
    from deepfusenet.training import trainer

    config = train_config(build_parser().parse_args(["--work", str(tmp_path)]))
    seen = []
    monkeypatch.setattr(trainer, "run_training", lambda config: seen.append(config) or {})
    assert train(config) == 0 and seen == [config]

    def refuse(config):
        raise trainer.RunError("--out already holds files")

    monkeypatch.setattr(trainer, "run_training", refuse)
    assert train(config) == 2
    assert "error: training failed: --out already holds files" in capsys.readouterr().err
