"""Per-pixel vegetation probability and masks from a trained DeepFuseNet applied over whole scenes.

The network classifies square windows; a scene goes through the kit's one windowed-inference loop,
:func:`deepfusenet.runtime.windowed_inference.probability_map` (the robot runtime's too): windows
placed over the frame (padded when smaller than a window), resized to the model's input size,
classified in batches, and each window's vegetation probability (the sum of the softmax over the
run's ``vegetation_classes``) averaged over the pixels it covers, or over its central label region
for a model trained on windows labelled by their centre. A mask is that probability at an
operating point (``probability > threshold``, the same rule as the ROC curves of
``preprocessing.metrics``).

Models: a run folder (``RUN/deepfusenet.keras`` + ``RUN/run.json``), a ``.keras`` file beside its
``run.json``, or an ``.onnx`` export (class names, vegetation classes, input size and label region
read from its metadata). Keras is imported only for Keras models. The label region is the model's
own (run.json ``label_region``, ONNX ``deepfusenet.label_region``); ``--label-region`` overrides it.

CLI::

    python -m deepfusenet.scenes.scene_masks --model RUN --scenes DIR --out DIR [--window N --stride N
        --label-region N --threshold 0.5 --batch-size 32]

writes ``OUT/probability/<name>.png`` (8-bit, 255 = probability 1) and ``OUT/masks/<name>.png``
(255 = vegetation).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepfusenet.runtime import windowed_inference
from deepfusenet.runtime.windowed_inference import progress
from preprocessing.image_io import read_thermal, read_visual
from preprocessing.scene_io import Scene, discover_scenes, write_png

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
    label_region : the central square whose mask labelled each training window, in pixels of the
        training window (run.json ``label_region`` / ONNX ``deepfusenet.label_region``); None:
        the whole window
    """

    predict: Callable[[np.ndarray, np.ndarray], np.ndarray]
    classes: list[str]
    vegetation_classes: list[str]
    image_size: int
    source: str
    label_region: int | None = None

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
    label_region = run.label_region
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

    return WindowClassifier(predict, classes, vegetation, image_size, str(model_path), label_region)


def _onnx_classifier(model_path: Path) -> WindowClassifier:
    """An ONNX export in the robot runtime; its settings come from the file's metadata."""
    from deepfusenet.runtime.vegetation_runtime import VegetationRuntime

    # The windowed-inference loop batches the windows: one onnxruntime call per batch it sends.
    runtime = VegetationRuntime(model_path, batch_size=sys.maxsize)
    names = sorted(runtime.info.inputs)
    if names != ["thermal", "visual"]:
        raise ValueError(
            f"ONNX model {model_path} has inputs {names}; expected 'visual' and 'thermal'"
        )
    return WindowClassifier(
        runtime.predict_pair,
        list(runtime.info.classes),
        list(runtime.info.vegetation_classes),
        runtime.image_size,
        str(model_path),
        runtime.info.label_region,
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


def vegetation_probability_map(
    classifier: WindowClassifier,
    visual: np.ndarray,
    thermal: np.ndarray,
    *,
    window: int | None = None,
    stride: int | None = None,
    batch_size: int = 32,
    label_region: int | None = None,
) -> np.ndarray:
    """Per-pixel vegetation probability of one scene, by the windowed-inference loop.

    Parameters
    ----------
    classifier : from :func:`load_classifier`
    visual : (H, W, 3) uint8 RGB frame
    thermal : (H, W) float32 thermal frame, 0-255 (:func:`preprocessing.image_io.read_thermal`)
    window : window side in scene pixels (default: the model's input size); windows are resized to
        the model's input size
    stride : window step in pixels (default: half the window)
    batch_size : windows per forward pass
    label_region : pool each window's probability over its central ``label_region x
        label_region`` pixels; pixels no centre covers (near the frame's edge) take the
        whole-window average. Default: the model's own ``classifier.label_region`` (whole window
        when it has none or it is not smaller than the window).

    Returns
    -------
    (H, W) float32 in [0, 1]: the mean vegetation probability of the windows (or window centres)
    covering each pixel. A frame smaller than the window is padded by edge replication, then
    cropped back.

    Raises
    ------
    ValueError
        Mismatched frame sizes, non-positive window, stride or batch size, or a ``label_region``
        outside 1..window (see :func:`deepfusenet.runtime.windowed_inference.probability_map`).
    """
    return windowed_inference.probability_map(
        classifier.vegetation_probability,
        visual,
        thermal,
        image_size=classifier.image_size,
        window=window,
        stride=stride,
        batch_size=batch_size,
        label_region=label_region,
        trained_label_region=classifier.label_region,
    )


def scene_probability_map(
    classifier: WindowClassifier,
    scene: Scene,
    *,
    window: int | None = None,
    stride: int | None = None,
    batch_size: int = 32,
    label_region: int | None = None,
) -> np.ndarray:
    """:func:`vegetation_probability_map` of a scene read from its files.

    Parameters
    ----------
    classifier : from :func:`load_classifier`
    scene : a :class:`preprocessing.scene_io.Scene`; ``scene.visual`` is read with
        :func:`~preprocessing.image_io.read_visual`, ``scene.ir`` with
        :func:`~preprocessing.image_io.read_thermal`
    window, stride, batch_size, label_region : as in :func:`vegetation_probability_map`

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
        label_region=label_region,
    )


def add_windowing_options(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Add ``--window``, ``--stride``, ``--batch-size`` and ``--label-region`` (the arguments of
    :func:`vegetation_probability_map`) to a command line, with the same defaults everywhere."""
    parser.add_argument(
        "--window", type=int, help="window side in scene pixels (default: model input size)"
    )
    parser.add_argument("--stride", type=int, help="window step (default: half the window)")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--label-region",
        type=int,
        help="pool over each window's central N x N pixels (default: the model's label region "
        "from run.json / the ONNX metadata, else the whole window)",
    )


def mask_scenes(
    model: str | Path | WindowClassifier,
    scenes: str | Path,
    out: str | Path,
    *,
    window: int | None = None,
    stride: int | None = None,
    threshold: float = 0.5,
    batch_size: int = 32,
    label_region: int | None = None,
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
            label_region=label_region,
        )
        seconds[scene.name] = time.perf_counter() - started
        write_png(
            out / "probability" / f"{scene.name}.png", np.rint(probability * 255).astype(np.uint8)
        )
        write_png(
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
            label_region=args.label_region,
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
