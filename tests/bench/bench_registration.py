"""Benchmark: visual-thermal registration on real pairs warped by known transforms, beside two
baselines run the same way, its speed, and what it gives TRF on the generator's scenes.

Run: ``python tests/bench/bench_registration.py [--shared ../shared] [--pairs N]`` (not collected by
pytest). Prints, per data set and method, the success rate (trustworthy and mean corner error
< 3 px), the median error and the time per pair, measured in this run; never passes or fails on
absolute numbers.

- RoadScene (40 colour + LWIR pairs, aligned by their authors) and CWFID (20 red / NIR
  composites: R == B == red, G == NIR; the visual frame is the red band alone), each resized to
  640 x 480; every pair twice, thermal as is and inverted (night-like polarity), warped by a
  random similarity (rotation +-10 degrees, scale 0.9-1.1, shifts +-30 px, about the centre;
  borders reflected), seed 0.
- Errors against two references: the data set's own alignment (identity), and **consistency**:
  our estimate on the unwarped pair composed with the known warp. RoadScene's alignment is itself
  off by a few pixels on many pairs (edge overlays show it), so the first measures the data set as
  much as the method; the second measures how well the known warp is recovered.
- Methods: ours (``register_pair``, similarity, default options: ``max_side`` 640), ours fast
  (``max_side=320``, ECC iterations (15, 8, 6), orientation polish 3), plain intensity ECC (``cv2.findTransformECC`` on the grey frames,
  affine, from identity) and ORB features + RANSAC (``cv2.estimateAffinePartial2D``).
- Time: one core (``cv2.setNumThreads(1)``), median CPU seconds per pair (``time.process_time``,
  so other processes on a shared machine do not inflate it), with ratios to intensity ECC
  measured in the same run.
- TRF: the preprocessing CLI's TRF (TPR / FPR pooled) on generated scenes (plants18, by day)
  misregistered by a fixed rig (shift up to 12 px, rotation up to 3 degrees), before and after
  ``--registration``, beside the same scenes rendered without misregistration; and on the
  generator's own sample scenes (misregistered per frame, up to 3 px and 1 degree) before and
  after per-frame registration.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from preprocessing.image_io import read_thermal, read_visual  # noqa: E402
from preprocessing.planar_transforms import mean_corner_error  # noqa: E402
from preprocessing.registration import RegistrationOptions, register_pair  # noqa: E402

SHAPE = (480, 640)
SUCCESS_PX = 3.0
FAST = RegistrationOptions(max_side=320, iterations=(15, 8, 6), orientation_iterations=3)
"""The speed setting: half the resolution, fewer ECC iterations."""


def random_similarity(rng: np.random.Generator) -> np.ndarray:
    height, width = SHAPE
    centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    matrix = np.vstack([cv2.getRotationMatrix2D(centre, rng.uniform(-10, 10),
                                                rng.uniform(0.9, 1.1)), (0, 0, 1.0)])  # fmt: skip
    matrix[:2, 2] += rng.uniform(-30, 30, 2)
    return matrix


def seen_by_thermal(thermal: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """``thermal(x) = aligned(truth x)``: the frame a camera ``truth`` away would see."""
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    return cv2.warpPerspective(thermal, truth, (SHAPE[1], SHAPE[0]), flags=flags,
                               borderMode=cv2.BORDER_REFLECT_101)  # fmt: skip


def ours(options: RegistrationOptions):
    def estimate(visual, thermal):
        result = register_pair(visual, thermal, "similarity", options)
        return result.matrix if result.trustworthy else None

    return estimate


def intensity_ecc(visual, thermal):
    grey = (
        cv2.cvtColor(visual, cv2.COLOR_RGB2GRAY).astype(np.float32) if visual.ndim == 3 else visual
    )
    warp = np.eye(2, 3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-5)
    try:
        _, warp = cv2.findTransformECC(grey.astype(np.float32), thermal.astype(np.float32), warp,
                                       cv2.MOTION_AFFINE, criteria, None, 5)  # fmt: skip
    except cv2.error:
        return None
    return np.linalg.inv(np.vstack([warp.astype(np.float64), (0, 0, 1.0)]))


_ORB = cv2.ORB_create(nfeatures=2000)
_MATCHER = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)


def orb_ransac(visual, thermal):
    grey = cv2.cvtColor(visual, cv2.COLOR_RGB2GRAY) if visual.ndim == 3 else visual
    keys_v, desc_v = _ORB.detectAndCompute(np.clip(grey, 0, 255).astype(np.uint8), None)
    keys_t, desc_t = _ORB.detectAndCompute(np.clip(thermal, 0, 255).astype(np.uint8), None)
    if desc_v is None or desc_t is None:
        return None
    matches = _MATCHER.match(desc_t, desc_v)
    if len(matches) < 6:
        return None
    source = np.float32([keys_t[m.queryIdx].pt for m in matches])
    target = np.float32([keys_v[m.trainIdx].pt for m in matches])
    matrix, inliers = cv2.estimateAffinePartial2D(source, target, method=cv2.RANSAC,
                                                  ransacReprojThreshold=3.0)  # fmt: skip
    if matrix is None or inliers is None or inliers.sum() < 6:
        return None
    return np.vstack([matrix.astype(np.float64), (0, 0, 1.0)])


METHODS = {
    "ours (max_side 640)": ours(RegistrationOptions()),
    "ours (max_side 320, fast)": ours(FAST),
    "intensity ECC": intensity_ecc,
    "ORB + RANSAC": orb_ransac,
}


def roadscene(shared: Path, limit: int):
    root = shared / "data" / "roadscene"
    for path in sorted((root / "visible").glob("*.jpg"))[:limit]:
        visual = cv2.resize(read_visual(path), (SHAPE[1], SHAPE[0]), interpolation=cv2.INTER_AREA)
        thermal = read_thermal(root / "infrared" / path.name)
        yield (
            path.stem,
            visual,
            cv2.resize(thermal, (SHAPE[1], SHAPE[0]), interpolation=cv2.INTER_AREA),
        )


def cwfid(shared: Path, limit: int):
    for path in sorted((shared / "data" / "cwfid" / "images").glob("*_image.png"))[:limit]:
        image = cv2.resize(read_visual(path), (SHAPE[1], SHAPE[0]), interpolation=cv2.INTER_AREA)
        yield path.stem, image[:, :, 0].astype(np.float32), image[:, :, 1].astype(np.float32)


def trial_set(pairs, rng):
    """(name, visual, aligned thermal, warped thermal, truth) for both polarities of each pair."""
    for name, visual, thermal in pairs:
        for polarity in ("as is", "inverted"):
            aligned = thermal if polarity == "as is" else 255.0 - thermal
            truth = random_similarity(rng)
            yield f"{name} {polarity}", visual, aligned, seen_by_thermal(aligned, truth), truth


def run_registration(label: str, pairs) -> dict:
    rng = np.random.default_rng(0)
    rows = {name: {"dataset": [], "consistency": [], "seconds": []} for name in METHODS}
    reference = ours(RegistrationOptions())
    for _, visual, aligned, warped, truth in trial_set(pairs, rng):
        own = reference(visual, aligned)  # the estimate on the unwarped pair
        for name, method in METHODS.items():
            start = time.process_time()  # CPU time of this one thread: fair on a busy machine
            estimate = method(visual, warped)
            rows[name]["seconds"].append(time.process_time() - start)
            for key, target in (
                ("dataset", truth),
                ("consistency", None if own is None else own @ truth),
            ):
                error = (
                    np.inf
                    if estimate is None or target is None
                    else mean_corner_error(estimate, target, SHAPE)
                )
                rows[name][key].append(error)
    ecc_seconds = float(np.median(rows["intensity ECC"]["seconds"]))
    print(
        f"\n{label}: {len(rows['intensity ECC']['seconds'])} trials (pairs x 2 polarities), 640 x 480, one core"
    )
    print(f"{'method':26s} {'success vs data set':>20s} {'median px':>10s} {'success consistency':>20s}"
          f" {'median px':>10s} {'CPU ms':>8s} {'x ECC':>6s}")  # fmt: skip
    summary = {}
    for name, row in rows.items():
        dataset, consistency = np.array(row["dataset"]), np.array(row["consistency"])
        seconds = float(np.median(row["seconds"]))
        summary[name] = {
            "success_dataset": float(np.mean(dataset < SUCCESS_PX)),
            "median_dataset_px": float(np.median(dataset)),
            "success_consistency": float(np.mean(consistency < SUCCESS_PX)),
            "median_consistency_px": float(np.median(consistency)),
            "ms_per_pair": 1e3 * seconds,
        }
        s = summary[name]
        print(f"{name:26s} {s['success_dataset']:>19.1%} {s['median_dataset_px']:>10.2f} "
              f"{s['success_consistency']:>19.1%} {s['median_consistency_px']:>10.2f} "
              f"{s['ms_per_pair']:>8.1f} {seconds / ecc_seconds:>6.2f}")  # fmt: skip
    return summary


def _trf_metrics(folder: Path, out: Path, *extra: str) -> dict:
    from preprocessing.__main__ import main as preprocessing_main

    argv = ["--visual", str(folder / "visual"), "--ir", str(folder / "ir"), "--masks",
            str(folder / "masks"), "--out", str(out), "--methods", "trf", "--quiet",
            "--max-histograms", "0", *extra]  # fmt: skip
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        code = preprocessing_main(argv)
    if code != 0:
        raise RuntimeError(f"preprocessing CLI failed on {folder}")
    return json.loads((out / "metrics.json").read_text())["methods"]["trf"]["pooled"]


def _quietly(main, argv) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def run_trf(n_scenes: int) -> None:
    from plants18.generate import generate_sample
    from plants18.scene_layout import vegetation_mask
    from plants18.thermal_camera import ThermalCamera
    from preprocessing.register import main as register_main
    from preprocessing.scene_io import write_png
    from tests.preprocessing.registration_cases import generator_pair

    with tempfile.TemporaryDirectory() as temporary:
        root = Path(temporary)
        cameras = {
            "misregistered": ThermalCamera(max_shift_px=12.0, max_rotation_deg=3.0),
            "aligned": ThermalCamera(max_shift_px=0.0, max_rotation_deg=0.0),
        }
        for kind, camera in cameras.items():
            for seed in range(n_scenes):
                visual, thermal, _, labels = generator_pair(seed, 3, "day", camera)
                write_png(root / kind / "visual" / f"s{seed}.png", visual)
                write_png(
                    root / kind / "ir" / f"s{seed}.png", np.clip(thermal, 0, 255).astype(np.uint8)
                )
                write_png(
                    root / kind / "masks" / f"s{seed}.png",
                    vegetation_mask(labels).astype(np.uint8) * 255,
                )
        rig = root / "misregistered"
        code = _quietly(register_main, ["--visual", str(rig / "visual"), "--ir", str(rig / "ir"),
                                        "--out", str(root / "reg.json"), "--quiet"])  # fmt: skip
        rows = {"fixed rig, misregistered (12 px, 3 deg)": _trf_metrics(rig, root / "t1")}
        if code == 0:
            rows["  after --registration (rig)"] = _trf_metrics(
                rig, root / "t2", "--registration", str(root / "reg.json")
            )
        rows["  same scenes, not misregistered"] = _trf_metrics(root / "aligned", root / "t3")
        sample = generate_sample(root / "sample", train=1, val=1, test=1, n_scenes=n_scenes,
                                 n_donuts=0, time_of_day="day", seed=0)  # fmt: skip
        scenes = sample / "scenes"
        code = _quietly(register_main, ["--visual", str(scenes / "visual"), "--ir", str(scenes / "ir"),
                                        "--per-frame", "--out", str(root / "sample_reg.json"),
                                        "--quiet"])  # fmt: skip
        rows["generator sample (per-frame misregistration)"] = _trf_metrics(scenes, root / "t4")
        if code == 0:
            rows["  after --registration (per frame)"] = _trf_metrics(
                scenes, root / "t5", "--registration", str(root / "sample_reg.json")
            )
        else:
            rows["  registration refused (exit 1)"] = {}
    print(f"\nTRF (preprocessing CLI, pooled over {n_scenes} day scenes each)")
    for name, pooled in rows.items():
        if pooled:
            print(
                f"{name:48s} TPR {pooled['tpr']:.4f}  FPR {pooled['fpr']:.4f}  IoU {pooled['iou']:.4f}"
            )
        else:
            print(name)


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--shared", type=Path, default=REPO.parent / "shared")
    parser.add_argument("--pairs", type=int, default=40, help="pairs per data set (at most)")
    parser.add_argument("--trf-scenes", type=int, default=6)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"OpenCV {cv2.__version__}, cv2 threads {cv2.getNumThreads()}")
    run_registration("RoadScene colour + LWIR", list(roadscene(args.shared, args.pairs)))
    run_registration("CWFID red / NIR", list(cwfid(args.shared, args.pairs)))
    run_trf(args.trf_scenes)


if __name__ == "__main__":
    main()
