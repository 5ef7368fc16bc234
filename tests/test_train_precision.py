"""Precision chosen by the CPU (faked both ways), and changed on --resume for stages not begun."""

from __future__ import annotations

import json

import pytest
from simulated_kill import Interrupted, interrupted_after_first_epoch

import train
from deepfusenet.runtime.hardware import CPUINFO_ENV

AMX = "model name\t: Fake Xeon\nflags\t\t: fpu avx2 fma avx512f avx512_vnni amx_tile amx_bf16\n"
AVX2 = "model name\t: Fake EPYC\nflags\t\t: fpu avx2 fma\n"
SEGMENT_TINY = ["--stages", "segment", "--weights", "none", "--segment-epochs", "2",
                "--segment-steps", "2", "--crop", "16", "--segment-batch-size", "4",
                "--encoder-blocks", "1", "--freeze-blocks", "0", "--segmenter-arch", "vgg16",
                "--quiet"]  # fmt: skip
BOTTLENECK_TINY = ["--stages", "bottleneck", "--weights", "none", "--image-size", "32",
                   "--batch-size", "8", "--epochs", "1", "--quiet"]  # fmt: skip


@pytest.fixture(scope="module")
def scene_sample(tmp_path_factory):
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("scenes") / "plants18"
    return generate_sample(root, patch_size=16, train=1, val=1, test=1, n_scenes=3,
                           scene_shape=(32, 64), n_donuts=0)  # fmt: skip


@pytest.fixture(scope="module")
def tiny_sample(tmp_path_factory):
    from plants18.generate import generate_sample

    root = tmp_path_factory.mktemp("data") / "plants18"
    return generate_sample(root, patch_size=32, train=2, val=1, test=1, n_scenes=0, n_donuts=0)


def fake_cpu(tmp_path, monkeypatch, text: str) -> None:
    path = tmp_path / "cpuinfo"
    path.write_text(text)
    monkeypatch.setenv(CPUINFO_ENV, str(path))


@pytest.mark.parametrize(("cpuinfo", "expected"), [(AVX2, "fp32"), (AMX, "bf16")])
def test_segment_precision_defaults_to_auto_and_follows_the_cpu(cpuinfo, expected, tmp_path,
                                                                 monkeypatch):  # fmt: skip
    from deepfusenet.training.trainer import Training

    fake_cpu(tmp_path, monkeypatch, cpuinfo)
    args = train.build_parser().parse_args(["--data", str(tmp_path), "--out", str(tmp_path / "r")])
    assert args.segment_precision == "auto"
    config = train.config_from_args(args)
    assert config.segment_precision == "auto"
    resolved = Training._resolve_precision.__get__(_Stub(config))("auto")
    assert resolved == expected


class _Stub:
    """Just what Training._resolve_precision reads."""

    def __init__(self, config):
        from deepfusenet.training.run_folder import RunFolder

        self.config = config
        self.run = RunFolder(config.out)


def test_run_json_records_the_cpu_and_each_stages_precision(tiny_sample, tmp_path, monkeypatch,
                                                            capsys):  # fmt: skip
    fake_cpu(tmp_path, monkeypatch, AVX2)
    out = tmp_path / "run"
    assert train.main(["--data", str(tiny_sample), "--out", str(out), *BOTTLENECK_TINY]) == 0
    log = capsys.readouterr().out
    assert "cpu: Fake EPYC [AVX2" in log and "auto means fp32" in log
    run = json.loads((out / "run.json").read_text())
    assert run["hardware"]["cpu"] == "Fake EPYC" and run["hardware"]["cpu_class"] == "AVX2"
    assert run["hardware"]["flags"] == ["avx2", "fma"]
    assert run["stage_precisions"] == {"bottleneck": "fp32"}
    assert (run["precision"], run["precision_requested"]) == ("fp32", "auto")

    # a precision change on resume: accepted (nothing not finished began), the finished stage
    # keeps the precision it trained in, args.json takes the new request
    assert train.main(["--resume", "--out", str(out), "--precision", "bf16"]) == 0
    assert "--precision auto -> bf16" in capsys.readouterr().out
    run = json.loads((out / "run.json").read_text())
    assert run["stage_precisions"] == {"bottleneck": "fp32"}
    assert json.loads((out / "args.json").read_text())["precision"] == "bf16"


def test_resume_changes_the_segment_precision_only_of_a_stage_not_begun(scene_sample, tmp_path,
                                                                        monkeypatch, capsys):  # fmt: skip
    fake_cpu(tmp_path, monkeypatch, AMX)  # auto would be bf16 here; fp32 is asked for
    out = tmp_path / "run"
    args = ["--data", str(scene_sample), "--out", str(out), *SEGMENT_TINY]
    with interrupted_after_first_epoch("segmenter"), pytest.raises(Interrupted):
        train.main([*args, "--segment-precision", "fp32"])
    capsys.readouterr()

    # the stage began in fp32: another precision is refused, naming the stage and the way out
    assert train.main(["--resume", "--out", str(out), "--segment-precision", "bf16"]) == 2
    err = capsys.readouterr().err
    assert "--segment-precision 'bf16' (recorded: 'fp32')" in err
    assert "stage segment already began" in err and "--restart-stage segment" in err
    assert json.loads((out / "checkpoints" / "segmenter.json").read_text())["epochs_done"] == 1

    # restarted, the stage takes the new precision, and run.json says so
    restart = ["--resume", "--out", str(out), "--segment-precision", "bf16"]
    assert train.main([*restart, "--restart-stage", "segment"]) == 0
    log = capsys.readouterr().out
    assert "--segment-precision fp32 -> bf16" in log and "restarted from epoch 0" in log
    run = json.loads((out / "run.json").read_text())
    assert run["segment_precision"] == "bf16" and run["segment_precision_requested"] == "bf16"
    assert run["stage_precisions"] == {"segment": "bf16"}
    assert run["hardware"]["cpu_class"] == "AMX"
    assert len(json.loads((out / "history.json").read_text())["segmenter"]["val_iou"]) == 2
