"""The segment stage: it learns a separable task, picks its threshold on val, resumes, refuses."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfusenet.training.segment_stage import (
    BceDiceLoss,
    SegmentConfig,
    choose_threshold,
    train_segmenter,
)


def write_scenes(root: Path, count: int = 6, size: int = 48) -> Path:
    """Blobs whose visual G and thermal are bright where the mask is set, with noise."""
    rng = np.random.default_rng(0)
    for kind in ("visual", "ir", "masks"):
        (root / kind).mkdir(parents=True)
    for number in range(1, count + 1):
        cells = rng.random((size // 6, size // 6)) < 0.3
        mask = np.kron(cells, np.ones((6, 6), bool))
        noise = rng.normal(0, 12, (size, size, 3))
        visual = np.where(mask[..., None], (60, 170, 60), (140, 110, 90)) + noise
        thermal = np.where(mask, 90, 160) + noise[..., 0]
        name = f"{number:03d}.png"
        cv2.imwrite(
            str(root / "visual" / name), np.clip(visual, 0, 255).astype(np.uint8)[..., ::-1]
        )
        cv2.imwrite(str(root / "ir" / name), np.clip(thermal, 0, 255).astype(np.uint8))
        cv2.imwrite(str(root / "masks" / name), mask.astype(np.uint8) * 255)
    return root


def config(tmp_path: Path, **changes) -> SegmentConfig:
    settings = {
        "scenes": write_scenes(tmp_path / "scenes")
        if not (tmp_path / "scenes").exists()
        else tmp_path / "scenes",
        "out": tmp_path / "out",
        "split": "train:1-4,val:5,test:6",
        "encoder_blocks": 2,
        "crop": 32,
        "batch_size": 8,
        "epochs": 2,
        "steps_per_epoch": 8,
        "learning_rate": 2e-3,
        "overlays": 1,
    }
    return SegmentConfig(**{**settings, **changes})


def test_a_tiny_run_learns_a_separable_task_and_writes_its_outputs(tmp_path):
    lines: list[str] = []
    result = train_segmenter(config(tmp_path), log=lines.append)
    # chance (everything vegetation) is IoU ~0.3 here
    assert result["test"]["iou"] > 0.75
    assert result["threshold"]["threshold"] in result["threshold"]["grid"]
    assert result["threshold"]["iou"] == max(result["threshold"]["ious"])
    assert len(result["history"]["val_iou"]) == 2
    assert Path(result["model"]).is_file()
    assert all(Path(p).is_file() for p in result["plots"])
    assert set(result["timings"]) >= {"train", "threshold", "test", "test_per_frame"}
    assert any("epoch 2/2" in line for line in lines)
    json.dumps(result)  # a run.json can hold it

    # resume: the finished epochs are not repeated, one more is trained
    again = train_segmenter(config(tmp_path, epochs=3, resume=True), log=lines.append)
    assert len(again["history"]["val_iou"]) == 3
    assert any("resuming after epoch 2/3" in line for line in lines)


def test_threshold_is_the_best_pooled_iou_on_the_given_frames():
    truth = np.array([[True, True, False, False]])
    probability = np.array([[0.9, 0.6, 0.4, 0.1]], np.float32)
    chosen = choose_threshold([probability], [truth], grid=(0.2, 0.5, 0.7))
    assert chosen["threshold"] == 0.5
    assert chosen["ious"] == [pytest.approx(2 / 3), 1.0, 0.5]


def test_loss_is_lower_for_the_right_answer():
    truth = np.zeros((1, 8, 8, 1), np.float32)
    truth[:, 2:4] = 1.0
    loss = BceDiceLoss()
    right = float(loss(truth, np.clip(truth, 0.05, 0.95)))
    wrong = float(loss(truth, np.clip(1 - truth, 0.05, 0.95)))
    assert right < 0.2 < 1.0 < wrong


def test_a_split_without_val_scenes_is_refused(tmp_path):
    with pytest.raises(ValueError, match="has no val scenes"):
        train_segmenter(config(tmp_path, split="train:1-5,test:6"), log=lambda _: None)
