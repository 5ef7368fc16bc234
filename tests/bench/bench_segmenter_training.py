"""Training step of the dense segmenter, bf16 against fp32, in one run (not collected by pytest).

    python tests/bench/bench_segmenter_training.py [--weights PATH] [--crop 128] [--batch-size 8]
        [--encoder-blocks 3] [--freeze-blocks 2] [--steps 5]

Both models (the segment stage's defaults: VGG16 blocks 1-3 per stream, blocks 1-2 frozen, BCE +
soft-Dice loss, Adam) are built first, one under the ``float32`` policy, one under Keras
``mixed_bfloat16``; then their training steps on the SAME batch of random crops are timed in
alternating rounds, so a change of the shared machine's load hits both alike. Prints the median
seconds per step of each, the ratio fp32 / bf16 (the issue's target: >= 3x) and the crops per
second of each. Every figure comes from timings taken in this run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

import keras  # noqa: E402
import numpy as np  # noqa: E402

from deepfusenet.models.segmenter import build_segmenter  # noqa: E402
from deepfusenet.models.segmenter_loss import BceDiceLoss  # noqa: E402
from deepfusenet.training.trainer import configure_precision  # noqa: E402

PRECISIONS = ("fp32", "bf16")


def build(precision: str, args: argparse.Namespace) -> keras.Model:
    """The segmenter compiled as the segment stage compiles it, in ``precision``."""
    configure_precision(precision)
    keras.utils.set_random_seed(0)
    model = build_segmenter(
        weights=args.weights, encoder_blocks=args.encoder_blocks, freeze_blocks=args.freeze_blocks
    )
    model.compile(optimizer=keras.optimizers.Adam(1e-3), loss=BceDiceLoss(), jit_compile=False)
    configure_precision("fp32")
    return model


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", default="none", help="none or a VGG16 weights file")
    parser.add_argument("--crop", type=int, default=128, help="side of the crops, px")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--encoder-blocks", type=int, default=3)
    parser.add_argument("--freeze-blocks", type=int, default=2)
    parser.add_argument("--steps", type=int, default=5, help="timed rounds (one step of each)")
    args = parser.parse_args(argv)

    rng = np.random.default_rng(0)
    shape = (args.batch_size, args.crop, args.crop, 3)
    batch = {
        "visual": rng.uniform(0, 255, shape).astype(np.float32),
        "thermal": rng.uniform(0, 255, shape).astype(np.float32),
    }
    target = (rng.random((*shape[:3], 1)) < 0.3).astype(np.float32)
    models = {precision: build(precision, args) for precision in PRECISIONS}
    for model in models.values():  # trace and warm up
        model.train_on_batch(batch, target)
    seconds: dict[str, list[float]] = {precision: [] for precision in PRECISIONS}
    for _ in range(args.steps):
        for precision, model in models.items():
            started = time.perf_counter()
            model.train_on_batch(batch, target)
            seconds[precision].append(time.perf_counter() - started)
    median = {precision: float(np.median(values)) for precision, values in seconds.items()}
    print(
        f"segmenter training step, batch {args.batch_size} x {args.crop} x {args.crop} crop pairs, "
        f"VGG16 blocks 1-{args.encoder_blocks} (1-{args.freeze_blocks} frozen), "
        f"weights {args.weights}, {args.steps} alternating rounds, load {os.getloadavg()[0]:.1f}"
    )
    for precision in PRECISIONS:
        print(
            f"  {precision}: {median[precision]:.3f} s per step, "
            f"{args.batch_size / median[precision]:.1f} crops/s"
        )
    print(f"  bf16 / fp32 speed-up: {median['fp32'] / median['bf16']:.2f}x (target >= 3x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
