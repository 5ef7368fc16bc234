"""Every runtime engine x precision on the same model and frames: frames/s and agreement with onnxruntime fp32.

    python tests/bench/bench_engines.py [--model PATH.onnx | --classifier-size 224] [--height 240 --width 320]
        [--rounds 3 --repeats 3 --batch 8 --work runs/bench_engines]

Without ``--model`` a dense segmenter is built (random weights, VGG16 blocks 1-3:
``build_segmenter(weights="none", encoder_blocks=3)``) and exported with
:func:`deepfusenet.export.segmenter_export.segmenter_to_onnx`; with ``--classifier-size S`` a
random-weight two-stream VGG16 window classifier at S (``bench_segmenter_runtime.window_classifier``). A model with static input sides (a
window classifier) is fed ``--batch`` windows of its size; a dense one ``--batch`` 1 frame of
``--height`` x ``--width``. Frames are smooth random pixels from a fixed seed. Rounds alternate the
engines (onnxruntime fp32, then OpenVINO fp32 and bf16 where installed); each round times
``--repeats`` calls after one warm-up call. Agreement is :func:`deepfusenet.runtime.engines.agreement`
(top-1 for a classifier, pixel > 0.5 for a segmenter), with max |diff|. Random weights put many
pixels near 0.5, the hardest case for pixel agreement. Not collected by pytest (opt-in benchmark).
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

from deepfusenet.runtime import engines  # noqa: E402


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


def feeds_for(session, args) -> dict[str, np.ndarray]:
    """Inputs of the model's graph: its static window side where it has one, else the frame size."""
    import onnx

    proto = onnx.load(str(args.model), load_external_data=False)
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
    return feeds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--model", type=Path, help=".onnx file (default: build a 3-block segmenter)"
    )
    parser.add_argument("--classifier-size", type=int, help="build a window classifier at this S")
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--batch", type=int, default=8, help="windows per call for a classifier")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--work", type=Path, default=Path("runs/bench_engines"))
    args = parser.parse_args(argv)
    if args.model is None and args.classifier_size:
        from bench_segmenter_runtime import window_classifier

        args.work.mkdir(parents=True, exist_ok=True)
        args.model = window_classifier(None, args.work, args.classifier_size)
    if args.model is None:
        started = time.perf_counter()
        args.model = build_dense_model(args.work / "segmenter_b3.onnx")
        print(f"built and exported a 3-block segmenter in {time.perf_counter() - started:.1f} s")
    flags = engines.cpu_flags()
    units = sorted(set(engines.MATRIX_UNIT_FLAGS) & flags) or ["none"]
    print(f"model {args.model}; CPU matrix units: {', '.join(units)}; {os.cpu_count()} cores")
    candidates = [("onnxruntime", "fp32")]
    if engines.openvino_installed():
        candidates += [("openvino", "fp32"), ("openvino", "bf16")]
    else:
        print("openvino not installed: onnxruntime only (pip install '.[openvino]')")
    sessions, startups = {}, {}
    for engine, precision in candidates:
        session, report = engines.open_engine(
            args.model, engine=engine, precision=precision, cache_dir=args.work / "ov_cache"
        )
        inner = getattr(session, "active", session)  # time the engine itself, not the parity check
        sessions[engine, precision], startups[engine, precision] = inner, report.startup_s
    feeds = feeds_for(sessions["onnxruntime", "fp32"], args)
    frames_per_call = next(iter(feeds.values())).shape[0]
    outputs, seconds = {}, {key: [] for key in sessions}
    for _ in range(args.rounds):
        for key, session in sessions.items():
            outputs[key] = session.run(None, feeds)[0]
            started = time.perf_counter()
            for _ in range(args.repeats):
                session.run(None, feeds)
            seconds[key].append((time.perf_counter() - started) / args.repeats)
    reference = outputs["onnxruntime", "fp32"]
    shape = "x".join(str(s) for s in next(iter(feeds.values())).shape)
    print(f"inputs {shape} per call; {args.rounds} rounds x {args.repeats} calls, alternated")
    print(
        f"{'engine':<12} {'precision':<9} {'start-up s':>10} {'frames/s':>9} {'agreement':>16} {'max |diff|':>10}"
    )
    base = None
    for key in sessions:
        rate = frames_per_call / float(np.median(seconds[key]))
        base = base or rate
        share, kind = engines.agreement(reference, outputs[key])
        passed = "ok" if share >= engines.min_agreement(kind) else "MISS"
        diff = float(np.abs(reference - outputs[key]).max())
        print(
            f"{key[0]:<12} {key[1]:<9} {startups[key]:>10.2f} {rate:>9.2f} "
            f"{kind} {share:>7.2%} {passed:<4} {diff:>10.3g}  ({rate / base:.2f}x)"
        )
    for engine, precision in candidates[1:]:
        report = engines.open_engine(
            args.model, engine=engine, precision=precision, cache_dir=args.work / "ov_cache"
        )[1]
        print(
            f"{engine} {precision} start-up again, from its compiled-model cache: {report.startup_s:.2f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
