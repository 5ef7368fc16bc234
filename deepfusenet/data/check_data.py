"""Check a paired dataset completely (every image decoded) and print a summary or every problem.

Usage::

    python -m deepfusenet.data.check_data --data DIR     # also: python train.py --check-data --data DIR

Exit code 0 with a summary (classes, pairs per split and per class, image sizes, thermal bit
depths, fingerprint), or 1 with the list of every problem found (see ``deepfusenet.data.dataset``
for the rules). No TensorFlow is imported.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from deepfusenet.data.dataset import ImageInfo, PairedDataset, fingerprint, scan


def check_data(root: str | Path) -> int:
    """Validate the dataset at ``root`` decoding every image; print a summary or the problems.

    Returns
    -------
    0 when the dataset is usable, 2 otherwise (the exit code of the command line: unusable
    input, as every command of the kit).
    """
    report = scan(root, decode=True)
    if report.problems or report.dataset is None:
        problems = report.problems or ["no dataset found"]
        print(f"dataset {report.root}: {len(problems)} problem(s)")
        for problem in problems:
            print(f"  - {problem}")
        return 2
    print(_summary(report.dataset, report.infos))
    return 0


def _summary(ds: PairedDataset, infos: dict[Path, ImageInfo]) -> str:
    counts = ds.counts()
    width = max(len(name) for name in ds.classes)
    lines = [f"dataset {ds.root}: OK", f"classes ({len(ds.classes)}): {', '.join(ds.classes)}"]
    header = "  ".join(f"{name:>{max(width, 5)}}" for name in ds.classes)
    lines.append(f"{'split':<6} {'pairs':>6}  {header}")
    for split, per_class in counts.items():
        cells = "  ".join(f"{per_class[name]:>{max(width, 5)}}" for name in ds.classes)
        lines.append(f"{split:<6} {sum(per_class.values()):>6}  {cells}")
    every = [pair for pairs in ds.splits.values() for pair in pairs]
    for stream, paths in (
        ("visual", [p.visual for p in every]),
        ("thermal", [p.thermal for p in every]),
    ):
        sizes = Counter(f"{infos[p].width}x{infos[p].height}" for p in paths)
        lines.append(f"{stream} image sizes (W x H): {_tally(sizes)}")
    kinds = Counter(infos[pair.thermal].thermal_kind() for pair in every)
    lines.append(f"thermal bit depth / encoding: {_tally(kinds)}")
    lines.append(f"fingerprint: {fingerprint(ds)}")
    return "\n".join(lines)


def _tally(counter: Counter) -> str:
    return ", ".join(f"{key} ({count} files)" for key, count in counter.most_common())


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``--data DIR``; returns the exit code."""
    parser = argparse.ArgumentParser(
        prog="python -m deepfusenet.data.check_data",
        description="Decode and validate every image of a plants18-layout paired dataset.",
    )
    parser.add_argument(
        "--data", required=True, type=Path, help="folder holding images/ and IRimages/"
    )
    args = parser.parse_args(argv)
    return check_data(args.data)


if __name__ == "__main__":
    sys.exit(main())
