"""Benchmark: the kit's MNDVI + TRF path against a vectorised transcription of the MATLAB steps.

    python tests/bench/bench_preprocessing.py [--repeats N] [--rounds R]

One core (BLAS/OpenCV threads set to 1 before NumPy and OpenCV load). A synthetic 640x480
visual + thermal pair (cold sky, cool leaves, hot pavement, noise). Prints, measured in this run:

- frames/s of ``mndvi_mask`` and of ``trf_details`` (both masks in one call) against a vectorised
  NumPy/SciPy transcription of the MATLAB steps of vegdetect_IRR.m (what MATLAB itself would run:
  elementwise index, histcounts + graythresh, imopen, multithresh, bwlabel, each step once, the
  MNDVI mask reused by TRF), their ratios, and how many pixels the two sides' masks differ on;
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

from scipy import ndimage  # noqa: E402

from preprocessing.genetic import clustering_cost_histogram  # noqa: E402
from preprocessing.thermal import histogram  # noqa: E402
from preprocessing.trf import mndvi_mask, trf_details  # noqa: E402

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


# --- vectorised NumPy transcription of the MATLAB steps (vegdetect_IRR.m, A.7-A.8) ------------
# What MATLAB itself runs, each step once, with NumPy/SciPy standing in for its built-ins:
# elementwise index (irCompare), histcounts + graythresh (Otsu over the histogram, vectorised),
# imopen(bw, ones(3)), imhist + multithresh(ir, 2) (every pair of levels scored at once), the
# band test, bwlabel + keeping the labels that hold a seed (bwselect / imreconstruct), and the
# final and + imopen. It computes the MNDVI mask once and reuses it for TRF, as the kit does.
OPENING = np.ones((3, 3), bool)


def _otsu_level(counts: np.ndarray) -> int:
    """graythresh on a histogram: the last bin of the lower class (between-class variance max)."""
    p = counts / counts.sum()
    omega = np.cumsum(p)
    mu = np.cumsum(p * np.arange(p.size))
    with np.errstate(invalid="ignore", divide="ignore"):
        between = (mu[-1] * omega - mu) ** 2 / (omega * (1.0 - omega))
    return int(np.nanargmax(between[:-1]))


def _multithresh_two(counts: np.ndarray) -> tuple[int, int]:
    """multithresh(ir, 2) on a histogram: every pair of levels (k1 < k2) scored at once."""
    p = counts / counts.sum()
    levels = np.arange(p.size)
    w = np.cumsum(p)
    m = np.cumsum(p * levels)
    k1, k2 = np.triu_indices(p.size - 1, 1)
    w0, w1, w2 = w[k1], w[k2] - w[k1], 1.0 - w[k2]
    m0, m1, m2 = m[k1], m[k2] - m[k1], m[-1] - m[k2]
    with np.errstate(invalid="ignore", divide="ignore"):
        between = m0**2 / w0 + m1**2 / w1 + m2**2 / w2
    between[(w0 == 0) | (w1 == 0) | (w2 == 0)] = -np.inf
    best = int(np.argmax(between))
    return int(k1[best]), int(k2[best])


def matlab_index_mask(visual: np.ndarray, thermal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """irCompare with graythresh: (index (H, W) float64, MNDVI mask before the opening)."""
    red = visual[:, :, 0].astype(np.float64)
    ir = thermal.astype(np.float64)
    total = ir + red
    index = np.divide(ir - red, total, out=np.zeros_like(total), where=total != 0)
    counts, edges = np.histogram(index, bins=256, range=(-1.0, 1.0))
    return index, index > edges[_otsu_level(counts) + 1]


def matlab_mndvi_mask(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """The MNDVI mask: irCompare, graythresh, imopen(bw, ones(3))."""
    _, raw = matlab_index_mask(visual, thermal)
    return ndimage.binary_opening(raw, OPENING)


def matlab_trf_masks(visual: np.ndarray, thermal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(MNDVI mask, TRF mask) of a day frame, each step once (see the section comment)."""
    colour = matlab_mndvi_mask(visual, thermal)
    counts = np.bincount(thermal.ravel(), minlength=256)  # imhist of a uint8 frame
    low, high = _multithresh_two(counts)  # the day band: the middle of three thermal classes
    band = (thermal > low) & (thermal <= high)
    labels, _ = ndimage.label(band, structure=OPENING)  # 8-connected components
    seeded = np.zeros(labels.max() + 1, bool)
    seeded[labels[colour & band]] = True
    seeded[0] = False
    return colour, ndimage.binary_opening(colour & seeded[labels], OPENING)


def _matlab_clustering_cost(values, centres) -> float:
    """ClusteringCost2.m as written: ``sum_i min_k |x_i - m_k|`` over every pixel (the reference
    the histogram cost must equal)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = np.asarray(centres, dtype=np.float64).ravel()
    return float(np.abs(x[:, None] - m[None, :]).min(axis=1).sum())


def _rate(function, repeats: int) -> float:
    function()  # warm-up
    started = time.perf_counter()
    for _ in range(repeats):
        function()
    return repeats / (time.perf_counter() - started)


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30, help="frames timed per side and round")
    parser.add_argument("--rounds", type=int, default=5, help="alternating kit/baseline rounds")
    args = parser.parse_args()
    visual, thermal = synthetic_pair()

    # One trf_details call yields both masks (TRF starts from the MNDVI mask), and one
    # matlab_trf_masks call too: each step counted once on both sides. Kit and transcription
    # alternate, round by round, so that a change of machine load hits both.
    pairs = {
        "MNDVI mask": (
            lambda: mndvi_mask(visual, thermal),
            lambda: matlab_mndvi_mask(visual, thermal),
        ),
        "MNDVI + TRF (one call)": (
            lambda: trf_details(visual, thermal, time_of_day="day"),
            lambda: matlab_trf_masks(visual, thermal),
        ),
    }
    rates = {name: ([], []) for name in pairs}
    for _ in range(args.rounds):
        for name, (kit, transcription) in pairs.items():
            rates[name][0].append(_rate(kit, args.repeats))
            rates[name][1].append(_rate(transcription, args.repeats))
    result = trf_details(visual, thermal, time_of_day="day")
    colour, fused = matlab_trf_masks(visual, thermal)

    print(f"640x480 pair, one core; {args.rounds} alternating rounds of {args.repeats} frames "
          "per side, medians, in this run")  # fmt: skip
    print("  baseline: vectorised NumPy/SciPy transcription of the MATLAB steps (vegdetect_IRR.m)")
    for name, (kit, transcription) in rates.items():
        ratios = sorted(k / t for k, t in zip(kit, transcription, strict=True))
        print(f"  {name:23s} kit {np.median(kit):7.1f} frames/s   transcription "
              f"{np.median(transcription):7.1f}   ratio {np.median(ratios):5.2f}x (rounds "
              f"{ratios[0]:.2f}-{ratios[-1]:.2f}x)")  # fmt: skip
    print(f"  masks differ on {np.count_nonzero(colour != result.mndvi_mask)} (MNDVI) and "
          f"{np.count_nonzero(fused != result.mask)} (TRF) of {colour.size} pixels")  # fmt: skip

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
