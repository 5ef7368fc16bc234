"""Benchmark: O-D unwrapping with cached maps vs maps recomputed per frame vs a per-pixel Python
transcription (the straight MATLAB-style loop).

Run: ``python tests/bench/bench_omni.py`` (not collected by pytest). Prints frames/s of each
variant measured in this run and their ratios; never passes or fails on absolute times.
Sizes: a 640 x 480 donut (the sample's O-D frames) unwrapped to the dissertation's 181 x 1760
panorama; measured with OpenCV on one thread (per core) and on its default thread count.
"""

from __future__ import annotations

import math
import os
import time

import cv2
import numpy as np

from preprocessing import omni

DONUT_HW = (480, 640)
PANO_HW = omni.PANORAMA_SHAPE
CENTER, R_INNER, R_OUTER = (319.5, 239.5), 50.0, 230.0


def frames_per_second(function, frames: np.ndarray, min_seconds: float = 1.0) -> float:
    """Run ``function`` over ``frames`` repeatedly for at least ``min_seconds``; frames/s."""
    done, start = 0, time.perf_counter()
    while True:
        for frame in frames:
            function(frame)
        done += len(frames)
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return done / elapsed


def per_pixel_unwrap(image: np.ndarray, rows: int) -> np.ndarray:
    """Straight transcription: for every panorama pixel, compute (r, theta), sample bilinearly."""
    height, width = PANO_HW
    out = np.zeros((rows, width) + image.shape[2:], dtype=image.dtype)
    for i in range(rows):
        radius = R_OUTER - (R_OUTER - R_INNER) * i / (height - 1)
        for j in range(width):
            theta = 2 * math.pi * j / width
            x = CENTER[0] + radius * math.cos(theta)
            y = CENTER[1] - radius * math.sin(theta)
            x0, y0 = int(x), int(y)
            fx, fy = x - x0, y - y0
            out[i, j] = (
                image[y0, x0] * (1 - fx) * (1 - fy)
                + image[y0, x0 + 1] * fx * (1 - fy)
                + image[y0 + 1, x0] * (1 - fx) * fy
                + image[y0 + 1, x0 + 1] * fx * fy
            )
    return out


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    default_threads = cv2.getNumThreads()
    print(f"donut {DONUT_HW[1]}x{DONUT_HW[0]} (w x h) -> panorama {PANO_HW[0]}x{PANO_HW[1]} "
          f"(rows x cols), OpenCV {cv2.__version__}, load average {os.getloadavg()[0]:.1f} "
          f"on {os.cpu_count()} CPUs")  # fmt: skip
    for threads in sorted({1, default_threads}):
        cv2.setNumThreads(threads)
        print(f"\n=== OpenCV threads: {threads} ===")
        run(threads)


def run(threads: int) -> None:
    rng = np.random.default_rng(0)
    maps = omni.unwrap_maps(CENTER, R_INNER, R_OUTER, PANO_HW)
    fixed = omni.fixed_point_maps(maps)
    start = time.perf_counter()
    for _ in range(20):
        omni.unwrap_maps(CENTER, R_INNER, R_OUTER, PANO_HW)
    map_ms = (time.perf_counter() - start) / 20 * 1e3
    print(f"computing the maps once: {map_ms:.2f} ms")
    for label, channels in (("grey (thermal)", 1), ("RGB (colour)", 3)):
        shape = DONUT_HW if channels == 1 else (*DONUT_HW, channels)
        frames = rng.integers(0, 256, (8, *shape), dtype=np.uint8)
        cached = frames_per_second(lambda f: omni.unwrap(f, maps), frames)
        cached_fixed = frames_per_second(lambda f: omni.unwrap(f, fixed), frames)
        if threads != 1:
            print(f"\n{label}: cached float {cached:.1f}, fixed-point {cached_fixed:.1f} frames/s")
            continue
        recomputed = frames_per_second(
            lambda f: omni.unwrap(f, omni.unwrap_maps(CENTER, R_INNER, R_OUTER, PANO_HW)),
            frames,
        )
        rows = 4  # the loop is far too slow for whole panoramas: time 4 rows, scale up
        start = time.perf_counter()
        per_pixel_unwrap(frames[0], rows)
        loop_fps = 1.0 / ((time.perf_counter() - start) * PANO_HW[0] / rows)
        print(f"\n{label}:")
        print(f"  cached float maps        {cached:9.1f} frames/s")
        print(f"  cached fixed-point maps  {cached_fixed:9.1f} frames/s "
              f"({cached_fixed / cached:.2f}x float maps)")  # fmt: skip
        print(f"  maps recomputed / frame  {recomputed:9.1f} frames/s "
              f"(cached is {cached / recomputed:.1f}x faster)")  # fmt: skip
        print(f"  per-pixel Python loop    {loop_fps:9.3f} frames/s "
              f"(cached is {cached / loop_fps:,.0f}x faster; timed on {rows} rows)")  # fmt: skip
        ok = max(cached, cached_fixed) >= 500
        print(f"  target >= 500 frames/s with cached maps: {'met' if ok else 'NOT met'}")


if __name__ == "__main__":
    main()
