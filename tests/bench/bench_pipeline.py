"""Benchmark: the paired tf.data pipeline against the model's training step, and its memory.

Run: ``python tests/bench/bench_pipeline.py`` (about 3-5 minutes on 2 CPU cores; opt-in, not
collected by pytest). It prints, all measured in this run:

1. pipeline throughput at 224 x 224 with the thesis augmentation (pairs/s) against the training
   rate (``fit``) of a VGG16 (``weights=None``, block 5 + a dense head trainable, batch 16) on a
   batch held in memory, and the same model fed by the pipeline (the end-to-end slowdown);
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

CLASSES = ("grass", "non_vegetation", "trees", "vegetation")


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


def timed(run, items: int) -> dict:
    """Run ``run()``; items per wall second, and CPU seconds (all threads) per item.

    On a shared machine the wall-clock rate depends on the other jobs; CPU seconds per item say
    what the work itself costs.
    """
    wall, cpu = time.perf_counter(), time.process_time()
    run()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return {"rate": items / wall, "cpu_per_item": cpu / items}


def pipeline_rate(pairs, size: int, batches: int, augment: bool) -> dict:
    from deepfusenet.data.pipeline import make_paired_dataset

    dataset = make_paired_dataset(
        pairs, size, 16, shuffle=True, augment=augment, seed=1, repeat=True
    )
    iterator = iter(dataset)
    next(iterator)  # warm-up: graph tracing, thread pools

    def consume() -> None:
        for _ in range(batches):
            next(iterator)

    return timed(consume, 16 * batches)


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


def training_rates(pairs, size: int, steps: int) -> dict:
    """Samples/s of ``fit`` on one batch held in memory, and of ``fit`` fed by the pipeline."""
    import tensorflow as tf

    from deepfusenet.data.pipeline import make_paired_dataset

    model = build_vgg16(size)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 255, (16, size, size, 3)).astype(np.float32)
    y = rng.integers(0, len(CLASSES), 16).astype(np.int32)
    streamed = make_paired_dataset(pairs, size, 16, shuffle=True, augment=True, seed=2, repeat=True)
    streamed = streamed.map(lambda inputs, label: (inputs["visual"], label))
    constant = tf.data.Dataset.from_tensors((x, y)).repeat()
    rates = {}
    for name, dataset in (("in_memory", constant), ("pipeline", streamed)):
        model.fit(dataset, steps_per_epoch=1, epochs=1, verbose=0)  # warm-up: tracing, iterator
        rates[name] = timed(
            lambda d=dataset: model.fit(d, steps_per_epoch=steps, epochs=1, verbose=0), 16 * steps
        )
    return rates


def report_throughput(pairs, size: int, steps: int, batches: int) -> None:
    measures = {
        "pipeline, thesis augmentation (pairs)": pipeline_rate(pairs, size, batches, augment=True),
        "pipeline, no augmentation (pairs)": pipeline_rate(pairs, size, batches, augment=False),
    }
    training = training_rates(pairs, size, steps)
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
    print(
        f"training fed by the pipeline / from memory: wall rate {fed['rate'] / model['rate']:.2f}, "
        f"CPU per sample {fed['cpu_per_item'] / model['cpu_per_item']:.2f} (1.0: no cost)"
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
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs=2, default=(200, 2000), help="pairs, two sizes")
    parser.add_argument("--image-size", type=int, default=224)
    parser.add_argument("--steps", type=int, default=2, help="timed training steps per measure")
    parser.add_argument("--batches", type=int, default=20, help="timed pipeline batches of 16")
    args = parser.parse_args()
    small, large = args.sizes
    print(f"# bench_pipeline: {args.image_size} px, batch 16, {os.cpu_count()} CPU cores")
    with tempfile.TemporaryDirectory(prefix="bench_pipeline_") as tmp:
        root = Path(tmp)
        start = time.perf_counter()
        generate(root, large, args.image_size)
        print(f"generated {large} pairs in {time.perf_counter() - start:.1f} s")
        from deepfusenet.data.dataset import discover

        start = time.perf_counter()
        pairs = discover(root).splits["train"]
        print(f"discover (headers only): {len(pairs)} pairs in {time.perf_counter() - start:.1f} s")
        print("\n## 1. throughput (one after the other, same process)")
        report_throughput(pairs, args.image_size, args.steps, args.batches)
        print("\n## 2. memory, one subprocess each (TensorFlow imported in every one)")
        report_memory(root, small, large, args.image_size)


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]))
    else:
        main()
