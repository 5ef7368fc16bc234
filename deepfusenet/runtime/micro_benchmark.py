"""Seconds-long measurements of what this CPU computes fast: matmul GFLOP/s in fp32, bf16, int8.

What ``python -m deepfusenet.doctor`` prints beside the CPU's flags, so that a bug report says
both what the CPU claims and what it does:

- **onnxruntime fp32** ``MatMul`` and **int8** ``MatMulInteger`` (uint8 activations x int8
  weights, the kernels a QDQ int8 export runs), both on one ``n x n`` product;
- **int8 exactness**: the same ``MatMulInteger`` on full-range weights (-128..127) and on 7-bit
  weights (-64..63), compared with the exact integer product. Without VNNI/AMX onnxruntime adds
  pairs of u8 x s8 products in 16 bits and saturates, which is why int8 exports default to
  7-bit weights (:mod:`deepfusenet.export.quantize`);
TensorFlow's fp32 / bf16 matmul (what training runs) is timed by :mod:`deepfusenet.doctor`, above
the runtime's floor; this module needs onnx + onnxruntime only.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Measurement:
    """One timed product: ``gflops`` = 2 n^3 / median seconds / 1e9."""

    what: str
    n: int
    seconds: float
    gflops: float

    def describe(self) -> str:
        return f"{self.what}: {self.gflops:.1f} GFLOP/s ({self.n}x{self.n}, {self.seconds * 1e3:.1f} ms)"


def median_seconds(
    call: Callable[[], object], budget_s: float = 1.0, min_repeats: int = 3
) -> float:
    """Median wall time of ``call`` after one warm-up, over ``budget_s`` (at least
    ``min_repeats`` calls)."""
    call()
    times: list[float] = []
    started = time.perf_counter()
    while len(times) < min_repeats or time.perf_counter() - started < budget_s:
        tick = time.perf_counter()
        call()
        times.append(time.perf_counter() - tick)
    return float(np.median(times))


def _onnx_session(op: str, a_type: int, b_type: int, out_type: int, threads: int | None):
    import onnx
    import onnxruntime
    from onnx import helper

    node = helper.make_node(op, ["a", "b"], ["y"])
    graph = helper.make_graph(
        [node],
        op,
        [
            helper.make_tensor_value_info("a", a_type, ["n", "k"]),
            helper.make_tensor_value_info("b", b_type, ["k", "m"]),
        ],
        [helper.make_tensor_value_info("y", out_type, ["n", "m"])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = min(model.ir_version, 9)
    onnx.checker.check_model(model)
    options = onnxruntime.SessionOptions()
    if threads:
        options.intra_op_num_threads = int(threads)
    return onnxruntime.InferenceSession(
        model.SerializeToString(), options, providers=["CPUExecutionProvider"]
    )


def onnxruntime_matmul(
    n: int = 1024, budget_s: float = 1.0, threads: int | None = None
) -> list[Measurement]:
    """onnxruntime fp32 ``MatMul`` and u8 x s8 ``MatMulInteger`` of ``n x n`` matrices."""
    from onnx import TensorProto

    rng = np.random.default_rng(0)
    results = []
    fp32 = _onnx_session("MatMul", TensorProto.FLOAT, TensorProto.FLOAT, TensorProto.FLOAT, threads)
    a = rng.standard_normal((n, n)).astype(np.float32)
    b = rng.standard_normal((n, n)).astype(np.float32)
    seconds = median_seconds(lambda: fp32.run(None, {"a": a, "b": b}), budget_s)
    results.append(Measurement("onnxruntime fp32 MatMul", n, seconds, 2 * n**3 / seconds / 1e9))
    int8 = _onnx_session(
        "MatMulInteger", TensorProto.UINT8, TensorProto.INT8, TensorProto.INT32, threads
    )
    qa = rng.integers(0, 256, (n, n), dtype=np.uint8)
    qb = rng.integers(-64, 64, (n, n), dtype=np.int8)
    seconds = median_seconds(lambda: int8.run(None, {"a": qa, "b": qb}), budget_s)
    results.append(
        Measurement(
            "onnxruntime int8 MatMulInteger (u8 x s8)", n, seconds, 2 * n**3 / seconds / 1e9
        )
    )
    return results


@dataclass(frozen=True)
class Int8Exactness:
    """How far onnxruntime's u8 x s8 product strays from the exact one, per weight range.

    Attributes
    ----------
    full_range_max_error : max |error| with weights -128..127 (0: exact, no saturation)
    full_range_wrong : share of output entries that differ
    seven_bit_max_error : max |error| with weights -64..63 (the ``portable`` int8 scheme)
    """

    full_range_max_error: int
    full_range_wrong: float
    seven_bit_max_error: int

    def describe(self) -> str:
        full = (
            "exact"
            if self.full_range_max_error == 0
            else f"SATURATES ({self.full_range_wrong:.1%} of entries wrong, max error "
            f"{self.full_range_max_error})"
        )
        seven = (
            "exact" if self.seven_bit_max_error == 0 else f"max error {self.seven_bit_max_error}"
        )
        return f"int8 u8 x s8 products: full-range weights {full}; 7-bit weights {seven}"


def int8_exactness(n: int = 256, threads: int | None = None) -> Int8Exactness:
    """Run onnxruntime's ``MatMulInteger`` on extreme u8 x s8 inputs and compare with NumPy's
    exact int64 product: large activations times large weights of one sign, the case in which
    adding two products in int16 overflows (255 * 127 * 2 > 32767)."""
    from onnx import TensorProto

    session = _onnx_session(
        "MatMulInteger", TensorProto.UINT8, TensorProto.INT8, TensorProto.INT32, threads
    )
    rng = np.random.default_rng(1)
    a = rng.integers(200, 256, (n, n), dtype=np.uint8)

    def max_error(low: int, high: int) -> tuple[int, float]:
        b = rng.integers(low, high + 1, (n, n), dtype=np.int8)
        (got,) = session.run(None, {"a": a, "b": b})
        exact = a.astype(np.int64) @ b.astype(np.int64)
        error = np.abs(got.astype(np.int64) - exact)
        return int(error.max()), float((error > 0).mean())

    full, wrong = max_error(100, 127)
    seven, _ = max_error(50, 63)
    return Int8Exactness(full, wrong, seven)
