"""Benchmark: the paired tf.data pipeline against the model's training step, and its memory.

Run: ``python tests/bench/bench_pipeline.py [--image-size 224] [--steps 20] [--rounds 3]``
(opt-in, not collected by pytest; at 224 x 224 the training rounds alone take about 5 minutes on
2 idle CPU cores, a quarter of that at ``--image-size 112``). It prints, all measured in this run:

1. pipeline throughput with the thesis augmentation (pairs/s) against the training rate
   (``fit``) of a VGG16 (``weights=None``, block 5 + a dense head trainable, batch 16) on a
   batch held in memory, and the same model fed by the pipeline (the end-to-end slowdown). Each
   training measurement is one ``fit`` of ``--steps`` (>= 20) steps; in-memory and pipeline-fed
   fits alternate, round after round (A, B, A, B, ...), so that a change of the shared machine's
   load hits both, and the per-round ratios are printed beside the ratio of the medians. The
   pipeline alone is timed likewise, with and without augmentation alternated (a fresh iterator
   per round, as each ``fit`` makes);
2. memory (added while loading, and peak RSS) of a process that streams one epoch of 200 and
   of 2000 pairs through the pipeline, against a process that loads the same pairs the
   dissertation's way (every image into one float64 array per stream), one subprocess each.

Absolute times depend on the machine and on what else runs on it; read the ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
REPO_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO_ROOT))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from alternating_rounds import RoundTimes, describe_ratio, time_alternating  # noqa: E402

CLASSES = ("grass", "non_vegetation", "trees", "vegetation")
#: Fewest training steps per timed ``fit``: over fewer, per-call overhead and noise decide the ratio.
MIN_TRAINING_STEPS = 20
BATCH = 16


def generate(root: Path, n_pairs: int, size: int, seed: int = 0) -> None:
    """``n_pairs`` train pairs (+ 4 test pairs): JPEG colour textures, 8-bit PNG thermal."""
    rng = np.random.default_rng(seed)
    for split, count in (("train", n_pairs), ("test", 4)):
        for index in range(count):
            class_name = CLASSES[index % len(CLASSES)]
            low = rng.uniform(0, 255, (size // 8, size // 8, 3)).astype(np.float32)
            texture = cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC)
            visual = np.clip(texture, 0, 255).astype(np.uint8)
            thermal = np.clip(255 - texture[:, :, 1], 0, 255).astype(np.uint8)
            for tree, image, suffix in (("images", visual, ".jpg"), ("IRimages", thermal, ".png")):
                folder = root / tree / split / class_name
                folder.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(folder / f"{index:05d}{suffix}"), image)


def thesis_loader(pairs, size: int):
    """The dissertation's loader, transcribed: every image in a list, then float64 arrays."""
    visual_list, thermal_list, labels = [], [], []
    for pair in pairs:
        visual = cv2.cvtColor(cv2.imread(str(pair.visual)), cv2.COLOR_BGR2RGB)
        thermal = cv2.cvtColor(cv2.imread(str(pair.thermal)), cv2.COLOR_BGR2RGB)  # 3 channels
        visual_list.append(cv2.resize(visual, (size, size)))
        thermal_list.append(cv2.resize(thermal, (size, size)))
        labels.append(pair.label)
    visual = np.array(visual_list, dtype=np.float64)
    thermal = np.array(thermal_list, dtype=np.float64)
    return visual, thermal, np.array(labels)


class RssSampler:
    """Resident set size sampled every 5 ms from /proc/self/statm while loading, in MB."""

    def __init__(self) -> None:
        import threading

        self._page_mb = os.sysconf("SC_PAGE_SIZE") / 2**20
        self._start = self._rss_mb()
        self._peak = self._start
        self._running = True
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _rss_mb(self) -> float:
        return int(Path("/proc/self/statm").read_text().split()[1]) * self._page_mb

    def _sample(self) -> None:
        while self._running:
            self._peak = max(self._peak, self._rss_mb())
            time.sleep(0.005)

    def stop(self) -> tuple[float, float]:
        """(RSS when started, highest RSS seen), MB."""
        self._running = False
        self._thread.join()
        return self._start, max(self._peak, self._rss_mb())


def child(mode: str, root: str, n_pairs: int, size: int) -> None:
    """Subprocess body: load ``n_pairs`` one way, print JSON with peak RSS and timing."""
    import tensorflow as tf  # noqa: F401  (both ways run inside a TensorFlow training process)

    from deepfusenet.data.dataset import discover
    from deepfusenet.data.pipeline import make_paired_dataset

    pairs = discover(root).splits["train"][:n_pairs]
    sampler = RssSampler()
    start = time.perf_counter()
    checksum = 0.0
    if mode == "pipeline":
        dataset = make_paired_dataset(pairs, size, 16, shuffle=True, augment=True, seed=0)
        for inputs, _ in dataset:
            checksum += float(inputs["thermal"][0, 0, 0, 0])
    elif mode == "thesis":
        visual, thermal, _ = thesis_loader(pairs, size)
        checksum = float(visual[0, 0, 0, 0] + thermal[-1, 0, 0, 0])
    seconds = time.perf_counter() - start
    before_mb, peak_mb = sampler.stop()
    # (not ru_maxrss: Linux carries the parent's high-water mark across fork + exec)
    result = {"peak_mb": peak_mb, "added_mb": peak_mb - before_mb, "seconds": seconds}
    result["pairs"] = len(pairs)
    print(json.dumps({**result, "checksum": checksum}))


def run_child(mode: str, root: Path, n_pairs: int, size: int) -> dict:
    command = [sys.executable, __file__, "--child", mode, str(root), str(n_pairs), str(size)]
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"{mode} child failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def available_mb() -> float:
    for line in Path("/proc/meminfo").read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) / 1024
    return float("inf")


def rates(times: RoundTimes, items: int) -> dict:
    """Items per wall second of the median round, and CPU seconds (all threads) per item.

    On a shared machine the wall-clock rate depends on the other jobs; CPU seconds per item say
    what the work itself costs.
    """
    return {
        "rate": items / times.median_wall_s,
        "cpu_per_item": times.median_cpu_s / items,
        "times": times,
    }


def pipeline_rates(pairs, size: int, batches: int, rounds: int) -> dict:
    """Pairs/s of the paired pipeline with and without augmentation, alternated per round."""
    from deepfusenet.data.pipeline import make_paired_dataset

    datasets = {
        augment: make_paired_dataset(
            pairs, size, BATCH, shuffle=True, augment=augment, seed=1, repeat=True
        )
        for augment in (True, False)
    }

    def consume(dataset, count: int) -> None:
        iterator = iter(dataset)  # a fresh one per round: no batches prefetched between rounds
        for _ in range(count):
            next(iterator)

    times = time_alternating(
        {augment: (lambda d=dataset: consume(d, batches)) for augment, dataset in datasets.items()},
        min_rounds=rounds,
        warm_up={
            augment: (lambda d=dataset: consume(d, 1)) for augment, dataset in datasets.items()
        },
    )
    return {augment: rates(value, BATCH * batches) for augment, value in times.items()}


def build_vgg16(size: int):
    import keras
    from keras import layers

    base = keras.applications.VGG16(weights=None, include_top=False, input_shape=(size, size, 3))
    for layer in base.layers:
        layer.trainable = layer.name.startswith("block5")
    inputs = keras.Input((size, size, 3), name="visual")
    features = layers.GlobalAveragePooling2D()(base(inputs))
    hidden = layers.Dense(256, activation="relu")(features)
    outputs = layers.Dense(len(CLASSES), activation="softmax")(hidden)
    model = keras.Model(inputs, outputs)
    model.compile(
        optimizer=keras.optimizers.SGD(1e-3, momentum=0.9), loss="sparse_categorical_crossentropy"
    )
    return model


def training_rates(pairs, size: int, steps: int, rounds: int) -> dict:
    """Samples/s of ``fit`` on one batch held in memory, and of ``fit`` fed by the pipeline,
    ``steps`` steps per ``fit``, the two alternated for ``rounds`` rounds."""
    import tensorflow as tf

    from deepfusenet.data.pipeline import make_paired_dataset

    model = build_vgg16(size)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 255, (BATCH, size, size, 3)).astype(np.float32)
    y = rng.integers(0, len(CLASSES), BATCH).astype(np.int32)
    streamed = make_paired_dataset(
        pairs, size, BATCH, shuffle=True, augment=True, seed=2, repeat=True
    )
    streamed = streamed.map(lambda inputs, label: (inputs["visual"], label))
    datasets = {"in_memory": tf.data.Dataset.from_tensors((x, y)).repeat(), "pipeline": streamed}

    def fit(dataset, count: int) -> None:
        # (shuffle=False: the pipeline shuffles itself; Keras warns that it ignores True)
        model.fit(dataset, steps_per_epoch=count, epochs=1, verbose=0, shuffle=False)

    times = time_alternating(
        {name: (lambda d=dataset: fit(d, steps)) for name, dataset in datasets.items()},
        min_rounds=rounds,
        warm_up={name: (lambda d=dataset: fit(d, 1)) for name, dataset in datasets.items()},
    )
    return {name: rates(value, BATCH * steps) for name, value in times.items()}


def report_throughput(pairs, size: int, steps: int, batches: int, rounds: int) -> None:
    pipeline_only = pipeline_rates(pairs, size, batches, rounds)
    print(
        f"pipeline: {batches} batches of {BATCH} per round, augmented and plain alternated, "
        f"{rounds} rounds"
    )
    measures = {
        "pipeline, thesis augmentation (pairs)": pipeline_only[True],
        "pipeline, no augmentation (pairs)": pipeline_only[False],
    }
    training = training_rates(pairs, size, steps, rounds)
    print(
        f"training: {steps} steps of {BATCH} per fit, in-memory and pipeline-fed alternated, "
        f"{rounds} rounds (load average {os.getloadavg()[0]:.1f})"
    )
    measures["VGG16 training, batch in memory (samples)"] = training["in_memory"]
    measures["VGG16 training, fed by the pipeline (samples)"] = training["pipeline"]
    for name, measure in measures.items():
        print(
            f"{name:47s} {measure['rate']:8.2f} /s wall, "
            f"{1000 * measure['cpu_per_item']:8.1f} CPU ms each"
        )
    pipeline = measures["pipeline, thesis augmentation (pairs)"]
    model = training["in_memory"]
    print(
        f"pipeline pairs/s / training samples/s = {pipeline['rate'] / model['rate']:.1f} (wall); "
        f"CPU per training sample / CPU per pair = "
        f"{model['cpu_per_item'] / pipeline['cpu_per_item']:.1f}"
    )
    print("  (a two-stream DeepFuseNet runs two VGG16 passes per pair: about twice this headroom)")
    fed = training["pipeline"]
    # rate ratio = time ratio inverted: from-memory seconds over pipeline-fed seconds, per round
    wall = describe_ratio(model["times"].wall_s, fed["times"].wall_s)
    cpu = describe_ratio(fed["times"].cpu_s, model["times"].cpu_s)
    print(
        f"training fed by the pipeline / from memory: wall rate {wall}, CPU per sample {cpu} "
        "(1.0: no cost)"
    )


def report_memory(root: Path, small: int, large: int, size: int) -> None:
    baseline = run_child("idle", root, small, size)
    print(f"TensorFlow imported, nothing loaded: RSS {baseline['peak_mb']:.0f} MB")
    results = {}
    for n_pairs in (small, large):
        for mode in ("pipeline", "thesis"):
            need_mb = (
                2 * n_pairs * size * size * 3 * (8 + 1) / 2**20
            )  # float64 arrays + uint8 lists
            if mode == "thesis" and available_mb() < need_mb + 1024:
                print(
                    f"{mode} {n_pairs} pairs: skipped, needs ~{need_mb:.0f} MB, {available_mb():.0f} free"
                )
                continue
            result = run_child(mode, root, n_pairs, size)
            results[(mode, n_pairs)] = result
            print(
                f"{mode:8s} {n_pairs:5d} pairs: loading added {result['added_mb']:7.0f} MB, "
                f"peak RSS {result['peak_mb']:7.0f} MB, {result['seconds']:5.1f} s"
            )
    for mode in ("pipeline", "thesis"):
        if (mode, small) in results and (mode, large) in results:
            added = [results[(mode, n)]["added_mb"] for n in (small, large)]
            peaks = [results[(mode, n)]["peak_mb"] for n in (small, large)]
            print(
                f"{mode}: {large} vs {small} pairs: memory added {added[1]:.0f} vs {added[0]:.0f} "
                f"MB, peak RSS ratio {peaks[1] / peaks[0]:.2f}"
            )
    if ("pipeline", large) in results and ("thesis", large) in results:
        thesis, ours = results[("thesis", large)], results[("pipeline", large)]
        print(
            f"at {large} pairs, thesis loader / pipeline: peak RSS "
            f"{thesis['peak_mb'] / ours['peak_mb']:.1f}x, memory added "
            f"{thesis['added_mb'] / max(ours['added_mb'], 1.0):.1f}x"
        )


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs=2, default=(200, 2000), help="pairs, two sizes")
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument(
        "--steps",
        type=int,
        default=MIN_TRAINING_STEPS,
        help=f"training steps per timed fit (>= {MIN_TRAINING_STEPS})",
    )
    parser.add_argument("--batches", type=int, default=20, help="pipeline batches of 16 per round")
    parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per comparison")
    args = parser.parse_args()
    if args.steps < MIN_TRAINING_STEPS:
        parser.error(
            f"--steps {args.steps}: time at least {MIN_TRAINING_STEPS} training steps per fit, "
            "or the ratio is within the noise of one call"
        )
    if args.rounds < 1 or args.batches < 1:
        parser.error(f"--rounds and --batches must be >= 1, got {args.rounds}, {args.batches}")
    small, large = args.sizes
    print(
        f"# bench_pipeline: {args.image_size} px, batch {BATCH}, {os.cpu_count()} CPU cores, "
        f"load average (1, 5, 15 min) {os.getloadavg()}"
    )
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        generate(root, large, args.image_size)
        print(f"generated {large} pairs in {time.perf_counter() - start:.1f} s")
        from deepfusenet.data.dataset import discover

        start = time.perf_counter()
        pairs = discover(root).splits["train"]
        print(f"discover (headers only): {len(pairs)} pairs in {time.perf_counter() - start:.1f} s")
        print("\n## 1. throughput (alternating rounds, same process)")
        report_throughput(pairs, args.image_size, args.steps, args.batches, args.rounds)
        print("\n## 2. memory, one subprocess each (TensorFlow imported in every one)")
        report_memory(root, small, large, args.image_size)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
