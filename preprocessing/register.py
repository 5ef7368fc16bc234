"""Command line: register the thermal frames of a rig onto its visual frames.

    python -m preprocessing.register --visual DIR --ir DIR --model translation|similarity|affine|homography
        --out reg.json [--per-frame] [--plots DIR] [--visual-calib calib.json --ir-calib calib.json
        [--panorama ROWS,COLS]] [--max-side PX] [--min-correlation R] [--max-rig-residual PX]

Frames are paired by file stem (:func:`preprocessing.scene_io.pair_scene_folders`). A fixed rig
(the default) gets one transform, the median over the pairs
(:func:`preprocessing.rig_registration.combine_registrations`); ``--per-frame`` keeps every
pair's own. O-D rigs: with one calib.json per camera, both frames are unwrapped to the same
panorama geometry first (:mod:`preprocessing.omni`) and the residual is registered.

``--out`` (:mod:`preprocessing.registration_file`) is written atomically, and only when every
pair is trustworthy. ``--plots DIR``: ``DIR/<name>.png`` per pair, checkerboard and edge overlay
before / after (:mod:`preprocessing.registration_plots`), written on refusal too (they show why).

Exit status: 0 written; 1 refused (the untrustworthy pairs are named, ``--out`` untouched);
2 bad input (the message names the file).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from preprocessing.atomic_io import write_json_atomic
from preprocessing.image_io import read_thermal, read_visual
from preprocessing.planar_transforms import MODELS, pixel_scaling
from preprocessing.registration import PairRegistration, RegistrationOptions, register_pair
from preprocessing.registration_file import DIRECTION, FORMAT, FORMAT_VERSION, warp_thermal
from preprocessing.rig_registration import DEFAULT_MAX_RIG_RESIDUAL_PX, combine_registrations
from preprocessing.scene_io import pair_scene_folders

EXIT_REFUSED = 1
EXIT_BAD_INPUT = 2


class Refused(Exception):
    """Some pairs' estimates are not trustworthy; ``refusals`` maps their names to why."""

    def __init__(self, refusals: dict[str, str]) -> None:
        super().__init__(f"{len(refusals)} pair(s) not trustworthy")
        self.refusals = refusals


def _parse_shape(text: str) -> tuple[int, int]:
    try:
        rows, cols = (int(value) for value in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--panorama expects 'rows,cols', got {text!r}") from None
    if rows < 2 or cols < 3:
        raise argparse.ArgumentTypeError(f"--panorama must be at least 2,3, got {text!r}")
    return rows, cols


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m preprocessing.register",
        description="Estimate the transform mapping thermal frames onto visual frames "
        "(cross-spectral, polarity-free); refuse rather than write a wrong one.",
    )
    inputs = parser.add_argument_group("inputs")
    inputs.add_argument("--visual", type=Path, required=True, help="folder of visual frames")
    inputs.add_argument(
        "--ir", type=Path, required=True, help="folder of thermal frames (same stems)"
    )
    inputs.add_argument("--visual-calib", type=Path, help="O-D: the visual camera's calib.json")
    inputs.add_argument("--ir-calib", type=Path, help="O-D: the thermal camera's calib.json")
    inputs.add_argument(
        "--panorama", type=_parse_shape, help="O-D panorama rows,cols (default 181,1760)"
    )
    estimate = parser.add_argument_group("estimate")
    estimate.add_argument("--model", choices=MODELS, default="similarity")
    estimate.add_argument(
        "--per-frame", action="store_true", help="one transform per pair (a moving rig)"
    )
    defaults = RegistrationOptions()
    estimate.add_argument("--max-side", type=int, default=defaults.max_side,
                          help="longest side registered, pixels (smaller = faster)")  # fmt: skip
    estimate.add_argument("--min-correlation", type=float, default=defaults.min_correlation,
                          help="lowest edge correlation of a trustworthy pair")  # fmt: skip
    estimate.add_argument("--max-rig-residual", type=float, default=DEFAULT_MAX_RIG_RESIDUAL_PX,
                          help="fixed rig: most a pair may lie from the rig's transform, pixels")  # fmt: skip
    outputs = parser.add_argument_group("outputs")
    outputs.add_argument("--out", type=Path, required=True, help="reg.json to write")
    outputs.add_argument("--plots", type=Path, help="folder for a before/after look per pair")
    outputs.add_argument("--quiet", action="store_true", help="no progress lines")
    return parser


def _omni(args: argparse.Namespace) -> dict | None:
    if (args.visual_calib is None) != (args.ir_calib is None):
        raise ValueError("an O-D rig needs both --visual-calib and --ir-calib (one per camera)")
    if args.visual_calib is None:
        if args.panorama is not None:
            raise ValueError("--panorama needs --visual-calib and --ir-calib")
        return None
    from preprocessing.omni import PANORAMA_SHAPE, geometry_from_calibration

    shape = args.panorama or PANORAMA_SHAPE
    omni = {"panorama_shape": [int(shape[0]), int(shape[1])]}
    for role, path in (("visual", args.visual_calib), ("ir", args.ir_calib)):
        geometry = geometry_from_calibration(path)
        omni[role] = {
            "center": [float(v) for v in geometry["center"]],
            "r_inner": float(geometry["r_inner"]),
            "r_outer": float(geometry["r_outer"]),
            "calib": str(path),
        }
    return omni


def _pair_record(pair: PairRegistration, residual: float | None, refusal: str | None) -> dict:
    record = {
        "matrix": pair.matrix.tolist(),
        "correlation": pair.correlation,
        "level_disagreement_px": pair.level_disagreement_px,
        "visual_shape": list(pair.visual_shape),
        "thermal_shape": list(pair.thermal_shape),
    }
    if residual is not None:
        record["rig_residual_px"] = residual
    record["trustworthy"] = refusal is None
    if refusal is not None:
        record["refusal"] = refusal
    return record


def run(args: argparse.Namespace) -> dict:
    """Register as the parsed arguments say; return the reg.json document (not written).

    Raises
    ------
    ValueError
        Bad input (files, folders, calibration, options).
    Refused
        Untrustworthy pairs (the document is not returned).
    """
    if args.max_side < 32:
        raise ValueError(f"--max-side must be >= 32 pixels, got {args.max_side}")
    options = RegistrationOptions(max_side=args.max_side, min_correlation=args.min_correlation)
    omni = _omni(args)
    scenes = pair_scene_folders(args.visual, args.ir)
    started = time.perf_counter()
    if omni is not None:
        from preprocessing.omni import unwrap
        from preprocessing.registration_file import omni_maps

        visual_maps, ir_maps = omni_maps(omni)
    pairs, frames = {}, {}
    for number, scene in enumerate(scenes, start=1):
        visual, thermal = read_visual(scene.visual), read_thermal(scene.ir)
        if omni is not None:
            visual, thermal = unwrap(visual, visual_maps), unwrap(thermal, ir_maps)
        pairs[scene.name] = register_pair(visual, thermal, args.model, options)
        if args.plots is not None:  # kept for the looks, drawn once the rig's matrix is known
            frames[scene.name] = (visual, thermal)
        if not args.quiet:
            pair = pairs[scene.name]
            state = "ok" if pair.trustworthy else f"REFUSED: {pair.refusal}"
            print(f"[{number}/{len(scenes)}] {scene.name}: correlation {pair.correlation:.3f}, "
                  f"levels agree to {pair.level_disagreement_px:.2f} px; {state}", file=sys.stderr)  # fmt: skip
    if args.per_frame:
        matrix, residuals = None, {}
        refusals = {name: pair.refusal for name, pair in pairs.items() if pair.refusal}
    else:
        try:
            rig = combine_registrations(pairs, max_rig_residual_px=args.max_rig_residual)
        except ValueError as error:
            if "no trustworthy pair" not in str(error):
                raise
            rig = None
        matrix = None if rig is None else rig.matrix
        residuals = {} if rig is None else rig.rig_residuals_px
        refusals = {n: p.refusal for n, p in pairs.items()} if rig is None else rig.refusals
    if args.plots is not None:
        from preprocessing.registration_plots import write_registration_look

        for name, (visual, thermal) in frames.items():
            after = warp_thermal(
                thermal, matrix if matrix is not None else pairs[name].matrix, visual.shape
            )
            state = "REFUSED" if name in refusals else f"r={pairs[name].correlation:.2f}"
            write_registration_look(args.plots / f"{name}.png", visual,
                                    warp_thermal(thermal, pixel_scaling(thermal.shape[:2], visual.shape[:2]), visual.shape), after, f"{name} {state}")  # fmt: skip
    if refusals:
        raise Refused(refusals)
    first = next(iter(pairs.values()))
    shapes = {(p.visual_shape, p.thermal_shape) for p in pairs.values()}
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "direction": DIRECTION,
        "model": args.model,
        "per_frame": bool(args.per_frame),
        "matrix": None if matrix is None else np.asarray(matrix).tolist(),
        "visual_shape": list(first.visual_shape) if len(shapes) == 1 else None,
        "thermal_shape": list(first.thermal_shape) if len(shapes) == 1 else None,
        "omni": omni,
        "pairs": {
            name: _pair_record(pair, residuals.get(name), refusals.get(name))
            for name, pair in pairs.items()
        },
        "options": {
            "max_side": options.max_side,
            "min_correlation": options.min_correlation,
            "max_level_disagreement": options.max_level_disagreement,
            "max_rig_residual_px": None if args.per_frame else args.max_rig_residual,
        },
        "seconds": time.perf_counter() - started,
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 written, 1 refused, 2 bad input)."""
    args = build_parser().parse_args(argv)
    try:
        document = run(args)
    except Refused as refused:
        print(f"error: refused, {args.out} not written: {len(refused.refusals)} pair(s) not "
              "trustworthy:", file=sys.stderr)  # fmt: skip
        for name, why in sorted(refused.refusals.items()):
            print(f"  - {name}: {why}", file=sys.stderr)
        return EXIT_REFUSED
    except ValueError as error:  # SceneError is a ValueError; messages name the files
        print(f"error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    write_json_atomic(args.out, document, indent=2, allow_nan=False)
    matrix = document["matrix"]
    print(f"wrote {args.out}: {document['model']}, {len(document['pairs'])} pair(s)"
          + ("" if matrix is None else f", matrix {np.round(matrix, 4).tolist()}"))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
