"""python -m deepfusenet.doctor: the CPU, the versions, the kit's choices (faked CPUs both ways)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from deepfusenet import doctor
from deepfusenet.runtime import micro_benchmark
from deepfusenet.runtime.hardware import CPUINFO_ENV, read_cpu

AMX = "model name\t: Fake Xeon\nflags\t\t: fpu avx2 fma avx512f avx512_vnni amx_tile amx_bf16 amx_int8\n"
AVX2 = "model name\t: Fake EPYC\nflags\t\t: fpu avx2 fma\n"


@pytest.mark.parametrize(
    ("cpuinfo", "cpu_class", "training", "int8_text"),
    [
        (AVX2, "AVX2", "fp32", "saturate here"),
        (AMX, "AMX", "bf16", "also exact here"),
    ],
)
def test_choices_follow_the_cpu(cpuinfo, cpu_class, training, int8_text, tmp_path, monkeypatch,
                                capsys):  # fmt: skip
    path = tmp_path / "cpuinfo"
    path.write_text(cpuinfo)
    monkeypatch.setenv(CPUINFO_ENV, str(path))
    assert doctor.main(["--json", "--no-bench"]) == 0
    values = json.loads(capsys.readouterr().out)
    assert values["hardware"]["cpu_class"] == cpu_class
    assert values["hardware"]["cpu"].startswith("Fake")
    assert f"--precision auto -> {training}" in values["choices"]["training"]["choice"]
    assert int8_text in values["choices"]["export"]["why"]
    assert values["packages"]["onnxruntime"] and values["benchmark"] is None
    assert doctor.main(["--no-bench"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("cpu: Fake") and f"[{cpu_class}:" in text and "why:" in text


def test_int8_exactness_sees_saturation_where_the_cpu_lacks_int8_dot_products():
    exactness = micro_benchmark.int8_exactness(n=64)
    assert exactness.seven_bit_max_error == 0  # the portable scheme's weights are exact anywhere
    if not read_cpu().int8_dot:  # documented: u8 x s8 pairs added in int16 saturate
        assert exactness.full_range_max_error > 0 and "SATURATES" in exactness.describe()


def test_the_micro_benchmark_times_fp32_and_int8():
    measured = micro_benchmark.onnxruntime_matmul(n=128, budget_s=0.05)
    assert [item.what.split()[1] for item in measured] == ["fp32", "int8"]
    assert all(item.gflops > 0 and item.seconds > 0 for item in measured)


def test_the_command_runs_in_a_fresh_interpreter():
    done = subprocess.run(
        [sys.executable, "-m", "deepfusenet.doctor", "--no-bench"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("cpu: ") and "export: --quantize int8" in done.stdout
