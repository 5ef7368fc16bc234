"""Benchmark: what registration gives TRF and the dense fusion segmenter on strongly misregistered
generated scenes, in one table.

Run: ``python tests/bench/bench_registration_effect.py [--scenes 18] [--epochs 8] [--steps 20]``
(not collected by pytest; prints the table measured in this run, never passes or fails on numbers).

- Scenes: plants18 layouts by day (240 x 640), rendered as the generator renders them
  (``tests.preprocessing.registration_cases.generator_pair``) by a **fixed rig misregistered by
  up to ``--shift`` px and ``--rotation`` degrees** (one misregistration for every scene, drawn
  from seed 3 within those bounds; the generator's default is 3 px / 1 degree), and the same
  layouts rendered without misregistration (the ceiling). Split by scene: the last 4 test, the
  2 before val, the rest train.
- Registration: ``python -m preprocessing.register`` (similarity, a fixed rig) on all the
  misregistered scenes' frames (a rig is calibrated on any frames it sees; masks are not used).
- TRF: the preprocessing CLI (``--methods trf``) pooled over the test scenes, without and with
  ``--registration``, and on the aligned rendering.
- Segmenter: ``deepfusenet.training.segment_stage.train_segmenter`` (HED VGG16 weights, bf16,
  encoder blocks 1-2, nothing frozen, crops 128, batch 8, ``--epochs`` x ``--steps``, ``--seed``),
  once on the raw pairs and once with ``registration=reg.json`` (trained and scored on registered
  pairs), and on the aligned rendering; pooled test IoU / TPR / FPR at the threshold chosen on val.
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

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

HED = REPO.parent / "shared" / "weights" / "vgg16_hed_bsds500_notop.weights.h5"


def write_scenes(root: Path, n_scenes: int, shift: float, rotation: float) -> dict[str, Path]:
    """The misregistered and the aligned rendering of ``n_scenes`` day layouts."""
    from plants18.scene_layout import vegetation_mask
    from plants18.thermal_camera import ThermalCamera
    from preprocessing.scene_io import write_png
    from tests.preprocessing.registration_cases import generator_pair

    cameras = {
        "misregistered": ThermalCamera(max_shift_px=shift, max_rotation_deg=rotation),
        "aligned": ThermalCamera(max_shift_px=0.0, max_rotation_deg=0.0),
    }
    folders = {}
    for kind, camera in cameras.items():
        folder = folders[kind] = root / kind
        for seed in range(n_scenes):
            visual, thermal, truth, labels = generator_pair(seed, 3, "day", camera)
            name = f"scene_{seed:03d}_day.png"
            write_png(folder / "visual" / name, visual)
            write_png(folder / "ir" / name, np.clip(thermal, 0, 255).astype(np.uint8))
            write_png(folder / "masks" / name, vegetation_mask(labels).astype(np.uint8) * 255)
        if kind == "misregistered":
            # the rig's thermal -> visual truth: its translation and rotation
            angle = np.degrees(np.arctan2(truth[1, 0], truth[0, 0]))
            print(f"rig misregistration: thermal -> visual shift at the centre "
                  f"{truth[:2, 2] + truth[:2, :2] @ [319.5, 119.5] - [319.5, 119.5]} px, "
                  f"rotation {angle:.2f} deg")  # fmt: skip
    return folders


def split_spec(n_scenes: int) -> str:
    names = [f"scene_{i:03d}_day" for i in range(n_scenes)]
    return f"train:{','.join(names[:-6])},val:{','.join(names[-6:-4])},test:{','.join(names[-4:])}"


def _quietly(main, argv) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return main(argv)


def trf_pooled(folder: Path, names: list[str], out: Path, *extra: str) -> dict:
    """TRF pooled over the test scenes (a folder of links to them, so the CLI sees those only)."""
    from preprocessing.__main__ import main as preprocessing_main

    test = out / "test_scenes"
    for sub in ("visual", "ir", "masks"):
        (test / sub).mkdir(parents=True, exist_ok=True)
        for name in names:
            (test / sub / f"{name}.png").symlink_to(folder / sub / f"{name}.png")
    argv = ["--visual", str(test / "visual"), "--ir", str(test / "ir"), "--masks",
            str(test / "masks"), "--out", str(out / "trf"), "--methods", "trf", "--quiet",
            "--max-histograms", "0", *extra]  # fmt: skip
    if _quietly(preprocessing_main, argv) != 0:
        raise RuntimeError(f"preprocessing CLI failed on {folder}")
    pooled = json.loads((out / "trf" / "metrics.json").read_text())["methods"]["trf"]["pooled"]
    return {key: pooled[key] for key in ("iou", "tpr", "fpr")}


def segmenter_pooled(folder: Path, split: str, out: Path, args, registration=None) -> dict:
    from deepfusenet.training.segment_stage import SegmentConfig, train_segmenter

    started = time.perf_counter()
    result = train_segmenter(
        SegmentConfig(
            scenes=folder, out=out, split=split, weights=str(args.weights), encoder_blocks=2,
            freeze_blocks=0, crop=128, batch_size=8, epochs=args.epochs,
            steps_per_epoch=args.steps, precision="bf16", seed=args.seed, overlays=0,
            registration=registration,
        ),
        log=lambda message: None,
    )  # fmt: skip
    test = result["test"]
    return {
        "iou": test["iou"],
        "tpr": test["tpr"],
        "fpr": test["fpr"],
        "threshold": result["threshold"]["threshold"],
        "seconds": time.perf_counter() - started,
    }


def main() -> None:
    from deepfusenet.runtime.hardware import read_cpu

    print(f"hardware: {read_cpu().line()}", flush=True)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=18, help="layouts (last 4 test, 2 val)")
    parser.add_argument("--shift", type=float, default=16.0, help="rig shift bound, px")
    parser.add_argument("--rotation", type=float, default=4.0, help="rig rotation bound, deg")
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=20)
    parser.add_argument("--weights", type=Path, default=HED)
    parser.add_argument("--seed", type=int, default=0, help="the segmenter's training seed")
    parser.add_argument("--skip-aligned-segmenter", action="store_true")
    args = parser.parse_args()
    from preprocessing.register import main as register_main

    split = split_spec(args.scenes)
    test_names = split.split("test:")[1].split(",")
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as temporary:
        root = Path(temporary)
        folders = write_scenes(root, args.scenes, args.shift, args.rotation)
        raw, aligned = folders["misregistered"], folders["aligned"]
        reg = root / "reg.json"
        code = _quietly(register_main, ["--visual", str(raw / "visual"), "--ir", str(raw / "ir"),
                                        "--model", "similarity", "--out", str(reg), "--quiet"])  # fmt: skip
        if code != 0:
            raise SystemExit("registration refused the rig (exit 1); nothing to compare")
        rows["TRF, raw pairs"] = trf_pooled(raw, test_names, root / "trf_raw")
        rows["TRF, --registration"] = trf_pooled(
            raw, test_names, root / "trf_reg", "--registration", str(reg)
        )
        rows["TRF, aligned rendering"] = trf_pooled(aligned, test_names, root / "trf_aligned")
        rows["segmenter, raw pairs"] = segmenter_pooled(raw, split, root / "seg_raw", args)
        print(f"segmenter raw: {rows['segmenter, raw pairs']}", flush=True)
        rows["segmenter, --registration"] = segmenter_pooled(
            raw, split, root / "seg_reg", args, registration=reg
        )
        print(f"segmenter registered: {rows['segmenter, --registration']}", flush=True)
        if not args.skip_aligned_segmenter:
            rows["segmenter, aligned rendering"] = segmenter_pooled(
                aligned, split, root / "seg_aligned", args
            )
    print(f"\n{args.scenes} day layouts 240 x 640, rig misregistered up to {args.shift} px / "
          f"{args.rotation} deg; pooled over the {len(test_names)} test scenes")  # fmt: skip
    print("| model | pairs | IoU | TPR | FPR |")
    print("|---|---|---|---|---|")
    for name, row in rows.items():
        model, pairs = name.split(", ")
        print(f"| {model} | {pairs} | {row['iou']:.4f} | {row['tpr']:.4f} | {row['fpr']:.4f} |")
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
