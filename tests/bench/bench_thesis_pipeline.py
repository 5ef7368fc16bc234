"""The thesis's index/region pipeline (vegdetect_IRR.m) beside the kit's, on the same pixels.

    python tests/bench/bench_thesis_pipeline.py [--work DIR] [--cwfid ../shared/data/cwfid]

Generates the plants18 sample scenes by day and by night (``python -m plants18 --time-of-day
day|night``, 16 scenes each), converts CWFID 001-020 to the scene layout (``visual`` = the red +
NIR composite, ``ir`` = its G channel, the NIR band; ``masks`` = 255 where CWFID's mask is 0), and
prints one Markdown table: per scene set, the kit's ``mndvi`` (Otsu on the index) and ``trf``
(``trf_details`` with the CLI's defaults: three thermal classes; day/night as generated,
CWFID ``auto``) and the thesis's ``colour_thesis``, ``mndvi_thesis``, ``trf_thesis``
(``preprocessing.trf_thesis``) and ``thermal_thesis`` (IR_Region.m's growth from a random seed
in the band, ``preprocessing.intensity_region``), each scored two ways: the kit's pooled IoU, TPR, FPR = FP / (FP +
TN) and FP/TP, and the thesis's Table 21 measures (``preprocessing.metrics.thesis_measures``:
per-image means of True % = TP / (TP + FN) and False % = FP / (TP + FN), their ratio, and the
peak per-image FP/TP). Both pipelines see the same frames, masks and day/night polarity (the
kit's, as ``python -m preprocessing`` passes it on).

Opt-in (not part of the default test run); about 3 minutes on one CPU core (IR_Region.m's
pixel-by-pixel growth on CWFID's 1296 x 966 frames takes most of it).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from preprocessing.intensity_region import ir_region_thesis  # noqa: E402
from preprocessing.metrics import per_image_metrics, pooled_metrics, thesis_measures  # noqa: E402
from preprocessing.scene_io import discover_scenes, load_scene  # noqa: E402
from preprocessing.trf import trf_details  # noqa: E402
from preprocessing.trf_thesis import trf_thesis_details  # noqa: E402

METHODS = ("kit mndvi", "kit trf", "colour_thesis", "mndvi_thesis", "trf_thesis", "thermal_thesis")


def sample_scenes(work: Path, time_of_day: str) -> Path:
    """Generate the plants18 sample scenes of one time of day; return the scene folder."""
    out = work / f"plants18_{time_of_day}"
    if not (out / "scenes").is_dir():
        command = [sys.executable, "-m", "plants18", "--out", str(out), "--time-of-day"]
        command += [time_of_day, "--patch-size", "32", "--train", "1", "--val", "1", "--test", "1"]
        command += ["--donuts", "0"]
        subprocess.run(command, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)
    return out / "scenes"


def cwfid_scenes(work: Path, cwfid: Path) -> Path:
    """CWFID images in the scene layout (see the module docstring); return the folder."""
    out = work / "cwfid_scenes"
    for folder in ("visual", "ir", "masks"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    images = sorted((cwfid / "images").glob("*_image.png"))
    if not images:
        raise SystemExit(f"no CWFID images under {cwfid / 'images'}")
    for image_path in images:
        number = image_path.name.split("_")[0]
        bgr = cv2.imread(str(image_path), cv2.IMREAD_COLOR)
        mask = cv2.imread(str(cwfid / "masks" / f"{number}_mask.png"), cv2.IMREAD_UNCHANGED)
        cv2.imwrite(str(out / "visual" / f"{number}.png"), bgr)
        cv2.imwrite(str(out / "ir" / f"{number}.png"), bgr[:, :, 1])
        cv2.imwrite(
            str(out / "masks" / f"{number}.png"), np.where(mask == 0, 255, 0).astype(np.uint8)
        )
    return out


def evaluate(
    folder: Path, time_of_day: str, thermal_classes: int
) -> tuple[dict[str, dict], int, int]:
    """Both pipelines on every scene of ``folder``: per method the kit's and the thesis's scores,
    on how many frames the gated genetic search ended at cost 0 (every pixel out of the gate), and
    on how many IR_Region.m found no seed in the band (``thermal_thesis`` empty there).
    """
    masks: dict[str, list[np.ndarray]] = {name: [] for name in METHODS}
    truths = []
    zero_cost = no_seed = 0
    for scene_files in discover_scenes(folder):
        scene = load_scene(scene_files)
        kit = trf_details(
            scene.visual, scene.ir, time_of_day=time_of_day, thermal_classes=thermal_classes
        )
        thesis = trf_thesis_details(scene.visual, scene.ir, time_of_day=kit.time_of_day)
        try:
            grown = ir_region_thesis(scene.ir, thesis.band)
        except ValueError:  # no pixel inside the band: IR_Region.m's seed loop never ends
            grown = np.zeros(scene.ir.shape, bool)
            no_seed += 1
        for name, mask in zip(
            METHODS,
            (kit.mndvi_mask, kit.mask, thesis.colour, thesis.mndvi_mask, thesis.mask, grown),
            strict=True,
        ):
            masks[name].append(mask)
        truths.append(scene.mask)
        zero_cost += thesis.clusters.cost == 0.0
    results = {
        name: {
            "pooled": pooled_metrics(masks[name], truths),
            "thesis": thesis_measures(per_image_metrics(masks[name], truths)),
            "n": len(truths),
        }
        for name in METHODS
    }
    return results, zero_cost, no_seed


def main(argv: list[str] | None = None) -> int:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, help="folder for the generated scenes (temporary)")
    parser.add_argument("--cwfid", type=Path, default=ROOT.parent.parent / "shared/data/cwfid")
    args = parser.parse_args(argv)
    if not args.cwfid.is_dir():
        args.cwfid = Path("/work/shared/data/cwfid")
    with tempfile.TemporaryDirectory() as temporary:
        work = args.work or Path(temporary)
        sets = [
            ("plants18 day", sample_scenes(work, "day"), "day", 3),
            ("plants18 night", sample_scenes(work, "night"), "night", 3),
            ("CWFID 001-020", cwfid_scenes(work, args.cwfid), "auto", 3),
        ]
        print(
            "| scenes | method | IoU | TPR | FPR (kit) | FP/TP pooled | True % (thesis) | "
            "False % (thesis, of vegetation) | FP/TP (thesis) | peak FP/TP |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|")
        zero_costs, no_seeds = [], []
        for label, folder, time_of_day, classes in sets:
            results, zero_cost, no_seed = evaluate(folder, time_of_day, classes)
            zero_costs.append(f"{label}: {zero_cost} of {results['trf_thesis']['n']}")
            no_seeds.append(f"{label}: {no_seed}")
            for name, result in results.items():
                pooled, thesis = result["pooled"], result["thesis"]
                print(
                    f"| {label} ({result['n']}, {time_of_day}) | {name} | {pooled['iou']:.3f} | "
                    f"{pooled['tpr']:.3f} | {pooled['fpr']:.3f} | {pooled['fp_tp']:.3f} | "
                    f"{thesis['thesis_tp_percent']:.2f} | {thesis['thesis_fp_percent']:.2f} | "
                    f"{thesis['thesis_fp_tp']:.4f} | {thesis['thesis_peak_fp_tp']:.4f} |",
                    flush=True,
                )
        print(f"\ngated genetic search ended at cost 0 (TO1/TO2 gate): {'; '.join(zero_costs)}")
        print(f"thermal_thesis frames with no seed in the band (empty mask): {'; '.join(no_seeds)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
