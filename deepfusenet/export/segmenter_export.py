"""Export of the dense segmenter (``segmenter.keras``): dynamic frames, full-frame parity, int8 by pixels.

What :func:`deepfusenet.export.exporter.run_export` runs for model kind ``segmenter``:

1. conversion (:func:`segmenter_to_onnx`): inputs ``visual`` and ``thermal`` ``(batch, height,
   width, 3)`` raw 0-255 pixels with all three leading dimensions dynamic (the padding to the
   encoder stride is inside the model), one output named as the model's (``vegetation``
   ``(batch, height, width, 1)`` sigmoid, or ``classes`` softmax);
2. metadata (:func:`deepfusenet.export.run_metadata.segmenter_info_from_run`): the operating
   threshold chosen on validation, the missing-stream fill pixel, the modality dropout of training;
3. parity: the float32 file against Keras on FULL frames (the run's test scenes, or generated
   frames of two sizes when the run's scenes are not at hand), max |diff| <= ``--tolerance``;
   two of those frames and the float32 file's outputs on them are stored in the file, for the
   runtime's engine parity check (:func:`deepfusenet.export.exporter.store_parity_pairs`);
4. ``--quantize int8``: static QDQ (weights of ``--int8-scheme``, default ``portable`` 7-bit)
   calibrated on random training crops of the run's scenes, kept only when
   :func:`int8_decision` accepts it on the test scenes: >= 99.5 % of the test pixels keep their
   label (probability > threshold) and the pooled IoU against the masks drops by at most 0.5
   points. Both figures are printed, with the CPU they were measured on and what they mean on
   the scheme's targets (:func:`deepfusenet.export.quantize.int8_scheme_note`); the file records
   the scheme (:func:`deepfusenet.export.quantize.write_int8_scheme`).

The files are staged as in :mod:`deepfusenet.export.exporter`: a float32 file that differs from
Keras keeps nothing; a refused int8 copy (:class:`~deepfusenet.export.exporter.CopyRefused`)
still writes the verified float32 file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import keras
import numpy as np
import onnx
import tensorflow as tf
import tf2onnx
from keras import layers

from deepfusenet.export import exporter, onnx_export, quantize
from deepfusenet.export.run_metadata import segmenter_info_from_run
from deepfusenet.runtime import hardware, onnx_metadata, parity_pairs
from deepfusenet.runtime.dense_inference import vegetation_of
from deepfusenet.runtime.onnx_metadata import ModelInfo
from deepfusenet.training.run_info import RunInfo
from preprocessing import metrics
from preprocessing.registration_file import Registration

MIN_LABEL_AGREEMENT = 0.995
MAX_IOU_DROP = 0.005
#: frame sizes (H, W) of the generated frames when the run's scenes are not at hand: two sizes,
#: neither a multiple of the encoder stride, so parity covers the dynamic padding too
GENERATED_FRAME_SIZES = ((61, 83), (75, 130))
#: nodes kept float32 in the int8 copy: the in-graph caffe preprocessing and the output head
SEGMENTER_KEEP_FLOAT = ("preprocess", "_padded")
DYNAMIC_DIMS = ("batch", "height", "width")

Frame = dict[str, np.ndarray]


@dataclass
class SegmentSamples:
    """Full frames every export is checked on, their masks, and the int8 calibration crops.

    Attributes
    ----------
    frames : one ``{"visual", "thermal": (1, H_i, W_i, 3) float32}`` per frame
    truths : (H_i, W_i) bool vegetation masks of ``frames``, or None (generated frames)
    source : what the frames are, for the console
    calibration : ``{"visual", "thermal": (N, C, C, 3) float32}`` training crops, or None when
        the run's training scenes are not known
    calibration_source : what the crops are, or why there are none
    """

    frames: list[Frame]
    truths: list[np.ndarray] | None
    source: str
    calibration: dict[str, np.ndarray] | None
    calibration_source: str


@dataclass(frozen=True)
class Int8Decision:
    """How an int8 segmenter compares with its float32 file on the test pixels, and the verdict.

    Attributes
    ----------
    pixels : test pixels compared
    label_agreement : fraction of them whose label (probability > threshold) int8 keeps
    iou_fp32, iou_int8 : pooled IoU of each against the test masks (None without masks)
    accepted : both criteria hold (:func:`int8_decision`)
    reason : why it was refused ("" when accepted)
    """

    pixels: int
    label_agreement: float
    iou_fp32: float | None
    iou_int8: float | None
    accepted: bool
    reason: str = ""

    @property
    def iou_drop_points(self) -> float | None:
        """IoU fp32 - IoU int8 in points (percent), or None without masks."""
        if self.iou_fp32 is None or self.iou_int8 is None:
            return None
        return 100.0 * (self.iou_fp32 - self.iou_int8)

    def describe(self) -> str:
        """One line for the console, with both criteria."""
        text = (
            f"{self.label_agreement:.3%} of {self.pixels} test pixels keep their label "
            f"(needs >= {MIN_LABEL_AGREEMENT:.1%})"
        )
        if self.iou_drop_points is not None:
            text += (
                f"; pooled IoU int8 {self.iou_int8:.4f} vs fp32 {self.iou_fp32:.4f}: drop "
                f"{self.iou_drop_points:.2f} points (needs <= {100 * MAX_IOU_DROP:.1f})"
            )
        return text


def int8_decision(
    fp32_probabilities: Sequence[np.ndarray],
    int8_probabilities: Sequence[np.ndarray],
    truths: Sequence[np.ndarray] | None,
    threshold: float,
    *,
    min_label_agreement: float = MIN_LABEL_AGREEMENT,
    max_iou_drop: float = MAX_IOU_DROP,
) -> Int8Decision:
    """Keep the int8 copy only if it labels the test pixels like float32 and loses little IoU.

    Parameters
    ----------
    fp32_probabilities, int8_probabilities : per test frame (H_i, W_i) vegetation probability
    truths : per test frame (H_i, W_i) bool vegetation mask, or None (refused: no IoU to judge)
    threshold : the operating threshold (label = probability > threshold)
    min_label_agreement : smallest fraction of pixels whose label must be kept, in [0, 1]
    max_iou_drop : largest pooled-IoU loss accepted, as a fraction (0.005 = 0.5 points)

    Returns
    -------
    Int8Decision

    Raises
    ------
    ValueError
        No frames, or frames whose shapes differ between the two lists or from their masks.
    """
    if not len(fp32_probabilities) or len(fp32_probabilities) != len(int8_probabilities):
        raise ValueError(
            f"int8 decision needs the same non-empty frames from both models, got "
            f"{len(fp32_probabilities)} and {len(int8_probabilities)}"
        )
    shapes = [np.shape(p) for p in fp32_probabilities]
    if shapes != [np.shape(p) for p in int8_probabilities] or (
        truths is not None and shapes != [np.shape(t) for t in truths]
    ):
        raise ValueError("int8 decision: frame shapes differ between fp32, int8 and the masks")
    fp32_labels = [np.asarray(p) > threshold for p in fp32_probabilities]
    int8_labels = [np.asarray(p) > threshold for p in int8_probabilities]
    pixels = int(sum(label.size for label in fp32_labels))
    kept = sum(int(np.sum(a == b)) for a, b in zip(fp32_labels, int8_labels, strict=True))
    agreement = kept / pixels
    if truths is None:
        return Int8Decision(
            pixels, agreement, None, None, False, "no test masks to measure the IoU drop on"
        )
    truths = [np.asarray(t, bool) for t in truths]
    iou_fp32 = metrics.pooled_metrics(fp32_labels, truths)["iou"]
    iou_int8 = metrics.pooled_metrics(int8_labels, truths)["iou"]
    reasons = []
    if agreement < min_label_agreement:
        reasons.append(f"label agreement {agreement:.3%} < {min_label_agreement:.1%}")
    if iou_fp32 - iou_int8 > max_iou_drop:
        reasons.append(
            f"IoU drop {100 * (iou_fp32 - iou_int8):.2f} > {100 * max_iou_drop:.1f} points"
        )
    return Int8Decision(pixels, agreement, iou_fp32, iou_int8, not reasons, "; ".join(reasons))


# ------------------------------------------------------------------------------- conversion
def segmenter_output(model: keras.Model, source: str = "model") -> tuple[str, int]:
    """The segmenter's output name and channels, after checking its inputs take any frame size.

    Raises
    ------
    ValueError
        Inputs other than ``visual`` and ``thermal``, inputs of a fixed size, or an output that
        is not ``(None, H, W, C)``.
    """
    names = onnx_export.input_names(model)
    if sorted(names) != sorted(onnx_export.TWO_STREAM_INPUTS):
        raise ValueError(
            f"{source} has inputs {names}; a segmenter has inputs 'visual' and 'thermal' "
            "(deepfusenet.models.segmenter.build_segmenter)"
        )
    for tensor in model.inputs:
        shape = tuple(tensor.shape)
        if len(shape) != 4 or shape[3] != 3 or shape[1] is not None or shape[2] is not None:
            raise ValueError(
                f"{source}: input {tensor.name!r} has shape {shape}; a segmenter export needs "
                "(None, None, None, 3) (any frame size): build it without frame_shape"
            )
    if len(model.outputs) != 1 or len(model.outputs[0].shape) != 4:
        raise ValueError(f"{source}: expected one (None, H, W, C) output, got {model.outputs}")
    return model.output_names[0], int(model.outputs[0].shape[-1])


def _name_dynamic_dimensions(model_proto: onnx.ModelProto) -> None:
    for value in [*model_proto.graph.input, *model_proto.graph.output]:
        for dim, name in zip(value.type.tensor_type.shape.dim, DYNAMIC_DIMS, strict=False):
            dim.ClearField("dim_value")
            dim.dim_param = name


def segmenter_to_onnx(
    model: keras.Model, *, opset: int = onnx_export.DEFAULT_OPSET, source: str = "model"
) -> onnx.ModelProto:
    """Convert a segmenter to float32 ONNX with dynamic batch, height and width (module docstring).

    Raises
    ------
    ValueError
        Not a segmenter of any frame size (:func:`segmenter_output`).
    deepfusenet.export.onnx_export.ConversionError
        tf2onnx failed.
    """
    output_name, _ = segmenter_output(model, source)
    model = onnx_export.float32_model(model)
    names = onnx_export.TWO_STREAM_INPUTS
    inputs = {name: keras.Input((None, None, 3), name=name, dtype="float32") for name in names}
    outputs = layers.Identity(name=output_name, dtype="float32")(model(inputs))
    wrapper = keras.Model([inputs[name] for name in names], outputs, name="export_wrapper")
    signature = [tf.TensorSpec((None, None, None, 3), tf.float32, name=name) for name in names]
    try:
        model_proto, _ = tf2onnx.convert.from_keras(wrapper, input_signature=signature, opset=opset)
    except Exception as error:  # tf2onnx raises bare Exceptions of many kinds
        raise onnx_export.ConversionError(
            f"tf2onnx {tf2onnx.__version__} failed to convert {source} at opset {opset}: {error}"
        ) from error
    left = onnx_export.unsupported_nodes(model_proto)
    if left:
        raise onnx_export.ConversionError(
            f"{source}: tf2onnx left ops without an ONNX equivalent: {left}; try another --opset"
        )
    produced = [value.name for value in model_proto.graph.output]
    if produced != [output_name]:
        raise onnx_export.ConversionError(
            f"{source}: converted graph has outputs {produced}, expected [{output_name!r}]"
        )
    _name_dynamic_dimensions(model_proto)
    return model_proto


# ------------------------------------------------------------------------------- samples
def _scene_frames(root: Path | None, registration: Registration | None = None):
    from deepfusenet.data.scene_pipeline import load_scene_frames

    if root is None or not (root / "masks").is_dir():
        return None
    return load_scene_frames(root, registration=registration)


def run_split_spec(run: RunInfo) -> str | None:
    """The segment stage's split as a spec (``train:a,b,val:c,test:d``), or None if not recorded."""
    if not run.segment_split:
        return None
    return ",".join(f"{part}:" + ",".join(names) for part, names in run.segment_split.items())


def collect_segment_samples(
    root: Path | None,
    split: str | None,
    options: exporter.ExportOptions,
    crop: int,
    registration: Registration | None = None,
) -> SegmentSamples:
    """Full test frames (with masks) and training crops of the run's scenes, else generated frames.

    Parameters
    ----------
    root : the run's scene folder (``visual/``, ``ir/``, ``masks/``), or None
    split : the run's split (``train:...,val:...,test:...``), or None (no calibration crops;
        the frames are then spread over all scenes)
    options : ``verify_pairs`` caps the number of frames, ``calibration_pairs`` the crops
    crop : side of the calibration crops (the run's training crop, ``run.image_size``)
    registration : the run's warp (:meth:`ModelInfo.warp`), so the frames are those it trained on
    """
    from deepfusenet.data.scene_pipeline import random_crops, split_scene_frames

    frames = _scene_frames(root, registration)
    if frames is None:
        why = "run.json names no scenes" if root is None else f"{root} is not a scene folder"
        rng = np.random.default_rng(options.seed)
        generated = [
            {
                name: rng.uniform(0, 255, (1, h, w, 3)).astype(np.float32)
                for name in ("visual", "thermal")
            }
            for h, w in GENERATED_FRAME_SIZES
        ]
        return SegmentSamples(generated, None, f"generated frames ({why})", None, why)
    if split is None:
        chosen = exporter.spread(frames, options.verify_pairs)
        return SegmentSamples(
            [frame.inputs() for frame in chosen],
            [frame.mask.astype(bool) for frame in chosen],
            f"{len(chosen)} full frames of {root} (split unknown)",
            None,
            "the run's split is unknown: pass --split to name its training and test scenes",
        )
    parts = split_scene_frames(root, split, registration=registration)
    test = exporter.spread(parts.get("test", []), options.verify_pairs)
    if not test:
        raise ValueError(f"--split {split!r} names no test scenes of {root}; name test:...")
    crops = random_crops(parts["train"], crop, options.seed)
    visual, thermal = zip(*[next(crops)[:2] for _ in range(options.calibration_pairs)], strict=True)
    calibration = {"visual": np.stack(visual), "thermal": np.stack(thermal).astype(np.float32)}
    return SegmentSamples(
        [frame.inputs() for frame in test],
        [frame.mask.astype(bool) for frame in test],
        f"{len(test)} full test frames of {root}",
        calibration,
        f"{options.calibration_pairs} random {crop}x{crop} crops of the {len(parts['train'])} "
        f"training scenes of {root}",
    )


def onnx_probabilities(path: Path, frames: Sequence[Frame], info: ModelInfo) -> list[np.ndarray]:
    """(H_i, W_i) vegetation probability of every frame from an ONNX file, one call per frame."""
    session = quantize.load_session(path)
    output = session.get_outputs()[0].name
    return [vegetation_of(session.run([output], frame)[0], info) for frame in frames]


def _keras_probabilities(model: keras.Model, frames: Sequence[Frame], info: ModelInfo):
    return [vegetation_of(model.predict(frame, verbose=0), info) for frame in frames]


def _max_diff(reference: Sequence[np.ndarray], candidate: Sequence[np.ndarray]) -> float:
    return max(float(np.max(np.abs(a - b))) for a, b in zip(reference, candidate, strict=True))


# ------------------------------------------------------------------------------- the export
def export_segmenter(
    model: keras.Model,
    run: RunInfo,
    run_path: Path,
    options: exporter.ExportOptions,
    *,
    log: Callable[[str], None] = print,
) -> list[exporter.Staged]:
    """Convert, verify on full frames, optionally quantise; returns the staged (temp) files.

    The caller (:func:`deepfusenet.export.exporter.run_export`) renames them into place.

    Raises
    ------
    deepfusenet.export.exporter.VerificationError
        float32 differs from Keras by more than ``options.tolerance`` on a frame, or the int8 copy
        fails :func:`int8_decision`: then :class:`~deepfusenet.export.exporter.CopyRefused`, whose
        ``kept`` is the verified float32 file (the caller writes it); otherwise the staged files
        are removed.
    ValueError
        Not a segmenter, run.json without ``segment_threshold``, a bad split.
    """
    if options.fp16:
        raise ValueError(
            "--fp16 is not offered for the segmenter; export float32 or --quantize int8"
        )
    output_name, channels = segmenter_output(model, str(options.model))
    info = segmenter_info_from_run(
        run,
        channels=channels,
        output=output_name,
        versions=onnx_export.library_versions(),
        source=str(run_path),
        source_model=options.model.name,
        opset=str(options.opset),
    )
    split = options.split or run_split_spec(run)
    root = options.data or (Path(run.segment_scenes) if run.segment_scenes else None)
    samples = collect_segment_samples(
        root, split, options, crop=run.segment_crop or run.image_size,
        registration=info.warp(str(run_path)),
    )  # fmt: skip
    staged: list[exporter.Staged] = []
    try:
        proto = segmenter_to_onnx(model, opset=options.opset, source=str(options.model))
        onnx_metadata.write_metadata(proto, info)
        fp32_temp = exporter._stage(proto, options.out)
        staged.append(exporter.Staged(fp32_temp, options.out, ""))
        fp32 = onnx_probabilities(fp32_temp, samples.frames, info)
        keras_probs = _keras_probabilities(onnx_export.float32_model(model), samples.frames, info)
        diff = _max_diff(keras_probs, fp32)
        sizes = dict.fromkeys(
            f"{f['visual'].shape[2]}x{f['visual'].shape[1]}" for f in samples.frames
        )
        log(f"fp32 ONNX vs Keras on {samples.source} ({', '.join(sizes)}): max |diff| {diff:.3g}")
        if samples.truths is not None:
            labels = [p > info.threshold for p in fp32]
            iou = metrics.pooled_metrics(labels, samples.truths)["iou"]
            log(f"  fp32 pooled IoU at threshold {info.threshold:.2f}: {iou:.4f}")
        if not diff <= options.tolerance:
            raise exporter.VerificationError(
                f"fp32 segmenter export differs from Keras by {diff:.3g} > tolerance "
                f"{options.tolerance:g} on full frames; nothing kept"
            )
        chosen = exporter.spread(samples.frames, parity_pairs.SEGMENTER_FRAMES)
        session = quantize.load_session(fp32_temp)
        outputs = [session.run([info.output], frame)[0] for frame in chosen]
        source = f"{len(chosen)} of the {samples.source}"
        exporter.store_parity_pairs(proto, fp32_temp, chosen, outputs, source, log)
        if options.quantize == "int8":
            try:
                staged.append(_export_int8(fp32_temp, fp32, info, samples, options, log))
            except exporter.CopyRefused as error:
                raise exporter.CopyRefused(str(error), staged) from error
    except exporter.CopyRefused:
        raise  # the verified float32 file stays staged: run_export writes it
    except BaseException:
        for item in staged:
            item.temp.unlink(missing_ok=True)
        raise
    return staged


def _export_int8(
    fp32_temp: Path,
    fp32: list[np.ndarray],
    info: ModelInfo,
    samples: SegmentSamples,
    options: exporter.ExportOptions,
    log: Callable[[str], None],
) -> exporter.Staged:
    if samples.calibration is None:
        raise exporter.CopyRefused(
            f"int8 needs training crops of the run's scenes to calibrate on: "
            f"{samples.calibration_source}"
        )
    out = options.out.with_suffix(".int8.onnx")
    temp = exporter._temp_path(out)
    scheme = options.int8_scheme
    log(f"int8 ({scheme} scheme): calibrating on {samples.calibration_source}")
    quantize.quantize_int8(
        fp32_temp, temp, samples.calibration, keep_float=SEGMENTER_KEEP_FLOAT, scheme=scheme
    )
    try:
        int8 = onnx_probabilities(temp, samples.frames, info)
        decision = int8_decision(fp32, int8, samples.truths, info.threshold)
        line = f"int8 ONNX vs fp32 ONNX on {samples.source}: {decision.describe()}"
        log(line)
        cpu = hardware.read_cpu()
        note = quantize.int8_scheme_note(scheme, cpu)
        log(f"  {note}")
        if not decision.accepted:
            raise exporter.CopyRefused(f"int8 segmenter refused ({decision.reason}; {note})")
        proto = onnx.load(str(temp))
        facts = {
            "calibration": samples.calibration_source,
            "int8_label_agreement": f"{decision.label_agreement:.5f} on {samples.source}",
            "int8_iou_drop_points": f"{decision.iou_drop_points:.3f}",
        }
        onnx_metadata.write_metadata(
            proto, replace(info, precision="int8-qdq", extra={**info.extra, **facts})
        )
        quantize.write_int8_scheme(proto, scheme, cpu)
        onnx.save(proto, str(temp))
    except BaseException:
        temp.unlink(missing_ok=True)
        raise
    return exporter.Staged(temp, out, line)
