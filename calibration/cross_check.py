"""Split-half cross-check: do two independent calibrations agree within their predicted 3 sigma?

mrcal's test of an uncertainty estimate: calibrate the same camera from two disjoint sets of
views and compare. For each of ``splits`` random splits of the views into halves (seeded), each
half is fitted on its own; for every quantity the absolute difference of the two estimates is
set beside the combined 3 sigma ``sqrt(sA^2 + sB^2)`` of the two predictions, and the case is
covered when the difference does not exceed it. With right uncertainties ~99.7 % of the cases are
covered (the difference is Gaussian with that combined sigma).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from calibration.corner_set import CornerSet, subset

#: Random splits when ``--cross-check`` is given without a number.
DEFAULT_SPLITS = 10


@dataclass
class CrossCheck:
    """Attributes
    ----------
    cases : one per (split, quantity): ``{"split", "quantity", "a", "b", "difference",
        "combined_3sigma", "covered"}``
    splits : the view names of each split's halves, ``[[half A], [half B]]``
    failures : one ``{"split", "error"}`` per split in which a half could not be fitted
    """

    cases: list[dict] = field(default_factory=list)
    splits: list[list[list[str]]] = field(default_factory=list)
    failures: list[dict] = field(default_factory=list)

    @property
    def coverage(self) -> float:
        """Fraction of the cases covered (NaN when there is none)."""
        if not self.cases:
            return float("nan")
        return float(np.mean([c["covered"] for c in self.cases]))

    def per_quantity(self) -> dict[str, float]:
        """quantity -> fraction of its cases covered."""
        names = dict.fromkeys(c["quantity"] for c in self.cases)
        return {
            n: float(np.mean([c["covered"] for c in self.cases if c["quantity"] == n]))
            for n in names
        }

    def to_json(self) -> dict:
        """The ``cross_check`` block of calib.json (docs/formats.md)."""
        return {
            "coverage": self.coverage,
            "per_quantity_coverage": self.per_quantity(),
            "n_splits": len(self.splits),
            "cases": self.cases,
            "splits": self.splits,
            "failures": self.failures,
        }


def split_views(n_views: int, splits: int, seed: int = 0) -> list[tuple[list[int], list[int]]]:
    """``splits`` random halves of ``range(n_views)`` (the first half has ``n_views // 2``)."""
    if splits < 1:
        raise ValueError(f"the cross-check needs at least 1 split, got {splits}")
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(splits):
        order = rng.permutation(n_views)
        half = n_views // 2
        out.append((sorted(int(i) for i in order[:half]), sorted(int(i) for i in order[half:])))
    return out


def split_half_cross_check(
    corners: CornerSet,
    fit_quantities: Callable[[CornerSet], dict[str, tuple[float, float]]],
    *,
    splits: int = DEFAULT_SPLITS,
    seed: int = 0,
) -> CrossCheck:
    """Fit both halves of random splits of the views and compare their quantities.

    Parameters
    ----------
    corners : the views to split (at least 6: 3 per half)
    fit_quantities : fits a CornerSet and returns quantity -> (value, predicted 3 sigma)
    splits : number of random splits
    seed : seed of the splits

    Returns
    -------
    CrossCheck

    Raises
    ------
    ValueError
        fewer than 6 views, or ``splits`` < 1.
    """
    if corners.n_views < 6:
        raise ValueError(
            f"the split-half cross-check needs at least 6 views (3 per half), got {corners.n_views}"
        )
    check = CrossCheck()
    for k, halves in enumerate(split_views(corners.n_views, splits, seed)):
        check.splits.append([[corners.names[i] for i in half] for half in halves])
        try:
            a, b = (fit_quantities(subset(corners, half)) for half in halves)
        except ValueError as error:
            check.failures.append({"split": k, "error": str(error)})
            continue
        for name in a:
            (value_a, sigma_a), (value_b, sigma_b) = a[name], b[name]
            difference = abs(value_a - value_b)
            combined = float(np.hypot(sigma_a, sigma_b))
            check.cases.append(
                {
                    "split": k,
                    "quantity": name,
                    "a": value_a,
                    "b": value_b,
                    "difference": difference,
                    "combined_3sigma": combined,
                    "covered": bool(difference <= combined),
                }
            )
    return check


def format_cross_check(check: CrossCheck) -> list[str]:
    """Lines of a table: each case's |difference| beside its combined 3 sigma."""
    lines = [f"  {'split':>5} {'quantity':<9} {'|A - B|':>10} {'3-sigma':>10}  covered"]
    for c in check.cases:
        lines.append(
            f"  {c['split']:>5} {c['quantity']:<9} {c['difference']:>10.3f} "
            f"{c['combined_3sigma']:>10.3f}  {'yes' if c['covered'] else 'NO'}"
        )
    for f in check.failures:
        lines.append(f"  split {f['split']} failed: {f['error']}")
    per = ", ".join(f"{n} {v:.0%}" for n, v in check.per_quantity().items())
    lines.append(f"  covered: {check.coverage:.1%} of {len(check.cases)} cases ({per})")
    return lines
