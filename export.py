"""Export a trained DeepFuseNet model to ONNX for the robot, verified before it is kept.

    python export.py --model RUN/deepfusenet.keras --out deepfusenet.onnx
    python export.py --model RUN/deepfusenet.keras --out deepfusenet.onnx --quantize int8
    python export.py --model RUN/deepfusenet.keras --out deepfusenet.onnx --quantize int8 \
        --int8-scheme vnni      # full-range weights: only for robots whose CPU has VNNI or AMX
    python export.py --model RUN/safe_cnn.keras --out safe_cnn.onnx
    python export.py --model RUN/finetune_visual.keras --out visual.onnx
    python export.py --model RUN/segmenter.keras --out segmenter.onnx --quantize int8

The work is :func:`deepfusenet.export.exporter.run_export`; this file parses the command line.
The float32 export is always made; ``--quantize int8`` and ``--fp16`` add ``<out>.int8.onnx`` /
``<out>.fp16.onnx`` beside it. Every file is loaded back into onnxruntime and run on the same pairs
as its reference (Keras for float32, the float32 ONNX for the copies): real test pairs of the run's
dataset (``run.json`` "data") when present, else generated pixels. The command prints max and mean
absolute difference and top-1 agreement. All outputs are staged as temp files and renamed into
place once verified: when float32 differs from Keras by more than ``--tolerance`` nothing is
kept (exit 1); when a copy agrees on fewer than ``--min-agreement`` of the pairs (or fp16 is not
faster) the copy is refused but the verified float32 file is still written (exit 1, the message
names the cause and what to do). The ONNX files carry their metadata
(``deepfusenet.runtime.onnx_metadata``), which the runtime (``python -m deepfusenet.runtime``) reads.

``--int8-scheme`` chooses the int8 weights: ``portable`` (default) 7-bit weights, whose measured
agreement holds on any x86-64 CPU; ``vnni`` full-range 8-bit weights, for targets with VNNI or
AMX only (on other CPUs the u8 x s8 kernels saturate). The int8 file records
``deepfusenet.int8_scheme``, ``deepfusenet.int8_targets`` and ``deepfusenet.int8_checked_on`` (the
CPU its agreement was measured on), and the gate's line says what the figure means elsewhere.

The dense segmenter (``segmenter.keras``, :mod:`deepfusenet.export.segmenter_export`) is exported
with dynamic batch, height and width and checked on full frames (the run's test scenes);
``--quantize int8`` is calibrated on training crops and kept only if >= 99.5 % of the test pixels
keep their label and the pooled IoU drops by <= 0.5 points. Its run.json must hold the
``segment_threshold`` chosen on validation (stored in the metadata).

Exit status: 0 exported; 1 verification refused the export or a copy (the float32 file is
written when it was verified); 2 bad input (missing or non-Keras model, wrong inputs, unknown
option value, tf2onnx failure, unwritable output).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")

from deepfusenet.export import exporter, onnx_export, quantize  # noqa: E402
from deepfusenet.export.exporter import ExportOptions, VerificationError  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """The command line, in argument groups."""
    parser = argparse.ArgumentParser(
        prog="export.py", description="Export a DeepFuseNet Keras model to verified ONNX."
    )
    source = parser.add_argument_group("model")
    source.add_argument("--model", required=True, type=Path, help="RUN/<name>.keras")
    source.add_argument("--run-json", type=Path, help="run.json (default: beside the model)")
    source.add_argument(
        "--kind",
        choices=sorted(onnx_export.EXPECTED_INPUTS),
        help="which run-folder model (default: from the file name, else from its inputs)",
    )
    output = parser.add_argument_group("output")
    output.add_argument("--out", required=True, type=Path, help="the float32 .onnx file to write")
    output.add_argument("--opset", type=int, default=onnx_export.DEFAULT_OPSET)
    verify = parser.add_argument_group("verification")
    verify.add_argument("--tolerance", type=float, default=exporter.FLOAT32_TOLERANCE)
    verify.add_argument("--verify-pairs", type=int, default=exporter.DEFAULT_VERIFY_PAIRS)
    verify.add_argument("--data", type=Path, help="dataset root (default: run.json 'data')")
    verify.add_argument("--seed", type=int, default=0, help="seed of generated pairs")
    verify.add_argument(
        "--split",
        help="segmenter: the run's scenes per split, train:...,val:...,test:... "
        "(default: run.json 'split')",
    )
    reduced = parser.add_argument_group("reduced precision")
    reduced.add_argument("--quantize", choices=["int8"], help="also write <out>.int8.onnx")
    reduced.add_argument(
        "--int8-scheme",
        choices=quantize.INT8_SCHEMES,
        default=quantize.DEFAULT_INT8_SCHEME,
        help="int8 weights: portable = 7-bit, any x86-64 CPU (default); vnni = full-range 8-bit, "
        "only for target CPUs with VNNI or AMX",
    )
    reduced.add_argument("--fp16", action="store_true", help="also write <out>.fp16.onnx")
    reduced.add_argument("--min-agreement", type=float, default=exporter.DEFAULT_MIN_AGREEMENT)
    reduced.add_argument(
        "--calibration-pairs", type=int, default=exporter.DEFAULT_CALIBRATION_PAIRS
    )
    reduced.add_argument(
        "--speed-batch",
        type=int,
        default=exporter.DEFAULT_SPEED_BATCH,
        help="batch for the fp16 speed check",
    )
    return parser


def options_from_args(args: argparse.Namespace) -> ExportOptions:
    """ExportOptions from parsed arguments."""
    return ExportOptions(
        model=args.model,
        out=args.out,
        run_json=args.run_json,
        kind=args.kind,
        opset=args.opset,
        tolerance=args.tolerance,
        verify_pairs=args.verify_pairs,
        data=args.data,
        seed=args.seed,
        quantize=args.quantize,
        fp16=args.fp16,
        min_agreement=args.min_agreement,
        calibration_pairs=args.calibration_pairs,
        speed_batch=args.speed_batch,
        split=args.split,
        int8_scheme=args.int8_scheme,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the exit status (see the module docstring)."""
    args = build_parser().parse_args(argv)
    try:
        exporter.run_export(options_from_args(args))
    except VerificationError as error:
        print(f"export.py: refused: {error}", file=sys.stderr)
        return 1
    except (ValueError, onnx_export.ConversionError, OSError) as error:
        print(f"export.py: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
