"""Command line: ``python -m calibration --corners FILE --method M --out calib.json [--plots DIR]``.

Inputs (one of): ``--corners`` an OpenCV FileStorage XML/YAML or JSON corner file;
``--images DIR --board 6x9 --square 0.2`` chessboard detection; ``--clicks FILE.json`` four
clicked corners per board (``--images`` then names the folder of the clicked images for the
corner-assist refinement). Prints a summary with ``rms`` and ``holdout_rms`` side by side and
flags under-determined fits. Exit status 0 on success, 2 on invalid input or a failed fit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from calibration.bundle_adjustment import SOLVERS
from calibration.corners_io import read_corners, validate_corners
from calibration.cross_check import DEFAULT_SPLITS, format_cross_check
from calibration.dsc import CENTRE_RULES
from calibration.methods import (
    METHODS,
    add_fitness,
    add_thesis_scores,
    calibrate,
    read_board_positions,
)
from calibration.result import write_calibration_json


def _board_size(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"board size must look like 6x9 (inner corners: columns x rows), got {text!r}"
        ) from None
    if cols < 2 or rows < 2:
        raise argparse.ArgumentTypeError(f"board needs at least 2x2 inner corners, got {text!r}")
    return cols, rows


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m calibration",
        description="Calibrate an omnidirectional camera (Mei model, DSC, dsc4, Scaramuzza, the "
        "generic model of the thesis's BL3) and report its held-out accuracy.",
    )
    source = parser.add_argument_group("input (one of --corners, --images, --clicks)")
    source.add_argument(
        "--corners", type=Path, help="corner file: .xml/.yml/.yaml (FileStorage) or .json"
    )
    source.add_argument(
        "--images", type=Path, help="folder of chessboard images (or of the clicked images)"
    )
    source.add_argument("--clicks", type=Path, help="JSON of four clicked outer corners per board")
    source.add_argument(
        "--board", type=_board_size, help="inner corners, columns x rows (e.g. 6x9)"
    )
    source.add_argument("--square", type=float, help="corner spacing in board units (e.g. 0.2)")
    source.add_argument(
        "--drop-invalid-views",
        action="store_true",
        help="leave out views with NaN, duplicate or collinear corners instead of failing",
    )
    method = parser.add_argument_group("method")
    method.add_argument(
        "--method",
        required=True,
        choices=METHODS,
        help="mei (thesis BL2), dsc, dsc4, scaramuzza (BL1), generic (BL3: Kannala-Brandt with "
        "Fourier-series distortion terms)",
    )
    method.add_argument(
        "--distortion-terms",
        type=int,
        choices=(4, 5),
        default=4,
        help="Mei distortion: 4 = k1 k2 p1 p2 (OpenCV omnidir; also A.2, whose est_dist leaves "
        "k3 at 0), 5 = + k3",
    )
    method.add_argument(
        "--centre-rule",
        choices=CENTRE_RULES,
        default="mean",
        help="dsc: board centre from the four outer image corners",
    )
    method.add_argument(
        "--solver",
        choices=SOLVERS,
        default="schur",
        help="bundle-adjustment solver of the Mei-model methods",
    )
    method.add_argument("--poly-degree", type=int, default=4, help="scaramuzza polynomial degree")
    method.add_argument("--holdout-folds", type=int, default=5, help="k-fold over views (0: skip)")
    method.add_argument(
        "--seed", type=int, default=0, help="shuffling of views into folds and cross-check halves"
    )
    method.add_argument(
        "--reject-outliers",
        action="store_true",
        help="mei: remove corners whose residual exceeds 5 x the median and refit (else only "
        "flagged)",
    )
    method.add_argument(
        "--cross-check",
        type=int,
        nargs="?",
        const=DEFAULT_SPLITS,
        default=0,
        metavar="K",
        help=f"mei: split-half test over K random splits of the views (default {DEFAULT_SPLITS})",
    )
    output = parser.add_argument_group("output")
    output.add_argument("--out", type=Path, required=True, help="calib.json to write")
    output.add_argument("--plots", type=Path, help="folder for the figures (Fig. 36-41)")
    output.add_argument(
        "--board-positions",
        type=Path,
        help='JSON {"<view name>": [x, y, z]} of measured board centres (camera '
        "frame, board units): adds the kit's board distance error and weighted fitness",
    )
    output.add_argument(
        "--thesis-scores",
        action="store_true",
        help="add the thesis's RCA (eq. 13), eps_d (eq. 14) and f (eq. 12) as thesis_scores",
    )
    return parser


def load_input(args: argparse.Namespace):
    """The CornerSet the arguments name (validated)."""
    chosen = [a for a in ("corners", "clicks") if getattr(args, a) is not None]
    if args.images is not None and args.clicks is None:
        chosen.append("images")
    if len(chosen) != 1:
        raise ValueError(
            "give exactly one input: --corners FILE, --images DIR --board CxR --square S, or "
            f"--clicks FILE.json (got {', '.join('--' + c for c in chosen) or 'none'})"
        )
    if args.corners is not None:
        return read_corners(args.corners, drop_invalid_views=args.drop_invalid_views)
    if args.clicks is not None:
        from calibration.detection import load_clicks

        corners = load_clicks(
            args.clicks, images_folder=args.images, board_size=args.board, square_size=args.square
        )
        source = str(args.clicks)
    else:
        if args.board is None or args.square is None:
            raise ValueError("--images needs --board CxR (inner corners) and --square SIZE")
        from calibration.detection import detect_chessboards

        corners = detect_chessboards(args.images, board_size=args.board, square_size=args.square)
        failed = getattr(corners, "failed", [])
        if failed:
            print(f"no board found in {len(failed)} image(s): {', '.join(failed)}")
        source = str(args.images)
    return validate_corners(corners, source=source, drop_invalid_views=args.drop_invalid_views)


def _fmt(value, digits: int = 4) -> str:
    return "n/a" if value is None else f"{value:.{digits}g} px"


def print_summary(result: dict, out: Path) -> None:
    """Human-readable summary: residual and held-out error side by side."""
    print(
        f"method: {result['method']}   views used: {result['views_used']}   "
        f"time: {result['seconds'] * 1000:.1f} ms"
    )
    print(f"  rms (fitted points)        : {_fmt(result['rms'])}")
    print(f"  holdout_rms (all corners)  : {_fmt(result['holdout_rms'])}")
    if result.get("refit_rms") is not None:
        print(f"  refit_rms (all corners)    : {_fmt(result['refit_rms'])}")
    if result.get("underdetermined"):
        print(
            "  UNDERDETERMINED: more unknowns than residuals; its rms is ~0 by construction and "
            "is NOT accuracy - read holdout_rms"
        )
    if result.get("K") is not None:
        K = np.asarray(result["K"])
        print(
            f"  fx {K[0, 0]:.2f}  fy {K[1, 1]:.2f}  cx {K[0, 2]:.2f}  cy {K[1, 2]:.2f}  "
            f"xi {result['xi']:.4f}  D {np.round(result['D'], 5).tolist()}"
        )
    for view in result.get("views_deactivated") or []:
        print(f"  deactivated {view['name']}: {view['reason']}")
    _print_uncertainty(result)
    if result.get("board_distance_error") is not None:
        print(
            f"  board distance error {result['board_distance_error']:.4f}   weighted fitness "
            f"{result['weighted_fitness']:.4f}"
        )
    scores = result.get("thesis_scores")
    if scores is not None:
        print(
            f"  thesis: RCA {scores['rca']:.4f} (RR {scores['rr']:.4f}, RA {scores['ra']:.4f})  "
            f"|RCA-1| {scores['rca_score']:.4f}  eps_d {scores['eps_d_px']:.4f} px  "
            f"t {scores['t_s']:.3f} s  f {scores['f']:.4f}"
        )
    print(f"wrote {out}")


def _print_uncertainty(result: dict) -> None:
    """The uncertainty, outlier and cross-check lines of a mei result (nothing otherwise)."""
    outliers = result.get("outliers")
    if outliers is not None:
        rejected = outliers["rejected"]
        print(
            f"  corner outliers (> {outliers['threshold_px']:.2f} px): "
            f"{len(outliers['flagged'])} flagged"
            + ("" if rejected is None else f", {len(rejected)} rejected")
        )
        for corner in (rejected if rejected is not None else outliers["flagged"])[:5]:
            print(f"    {corner['view']} corner {corner['corner']}: {corner['residual_px']:.2f} px")
    unc = result.get("uncertainty")
    if unc is None:
        return
    noise = unc["noise"]
    print(f"  noise sigma {noise['sigma_px']:.3f} px per axis ({noise['model']} model)")
    print(
        "  3-sigma: "
        + "  ".join(f"{n} {d['value']:.2f} +- {d['3sigma']:.2f}" for n, d in unc["derived"].items())
    )
    if unc["valley"]["members"]:
        print(f"  {'/'.join(unc['valley']['members'])}: poorly determined (flat valley)")
    proj = unc.get("projection_3sigma_px")
    if proj is not None:
        print(
            f"  projection 3-sigma: centre {proj['centre']:.2f} px, edge {proj['edge']:.2f} px, "
            f"worst observed {proj['observed_worst']:.2f} px, worst {proj['worst']:.2f} px"
        )
    if result.get("cross_check") is not None:
        from calibration.cross_check import CrossCheck

        check = result["cross_check"]
        print("  split-half cross-check:")
        for line in format_cross_check(
            CrossCheck(check["cases"], check["splits"], check["failures"])
        ):
            print(line)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        corners = load_input(args)
        result, diagnostics = calibrate(
            corners,
            args.method,
            distortion_terms=args.distortion_terms,
            centre_rule=args.centre_rule,
            solver=args.solver,
            holdout_folds=args.holdout_folds,
            seed=args.seed,
            poly_degree=args.poly_degree,
            reject_outliers=args.reject_outliers,
            cross_check_splits=args.cross_check,
        )
        if args.board_positions is not None:
            result = add_fitness(result, diagnostics, read_board_positions(args.board_positions))
        if args.thesis_scores:
            result = add_thesis_scores(result, diagnostics)
        write_calibration_json(result, args.out, corners)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print_summary(result, args.out)
    if args.plots is not None:
        from calibration.plots import plot_calibration

        written = plot_calibration(
            args.plots,
            method=args.method,
            names=diagnostics.names,
            residuals=diagnostics.residuals,
            image_points=diagnostics.image_points,
            center=diagnostics.center,
            per_board_rms=diagnostics.per_board_rms,
            holdout_per_board_rms=diagnostics.holdout_per_board_rms,
            board_centres=diagnostics.board_centres,
            projection_uncertainty=diagnostics.projection_uncertainty,
            fitted_label="all corners, poses refitted"
            if diagnostics.residuals is not None
            else "fitted corners",
        )
        print(f"plots: {', '.join(str(p) for p in written)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
