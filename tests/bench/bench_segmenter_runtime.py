"""Speed of the dense segmenter on the robot's path, beside the window classifier, same run.

    python tests/bench/bench_segmenter_runtime.py --run RUN --work runs/bench_segmenter_runtime \\
        [--visual V --thermal T --geometry geometry.json --panorama 240,640 --scales 1,0.5,0.25
         --repeats 5 --classifier classifier.onnx]

``RUN`` holds ``segmenter.keras`` and its exports ``segmenter.onnx`` / ``segmenter.int8.onnx``
(``python export.py --model RUN/segmenter.keras --out RUN/segmenter.onnx --quantize int8``). The
frame pair defaults to the first donut of the sample (``plants18/sample/omni``, 640 x 480). Every
figure comes from this one run on this machine:

- runtime end to end (read, unwrap when O-D, infer, write mask + overlay) in frames/s, through
  :func:`deepfusenet.runtime.vegetation_runtime.process_frames`, with the int8 and the fp32 ONNX
  file, at each ``--scale``, on the 640 x 480 pair as a frame and as an O-D donut unwrapped to
  ``--panorama`` (the first call, onnxruntime's warm-up, is left out);
- Keras fp32 and bf16 inference alone (no read/write) on the same frame pair;
- the window classifier's masks of the same frame through the same runtime (a two-stream VGG16
  DeepFuseNet at ``--classifier-size``, random weights: its speed does not depend on them;
  ``--classifier`` takes an export of the main job instead), and the segmenter's speed-up on it;
- the model's GFLOP/s (:func:`deepfusenet.models.segmenter.segmenter_gflops` / inference
  seconds) beside a square matmul of the same precision measured here (onnxruntime MatMul fp32,
  MatMulInteger u8 x s8 for int8, TensorFlow matmul fp32 / bf16).

Targets of the issue: int8 end to end >= 2 frames/s and >= 100x the window classifier. Not
collected by pytest (opt-in benchmark).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import numpy as np  # noqa: E402

from deepfusenet.runtime.dense_inference import DenseRuntime, scaled_shape  # noqa: E402
from deepfusenet.runtime.vegetation_runtime import (  # noqa: E402
    Unwrapper,
    VegetationRuntime,
    process_frames,
)
from preprocessing.atomic_io import write_json_atomic  # noqa: E402
from preprocessing.image_io import read_thermal, read_visual  # noqa: E402

SAMPLE_OMNI = Path(__file__).resolve().parents[2] / "plants18" / "sample" / "omni"
MATMUL_SIZE = 1024


def end_to_end(runtime, pair, out: Path, repeats: int, unwrapper=None, threshold=0.5) -> dict:
    """Frames/s of the runtime on ``repeats`` passes over one pair (after one warm-up pass)."""
    timings = process_frames(
        runtime, [pair] * (repeats + 1), out, unwrapper=unwrapper, threshold=threshold, echo=False
    )[1:]
    total = float(np.mean([t.total_s for t in timings]))
    infer = float(np.mean([t.infer_s for t in timings]))
    return {"frames_per_s": 1.0 / total, "total_s": total, "infer_s": infer}


def keras_seconds(model, visual: np.ndarray, thermal: np.ndarray, repeats: int) -> float:
    """Median seconds of one compiled Keras call on the pair (after a warm-up call)."""
    import tensorflow as tf

    call = tf.function(lambda v, t: model({"visual": v, "thermal": t}, training=False))
    v, t = tf.constant(visual[None]), tf.constant(thermal[None])
    call(v, t)
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        np.asarray(call(v, t))
        times.append(time.perf_counter() - tick)
    return float(np.median(times))


def segmenter_options(model) -> dict:
    """encoder_blocks and decoder_widths of a built segmenter (from its ``fuse<k>`` layers)."""
    widths = []
    while any(layer.name == f"fuse{len(widths) + 1}" for layer in model.layers):
        widths.append(model.get_layer(f"fuse{len(widths) + 1}").filters)
    return {"encoder_blocks": len(widths), "decoder_widths": tuple(widths)}


def keras_models(path: Path) -> tuple[object, object, dict]:
    """The segmenter computing in float32 and in mixed bfloat16 (the same weights)."""
    import keras

    from deepfusenet.models.model_io import load_model
    from deepfusenet.models.segmenter import build_segmenter

    saved = load_model(path, compile=False)
    options = segmenter_options(saved)
    built = {}
    previous = keras.config.dtype_policy()
    try:
        for name, policy in (("fp32", "float32"), ("bf16", "mixed_bfloat16")):
            keras.config.set_dtype_policy(policy)
            built[name] = build_segmenter(weights="none", **options)
            built[name].set_weights(saved.get_weights())
    finally:
        keras.config.set_dtype_policy(previous)
    return built["fp32"], built["bf16"], options


def matmul_gflops(precision: str, repeats: int = 10) -> float:
    """GFLOP/s of a square MATMUL_SIZE matmul in ``precision``, on this machine now."""
    n = MATMUL_SIZE
    rng = np.random.default_rng(0)
    if precision in ("keras fp32", "keras bf16"):
        import tensorflow as tf

        dtype = tf.float32 if precision == "keras fp32" else tf.bfloat16
        a = tf.constant(rng.standard_normal((n, n)), dtype)
        b = tf.constant(rng.standard_normal((n, n)), dtype)
        run = tf.function(lambda: tf.matmul(a, b))
        run_once = lambda: np.asarray(run())  # noqa: E731
    else:
        import onnxruntime
        from onnx import TensorProto, helper

        if precision == "ort int8":
            types, op = (TensorProto.UINT8, TensorProto.INT8, TensorProto.INT32), "MatMulInteger"
            feeds = {
                "a": rng.integers(0, 255, (n, n), dtype=np.uint8),
                "b": rng.integers(-127, 127, (n, n), dtype=np.int8),
            }
        else:
            types, op = (TensorProto.FLOAT,) * 3, "MatMul"
            feeds = {name: rng.standard_normal((n, n)).astype(np.float32) for name in "ab"}
        graph = helper.make_graph(
            [helper.make_node(op, ["a", "b"], ["c"])],
            "matmul",
            [
                helper.make_tensor_value_info(x, t, [n, n])
                for x, t in zip("ab", types[:2], strict=True)
            ],
            [helper.make_tensor_value_info("c", types[2], [n, n])],
        )
        proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
        proto.ir_version = 8
        session = onnxruntime.InferenceSession(
            proto.SerializeToString(), providers=["CPUExecutionProvider"]
        )
        run_once = lambda: session.run(None, feeds)  # noqa: E731
    run_once()
    times = []
    for _ in range(repeats):
        tick = time.perf_counter()
        run_once()
        times.append(time.perf_counter() - tick)
    return 2 * n**3 / float(np.median(times)) / 1e9


def window_classifier(path: Path | None, work: Path, size: int) -> Path:
    """A window classifier export: ``path``, else a random-weight two-stream VGG16 at ``size``."""
    if path is not None:
        return path
    out = work / f"classifier_vgg16_{size}.onnx"
    if out.is_file():
        return out
    import onnx

    from deepfusenet.export import onnx_export
    from deepfusenet.models.backbone import build_conv_base
    from deepfusenet.models.finetune import build_stream_model
    from deepfusenet.models.fusion import build_deepfusenet, build_fusion_head
    from deepfusenet.runtime.onnx_metadata import ModelInfo, write_metadata

    classes = ("grass", "non_vegetation", "trees", "vegetation")
    streams = [
        build_stream_model(build_conv_base("vgg16", s, size, weights="none"), s, len(classes))
        for s in ("visual", "thermal")
    ]
    model = build_deepfusenet(*streams, build_fusion_head(len(classes)))
    proto = onnx_export.keras_to_onnx(model, source="bench classifier")
    info = ModelInfo(
        model_kind="deepfusenet",
        classes=classes,
        vegetation_classes=("grass", "trees", "vegetation"),
        inputs=("visual", "thermal"),
        output=onnx_export.OUTPUT_NAME,
        image_size=size,
        thermal_normalisation="bench",
        weights="none",
    )
    write_metadata(proto, info)
    onnx.save(proto, str(out))
    return out


def main(argv=None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", type=Path, required=True, help="folder with segmenter.keras/.onnx")
    parser.add_argument("--work", type=Path, default=Path("runs/bench_segmenter_runtime"))
    parser.add_argument("--visual", type=Path, default=SAMPLE_OMNI / "visual" / "scene_000_day.png")
    parser.add_argument("--thermal", type=Path, default=SAMPLE_OMNI / "ir" / "scene_000_day.png")
    parser.add_argument("--geometry", type=Path, default=SAMPLE_OMNI / "geometry.json")
    parser.add_argument("--panorama", default="240,640", help="rows,cols of the unwrapped frame")
    parser.add_argument("--scales", default="1,0.5,0.25")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--classifier", type=Path, help="window classifier .onnx (else built)")
    parser.add_argument("--classifier-size", type=int, default=224)
    args = parser.parse_args(argv)
    import json

    args.work.mkdir(parents=True, exist_ok=True)
    scales = [float(s) for s in args.scales.split(",")]
    panorama = tuple(int(v) for v in args.panorama.split(","))
    geometry = json.loads(args.geometry.read_text())
    geometry = geometry.get(args.visual.stem, geometry)
    unwrapper = Unwrapper(geometry, panorama)
    pair = (args.visual.stem, args.visual, args.thermal)
    visual, thermal = read_visual(args.visual), read_thermal(args.thermal)
    height, width = visual.shape[:2]
    print(f"frame pair {args.visual} + {args.thermal}: {width}x{height}; O-D panorama {panorama}")
    results: dict = {"frame": [width, height], "panorama": list(panorama), "rows": []}
    fp32_keras, bf16_keras, options = keras_models(args.run / "segmenter.keras")
    print(f"segmenter: {options}")
    from deepfusenet.models.segmenter import segmenter_gflops

    matmul = {p: matmul_gflops(p) for p in ("ort int8", "ort fp32", "keras fp32", "keras bf16")}
    rows = results["rows"]
    for scale in scales:
        shape = scaled_shape((height, width), scale)
        gflops = segmenter_gflops(*shape, **options)
        pano_shape = scaled_shape(panorama, scale)
        pano_gflops = segmenter_gflops(*pano_shape, **options)
        for precision, name in (
            ("ort int8", "segmenter.int8.onnx"),
            ("ort fp32", "segmenter.onnx"),
        ):
            runtime = DenseRuntime(args.run / name, scale=scale)
            for mode, unwrap, cost in (("frame", None, gflops), ("O-D", unwrapper, pano_gflops)):
                out = args.work / f"{precision.replace(' ', '_')}_{scale}_{mode}"
                row = end_to_end(runtime, pair, out, args.repeats, unwrap, runtime.threshold)
                row.update(precision=precision, scale=scale, mode=mode, gflops=cost)
                row["gflop_per_s"] = cost / row["infer_s"]
                rows.append(row)
        for precision, model in (("keras fp32", fp32_keras), ("keras bf16", bf16_keras)):
            frames = [
                np.asarray(f, np.float32) for f in (visual, np.repeat(thermal[..., None], 3, 2))
            ]
            if shape != (height, width):
                import cv2

                frames = [cv2.resize(f, shape[::-1], interpolation=cv2.INTER_AREA) for f in frames]
            seconds = keras_seconds(model, *frames, repeats=max(2, args.repeats // 2))
            rows.append(
                {
                    "precision": precision,
                    "scale": scale,
                    "mode": "frame (inference only)",
                    "frames_per_s": 1 / seconds,
                    "infer_s": seconds,
                    "gflops": gflops,
                    "gflop_per_s": gflops / seconds,
                }  # fmt: skip
            )
    classifier = VegetationRuntime(
        window_classifier(args.classifier, args.work, args.classifier_size)
    )
    for mode, unwrap in (("frame", None), ("O-D", unwrapper)):
        row = end_to_end(classifier, pair, args.work / f"classifier_{mode}", 1, unwrap)
        row.update(precision=f"window classifier {classifier.info.precision}", mode=mode)
        row["windows"] = classifier.window_count(panorama if unwrap else (height, width))
        rows.append(row)
    results["matmul_gflop_per_s"] = matmul

    print(f"\n{'model':<30} {'scale':>5} {'mode':<24} {'frames/s':>9} {'infer s':>8} "
          f"{'GFLOP/s':>8} {'matmul GFLOP/s':>15}")  # fmt: skip
    for row in rows:
        kind = row["precision"]
        mm = matmul.get(kind)
        gf = row.get("gflop_per_s")
        print(
            f"{kind:<30} {row.get('scale', ''):>5} {row['mode']:<24} {row['frames_per_s']:>9.3f} "
            f"{row['infer_s']:>8.3f} {'' if gf is None else f'{gf:8.1f}':>8} "
            f"{'' if mm is None else f'{mm:15.1f}':>15}"
        )
    classifier_fps = {r["mode"]: r["frames_per_s"] for r in rows if "classifier" in r["precision"]}
    print()
    for row in rows:
        if row["precision"] != "ort int8":
            continue
        speedup = row["frames_per_s"] / classifier_fps[row["mode"]]
        fps_met = "met" if row["frames_per_s"] >= 2 else "not met"
        ratio_met = "met" if speedup >= 100 else "not met"
        print(
            f"int8 scale {row['scale']} {row['mode']}: {row['frames_per_s']:.2f} frames/s "
            f"(target >= 2: {fps_met}); {speedup:.1f}x the window classifier (target >= 100x: "
            f"{ratio_met})"
        )
        row["speedup_vs_classifier"] = speedup
    write_json_atomic(args.work / "bench_segmenter_runtime.json", results, indent=2)
    print(f"\nfigures in {args.work / 'bench_segmenter_runtime.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
