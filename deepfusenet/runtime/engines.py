"""Inference engines for the runtime: onnxruntime (the default) and OpenVINO, both reading the export's ``.onnx``.

``open_engine`` returns a session object with the three methods the runtime uses of an
``onnxruntime.InferenceSession`` (``get_modelmeta``, ``get_inputs``, ``run``), so
:class:`~deepfusenet.runtime.vegetation_runtime.VegetationRuntime` and
:class:`~deepfusenet.runtime.dense_inference.DenseRuntime` run on either engine unchanged.

``auto`` picks OpenVINO where it is installed (``pip install ".[openvino]"``) and the CPU has
native bf16 or int8 matrix units (``/proc/cpuinfo`` flags :data:`MATRIX_UNIT_FLAGS`), in bf16;
onnxruntime fp32 elsewhere. Any precision other than onnxruntime fp32 is checked on its first
``run`` against onnxruntime fp32 on the same inputs (top-1 agreement >= :data:`MIN_TOP1_AGREEMENT`
for classifiers, pixel agreement >= :data:`MIN_PIXEL_AGREEMENT` for a dense segmenter): an explicit
choice that misses the bar raises ValueError naming engine and precision; ``auto`` falls back to
onnxruntime fp32, printing one line and recording it (:attr:`EngineReport.fallback`).

Neither engine is imported at import time; nothing here imports TensorFlow.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ENGINES = ("auto", "onnxruntime", "openvino")
PRECISIONS = ("fp32", "bf16")
MATRIX_UNIT_FLAGS = ("amx_bf16", "avx512_bf16", "amx_int8", "avx512_vnni")
MIN_TOP1_AGREEMENT = 0.99
MIN_PIXEL_AGREEMENT = 0.995
DEFAULT_CACHE_DIR = Path.home() / ".cache" / "deepfusenet" / "openvino"
_OPENVINO_HINT = {"fp32": "f32", "bf16": "bf16"}


@dataclass
class EngineReport:
    """Which engine runs the model and why; goes into ``timing.json``'s summary.

    Attributes
    ----------
    engine : ``"onnxruntime"`` or ``"openvino"`` (the one running now, after any fallback)
    engine_precision : ``"fp32"`` or ``"bf16"``
    startup_s : seconds to load (and for OpenVINO compile, or read from its cache) the model
    reason : why this engine was chosen (``auto``'s reasoning, or "requested")
    requested : the ``--engine`` asked for
    parity : the first-use parity check's result line, or None when none was needed (yet)
    fallback : the line saying why ``auto`` fell back to onnxruntime fp32, or None
    """

    engine: str
    engine_precision: str
    startup_s: float
    reason: str
    requested: str = "onnxruntime"
    parity: str | None = None
    fallback: str | None = None

    def summary(self) -> dict[str, Any]:
        """The ``timing.json`` summary keys (``docs/formats.md``)."""
        values = asdict(self)
        return {
            "engine": values["engine"],
            "engine_precision": values["engine_precision"],
            "startup_s": values["startup_s"],
            "engine_requested": values["requested"],
            "engine_reason": values["reason"],
            "engine_parity": values["parity"],
            "engine_fallback": values["fallback"],
        }


def cpu_flags(path: str | Path = "/proc/cpuinfo") -> set[str]:
    """The CPU feature flags of ``path`` (empty where the file is absent, e.g. not Linux)."""
    try:
        text = Path(path).read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def openvino_installed() -> bool:
    """Whether the ``openvino`` package can be imported (without importing it)."""
    return importlib.util.find_spec("openvino") is not None


def resolve_engine(
    engine: str = "onnxruntime",
    precision: str | None = None,
    *,
    flags: set[str] | None = None,
    have_openvino: bool | None = None,
) -> tuple[str, str, str]:
    """The ``(engine, precision, reason)`` that ``engine`` / ``precision`` ask for on this machine.

    Parameters
    ----------
    engine : one of :data:`ENGINES`
    precision : one of :data:`PRECISIONS`, or None for the engine's default (onnxruntime fp32;
        OpenVINO bf16 on a CPU with matrix units, else fp32)
    flags, have_openvino : the CPU flags and OpenVINO presence (default: this machine's)

    Raises
    ------
    ValueError
        An unknown engine or precision; ``openvino`` asked for but not installed; bf16 on onnxruntime.
    """
    if engine not in ENGINES:
        raise ValueError(f"--engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if precision is not None and precision not in PRECISIONS:
        raise ValueError(
            f"--engine-precision {precision!r}: expected one of {', '.join(PRECISIONS)}"
        )
    flags = cpu_flags() if flags is None else flags
    have_openvino = openvino_installed() if have_openvino is None else have_openvino
    units = sorted(set(MATRIX_UNIT_FLAGS) & flags)
    if engine == "auto":
        if not have_openvino:
            engine, reason = (
                "onnxruntime",
                "auto: openvino is not installed (pip install '.[openvino]')",
            )
        elif not units:
            engine, reason = "onnxruntime", "auto: the CPU has no bf16/int8 matrix units"
        else:
            engine, reason = "openvino", f"auto: openvino installed, CPU has {', '.join(units)}"
        if engine == "onnxruntime" and precision == "bf16":
            reason += "; bf16 needs openvino, running fp32"
            precision = "fp32"
    else:
        reason = "requested"
    if engine == "onnxruntime":
        if precision == "bf16":
            raise ValueError(
                "--engine onnxruntime runs fp32 only; use --engine openvino for bf16 "
                "(an int8 export is chosen by its file, not by --engine-precision)"
            )
        return "onnxruntime", "fp32", reason
    if not have_openvino:
        raise ValueError("--engine openvino: openvino is not installed; pip install '.[openvino]'")
    if precision is None:
        bf16_units = {"amx_bf16", "avx512_bf16"} & flags
        precision = "bf16" if bf16_units else "fp32"
    return "openvino", precision, reason


class _Input:
    def __init__(self, name: str) -> None:
        self.name = name


class _Meta:
    def __init__(self, props: dict[str, str]) -> None:
        self.custom_metadata_map = props


class OpenVinoSession:
    """An ``.onnx`` file compiled by OpenVINO for the CPU, with the session methods the runtime uses.

    Parameters
    ----------
    path : the ``.onnx`` file
    precision : ``"fp32"`` or ``"bf16"`` (OpenVINO's ``INFERENCE_PRECISION_HINT``)
    threads : OpenVINO inference threads (default: OpenVINO's choice, all cores)
    cache_dir : OpenVINO's ``CACHE_DIR`` for compiled models, so a second start-up is fast

    Raises
    ------
    ValueError
        The file is missing or OpenVINO cannot compile it (both name the file).
    """

    def __init__(
        self,
        path: str | Path,
        precision: str = "fp32",
        *,
        threads: int | None = None,
        cache_dir: str | Path | None = None,
    ) -> None:
        import onnx
        import openvino

        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(
                f"ONNX model file {self.path} does not exist; export one with export.py"
            )
        if precision not in _OPENVINO_HINT:
            raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
        proto = onnx.load(str(self.path), load_external_data=False)
        self._props = {entry.key: entry.value for entry in proto.metadata_props}
        self._inputs = [value.name for value in proto.graph.input]
        initializers = {tensor.name for tensor in proto.graph.initializer}
        self._inputs = [name for name in self._inputs if name not in initializers]
        del proto
        core = openvino.Core()
        cache = Path(cache_dir) if cache_dir is not None else DEFAULT_CACHE_DIR
        cache.mkdir(parents=True, exist_ok=True)
        core.set_property({"CACHE_DIR": str(cache)})
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": _OPENVINO_HINT[precision]}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        try:
            self.compiled = core.compile_model(str(self.path), "CPU", config)
        except Exception as error:  # OpenVINO raises its own exception types
            raise ValueError(f"{self.path} does not compile in OpenVINO: {error}") from None
        self._request = self.compiled.create_infer_request()

    def get_modelmeta(self) -> _Meta:
        """The ONNX metadata properties, as ``onnxruntime``'s ``get_modelmeta()`` gives them."""
        return _Meta(dict(self._props))

    def get_inputs(self) -> list[_Input]:
        """The graph inputs (objects with ``.name``), in graph order."""
        return [_Input(name) for name in self._inputs]

    def run(self, output_names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        """Outputs ``output_names`` (default: all) for the input arrays ``feeds``."""
        self._request.infer(feeds)
        names = output_names or [port.get_any_name() for port in self.compiled.outputs]
        return [np.array(self._request.get_tensor(name).data, copy=True) for name in names]


def agreement(
    reference: np.ndarray, candidate: np.ndarray, threshold: float = 0.5
) -> tuple[float, str]:
    """Share of decisions in which ``candidate`` agrees with ``reference``, and what was compared.

    A (N, C) output is a classifier (top-1 per row); a (N, H, W, 1) output is a probability map
    (> ``threshold`` per pixel); a (N, H, W, C) output is per-pixel argmax.
    """
    reference, candidate = np.asarray(reference), np.asarray(candidate)
    if reference.shape != candidate.shape:
        return 0.0, f"shapes differ {reference.shape} vs {candidate.shape}"
    if reference.ndim == 2:
        same = reference.argmax(-1) == candidate.argmax(-1)
        return float(same.mean()), "top-1"
    if reference.shape[-1] == 1:
        same = (reference > threshold) == (candidate > threshold)
    else:
        same = reference.argmax(-1) == candidate.argmax(-1)
    return float(same.mean()), "pixel"


def min_agreement(kind: str) -> float:
    """The bar of :func:`agreement`'s ``kind``: top-1 or pixel."""
    return MIN_TOP1_AGREEMENT if kind == "top-1" else MIN_PIXEL_AGREEMENT


class ParityCheckedSession:
    """A candidate session whose first ``run`` is compared with onnxruntime fp32 on the same feeds.

    Parameters
    ----------
    candidate : the session to check (:class:`OpenVinoSession`)
    path : the ``.onnx`` file, loaded in onnxruntime fp32 for the reference on first use
    report : the :class:`EngineReport`, updated with the parity line (and any fallback)
    fall_back : on a miss, run onnxruntime fp32 from then on (``auto``) instead of raising
    threads : onnxruntime threads of the reference

    Attributes
    ----------
    threshold : the probability a dense map's pixels are compared at (``open_runtime`` sets the
        segmenter's operating threshold; default 0.5)
    """

    def __init__(
        self,
        candidate: Any,
        path: Path,
        report: EngineReport,
        *,
        fall_back: bool,
        threads: int | None = None,
    ) -> None:
        self.active = candidate
        self.path = Path(path)
        self.report = report
        self.fall_back = fall_back
        self.threads = threads
        self.checked = False
        self.threshold = 0.5

    def get_modelmeta(self) -> Any:
        return self.active.get_modelmeta()

    def get_inputs(self) -> list[Any]:
        return self.active.get_inputs()

    def run(self, output_names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        outputs = self.active.run(output_names, feeds)
        if self.checked:
            return outputs
        self.checked = True
        from deepfusenet.runtime.onnx_metadata import load_session

        reference_session = load_session(self.path, threads=self.threads)
        reference = reference_session.run(output_names, feeds)
        share, kind = agreement(reference[0], outputs[0], self.threshold)
        bar = min_agreement(kind)
        name = f"{self.report.engine} {self.report.engine_precision}"
        line = (
            f"{name} vs onnxruntime fp32 on the first input: {kind} agreement {share:.2%} "
            f"(bar {bar:.1%}), max |diff| {np.abs(reference[0] - outputs[0]).max():.3g}"
        )
        self.report.parity = line
        if share >= bar:
            print(f"engine parity: {line}", file=sys.stderr)
            return outputs
        if not self.fall_back:
            raise ValueError(
                f"--engine {self.report.engine} --engine-precision {self.report.engine_precision} "
                f"misses its parity bar: {line}; use --engine-precision fp32 or --engine onnxruntime"
            )
        self.report.fallback = f"{name} refused ({line}); falling back to onnxruntime fp32"
        print(f"engine: {self.report.fallback}", file=sys.stderr)
        self.active = reference_session
        self.report.engine, self.report.engine_precision = "onnxruntime", "fp32"
        return reference


def open_engine(
    path: str | Path,
    *,
    engine: str = "onnxruntime",
    precision: str | None = None,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Any, EngineReport]:
    """A session of ``path`` on the engine ``engine`` / ``precision`` resolve to, and its report.

    The session has ``get_modelmeta``, ``get_inputs`` and ``run`` as ``onnxruntime``'s.

    Raises
    ------
    ValueError
        As :func:`resolve_engine`; the file is missing or does not load.
    """
    from deepfusenet.runtime.onnx_metadata import load_session

    chosen, chosen_precision, reason = resolve_engine(engine, precision)
    start = time.perf_counter()
    if chosen == "onnxruntime":
        session: Any = load_session(path, threads=threads)
    else:
        session = OpenVinoSession(path, chosen_precision, threads=threads, cache_dir=cache_dir)
    report = EngineReport(
        chosen, chosen_precision, round(time.perf_counter() - start, 4), reason, requested=engine
    )
    if chosen != "onnxruntime":
        session = ParityCheckedSession(
            session, Path(path), report, fall_back=engine == "auto", threads=threads
        )
    return session, report
