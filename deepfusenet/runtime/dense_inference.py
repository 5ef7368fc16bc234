"""The runtime's dense path: one segmenter pass per frame (or unwrapped panorama), per-pixel output.

An exported segmenter (``deepfusenet.model_kind`` ``segmenter``, written by ``export.py``) takes
a whole frame pair of any size (the padding to its encoder stride is inside the graph) and gives
a vegetation probability per pixel, so there are no windows: :class:`DenseRuntime` feeds the frame
once. Per frame pair:

1. ``scale`` < 1: both frames are resized to ``round(H * scale) x round(W * scale)`` (area
   averaging) and the probability is resized back to ``H x W`` (bilinear): the model's cost falls
   with ``scale ** 2``;
2. a missing thermal frame (``--thermal`` not given) is fed as the fill pixel stored in the
   metadata (``deepfusenet.missing_stream_pixel``: the raw pixel that the in-graph preprocessing
   maps to zero, which modality dropout wrote in training); the per-frame record says so;
3. the vegetation probability is the output's channel (``vegetation_probability``) or the sum of
   the vegetation classes' channels (``class_probabilities``).

The mask is ``probability > threshold`` with the threshold chosen on validation (metadata
``deepfusenet.threshold``) unless the caller overrides it. NumPy, OpenCV and onnxruntime only.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from deepfusenet.runtime import engines
from deepfusenet.runtime.onnx_metadata import ModelInfo
from preprocessing.image_io import images_by_stem

DEFAULT_THRESHOLD = 0.5


def check_scale(scale: float) -> float:
    """``scale`` as a float in (0, 1], or ValueError naming ``--scale``."""
    value = float(scale)
    if not 0.0 < value <= 1.0:
        raise ValueError(
            f"--scale {scale}: the segmenter runs at a fraction in (0, 1] of the frame's "
            "resolution (e.g. 0.5 for a quarter of the pixels)"
        )
    return value


def scaled_shape(shape: Sequence[int], scale: float) -> tuple[int, int]:
    """(rows, columns) of a frame of ``shape`` at ``scale``, at least 1 x 1."""
    return tuple(max(1, int(round(int(size) * scale))) for size in shape[:2])


def _resize(image: np.ndarray, shape: tuple[int, int], shrink: bool) -> np.ndarray:
    interpolation = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return cv2.resize(image, (shape[1], shape[0]), interpolation=interpolation)


def fill_frame(info: ModelInfo, shape: Sequence[int]) -> np.ndarray:
    """(H, W, 3) float32 frame of the metadata's missing-stream pixel: what a camera that is down
    is fed.

    Raises
    ------
    ValueError
        The model's metadata records no fill pixel (an export from before it was stored).
    """
    if info.missing_stream_pixel is None:
        raise ValueError(
            "the model's metadata has no deepfusenet.missing_stream_pixel, so a missing stream "
            "cannot be fed as in training; give both --visual and --thermal, or re-export it"
        )
    pixel = np.asarray(info.missing_stream_pixel, np.float32)
    return np.broadcast_to(pixel, (int(shape[0]), int(shape[1]), 3)).copy()


def vegetation_of(output: np.ndarray, info: ModelInfo) -> np.ndarray:
    """(1, H, W, C) segmenter output -> (H, W) float32 vegetation probability.

    One sigmoid channel as it is; a softmax over classes summed over ``info.vegetation_classes``.
    """
    output = np.asarray(output, np.float32)[0]
    if info.dense_output == "vegetation_probability":
        return output[..., 0]
    return output[..., info.vegetation_indices].sum(axis=-1)


def _as_batch(image: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(
            f"{name} frame has shape {np.shape(image)}; expected (H, W) or (H, W, 3) pixels"
        )
    return np.ascontiguousarray(array[None], dtype=np.float32)


class DenseRuntime:
    """An exported segmenter in onnxruntime: per-pixel vegetation probability of whole frames.

    Parameters
    ----------
    model_path : ``.onnx`` file written by ``export.py`` for a ``segmenter.keras``
    threads : inference threads (default: the engine's choice, all cores)
    scale : run at this fraction of the frame's resolution, in (0, 1] (module docstring)
    session : an already opened session of ``model_path`` (then no engine options)
    engine, engine_precision, cache_dir : the inference engine
        (:func:`deepfusenet.runtime.engines.open_engine`: ``"onnxruntime"``, ``"openvino"`` or
        ``"auto"``; ``"fp32"`` / ``"bf16"`` or None; OpenVINO's compiled-model cache)

    Attributes
    ----------
    info : the file's :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo`
    threshold : the operating threshold of the metadata (else :data:`DEFAULT_THRESHOLD`)
    engine : the :class:`~deepfusenet.runtime.engines.EngineReport` of the engine it runs on
        (None when ``session`` was given)

    Raises
    ------
    ValueError
        The file is missing, not ONNX, not a segmenter export, or its graph disagrees with its
        metadata; a ``scale`` outside (0, 1].
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        threads: int | None = None,
        scale: float = 1.0,
        session: Any = None,
        engine: str = "onnxruntime",
        engine_precision: str | None = None,
        cache_dir: str | Path | None = None,
    ) -> None:
        self.path = Path(model_path)
        self.scale = check_scale(scale)
        self.session, self.engine = engines.runtime_session(
            self.path, session, engine=engine, precision=engine_precision, threads=threads,
            cache_dir=cache_dir,
        )  # fmt: skip
        props = self.session.get_modelmeta().custom_metadata_map
        self.info = ModelInfo.from_props(props, source=str(self.path))
        if not self.info.is_dense:
            raise ValueError(
                f"{self.path} is a window classifier ({self.info.model_kind}), not a segmenter; "
                "use deepfusenet.runtime.vegetation_runtime.VegetationRuntime"
            )
        graph_inputs = [value.name for value in self.session.get_inputs()]
        if graph_inputs != list(self.info.inputs):
            raise ValueError(
                f"{self.path}: graph inputs {graph_inputs} disagree with its metadata "
                f"{list(self.info.inputs)}; re-export the model"
            )
        self.threshold = DEFAULT_THRESHOLD if self.info.threshold is None else self.info.threshold

    @property
    def image_size(self) -> int:
        """The side of the training crops, pixels (the segmenter itself takes any frame size)."""
        return self.info.image_size

    def window_count(self, shape: Sequence[int], window=None, stride=None) -> int:
        """Model passes per frame: one (``shape``, ``window``, ``stride`` are not used)."""
        return 1

    def probability_map(
        self,
        visual_rgb: np.ndarray,
        thermal: np.ndarray | None,
        *,
        window: int | None = None,
        stride: int | None = None,
        label_region: int | None = None,
    ) -> np.ndarray:
        """Per-pixel vegetation probability of one frame pair (or panorama pair).

        Parameters
        ----------
        visual_rgb : (H, W, 3) RGB frame, 0-255
        thermal : (H, W) normalised thermal frame registered with ``visual_rgb`` (or (H, W, 3)),
            or None when the thermal camera is down (fed the metadata's fill pixel)
        window, stride, label_region : window options of the classifier path; must be None

        Returns
        -------
        (H, W) float32 ndarray in [0, 1].

        Raises
        ------
        ValueError
            Window options given, frames of different sizes, a bad frame shape, or a missing
            stream without a stored fill pixel.
        """
        given = {"window": window, "stride": stride, "label_region": label_region}
        if any(value is not None for value in given.values()):
            named = ", ".join(f"--{k.replace('_', '-')}" for k, v in given.items() if v is not None)
            raise ValueError(
                f"{named}: a segmenter takes the whole frame in one pass and has no windows; "
                "use --scale to trade resolution for speed"
            )
        height, width = np.shape(visual_rgb)[:2]
        if thermal is None:
            thermal = fill_frame(self.info, (height, width))
        elif np.shape(thermal)[:2] != (height, width):
            raise ValueError(
                f"visual frame ({width}x{height}) and thermal frame ({np.shape(thermal)[1]}x"
                f"{np.shape(thermal)[0]}, width x height) differ in size; register them first"
            )
        frames = {"visual": visual_rgb, "thermal": thermal}
        shape = scaled_shape((height, width), self.scale)
        if shape != (height, width):
            frames = {name: _resize(np.asarray(f), shape, True) for name, f in frames.items()}
        feeds = {name: _as_batch(frames[name], name) for name in self.info.inputs}
        (output,) = self.session.run([self.info.output], feeds)
        probability = vegetation_of(output, self.info)
        if probability.shape != (height, width):
            probability = _resize(probability, (height, width), False)
        return np.clip(probability, 0.0, 1.0).astype(np.float32, copy=False)


def visual_frames(visual: Path) -> list[tuple[str, Path, None]]:
    """``(name, visual file, None)`` for a frame or every image of a folder (no thermal camera).

    Raises
    ------
    ValueError
        The path is missing, or a folder holds no images or two of one stem.
    """
    if visual.is_file():
        return [(visual.stem, visual, None)]
    if not visual.is_dir():
        raise ValueError(f"{visual} does not exist")
    by_stem, duplicates = images_by_stem(visual)
    if duplicates:
        kept, skipped = duplicates[0]
        raise ValueError(
            f"{visual} has two images named {kept.stem!r} ({kept.name}, {skipped.name})"
        )
    if not by_stem:
        raise ValueError(f"{visual} holds no images (png, jpg, bmp, tif)")
    return [(stem, path, None) for stem, path in sorted(by_stem.items())]
