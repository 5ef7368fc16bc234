"""Export a trained Keras model to ONNX for the robot, verified before it is kept.

:func:`run_export` is what ``python export.py`` runs (``export.py`` only parses the command
line into :class:`ExportOptions`). The float32 export (:func:`export_onnx_fp32`) is always made;
``quantize="int8"`` (:func:`export_onnx_int8`) and ``fp16=True`` (:func:`export_onnx_fp16`) add
``<out>.int8.onnx`` / ``<out>.fp16.onnx`` beside it. Every file is loaded back into onnxruntime
and run on the same pairs as its reference (Keras for float32, the float32 ONNX for the copies):
real test pairs of the run's dataset (``run.json`` "data") when present, else generated pixels.
Max and mean absolute difference and top-1 agreement are printed; all outputs are staged as temp
files and renamed into place once verified: a float32 file that differs from Keras keeps nothing;
a refused int8 or fp16 copy (:class:`CopyRefused`) still writes the verified float32 file (and
any copy verified before it), so a user who asked for int8 always has a model. The int8 copy's
weights follow ``int8_scheme`` (:data:`deepfusenet.export.quantize.INT8_SCHEMES`: ``portable``
7-bit weights for any x86-64 CPU, the default; ``vnni`` full-range weights for CPUs with VNNI or
AMX); the file records the scheme, its target CPUs and the CPU its agreement was measured on
(:func:`deepfusenet.export.quantize.write_int8_scheme`), and the gate's line says what that
measurement means on other CPUs (:func:`deepfusenet.export.quantize.int8_scheme_note`).
The ONNX files carry their metadata (:mod:`deepfusenet.runtime.onnx_metadata`, built from the
run by :func:`deepfusenet.export.run_metadata.info_from_run`), which the runtime
(``python -m deepfusenet.runtime``) reads, and a few of the verified pairs with the float32
file's outputs on them (:func:`store_parity_pairs`, :mod:`deepfusenet.runtime.parity_pairs`),
against which the runtime checks another engine or precision (the int8 copy carries the same).
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import onnx

from deepfusenet.export import onnx_export, quantize
from deepfusenet.export.quantize import DEFAULT_INT8_SCHEME
from deepfusenet.export.run_metadata import info_from_run
from deepfusenet.runtime import hardware, onnx_metadata, parity_pairs
from deepfusenet.runtime.onnx_metadata import ModelInfo
from deepfusenet.training.run_info import RUN_FILE, RunInfo

FLOAT32_TOLERANCE = 1e-4
DEFAULT_MIN_AGREEMENT = 0.99
DEFAULT_VERIFY_PAIRS = 32
DEFAULT_CALIBRATION_PAIRS = 32
DEFAULT_SPEED_BATCH = 8


class VerificationError(RuntimeError):
    """An export was loaded back and did not reproduce its reference closely enough."""


class CopyRefused(VerificationError):
    """A reduced-precision (int8 / fp16) copy was refused; the verified float32 file is kept.

    Attributes
    ----------
    kept : the staged files verified before the refusal (the float32 one first), which
        :func:`run_export` still renames into place
    """

    def __init__(self, message: str, kept: Sequence[Staged] = ()) -> None:
        super().__init__(message)
        self.kept = list(kept)


#: what to do when a copy is refused (the end of every refusal message)
COPY_REFUSED_HINT = (
    "calibrate on more pairs (--calibration-pairs), lower --min-agreement, or deploy the float32 "
    "file"
)


def copy_refused_hint(scheme: str) -> str:
    """What to do about a refused copy exported with the int8 ``scheme``: with ``vnni`` on a CPU
    without int8 dot products the cause may be saturation (use ``portable``); 7-bit weights
    saturate nowhere, so a ``portable`` miss is the model's own quantisation error."""
    if scheme == "vnni" and not hardware.read_cpu().int8_dot:
        return f"use --int8-scheme portable (this CPU saturates full-range weights), {COPY_REFUSED_HINT}"
    if scheme == "portable":
        return (
            "7-bit weights saturate on no CPU, so the loss is this model's own quantisation "
            f"error (activations int8 cannot resolve); {COPY_REFUSED_HINT}"
        )
    return COPY_REFUSED_HINT


@dataclass(frozen=True)
class ExportOptions:
    """What to export and how to verify it (the options of ``python export.py``).

    Attributes
    ----------
    model : the ``RUN/<name>.keras`` file
    out : the float32 ``.onnx`` file to write
    run_json : the run's ``run.json`` (default: beside the model)
    kind : which run-folder model (default: from the file name, else from its inputs)
    opset : ONNX opset of the conversion
    tolerance : largest max absolute probability difference float32 ONNX vs Keras accepted
    verify_pairs : pairs every export is checked on
    data : dataset root of the verification pairs (default: run.json "data")
    seed : seed of generated pairs (when no dataset is found)
    quantize : ``"int8"`` to also write ``<out>.int8.onnx``, else ``None``
    fp16 : also write ``<out>.fp16.onnx`` (kept only when faster than float32 here)
    min_agreement : smallest top-1 agreement with float32 a reduced-precision copy needs, in [0, 1]
    calibration_pairs : train pairs int8 is calibrated on
    speed_batch : batch size of the fp16 speed check
    int8_scheme : the int8 weights, ``"portable"`` (7-bit, any x86-64 CPU; default) or ``"vnni"``
        (full-range, CPUs with VNNI or AMX only); :data:`deepfusenet.export.quantize.INT8_SCHEMES`
    split : the run's scenes per split (``train:...,val:...,test:...``) for a segmenter: its
        test scenes are the parity frames, its training scenes the int8 calibration crops
        (default: run.json ``split`` when it has one)
    """

    model: Path
    out: Path
    run_json: Path | None = None
    kind: str | None = None
    opset: int = onnx_export.DEFAULT_OPSET
    tolerance: float = FLOAT32_TOLERANCE
    verify_pairs: int = DEFAULT_VERIFY_PAIRS
    data: Path | None = None
    seed: int = 0
    quantize: str | None = None
    fp16: bool = False
    min_agreement: float = DEFAULT_MIN_AGREEMENT
    calibration_pairs: int = DEFAULT_CALIBRATION_PAIRS
    speed_batch: int = DEFAULT_SPEED_BATCH
    split: str | None = None
    int8_scheme: str = DEFAULT_INT8_SCHEME


@dataclass
class Samples:
    """Pairs every export is checked on, and the pairs int8 is calibrated on."""

    feeds: dict[str, np.ndarray]
    labels: np.ndarray | None
    source: str
    calibration: dict[str, np.ndarray]
    calibration_source: str


@dataclass
class Staged:
    """An export written to ``temp``, moved to ``final`` once every check passed."""

    temp: Path
    final: Path
    summary: str


def load_keras_model(path: Path):
    """Load ``path`` with ``deepfusenet.models.model_io``, after checking it is a ``.keras`` archive."""
    if not path.exists():
        raise ValueError(f"model file {path} does not exist; train one with `python train.py`")
    if path.suffix != ".keras" or not zipfile.is_zipfile(path):
        raise ValueError(
            f"model file {path} is not a Keras 3 .keras archive (got suffix {path.suffix!r}); "
            "export.py takes the .keras models train.py writes into its run folder"
        )
    from deepfusenet.models import model_io, segmenter  # noqa: F401 (registers its layers)

    try:
        return model_io.load_model(path, compile=False)
    except Exception as error:  # Keras raises many types for damaged archives
        raise ValueError(f"model file {path} could not be loaded by Keras: {error}") from error


def resolve_kind(
    requested: str | None, model_path: Path, names: Sequence[str], any_size: bool = False
) -> str:
    """The model kind: ``--kind``, else the file name, else the inputs it has (``any_size``:
    inputs of any frame size, a segmenter's)."""
    kind = requested or onnx_export.model_kind_from_filename(model_path.name)
    if kind:
        return kind
    if sorted(names) == sorted(onnx_export.TWO_STREAM_INPUTS) and any_size:
        return onnx_metadata.SEGMENTER_KIND
    if sorted(names) == sorted(onnx_export.TWO_STREAM_INPUTS):
        return "deepfusenet"
    if list(names) in (["visual"], ["thermal"]):
        return f"finetune_{names[0]}"
    raise ValueError(
        f"{model_path} has inputs {list(names)}; expected inputs named 'visual' and 'thermal' "
        "(two-stream) or one of them (single stream)"
    )


def check_writable(path: Path) -> None:
    """Fail early, before any conversion, when ``path`` cannot be written."""
    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ValueError(f"output {path} is a folder; give a file name such as {path}/model.onnx")
    if not folder.is_dir():
        raise ValueError(f"output folder {folder} does not exist; create it first")
    if not os.access(folder, os.W_OK):
        raise ValueError(f"output folder {folder} is not writable")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"output file {path} exists and is not writable")


def load_run(model_path: Path, run_json: Path | None) -> tuple[RunInfo, Path]:
    """The run's ``run.json`` (beside the model unless given) and its path.

    Raises
    ------
    deepfusenet.training.run_info.RunInfoError
        The file is missing or not a valid run.json (the message names it).
    """
    path = run_json or model_path.parent / RUN_FILE
    missing_hint = (
        "the export needs the run's classes and vegetation classes; pass --run-json RUN/run.json"
    )
    return RunInfo.read(path, missing_hint=missing_hint), path


def dataset_root(run: RunInfo, run_path: Path, override: Path | None) -> Path | None:
    """``--data``, else run.json's "data" (a relative path is tried from the run folder too)."""
    if override is not None or not run.data:
        return override
    root = Path(run.data)
    if not root.is_absolute() and not root.is_dir() and (run_path.parent / root).is_dir():
        return run_path.parent / root
    return root


def spread(pairs: Sequence, n: int) -> list:
    """At most ``n`` pairs evenly spaced through ``pairs`` (sorted by class: every class shows)."""
    if len(pairs) <= n:
        return list(pairs)
    return [pairs[int(i)] for i in np.linspace(0, len(pairs) - 1, n).round()]


def collect_samples(
    root: Path | None, options: ExportOptions, image_size: int, names: Sequence[str]
) -> Samples:
    """Test pairs (and train pairs for calibration) of the run's dataset, else generated pairs."""
    if root is not None and root.is_dir():
        from deepfusenet.data.dataset import discover

        dataset = discover(root)
        test = spread(dataset.splits.get("test", []), options.verify_pairs)
        calibration = spread(dataset.splits.get("train", []), options.calibration_pairs)
        if test and calibration:
            feeds, labels = quantize.pair_feeds(test, image_size, names)
            calibration_feeds, _ = quantize.pair_feeds(calibration, image_size, names)
            return Samples(
                feeds,
                labels,
                f"{len(test)} test pairs of {root}",
                calibration_feeds,
                f"{len(calibration)} train pairs of {root}",
            )
    why = f"dataset {root} not found" if root is not None else "run.json names no dataset"
    feeds = quantize.generated_feeds(options.verify_pairs, image_size, names, seed=options.seed)
    calibration = quantize.generated_feeds(
        options.calibration_pairs, image_size, names, options.seed + 1
    )
    return Samples(
        feeds,
        None,
        f"{options.verify_pairs} generated pairs ({why})",
        calibration,
        f"{options.calibration_pairs} generated pairs ({why}; not representative of real frames)",
    )


def keras_inputs(feeds: dict[str, np.ndarray]):
    """What ``model.predict`` takes: the array itself for one input, else the dict by name."""
    return next(iter(feeds.values())) if len(feeds) == 1 else feeds


def _temp_path(final: Path) -> Path:
    return final.parent / f".{final.name}.{os.getpid()}.tmp"


def _stage(model_proto: onnx.ModelProto, final: Path) -> Path:
    temp = _temp_path(final)
    onnx.save(model_proto, str(temp))
    return temp


def export_onnx_fp32(
    model, info: ModelInfo, samples: Samples, out: Path, options: ExportOptions
) -> Staged:
    """Convert, attach metadata, stage, load back and compare with Keras on ``samples``."""
    proto = onnx_export.keras_to_onnx(
        model, expected_inputs=info.inputs, opset=options.opset, source=str(options.model)
    )
    reference_model = onnx_export.float32_model(model)
    onnx_metadata.write_metadata(proto, info)
    temp = _stage(proto, out)
    session = quantize.load_session(temp)
    onnx_probs = quantize.run_session(session, samples.feeds)
    keras_feed = keras_inputs(samples.feeds)
    keras_probs = reference_model.predict(keras_feed, batch_size=8, verbose=0)
    agreement = quantize.compare_probabilities(keras_probs, onnx_probs)
    line = f"fp32 ONNX vs Keras on {samples.source}: {agreement.describe()}"
    if reference_model is not model:
        original = model.predict(keras_feed, batch_size=8, verbose=0)
        drift = quantize.compare_probabilities(original, onnx_probs)
        line += f"\n  (vs the model's own reduced-precision compute: {drift.describe()})"
    print(line)
    if samples.labels is not None:
        print(
            f"  fp32 accuracy on the test split: {quantize.accuracy(onnx_probs, samples.labels):.1%}"
        )
    if not agreement.max_abs_diff <= options.tolerance:
        raise VerificationError(
            f"fp32 export differs from Keras by {agreement.max_abs_diff:.3g} > tolerance "
            f"{options.tolerance:g}; nothing kept"
        )
    chosen = spread(range(len(onnx_probs)), parity_pairs.CLASSIFIER_PAIRS)
    feeds = {name: array[chosen] for name, array in samples.feeds.items()}
    source = f"{len(chosen)} of the {samples.source}"
    store_parity_pairs(proto, temp, [feeds], [onnx_probs[chosen]], source)
    return Staged(temp, out, line)


def store_parity_pairs(
    proto: onnx.ModelProto,
    temp: Path,
    feeds: Sequence[dict[str, np.ndarray]],
    outputs: Sequence[np.ndarray],
    source: str,
    log: Callable[[str], None] = print,
) -> None:
    """Store verified pairs and the float32 file's onnxruntime outputs on them inside the staged
    file (:mod:`deepfusenet.runtime.parity_pairs`): the runtime checks another engine against them.

    Parameters
    ----------
    proto, temp : the staged float32 model and its temp file (rewritten)
    feeds : one ``{input name: (B, H, W, 3) float32}`` per call
    outputs : the staged file's onnxruntime output on each of ``feeds``
    source : what the pairs are, for the runtime's parity line
    log : where the one line saying so goes
    """
    pairs = parity_pairs.StoredPairs(tuple(feeds), tuple(outputs), source)
    parity_pairs.attach_pairs(proto, pairs)
    onnx.save(proto, str(temp))
    log(f"  stored {source} and their fp32 outputs in the file (runtime engine parity)")


def _reduced_copy_check(
    name: str,
    fp32_temp: Path,
    candidate_temp: Path,
    samples: Samples,
    min_agreement: float,
    note: str = "",
) -> tuple[str, float]:
    reference = quantize.run_session(quantize.load_session(fp32_temp), samples.feeds)
    candidate = quantize.run_session(quantize.load_session(candidate_temp), samples.feeds)
    agreement = quantize.compare_probabilities(reference, candidate)
    line = f"{name} ONNX vs fp32 ONNX on {samples.source}: {agreement.describe()}"
    if samples.labels is not None:
        line += (
            f"; test accuracy {name} {quantize.accuracy(candidate, samples.labels):.1%}, "
            f"fp32 {quantize.accuracy(reference, samples.labels):.1%}"
        )
    print(line)
    if note:
        print(f"  {note}")
    if agreement.top1_agreement < min_agreement:
        raise CopyRefused(
            f"{name} export agrees with float32 on {agreement.top1_agreement:.1%} of pairs, below "
            f"--min-agreement {min_agreement:.1%}" + (f" ({note})" if note else "")
        )
    return line, agreement.top1_agreement


def _with_facts(temp: Path, info: ModelInfo, **facts: str) -> None:
    proto = onnx.load(str(temp))
    onnx_metadata.write_metadata(proto, replace(info, extra={**info.extra, **facts}))
    onnx.save(proto, str(temp))


def export_onnx_int8(
    fp32: Staged, info: ModelInfo, samples: Samples, options: ExportOptions
) -> Staged:
    """Static QDQ int8 (per-channel weights of ``options.int8_scheme``) calibrated on
    ``samples.calibration``; verified on this CPU, whose line the file records.

    Raises
    ------
    CopyRefused
        Top-1 agreement with float32 below ``options.min_agreement`` (the message names this CPU
        and what the figure means on the scheme's targets).
    """
    out = fp32.final.with_suffix(".int8.onnx")
    temp = _temp_path(out)
    scheme = options.int8_scheme
    print(f"int8 ({scheme} scheme): calibrating on {samples.calibration_source}")
    quantize.quantize_int8(fp32.temp, temp, samples.calibration, scheme=scheme)
    cpu = hardware.read_cpu()
    note = quantize.int8_scheme_note(scheme, cpu)
    line, agreement = _reduced_copy_check(
        "int8", fp32.temp, temp, samples, options.min_agreement, note
    )
    int8_info = replace(info, precision="int8-qdq")
    _with_facts(
        temp,
        int8_info,
        calibration=samples.calibration_source,
        top1_agreement_with_fp32=f"{agreement:.4f} on {samples.source}",
    )
    proto = onnx.load(str(temp))
    quantize.write_int8_scheme(proto, scheme, cpu)
    onnx.save(proto, str(temp))
    return Staged(temp, out, line)


def export_onnx_fp16(
    fp32: Staged, info: ModelInfo, samples: Samples, options: ExportOptions
) -> Staged:
    """float16 copy, kept only when it agrees and is faster than float32 here (measured).

    Raises
    ------
    CopyRefused
        It agrees on fewer than ``options.min_agreement`` of the pairs, or is not faster.
    """
    out = fp32.final.with_suffix(".fp16.onnx")
    temp = _stage(quantize.convert_fp16(onnx.load(str(fp32.temp))), out)
    line, agreement = _reduced_copy_check("fp16", fp32.temp, temp, samples, options.min_agreement)
    speeds = {
        name: quantize.pairs_per_second(
            quantize.load_session(path), samples.feeds, batch_size=options.speed_batch
        )
        for name, path in (("fp32", fp32.temp), ("fp16", temp))
    }
    ratio = speeds["fp16"] / speeds["fp32"]
    speed = (
        f"fp16 {speeds['fp16']:.1f} pairs/s vs fp32 {speeds['fp32']:.1f} pairs/s at batch "
        f"{options.speed_batch}: {ratio:.2f}x"
    )
    print(f"  {speed}")
    if ratio <= 1.0:
        raise CopyRefused(f"fp16 is not faster than float32 on this machine ({speed})")
    _with_facts(temp, replace(info, precision="fp16"), top1_agreement_with_fp32=f"{agreement:.4f}")
    return Staged(temp, out, f"{line}; {speed}")


def run_export(options: ExportOptions) -> list[Path]:
    """Every requested export, verified and written atomically; returns the files written.

    Steps: check every output is writable and the options are in range; load the Keras model and
    its run.json; resolve the model kind; convert to float32 ONNX with the run's metadata and
    compare it with Keras on the run's test pairs (:func:`collect_samples`); optionally make the
    int8 / fp16 copies and compare them with the float32 file; the verified staged files are
    renamed into place (temp + rename): all of them when every check passed, the float32 file
    (and any copy verified before) when a copy was refused, none when float32 itself failed.

    Raises
    ------
    CopyRefused
        An int8 or fp16 copy was refused; the verified float32 file was written (the message
        names it, the cause and what to do).
    VerificationError
        The float32 export did not reproduce Keras closely enough (nothing written).
    ValueError
        Bad input: a missing or non-Keras model, a missing or malformed run.json, wrong inputs,
        an unwritable output, options out of range or an unknown ``int8_scheme`` (messages name
        the file or option).
    deepfusenet.export.onnx_export.ConversionError
        tf2onnx could not convert the model.
    """
    outputs = [options.out]
    if options.quantize == "int8":
        outputs.append(options.out.with_suffix(".int8.onnx"))
    if options.fp16:
        outputs.append(options.out.with_suffix(".fp16.onnx"))
    for path in outputs:
        check_writable(path)
    quantize.check_int8_scheme(options.int8_scheme)
    if not 0.0 <= options.min_agreement <= 1.0:
        raise ValueError(f"--min-agreement must be in [0, 1], got {options.min_agreement}")
    if options.verify_pairs < 1 or options.calibration_pairs < 1:
        raise ValueError("--verify-pairs and --calibration-pairs must be >= 1")
    if not (math.isfinite(options.tolerance) and options.tolerance > 0):
        # a NaN tolerance would pass every parity check (no difference is > NaN)
        raise ValueError(f"--tolerance must be a positive number, got {options.tolerance}")
    model = load_keras_model(options.model)
    run, run_path = load_run(options.model, options.run_json)
    any_size = all(tensor.shape[1] is None for tensor in model.inputs)
    kind = resolve_kind(options.kind, options.model, onnx_export.input_names(model), any_size)
    staged: list[Staged] = []
    if kind == onnx_metadata.SEGMENTER_KIND:
        from deepfusenet.export.segmenter_export import export_segmenter

        try:
            staged = export_segmenter(model, run, run_path, options)
        except CopyRefused as error:
            _keep_verified(error, outputs, scheme=options.int8_scheme)
        return _keep(staged, outputs)
    names = onnx_export.EXPECTED_INPUTS[kind]
    image_size = onnx_export.check_inputs(model, names, str(options.model))
    info = info_from_run(
        run,
        model_kind=kind,
        inputs=names,
        output=onnx_export.OUTPUT_NAME,
        image_size=image_size,
        versions=onnx_export.library_versions(),
        source=str(run_path),
        source_model=options.model.name,
        opset=str(options.opset),
    )
    samples = collect_samples(dataset_root(run, run_path, options.data), options, image_size, names)
    try:
        staged.append(export_onnx_fp32(model, info, samples, options.out, options))
        if options.quantize == "int8":
            staged.append(export_onnx_int8(staged[0], info, samples, options))
        if options.fp16:
            staged.append(export_onnx_fp16(staged[0], info, samples, options))
    except CopyRefused as error:
        _keep_verified(error, outputs, staged, scheme=options.int8_scheme)
    except BaseException:
        _keep([], outputs)
        raise
    return _keep(staged, outputs)


def _keep_verified(
    error: CopyRefused,
    outputs: Sequence[Path],
    staged: Sequence[Staged] | None = None,
    scheme: str = DEFAULT_INT8_SCHEME,
) -> None:
    """Write the files verified before a refused copy (``staged``, else ``error.kept``), then
    raise the refusal again, naming them and what to do."""
    written = _keep(error.kept if staged is None else staged, outputs)
    kept = ", ".join(str(path) for path in written) or "nothing"
    raise CopyRefused(
        f"{error}; the verified float32 file is still written ({kept}); to get the copy, "
        f"{copy_refused_hint(scheme)}",
        [],
    ) from error


def _keep(staged: Sequence[Staged], outputs: Sequence[Path]) -> list[Path]:
    """Rename the staged files into place, then remove every temp file left."""
    try:
        for item in staged:
            os.replace(item.temp, item.final)
    finally:
        for item in staged:
            item.temp.unlink(missing_ok=True)
        for path in outputs:
            _temp_path(path).unlink(missing_ok=True)
    for item in staged:
        print(f"wrote {item.final} ({item.final.stat().st_size / 1e6:.1f} MB)")
    return [item.final for item in staged]
