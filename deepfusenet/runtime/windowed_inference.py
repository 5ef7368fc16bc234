"""The one windowed-inference loop: a frame pair to a per-pixel vegetation probability.

A DeepFuseNet classifies square windows. The robot runtime (ONNX,
:class:`deepfusenet.runtime.vegetation_runtime.VegetationRuntime`) and the scene masks that
Table 24 measures (Keras or ONNX, :mod:`deepfusenet.scenes.scene_masks`) both hand their model to
:func:`probability_map` as a ``predict`` callable, so the robot's mask is the mask Table 24
measured. Per frame pair:

1. padding: a frame smaller than the window is padded to one window by edge replication (bottom
   and right), and cropped back at the end;
2. window placement: :func:`deepfusenet.runtime.windows.window_origins` (steps of ``stride``, a
   last window flush with each edge);
3. batching: ``batch_size`` windows at a time are resized to the model's ``S x S``
   (:func:`preprocessing.image_io.resize_square` in the frame's dtype, the resize training
   applies to its pairs), the thermal window repeated on 3 channels, both as float32, and
   classified by one ``predict`` call;
4. pooling: each window's probability is averaged over the pixels it covers
   (:func:`deepfusenet.runtime.windows.pool_to_pixels`); for a model trained on windows labelled
   by their centre (``scene_patches --label-region K``) over each window's central ``K x K``
   pixels, pixels no centre covers (near the edges) taking the whole-window average.

NumPy and OpenCV only: no TensorFlow.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from deepfusenet.runtime.windows import extract_windows, pool_to_pixels, window_origins
from preprocessing.image_io import resize_square

VegetationPredictor = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""``predict(visual, thermal) -> (N,)``: the vegetation probability of N windows, given as two
``(N, S, S, 3)`` float32 batches of raw pixels 0-255 (visual RGB; thermal grey on 3 channels)."""


def resolve_windows(
    image_size: int, window: int | None = None, stride: int | None = None
) -> tuple[int, int]:
    """The window side and step in frame pixels: ``window`` (default the model's ``S``) and
    ``stride`` (default half the window, at least 1).

    Raises
    ------
    ValueError
        A non-positive window or stride.
    """
    window = int(window or image_size)
    stride = int(stride or max(1, window // 2))
    if window <= 0 or stride <= 0:
        raise ValueError(f"window ({window}) and stride ({stride}) must be positive")
    return window, stride


def resolve_label_region(
    window: int, label_region: int | None = None, trained_label_region: int | None = None
) -> int | None:
    """The side of the central square each window's probability is pooled over.

    Parameters
    ----------
    window : window side in frame pixels
    label_region : an explicit choice (the command lines' ``--label-region``), in frame pixels
    trained_label_region : the model's own (run.json ``label_region``, ONNX metadata
        ``deepfusenet.label_region``): the central square whose mask labelled each training
        window, in pixels of the training window, as ``scene_patches`` records it in
        ``patches.json``

    Returns
    -------
    ``label_region`` when given, else ``trained_label_region``; None (pool over the whole window)
    when neither is given or the model's is not smaller than the window.

    Raises
    ------
    ValueError
        An explicit ``label_region`` outside 1..window.
    """
    if label_region is not None:
        if not 0 < label_region <= window:
            raise ValueError(f"label_region ({label_region}) must lie in 1..window ({window})")
        return int(label_region)
    if trained_label_region is None or trained_label_region >= window:
        return None
    return int(trained_label_region)


def frame_window_origins(shape: tuple[int, int], window: int, stride: int) -> np.ndarray:
    """(N, 2) top-left corners of the windows :func:`probability_map` classifies on a frame of
    ``shape`` (H, W): the frame's, or one window's where padding makes it that large."""
    height, width = shape
    return window_origins(max(height, window), max(width, window), window, stride)


def _resize_windows(windows: np.ndarray, size: int) -> np.ndarray:
    """(N, W, W[, C]) -> (N, S, S[, C]) in the windows' own dtype."""
    if windows.shape[1] == size:
        return windows
    return np.stack([resize_square(w, size) for w in windows])


def probability_map(
    predict: VegetationPredictor,
    visual: np.ndarray,
    thermal: np.ndarray,
    *,
    image_size: int,
    window: int | None = None,
    stride: int | None = None,
    batch_size: int = 32,
    label_region: int | None = None,
    trained_label_region: int | None = None,
    show_progress: bool = False,
) -> np.ndarray:
    """Per-pixel vegetation probability of one frame pair (module docstring).

    Parameters
    ----------
    predict : :data:`VegetationPredictor` of the model
    visual : (H, W, 3) RGB frame, 0-255 (uint8 as read by ``image_io.read_visual``)
    thermal : (H, W) thermal frame, 0-255 (``image_io.read_thermal``), registered with ``visual``
    image_size : the model's input side ``S``, pixels
    window : window side in frame pixels (default ``S``); windows are resized to ``S``
    stride : window step in frame pixels (default half the window)
    batch_size : windows per ``predict`` call
    label_region, trained_label_region : the pooling region, see :func:`resolve_label_region`
    show_progress : draw a progress bar of the batches on stderr (:func:`progress`)

    Returns
    -------
    (H, W) float32 in [0, 1]: the mean vegetation probability of the windows (or window centres)
    covering each pixel.

    Raises
    ------
    ValueError
        Frames of other shapes or of different sizes, a non-positive window, stride or batch size,
        a ``label_region`` outside 1..window, or a ``predict`` answer that is not (N,).
    """
    window, stride = resolve_windows(image_size, window, stride)
    if batch_size <= 0:
        raise ValueError(
            f"window ({window}), stride ({stride}) and batch size ({batch_size}) must be positive"
        )
    region = resolve_label_region(window, label_region, trained_label_region)
    visual, thermal = np.asarray(visual), np.asarray(thermal)
    if visual.ndim != 3 or visual.shape[2] != 3 or thermal.shape != visual.shape[:2]:
        raise ValueError(
            f"visual frame {visual.shape} and thermal frame {thermal.shape} must be (H, W, 3) and "
            "(H, W) of the same size (they differ in size or shape); register / resize them to "
            "the same pixel grid first"
        )
    height, width = thermal.shape
    pad_rows, pad_cols = max(0, window - height), max(0, window - width)
    if pad_rows or pad_cols:
        visual = np.pad(visual, ((0, pad_rows), (0, pad_cols), (0, 0)), mode="edge")
        thermal = np.pad(thermal, ((0, pad_rows), (0, pad_cols)), mode="edge")
    thermal = thermal.astype(np.float32)
    origins = window_origins(thermal.shape[0], thermal.shape[1], window, stride)
    scores = np.empty(len(origins), dtype=np.float32)
    starts = range(0, len(origins), batch_size)
    for start in progress(starts, len(starts), "windows", enabled=show_progress):
        batch = origins[start : start + batch_size]
        v = _resize_windows(extract_windows(visual, batch, window), image_size)
        t = _resize_windows(extract_windows(thermal, batch, window), image_size)
        t = np.repeat(t[..., None], 3, axis=3)
        answer = np.asarray(predict(v.astype(np.float32), t.astype(np.float32)))
        if answer.shape != (len(batch),):
            raise ValueError(
                f"predict returned shape {answer.shape} for {len(batch)} windows; expected "
                f"({len(batch)},) vegetation probabilities"
            )
        scores[start : start + len(batch)] = answer
    pooled = pool_to_pixels(scores, origins, window, thermal.shape)
    if region is not None and region != window:
        inset = (window - region) // 2
        central = pool_to_pixels(scores, origins + inset, region, thermal.shape)
        pooled = np.where(np.isnan(central), pooled, central)
    return np.clip(pooled[:height, :width], 0.0, 1.0)


def progress(items: Iterable, total: int, label: str, *, enabled: bool | None = None) -> Iterator:
    """Yield ``items`` while drawing a progress bar on stderr.

    ``enabled=None`` draws it for 5 items or more. On a terminal the bar redraws in place; in a
    log file it prints a line at every tenth of the way.
    """
    show = total >= 5 if enabled is None else enabled
    tty = sys.stderr.isatty()
    started = time.perf_counter()
    last_tenth = -1
    for done, item in enumerate(items, start=1):
        yield item
        if not show:
            continue
        elapsed = time.perf_counter() - started
        eta = elapsed / done * (total - done)
        filled = int(30 * done / max(total, 1))
        line = f"{label} [{'#' * filled}{'.' * (30 - filled)}] {done}/{total} {elapsed:.0f}s, ~{eta:.0f}s left"
        tenth = int(10 * done / max(total, 1))
        if tty:
            print("\r" + line, end="\n" if done == total else "", file=sys.stderr, flush=True)
        elif tenth != last_tenth:
            print(line, file=sys.stderr, flush=True)
        last_tenth = tenth
