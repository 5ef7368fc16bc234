"""Timing several candidates in alternating rounds (A, B, A, B, ...), for the benchmark scripts.

On a machine shared with other jobs the load changes from one minute to the next; timing all of
A and then all of B charges such a change to one of them. Called in turn, round after round,
both see the same load, and the per-round ratios show how much the ratio of the medians can be
trusted. Scripts under ``tests/bench/`` import it as ``from alternating_rounds import ...``
(they run as ``python tests/bench/NAME.py``, so this folder is first on ``sys.path``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np


@dataclass
class RoundTimes:
    """The seconds of every timed call of one candidate, in round order.

    Attributes
    ----------
    wall_s : wall-clock seconds per call (``time.perf_counter``)
    cpu_s : this process's CPU seconds per call, all threads (``time.process_time``); a shared
        machine inflates it less than the wall clock
    """

    wall_s: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)

    @property
    def median_wall_s(self) -> float:
        return float(np.median(self.wall_s))

    @property
    def median_cpu_s(self) -> float:
        return float(np.median(self.cpu_s))

    @property
    def best_wall_s(self) -> float:
        return float(min(self.wall_s))

    @property
    def best_cpu_s(self) -> float:
        return float(min(self.cpu_s))


def time_alternating(
    runners: Mapping[str, Callable[[], object]],
    *,
    min_rounds: int = 3,
    min_seconds: float = 0.0,
    warm_up: Mapping[str, Callable[[], object]] | None = None,
) -> dict[str, RoundTimes]:
    """Call every runner once per round, in the order given, until enough rounds have passed.

    Parameters
    ----------
    runners : name -> a callable taking no argument (its result is discarded)
    min_rounds : at least this many rounds (each runner timed once per round); >= 1
    min_seconds : and at least ``min_seconds * len(runners)`` seconds of rounds in all (wall
        clock), i.e. about ``min_seconds`` per runner
    warm_up : name -> a callable run once before the rounds (tracing, thread pools, caches);
        by default each runner itself is called once, untimed

    Returns
    -------
    dict name -> RoundTimes, one entry per timed call, in round order

    Raises
    ------
    ValueError
        no runner, ``min_rounds`` < 1, ``min_seconds`` < 0, or ``warm_up`` naming a runner that
        does not exist.
    """
    if not runners:
        raise ValueError("time_alternating: runners is empty; give at least one name -> callable")
    if min_rounds < 1:
        raise ValueError(f"time_alternating: min_rounds must be >= 1, got {min_rounds}")
    if min_seconds < 0:
        raise ValueError(f"time_alternating: min_seconds must be >= 0, got {min_seconds}")
    if warm_up is not None and not set(warm_up) <= set(runners):
        unknown = sorted(set(warm_up) - set(runners))
        raise ValueError(f"time_alternating: warm_up names unknown runners {unknown}")
    for name, run in runners.items():
        (warm_up.get(name, run) if warm_up is not None else run)()
    times = {name: RoundTimes() for name in runners}
    start = time.perf_counter()
    rounds = 0
    while rounds < min_rounds or time.perf_counter() - start < min_seconds * len(runners):
        for name, run in runners.items():
            wall, cpu = time.perf_counter(), time.process_time()
            run()
            times[name].wall_s.append(time.perf_counter() - wall)
            times[name].cpu_s.append(time.process_time() - cpu)
        rounds += 1
    return times


def interleaved_seconds(
    runners: Mapping[str, Callable[[], object]], min_seconds: float
) -> dict[str, float]:
    """Median wall-clock seconds per call of each runner: one warm-up call each, then at least
    3 alternating rounds and ``min_seconds`` per runner."""
    times = time_alternating(runners, min_rounds=3, min_seconds=min_seconds)
    return {name: value.median_wall_s for name, value in times.items()}


def round_ratios(numerator: list[float], denominator: list[float]) -> list[float]:
    """``numerator[i] / denominator[i]`` for each round i: the spread of a ratio of medians.

    Raises
    ------
    ValueError
        lists of different lengths (not from the same rounds).
    """
    if len(numerator) != len(denominator):
        raise ValueError(
            f"round_ratios: {len(numerator)} vs {len(denominator)} values; give the times of "
            "the same rounds"
        )
    return [a / b for a, b in zip(numerator, denominator, strict=True)]


def describe_ratio(numerator: list[float], denominator: list[float]) -> str:
    """``"1.23x (rounds 1.10-1.31, n=5)"``: median(numerator) / median(denominator), with the
    range of the per-round ratios."""
    ratios = round_ratios(numerator, denominator)
    ratio = float(np.median(numerator)) / float(np.median(denominator))
    return f"{ratio:.2f}x (rounds {min(ratios):.2f}-{max(ratios):.2f}, n={len(ratios)})"
