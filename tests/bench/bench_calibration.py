"""Calibration speed: ``python tests/bench/bench_calibration.py``.

Prints times and ratios measured in this run, never pass/fail:

- ``mei`` (full grid, 4 distortion terms) on ``../shared/data/omnicalib/omni_calib_data.xml``
  for each bundle-adjustment solver (the Schur solver against scipy's MINPACK ``lm``), and
  ``cv2.omnidir.calibrate`` on the same corners (flag ``CALIB_FIX_SKEW``, 200 iterations /
  1e-8, as in ``../shared/README.md``), the three timed in alternating rounds. ``cv2.omnidir``
  is only in OpenCV's contrib wheel, which cannot share an environment with the kit's
  ``opencv-python-headless``; where it is not importable the script says so in one line and
  prints no reference ratio. To time it, run this script in a separate venv::

      python -m venv /tmp/contrib && . /tmp/contrib/bin/activate
      pip install -e . && pip uninstall -y opencv-python-headless
      pip install opencv-contrib-python-headless
      python tests/bench/bench_calibration.py

  (the calibration package needs only numpy, scipy and cv2: ``pip install numpy scipy
  opencv-contrib-python-headless`` with ``PYTHONPATH=.`` is enough for this script);
- ``dsc`` and ``dsc4`` on the simulator's dense set (47 boards) against the 10 ms target. What
  is timed is the fit itself, ``calibrate_dsc`` / ``calibrate_dsc4``: four outer corners per
  view, the rough start, the bundle adjustment and the fit summary (residuals, 3-sigma
  uncertainties); not the held-out error, which the CLI computes afterwards (it refits each
  fold).

Each timing is repeated (the count is printed) after one untimed call; the best and the median
are printed, wall clock and this process's CPU time (``process_time``), which a machine shared
with other jobs inflates less; ratios are of median CPU times with the range of the per-round
ratios. The load average is printed with them.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from alternating_rounds import RoundTimes, describe_ratio, time_alternating  # noqa: E402

from calibration.corner_set import CornerSet  # noqa: E402
from calibration.corners_io import read_corners  # noqa: E402
from calibration.dsc import calibrate_dsc, calibrate_dsc4  # noqa: E402
from calibration.mei_calibration import calibrate_mei  # noqa: E402
from calibration.simulator import THESIS_SETS, simulate_views  # noqa: E402

DSC_TARGET_MS = 10.0
#: Rounds of each timing; the dsc fits take milliseconds, so more of them.
MEI_REPEATS = 7
DSC_REPEATS = 25
#: ``cv2.omnidir.calibrate``'s settings for the reference fit (../shared/README.md).
OMNIDIR_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)


def omnidir_calibrate(corners: CornerSet):
    """``cv2.omnidir.calibrate`` on ``corners`` (Mei model, skew fixed), or None when this
    environment's OpenCV has no ``omnidir`` module (not the contrib build).

    Returns
    -------
    None, or a callable returning ``(rms, K, xi, D, rvecs, tvecs, idx)`` as OpenCV does.
    """
    omnidir = getattr(cv2, "omnidir", None)
    if omnidir is None:
        return None
    object_points = [p.reshape(1, -1, 3).astype(np.float64) for p in corners.object_points]
    image_points = [p.reshape(1, -1, 2).astype(np.float64) for p in corners.image_points]

    def fit():
        return omnidir.calibrate(
            object_points,
            image_points,
            tuple(corners.image_size),
            None,
            None,
            None,
            omnidir.CALIB_FIX_SKEW,
            OMNIDIR_CRITERIA,
        )

    return fit


def timing_text(times: RoundTimes) -> str:
    return (
        f"wall {1000 * times.best_wall_s:6.1f} ms, cpu {1000 * times.best_cpu_s:6.1f} ms best, "
        f"cpu {1000 * times.median_cpu_s:6.1f} ms median of {len(times.cpu_s)}"
    )


def bench_mei_real(xml: Path) -> None:
    corners = read_corners(xml)
    runners = {
        solver: (lambda s=solver: calibrate_mei(corners, solver=s)) for solver in ("schur", "lm")
    }
    reference = omnidir_calibrate(corners)
    if reference is None:
        print(
            f"cv2.omnidir: not importable (cv2 {cv2.__version__} at {Path(cv2.__file__).parent} "
            "has no contrib modules): no reference timing, no ratio; run this script in a venv "
            "with opencv-contrib-python-headless instead (see this file's docstring)"
        )
    else:
        runners["cv2.omnidir"] = reference
    times = time_alternating(runners, min_rounds=MEI_REPEATS)
    for solver in ("schur", "lm"):
        fit = runners[solver]()
        print(
            f"mei [{solver:5s}] {corners.n_views} views: {timing_text(times[solver])}  "
            f"(rms {fit.rms:.4f} px, fx {fit.camera.K[0, 0]:.2f}, xi {fit.camera.xi:.4f})"
        )
    print(
        "mei schur vs scipy lm (cpu, same rounds): "
        f"{describe_ratio(times['schur'].cpu_s, times['lm'].cpu_s)} the time"
    )
    if reference is not None:
        rms, K, xi, _, _, _, idx = reference()
        print(
            f"cv2.omnidir {cv2.__version__} {corners.n_views} views: "
            f"{timing_text(times['cv2.omnidir'])}  (rms {rms:.4f} px, fx {K[0, 0]:.2f}, "
            f"xi {float(np.ravel(xi)[0]):.4f}, {np.size(idx)} views used)"
        )
        for solver in ("schur", "lm"):
            ratio = describe_ratio(times[solver].cpu_s, times["cv2.omnidir"].cpu_s)
            print(f"mei [{solver}] vs cv2.omnidir (cpu, same rounds): {ratio} the time")


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    print(f"load average (1, 5, 15 min): {os.getloadavg()}  cpus: {os.cpu_count()}")
    shared = Path(os.environ.get("DEEPFUSENET_SHARED", REPO.parent / "shared"))
    xml = shared / "data" / "omnicalib" / "omni_calib_data.xml"
    if xml.is_file():
        bench_mei_real(xml)
    else:
        print(f"{xml} absent: mei and cv2.omnidir benchmark skipped")

    n = THESIS_SETS["dense"]
    # no support bars here, so that all 47 boards keep their four outer corners
    sim = simulate_views(n, noise_px=0.2, blur_px=1.0, support_bars=(), seed=1)
    for name, method in (("dsc", calibrate_dsc), ("dsc4", calibrate_dsc4)):
        times = time_alternating({name: lambda m=method: m(sim.corners)}, min_rounds=DSC_REPEATS)
        fit = method(sim.corners)
        print(
            f"{name:4s} {n} boards ({len(fit.views_used)} used): {timing_text(times[name])} vs "
            f"target {DSC_TARGET_MS:.0f} ms -> ratio of the best cpu "
            f"{1000 * times[name].best_cpu_s / DSC_TARGET_MS:.2f}  (rms {fit.rms:.4g} px, "
            f"{fit.n_evaluations} evaluations)"
        )
    times = time_alternating(
        {"dsc4": lambda: calibrate_dsc4(sim.corners), "mei": lambda: calibrate_mei(sim.corners)},
        min_rounds=3,
    )
    print(
        f"dsc4 vs full-grid mei on the same {n} boards (cpu, same rounds): "
        f"{describe_ratio(times['dsc4'].cpu_s, times['mei'].cpu_s)} the time"
    )


if __name__ == "__main__":
    main()
