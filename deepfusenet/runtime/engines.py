"""Inference engines for the runtime: onnxruntime (the default) and OpenVINO, both reading the export's ``.onnx``.

``open_engine`` returns a session object with the three methods the runtime uses of an
``onnxruntime.InferenceSession`` (``get_modelmeta``, ``get_inputs``, ``run``), so
:class:`~deepfusenet.runtime.vegetation_runtime.VegetationRuntime` and
:class:`~deepfusenet.runtime.dense_inference.DenseRuntime` run on either engine unchanged.

Every session is checked before it runs. Where the file stores parity pairs
(:mod:`deepfusenet.runtime.parity_pairs`: onnxruntime fp32 outputs on a few test pairs / frames),
every engine and precision, onnxruntime fp32 and onnxruntime int8 included, is checked on them
when it opens (:attr:`EngineReport.parity_s` is what that costs). In a file exported before they
were stored, a session other than the reference (onnxruntime on an fp32 file) is checked on its
first ``run`` against onnxruntime fp32 of the same file, or of the fp32 file beside an int8 one
(``X.int8.onnx`` -> ``X.onnx``, :func:`fp32_sibling`). The bar is top-1 agreement >=
:data:`MIN_TOP1_AGREEMENT` for classifiers, pixel agreement >= :data:`MIN_PIXEL_AGREEMENT` (at
the segmenter's operating threshold) for a dense segmenter.

An explicit choice (``--engine onnxruntime`` / ``openvino``) that misses the bar raises
ValueError naming engine, precision and, for an int8 file, the int8 features this CPU lacks
(:func:`miss_advice`: without VNNI / AMX, u8 x s8 kernels saturate on full-range weights), so a
runtime fed such a file never writes a mask from it. ``auto`` measures the candidates that make
sense on this CPU and runs the fastest that passes (:mod:`deepfusenet.runtime.auto_engine`); every
way it ends elsewhere than asked (the int8 file refused for the fp32 one beside it, OpenVINO
absent or not compiling, a candidate refused) prints one line on stderr and is recorded in
:attr:`EngineReport.fallback`: never a silent fallback.

An int8 export (QDQ, ``deepfusenet.precision`` ``int8-qdq``) runs in int8 on both engines: its
engine precision is reported as ``int8`` (``int8+bf16`` when OpenVINO's bf16 hint also applies to
its float parts). Its stored outputs are the fp32 file's, so its check is int8 against fp32. Its
``deepfusenet.int8_scheme`` (``portable``: 7-bit weights, safe anywhere; ``vnni``: full range, for
VNNI / AMX CPUs only; absent in older files) words the messages.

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
#: the int8 export's metadata key: ``portable`` (7-bit weights) or ``vnni`` (full range)
INT8_SCHEME_KEY = "deepfusenet.int8_scheme"
#: how an int8 export's file name ends beside its fp32 file (``seg.int8.onnx`` / ``seg.onnx``)
INT8_SUFFIX = ".int8.onnx"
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
    file : the ``.onnx`` file running (``auto`` may run the fp32 file beside an int8 one)
    auto : ``auto``'s decision and figures (:mod:`deepfusenet.runtime.auto_engine`), or None
    """

    engine: str
    engine_precision: str
    startup_s: float
    reason: str
    requested: str = "onnxruntime"
    parity: str | None = None
    fallback: str | None = None
    parity_s: float | None = None
    file: str | None = None
    auto: dict[str, Any] | None = None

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
            "engine_file": values["file"],
            "engine_auto": values["auto"],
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
) -> tuple[str, str | None, str]:
    """The ``(engine, precision, reason)`` that ``engine`` / ``precision`` ask for on this machine.

    Parameters
    ----------
    engine : one of :data:`ENGINES`
    precision : one of :data:`PRECISIONS`, or None for the engine's default (onnxruntime fp32;
        ``openvino``: bf16 on a CPU with bf16 units, else fp32; ``auto``: None, its candidates
        decide, :func:`deepfusenet.runtime.auto_engine.candidates`)
    flags, have_openvino : the CPU flags and OpenVINO presence (default: this machine's)

    Returns
    -------
    engine : ``"onnxruntime"``, ``"openvino"`` or ``"auto"`` (measured when the file opens)
    precision : ``"fp32"`` / ``"bf16"``, or for ``auto`` the precision asked for (None: any)
    reason : ``"requested"``, or for ``auto`` what it will do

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
    if engine == "auto":
        return "auto", precision, "auto: the fastest engine that passes, measured on this CPU"
    if engine == "onnxruntime":
        if precision == "bf16":
            raise ValueError(
                "--engine onnxruntime runs fp32 only; use --engine openvino for bf16 "
                "(an int8 export is chosen by its file, not by --engine-precision)"
            )
        return "onnxruntime", "fp32", "requested"
    have_openvino = openvino_installed() if have_openvino is None else have_openvino
    if not have_openvino:
        raise ValueError("--engine openvino: openvino is not installed; pip install '.[openvino]'")
    if precision is None:
        flags = cpu_flags() if flags is None else flags
        precision = "bf16" if set(hardware.BF16_FLAGS) & flags else "fp32"
    return "openvino", precision, "requested"


def fp32_sibling(path: str | Path) -> Path | None:
    """The fp32 file an int8 export ``X.int8.onnx`` was made from, ``X.onnx`` (whether or not it
    exists); None for a name not ending in :data:`INT8_SUFFIX`."""
    path = Path(path)
    if not path.name.endswith(INT8_SUFFIX):
        return None
    return path.with_name(path.name[: -len(INT8_SUFFIX)] + ".onnx")


def int8_sibling(path: str | Path) -> Path:
    """The int8 export's name beside the fp32 file ``X.onnx``: ``X.int8.onnx``."""
    path = Path(path)
    stem = path.name[: -len(".onnx")] if path.name.endswith(".onnx") else path.name
    return path.with_name(stem + INT8_SUFFIX)


def int8_scheme(props: dict[str, str]) -> str | None:
    """The int8 export's scheme (``"portable"`` or ``"vnni"``), None in files from before it was
    recorded."""
    return props.get(INT8_SCHEME_KEY)


def miss_advice(
    engine_precision: str, path: str | Path, props: dict[str, str], cpu: Any = None
) -> str:
    """Why a session computing in ``engine_precision`` may miss its stored pairs on this CPU, and
    what to do instead: the text a refusal (and ``auto``'s fallback line) ends with.

    Parameters
    ----------
    engine_precision : as :func:`engine_precision_of` (``fp32``, ``bf16``, ``int8``, ``int8+bf16``)
    path : the ``.onnx`` file that missed
    props : its metadata (``deepfusenet.int8_scheme`` words the int8 case)
    cpu : :class:`deepfusenet.runtime.hardware.Cpu` (default: this machine's)
    """
    cpu = hardware.read_cpu() if cpu is None else cpu
    if engine_precision.startswith("int8"):
        sibling = fp32_sibling(path)
        fp32 = f"the fp32 file {sibling}" if sibling else "the fp32 export (export.py's --out file)"
        scheme = int8_scheme(props)
        lacking = ", ".join(cpu.missing(hardware.INT8_DOT_FLAGS))
        if not cpu.int8_dot and scheme != "portable":
            written = {
                "vnni": "its int8 scheme is 'vnni': full-range weights, for VNNI/AMX CPUs only",
                None: "a file without deepfusenet.int8_scheme may hold full-range weights",
            }[scheme]
            return (
                f"this CPU ({cpu.model}) lacks {lacking}: int8 u8 x s8 kernels saturate without "
                f"them ({written}); use {fp32}, --engine auto, or re-export with "
                "--int8-scheme portable"
            )
        if not cpu.int8_dot:
            return (
                f"this CPU ({cpu.model}) lacks {lacking}, but the file's int8 scheme is 'portable' "
                f"(7-bit weights), so saturation is not the cause: the int8 copy loses too much "
                f"on this engine; use {fp32} or --engine auto"
            )
        return (
            f"this CPU ({cpu.model}) has int8 dot products, so the int8 copy itself loses too "
            f"much here; use {fp32} or --engine auto"
        )
    if "bf16" in engine_precision:
        lacking = cpu.missing(hardware.BF16_FLAGS)
        why = "" if cpu.bf16_units else f"this CPU ({cpu.model}) lacks {', '.join(lacking)}; "
        return f"{why}use --engine-precision fp32, --engine onnxruntime or --engine auto"
    return (
        f"onnxruntime fp32 of {path} should reproduce the outputs export.py stored in it; if it "
        "does not either, the file was altered or its export is broken: re-export it; else use "
        "--engine onnxruntime or --engine auto"
    )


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


@dataclass(frozen=True)
class Verdict:
    """A session's agreement with the stored (or reference) outputs.

    Attributes
    ----------
    share : share of decisions agreeing, in [0, 1]
    kind : ``"top-1"`` or ``"pixel"`` (:func:`agreement`)
    largest : max |diff| over the outputs compared
    compared : what it was compared with (``"vs onnxruntime fp32 on ..."``)
    seconds : how long the comparison took
    """

    share: float
    kind: str
    largest: float
    compared: str
    seconds: float

    @property
    def bar(self) -> float:
        return min_agreement(self.kind)

    @property
    def passed(self) -> bool:
        return self.share >= self.bar

    def line(self, name: str) -> str:
        """The parity line of the session ``name`` (e.g. ``"openvino bf16"``)."""
        return (
            f"{name} {self.compared}: {self.kind} agreement {self.share:.2%} (bar {self.bar:.1%}), "
            f"max |diff| {self.largest:.3g}"
        )


def check_pairs(session: Any, pairs: Any, threshold: float = 0.5) -> Verdict:
    """Run ``session`` on the stored pairs and compare its first output with the stored ones.

    Parameters
    ----------
    session : anything with ``run(None, feeds)``
    pairs : :class:`deepfusenet.runtime.parity_pairs.StoredPairs`
    threshold : a dense map's operating threshold (:func:`operating_threshold`)
    """
    started = time.perf_counter()
    agreeing = compared = 0.0
    largest = 0.0
    kind = "top-1"
    for feeds, reference in zip(pairs.feeds, pairs.outputs, strict=True):
        (output,) = session.run(None, feeds)[:1]
        share, kind = agreement(reference, output, threshold)
        count = decision_count(reference)
        agreeing += share * count
        compared += count
        if np.shape(reference) == np.shape(output):
            largest = max(largest, float(np.abs(reference - output).max()))
    where = f"the {int(compared)} {kind} decisions of the export's stored pairs ({pairs.source})"
    seconds = round(time.perf_counter() - started, 4)
    return Verdict(agreeing / compared, kind, largest, f"vs onnxruntime fp32 on {where}", seconds)


class ParityCheckedSession:
    """A session trusted only once it agrees with onnxruntime fp32.

    :meth:`check_stored` compares it with the outputs the export stored (called by
    :func:`open_engine` when the file has them); otherwise its first :meth:`run` is compared with
    onnxruntime on ``reference_path`` (the same file, or the fp32 file beside an int8 one) and
    the same feeds.

    Parameters
    ----------
    candidate : the session to check (:class:`OpenVinoSession` or an onnxruntime session)
    path : the ``.onnx`` file the candidate runs
    report : the :class:`EngineReport`, updated with the parity line (and any fallback)
    fall_back : on a miss, run onnxruntime of ``reference_path`` from then on (``auto``) instead
        of raising
    threads : onnxruntime threads of the reference
    reference_path : the file whose onnxruntime outputs a first-run check compares with
        (default ``path``)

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
        reference_path: Path | None = None,
    ) -> None:
        self.active = candidate
        self.path = Path(path)
        self.reference_path = Path(reference_path) if reference_path is not None else self.path
        self.report = report
        self.fall_back = fall_back
        self.threads = threads
        self.checked = False
        self.props = dict(candidate.get_modelmeta().custom_metadata_map)
        self.threshold = operating_threshold(self.props)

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
            The candidate misses the bar and may not fall back (names engine, precision and what
            this CPU lacks, :func:`miss_advice`).
        """
        verdict = check_pairs(self.active, pairs, self.threshold)
        self.report.parity_s = verdict.seconds
        self._judge(verdict)

    def run(self, output_names: list[str] | None, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
        outputs = self.active.run(output_names, feeds)
        if self.checked:
            return outputs
        from deepfusenet.runtime.onnx_metadata import load_session

        started = time.perf_counter()
        reference_session = load_session(self.reference_path, threads=self.threads)
        reference = reference_session.run(output_names, feeds)
        share, kind = agreement(reference[0], outputs[0], self.threshold)
        same_shape = np.shape(reference[0]) == np.shape(outputs[0])
        largest = float(np.abs(reference[0] - outputs[0]).max()) if same_shape else float("nan")
        props = reference_session.get_modelmeta().custom_metadata_map
        what = engine_precision_of(props, "fp32")
        where = "the first input (the file stores no parity pairs: an export from before they were)"
        if self.reference_path != self.path:
            where += f" of {self.reference_path}"
        seconds = round(time.perf_counter() - started, 4)
        self.report.parity_s = seconds
        verdict = Verdict(share, kind, largest, f"vs onnxruntime {what} on {where}", seconds)
        accepted = self._judge(verdict, reference_session)
        return outputs if accepted else reference

    def _judge(self, verdict: Verdict, reference: Any = None) -> bool:
        """Record the verdict; on a miss raise, or (``fall_back``) switch to onnxruntime."""
        self.checked = True
        name = f"{self.report.engine} {self.report.engine_precision}"
        line = verdict.line(name)
        self.report.parity = line
        if verdict.passed:
            print(f"engine parity: {line}", file=sys.stderr)
            return True
        advice = miss_advice(self.report.engine_precision, self.path, self.props)
        if not self.fall_back:
            precision = self.report.engine_precision
            chosen = f"--engine {self.report.engine} --engine-precision {precision}"
            if precision.startswith("int8"):
                chosen = f"--engine {self.report.engine} on the int8 export {self.path}"
            raise ValueError(f"{chosen} misses its parity bar: {line}; {advice}")
        from deepfusenet.runtime.onnx_metadata import load_session

        self.active = reference or load_session(self.reference_path, threads=self.threads)
        props = self.active.get_modelmeta().custom_metadata_map
        fallback_precision = engine_precision_of(props, "fp32")
        on = "" if self.reference_path == self.path else f" on {self.reference_path}"
        self.report.fallback = (
            f"{name} refused ({line}; {advice}); falling back to onnxruntime "
            f"{fallback_precision}{on}"
        )
        print(f"engine: {self.report.fallback}", file=sys.stderr)
        self.report.engine, self.report.engine_precision = "onnxruntime", fallback_precision
        self.report.file = str(self.reference_path)
        return False


def open_session(
    engine: str,
    precision: str,
    path: str | Path,
    *,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> Any:
    """The bare session of ``path`` on ``engine`` (``onnxruntime`` or ``openvino``) at
    ``precision`` (OpenVINO's hint), unchecked.

    Raises
    ------
    ValueError
        The file is missing or does not load / compile (naming it).
    """
    from deepfusenet.runtime.onnx_metadata import load_session

    if engine == "openvino":
        return OpenVinoSession(path, precision, threads=threads, cache_dir=cache_dir)
    return load_session(path, threads=threads)


def reference_for(path: str | Path, props: dict[str, str]) -> Path:
    """What a first-run check compares ``path`` with: the fp32 file beside an int8 export where
    it exists, else the file itself."""
    sibling = fp32_sibling(path) if int8_file(props) else None
    return sibling if sibling is not None and sibling.is_file() else Path(path)


def open_engine(
    path: str | Path,
    *,
    engine: str = "onnxruntime",
    precision: str | None = None,
    threads: int | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Any, EngineReport]:
    """A checked session of ``path`` on the engine ``engine`` / ``precision`` ask for, and its
    report.

    The session has ``get_modelmeta``, ``get_inputs`` and ``run`` as ``onnxruntime``'s. It is
    checked here on the pairs the file stores (module docstring), so a refusal comes before the
    first frame; ``startup_s`` covers loading (and compiling) only, ``parity_s`` the check.
    ``auto`` measures its candidates (or reuses the decision cached for this file and CPU) in
    :func:`deepfusenet.runtime.auto_engine.open_auto`.

    Raises
    ------
    ValueError
        As :func:`resolve_engine`; the file is missing or does not load; an explicit engine that
        misses its parity bar on the stored pairs (naming what this CPU lacks); ``auto`` on an int8
        file none of whose candidates passes and without its fp32 file beside it.
    """
    from deepfusenet.runtime import parity_pairs

    chosen, chosen_precision, reason = resolve_engine(engine, precision)
    if chosen == "auto":
        from deepfusenet.runtime import auto_engine

        return auto_engine.open_auto(
            Path(path), precision=chosen_precision, threads=threads, cache_dir=cache_dir
        )
    start = time.perf_counter()
    session = open_session(chosen, chosen_precision, path, threads=threads, cache_dir=cache_dir)
    startup = round(time.perf_counter() - start, 4)
    props = session.get_modelmeta().custom_metadata_map
    report = EngineReport(
        chosen,
        engine_precision_of(props, chosen_precision),
        startup,
        reason,
        requested=engine,
        file=str(path),
    )
    stored = parity_pairs.stored_pairs(props, source=str(path))
    reference = reference_for(path, props)
    if stored is None and chosen == "onnxruntime" and reference == Path(path):
        if int8_file(props):
            report.parity = (
                f"unchecked: the int8 file {path} stores no parity pairs and has no fp32 file "
                f"beside it ({fp32_sibling(path) or 'X.onnx'}); re-export it to have it checked"
            )
            print(f"engine parity: {report.parity}", file=sys.stderr)
        return session, report  # onnxruntime of the file is its own reference
    checked = ParityCheckedSession(
        session, Path(path), report, fall_back=False, threads=threads, reference_path=reference
    )
    if stored is not None:
        checked.check_stored(stored)
    return checked, report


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
