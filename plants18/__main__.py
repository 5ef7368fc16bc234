"""Command line: ``python -m plants18 --out DIR [options]`` writes a sample dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plants18.generate import generate_sample, read_manifest
from plants18.materials import MATERIALS
from plants18.surface_temperature import material_temperature
from plants18.water_supply import MIN_SUPPLY


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m plants18",
        description="Generate a deterministic, physically motivated plants18 sample dataset "
        "(paired colour + thermal patches, scenes with vegetation masks, O-D donuts).",
    )
    where = parser.add_argument_group("output")
    where.add_argument("--out", type=Path, help="folder to create (must not exist or be empty)")
    where.add_argument("--overwrite", action="store_true",
                       help="replace --out if it holds a generated sample")  # fmt: skip
    patches = parser.add_argument_group("patches (pairs per class per split)")
    patches.add_argument("--patch-size", type=int, default=224, help="patch side, px (224)")
    patches.add_argument("--train", type=int, default=16, help="pairs per class (16)")
    patches.add_argument("--val", type=int, default=4, help="pairs per class (4)")
    patches.add_argument("--test", type=int, default=4, help="pairs per class (4)")
    scenes = parser.add_argument_group("scenes and O-D donuts")
    scenes.add_argument("--scenes", type=int, default=16,
                        help="scene layouts (16; x2 with --time-of-day both)")  # fmt: skip
    scenes.add_argument("--scene-height", type=int, default=240, help="px (240)")
    scenes.add_argument("--scene-width", type=int, default=640, help="px (640)")
    scenes.add_argument("--donuts", type=int, default=4, help="scenes also rendered as donuts (4)")
    physics = parser.add_argument_group("physics and randomness")
    physics.add_argument("--time-of-day", choices=("day", "night", "both"), default="both",
                         help="both: every scene by day and by night, patches alternate (both)")  # fmt: skip
    physics.add_argument("--thermal-bits", type=int, choices=(8, 16), default=8,
                         help="8-bit grey (fixed -20..50 C gain) or 16-bit centi-kelvin (8)")  # fmt: skip
    physics.add_argument("--seed", type=int, default=0, help="seed of everything random (0)")
    parser.add_argument("--temperatures", action="store_true",
                        help="print each material's model temperature by day and night and exit")  # fmt: skip
    return parser


def print_temperatures() -> None:
    """The energy-balance temperature of every material: full sun, shade, dry, night (C)."""
    columns = ("day", "day/shade", "day/dry", "night")
    print(f"{'material':20s} {'class':15s}" + "".join(f" {c:>9s}" for c in columns))
    for material in MATERIALS:
        values = (
            material_temperature(material.id, "day"),
            material_temperature(material.id, "day", light=0.5),
            material_temperature(material.id, "day", supply=MIN_SUPPLY),
            material_temperature(material.id, "night"),
        )
        cells = "".join(f" {value:9.1f}" for value in values)
        print(f"{material.name:20s} {material.class_name:15s}{cells}")
    print(f"(shade: half the light; dry: water supply {MIN_SUPPLY} instead of 1; degrees C)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.temperatures:
        print_temperatures()
        return 0
    if args.out is None:
        print("error: --out DIR is required (or --temperatures)", file=sys.stderr)
        return 2
    try:
        out = generate_sample(
            args.out, patch_size=args.patch_size, train=args.train, val=args.val, test=args.test,
            n_scenes=args.scenes, scene_shape=(args.scene_height, args.scene_width),
            n_donuts=args.donuts, time_of_day=args.time_of_day, seed=args.seed,
            thermal_bits=args.thermal_bits, overwrite=args.overwrite,
        )  # fmt: skip
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    manifest = read_manifest(out)
    pairs = manifest["pairs"]
    print(f"wrote {out} in {manifest['seconds']} s")
    for split, per_class in pairs.items():
        print(
            f"  images/{split}, IRimages/{split}: "
            + ", ".join(f"{c} {n}" for c, n in per_class.items())
        )
    print(f"  scenes/{{visual,ir,masks,materials}}: {len(manifest['scenes'])} scenes")
    print(f"  omni/{{visual,ir,masks}} + omni/geometry.json: {len(manifest['donuts'])} donuts")
    print(f"  {out / 'MANIFEST.json'}: the options and encodings")
    return 0


if __name__ == "__main__":
    sys.exit(main())
