"""Training speed of the kit on this CPU: ratios measured in one run (not collected by pytest).

    python tests/bench/bench_training.py [--weights PATH] [--batch-size 16] [--steps 3]

Prints, all at 224 x 224 and batch 16 unless told otherwise:

1. bf16 (Keras ``mixed_bfloat16``) against fp32: VGG16 conv-base forward (inference) and a
   training step with only the last block + head trainable (the fine-tuning stage's set-up);
2. fine-tuning from cached freeze-boundary features (the kit's way: block 5 + head per step, the
   frozen prefix run once per cached augmented copy) against running the whole stream model
   every step, per epoch of the sample's 64 training pairs;
3. the GFLOP/s those runs reach beside a large matmul's GFLOP/s measured in the same run, right
   after the model in the same precision (the machine is shared: load changes minute to minute);
4. this process's peak resident memory.

Every figure comes from timings taken in this run; nothing is compared with stored numbers.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import keras  # noqa: E402
import numpy as np  # noqa: E402
import tensorflow as tf  # noqa: E402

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


def timed(function, repeats: int) -> float:
    """Median seconds of ``function()`` over ``repeats`` calls after one warm-up call."""
    function()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def matmul_gflops(dtype, n: int = 4096, repeats: int = 3) -> float:
    """GFLOP/s of an n x n by n x n ``tf.matmul`` in ``dtype`` (the product is summed in-graph,
    so no n x n copy to NumPy is timed)."""
    a = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
    b = tf.cast(tf.random.normal((n, n), dtype=tf.float32), dtype)
    matmul = tf.function(lambda: tf.reduce_sum(tf.cast(tf.matmul(a, b), tf.float32)))
    seconds = timed(lambda: matmul().numpy(), repeats)
    return 2.0 * n**3 / seconds / 1e9


def matmul_as_conv_gflops(dtype, n: int = 4096, repeats: int = 3) -> float:
    """The same n^3 multiply-adds as a 1x1 convolution (64 x 64 pixels x n -> n channels): the
    oneDNN convolution path the VGG layers take (AMX tiles for bfloat16)."""
    side = int(round(np.sqrt(n)))
    x = tf.cast(tf.random.normal((1, side, side, n), dtype=tf.float32), dtype)
    w = tf.cast(tf.random.normal((1, 1, n, n), dtype=tf.float32), dtype)
    conv = tf.function(lambda: tf.reduce_sum(tf.cast(tf.nn.conv2d(x, w, 1, "VALID"), tf.float32)))
    seconds = timed(lambda: conv().numpy(), repeats)
    return 2.0 * side * side * n * n / seconds / 1e9


def build(precision: str, weights: str):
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
    return stream, raw_prefix, trainer, build_feature_extractor(base, "visual")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="none", help="none or a VGG16 weights file")
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--steps", type=int, default=3, help="timed repeats per measurement")
    args = parser.parse_args(argv)
    batch, repeats = args.batch_size, args.steps
    rng = np.random.default_rng(0)
    images = rng.uniform(0, 255, (batch, SIZE, SIZE, 3)).astype(np.float32)
    labels = rng.integers(0, N_CLASSES, batch).astype(np.int32)
    print(f"bench_training: VGG16 at {SIZE}x{SIZE}, batch {batch}, weights {args.weights}, "
          f"{os.cpu_count()} CPUs, TF {tf.__version__}, Keras {keras.__version__}")  # fmt: skip

    results = {}
    for precision in ("fp32", "bf16"):
        stream, raw_prefix, trainer, base_forward = build(precision, args.weights)
        forward = timed(lambda m=base_forward: m.predict_on_batch(images), repeats)
        full_step = timed(lambda m=stream: m.train_on_batch(images, labels), repeats)
        boundary = np.asarray(raw_prefix.predict_on_batch(images), dtype=np.float32)
        prefix_time = timed(lambda m=raw_prefix: m.predict_on_batch(images), repeats)
        cached_step = timed(lambda m=trainer, b=boundary: m.train_on_batch(b, labels), repeats)
        results[precision] = {
            "matmul_gflops": matmul_gflops(tf.float32 if precision == "fp32" else tf.bfloat16),
            "conv_matmul_gflops": matmul_as_conv_gflops(
                tf.float32 if precision == "fp32" else tf.bfloat16
            ),
            "forward": forward,
            "full_step": full_step,
            "prefix": prefix_time,
            "cached_step": cached_step,
        }
        print(
            f"  {precision}: conv-base forward {batch / forward:6.1f} img/s | train step, whole "
            f"stream model (block5+head trainable) {batch / full_step:6.1f} img/s | train step "
            f"on cached boundary features {batch / cached_step:6.1f} img/s | frozen prefix "
            f"{batch / prefix_time:6.1f} img/s"
        )
    keras.mixed_precision.set_dtype_policy("float32")
    fp32, bf16 = results["fp32"], results["bf16"]
    print("1. bf16 / fp32 throughput:")
    print(f"   inference (conv-base forward)      {fp32['forward'] / bf16['forward']:.2f}x")
    print(f"   training step (last block + head)  {fp32['full_step'] / bf16['full_step']:.2f}x")
    print(f"   cached-feature training step       {fp32['cached_step'] / bf16['cached_step']:.2f}x")

    print(f"2. cached-prefix fine-tuning vs whole network, per epoch of {TRAIN_PAIRS} pairs:")
    steps = TRAIN_PAIRS / batch
    for precision in ("fp32", "bf16"):
        r = results[precision]
        whole = steps * r["full_step"]
        cached = steps * r["cached_step"]
        print(
            f"   {precision}: whole network {whole:6.1f} s/epoch, cached features {cached:6.1f} "
            f"s/epoch -> {whole / cached:.1f}x per epoch; the one-off prefix pass costs "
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
    for precision in ("fp32", "bf16"):
        r = results[precision]
        peak = max(r["matmul_gflops"], r["conv_matmul_gflops"])
        rates = {
            "conv-base forward": forward_flops / r["forward"] / 1e9,
            "whole-model train step": (prefix_flops + 3 * trained_flops) / r["full_step"] / 1e9,
            "cached train step": 3 * trained_flops / r["cached_step"] / 1e9,
        }
        text = ", ".join(f"{k} {v:.0f} ({100 * v / peak:.0f}%)" for k, v in rates.items())
        print(f"   {precision}: 4096^3 multiply-adds as tf.matmul {r['matmul_gflops']:.0f} GFLOP/s, "
              f"as a 1x1 conv {r['conv_matmul_gflops']:.0f} GFLOP/s (timed right after the "
              f"model); {text} of the larger")  # fmt: skip

    peak_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"4. peak RSS of this benchmark process: {peak_rss:.0f} MB "
          "(the default run's own peak is in RUN/timing.json, peak_rss_mb)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
