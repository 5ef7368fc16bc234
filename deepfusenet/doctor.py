"""``python -m deepfusenet.doctor``: what to paste into a bug report.

Prints this machine's CPU (model, the flags that decide precision and int8: AVX2, AVX-512,
VNNI, AVX512-BF16, AMX), cores and memory; the versions of TensorFlow, Keras, onnxruntime,
OpenVINO, OpenCV and NumPy; what the kit would choose here for training (``--precision auto``),
the runtime (``--engine auto``) and the export (the int8 scheme), each with its reason; and a
~10-second micro-benchmark (:mod:`deepfusenet.runtime.micro_benchmark`: onnxruntime fp32 and
int8 matmul GFLOP/s, whether full-range int8 saturates here; TensorFlow fp32 and bf16 matmul).

``--json`` prints the same as one JSON object; ``--no-bench`` skips the timings (a second).
Exit 0 always: the doctor describes, it does not judge.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
from importlib.metadata import PackageNotFoundError, version
from typing import Any

from deepfusenet.runtime import micro_benchmark
from deepfusenet.runtime.hardware import INT8_DOT_FLAGS, Cpu, read_cpu

#: distribution names whose versions are reported (the first installed of each group)
PACKAGES = (
    ("TensorFlow", ("tensorflow-cpu", "tensorflow")),
    ("Keras", ("keras",)),
    ("onnxruntime", ("onnxruntime", "onnxruntime-openvino")),
    ("OpenVINO", ("openvino",)),
    ("OpenCV", ("opencv-python-headless", "opencv-python", "opencv-contrib-python-headless")),
    ("NumPy", ("numpy",)),
    ("tf2onnx", ("tf2onnx",)),
)


def package_versions() -> dict[str, str | None]:
    """``{name: version or None (not installed)}`` of :data:`PACKAGES`, without importing them."""
    found: dict[str, str | None] = {}
    for name, distributions in PACKAGES:
        found[name] = None
        for distribution in distributions:
            try:
                found[name] = version(distribution)
                break
            except PackageNotFoundError:
                continue
    return found


def choices(cpu: Cpu) -> dict[str, dict[str, str]]:
    """What the kit picks on ``cpu`` for training, the runtime and the export, and why."""
    from deepfusenet.runtime import engines
    from deepfusenet.training.precision import resolve_precision

    training = resolve_precision("auto", cpu.source)
    training_why = (
        "AMX bf16 units (amx_bf16): bf16 trained ~8x faster than fp32 on such a CPU"
        if training == "bf16"
        else "no AMX (amx_bf16): bf16 is emulated and trained at 0.09x fp32 on an AVX2 EPYC"
    )
    measured = ["onnxruntime fp32 and int8 (the file given and the one beside it)"]
    if engines.openvino_installed():
        measured.append("OpenVINO fp32" + (" and bf16" if cpu.bf16_units else ""))
        runtime_why = (
            "OpenVINO bf16 only where the CPU has bf16 units (avx512_bf16, amx_bf16)"
            if not cpu.bf16_units
            else "this CPU has bf16 units, so OpenVINO bf16 is a candidate"
        )
    else:
        runtime_why = "openvino is not installed (pip install '.[openvino]'): onnxruntime only"
    int8_note = (
        "an int8 file passes parity here only with 7-bit weights (portable) or on VNNI/AMX"
        if not cpu.int8_dot
        else "int8 files of either scheme are exact here"
    )
    if cpu.int8_dot:
        int8_why = (
            "portable (7-bit weights) by default, safe on every x86-64 CPU; this CPU has int8 dot "
            "products, so --int8-scheme vnni (full-range weights) is also exact here"
        )
    else:
        missing = ", ".join(INT8_DOT_FLAGS)
        int8_why = (
            f"portable (7-bit weights): this CPU lacks {missing}, so full-range int8 weights "
            "(--int8-scheme vnni) saturate here"
        )
    return {
        "training": {
            "choice": f"--precision auto -> {training}, --segment-precision auto -> {training}",
            "why": training_why,
        },
        "runtime": {
            "choice": "--engine auto -> the fastest of " + ", ".join(measured) + " that passes "
            "parity on the export's stored pairs, measured at the file's first open and cached",
            "why": f"{runtime_why}; {int8_note}",
        },
        "export": {"choice": "--quantize int8 -> --int8-scheme portable", "why": int8_why},
    }


def tensorflow_matmul(n: int = 1024, budget_s: float = 1.0) -> list[micro_benchmark.Measurement]:
    """TensorFlow fp32 and bfloat16 ``matmul`` of ``n x n`` matrices (imports TensorFlow)."""
    import numpy as np
    import tensorflow as tf

    rng = np.random.default_rng(2)
    results = []
    for name, dtype in (("fp32", tf.float32), ("bf16", tf.bfloat16)):
        a = tf.constant(rng.standard_normal((n, n)), dtype=dtype)
        b = tf.constant(rng.standard_normal((n, n)), dtype=dtype)
        product = tf.function(lambda a=a, b=b: tf.linalg.matmul(a, b))
        seconds = micro_benchmark.median_seconds(
            lambda product=product: product().numpy(), budget_s
        )
        results.append(
            micro_benchmark.Measurement(
                f"TensorFlow {name} matmul", n, seconds, 2 * n**3 / seconds / 1e9
            )
        )
    return results


def benchmark(budget_s: float = 1.0) -> dict[str, Any]:
    """The micro-benchmark's figures (about 10 s at the default budget per measurement)."""
    import os

    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    measured = micro_benchmark.onnxruntime_matmul(budget_s=budget_s)
    exactness = micro_benchmark.int8_exactness()
    try:
        measured += tensorflow_matmul(budget_s=budget_s)
    except ImportError as error:
        print(f"doctor: TensorFlow matmul not timed ({error})", file=sys.stderr)
    by_name = {item.what: item.gflops for item in measured}
    tf_fp32, tf_bf16 = by_name.get("TensorFlow fp32 matmul"), by_name.get("TensorFlow bf16 matmul")
    ort_fp32 = by_name["onnxruntime fp32 MatMul"]
    ort_int8 = by_name["onnxruntime int8 MatMulInteger (u8 x s8)"]
    return {
        "measurements": [item.__dict__ for item in measured],
        "lines": [item.describe() for item in measured],
        "int8_exactness": exactness.__dict__,
        "int8_line": exactness.describe(),
        "int8_vs_fp32": round(ort_int8 / ort_fp32, 2),
        "bf16_vs_fp32": None if not (tf_fp32 and tf_bf16) else round(tf_bf16 / tf_fp32, 2),
    }


def report(run_benchmark: bool = True) -> dict[str, Any]:
    """Everything the doctor prints, as one JSON-ready object."""
    cpu = read_cpu()
    return {
        "hardware": cpu.block(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": package_versions(),
        "choices": choices(cpu),
        "benchmark": benchmark() if run_benchmark else None,
    }


def format_report(values: dict[str, Any]) -> str:
    """The report as text for the console."""
    hardware = values["hardware"]
    lines = [
        f"cpu: {hardware['line']}",
        f"  flags that matter: {' '.join(hardware['flags']) or 'none'}",
        f"  int8 dot products (VNNI/AMX): {'yes' if hardware['int8_dot_product'] else 'no'}; "
        f"native bf16 (AMX): {'yes' if hardware['native_bf16'] else 'no'}",
        f"python {values['python']} on {values['platform']}",
        "packages: "
        + ", ".join(
            f"{name} {found or 'not installed'}" for name, found in values["packages"].items()
        ),
    ]
    for part, choice in values["choices"].items():
        lines.append(f"{part}: {choice['choice']}")
        lines.append(f"  why: {choice['why']}")
    bench = values["benchmark"]
    if bench is not None:
        lines.append("micro-benchmark (this machine, now):")
        lines += [f"  {line}" for line in bench["lines"]]
        lines.append(f"  {bench['int8_line']}")
        lines.append(f"  int8 / fp32 (onnxruntime): {bench['int8_vs_fp32']}x")
        if bench["bf16_vs_fp32"] is not None:
            lines.append(f"  bf16 / fp32 (TensorFlow): {bench['bf16_vs_fp32']}x")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.doctor",
        description="What this machine is and what the kit would choose on it (paste into a "
        "bug report).",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--no-bench", action="store_true", help="skip the ~10 s micro-benchmark")
    args = parser.parse_args(argv)
    values = report(run_benchmark=not args.no_bench)
    print(json.dumps(values, indent=2) if args.json else format_report(values))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
