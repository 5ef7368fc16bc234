"""Benchmark: the exported two-stream VGG16 DeepFuseNet on this CPU (ratios measured in one run).

    python tests/bench/bench_export.py [--image-size 224] [--test-per-class 16] [--keep DIR]
                                       [--int8-scheme portable|vnni]

Prints, at batch 1 and 8:
- onnxruntime float32 vs Keras float32 pairs/s (target >= 2x);
- static QDQ int8 (per-channel, ``--int8-scheme``: portable 7-bit weights by default, vnni
  full-range; the CPU line is printed beside it) vs onnxruntime float32 pairs/s (target >= 3x)
  with its top-1
  agreement with float32 and accuracy on the test split of a generated plants18 sample
  (target >= 99 % agreement);
- the robot runtime's end-to-end frames/s on a 640x480 O-D donut pair (read + unwrap to
  181x1760 + windows + inference + mask + overlay + write), float32 and int8;
- the model's achieved GFLOP/s beside a large float32 matmul's GFLOP/s measured in the same run.

The model is the kit's DeepFuseNet (``deepfusenet.models.fusion.build_deepfusenet``), built untrained:
conv bases from ``../shared/weights/vgg16_hed_bsds500_notop.weights.h5`` (HED edge-detection
weights, NOT ImageNet) when present, else random; heads random. Speed does not depend on the
weights; int8 agreement does (it is measured on these weights, not on a trained model).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import keras  # noqa: E402
import numpy as np  # noqa: E402
import onnx  # noqa: E402
import onnxruntime  # noqa: E402
from alternating_rounds import interleaved_seconds  # noqa: E402

from deepfusenet.data.dataset import discover  # noqa: E402
from deepfusenet.export import onnx_export, quantize  # noqa: E402
from deepfusenet.models.backbone import build_conv_base  # noqa: E402
from deepfusenet.models.finetune import build_stream_model  # noqa: E402
from deepfusenet.models.fusion import (  # noqa: E402
    FUSION_FC1,
    PREDICTIONS,
    build_deepfusenet,
    build_fusion_head,
    stream_embedding_name,
)
from deepfusenet.models.model_io import saved_layer  # noqa: E402
from deepfusenet.runtime import hardware, onnx_metadata  # noqa: E402
from deepfusenet.runtime.vegetation_runtime import Unwrapper, VegetationRuntime, process_frames  # noqa: E402
from plants18.generate import generate_sample  # noqa: E402
from preprocessing.image_io import THERMAL_NORMALISATION  # noqa: E402

HED = REPO.parent / "shared" / "weights" / "vgg16_hed_bsds500_notop.weights.h5"
CLASSES = ["grass", "non_vegetation", "trees", "vegetation"]


def model_gflop_per_pair(model: keras.Model) -> float:
    """Multiply-adds x 2 of every Conv2D and Dense layer (nested models included), in GFLOP."""
    total = 0.0
    for layer in model.layers:
        if isinstance(layer, keras.Model):
            total += model_gflop_per_pair(layer)
        elif isinstance(layer, keras.layers.Conv2D):
            kh, kw, cin, cout = layer.kernel.shape
            _, h, w, _ = layer.output.shape
            total += 2.0 * h * w * cout * cin * kh * kw / 1e9
        elif isinstance(layer, keras.layers.Dense):
            cin, cout = layer.kernel.shape
            total += 2.0 * cin * cout / 1e9
    return total


MATMUL_SIZE = 4096


def matmul_runners() -> dict:
    """float32 MATMUL_SIZE^3 matmuls (2 n^3 FLOP per call): NumPy's BLAS and onnxruntime's MLAS
    (the GEMM kernels onnxruntime runs the model's convolutions with)."""
    rng = np.random.default_rng(0)
    a = rng.random((MATMUL_SIZE, MATMUL_SIZE), dtype=np.float32)
    b = rng.random((MATMUL_SIZE, MATMUL_SIZE), dtype=np.float32)
    graph = onnx.helper.make_graph(
        [onnx.helper.make_node("MatMul", ["a", "b"], ["c"])],
        "matmul",
        [onnx.helper.make_tensor_value_info("a", onnx.TensorProto.FLOAT, list(a.shape))],
        [onnx.helper.make_tensor_value_info("c", onnx.TensorProto.FLOAT, list(a.shape))],
        initializer=[onnx.numpy_helper.from_array(b, "b")],
    )
    proto = onnx.helper.make_model(graph, opset_imports=[onnx.helper.make_opsetid("", 17)])
    proto.ir_version = 8
    session = onnxruntime.InferenceSession(
        proto.SerializeToString(), providers=["CPUExecutionProvider"]
    )
    return {"numpy_matmul": lambda: a @ b, "ort_matmul": lambda: session.run(None, {"a": a})}


def tile(feeds: dict[str, np.ndarray], batch_size: int) -> dict[str, np.ndarray]:
    index = np.arange(batch_size) % len(feeds["visual"])
    return {name: np.ascontiguousarray(array[index]) for name, array in feeds.items()}


def unsaturate_head(model: keras.Model, feeds: dict[str, np.ndarray]) -> None:
    """Rescale the random softmax layer so its logits have std 2 and zero mean per class.

    An untrained head on real conv weights gives near one-hot outputs (every pair the same
    class), which makes any int8 agreement look perfect; a trained model is not like that.
    """
    streams = [
        saved_layer(model, stream_embedding_name(name)).predict(
            feeds[name], batch_size=8, verbose=0
        )
        for name in ("visual", "thermal")
    ]
    embedded = np.asarray(saved_layer(model, FUSION_FC1)(np.concatenate(streams, axis=1)))
    layer = saved_layer(model, PREDICTIONS)
    kernel, bias = layer.get_weights()
    logits = embedded @ kernel
    kernel = kernel * (2.0 / max(float(logits.std()), 1e-12))
    layer.set_weights([kernel, -(embedded @ kernel).mean(axis=0)])


def build_model(image_size: int) -> tuple[keras.Model, str]:
    weights = str(HED) if HED.is_file() else "none"
    streams = {
        s: build_stream_model(build_conv_base("vgg16", s, image_size, weights), s, len(CLASSES))
        for s in ("visual", "thermal")
    }
    model = build_deepfusenet(
        streams["visual"], streams["thermal"], build_fusion_head(len(CLASSES))
    )
    label = "HED edge-detection VGG16 conv weights (not ImageNet)" if HED.is_file() else "random"
    return model, label


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--test-per-class", type=int, default=16)
    parser.add_argument("--calibration-per-class", type=int, default=4)
    parser.add_argument("--min-seconds", type=float, default=3.0)
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--keep", type=Path, help="keep the exported files in this folder")
    parser.add_argument(
        "--int8-scheme", choices=quantize.INT8_SCHEMES, default=quantize.DEFAULT_INT8_SCHEME
    )
    args = parser.parse_args()
    keras.utils.set_random_seed(0)
    work = Path(args.keep or tempfile.mkdtemp(prefix="bench_export_"))
    work.mkdir(parents=True, exist_ok=True)
    size = args.image_size

    tick = time.perf_counter()
    data = generate_sample(
        work / "plants18",
        patch_size=size,
        train=args.calibration_per_class,
        val=1,
        test=args.test_per_class,
        n_scenes=1,
        n_donuts=1,
        overwrite=True,
    )
    dataset = discover(data)
    names = onnx_export.TWO_STREAM_INPUTS
    test, labels = quantize.pair_feeds(dataset.splits["test"], size, names)
    calibration, _ = quantize.pair_feeds(dataset.splits["train"], size, names)
    print(
        f"data: generated plants18 sample ({len(labels)} test pairs, {len(calibration['visual'])} "
        f"calibration train pairs, {size}x{size}) in {time.perf_counter() - tick:.1f} s"
    )

    model, weights_label = build_model(size)
    unsaturate_head(model, calibration)
    gflop = model_gflop_per_pair(model)
    print(
        f"model: DeepFuseNet two-stream VGG16, {model.count_params() / 1e6:.1f} M parameters, "
        f"{gflop:.1f} GFLOP per pair; conv weights: {weights_label}; heads random (untrained), softmax layer rescaled to unsaturated logits"
    )
    tick = time.perf_counter()
    proto = onnx_export.keras_to_onnx(model)
    info = onnx_metadata.ModelInfo(
        model_kind="deepfusenet",
        classes=tuple(CLASSES),
        vegetation_classes=("grass", "trees", "vegetation"),
        inputs=names,
        output=onnx_export.OUTPUT_NAME,
        image_size=size,
        thermal_normalisation=THERMAL_NORMALISATION,
        weights=weights_label,
    )
    onnx_metadata.write_metadata(proto, info)
    fp32_path = work / "deepfusenet.onnx"
    onnx.save(proto, str(fp32_path))
    del proto
    print(f"export: tf2onnx conversion in {time.perf_counter() - tick:.1f} s")
    tick = time.perf_counter()
    int8_path = work / "deepfusenet.int8.onnx"
    quantize.quantize_int8(fp32_path, int8_path, calibration, scheme=args.int8_scheme)
    print(
        f"int8 ({args.int8_scheme} scheme): static QDQ per-channel quantisation in "
        f"{time.perf_counter() - tick:.1f} s; "
        f"{quantize.int8_scheme_note(args.int8_scheme, hardware.read_cpu())}"
    )

    fp32 = quantize.load_session(fp32_path)
    int8 = quantize.load_session(int8_path)
    keras_probs = model.predict(test, batch_size=8, verbose=0)
    fp32_probs = quantize.run_session(fp32, test)
    int8_probs = quantize.run_session(int8, test)
    parity = quantize.compare_probabilities(keras_probs, fp32_probs)
    agreement = quantize.compare_probabilities(fp32_probs, int8_probs)
    histogram = np.bincount(fp32_probs.argmax(axis=1), minlength=len(CLASSES)).tolist()
    print(f"parity fp32 ONNX vs Keras on the test split: {parity.describe()}")
    top2 = np.sort(fp32_probs, axis=1)[:, -2:]
    margins = top2[:, 1] - top2[:, 0]
    flipped = margins[fp32_probs.argmax(axis=1) != int8_probs.argmax(axis=1)]
    print(
        f"int8 vs fp32 ONNX on the test split: {agreement.describe()} (target >= 99 %); "
        f"accuracy fp32 {quantize.accuracy(fp32_probs, labels):.1%}, int8 "
        f"{quantize.accuracy(int8_probs, labels):.1%} (untrained model: chance level expected); "
        f"fp32 predicted-class counts {histogram}; fp32 top-2 margin of the disagreeing pairs "
        f"{np.round(flipped, 3).tolist()} (median margin of all pairs {np.median(margins):.3f})"
    )

    print("\nthroughput (pairs/s; median call, engines timed in alternating rounds):")
    matmuls = matmul_runners()
    for batch in (1, 8):
        chunk = tile(test, batch)
        seconds = interleaved_seconds(
            {
                "keras": lambda chunk=chunk: model.predict_on_batch(chunk),
                "fp32": lambda chunk=chunk: fp32.run(None, chunk),
                "int8": lambda chunk=chunk: int8.run(None, chunk),
                **matmuls,
            },
            args.min_seconds,
        )
        keras_rate, fp32_rate, int8_rate = (batch / seconds[k] for k in ("keras", "fp32", "int8"))
        numpy_peak, peak = (
            2.0 * MATMUL_SIZE**3 / seconds[k] / 1e9 for k in ("numpy_matmul", "ort_matmul")
        )
        print(
            f"  batch {batch}: Keras fp32 {keras_rate:.2f}, onnxruntime fp32 {fp32_rate:.2f}, "
            f"int8 {int8_rate:.2f} pairs/s -> ORT/Keras {fp32_rate / keras_rate:.2f}x (target >= 2x),"
            f" int8/fp32 {int8_rate / fp32_rate:.2f}x (target >= 3x)"
        )
        print(
            f"           model GFLOP/s: Keras {keras_rate * gflop:.0f}, ORT fp32 "
            f"{fp32_rate * gflop:.0f} ({fp32_rate * gflop / peak:.0%} of the onnxruntime matmul), int8 "
            f"{int8_rate * gflop:.0f} (int8 ops counted as FLOP); float32 {MATMUL_SIZE}^3 matmul "
            f"in the same rounds: onnxruntime {peak:.0f}, NumPy {numpy_peak:.0f} GFLOP/s"
        )

    print(f"\nruntime end to end on a {'x'.join(map(str, (640, 480)))} O-D donut pair:")
    omni = data / "omni"
    name = sorted(p.stem for p in (omni / "visual").iterdir())[0]
    import json

    geometry = json.loads((omni / "geometry.json").read_text())
    shape = cv2.imread(str(omni / "visual" / f"{name}.png")).shape
    pairs = [
        (f"{name}_{i}", omni / "visual" / f"{name}.png", omni / "ir" / f"{name}.png")
        for i in range(args.frames)
    ]
    geometry = {f"{name}_{i}": geometry[name] for i in range(args.frames)}
    print(
        f"  donut {shape[1]}x{shape[0]}, unwrapped to 181x1760, window {min(size, 181)} stride {min(size, 181) // 2}"
    )
    runtimes = {"fp32": VegetationRuntime(fp32_path), "int8": VegetationRuntime(int8_path)}
    unwrapper = Unwrapper(geometry, (181, 1760))
    timings: dict[str, list] = {label: [] for label in runtimes}
    for pair in pairs:  # alternate the two models frame by frame (fair under a varying load)
        for label, runtime in runtimes.items():
            timings[label] += process_frames(
                runtime, [pair], work / f"runtime_{label}", unwrapper=unwrapper, echo=False
            )
    rates = {}
    for label, frames in timings.items():
        steady = frames[1:] or frames
        rates[label] = len(steady) / sum(t.total_s for t in steady)
        mean = {
            k: np.mean([getattr(t, k) for t in steady]) * 1e3
            for k in ("read_s", "unwrap_s", "infer_s", "write_s")
        }
        print(
            f"  {label}: {rates[label]:.2f} frames/s ({steady[0].windows} windows/frame; "
            f"read {mean['read_s']:.0f} ms, unwrap {mean['unwrap_s']:.0f} ms, windows+inference "
            f"{mean['infer_s']:.0f} ms, write {mean['write_s']:.0f} ms; first frame excluded)"
        )
    print(f"  int8/fp32 runtime: {rates['int8'] / rates['fp32']:.2f}x")
    print(f"\nfiles in {work}")


if __name__ == "__main__":
    main()
