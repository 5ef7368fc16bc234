"""Every runtime engine x precision on the same model and frames: frames/s and agreement with onnxruntime fp32.

    python tests/bench/bench_engines.py [--model PATH.onnx | --classifier-size 224] [--int8 PATH.int8.onnx | --quantize-here]
        [--scenes DIR --names a,b | --pairs DATA | --height 240 --width 320] [--rounds 3 --repeats 3 --batch 8]
        [--work runs/bench_engines]

Models: ``--model``, else a dense segmenter built here (random weights, VGG16 blocks 1-3:
``build_segmenter(weights="none", encoder_blocks=3)``, exported with
:func:`deepfusenet.export.segmenter_export.segmenter_to_onnx`), or with ``--classifier-size S`` a
random-weight two-stream VGG16 window classifier at S (``bench_segmenter_runtime.window_classifier``).
The int8 QDQ copy is ``--int8``, else ``<model>.int8.onnx`` beside it when present, else (a model
built here, or ``--quantize-here``) made there with :func:`deepfusenet.export.quantize.quantize_int8`
calibrated on the bench's frames (for a random-weight model a speed figure, not an accuracy one;
a trained model's int8 comes from ``export.py --quantize int8``).

Frames, in this order of preference: ``--scenes DIR`` (a scene folder, ``visual/ ir/ masks/``;
``--names`` picks scenes, e.g. the run's test split), one call per frame pair at full size, and
the pooled IoU of each engine's mask (probability > the model's threshold) against the masks;
``--pairs DATA`` (a window classifier: the test split of a plants18-layout dataset, read as the
export reads it, ``--batch`` pairs a call); the pairs the export stored in the file (:mod:`deepfusenet.runtime.parity_pairs`); smooth random
pixels from a fixed seed (a window classifier gets ``--batch`` windows of its size per call, a
segmenter one ``--height`` x ``--width`` frame).

Engines: onnxruntime fp32 and int8, and where OpenVINO is installed OpenVINO fp32, bf16 and int8
(the QDQ file, f32 hint: OpenVINO runs the quantised ops in int8). Rounds alternate the engines;
each round times ``--repeats`` passes over all frames after one warm-up pass; the median round
gives frames/s. Agreement is :func:`deepfusenet.runtime.engines.agreement` against onnxruntime
fp32 on the same frames (top-1 for a classifier, pixels on the same side of the operating
threshold for a segmenter), with max |diff|; the ratios are against onnxruntime fp32 and
onnxruntime int8 of the same run. It prints the CPU's hardware line first
(:meth:`deepfusenet.runtime.hardware.Cpu.line`) and, last, what ``--engine auto`` picks for the
model on this CPU (measured afresh on the stored pairs, every candidate's figures). Not collected
by pytest (opt-in benchmark).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import cv2  # noqa: E402
import numpy as np  # noqa: E402

from deepfusenet.runtime import engine_decisions, engines, hardware, parity_pairs  # noqa: E402
from deepfusenet.runtime.onnx_metadata import ModelInfo  # noqa: E402

Feeds = dict[str, np.ndarray]


def build_dense_model(path: Path) -> Path:
    """A random-weight 3-block segmenter exported to ``path`` (needs TensorFlow, the bench only)."""
    import onnx

    from deepfusenet.export.segmenter_export import segmenter_to_onnx
    from deepfusenet.models.segmenter import build_segmenter

    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(segmenter_to_onnx(build_segmenter(weights="none", encoder_blocks=3)), str(path))
    return path


def smooth_frames(shape: tuple[int, ...], seed: int = 0) -> np.ndarray:
    """(N, H, W, 3) float32 pixels 0-255: coarse noise blown up, as image-like as random gets."""
    rng = np.random.default_rng(seed)
    n, height, width, _ = shape
    coarse = rng.uniform(0, 255, (n, max(2, height // 16), max(2, width // 16), 3))
    return np.stack(
        [
            cv2.resize(c.astype(np.float32), (width, height), interpolation=cv2.INTER_CUBIC)
            for c in coarse
        ]
    ).clip(0, 255)


def random_calls(model: Path, args) -> list[Feeds]:
    """One call's inputs: the model's static window side where it has one, else the frame size."""
    import onnx

    proto = onnx.load(str(model), load_external_data=False)
    feeds = {}
    for index, value in enumerate(proto.graph.input):
        dims = [
            d.dim_value if d.HasField("dim_value") else None
            for d in value.type.tensor_type.shape.dim
        ]
        if dims[1] and dims[2]:
            shape = (args.batch, dims[1], dims[2], 3)
        else:
            shape = (1, args.height, args.width, 3)
        feeds[value.name] = smooth_frames(shape, seed=index)
    return [feeds]


def scene_calls(root: Path, names: str | None) -> tuple[list[Feeds], list[np.ndarray], str]:
    """One call per scene of ``root`` (``names``: comma-separated scene names), and its masks."""
    from preprocessing.scene_io import discover_scenes, load_scene

    scenes = discover_scenes(root)
    if names:
        wanted = names.split(",")
        scenes = [scene for scene in scenes if scene.name in wanted]
        missing = sorted(set(wanted) - {scene.name for scene in scenes})
        if missing:
            raise SystemExit(f"--names: {missing} are not scenes of {root}")
    calls, masks = [], []
    for scene in scenes:
        loaded = load_scene(scene)
        thermal = np.repeat(loaded.ir[..., None], 3, axis=2)
        calls.append(
            {
                "visual": loaded.visual[None].astype(np.float32),
                "thermal": thermal[None].astype(np.float32),
            }
        )
        masks.append(loaded.mask)
    size = "x".join(str(s) for s in calls[0]["visual"].shape[1:3])
    return calls, masks, f"{len(calls)} scenes of {root} ({size})"


def dataset_calls(root: Path, model_props: dict, batch: int) -> tuple[list[Feeds], str]:
    """The test split of a plants18-layout dataset as the export reads it, ``batch`` pairs a call."""
    from deepfusenet.data.dataset import discover
    from deepfusenet.export.quantize import batches, pair_feeds

    info = ModelInfo.from_props(model_props)
    test = discover(root).splits.get("test", [])
    if not test:
        raise SystemExit(f"--pairs {root} has no test split")
    feeds, _ = pair_feeds(test, info.image_size, info.inputs)
    return batches(feeds, batch), f"the {len(test)} test pairs of {root}, {batch} a call"


def run_all(session, calls: list[Feeds]) -> list[np.ndarray]:
    return [session.run(None, feeds)[0] for feeds in calls]


def pooled_agreement(
    reference: list[np.ndarray], outputs: list[np.ndarray], threshold: float
) -> tuple[float, str]:
    """:func:`engines.agreement` over all calls, weighted by their decisions."""
    agreeing = compared = 0.0
    kind = "top-1"
    for expected, got in zip(reference, outputs, strict=True):
        share, kind = engines.agreement(expected, got, threshold)
        count = engines.decision_count(expected)
        agreeing, compared = agreeing + share * count, compared + count
    return agreeing / compared, kind


def pooled_iou(outputs: list[np.ndarray], masks: list[np.ndarray], info: ModelInfo, threshold):
    from deepfusenet.runtime.dense_inference import vegetation_of
    from preprocessing.metrics import pooled_metrics

    predictions = [vegetation_of(output, info) > threshold for output in outputs]
    return pooled_metrics(predictions, [mask.astype(bool) for mask in masks])["iou"]


def open_timed(engine: str, label: str, path: Path, args) -> tuple[object, float]:
    """The bare engine session (no parity wrapper: the bench times the engine) and its start-up s."""
    from deepfusenet.runtime.onnx_metadata import load_session

    started = time.perf_counter()
    if engine == "onnxruntime":
        session = load_session(path)
    else:
        hint = "fp32" if label == "int8" else label  # a QDQ file runs int8 under the f32 hint
        session = engines.OpenVinoSession(path, hint, cache_dir=args.work / "ov_cache")
    return session, time.perf_counter() - started


def stored_check(session, engine: str, path: Path, label: str, stored) -> str:
    """Run the runtime's open-time check on the file's stored pairs; its verdict line."""
    report = engines.EngineReport(engine, label, 0.0, "bench", requested=engine)
    checked = engines.ParityCheckedSession(session, path, report, fall_back=False)
    try:
        checked.check_stored(stored)
    except ValueError:
        print(f"engine parity REFUSED (the runtime would refuse it): {report.parity}")
    return report.parity


def int8_model(model: Path, args, calls: list[Feeds], make: bool) -> Path | None:
    """The int8 QDQ copy: ``--int8``, ``<model>.int8.onnx``, or (``make``) made there now."""
    if args.int8 is not None:
        return args.int8
    beside = model.with_suffix(".int8.onnx")
    if beside.is_file():
        return beside
    if not make:
        print(
            f"no int8 copy ({beside} absent; export with --quantize int8, --int8 or --quantize-here)"
        )
        return None
    import onnx

    from deepfusenet.export.quantize import quantize_int8

    calibration = {name: np.concatenate([c[name] for c in calls]) for name in calls[0]}
    started = time.perf_counter()
    quantize_int8(model, beside, calibration)
    proto = onnx.load(str(beside))
    for entry in proto.metadata_props:
        if entry.key == "deepfusenet.precision":
            entry.value = "int8-qdq"
    onnx.save(proto, str(beside))
    print(f"quantised {beside} (random calibration) in {time.perf_counter() - started:.1f} s")
    return beside


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", type=Path, help=".onnx file (default: build a 3-block segmenter)"
    )
    parser.add_argument("--classifier-size", type=int, help="build a window classifier at this S")
    parser.add_argument("--int8", type=Path, help="its int8 QDQ copy (default <model>.int8.onnx)")
    parser.add_argument(
        "--quantize-here", action="store_true", help="no int8 copy: make one on the bench frames"
    )
    parser.add_argument("--scenes", type=Path, help="scene folder (visual/ ir/ masks/) to feed")
    parser.add_argument("--pairs", type=Path, help="window classifier: a dataset's test pairs")
    parser.add_argument("--names", help="comma-separated scene names of --scenes (default all)")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--batch", type=int, default=8, help="windows per call for a classifier")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--work", type=Path, default=Path("runs/bench_engines"))
    args = parser.parse_args(argv)
    built_here = args.model is None
    if args.model is None and args.classifier_size:
        from bench_segmenter_runtime import window_classifier

        args.work.mkdir(parents=True, exist_ok=True)
        args.model = window_classifier(None, args.work, args.classifier_size)
    if args.model is None:
        started = time.perf_counter()
        args.model = build_dense_model(args.work / "segmenter_b3.onnx")
        print(f"built and exported a 3-block segmenter in {time.perf_counter() - started:.1f} s")
    print(f"model {args.model}; hardware: {hardware.read_cpu().line()}")
    reference_session, _ = engines.open_engine(args.model)
    props = reference_session.get_modelmeta().custom_metadata_map
    threshold = engines.operating_threshold(props)
    masks = None
    stored = parity_pairs.stored_pairs(props, source=str(args.model))
    if args.scenes is not None:
        calls, masks, frames = scene_calls(args.scenes, args.names)
        info = ModelInfo.from_props(props, source=str(args.model))  # the IoU reads its output
    elif args.pairs is not None:
        calls, frames = dataset_calls(args.pairs, props, args.batch)
    elif stored is not None:
        calls, frames = list(stored.feeds), f"the pairs stored in the file ({stored.source})"
    else:
        calls, frames = random_calls(args.model, args), "smooth random pixels"
    int8 = int8_model(args.model, args, calls, built_here or args.quantize_here)
    candidates = [("onnxruntime", "fp32", args.model)]
    if int8 is not None:
        candidates.append(("onnxruntime", "int8", int8))
    if engines.openvino_installed():
        candidates += [("openvino", "fp32", args.model), ("openvino", "bf16", args.model)]
        if int8 is not None:
            candidates.append(("openvino", "int8", int8))
    else:
        print("openvino not installed: onnxruntime only (pip install '.[openvino]')")
    sessions, startups = {}, {}
    for engine, label, path in candidates:
        sessions[engine, label], startups[engine, label] = open_timed(engine, label, path, args)
        if stored is not None:  # every engine is checked when it opens; engines prints the line
            stored_check(sessions[engine, label], engine, path, label, stored)
    frames_per_pass = sum(next(iter(c.values())).shape[0] for c in calls)
    outputs, seconds = {}, {key: [] for key in sessions}
    for _ in range(args.rounds):
        for key, session in sessions.items():
            outputs[key] = run_all(session, calls)
            started = time.perf_counter()
            for _ in range(args.repeats):
                run_all(session, calls)
            seconds[key].append((time.perf_counter() - started) / args.repeats)
    reference = outputs["onnxruntime", "fp32"]
    shape = "x".join(str(s) for s in next(iter(calls[0].values())).shape)
    print(
        f"frames: {frames}; {len(calls)} call(s) per pass, first {shape}; {args.rounds} rounds x "
        f"{args.repeats} passes, engines alternated; threshold {threshold:g}"
    )
    header = f"{'engine':<12} {'precision':<9} {'start-up s':>10} {'frames/s':>9} {'agreement':>18} {'max |diff|':>10}"
    print(header + ("  pooled IoU" if masks else "") + "  vs ort fp32 / ort int8")
    rates = {key: frames_per_pass / float(np.median(seconds[key])) for key in sessions}
    for key in sessions:
        share, kind = pooled_agreement(reference, outputs[key], threshold)
        passed = "ok" if share >= engines.min_agreement(kind) else "MISS"
        diff = max(float(np.abs(a - b).max()) for a, b in zip(reference, outputs[key], strict=True))
        iou = f"  {pooled_iou(outputs[key], masks, info, threshold):10.4f}" if masks else ""
        int8_ratio = rates.get(("onnxruntime", "int8"))
        ratios = f"{rates[key] / rates['onnxruntime', 'fp32']:.2f}x"
        ratios += f" / {rates[key] / int8_ratio:.2f}x" if int8_ratio else ""
        print(
            f"{key[0]:<12} {key[1]:<9} {startups[key]:>10.2f} {rates[key]:>9.2f} "
            f"{kind:>6} {share:>7.3%} {passed:<4} {diff:>10.3g}{iou}  {ratios}"
        )
    for engine, label, path in candidates:
        if engine == "openvino":
            again = open_timed(engine, label, path, args)[1]
            print(f"{engine} {label} start-up again, from its compiled-model cache: {again:.2f} s")
    print_auto(args.model, args)
    return 0


def print_auto(model: Path, args) -> None:
    """What ``--engine auto`` picks for ``model`` on this CPU, measured afresh (its decision file
    under ``--work``), with every candidate's figures."""
    if (
        parity_pairs.stored_pairs(engines.open_engine(model)[0].get_modelmeta().custom_metadata_map)
        is None
    ):
        print("auto: the file stores no parity pairs, so auto cannot measure (it runs onnxruntime)")
        return
    decision = engine_decisions.decision_file(
        engine_decisions.decisions_dir(args.work / "ov_cache"), model
    )
    decision.unlink(missing_ok=True)  # measure afresh, not a decision from an earlier run
    try:
        _, report = engines.open_engine(model, engine="auto", cache_dir=args.work / "ov_cache")
    except ValueError as error:
        print(f"auto refuses {model}: {error}")
        return
    print(f"auto picks {report.engine} {report.engine_precision} on {report.file}")
    for candidate in report.auto["candidates"]:
        per_call = candidate["per_call_s"]
        timing = f"{per_call * 1e3:9.3f} ms/call" if per_call is not None else " " * 17
        verdict = "ok" if candidate["passed"] else "MISS"
        agreement = candidate["agreement"]
        share = f"{agreement:8.3%}" if agreement is not None else "   -    "
        print(
            f"  {candidate['engine']:<12} {candidate['engine_precision']:<9} "
            f"{Path(candidate['file']).name:<28} {timing} {share} {verdict}"
        )
    if report.fallback:
        print(f"  fallback: {report.fallback}")


if __name__ == "__main__":
    sys.exit(main())
