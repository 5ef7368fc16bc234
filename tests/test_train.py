"""train.py end to end on a tiny generated plants18: every stage, interruption + resume, cache."""

from __future__ import annotations

import json
import os

import keras
import numpy as np
import pytest
from simulated_kill import Interrupted, interrupted_after_first_epoch

import train
from deepfusenet.models.model_io import load_model

PATCH_STAGES = ["--stages", "bottleneck", "autoencoder", "finetune", "fuse"]
TINY = ["--weights", "none", "--image-size", "32", "--batch-size", "8", "--augmented-copies",
        "1", "--quiet", "--code-input-size", "16"]  # fmt: skip


@pytest.fixture(scope="module")
def tiny_sample(tmp_path_factory):
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("data") / "plants18"
    return generate_sample(root, patch_size=32, train=2, val=1, test=1, n_scenes=0, n_donuts=0)


@pytest.fixture(scope="module")
def scene_sample(tmp_path_factory):
    """Three 32 x 64 scene layouts by day and night (no patches needed by the segment stage)."""
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("scenes") / "plants18"
    return generate_sample(root, patch_size=16, train=1, val=1, test=1, n_scenes=3,
                           scene_shape=(32, 64), n_donuts=0, time_of_day="both")  # fmt: skip


@pytest.mark.slow
def assert_metrics_follow_the_confusion(metrics: dict, vegetation_classes: list[str]) -> None:
    """The reported figures are those of the reported confusion matrix (rows true, columns
    predicted), recomputed here."""
    confusion = np.asarray(metrics["confusion_matrix"])
    order = metrics["confusion_matrix_order"]
    assert metrics["accuracy"] == pytest.approx(np.trace(confusion) / confusion.sum())
    for index, name in enumerate(order):
        assert metrics["per_class"][name]["support"] == confusion[index].sum()
        if confusion[index].sum():
            recall = confusion[index, index] / confusion[index].sum()
            assert metrics["per_class"][name]["recall"] == pytest.approx(recall), name
    veg = np.array([name in vegetation_classes for name in order])
    assert metrics["vegetation_tpr"] == pytest.approx(
        confusion[np.ix_(veg, veg)].sum() / confusion[veg].sum()
    )
    assert metrics["vegetation_fpr"] == pytest.approx(
        confusion[np.ix_(~veg, veg)].sum() / confusion[~veg].sum()
    )


def test_all_stages_interrupted_then_resumed(tiny_sample, tmp_path, monkeypatch, capsys):
    out, cache = tmp_path / "run", tmp_path / "cache"
    args = ["--data", str(tiny_sample), "--out", str(out), "--cache-dir", str(cache), "--epochs",
            "2", *PATCH_STAGES, *TINY]  # fmt: skip
    with interrupted_after_first_epoch("fusion_head"), pytest.raises(Interrupted):
        train.main(args)
    state = json.loads((out / "state.json").read_text())
    assert state["completed_stages"] == ["bottleneck", "autoencoder", "finetune"]
    assert json.loads((out / "checkpoints" / "fusion_head.json").read_text())["epochs_done"] == 1

    # a new run into the same folder without --resume is refused
    assert train.main(args) == 2
    assert "pass --resume" in capsys.readouterr().err

    capsys.readouterr()
    assert train.main([*args, "--resume"]) == 0
    log = capsys.readouterr().out
    for stage in ("bottleneck", "autoencoder", "finetune"):
        assert f"stage {stage}: already finished" in log
    assert "fusion_head: resuming after epoch 1/2" in log

    history = json.loads((out / "history.json").read_text())
    assert len(history["deepfusenet"]["loss"]) == 2
    # the kit recipe's fine-tuning never ends below the bottleneck head it starts from (on val)
    metrics = json.loads((out / "metrics.json").read_text())
    for stream in ("visual", "thermal"):
        start = metrics[f"bottleneck_{stream}"]["fit"]["best_val_accuracy"]
        assert metrics[f"finetune_{stream}"]["fit"]["best_val_accuracy"] >= start - 1e-6
    assert all(len(history[k]["loss"]) == 2 for k in ("bottleneck_visual", "finetune_thermal"))
    run = json.loads((out / "run.json").read_text())
    assert run["classes"] == ["grass", "non_vegetation", "trees", "vegetation"]
    assert run["vegetation_classes"] == ["grass", "trees", "vegetation"]
    assert (run["image_size"], run["backbone"], run["weights"]) == (32, "vgg16", "none")
    metrics = json.loads((out / "metrics.json").read_text())
    for name in ("bottleneck_visual", "bottleneck_thermal", "safe_cnn", "finetune_visual",
                 "finetune_thermal", "deepfusenet"):  # fmt: skip
        assert {"accuracy", "per_class", "confusion_matrix", "vegetation_tpr",
                "vegetation_fpr"} <= set(metrics[name])  # fmt: skip
        assert np.sum(metrics[name]["confusion_matrix"]) == 4  # 1 test pair per class
        assert_metrics_follow_the_confusion(metrics[name], run["vegetation_classes"])
        assert (out / "plots" / f"{name}_confusion.png").is_file()
    for name in ("deepfusenet", "finetune_visual", "finetune_thermal", "safe_cnn",
                 "bottleneck_visual", "bottleneck_thermal"):  # fmt: skip
        assert (out / f"{name}.keras").is_file()
    assert not list((out / "checkpoints").glob("*.keras"))  # removed once each stage finished

    # the saved DeepFuseNet takes raw 0-255 pairs and reproduces the reported confusion
    from deepfusenet.data.dataset import discover
    from deepfusenet.data.pipeline import load_pair_arrays

    model = load_model(out / "deepfusenet.keras")
    assert sorted(t.name for t in model.inputs) == ["thermal", "visual"]
    visual, thermal, labels = load_pair_arrays(discover(tiny_sample).splits["test"], 32)
    predicted = np.argmax(model.predict({"visual": visual, "thermal": thermal}, verbose=0), 1)
    confusion = np.zeros((4, 4), dtype=int)
    np.add.at(confusion, (labels, predicted), 1)
    assert confusion.tolist() == metrics["deepfusenet"]["confusion_matrix"]

    # the feature cache is reused by a new run, and invalidated when the data change
    second = tmp_path / "second"
    common = ["--data", str(tiny_sample), "--cache-dir", str(cache), "--stages", "bottleneck",
              "--epochs", "1", *TINY]  # fmt: skip
    capsys.readouterr()
    assert train.main([*common, "--out", str(second)]) == 0
    assert "visual/train: features (8, 1, 1, 512) (cached)" in capsys.readouterr().out
    image = next((tiny_sample / "images" / "train" / "grass").iterdir())
    os.utime(image, ns=(1, 1))  # same bytes, new mtime: the fingerprint changes
    assert train.main([*common, "--out", str(tmp_path / "third")]) == 0
    assert "visual/train: features (8, 1, 1, 512) (computed)" in capsys.readouterr().out


def test_check_data_delegates(tiny_sample, tmp_path, capsys):
    assert train.main(["--check-data", "--data", str(tiny_sample)]) == 0
    (tmp_path / "images").mkdir()
    assert train.main(["--check-data", "--data", str(tmp_path)]) != 0


def test_imagenet_unavailable_message(tiny_sample, tmp_path, monkeypatch, capsys):
    from keras.src.utils import file_utils

    def offline(*args, **kwargs):
        raise Exception("URL fetch failure: offline")

    monkeypatch.setattr(file_utils, "get_file", offline)
    code = train.main(["--data", str(tiny_sample), "--out", str(tmp_path / "r"), "--image-size",
                       "32", "--stages", "bottleneck", "--weights", "imagenet"])  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err
    assert "cannot be downloaded" in err and "--weights PATH" in err and "--weights none" in err


def test_bad_vegetation_class_refused(tiny_sample, tmp_path, capsys):
    code = train.main(["--data", str(tiny_sample), "--out", str(tmp_path / "r"),
                       "--vegetation-classes", "shrubs", *TINY])  # fmt: skip
    assert code == 2 and "shrubs" in capsys.readouterr().err


def test_help_lists_the_options(capsys):
    with pytest.raises(SystemExit):
        train.main(["--help"])
    text = capsys.readouterr().out
    for option in ("--data", "--out", "--stages", "--epochs", "--batch-size", "--image-size",
                   "--weights", "--backbone", "--precision", "--seed", "--resume",
                   "--vegetation-classes", "--strategy", "--check-data", "--compare",
                   "--segment-scenes", "--split", "--crop", "--modality-dropout",
                   "--segment-epochs", "--encoder-blocks", "--freeze-blocks",
                   "--segmenter-arch"):  # fmt: skip
        assert option in text
    assert keras.__version__


def test_same_seed_repeats_the_run(tiny_sample, tmp_path):
    histories = []
    for name in ("a", "b"):
        out = tmp_path / name
        args = ["--data", str(tiny_sample), "--out", str(out), "--stages", "autoencoder",
                "--epochs", "2", *TINY]  # fmt: skip
        assert train.main(args) == 0
        histories.append(json.loads((out / "history.json").read_text()))
    assert histories[0] == histories[1]
    assert histories[0]["safe_cnn"]["loss"][0] > 0
    # a real cross-entropy over the 4 classes, started from the probe of the codes: below ln 4
    # in its first epoch (measured 0.633; 1.51 from random weights before recipes), not 0
    assert len(histories[0]["safe_cnn"]["loss"]) == 2
    assert 0.1 < histories[0]["safe_cnn"]["loss"][0] < np.log(4)


@pytest.mark.parametrize("flag", [["--compare", "RUN"], ["--compare=RUN"]])
def test_compare_is_handed_whole_to_the_comparison(monkeypatch, flag):
    from deepfusenet.scenes import compare

    seen = []
    monkeypatch.setattr(compare, "main", lambda argv: seen.append(argv) or 7)
    argv = [*flag, "--scenes", "DIR", "--out", "OUT", "--window", "24"]
    assert train.main(argv) == 7 and seen == [argv]
    assert "--compare" not in {a for g in train.build_parser()._actions for a in g.option_strings}


SEGMENT_TINY = ["--stages", "segment", "--weights", "none", "--segment-epochs", "2",
                "--segment-steps", "2", "--crop", "16", "--segment-batch-size", "4",
                "--encoder-blocks", "2", "--freeze-blocks", "0", "--segment-precision", "fp32",
                "--modality-dropout", "0.25", "--segmenter-arch", "vgg16", "--quiet"]  # fmt: skip


def test_segment_stage_alone_interrupted_then_resumed(scene_sample, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    args = ["--data", str(scene_sample), "--out", str(out), *SEGMENT_TINY]
    with interrupted_after_first_epoch("segmenter"), pytest.raises(Interrupted):
        train.main(args)
    assert json.loads((out / "checkpoints" / "segmenter.json").read_text())["epochs_done"] == 1
    assert "segment_threshold" not in json.loads((out / "run.json").read_text())  # not yet

    capsys.readouterr()
    assert train.main([*args, "--resume"]) == 0
    log = capsys.readouterr().out
    assert "segmenter: resuming after epoch 1/2" in log and "segmenter pooled test IoU" in log
    history = json.loads((out / "history.json").read_text())["segmenter"]
    assert len(history["val_iou"]) == 2  # the finished epoch was kept, one more trained

    assert (out / "segmenter.keras").is_file() and (
        out / "plots" / "segment_training.png"
    ).is_file()
    assert list((out / "plots").glob("segment_overlay_scene_002_*.png"))
    assert not (out / "segmenter_best.keras").exists()  # removed once the stage finished
    assert not list((out / "checkpoints").glob("segmenter*"))

    run = json.loads((out / "run.json").read_text())
    from deepfusenet.training.segment_stage import THRESHOLD_GRID

    assert run["segment_threshold"] in THRESHOLD_GRID
    assert run["segment_split"] == {  # the default: by layout number, day and night together
        "train": ["scene_000_day", "scene_000_night"],
        "val": ["scene_001_day", "scene_001_night"],
        "test": ["scene_002_day", "scene_002_night"],
    }
    assert (run["segment_crop"], run["segment_modality_dropout"]) == (16, 0.25)
    assert run["segment_precision"] == "fp32" and run["stages"] == ["segment"]
    assert run["segment_scenes"] == str((scene_sample / "scenes").resolve())

    metrics = json.loads((out / "metrics.json").read_text())["segmenter"]
    for key in ("tpr", "fpr", "precision", "iou", "f1"):
        assert 0.0 <= metrics[key] <= 1.0, key
    tp, fp, fn, tn = (metrics[key] for key in ("tp", "fp", "fn", "tn"))
    assert metrics["tpr"] == pytest.approx(tp / (tp + fn))
    assert metrics["fpr"] == pytest.approx(fp / (fp + tn))
    assert metrics["iou"] == pytest.approx(tp / (tp + fp + fn))
    if tp + fp:
        precision = tp / (tp + fp)
        assert metrics["precision"] == pytest.approx(precision)
        recall = metrics["tpr"]
        assert metrics["f1"] == pytest.approx(2 * precision * recall / (precision + recall))
    assert metrics["test_frames"] == 2 and metrics["threshold"] == run["segment_threshold"]
    assert metrics["tp"] + metrics["fp"] + metrics["fn"] + metrics["tn"] == 2 * 32 * 64

    # load_model knows the segmenter's custom layers; any frame size in, the same size out
    model = load_model(out / "segmenter.keras", compile=False)
    frame = {"visual": np.zeros((1, 20, 36, 3), "float32"),
             "thermal": np.zeros((1, 20, 36, 3), "float32")}  # fmt: skip
    assert model.predict(frame, verbose=0).shape == (1, 20, 36, 1)

    # resuming a finished run skips the stage and keeps run.json's segmenter facts
    capsys.readouterr()
    assert train.main([*args, "--resume"]) == 0
    assert "stage segment: already finished" in capsys.readouterr().out
    assert json.loads((out / "run.json").read_text()) == run


def test_segment_stage_trains_the_compact_segmenter(scene_sample, tmp_path):
    out = tmp_path / "run"
    # the default architecture; the VGG16 options stay at values the compact segmenter ignores
    tiny = [option for option in SEGMENT_TINY if option not in ("--segmenter-arch", "vgg16")]
    args = ["--data", str(scene_sample), "--out", str(out), *tiny]
    assert train.main(args) == 0
    run = json.loads((out / "run.json").read_text())
    assert run["segment_arch"] == "compact"
    assert json.loads((out / "args.json").read_text())["segmenter_arch"] == "compact"
    metrics = json.loads((out / "metrics.json").read_text())["segmenter"]
    assert metrics["segmenter_arch"] == "compact" and "scratch" in metrics["weights"]
    assert 0.0 <= metrics["iou"] <= 1.0
    model = load_model(out / "segmenter.keras", compile=False)
    assert model.name == "compact_deepfusenet"
    frame = {"visual": np.zeros((1, 21, 35, 3), "float32"),
             "thermal": np.zeros((1, 21, 35, 3), "float32")}  # fmt: skip
    assert model.predict(frame, verbose=0).shape == (1, 21, 35, 1)
    # a resume may not switch the architecture
    code = train.main([*args, "--segmenter-arch", "vgg16", "--resume"])
    assert code == 2


def test_segment_stage_refuses_missing_scenes_before_training(tiny_sample, tmp_path, capsys):
    code = train.main(["--data", str(tiny_sample), "--out", str(tmp_path / "r"), *TINY])
    assert code == 2
    err = capsys.readouterr().err
    assert "scenes" in err and "--segment-scenes DIR" in err
    assert not (tmp_path / "r" / "bottleneck_visual.keras").exists()  # refused before any stage


BOTTLENECK_TINY = ["--stages", "bottleneck", "--image-size", "32", "--batch-size", "8", "--quiet"]


def test_auto_weights_offline_train_from_random_and_say_so(tiny_sample, tmp_path, monkeypatch,
                                                           capsys):  # fmt: skip
    from keras.src.utils import file_utils

    from deepfusenet.training import trainer

    def offline(*args, **kwargs):
        raise Exception("URL fetch failure: offline")

    titles = []
    original_plot = trainer.plot_training_curves
    monkeypatch.setattr(file_utils, "get_file", offline)
    monkeypatch.setattr(trainer, "plot_training_curves",
                        lambda h, path, title: titles.append(title) or original_plot(h, path, title))  # fmt: skip
    out = tmp_path / "run"
    # no --weights: the default is auto
    assert train.main(["--data", str(tiny_sample), "--out", str(out), "--epochs", "1",
                       *BOTTLENECK_TINY]) == 0  # fmt: skip
    console = capsys.readouterr().out
    banner = "===== weights: none (ImageNet unavailable) ====="
    assert console.count(banner) == 2  # at the start and at the end
    assert console.index(banner) < console.index("stage bottleneck: started")
    assert console.rindex(banner) > console.index("stage bottleneck: finished")
    run = json.loads((out / "run.json").read_text())
    assert (run["weights"], run["weights_requested"]) == ("none", "auto")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["bottleneck_visual"]["weights"] == "none (ImageNet unavailable)"
    assert titles == ["bottleneck_visual (weights: none (ImageNet unavailable))",
                      "bottleneck_thermal (weights: none (ImageNet unavailable))"]  # fmt: skip


def test_resume_alone_restores_the_recorded_settings_and_refuses_explicit_conflicts(
    tiny_sample, tmp_path, capsys
):
    out = tmp_path / "run"
    assert train.main(["--data", str(tiny_sample), "--out", str(out), "--epochs", "1",
                       "--weights", "none", "--seed", "3", *BOTTLENECK_TINY]) == 0  # fmt: skip
    recorded = json.loads((out / "args.json").read_text())
    capsys.readouterr()
    # explicit settings that differ from the run's are refused, by option name
    code = train.main(["--resume", "--out", str(out), "--image-size", "64", "--seed", "3",
                       "--backbone", "resnet50"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert "--image-size 64 (recorded: 32)" in err and "--backbone 'resnet50'" in err
    assert "--seed" not in err  # given, but equal to the recorded seed
    # alone, it continues with the recorded settings (none of train.py's defaults)
    assert train.main(["--resume", "--out", str(out)]) == 0
    assert "stage bottleneck: already finished" in capsys.readouterr().out
    resumed = json.loads((out / "args.json").read_text())
    assert {k: v for k, v in resumed.items() if k != "resume"} == {
        k: v for k, v in recorded.items() if k != "resume"
    }
    assert (resumed["image_size"], resumed["weights"], resumed["seed"]) == (32, "none", 3)


def test_a_checkpoint_record_without_its_model_file_stops_the_run(tiny_sample, tmp_path,
                                                                  monkeypatch, capsys):  # fmt: skip
    out = tmp_path / "run"
    args = ["--data", str(tiny_sample), "--out", str(out), "--epochs", "2", "--weights", "none",
            *BOTTLENECK_TINY]  # fmt: skip
    with interrupted_after_first_epoch("bottleneck_visual"), pytest.raises(Interrupted):
        train.main(args)
    lost = out / "checkpoints" / "bottleneck_visual-epoch1.keras"
    lost.unlink()
    capsys.readouterr()
    assert train.main(["--resume", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert str(lost) in err and "--restart-stage bottleneck" in err
    assert not (out / "bottleneck_visual.keras").exists()  # nothing trained from scratch
    # restarting the stage deliberately trains it again from epoch 0
    assert train.main(["--resume", "--out", str(out), "--restart-stage", "bottleneck"]) == 0
    assert "checkpoints dropped, restarted from epoch 0" in capsys.readouterr().out
    history = json.loads((out / "history.json").read_text())
    assert len(history["bottleneck_visual"]["loss"]) == 2
    assert json.loads((out / "args.json").read_text())["restart_stages"] == ["bottleneck"]
    config = train.config_from_args(
        train.build_parser().parse_args(["--resume", "--out", str(out)])
    )
    assert config.restart_stages == []  # a flag of that command line, not restored later


KILL_CASES = {
    # stage: (options, the checkpoint record watched, the histories that must be complete);
    # the patch stages are killed in one run, test_kill_9_in_every_patch_stage_...
    "segment": (
        [*SEGMENT_TINY[:4], "--segment-epochs", "6", *SEGMENT_TINY[6:]],
        "segmenter",
        {"segmenter": "val_iou"},
    ),  # fmt: skip
}


def _train_command(*options: str) -> tuple[list[str], dict[str, str]]:
    """``python train.py OPTIONS`` in a fresh process, and its environment (the repo on the path)."""
    import sys
    from pathlib import Path

    script = Path(train.__file__)
    env = {**os.environ, "PYTHONPATH": str(script.parent)}
    return [sys.executable, str(script), *options], env


def _kill_9_after_first_epoch(command: list[str], env: dict[str, str], record) -> int:
    """Start ``command``, SIGKILL it once ``record`` (a checkpoint json) has a finished epoch.

    Returns the epochs the record holds after the kill.
    """
    import signal
    import subprocess
    import time

    process = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)  # fmt: skip
    deadline = time.monotonic() + 240
    try:
        while not (record.is_file() and json.loads(record.read_text())["epochs_done"] >= 1):
            assert process.poll() is None, f"train.py ended before {record.name} had an epoch"
            assert time.monotonic() < deadline, f"no epoch in {record.name} in 240 s"
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
    finally:
        process.wait(timeout=60)
    assert process.returncode == -signal.SIGKILL
    return json.loads(record.read_text())["epochs_done"]


@pytest.mark.slow
@pytest.mark.parametrize("stage", sorted(KILL_CASES))
def test_kill_9_mid_stage_then_resume_alone_loses_no_epoch(stage, tiny_sample, scene_sample,
                                                           tmp_path):  # fmt: skip
    """A real SIGKILL after the stage's first finished epoch; then ``--resume --out RUN`` alone.

    The resumed run ends with the histories and metrics of the same command run straight
    (deterministic mode, the default): each epoch's crops are drawn from (seed, epoch) alone.
    """
    import subprocess

    options, watched, histories = KILL_CASES[stage]
    data = scene_sample if stage == "segment" else tiny_sample
    epochs = int(options[options.index("--segment-epochs" if stage == "segment" else "--epochs")
                         + 1])  # fmt: skip
    out = tmp_path / "run"
    command, env = _train_command("--data", str(data), "--out", str(out), "--weights", "none",
                                  "--quiet", *options)  # fmt: skip
    done = _kill_9_after_first_epoch(command, env, out / "checkpoints" / f"{watched}.json")
    assert 1 <= done < epochs  # killed mid-stage
    assert not (out / f"{watched}.keras").exists()

    resume, _ = _train_command("--resume", "--out", str(out))
    resumed = subprocess.run(resume, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"{watched}: resuming after epoch" in resumed.stdout
    history = json.loads((out / "history.json").read_text())
    for name, key in histories.items():
        assert len(history[name][key]) == epochs  # every epoch, the killed run's included
    state = json.loads((out / "state.json").read_text())
    assert state["completed_stages"] == [stage]

    straight = tmp_path / "straight"
    assert train.main(["--data", str(data), "--out", str(straight), "--weights", "none", "--quiet",
                       *options]) == 0  # fmt: skip
    assert json.loads((straight / "history.json").read_text()) == history
    scores = {run: json.loads((run / "metrics.json").read_text()) for run in (out, straight)}
    for run in scores.values():
        for name in histories:
            run[name].pop("seconds", None)  # wall-clock times of the run, not its results
    assert scores[straight] == scores[out]


# epochs of the models killed (one per stage) and of the others, which only need to exist
# (the bottleneck's epochs are the quickest: more of them, so that the kill lands mid-stage)
PATCH_KILL_EPOCHS = {"bottleneck": 8, "autoencoder": 4, "safe-cnn": 1, "finetune": 4, "fuse": 4}
# stage: the checkpoint record watched before the SIGKILL
PATCH_KILL_TARGETS = {"bottleneck": "bottleneck_visual", "autoencoder": "autoencoder_visual",
                      "finetune": "finetune_visual", "fuse": "fusion_head"}  # fmt: skip


@pytest.mark.slow
def test_kill_9_in_every_patch_stage_then_resume_equals_an_uninterrupted_run(tiny_sample, tmp_path):
    """SIGKILL in each patch stage in turn, ``--resume --out RUN`` alone after each.

    The resumed run keeps every finished epoch and, in deterministic mode (the default), ends
    with the metrics and histories of the same command run without interruption: every random
    draw of a fit is seeded from (seed, model, epoch) (``checkpointing.fit_resumable``).
    """
    import subprocess

    epochs = [arg for stage, n in PATCH_KILL_EPOCHS.items() for arg in (f"--{stage}-epochs",
              str(n))]  # fmt: skip
    options = ["--data", str(tiny_sample), *PATCH_STAGES, *TINY, *epochs]
    killed = tmp_path / "killed"
    command, env = _train_command(*options, "--out", str(killed))
    resume, _ = _train_command("--resume", "--out", str(killed))
    for stage, watched in PATCH_KILL_TARGETS.items():
        record = killed / "checkpoints" / f"{watched}.json"
        done = _kill_9_after_first_epoch(command, env, record)
        assert 1 <= done < PATCH_KILL_EPOCHS[stage], stage  # killed mid-stage
        assert not (killed / f"{watched}.keras").exists()
        state = killed / "state.json"  # written once a first stage has finished
        finished = json.loads(state.read_text())["completed_stages"] if state.is_file() else []
        assert stage not in finished
        command = resume
    resumed = subprocess.run(resume, env=env, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "fusion_head: resuming after epoch" in resumed.stdout

    state = json.loads((killed / "state.json").read_text())
    assert state["completed_stages"] == ["bottleneck", "autoencoder", "finetune", "fuse"]
    history = json.loads((killed / "history.json").read_text())
    for name, stage in (("bottleneck_visual", "bottleneck"), ("bottleneck_thermal",
                        "bottleneck"), ("autoencoder_visual", "autoencoder"), ("autoencoder_thermal",
                        "autoencoder"), ("finetune_visual", "finetune"), ("finetune_thermal",
                        "finetune"), ("deepfusenet", "fuse")):  # fmt: skip
        assert len(history[name]["loss"]) == PATCH_KILL_EPOCHS[stage], name

    straight = tmp_path / "straight"
    assert train.main([*options, "--out", str(straight)]) == 0
    assert json.loads((straight / "history.json").read_text()) == history
    assert json.loads((straight / "metrics.json").read_text()) == json.loads(
        (killed / "metrics.json").read_text()
    )


def test_the_registration_a_datasets_windows_were_cut_with_reaches_run_json(tiny_sample, tmp_path):
    # a scene-built dataset (scene_patches --registration) keeps the reg.json in patches.json;
    # the window classifier's run.json must carry it, so its export and the runtime warp alike
    import shutil

    from tests.preprocessing.registration_cases import rig_document

    data = tmp_path / "data"
    shutil.copytree(tiny_sample, data)
    document = rig_document([[1.0, 0.0, -3.0], [0.0, 1.0, 2.0], [0.0, 0.0, 1.0]], (24, 32))
    manifest = {"window": 32, "label_region": 32, "registration": {"document": document}}
    (data / "patches.json").write_text(json.dumps(manifest))
    out = tmp_path / "run"
    assert train.main(["--data", str(data), "--out", str(out), "--epochs", "1",
                       "--weights", "none", *BOTTLENECK_TINY]) == 0  # fmt: skip
    assert json.loads((out / "run.json").read_text())["registration"] == document


def test_recipe_is_recorded_with_the_options_that_overrode_it(tiny_sample, tmp_path):
    from deepfusenet.training.precision import resolve_precision

    out = tmp_path / "thesis"
    assert train.main(["--data", str(tiny_sample), "--out", str(out), "--recipe", "thesis",
                       "--epochs", "1", "--weights", "none", *BOTTLENECK_TINY]) == 0  # fmt: skip
    run = json.loads((out / "run.json").read_text())
    recipe = run["recipe"]
    assert recipe["name"] == "thesis" and recipe["input_scaling"] == "unit"
    assert recipe["bottleneck"]["optimizer"] == "sgd" and recipe["bottleneck"]["epochs"] == 1
    assert recipe["bottleneck"]["batch_size"] == 8  # --batch-size 8 beat the listing's 16
    assert recipe["sources"]["batch_size"] == "--batch-size"
    assert recipe["sources"]["bottleneck_epochs"] == "--epochs or --bottleneck-epochs"
    assert (run["precision"], run["precision_requested"]) == ("fp32", "fp32")
    assert json.loads((out / "args.json").read_text())["recipe"] == "thesis"
    assert json.loads((out / "metrics.json").read_text())["bottleneck_visual"]["fit"] == {
        "epochs": 1, "epochs_trained": 1}  # fmt: skip

    out = tmp_path / "kit"  # the default recipe, precision auto
    assert train.main(["--data", str(tiny_sample), "--out", str(out), "--epochs", "2",
                       "--weights", "none", "--bottleneck-weight-decays", "1e-4", "1",
                       *BOTTLENECK_TINY]) == 0  # fmt: skip
    run = json.loads((out / "run.json").read_text())
    assert run["recipe"]["name"] == "kit" and run["recipe"]["head"] == "gap"
    assert run["precision_requested"] == "auto"
    assert run["precision"] == resolve_precision("auto")
    fit = json.loads((out / "metrics.json").read_text())["bottleneck_thermal"]["fit"]
    # 0: the probe start kept (the kit's heads start as the probe and compete as epoch 0)
    assert 0 <= fit["best_epoch"] <= 2 and fit["epochs_trained"] == 2
    # the weight decay chosen on val among the recipe's candidates, each one's score recorded
    candidates = fit["weight_decay_candidates"]
    assert [c["weight_decay"] for c in candidates] == [1e-4, 1.0]
    assert run["recipe"]["bottleneck"]["weight_decay_candidates"] == [1e-4, 1.0]
    assert fit["weight_decay"] in [c["weight_decay"] for c in candidates]
    assert fit["best_epoch"] == next(c["best_epoch"] for c in candidates
                                     if c["weight_decay"] == fit["weight_decay"])  # fmt: skip
    assert not list((out / "checkpoints").glob("*-best.*"))  # gone with the stage's checkpoints


def test_a_run_from_before_recipes_resumes_with_the_legacy_recipe(tiny_sample, tmp_path, capsys):
    out = tmp_path / "run"
    assert train.main(["--data", str(tiny_sample), "--out", str(out), "--recipe", "legacy",
                       "--epochs", "1", "--weights", "none", *BOTTLENECK_TINY]) == 0  # fmt: skip
    before = ("recipe", "head", "weight_decay", "label_smoothing", "patience", "fuse_last_block",
              "thesis_slips")  # fmt: skip
    args = json.loads((out / "args.json").read_text())
    (out / "args.json").write_text(json.dumps({k: v for k, v in args.items() if k not in before}))
    run = json.loads((out / "run.json").read_text())
    for key in ("recipe", "precision_requested"):
        run.pop(key)
    (out / "run.json").write_text(json.dumps(run))
    capsys.readouterr()
    assert train.main(["--resume", "--out", str(out)]) == 0  # not refused as a "kit" run
    assert "stage bottleneck: already finished" in capsys.readouterr().out
    assert json.loads((out / "args.json").read_text())["recipe"] == "legacy"
    assert train.main(["--resume", "--out", str(out), "--recipe", "kit"]) == 2
    assert "--recipe 'kit' (recorded: 'legacy')" in capsys.readouterr().err


@pytest.mark.parametrize(("flag", "value"), [([], None), (["--probe-init"], True),
                                              (["--no-probe-init"], False)])  # fmt: skip
def test_probe_init_option_reaches_the_config_and_the_recipe(tmp_path, flag, value):
    from deepfusenet.training.recipe import RecipeOptions, resolve_recipe

    args = train.build_parser().parse_args(["--data", str(tmp_path), "--out", str(tmp_path / "r"),
                                            *flag])  # fmt: skip
    config = train.config_from_args(args)
    assert config.probe_init is value
    recipe = resolve_recipe(config.recipe, RecipeOptions(init_from_probe=config.probe_init))
    assert recipe.init_from_probe is (True if value is None else value)  # the kit's default: on
