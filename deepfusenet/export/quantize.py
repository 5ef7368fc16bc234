"""Reduced-precision copies of an exported model, and how far they stray from float32.

- int8: onnxruntime's static quantisation in QDQ format (QuantizeLinear / DequantizeLinear pairs
  around each op), per-channel int8 weights, uint8 activations whose ranges are calibrated
  (MinMax) on real pairs fed by :class:`PairCalibrationReader`; the input preprocessing and the
  classification head stay float32 (:data:`KEEP_FLOAT`). The weights' range is the int8
  *scheme* (:data:`INT8_SCHEMES`): ``portable`` (the default) stores 7-bit weights
  (``reduce_range``, -64..63), which onnxruntime's and OpenVINO's u8 x s8 kernels compute
  exactly on every x86-64 CPU; ``vnni`` stores full-range 8-bit weights, exact only where the
  CPU has int8 dot products (VNNI or AMX, :data:`deepfusenet.runtime.hardware.INT8_DOT_FLAGS`):
  without them pairs of products are added in 16 bits and saturate. Dynamic quantisation is not
  offered: it made the two-stream VGG16 ~8x slower on this CPU (shared README).
- fp16: ``onnxruntime.transformers.float16`` with float32 inputs/outputs kept; worth keeping only
  where it is faster (measure with :func:`pairs_per_second`).

:func:`compare_probabilities` measures a copy against its reference (max / mean absolute
difference of the probabilities and top-1 agreement); ``export.py`` refuses copies below its
``--min-agreement``. TensorFlow-free. :func:`pair_feeds` loads dataset pairs the way the robot
runtime reads frames (``image_io`` + resize), so calibration sees what the robot sees.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import onnxruntime
from onnxruntime.quantization import (
    CalibrationDataReader,
    CalibrationMethod,
    QuantFormat,
    QuantType,
    quantize_static,
)
from onnxruntime.quantization.shape_inference import quant_pre_process

from deepfusenet.runtime import hardware, onnx_metadata
from deepfusenet.runtime.vegetation_runtime import to_model_input
from preprocessing.image_io import read_thermal, read_visual

Feeds = dict[str, np.ndarray]

# Node-name fragments kept in float32 by :func:`quantize_int8`: the in-graph input preprocessing
# (a 1x1 conv on raw pixels) and the classification / fusion head. Under 0.1 % of the FLOPs, they
# carried most of the int8 error on the two-stream VGG16 (bench_export: mean |diff| 0.0175 ->
# 0.0106, max 0.29 -> 0.05 on 64 test pairs). Keeping the streams' heads (``_feature_norm``,
# ``_fc``) float too raised the main job's random-init DeepFuseNet from 56.2 % to 93.8 % top-1
# agreement (AVX2 EPYC, portable; still refused) but lowered the ResNet50 stream of
# tests/deepfusenet/export/test_real_architectures.py from 100 % to 93.8 %: not adopted.
KEEP_FLOAT = ("preprocess", "fusion_", "predictions")

#: the int8 weight schemes: ``portable`` 7-bit weights (any x86-64 CPU), ``vnni`` full-range
#: 8-bit weights (only CPUs with VNNI or AMX). Written as ``deepfusenet.int8_scheme``.
INT8_SCHEMES = ("portable", "vnni")
DEFAULT_INT8_SCHEME = "portable"
#: the CPUs on which each scheme's int8 file computes what the export measured
INT8_TARGETS = {
    "portable": "any x86-64 CPU (7-bit weights)",
    "vnni": "x86-64 CPUs with VNNI or AMX (" + ", ".join(hardware.INT8_DOT_FLAGS[:-1])
    + " or " + hardware.INT8_DOT_FLAGS[-1] + ")",
}  # fmt: skip


def check_int8_scheme(scheme: str, source: str = "--int8-scheme") -> str:
    """``scheme`` if it is one of :data:`INT8_SCHEMES`.

    Raises
    ------
    ValueError
        Any other value (the message names ``source`` and the choices).
    """
    if scheme not in INT8_SCHEMES:
        raise ValueError(
            f"{source} must be one of {', '.join(INT8_SCHEMES)}, got {scheme!r}; use portable "
            "(7-bit weights, any x86-64 CPU) unless every target CPU has VNNI or AMX"
        )
    return scheme


@dataclass(frozen=True)
class Agreement:
    """How a candidate's probabilities compare with a reference's on the same ``n`` pairs."""

    n: int
    max_abs_diff: float
    mean_abs_diff: float
    top1_agreement: float

    def describe(self) -> str:
        """One line for the console."""
        agreeing = round(self.top1_agreement * self.n)
        return (
            f"max |diff| {self.max_abs_diff:.3g}, mean |diff| {self.mean_abs_diff:.3g}, "
            f"top-1 agreement {self.top1_agreement:.1%} ({agreeing}/{self.n})"
        )


def compare_probabilities(reference: np.ndarray, candidate: np.ndarray) -> Agreement:
    """Compare two ``(N, n_classes)`` probability arrays.

    Raises
    ------
    ValueError
        The arrays differ in shape or are empty.
    """
    reference, candidate = np.asarray(reference), np.asarray(candidate)
    if reference.shape != candidate.shape or reference.ndim != 2 or not len(reference):
        raise ValueError(
            f"cannot compare probabilities of shapes {reference.shape} and {candidate.shape}; "
            "expected two equal non-empty (N, n_classes) arrays"
        )
    diff = np.abs(reference.astype(np.float64) - candidate.astype(np.float64))
    agree = reference.argmax(axis=1) == candidate.argmax(axis=1)
    return Agreement(len(reference), float(diff.max()), float(diff.mean()), float(agree.mean()))


def accuracy(probabilities: np.ndarray, labels: np.ndarray) -> float:
    """Fraction of rows whose arg-max equals ``labels`` (N,)."""
    return float(np.mean(np.asarray(probabilities).argmax(axis=1) == np.asarray(labels)))


def pair_feeds(
    pairs: Sequence[Any], image_size: int, input_names: Sequence[str]
) -> tuple[Feeds, np.ndarray]:
    """Load dataset pairs into model inputs.

    Parameters
    ----------
    pairs : ``deepfusenet.data.dataset.Pair`` objects (``visual``, ``thermal`` paths, ``label``)
    image_size : the model's side ``S``
    input_names : which inputs to fill (``visual`` and/or ``thermal``)

    Returns
    -------
    feeds : {name: (N, S, S, 3) float32 raw 0-255}
    labels : (N,) int64
    """
    readers = {"visual": lambda pair: read_visual(pair.visual)}
    readers["thermal"] = lambda pair: read_thermal(pair.thermal)
    feeds = {
        name: np.concatenate([to_model_input(readers[name](p), image_size, name) for p in pairs])
        for name in input_names
    }
    return feeds, np.asarray([p.label for p in pairs], dtype=np.int64)


def generated_feeds(n: int, image_size: int, input_names: Sequence[str], seed: int = 0) -> Feeds:
    """``n`` pairs of uniform random pixels 0-255 (when no dataset is at hand)."""
    rng = np.random.default_rng(seed)
    shape = (n, image_size, image_size, 3)
    return {name: rng.uniform(0.0, 255.0, shape).astype(np.float32) for name in input_names}


def batches(feeds: Mapping[str, np.ndarray], batch_size: int) -> list[Feeds]:
    """Split feeds into consecutive batches of at most ``batch_size`` pairs."""
    total = len(next(iter(feeds.values())))
    return [
        {name: array[start : start + batch_size] for name, array in feeds.items()}
        for start in range(0, total, batch_size)
    ]


def run_session(
    session: onnxruntime.InferenceSession, feeds: Mapping[str, np.ndarray], batch_size: int = 8
) -> np.ndarray:
    """Run an onnxruntime session over feeds in batches; (N, n_classes) float32."""
    output = session.get_outputs()[0].name
    return np.concatenate([session.run([output], chunk)[0] for chunk in batches(feeds, batch_size)])


def load_session(path: str | Path, threads: int | None = None) -> onnxruntime.InferenceSession:
    """An onnxruntime CPU session for ``path`` (``threads`` intra-op threads, default all);
    :func:`deepfusenet.runtime.onnx_metadata.load_session`, which raises ValueError naming the file."""
    return onnx_metadata.load_session(path, threads=threads)


class PairCalibrationReader(CalibrationDataReader):
    """Feeds calibration batches to ``quantize_static`` (one ``{name: (B, S, S, 3)}`` per call).

    Parameters
    ----------
    feeds : {input name: (N, S, S, 3) float32} calibration pairs
    batch_size : pairs per calibration batch
    """

    def __init__(self, feeds: Mapping[str, np.ndarray], batch_size: int = 1) -> None:
        if not feeds or not len(next(iter(feeds.values()))):
            raise ValueError("calibration needs at least one pair; got none")
        self._batches = batches(feeds, batch_size)
        self._position = 0

    def __len__(self) -> int:
        return len(self._batches)

    def get_next(self) -> Feeds | None:
        """The next batch, or None when all were given."""
        if self._position >= len(self._batches):
            return None
        batch = self._batches[self._position]
        self._position += 1
        return batch

    def rewind(self) -> None:
        """Start again from the first batch."""
        self._position = 0


#: the metadata keys of an int8 file's scheme, beside (not inside) ``deepfusenet.extra``
INT8_SCHEME_KEY = onnx_metadata.PREFIX + "int8_scheme"
INT8_TARGETS_KEY = onnx_metadata.PREFIX + "int8_targets"
INT8_CHECKED_ON_KEY = onnx_metadata.PREFIX + "int8_checked_on"


def write_int8_scheme(model_proto: onnx.ModelProto, scheme: str, cpu: hardware.Cpu) -> None:
    """Record the int8 scheme in ``model_proto``: ``deepfusenet.int8_scheme`` (``portable`` /
    ``vnni``), ``deepfusenet.int8_targets`` (:data:`INT8_TARGETS`) and
    ``deepfusenet.int8_checked_on`` (``cpu.line()``, where the agreement was measured).

    They are not :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo` fields, so
    :func:`~deepfusenet.runtime.onnx_metadata.write_metadata` drops them: call this last.
    """
    check_int8_scheme(scheme, "write_int8_scheme(scheme=...)")
    facts = {
        INT8_SCHEME_KEY: scheme,
        INT8_TARGETS_KEY: INT8_TARGETS[scheme],
        INT8_CHECKED_ON_KEY: cpu.line(),
    }
    kept = [(p.key, p.value) for p in model_proto.metadata_props if p.key not in facts]
    del model_proto.metadata_props[:]
    for key, value in [*kept, *facts.items()]:
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = key, value


def int8_scheme_note(scheme: str, cpu: hardware.Cpu) -> str:
    """What an int8 agreement measured on ``cpu`` with ``scheme`` says about other CPUs.

    One sentence for the gate's line and its refusal: the CPU it was measured on, and whether
    the figure holds on the scheme's targets (:data:`INT8_TARGETS`).
    """
    check_int8_scheme(scheme, "int8_scheme_note(scheme=...)")
    here = f"measured on this CPU: {cpu.line()}"
    if scheme == "portable":
        return (
            f"int8 scheme portable (7-bit weights), {here}; 7-bit weights compute the same on "
            "every x86-64 CPU, so this agreement holds on any of them (the runtime re-checks "
            "the stored pairs at open)"
        )
    if cpu.int8_dot:
        dots = ", ".join(flag for flag in hardware.INT8_DOT_FLAGS if cpu.has(flag))
        return (
            f"int8 scheme vnni (full-range 8-bit weights), {here} (int8 dot products: {dots}); "
            f"the agreement holds on {INT8_TARGETS['vnni']}; on a CPU without them these "
            "weights saturate (the runtime re-checks the stored pairs at open)"
        )
    missing = ", ".join(cpu.missing(hardware.INT8_DOT_FLAGS))
    return (
        f"int8 scheme vnni (full-range 8-bit weights), {here}; this CPU lacks VNNI/AMX "
        f"(missing: {missing}), so full-range weights saturate here; the agreement measured "
        "here does not hold for the VNNI target either way: export on the target, or use "
        "--int8-scheme portable"
    )


def quantize_int8(
    fp32_path: str | Path,
    out_path: str | Path,
    calibration: Mapping[str, np.ndarray],
    *,
    per_channel: bool = True,
    calibration_batch_size: int = 1,
    keep_float: Sequence[str] = KEEP_FLOAT,
    scheme: str = DEFAULT_INT8_SCHEME,
) -> None:
    """Static QDQ int8 quantisation of a float32 ONNX model.

    Parameters
    ----------
    fp32_path : the float32 model (with DeepFuseNet metadata)
    out_path : where to write the int8 model (the caller makes it atomic)
    calibration : {input name: (N, S, S, 3) float32} pairs whose activation ranges set the scales
    per_channel : one weight scale per output channel (recommended for convolutions)
    calibration_batch_size : pairs per calibration batch
    keep_float : nodes whose name contains any of these stay float32 (default :data:`KEEP_FLOAT`)
    scheme : ``"portable"`` (7-bit weights, ``reduce_range=True``: exact on any x86-64 CPU) or
        ``"vnni"`` (full-range 8-bit weights: only for CPUs with VNNI or AMX)

    Raises
    ------
    ValueError
        ``scheme`` is not one of :data:`INT8_SCHEMES`.

    Notes
    -----
    The graph is first run through ``quant_pre_process`` (shape inference + graph optimisation),
    as onnxruntime recommends; metadata is copied over from ``fp32_path``.
    """
    check_int8_scheme(scheme, "quantize_int8(scheme=...)")
    with tempfile.TemporaryDirectory(dir=Path(out_path).parent) as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        quant_pre_process(str(fp32_path), str(prepared), skip_symbolic_shape=True)
        graph = onnx.load(str(prepared), load_external_data=False).graph
        excluded = [n.name for n in graph.node if any(part in n.name for part in keep_float)]
        quantize_static(
            str(prepared),
            str(out_path),
            PairCalibrationReader(calibration, calibration_batch_size),
            quant_format=QuantFormat.QDQ,
            per_channel=per_channel,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax,
            nodes_to_exclude=excluded,
            reduce_range=scheme == "portable",
        )
    source = onnx.load(str(fp32_path), load_external_data=False)
    quantized = onnx.load(str(out_path))
    _copy_metadata(source, quantized)
    onnx.save(quantized, str(out_path))


def convert_fp16(fp32_model: onnx.ModelProto) -> onnx.ModelProto:
    """A float16 copy whose inputs and outputs stay float32 (casts at the boundary)."""
    from onnxruntime.transformers.float16 import convert_float_to_float16

    converted = convert_float_to_float16(fp32_model, keep_io_types=True)
    _copy_metadata(fp32_model, converted)
    return converted


def _copy_metadata(source: onnx.ModelProto, target: onnx.ModelProto) -> None:
    del target.metadata_props[:]
    for entry in source.metadata_props:
        copy = target.metadata_props.add()
        copy.key, copy.value = entry.key, entry.value


def pairs_per_second(
    session: onnxruntime.InferenceSession,
    feeds: Mapping[str, np.ndarray],
    *,
    batch_size: int,
    min_seconds: float = 1.0,
    min_repeats: int = 3,
) -> float:
    """Throughput of a session on one batch of ``batch_size`` pairs (tiled from ``feeds``).

    One warm-up call, then repeated calls until both ``min_repeats`` calls and ``min_seconds``
    have passed; returns pairs per second (the median call's).
    """
    total = len(next(iter(feeds.values())))
    index = np.arange(batch_size) % total
    batch = {name: np.ascontiguousarray(array[index]) for name, array in feeds.items()}
    output = session.get_outputs()[0].name
    session.run([output], batch)
    times: list[float] = []
    started = time.perf_counter()
    while len(times) < min_repeats or time.perf_counter() - started < min_seconds:
        tick = time.perf_counter()
        session.run([output], batch)
        times.append(time.perf_counter() - tick)
    return batch_size / float(np.median(times))
