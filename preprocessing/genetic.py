"""Evolutionary search of grey-level cluster centres and thresholds (GACluster.m, ClusteringCost2.m).

The dissertation's MATLAB runs a genetic algorithm over ``K`` cluster centres ``m_k`` of the
thermal grey levels, minimising the within-cluster distance of ClusteringCost2.m

    ``cost(m) = sum_i min_k |x_i - m_k|``         (pixel-wise: O(N K) for N pixels)

and takes the thresholds between clusters as the midpoints of neighbouring sorted centres.

Two changes, neither of which changes the answer:

- the cost is evaluated on the histogram, ``cost(m) = sum_b n_b min_k |v_b - m_k|`` over the bins'
  values ``v_b`` (O(B K) for B bins, here 256, independent of the frame size). For integer frames
  with one bin per grey level the two are the same sum regrouped, equal to rounding
  (``tests/preprocessing/test_genetic.py`` checks it);
- the evolutionary loop is SciPy's ``scipy.optimize.differential_evolution`` (Storn & Price 1997,
  doi:10.1023/A:1008202821328), a well-maintained evolutionary algorithm, instead of a hand-written
  GA: a population of candidate centre vectors evolves for ``generations`` generations (default
  50, as GACluster.m) by mutation, crossover and selection, seeded (``seed``) and so repeatable.
  Its population is evaluated as one vectorised call per generation.

NumPy/SciPy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import differential_evolution

from preprocessing.thermal import histogram


@dataclass(frozen=True)
class ClusterThresholds:
    """Result of :func:`genetic_thresholds`.

    Attributes
    ----------
    centres : (K,) float64 ndarray, ascending cluster centres, in the frame's units
    thresholds : (K - 1,) float64 ndarray, midpoints between neighbouring centres; pixel ``x``
        belongs to cluster ``j`` when ``thresholds[j - 1] < x <= thresholds[j]``
    cost : float, the histogram cost of ``centres`` (sum of |x - nearest centre| over pixels)
    generations : int, generations run
    evaluations : int, candidate centre vectors whose cost was evaluated (population size times
        generations + 1 for the initial population)
    """

    centres: np.ndarray
    thresholds: np.ndarray
    cost: float
    generations: int
    evaluations: int


def clustering_cost_histogram(
    counts: np.ndarray, bin_values: np.ndarray, centres: np.ndarray
) -> np.ndarray:
    """The same cost on a histogram: ``sum_b n_b min_k |v_b - m_k|``, for one or many centre sets.

    Parameters
    ----------
    counts : (B,) ndarray, pixels per bin
    bin_values : (B,) ndarray, each bin's value (the grey level for one bin per level)
    centres : (K,) or (P, K) ndarray; P candidate centre vectors

    Returns
    -------
    float64 scalar ndarray for (K,) centres, (P,) ndarray for (P, K).

    Examples
    --------
    >>> counts = np.array([2, 0, 1]); levels = np.array([0.0, 1.0, 2.0])
    >>> float(clustering_cost_histogram(counts, levels, np.array([0.0])))
    2.0
    """
    n = np.asarray(counts, dtype=np.float64)
    v = np.asarray(bin_values, dtype=np.float64)
    m = np.asarray(centres, dtype=np.float64)
    distances = np.abs(v[None, :, None] - np.atleast_2d(m)[:, None, :]).min(axis=2)  # (P, B)
    cost = distances @ n
    return cost[0] if m.ndim == 1 else cost


def genetic_thresholds(
    image: np.ndarray,
    n_clusters: int = 2,
    *,
    generations: int = 50,
    population_per_centre: int = 15,
    seed: int | np.random.Generator | None = 0,
) -> ClusterThresholds:
    """Cluster centres and thresholds of a frame's grey levels by evolutionary search.

    Parameters
    ----------
    image : (H, W) ndarray, e.g. a thermal frame (uint8: one bin per grey level; other dtypes:
        256 bins over the frame's range, the cost then uses bin centres)
    n_clusters : int >= 2, number of clusters ``K`` (2: cool / warm; 3: e.g. sky / vegetation /
        ground)
    generations : int, generations of the evolutionary loop (GACluster.m uses about 50)
    population_per_centre : int, population size per unknown (SciPy's ``popsize``); the population
        has ``population_per_centre * n_clusters`` members
    seed : int, Generator or None; the same seed gives the same result

    Returns
    -------
    :class:`ClusterThresholds`.

    Raises
    ------
    ValueError
        ``n_clusters < 2``, ``generations < 1``, ``population_per_centre < 1``, or a constant
        frame.
    """
    if n_clusters < 2:
        raise ValueError(f"n_clusters must be >= 2, got {n_clusters}")
    if generations < 1 or population_per_centre < 1:
        raise ValueError(
            f"generations ({generations}) and population_per_centre ({population_per_centre}) "
            "must be >= 1"
        )
    counts, edges = histogram(image)
    bin_values = 0.5 * (edges[:-1] + edges[1:])
    occupied = np.flatnonzero(counts)
    low, high = float(bin_values[occupied[0]]), float(bin_values[occupied[-1]])
    if high <= low:
        raise ValueError("the frame has a single grey level; there is nothing to cluster")

    def population_cost(centres_by_member: np.ndarray) -> np.ndarray:
        # SciPy's vectorised call passes (K, P): one column per population member.
        return clustering_cost_histogram(counts, bin_values, centres_by_member.T)

    result = differential_evolution(
        population_cost,
        bounds=[(low, high)] * n_clusters,
        maxiter=generations,
        popsize=population_per_centre,
        tol=0.0,
        polish=False,
        rng=seed,
        vectorized=True,
        updating="deferred",
    )
    centres = np.sort(result.x)
    thresholds = 0.5 * (centres[:-1] + centres[1:])
    return ClusterThresholds(
        centres=centres,
        thresholds=thresholds,
        cost=float(clustering_cost_histogram(counts, bin_values, centres)),
        generations=int(result.nit),
        evaluations=int(population_per_centre * n_clusters * (result.nit + 1)),
    )
