"""Benchmark: the vectorised MNDVI + TRF path against a straight transcription of the MATLAB logic.

    python tests/bench/bench_preprocessing.py [--repeats N]

One core (BLAS/OpenCV threads set to 1 before NumPy and OpenCV load). A synthetic 640x480
visual + thermal pair (cold sky, cool leaves, hot pavement, noise). Prints, measured in this run:

- frames/s of ``mndvi_mask`` and ``trf_mask`` (the fast path) and of the transcription (per-pixel
  loops for the index, the threshold search, the band test and a stack flood fill, as the MATLAB
  of A.7-A.10 is written), and their ratio;
- time per cost evaluation of the genetic search: histogram cost (O(bins)) against the
  pixel-wise ClusteringCost2.m cost (pdist2 over every pixel, vectorised as MATLAB does), single
  and batched over a population, and their ratio; and a check that both give the same cost.

Ratios only; absolute times depend on the machine.
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_variable] = "1"

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from preprocessing.genetic import clustering_cost_histogram  # noqa: E402
from preprocessing.thermal import histogram  # noqa: E402
from preprocessing.trf import mndvi_mask, trf_details, trf_mask  # noqa: E402

cv2.setNumThreads(1)
HEIGHT, WIDTH = 480, 640


def synthetic_pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(visual (480, 640, 3) uint8 RGB, thermal (480, 640) uint8) of a day scene."""
    rng = np.random.default_rng(seed)
    visual = np.empty((HEIGHT, WIDTH, 3), np.float32)
    thermal = np.empty((HEIGHT, WIDTH), np.float32)
    visual[:] = (150, 145, 140)  # pavement
    thermal[:] = 200
    visual[:120] = (150, 190, 240)  # sky
    thermal[:120] = 40
    yy, xx = np.mgrid[:HEIGHT, :WIDTH]
    for cy, cx, r in ((200, 120, 70), (260, 420, 90), (380, 250, 60)):
        leaves = (yy - cy) ** 2 + (xx - cx) ** 2 < r**2
        visual[leaves] = (40, 130, 45)
        thermal[leaves] = 130
    visual += rng.normal(0, 8, visual.shape)
    thermal += rng.normal(0, 6, thermal.shape)
    return np.clip(visual, 0, 255).astype(np.uint8), np.clip(thermal, 0, 255).astype(np.uint8)


# --- straight transcription of the MATLAB logic (per-pixel loops), for the ratio only ----------


def matlab_mndvi_mask(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """Per-pixel MNDVI, an Otsu threshold found by looping over levels and pixels, per-pixel test."""
    height, width = thermal.shape
    index = [[0.0] * width for _ in range(height)]
    for row in range(height):
        for col in range(width):
            red = float(visual[row, col, 0])
            ir = float(thermal[row, col])
            total = ir + red
            index[row][col] = (ir - red) / total if total != 0 else 0.0
    counts = [0] * 256
    for row in range(height):
        for col in range(width):
            counts[min(255, int((index[row][col] + 1.0) * 128.0))] += 1
    threshold = _matlab_otsu(counts) / 128.0 - 1.0
    mask = np.zeros((height, width), bool)
    for row in range(height):
        for col in range(width):
            mask[row, col] = index[row][col] > threshold
    return mask


def _matlab_clustering_cost(values, centres) -> float:
    """ClusteringCost2.m as written: ``sum_i min_k |x_i - m_k|`` over every pixel (the reference
    the histogram cost must equal)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = np.asarray(centres, dtype=np.float64).ravel()
    return float(np.abs(x[:, None] - m[None, :]).min(axis=1).sum())


def _matlab_otsu(counts: list[int]) -> float:
    total = sum(counts)
    best, best_level = -1.0, 0
    for level in range(255):
        w0 = sum(counts[: level + 1])
        w1 = total - w0
        if w0 == 0 or w1 == 0:
            continue
        m0 = sum(i * counts[i] for i in range(level + 1)) / w0
        m1 = sum(i * counts[i] for i in range(level + 1, 256)) / w1
        between = w0 * w1 * (m0 - m1) ** 2
        if between > best:
            best, best_level = between, level
    return best_level + 1.0


def matlab_trf_mask(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """MNDVI mask, a thermal band by per-pixel test, flood fill from seeds with a Python stack."""
    colour = matlab_mndvi_mask(visual, thermal)
    height, width = thermal.shape
    counts = [0] * 256
    for row in range(height):
        for col in range(width):
            counts[int(thermal[row, col])] += 1
    split = _matlab_otsu(counts)
    band = np.zeros((height, width), bool)
    for row in range(height):
        for col in range(width):
            band[row, col] = thermal[row, col] < split
    grown = np.zeros((height, width), bool)
    for row in range(height):
        for col in range(width):
            if colour[row, col] and band[row, col] and not grown[row, col]:
                stack = [(row, col)]
                grown[row, col] = True
                while stack:
                    r, c = stack.pop()
                    for dr in (-1, 0, 1):
                        for dc in (-1, 0, 1):
                            rr, cc = r + dr, c + dc
                            inside = 0 <= rr < height and 0 <= cc < width
                            if inside and band[rr, cc] and not grown[rr, cc]:
                                grown[rr, cc] = True
                                stack.append((rr, cc))
    out = np.zeros((height, width), bool)
    for row in range(height):
        for col in range(width):
            out[row, col] = colour[row, col] and grown[row, col]
    return out


def _rate(function, repeats: int) -> float:
    function()  # warm-up
    started = time.perf_counter()
    for _ in range(repeats):
        function()
    return repeats / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50, help="frames timed for the fast path")
    args = parser.parse_args()
    visual, thermal = synthetic_pair()

    fast_mndvi = _rate(lambda: mndvi_mask(visual, thermal), args.repeats)
    fast_trf = _rate(lambda: trf_mask(visual, thermal, time_of_day="day"), args.repeats)
    # One trf_details call yields both masks (TRF starts from the MNDVI mask).
    fast_both = _rate(lambda: trf_details(visual, thermal, time_of_day="day"), args.repeats)
    started = time.perf_counter()
    matlab_mndvi_mask(visual, thermal)
    slow_mndvi = 1.0 / (time.perf_counter() - started)
    started = time.perf_counter()
    matlab_trf_mask(visual, thermal)
    slow_trf = 1.0 / (time.perf_counter() - started)
    slow_both = 1.0 / (1.0 / slow_mndvi + 1.0 / slow_trf)

    print(f"640x480 pair, one core; fast path timed over {args.repeats} frames")
    print(f"  MNDVI mask        fast {fast_mndvi:8.1f} frames/s   transcription {slow_mndvi:6.3f}")
    print(f"  TRF mask          fast {fast_trf:8.1f} frames/s   transcription {slow_trf:6.3f}")
    print(
        f"  MNDVI + TRF (one trf_details call) fast {fast_both:8.1f} frames/s   transcription {slow_both:6.3f}"
        f"   ratio {fast_both / slow_both:8.0f}x"
    )

    counts, edges = histogram(thermal)
    levels = 0.5 * (edges[:-1] + edges[1:])
    centres = np.array([40.2, 130.7, 200.1])
    population = np.random.default_rng(1).uniform(0, 255, (45, 3))
    same = float(clustering_cost_histogram(counts, levels, centres))
    reference = _matlab_clustering_cost(thermal, centres)
    hist_single = _rate(lambda: clustering_cost_histogram(counts, levels, centres), 2000)
    hist_batched = 45 * _rate(lambda: clustering_cost_histogram(counts, levels, population), 500)
    pixel_single = _rate(lambda: _matlab_clustering_cost(thermal, centres), 20)
    print("genetic search cost, K = 3 centres, 307,200 pixels, 256 bins")
    print(f"  histogram cost {same:.6f} vs pixel-wise {reference:.6f} (rel. diff "
          f"{abs(same - reference) / reference:.1e})")  # fmt: skip
    print(f"  evaluations/s: histogram single {hist_single:10.0f}   batched (45) {hist_batched:10.0f}"
          f"   pixel-wise {pixel_single:8.1f}")  # fmt: skip
    print(f"  ratio histogram/pixel-wise: single {hist_single / pixel_single:8.0f}x   "
          f"batched {hist_batched / pixel_single:8.0f}x")  # fmt: skip


if __name__ == "__main__":
    main()
