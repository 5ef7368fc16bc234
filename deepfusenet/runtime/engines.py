"""Inference engines for the runtime: onnxruntime (the default) and OpenVINO, both reading the export's ``.onnx``.

``open_engine`` returns a session object with the three methods the runtime uses of an
``onnxruntime.InferenceSession`` (``get_modelmeta``, ``get_inputs``, ``run``), so
:class:`~deepfusenet.runtime.vegetation_runtime.VegetationRuntime` and
:class:`~deepfusenet.runtime.dense_inference.DenseRuntime` run on either engine unchanged.

``auto`` tries OpenVINO fp32 first where it is installed (``pip install ".[openvino]"``) and the
CPU has native bf16 or int8 matrix units (``/proc/cpuinfo`` flags :data:`MATRIX_UNIT_FLAGS`);
bf16 only when asked for (``precision="bf16"``). Any engine other than onnxruntime is checked
against onnxruntime fp32 before it is trusted: on the pairs the export stored in the file
(:mod:`deepfusenet.runtime.parity_pairs`, checked when the engine opens), or, in a file exported
before they were stored, on its first ``run`` against onnxruntime on the same file and inputs.
The bar is top-1 agreement >= :data:`MIN_TOP1_AGREEMENT` for classifiers, pixel agreement >=
:data:`MIN_PIXEL_AGREEMENT` (at the segmenter's operating threshold) for a dense segmenter. An
explicit choice that misses the bar raises ValueError naming engine and precision; ``auto`` falls
back to onnxruntime. Every way ``auto`` ends on onnxruntime (OpenVINO absent, no matrix units,
OpenVINO cannot compile the file, parity missed) prints one line on stderr and is recorded in
:attr:`EngineReport.fallback`: never a silent fallback.

An int8 export (QDQ, ``deepfusenet.precision`` ``int8-qdq``) runs in int8 on both engines: its
engine precision is reported as ``int8`` (``int8+bf16`` when OpenVINO's bf16 hint also applies to
its float parts). Its stored outputs are the fp32 file's, so its check is int8 against fp32.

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

from deepfusenet.runtime import hardware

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
    engine_precision : ``"fp32"``, ``"bf16"``, ``"int8"`` or ``"int8+bf16"`` (an int8 export)
    startup_s : seconds to load (and for OpenVINO compile, or read from its cache) the model
    reason : why this engine was chosen (``auto``'s reasoning, or "requested")
    requested : the ``--engine`` asked for
    parity : the parity check's result line (on the stored pairs, or the first input), or None
        when none was needed (yet)
    fallback : the line saying why ``auto`` runs onnxruntime (it was printed too), or None
    parity_s : seconds the parity check took (the stored pairs' is part of a robot's start-up),
        or None when none ran (yet)
    """

    engine: str
    engine_precision: str
    startup_s: float
    reason: str
    requested: str = "onnxruntime"
    parity: str | None = None
    fallback: str | None = None
    parity_s: float | None = None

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
            "engine_parity_s": values["parity_s"],
            "engine_fallback": values["fallback"],
        }


def cpu_flags(path: str | Path | None = None) -> set[str]:
    """The CPU feature flags (:func:`deepfusenet.runtime.hardware.cpu_flags`)."""
    return hardware.cpu_flags(path)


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
        ``auto``: fp32 first; ``openvino``: bf16 on a CPU with bf16 units, else fp32)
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
            precision = precision or "fp32"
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


def decision_count(output: np.ndarray) -> int:
    """How many decisions :func:`agreement` compares in ``output``: rows of a (N, C) classifier
    output, pixels of a (N, H, W, C) map."""
    shape = np.shape(output)
    return int(shape[0]) if len(shape) == 2 else int(np.prod(shape[:-1]))


def int8_file(props: dict[str, str]) -> bool:
    """Whether the model's metadata says it is the int8 (QDQ) export."""
    from deepfusenet.runtime.onnx_metadata import PREFIX

    return props.get(PREFIX + "precision") == "int8-qdq"


def engine_precision_of(props: dict[str, str], precision: str) -> str:
    """The precision an engine running at ``precision`` computes a model of ``props`` in."""
    if not int8_file(props):
        return precision
    return "int8" if precision == "fp32" else f"int8+{precision}"


def operating_threshold(props: dict[str, str]) -> float:
    """The probability a dense map's pixels are compared at: the segmenter's metadata threshold,
    else 0.5."""
    from deepfusenet.runtime.onnx_metadata import PREFIX

    return float(props.get(PREFIX + "threshold", 0.5))


class ParityCheckedSession:
    """A candidate session trusted only once it agrees with onnxruntime fp32.

    :meth:`check_stored` compares it with the outputs the export stored (called by
    :func:`open_engine` when the file has them); otherwise its first :meth:`run` is compared with
    onnxruntime on the same file and feeds.

    Parameters
    ----------
    candidate : the session to check (:class:`OpenVinoSession`)
    path : the ``.onnx`` file, loaded in onnxruntime for the reference (and any fallback)
    report : the :class:`EngineReport`, updated with the parity line (and any fallback)
    fall_back : on a miss, run onnxruntime from then on (``auto``) instead of raising
    threads : onnxruntime threads of the reference

    Attributes
    ----------
    threshold : the probability a dense map's pixels are compared at (the segmenter's operating
        threshold from the metadata, :func:`operating_threshold`)
    checked : whether the check has run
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
        self.threshold = operating_threshold(candidate.get_modelmeta().custom_metadata_map)

    def get_modelmeta(self) -> Any:
        return self.active.get_modelmeta()

    def get_inputs(self) -> list[Any]:
        return self.active.get_inputs()

    def check_stored(self, pairs: Any) -> None:
        """Compare the candidate with the export's stored onnxruntime fp32 outputs on its pairs.

        Parameters
        ----------
        pairs : :class:`deepfusenet.runtime.parity_pairs.StoredPairs`

        Raises
        ------
        ValueError
            The candidate misses the bar and may not fall back (names engine and precision).
        """
        started = time.perf_counter()
        agreeing = compared = 0
        largest = 0.0
        kind = "top-1"
        for feeds, reference in zip(pairs.feeds, pairs.outputs, strict=True):
            (output,) = self.active.run(None, feeds)[:1]
            share, kind = agreement(reference, output, self.threshold)
            count = decision_count(reference)
            agreeing += share * count
            compared += count
            if np.shape(reference) == np.shape(output):
                largest = max(largest, float(np.abs(reference - output).max()))
        share = agreeing / compared
        where = f"the {compared} {kind} decisions of the export's stored pairs ({pairs.source})"
        self.report.parity_s = round(time.perf_counter() - started, 4)
        self._judge(share, kind, largest, f"vs onnxruntime fp32 on {where}")

    def run(self, output_names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        outputs = self.active.run(output_names, feeds)
        if self.checked:
            return outputs
        from deepfusenet.runtime.onnx_metadata import load_session

        started = time.perf_counter()
        reference_session = load_session(self.path, threads=self.threads)
        reference = reference_session.run(output_names, feeds)
        self.report.parity_s = round(time.perf_counter() - started, 4)
        share, kind = agreement(reference[0], outputs[0], self.threshold)
        same_shape = np.shape(reference[0]) == np.shape(outputs[0])
        largest = float(np.abs(reference[0] - outputs[0]).max()) if same_shape else float("nan")
        what = engine_precision_of(self.get_modelmeta().custom_metadata_map, "fp32")
        where = "the first input (the file stores no parity pairs: an export from before they were)"
        accepted = self._judge(
            share, kind, largest, f"vs onnxruntime {what} on {where}", reference_session
        )
        return outputs if accepted else reference

    def _judge(
        self, share: float, kind: str, largest: float, compared: str, reference: Any = None
    ) -> bool:
        """Record the verdict; on a miss raise, or (``fall_back``) switch to onnxruntime."""
        self.checked = True
        bar = min_agreement(kind)
        name = f"{self.report.engine} {self.report.engine_precision}"
        line = (
            f"{name} {compared}: {kind} agreement {share:.2%} (bar {bar:.1%}), "
            f"max |diff| {largest:.3g}"
        )
        self.report.parity = line
        if share >= bar:
            print(f"engine parity: {line}", file=sys.stderr)
            return True
        if not self.fall_back:
            precision = self.report.engine_precision
            chosen = f"--engine {self.report.engine} --engine-precision {precision}"
            if precision.startswith("int8"):
                chosen = f"--engine {self.report.engine} on the int8 export {self.path}"
            raise ValueError(
                f"{chosen} misses its parity bar: {line}; use --engine-precision fp32, the fp32 "
                "export or --engine onnxruntime"
            )
        from deepfusenet.runtime.onnx_metadata import load_session

        self.active = reference or load_session(self.path, threads=self.threads)
        props = self.active.get_modelmeta().custom_metadata_map
        fallback_precision = engine_precision_of(props, "fp32")
        self.report.fallback = (
            f"{name} refused ({line}); falling back to onnxruntime {fallback_precision}"
        )
        print(f"engine: {self.report.fallback}", file=sys.stderr)
        self.report.engine, self.report.engine_precision = "onnxruntime", fallback_precision
        return False


def open_engine(
    path: str | Path,
    *,
    engine: str = "onnxruntime",
    precision: str | None = None,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Any, EngineReport]:
    """A session of ``path`` on the engine ``engine`` / ``precision`` resolve to, and its report.

    The session has ``get_modelmeta``, ``get_inputs`` and ``run`` as ``onnxruntime``'s. A
    candidate engine is checked here on the pairs the file stores (module docstring), so a refusal
    comes before the first frame; ``startup_s`` covers loading (and compiling) only.

    Raises
    ------
    ValueError
        As :func:`resolve_engine`; the file is missing or does not load; an explicit engine that
        misses its parity bar on the stored pairs.
    """
    from deepfusenet.runtime import parity_pairs
    from deepfusenet.runtime.onnx_metadata import load_session

    chosen, chosen_precision, reason = resolve_engine(engine, precision)
    fallback = None
    start = time.perf_counter()
    if chosen == "openvino":
        try:
            session: Any = OpenVinoSession(
                path, chosen_precision, threads=threads, cache_dir=cache_dir
            )
        except ValueError as error:
            if engine != "auto" or not Path(path).is_file():
                raise
            fallback = f"openvino {chosen_precision} did not open ({error})"
            chosen, chosen_precision = "onnxruntime", "fp32"
    if chosen == "onnxruntime":
        session = load_session(path, threads=threads)
    startup = round(time.perf_counter() - start, 4)
    props = session.get_modelmeta().custom_metadata_map
    report = EngineReport(
        chosen, engine_precision_of(props, chosen_precision), startup, reason, requested=engine
    )
    if engine == "auto" and chosen == "onnxruntime":
        why = fallback or reason
        report.fallback = f"{why}; running onnxruntime {report.engine_precision}"
        print(f"engine: {report.fallback}", file=sys.stderr)
    if chosen != "onnxruntime":
        session = ParityCheckedSession(
            session, Path(path), report, fall_back=engine == "auto", threads=threads
        )
        stored = parity_pairs.stored_pairs(props, source=str(path))
        if stored is not None:
            session.check_stored(stored)
    return session, report


def runtime_session(
    path: str | Path,
    session: Any = None,
    *,
    engine: str = "onnxruntime",
    precision: str | None = None,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Any, EngineReport | None]:
    """What a runtime constructor runs on: ``session`` as given (report None: whoever opened it
    holds it), else :func:`open_engine` of ``path``.

    Raises
    ------
    ValueError
        ``session`` given together with an engine choice; as :func:`open_engine`.
    """
    if session is None:
        return open_engine(
            path, engine=engine, precision=precision, threads=threads, cache_dir=cache_dir
        )
    if engine != "onnxruntime" or precision is not None or cache_dir is not None:
        raise ValueError(
            "an already opened session was given together with engine / engine_precision / "
            "cache_dir: give one or the other (open_engine opens a session on an engine)"
        )
    return session, None
