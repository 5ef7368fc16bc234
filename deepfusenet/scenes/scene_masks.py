"""Per-pixel vegetation probability and masks from a trained DeepFuseNet applied over whole scenes.

The network classifies square windows; a scene is cut into overlapping windows
(:func:`deepfusenet.runtime.windows.window_origins`), each window is resized to the model's input size,
classified in batches, and its vegetation probability (the sum of the softmax over the run's
``vegetation_classes``) is averaged over the pixels it covers
(:func:`deepfusenet.runtime.windows.pool_to_pixels`). A mask is that probability at an operating point
(``probability > threshold``, the same rule as the ROC curves of ``preprocessing.metrics``).

Models: a run folder (``RUN/deepfusenet.keras`` + ``RUN/run.json``), a ``.keras`` file beside its
``run.json``, or an ``.onnx`` export (class names, vegetation classes and input size read from its
metadata). Keras is imported only for Keras models.

CLI::

    python -m deepfusenet.scenes.scene_masks --model RUN --scenes DIR --out DIR [--window N --stride N
        --threshold 0.5 --batch-size 32]

writes ``OUT/probability/<name>.png`` (8-bit, 255 = probability 1) and ``OUT/masks/<name>.png``
(255 = vegetation).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepfusenet.runtime.windows import extract_windows, pool_to_pixels, window_origins
from deepfusenet.scenes.scene_patches import Scene, discover_scenes, write_png_atomic
from preprocessing.image_io import read_thermal, read_visual, resize_square

MODEL_FILE = "deepfusenet.keras"
RUN_FILE = "run.json"


@dataclass
class WindowClassifier:
    """A two-input window classifier, whatever its format.

    Attributes
    ----------
    predict : callable (visual (N,S,S,3) float32 0-255, thermal (N,S,S,3) float32 0-255) -> (N, C)
        class probabilities in ``classes`` order
    classes : class names in output order
    vegetation_classes : the classes whose probabilities add up to "vegetation"
    image_size : S, the side the model takes
    source : where it was loaded from (for reports)
    """

    predict: Callable[[np.ndarray, np.ndarray], np.ndarray]
    classes: list[str]
    vegetation_classes: list[str]
    image_size: int
    source: str

    def vegetation_probability(self, visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        """(N,S,S,3) x 2 -> (N,) float32: the summed probability of the vegetation classes."""
        probabilities = np.asarray(self.predict(visual, thermal), dtype=np.float32)
        if probabilities.ndim != 2 or probabilities.shape[1] != len(self.classes):
            raise ValueError(
                f"model {self.source} returned shape {probabilities.shape}; expected (N, "
                f"{len(self.classes)}) for classes {self.classes}"
            )
        columns = [self.classes.index(name) for name in self.vegetation_classes]
        return probabilities[:, columns].sum(axis=1)


def _check_classes(classes: list[str], vegetation: list[str], source: str) -> None:
    if not classes or not vegetation:
        raise ValueError(
            f"{source}: classes {classes} / vegetation_classes {vegetation} must both be non-empty"
        )
    unknown = [name for name in vegetation if name not in classes]
    if unknown:
        raise ValueError(f"{source}: vegetation_classes {unknown} are not among classes {classes}")


def _keras_classifier(model_path: Path, run_path: Path) -> WindowClassifier:
    from deepfusenet.training.run_info import RunInfo

    if not run_path.is_file():
        raise ValueError(
            f"{run_path} is missing: a Keras model needs the run.json of its run folder (classes, vegetation_classes, image_size)"
        )
    run = RunInfo.read(run_path)
    classes, vegetation = list(run.classes), list(run.vegetation_classes)
    image_size = run.image_size
    _check_classes(classes, vegetation, str(run_path))
    from deepfusenet.models.model_io import load_model

    model = load_model(model_path)
    names = [tensor.name.split(":")[0] for tensor in model.inputs]
    if sorted(names) != ["thermal", "visual"]:
        raise ValueError(
            f"model {model_path} has inputs {names}; DeepFuseNet needs inputs named 'visual' and 'thermal'"
        )

    def predict(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        return np.asarray(model.predict_on_batch({"visual": visual, "thermal": thermal}))

    return WindowClassifier(predict, classes, vegetation, image_size, str(model_path))


def _onnx_classifier(model_path: Path) -> WindowClassifier:
    """An ONNX export run with onnxruntime; its settings come from the file's metadata."""
    from deepfusenet.runtime.onnx_metadata import ModelInfo, load_session

    session = load_session(model_path)
    info = ModelInfo.from_props(session.get_modelmeta().custom_metadata_map, source=str(model_path))
    names = sorted(item.name for item in session.get_inputs())
    if names != ["thermal", "visual"]:
        raise ValueError(
            f"ONNX model {model_path} has inputs {names}; expected 'visual' and 'thermal'"
        )
    output = session.get_outputs()[0].name

    def predict(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
        return session.run([output], {"visual": visual, "thermal": thermal})[0]

    return WindowClassifier(
        predict,
        list(info.classes),
        list(info.vegetation_classes),
        int(info.image_size),
        str(model_path),
    )


def load_classifier(path: str | Path) -> WindowClassifier:
    """Load a DeepFuseNet window classifier from a run folder, a ``.keras`` file or an ``.onnx`` file.

    Raises
    ------
    ValueError
        The path does not exist, is of another kind, lacks its run.json / metadata, or the model
        lacks the inputs ``visual`` and ``thermal``.
    """
    path = Path(path)
    if path.is_dir():
        if not (path / MODEL_FILE).is_file():
            raise ValueError(
                f"run folder {path} has no {MODEL_FILE}; train one with python train.py --out {path}"
            )
        return _keras_classifier(path / MODEL_FILE, path / RUN_FILE)
    if not path.is_file():
        raise ValueError(
            f"model {path} does not exist; give a run folder, a .keras file or an .onnx file"
        )
    if path.suffix == ".keras":
        return _keras_classifier(path, path.parent / RUN_FILE)
    if path.suffix == ".onnx":
        return _onnx_classifier(path)
    raise ValueError(f"model {path} is neither a run folder, a .keras file nor an .onnx file")


def _resize_windows(windows: np.ndarray, size: int) -> np.ndarray:
    """(N, W, W[, C]) -> (N, S, S[, C]) with :func:`~preprocessing.image_io.resize_square`, the
    resize training applies to its pairs, in the windows' own dtype."""
    if windows.shape[1] == size:
        return windows
    return np.stack([resize_square(w, size) for w in windows])


def vegetation_probability_map(
    classifier: WindowClassifier,
    visual: np.ndarray,
    thermal: np.ndarray,
    *,
    window: int | None = None,
    stride: int | None = None,
    batch_size: int = 32,
    centre: int | None = None,
) -> np.ndarray:
    """Per-pixel vegetation probability of one scene.

    Parameters
    ----------
    classifier : from :func:`load_classifier`
    visual : (H, W, 3) uint8 RGB frame
    thermal : (H, W) float32 thermal frame, 0-255 (:func:`preprocessing.image_io.read_thermal`)
    window : window side in scene pixels (default: the model's input size); windows are resized to
        the model's input size
    stride : window step in pixels (default: half the window)
    batch_size : windows per forward pass
    centre : pool each window's probability over its central ``centre x centre`` pixels only (for
        a model trained on windows labelled by their centre, ``scene_patches --label-region``);
        pixels no centre covers (near the frame's edge) take the whole-window average. None: the
        whole window.

    Returns
    -------
    (H, W) float32 in [0, 1]: the mean vegetation probability of the windows (or window centres)
    covering each pixel. A frame smaller than the window is padded by edge replication, then
    cropped back.

    Raises
    ------
    ValueError
        Mismatched frame sizes, non-positive window, stride or batch size, or a ``centre`` outside
        1..window.
    """
    window = int(window or classifier.image_size)
    stride = int(stride or max(1, window // 2))
    if centre is not None and not 0 < centre <= window:
        raise ValueError(f"centre ({centre}) must lie in 1..window ({window})")
    if window <= 0 or stride <= 0 or batch_size <= 0:
        raise ValueError(
            f"window ({window}), stride ({stride}) and batch size ({batch_size}) must be positive"
        )
    if visual.ndim != 3 or visual.shape[2] != 3 or thermal.shape != visual.shape[:2]:
        raise ValueError(
            f"visual {visual.shape} must be (H, W, 3) and thermal {thermal.shape} (H, W) of the same size"
        )
    height, width = thermal.shape
    pad_rows, pad_cols = max(0, window - height), max(0, window - width)
    if pad_rows or pad_cols:
        visual = np.pad(visual, ((0, pad_rows), (0, pad_cols), (0, 0)), mode="edge")
        thermal = np.pad(thermal, ((0, pad_rows), (0, pad_cols)), mode="edge")
    origins = window_origins(thermal.shape[0], thermal.shape[1], window, stride)
    scores = np.empty(len(origins), dtype=np.float32)
    for start in range(0, len(origins), batch_size):
        batch = origins[start : start + batch_size]
        v = _resize_windows(extract_windows(visual, batch, window), classifier.image_size).astype(
            np.float32
        )
        t = _resize_windows(
            extract_windows(thermal.astype(np.float32), batch, window), classifier.image_size
        )
        t = np.repeat(t[..., None], 3, axis=3).astype(np.float32)
        scores[start : start + len(batch)] = classifier.vegetation_probability(v, t)
    pooled = pool_to_pixels(scores, origins, window, thermal.shape)
    if centre is not None and centre != window:
        inset = (window - centre) // 2
        central = pool_to_pixels(scores, origins + inset, centre, thermal.shape)
        pooled = np.where(np.isnan(central), pooled, central)
    return np.clip(pooled[:height, :width], 0.0, 1.0)


def scene_probability_map(
    classifier: WindowClassifier,
    scene: Scene,
    *,
    window: int | None = None,
    stride: int | None = None,
    batch_size: int = 32,
    centre: int | None = None,
) -> np.ndarray:
    """:func:`vegetation_probability_map` of a scene read from its files.

    Parameters
    ----------
    classifier : from :func:`load_classifier`
    scene : a :class:`deepfusenet.scenes.scene_patches.Scene`; ``scene.visual`` is read with
        :func:`~preprocessing.image_io.read_visual`, ``scene.ir`` with
        :func:`~preprocessing.image_io.read_thermal`
    window, stride, batch_size, centre : as in :func:`vegetation_probability_map`

    Returns
    -------
    (H, W) float32 ndarray in [0, 1].
    """
    return vegetation_probability_map(
        classifier,
        read_visual(scene.visual),
        read_thermal(scene.ir),
        window=window,
        stride=stride,
        batch_size=batch_size,
        centre=centre,
    )


def add_windowing_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Add ``--window``, ``--stride``, ``--batch-size`` and ``--centre`` (the arguments of
    :func:`vegetation_probability_map`) to a command line, with the same defaults everywhere."""
    parser.add_argument(
        "--window", type=int, help="window side in scene pixels (default: model input size)"
    )
    parser.add_argument("--stride", type=int, help="window step (default: half the window)")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--centre", type=int, help="pool over the central N x N pixels (models from --label-region)"
    )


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


def mask_scenes(
    model: str | Path | WindowClassifier,
    scenes: str | Path,
    out: str | Path,
    *,
    window: int | None = None,
    stride: int | None = None,
    threshold: float = 0.5,
    batch_size: int = 32,
    centre: int | None = None,
    show_progress: bool | None = None,
) -> dict[str, float]:
    """Write the probability map and mask of every scene in a folder (masks/ not needed).

    Returns
    -------
    dict scene name -> seconds it took (windows, inference and pooling).

    Raises
    ------
    ValueError
        A threshold outside [0, 1], a scene folder without ``visual/`` and ``ir/`` or with
        unpaired files, a model :func:`load_classifier` refuses, or windowing arguments
        :func:`vegetation_probability_map` refuses.
    """
    if not 0.0 <= threshold <= 1.0:
        raise ValueError(f"--threshold {threshold} must be a probability in [0, 1]")
    classifier = model if isinstance(model, WindowClassifier) else load_classifier(model)
    found = discover_scenes(scenes, require_masks=False)
    out = Path(out)
    seconds = {}
    for scene in progress(found, len(found), "scenes", enabled=show_progress):
        started = time.perf_counter()
        probability = scene_probability_map(
            classifier,
            scene,
            window=window,
            stride=stride,
            batch_size=batch_size,
            centre=centre,
        )
        seconds[scene.name] = time.perf_counter() - started
        write_png_atomic(
            out / "probability" / f"{scene.name}.png", np.rint(probability * 255).astype(np.uint8)
        )
        write_png_atomic(
            out / "masks" / f"{scene.name}.png",
            np.where(probability > threshold, 255, 0).astype(np.uint8),
        )
    return seconds


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (2 on a user error, message on stderr)."""
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.scenes.scene_masks", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--model", required=True, type=Path, help="run folder, .keras or .onnx file"
    )
    parser.add_argument("--scenes", required=True, type=Path, help="folder with visual/ and ir/")
    parser.add_argument("--out", required=True, type=Path)
    add_windowing_options(parser)
    parser.add_argument(
        "--threshold", type=float, default=0.5, help="vegetation probability of the mask"
    )
    args = parser.parse_args(argv)
    try:
        seconds = mask_scenes(
            args.model,
            args.scenes,
            args.out,
            window=args.window,
            stride=args.stride,
            threshold=args.threshold,
            batch_size=args.batch_size,
            centre=args.centre,
        )
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(
        f"wrote {len(seconds)} masks to {args.out} ({np.mean(list(seconds.values())):.3f} s/frame)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
