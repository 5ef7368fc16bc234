"""The robot runtime: vegetation masks from a visual + thermal frame pair with an exported model.

Imports onnxruntime, NumPy, OpenCV and the kit's TensorFlow-free modules only (``image_io``,
``windowed_inference``, ``onnx_metadata``, ``preprocessing.omni``, ``preprocessing.scene_io``,
``preprocessing.staged_outputs``): it runs where TensorFlow is not installed.
Every setting (classes, vegetation classes, input names and size, label region) comes from the
ONNX file's metadata, written by ``export.py``.

Pipeline per frame pair: read (``image_io.read_visual`` / ``read_thermal``, i.e. the kit's thermal
normalisation) -> optionally unwrap both O-D donut frames to panoramas (``preprocessing.omni``) ->
optionally warp the thermal frame onto the visual one (``--registration reg.json`` from
``python -m preprocessing.register``; for an O-D rig's registration both frames are unwrapped with
their own camera's geometry first, :func:`preprocessing.registration_file.aligned_pair`; without
the option, the warp the model was trained with when its metadata carries one,
``deepfusenet.registration``) ->
the kit's one windowed-inference loop, :func:`deepfusenet.runtime.windowed_inference.probability_map`
(padding, windows resized to the model's ``S x S``, one batched onnxruntime call per
``batch_size`` windows, each window's vegetation probability averaged over the pixels it covers,
or over its central label region for a model trained on window centres) -> mask = probability >
threshold. ``scene_masks`` and ``compare`` run the same loop, so this mask is the one they measure.

CLI::

    python -m deepfusenet.runtime --model deepfusenet.onnx --visual V --thermal T --out DIR \\
        [--calib calib.json | --donut-centre CX,CY --r-inner R --r-outer R | --geometry geometry.json] \\
        [--registration reg.json] [--window PX --stride PX --label-region PX --threshold P]

``V`` / ``T`` are two files or two folders (frames paired by file stem).

A segmenter export (metadata ``model_kind`` ``segmenter``) takes the dense path instead of the
windows (:mod:`deepfusenet.runtime.dense_inference`): one pass per frame or panorama,
``--scale s`` to run at a lower resolution, ``--thermal`` optional (the missing stream is fed the
fill pixel of its training, and the outputs say so), the threshold from the metadata. ``DIR`` receives
``<name>_mask.png`` (255 = vegetation), ``<name>_overlay.png`` and ``timing.json`` / ``timing.csv``
(``timing.json``'s summary records the registration file, model and matrix applied, and its
``source``: ``--registration`` or ``model metadata``).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from deepfusenet.runtime import dense_inference, engines, hardware, windowed_inference
from deepfusenet.runtime.onnx_metadata import ModelInfo
from preprocessing.atomic_io import write_bytes_atomic
from preprocessing.image_io import read_thermal, read_visual, resize_square
from preprocessing.registration_file import Registration, aligned_pair, read_registration
from preprocessing.scene_io import overlay, pair_scene_folders, write_png
from preprocessing.staged_outputs import staged_outputs

DEFAULT_THRESHOLD = 0.5
DEFAULT_BATCH_SIZE = 8
RESIZE_DTYPES = (np.uint8, np.uint16, np.float32)  # resized as they are; others as float32


def to_model_input(images: np.ndarray, image_size: int, name: str = "input") -> np.ndarray:
    """Frames -> the model's ``(N, S, S, 3)`` float32 raw-pixel batch.

    Parameters
    ----------
    images : one frame ``(H, W)`` (thermal) or ``(H, W, 3)`` (visual RGB / thermal x3), or a batch
        ``(N, H, W)`` (thermal) or ``(N, H, W, 3)``; any numeric dtype, values 0-255
    image_size : the model's side ``S``; frames of another size are resized as training resizes
        its pairs (:func:`~preprocessing.image_io.resize_square`, in the frame's own dtype: uint8
        visual frames are rounded to uint8 after resizing, as in ``pipeline.load_pair``)
    name : input name used in error messages

    Returns
    -------
    (N, S, S, 3) float32 ndarray, C-contiguous.

    Raises
    ------
    ValueError
        A shape that is none of the above.
    """
    array = np.asarray(images)
    if array.ndim == 2 or (array.ndim == 3 and array.shape[-1] == 3):
        array = array[None]
    if array.ndim == 3:
        array = np.repeat(array[..., None], 3, axis=3)
    if array.ndim != 4 or array.shape[-1] != 3:
        raise ValueError(
            f"{name}: got an array of shape {np.shape(images)}; expected (H, W), (H, W, 3), "
            "(N, H, W) or (N, H, W, 3) pixels"
        )
    if array.shape[1:3] != (image_size, image_size):
        if array.dtype not in RESIZE_DTYPES:
            array = array.astype(np.float32)
        array = np.stack([resize_square(frame, image_size) for frame in array])
    return np.ascontiguousarray(array, dtype=np.float32)


class VegetationRuntime:
    """An exported DeepFuseNet model loaded into onnxruntime, with its metadata.

    Parameters
    ----------
    model_path : ``.onnx`` file written by ``export.py``
    threads : inference threads (default: the engine's choice, all cores)
    batch_size : windows per inference call
    session : an already opened session of ``model_path`` (then no engine options)
    engine, engine_precision, cache_dir : the inference engine
        (:func:`deepfusenet.runtime.engines.open_engine`: ``"onnxruntime"``, ``"openvino"`` or
        ``"auto"``; ``"fp32"`` / ``"bf16"`` or None; OpenVINO's compiled-model cache)

    Attributes
    ----------
    info : :class:`~deepfusenet.runtime.onnx_metadata.ModelInfo` read from the file
    engine : the :class:`~deepfusenet.runtime.engines.EngineReport` of the engine it runs on
        (None when ``session`` was given)

    Raises
    ------
    ValueError
        The file is missing, not ONNX, carries no DeepFuseNet metadata, or its inputs / output
        disagree with that metadata.

    Examples
    --------
    >>> runtime = VegetationRuntime("deepfusenet.onnx")  # doctest: +SKIP
    >>> runtime.predict_pair(visual_rgb, thermal).shape  # doctest: +SKIP
    (1, 4)
    """

    def __init__(
        self,
        model_path: str | Path,
        *,
        threads: int | None = None,
        batch_size: int = DEFAULT_BATCH_SIZE,
        session=None,
        engine: str = "onnxruntime",
        engine_precision: str | None = None,
        cache_dir: str | Path | None = None,
    ) -> None:
        path = Path(model_path)
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.session, self.engine = engines.runtime_session(
            path, session, engine=engine, precision=engine_precision, threads=threads,
            cache_dir=cache_dir,
        )  # fmt: skip
        props = self.session.get_modelmeta().custom_metadata_map
        self.info: ModelInfo = ModelInfo.from_props(props, source=str(path))
        if self.info.is_dense:
            raise ValueError(f"{path} is a segmenter: open it with open_runtime (dense path)")
        graph_inputs = [value.name for value in self.session.get_inputs()]
        if graph_inputs != list(self.info.inputs):
            raise ValueError(
                f"{path}: graph inputs {graph_inputs} disagree with its metadata "
                f"{list(self.info.inputs)}; re-export the model"
            )
        self.path = path
        self.batch_size = int(batch_size)

    @property
    def image_size(self) -> int:
        """The model's input side ``S`` in pixels."""
        return self.info.image_size

    def window_count(self, shape: Sequence[int], window=None, stride=None) -> int:
        """Windows :meth:`probability_map` classifies on a frame of ``shape`` (H, W)."""
        size, step = windowed_inference.resolve_windows(self.image_size, window, stride)
        return len(windowed_inference.frame_window_origins(tuple(shape), size, step))

    def predict_pair(
        self, visual_rgb: np.ndarray | None = None, thermal: np.ndarray | None = None
    ) -> np.ndarray:
        """Class probabilities of one pair or a batch of pairs.

        Parameters
        ----------
        visual_rgb : (H, W, 3) or (N, H, W, 3) RGB pixels 0-255 (ignored by thermal-only models)
        thermal : (H, W) or (N, H, W) normalised thermal 0-255 (``image_io.read_thermal``), or
            already repeated on 3 channels (ignored by visual-only models)

        Returns
        -------
        (N, n_classes) float32 ndarray, columns in ``info.classes`` order.

        Raises
        ------
        ValueError
            An input the model needs is missing, or visual and thermal batches differ in length.
        """
        given = {"visual": visual_rgb, "thermal": thermal}
        feeds = {}
        for name in self.info.inputs:
            if given.get(name) is None:
                raise ValueError(f"{self.path}: model input {name!r} needs a frame, got None")
            feeds[name] = to_model_input(given[name], self.image_size, name)
        lengths = {len(array) for array in feeds.values()}
        if len(lengths) != 1:
            raise ValueError(f"visual and thermal batches differ in length: {sorted(lengths)}")
        total = lengths.pop()
        chunks = []
        for start in range(0, total, self.batch_size):
            chunk = {name: array[start : start + self.batch_size] for name, array in feeds.items()}
            chunks.append(self.session.run([self.info.output], chunk)[0])
        return np.concatenate(chunks).astype(np.float32, copy=False)

    def vegetation_probability(
        self, visual_rgb: np.ndarray | None = None, thermal: np.ndarray | None = None
    ) -> np.ndarray:
        """(N,) probability of vegetation: softmax summed over ``info.vegetation_classes``."""
        probabilities = self.predict_pair(visual_rgb, thermal)
        return probabilities[:, self.info.vegetation_indices].sum(axis=1)

    def probability_map(
        self,
        visual_rgb: np.ndarray,
        thermal: np.ndarray,
        *,
        window: int | None = None,
        stride: int | None = None,
        label_region: int | None = None,
    ) -> np.ndarray:
        """Per-pixel vegetation probability over a frame (or panorama), from sliding windows.

        Parameters
        ----------
        visual_rgb : (H, W, 3) RGB frame
        thermal : (H, W) normalised thermal frame, registered with ``visual_rgb``
        window : window side in frame pixels (default: the model's ``S``; a smaller frame is
            padded by edge replication); each window is resized to ``S x S``
        stride : step between windows in pixels (default ``window // 2``)
        label_region : pool over each window's central ``label_region`` pixels (default: the
            model's ``info.label_region``, else the whole window)

        Returns
        -------
        (H, W) float32 ndarray in [0, 1]: the mean probability of the windows (or window centres)
        covering each pixel; :func:`deepfusenet.runtime.windowed_inference.probability_map`.

        Raises
        ------
        ValueError
            Frames of different sizes, or windowing arguments that loop refuses.
        """
        return windowed_inference.probability_map(
            self.vegetation_probability,
            visual_rgb,
            thermal,
            image_size=self.image_size,
            window=window,
            stride=stride,
            batch_size=self.batch_size,
            label_region=label_region,
            trained_label_region=self.info.label_region,
        )

    def vegetation_mask(
        self,
        visual_rgb: np.ndarray,
        thermal: np.ndarray,
        *,
        window: int | None = None,
        stride: int | None = None,
        label_region: int | None = None,
        threshold: float = DEFAULT_THRESHOLD,
    ) -> np.ndarray:
        """(H, W) bool mask, True where :meth:`probability_map` > ``threshold``."""
        probability = self.probability_map(
            visual_rgb, thermal, window=window, stride=stride, label_region=label_region
        )
        return probability > threshold


def open_runtime(
    model_path: str | Path,
    *,
    threads: int | None = None,
    batch_size: int = DEFAULT_BATCH_SIZE,
    scale: float = 1.0,
    engine: str = "onnxruntime",
    engine_precision: str | None = None,
    cache_dir: str | Path | None = None,
):
    """The runtime an export's metadata asks for: :class:`~deepfusenet.runtime.dense_inference.
    DenseRuntime` for a segmenter, :class:`VegetationRuntime` (windows) for a classifier.

    ``engine`` / ``engine_precision`` / ``cache_dir`` choose the inference engine
    (:func:`deepfusenet.runtime.engines.open_engine`); the returned runtime's ``engine`` attribute
    is its :class:`~deepfusenet.runtime.engines.EngineReport`.

    Raises
    ------
    ValueError
        As either class; ``scale`` other than 1 for a window classifier; as ``open_engine``.
    """
    session, report = engines.open_engine(
        model_path, engine=engine, precision=engine_precision, threads=threads, cache_dir=cache_dir
    )
    props = session.get_modelmeta().custom_metadata_map
    if ModelInfo.from_props(props, source=str(model_path)).is_dense:
        runtime = dense_inference.DenseRuntime(model_path, scale=scale, session=session)
    elif scale != 1.0:
        raise ValueError("--scale is for segmenter exports; a window classifier uses --window")
    else:
        runtime = VegetationRuntime(model_path, batch_size=batch_size, session=session)
    runtime.engine = report
    return runtime


def frame_pairs(visual: Path, thermal: Path | None) -> list[tuple[str, Path, Path | None]]:
    """``(name, visual file, thermal file)``: two files, or two folders paired by file stem;
    ``thermal`` None: the visual frames alone (thermal file None, the camera is down).

    Raises
    ------
    ValueError
        A path is missing, one is a file and the other a folder, or the folders do not pair
        (:func:`preprocessing.scene_io.pair_scene_folders`: no images, two frames of one stem,
        frames without a partner; every problem is named).
    """
    if thermal is None:
        return dense_inference.visual_frames(visual)
    for path in (visual, thermal):
        if not path.exists():
            raise ValueError(f"{path} does not exist")
    if visual.is_file() and thermal.is_file():
        return [(visual.stem, visual, thermal)]
    if not (visual.is_dir() and thermal.is_dir()):
        raise ValueError(
            f"--visual {visual} and --thermal {thermal} must both be files or both be folders"
        )
    return [(scene.name, scene.visual, scene.ir) for scene in pair_scene_folders(visual, thermal)]


@dataclass
class FrameTiming:
    """Seconds spent on one frame pair, and what came out."""

    name: str
    windows: int
    read_s: float
    unwrap_s: float
    infer_s: float
    write_s: float
    total_s: float
    vegetation_fraction: float
    missing_stream: str = ""


class Unwrapper:
    """Donut -> panorama for both streams, with remap tables cached per geometry and frame size."""

    def __init__(self, geometry: dict | dict[str, dict], out_shape: Sequence[int]) -> None:
        from preprocessing import omni

        self._omni = omni
        self.per_frame = "center" not in geometry
        self.geometry = geometry
        self.out_shape = tuple(int(v) for v in out_shape)
        self._maps: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, name: str, visual: np.ndarray, thermal: np.ndarray | None):
        geometry = self.geometry
        if self.per_frame:
            if name not in geometry:
                raise ValueError(f"geometry file has no entry for frame {name!r}")
            geometry = geometry[name]
        key = (tuple(geometry["center"]), geometry["r_inner"], geometry["r_outer"])
        if key not in self._maps:
            self._maps[key] = self._omni.unwrap_maps(
                geometry["center"], geometry["r_inner"], geometry["r_outer"], self.out_shape
            )
        maps = self._maps[key]
        unwrapped = None if thermal is None else self._omni.unwrap(thermal, maps)
        return self._omni.unwrap(visual, maps), unwrapped


def process_frames(
    runtime: VegetationRuntime,
    pairs: Sequence[tuple[str, Path, Path]],
    out_dir: Path,
    *,
    unwrapper: Unwrapper | None = None,
    registration: Registration | None = None,
    window: int | None = None,
    stride: int | None = None,
    label_region: int | None = None,
    threshold: float = DEFAULT_THRESHOLD,
    echo: bool = True,
    registration_source: str = "--registration",
) -> list[FrameTiming]:
    """Masks, overlays and timings for frame pairs; writes ``out_dir/timing.{json,csv}`` too.

    ``registration`` (:func:`preprocessing.registration_file.read_registration`) warps each
    thermal frame onto its visual frame before inference (timed with the unwrap); an O-D rig's
    registration unwraps both frames itself, so it cannot be combined with ``unwrapper``.
    ``registration_source`` says where it came from in ``timing.json`` (:func:`model_registration`).
    All or nothing: the files are written into a hidden folder of ``out_dir`` and moved into it
    once every frame has passed (:func:`preprocessing.staged_outputs.staged_outputs`), so a bad
    frame leaves ``out_dir`` as it was.

    Raises
    ------
    ValueError
        A frame that cannot be read (naming its file), a visual and a thermal frame of different
        sizes after unwrapping and registration (naming both files), or a registration and an
        unwrapper together.
    """
    if registration is not None and registration.omni is not None and unwrapper is not None:
        raise ValueError(
            f"registration {registration.path} is an O-D rig's: it unwraps both frames with each "
            "camera's calibration itself; drop --calib / --donut-centre / --geometry"
        )
    with staged_outputs(out_dir) as staging:
        timings = _process_into(
            runtime, pairs, staging, unwrapper, registration, window, stride, label_region,
            threshold, echo,
        )  # fmt: skip
        write_timings(staging, timings, runtime, registration, registration_source)
    return timings


def _check_same_grid(name, visual, thermal, visual_path, thermal_path) -> None:
    if thermal is not None and visual.shape[:2] != thermal.shape[:2]:
        (vh, vw), (th, tw) = visual.shape[:2], thermal.shape[:2]
        raise ValueError(
            f"frame {name}: visual {visual_path} is {vw}x{vh} px but thermal {thermal_path} is "
            f"{tw}x{th} px; give registered frames of one pixel grid (--registration reg.json "
            "from python -m preprocessing.register)"
        )


def _process_into(
    runtime, pairs, out_dir, unwrapper, registration, window, stride, label_region, threshold,
    echo,
) -> list[FrameTiming]:  # fmt: skip
    timings = []
    for name, visual_path, thermal_path in pairs:
        start = time.perf_counter()
        visual = read_visual(visual_path)
        thermal = None if thermal_path is None else read_thermal(thermal_path)
        read_done = time.perf_counter()
        if unwrapper is not None:
            visual, thermal = unwrapper(name, visual, thermal)
        if registration is not None:
            visual, thermal = aligned_pair(visual, thermal, registration, frame=name)
        _check_same_grid(name, visual, thermal, visual_path, thermal_path)
        unwrap_done = time.perf_counter()
        probability = runtime.probability_map(
            visual, thermal, window=window, stride=stride, label_region=label_region
        )
        mask = probability > threshold
        infer_done = time.perf_counter()
        write_png(out_dir / f"{name}_mask.png", mask.astype(np.uint8) * 255)
        write_png(out_dir / f"{name}_overlay.png", overlay(visual, mask))
        end = time.perf_counter()
        timing = FrameTiming(
            name=name,
            windows=runtime.window_count(mask.shape, window, stride),
            read_s=read_done - start,
            unwrap_s=unwrap_done - read_done,
            infer_s=infer_done - unwrap_done,
            write_s=end - infer_done,
            total_s=end - start,
            vegetation_fraction=float(mask.mean()),
            missing_stream="thermal" if thermal is None else "",
        )
        timings.append(timing)
        if echo:
            print(
                f"{name}: {timing.windows} {'pass' if runtime.info.is_dense else 'windows'}, vegetation {timing.vegetation_fraction:.1%}; "
                f"read {timing.read_s * 1e3:.0f} ms, unwrap {timing.unwrap_s * 1e3:.0f} ms, "
                f"windows+inference {timing.infer_s * 1e3:.0f} ms, write "
                f"{timing.write_s * 1e3:.0f} ms, total {timing.total_s * 1e3:.0f} ms"
                + (" (thermal missing: fed the training fill pixel)" if thermal is None else "")
            )
    return timings


def model_registration(
    runtime: VegetationRuntime, explicit: Path | None
) -> tuple[Registration | None, str | None]:
    """The warp to apply and where it came from: ``explicit`` (``--registration``) when given,
    else the one the model was trained with (ONNX metadata ``deepfusenet.registration``), else
    none.

    Returns
    -------
    registration : :class:`preprocessing.registration_file.Registration` or None
    source : ``"--registration"``, ``"model metadata"`` or None
    """
    if explicit is not None:
        return read_registration(explicit), "--registration"
    trained = runtime.info.warp(str(runtime.path))
    return (trained, "model metadata") if trained is not None else (None, None)


def write_timings(
    out_dir: Path,
    timings: Sequence[FrameTiming],
    runtime: VegetationRuntime,
    registration: Registration | None = None,
    registration_source: str = "--registration",
) -> None:
    """``timing.json`` (frames + summary, with the registration applied, and its ``source``, or null,
    and the engine's report; ``hardware``: :meth:`deepfusenet.runtime.hardware.Cpu.block`) and
    ``timing.csv`` (one row per frame), atomically."""
    total = sum(t.total_s for t in timings)
    summary = {
        "model": str(runtime.path),
        "precision": runtime.info.precision,
        "frames": len(timings),
        "mean_total_s": total / len(timings) if timings else None,
        "frames_per_s": len(timings) / total if total > 0 else None,
        "frames_missing_thermal": sum(t.missing_stream == "thermal" for t in timings),
        "scale": getattr(runtime, "scale", 1.0),
        "note": "the first frame includes the engine's warm-up (and any first-use parity check)",
        "registration": None
        if registration is None
        else {**registration.summary(), "source": registration_source},
    }
    report = getattr(runtime, "engine", None)
    if report is not None:
        summary.update(report.summary())
    document = {
        "summary": summary,
        "hardware": hardware.read_cpu().block(),
        "frames": [asdict(t) for t in timings],
    }
    write_bytes_atomic(out_dir / "timing.json", json.dumps(document, indent=2).encode())
    buffer = io.StringIO()
    fields = list(FrameTiming.__dataclass_fields__)
    writer = csv.DictWriter(buffer, fieldnames=fields)
    writer.writeheader()
    writer.writerows(asdict(t) for t in timings)
    write_bytes_atomic(out_dir / "timing.csv", buffer.getvalue().encode())


def _parse_donut_centre(text: str) -> tuple[float, float]:
    try:
        cx, cy = (float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--donut-centre expects 'cx,cy' in pixels, got {text!r}"
        ) from None
    return cx, cy


def _parse_shape(text: str) -> tuple[int, int]:
    try:
        rows, cols = (int(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--panorama expects 'rows,cols', got {text!r}") from None
    return rows, cols


def build_parser() -> argparse.ArgumentParser:
    """The runtime's command line (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.runtime.vegetation_runtime",
        description="Vegetation masks from visual + thermal frames with an exported ONNX model.",
    )
    io_group = parser.add_argument_group("input and output")
    io_group.add_argument("--model", required=True, type=Path, help=".onnx file from export.py")
    io_group.add_argument("--visual", required=True, type=Path, help="visual frame or folder")
    io_group.add_argument(
        "--thermal", type=Path, help="thermal frame or folder (segmenter: optional, camera down)"
    )
    io_group.add_argument("--out", required=True, type=Path, help="folder for masks and timings")
    omni_group = parser.add_argument_group("O-D donut frames (unwrap both streams first)")
    source = omni_group.add_mutually_exclusive_group()
    source.add_argument(
        "--calib", type=Path, help="calib.json (centre from K, radii from 'unwrap')"
    )
    source.add_argument(
        "--donut-centre", type=_parse_donut_centre, help="donut centre 'cx,cy' in pixels"
    )
    source.add_argument(
        "--geometry", type=Path, help="geometry.json: {frame name: {center, r_inner, r_outer}}"
    )
    omni_group.add_argument("--r-inner", type=float, help="inner radius in pixels")
    omni_group.add_argument("--r-outer", type=float, help="outer radius in pixels")
    omni_group.add_argument(
        "--panorama", type=_parse_shape, default=None, help="panorama rows,cols (default 181,1760)"
    )
    parser.add_argument(
        "--registration",
        type=Path,
        help="reg.json (python -m preprocessing.register): warp thermal onto visual first "
        "(default: the warp the model was trained with, from its metadata, if any)",
    )
    window_group = parser.add_argument_group("windows")
    window_group.add_argument("--window", type=int, help="window side in pixels (default: model S)")
    window_group.add_argument("--stride", type=int, help="window step in pixels (default window/2)")
    window_group.add_argument(
        "--label-region",
        type=int,
        help="pool over each window's central N x N pixels (default: the model's label region "
        "from its metadata, else the whole window)",
    )
    window_group.add_argument(
        "--threshold", type=float, help="default: the model's (metadata), else 0.5"
    )
    window_group.add_argument(
        "--scale", type=float, default=1.0, help="segmenter: run at this fraction of the resolution"
    )
    window_group.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE)
    window_group.add_argument("--threads", type=int, help="inference threads (default: all)")
    engine_group = parser.add_argument_group("inference engine")
    engine_group.add_argument(
        "--engine",
        choices=engines.ENGINES,
        default="onnxruntime",
        help="auto: measure onnxruntime (and the int8 / fp32 file beside this one) and, where "
        "installed, openvino fp32 / bf16 on the export's stored pairs, run the fastest that "
        "passes; the decision is cached per file and CPU (said and recorded). Every choice is "
        "checked on the stored pairs; an explicit one that misses is refused",
    )
    engine_group.add_argument(
        "--engine-precision",
        choices=engines.PRECISIONS,
        help="openvino's inference precision (default: openvino bf16 where the CPU has bf16 "
        "units, else fp32; auto: measure bf16 only where the CPU has them, fp32: never, bf16: "
        "always); parity-checked; an int8 export runs int8 either way",
    )
    engine_group.add_argument(
        "--engine-cache",
        type=Path,
        help=f"openvino compiled-model cache (default {engines.DEFAULT_CACHE_DIR}); auto's "
        "decisions go to its auto_engine/ sub-folder (default ~/.cache/deepfusenet/auto_engine)",
    )
    return parser


def _unwrapper(args: argparse.Namespace) -> Unwrapper | None:
    from preprocessing import omni

    shape = args.panorama or omni.PANORAMA_SHAPE
    if args.calib is not None:
        geometry = omni.geometry_from_calibration(
            args.calib, r_inner=args.r_inner, r_outer=args.r_outer
        )
        return Unwrapper(geometry, shape)
    if args.donut_centre is not None:
        if args.r_inner is None or args.r_outer is None:
            raise ValueError("--donut-centre needs --r-inner and --r-outer (pixels)")
        return Unwrapper(
            {"center": args.donut_centre, "r_inner": args.r_inner, "r_outer": args.r_outer}, shape
        )
    if args.geometry is not None:
        try:
            geometry = json.loads(args.geometry.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as error:
            raise ValueError(
                f"geometry file {args.geometry} is not readable JSON: {error}"
            ) from None
        return Unwrapper(geometry, shape)
    if args.r_inner is not None or args.r_outer is not None:
        raise ValueError("--r-inner / --r-outer need --donut-centre or --calib")
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (0 ok, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        runtime = open_runtime(
            args.model,
            threads=args.threads,
            batch_size=args.batch_size,
            scale=args.scale,
            engine=args.engine,
            engine_precision=args.engine_precision,
            cache_dir=args.engine_cache,
        )
        report = runtime.engine
        if args.engine != "onnxruntime":
            print(
                f"engine: {report.engine} {report.engine_precision} ({report.reason}); "
                f"start-up {report.startup_s:.2f} s"
            )
        if args.thermal is None and not runtime.info.is_dense:
            raise ValueError("--thermal is required: only a segmenter runs with a camera down")
        threshold = args.threshold
        if threshold is None:
            threshold = getattr(runtime, "threshold", DEFAULT_THRESHOLD)
        pairs = frame_pairs(args.visual, args.thermal)
        registration, source = model_registration(runtime, args.registration)
        timings = process_frames(
            runtime,
            pairs,
            args.out,
            unwrapper=_unwrapper(args),
            registration=registration,
            registration_source=source or "--registration",
            window=args.window,
            stride=args.stride,
            label_region=args.label_region,
            threshold=threshold,
        )
    except (ValueError, FileExistsError) as error:  # FileExistsError: --out is a file, a clash
        print(f"deepfusenet.runtime.vegetation_runtime: error: {error}", file=sys.stderr)
        return 2
    total = sum(t.total_s for t in timings)
    print(
        f"{len(timings)} frame pair(s) in {total:.2f} s: {len(timings) / total:.2f} frames/s "
        f"({runtime.info.precision}, {runtime.engine.engine} {runtime.engine.engine_precision}); masks, overlays and timing.json/csv in {args.out}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
