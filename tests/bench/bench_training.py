"""Training speed of the kit on this CPU: ratios measured in one run (not collected by pytest).

    python tests/bench/bench_training.py [--weights PATH] [--batch-size 16] [--steps 3]

Prints, all at 224 x 224 and batch 16 unless told otherwise:

1. bf16 (Keras ``mixed_bfloat16``) against fp32: VGG16 conv-base forward (inference) and a
   training step with only the last block + head trainable (the fine-tuning stage's set-up).
   Both precisions' models are built first; then each round makes every timed call once, fp32
   and bf16 in turn (A, B, A, B, ...: forward, training step, frozen prefix, cached step, and
   the matmul references of point 3), ``--steps`` rounds after one untimed call each, so that a
   change of the shared machine's load hits both; every ratio is the medians' ratio, printed
   with the range of the per-round ratios;
2. fine-tuning from cached freeze-boundary features (the kit's way: block 5 + head per step, the
   frozen prefix run once per cached augmented copy) against running the whole stream model
   every step, per epoch of the sample's 64 training pairs;
3. the GFLOP/s those runs reach beside a large matmul's GFLOP/s measured in the same rounds
   (fp32 and bf16, as ``tf.matmul`` and as a 1x1 convolution; the machine is shared: load
   changes minute to minute);
4. this process's peak resident memory.

Every figure comes from timings taken in this run; nothing is compared with stored numbers.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402
from alternating_rounds import describe_ratio, time_alternating  # noqa: E402

from deepfusenet.models.backbone import (  # noqa: E402
    build_conv_base,
    caffe_preprocess_layer,
    freeze_lower_layers,
    split_at_freeze_boundary,
)
from deepfusenet.models.bottleneck import build_feature_extractor  # noqa: E402
from deepfusenet.models.finetune import build_stream_model, build_trainer, compile_trainer  # noqa: E402

SIZE = 224
N_CLASSES = 4
TRAIN_PAIRS = 64  # the sample's training split
PRECISIONS = ("fp32", "bf16")
MATMUL_SIZE = 4096


def vgg16_conv_flops(size: int, first_block: int = 1) -> float:
    """Forward FLOPs (2 per multiply-add) of VGG16's conv layers from ``first_block`` on."""
    blocks = [(2, 64), (2, 128), (3, 256), (3, 512), (3, 512)]
    flops, channels, side = 0.0, 3, size
    for index, (convs, width) in enumerate(blocks, start=1):
        for _ in range(convs):
            if index >= first_block:
                flops += 2.0 * side * side * channels * width * 9
            channels = width
        side //= 2
    return flops


def head_flops(size: int) -> float:
    side = size // 32
    return 2.0 * (side * side * 512 * 256 + 256 * N_CLASSES)


def matmul_runner(dtype, n: int = MATMUL_SIZE):
    """An n x n by n x n ``tf.matmul`` in ``dtype`` (2 n^3 FLOP per call; the product is summed
    in-graph, so no n x n copy to NumPy is timed)."""
    a = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
    b = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
    matmul = tf.function(lambda: tf.reduce_sum(tf.cast(tf.matmul(a, b), tf.float32)))
    return lambda: matmul().numpy()


def matmul_as_conv_runner(dtype, n: int = MATMUL_SIZE):
    """The same n^3 multiply-adds as a 1x1 convolution (64 x 64 pixels x n -> n channels): the
    oneDNN convolution path the VGG layers take (AMX tiles for bfloat16)."""
    side = int(round(np.sqrt(n)))
    x = tf.cast(tf.random.normal((1, side, side, n), dtype=tf.float32), dtype)
    w = tf.cast(tf.random.normal((1, 1, n, n), dtype=tf.float32), dtype)
    conv = tf.function(lambda: tf.reduce_sum(tf.cast(tf.nn.conv2d(x, w, 1, "VALID"), tf.float32)))
    return lambda: conv().numpy()


def build(precision: str, weights: str) -> dict[str, keras.Model]:
    """One precision's models, sharing one VGG16 base: the whole stream model (``stream``), the
    frozen prefix on raw pixels (``raw_prefix``), the block-5 + head trainer on cached boundary
    features (``trainer``) and the conv-base forward (``base_forward``). Leaves the global dtype
    policy at ``precision``'s; each layer keeps the policy it was built under."""
    keras.mixed_precision.set_dtype_policy("mixed_bfloat16" if precision == "bf16" else "float32")
    base = build_conv_base("vgg16", "visual", SIZE, weights=weights)
    freeze_lower_layers(base, "vgg16")
    prefix, last_block = split_at_freeze_boundary(base, "vgg16")
    stream = build_stream_model(base, "visual", N_CLASSES)
    stream.compile(
        optimizer=keras.optimizers.SGD(5e-4, momentum=0.5),
        loss="sparse_categorical_crossentropy",
    )
    raw = keras.Input((SIZE, SIZE, 3), name="visual")
    raw_prefix = keras.Model(raw, prefix(caffe_preprocess_layer("visual_caffe_preprocess")(raw)))
    trainer = compile_trainer(build_trainer(last_block, stream, "visual"))
    return {
        "stream": stream,
        "raw_prefix": raw_prefix,
        "trainer": trainer,
        "base_forward": build_feature_extractor(base, "visual"),
    }


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="none", help="none or a VGG16 weights file")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument(
        "--steps", type=int, default=3, help="alternating fp32 / bf16 rounds per measurement"
    )
    args = parser.parse_args(argv)
    batch, repeats = args.batch_size, args.steps
    rng = np.random.default_rng(0)
    images = rng.uniform(0, 255, (batch, SIZE, SIZE, 3)).astype(np.float32)
    labels = rng.integers(0, N_CLASSES, batch).astype(np.int32)
    print(f"bench_training: VGG16 at {SIZE}x{SIZE}, batch {batch}, weights {args.weights}, "
          f"{os.cpu_count()} CPUs, TF {tf.__version__}, Keras {keras.__version__}")  # fmt: skip

    models = {precision: build(precision, args.weights) for precision in PRECISIONS}
    keras.mixed_precision.set_dtype_policy("float32")
    boundaries = {
        precision: np.asarray(
            models[precision]["raw_prefix"].predict_on_batch(images), dtype=np.float32
        )
        for precision in PRECISIONS
    }
    measurements = {
        "forward": lambda p: models[p]["base_forward"].predict_on_batch(images),
        "full_step": lambda p: models[p]["stream"].train_on_batch(images, labels),
        "prefix": lambda p: models[p]["raw_prefix"].predict_on_batch(images),
        "cached_step": lambda p: models[p]["trainer"].train_on_batch(boundaries[p], labels),
    }
    dtypes = {"fp32": tf.float32, "bf16": tf.bfloat16}
    runners = {
        (precision, kind): (lambda p=precision, c=call: c(p))
        for kind, call in measurements.items()
        for precision in PRECISIONS
    }
    for precision in PRECISIONS:
        runners[precision, "matmul"] = matmul_runner(dtypes[precision])
        runners[precision, "conv_matmul"] = matmul_as_conv_runner(dtypes[precision])
    # every call of both precisions in each round, so that every ratio below is of one round
    times = time_alternating(runners, min_rounds=repeats)
    results = {
        precision: {kind: times[precision, kind].median_wall_s for kind in measurements}
        for precision in PRECISIONS
    }
    ratios = {
        kind: describe_ratio(times["fp32", kind].wall_s, times["bf16", kind].wall_s)
        for kind in measurements
    }
    side = int(round(np.sqrt(MATMUL_SIZE)))
    for precision in PRECISIONS:
        r = results[precision]
        r["matmul_gflops"] = 2.0 * MATMUL_SIZE**3 / times[precision, "matmul"].median_wall_s / 1e9
        r["conv_matmul_gflops"] = (
            2.0 * side * side * MATMUL_SIZE**2 / times[precision, "conv_matmul"].median_wall_s / 1e9
        )
        print(
            f"  {precision}: conv-base forward {batch / r['forward']:6.1f} img/s | train step, "
            f"whole stream model (block5+head trainable) {batch / r['full_step']:6.1f} img/s | "
            f"train step on cached boundary features {batch / r['cached_step']:6.1f} img/s | "
            f"frozen prefix {batch / r['prefix']:6.1f} img/s"
        )
    print(
        f"1. bf16 / fp32 throughput ({repeats} alternating rounds, median; load average "
        f"{os.getloadavg()[0]:.1f}):"
    )
    print(f"   inference (conv-base forward)      {ratios['forward']}")
    print(f"   training step (last block + head)  {ratios['full_step']}")
    print(f"   cached-feature training step       {ratios['cached_step']}")
    print(f"   frozen prefix (inference)          {ratios['prefix']}")

    print(f"2. cached-prefix fine-tuning vs whole network, per epoch of {TRAIN_PAIRS} pairs:")
    steps = TRAIN_PAIRS / batch
    for precision in PRECISIONS:
        r = results[precision]
        whole = steps * r["full_step"]
        cached = steps * r["cached_step"]
        gain = describe_ratio(
            times[precision, "full_step"].wall_s, times[precision, "cached_step"].wall_s
        )
        print(
            f"   {precision}: whole network {whole:6.1f} s/epoch, cached features {cached:6.1f} "
            f"s/epoch -> {gain} per epoch; the one-off prefix pass costs "
            f"{steps * r['prefix']:.1f} s per cached augmented copy"
        )
        for epochs, copies in ((4, 3), (10, 3)):
            total_cached = epochs * copies * cached + copies * steps * r["prefix"]
            total_whole = epochs * copies * whole
            print(
                f"      {epochs} epochs x {copies} copies incl. prefix passes: "
                f"{total_whole / total_cached:.1f}x"
            )

    print("3. GFLOP/s (forward FLOPs counted analytically; training step = 3x forward of the "
          "trained part + 1x forward of the frozen part):")  # fmt: skip
    forward_flops = vgg16_conv_flops(SIZE) * batch
    prefix_flops = (vgg16_conv_flops(SIZE) - vgg16_conv_flops(SIZE, first_block=5)) * batch
    trained_flops = (vgg16_conv_flops(SIZE, first_block=5) + head_flops(SIZE)) * batch
    for precision in PRECISIONS:
        r = results[precision]
        peak = max(r["matmul_gflops"], r["conv_matmul_gflops"])
        rates = {
            "conv-base forward": forward_flops / r["forward"] / 1e9,
            "whole-model train step": (prefix_flops + 3 * trained_flops) / r["full_step"] / 1e9,
            "cached train step": 3 * trained_flops / r["cached_step"] / 1e9,
        }
        text = ", ".join(f"{k} {v:.0f} ({100 * v / peak:.0f}%)" for k, v in rates.items())
        print(f"   {precision}: 4096^3 multiply-adds as tf.matmul {r['matmul_gflops']:.0f} GFLOP/s, "
              f"as a 1x1 conv {r['conv_matmul_gflops']:.0f} GFLOP/s (same rounds); {text} of "
              "the larger")  # fmt: skip

    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"4. peak RSS of this benchmark process: {peak_rss:.0f} MB "
          "(the default run's own peak is in RUN/timing.json, peak_rss_mb)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
