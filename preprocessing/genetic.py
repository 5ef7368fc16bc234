"""Evolutionary search of grey-level cluster centres and thresholds (GACluster.m, ClusteringCost2.m).

Two versions live here.

**The thesis's** (:func:`genetic_clusters_thesis`, A.9 GACluster.m line ~8030-8135 and A.10
ClusteringCost2.m line ~8139-8170 of the dissertation): ``k = 2`` centres in the frame's colour
space (the IR JPEG read as 3 channels, so a ``k x 3`` matrix), bounded by each channel's range, a
MATLAB ``ga`` population with default options (population 200 for 6 unknowns; the text, line
~3266, says it "ran for 50 generations and generated 10,400 mutations", i.e. 200 x 52
evaluations), and the *gated* cost of ClusteringCost2.m

    ``cost(m) = sum_i d_i [TO1 <= d_i <= TO2]``,  ``d_i = min_k ||x_i - m_k||``  (Euclidean)

where only pixels whose nearest-centre distance lies inside the gate ``[TO1, TO2]`` count. Each
pixel is then labelled with its nearest centre (region 1 = the first centre, as the listing's
``outimg1``).

**The kit's** (:func:`genetic_thresholds`, used by ``trf_details(thermal_split="genetic")``): the
same within-cluster distance *without the gate*, on 1-D grey levels,

    ``cost(m) = sum_i min_k |x_i - m_k|``

with thresholds at the midpoints of neighbouring sorted centres. Dropping the gate **changes the
answer**: the gated cost can be lowered by moving centres so that pixels fall outside the gate
(they then cost nothing), so its minimum need not be near the grey-level modes at all, while the
ungated cost is minimised by the k-medians of the grey levels
(``tests/preprocessing/test_genetic.py::test_the_gate_changes_the_answer`` shows a frame where the
two optima differ). The kit keeps the ungated cost as its default because its optimum is a
clustering of the temperatures; the gated one is here to reproduce the thesis.

Both costs are evaluated on the frame's distinct values with their counts instead of pixel by
pixel: ``sum_u n_u f(x_u)`` regroups ``sum_i f(x_i)``, so it equals the pixel-wise sum (to float
rounding of the summation order) for *any* per-pixel term, the gate included, because every pixel
of one value has the same distance and the same gate decision. For uint8 frames the distinct
values are the 256 grey levels (O(256 K) per candidate, independent of the frame size); the tests
check both costs against a pixel-wise evaluation. (Binning non-integer frames into 256 bins and
using bin centres would *not* be exact, least of all for the gate, so :func:`genetic_thresholds`
uses bin centres only as its documented approximation for non-uint8 frames.)

The evolutionary loop of both is SciPy's ``scipy.optimize.differential_evolution`` (Storn & Price
1997, doi:10.1023/A:1008202821328) instead of MATLAB's ``ga`` operators (stochastic-uniform
selection, scattered crossover, Gaussian mutation): a population of candidate centre sets evolves
for ``generations`` generations by mutation, crossover and selection, seeded (``seed``) and so
repeatable, one vectorised cost call per generation.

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


THESIS_CLUSTERS = 2
"""``k`` of GACluster.m (line ~8048)."""
THESIS_CHANNELS = 3
"""GACluster.m reads the IR JPEG as three channels (``X = [X1(:) X2(:) X3(:)]``, line ~8043)."""
THESIS_POPULATION = 200
"""MATLAB ``ga``'s default population for more than 5 unknowns (GACluster.m passes no size)."""
THESIS_GENERATIONS = 50
"""Generations, as the text says (line ~3266: "ran for 50 generations")."""


def distinct_values(
    image: np.ndarray, channels: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A frame's distinct pixel values and how many pixels hold each.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray, integer or float
    channels : int, optional; a (H, W) frame is repeated to this many channels (GACluster.m reads
        a grey JPEG as 3 equal channels); default: 1 for (H, W), C for (H, W, C)

    Returns
    -------
    values : (U, C) float64 ndarray, the distinct pixel values (feature vectors)
    counts : (U,) int64 ndarray, pixels per value; ``counts.sum() == H * W``

    Raises
    ------
    ValueError
        A frame that is not (H, W) or (H, W, C), an empty frame, or ``channels`` given with a
        (H, W, C) frame of another C.
    """
    image = np.asarray(image)
    if image.ndim not in (2, 3) or image.size == 0:
        raise ValueError(f"image must be a non-empty (H, W) or (H, W, C) frame, got {image.shape}")
    if image.ndim == 3:
        if channels is not None and channels != image.shape[2]:
            raise ValueError(f"channels={channels} but the frame has {image.shape[2]} channels")
        values, counts = np.unique(image.reshape(-1, image.shape[2]), axis=0, return_counts=True)
        return values.astype(np.float64), counts.astype(np.int64)
    if image.dtype == np.uint8:
        counts = np.bincount(image.ravel(), minlength=256).astype(np.int64)
        levels = np.flatnonzero(counts)
        values, counts = levels.astype(np.float64), counts[levels]
    else:
        values, counts = np.unique(image.ravel(), return_counts=True)
        values, counts = values.astype(np.float64), counts.astype(np.int64)
    repeat = 1 if channels is None else int(channels)
    return np.repeat(values[:, None], repeat, axis=1), counts


def nearest_centre_distance(
    points: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Euclidean distance of each point to its nearest centre, and that centre's index.

    Parameters
    ----------
    points : (N, C) ndarray
    centres : (K, C) or (P, K, C) ndarray; P candidate centre sets

    Returns
    -------
    distance : (N,) or (P, N) float64 ndarray, ``min_k ||x - m_k||`` (MATLAB ``pdist2`` + ``min``)
    index : (N,) or (P, N) int ndarray, the nearest centre (first one on ties, as MATLAB ``min``)
    """
    x = np.asarray(points, dtype=np.float64)
    m = np.asarray(centres, dtype=np.float64)
    many = m.ndim == 3
    m = m if many else m[None]
    squared = ((x[None, :, None, :] - m[:, None, :, :]) ** 2).sum(axis=3)  # (P, N, K)
    index = squared.argmin(axis=2)
    distance = np.sqrt(np.take_along_axis(squared, index[..., None], axis=2)[..., 0])
    return (distance, index) if many else (distance[0], index[0])


def gated_clustering_cost(
    values: np.ndarray, counts: np.ndarray, centres: np.ndarray, gate: tuple[float, float]
) -> np.ndarray:
    """ClusteringCost2.m on distinct values: ``sum_u n_u d_u [TO1 <= d_u <= TO2]``.

    With ``values`` the pixels themselves and ``counts`` all ones this is the listing's pixel-wise
    loop; with :func:`distinct_values` it is the same sum regrouped (see the module docstring).

    Parameters
    ----------
    values : (U, C) ndarray, distinct pixel values (or every pixel)
    counts : (U,) ndarray, pixels per value
    centres : (K, C) or (P, K, C) ndarray
    gate : (TO1, TO2), the distance gate; a pixel counts when ``TO1 <= d <= TO2``

    Returns
    -------
    float64 scalar ndarray for (K, C) centres, (P,) ndarray for (P, K, C).

    Examples
    --------
    Grey levels 0, 10, 40 (one pixel each), one centre at 0: distances 0, 10, 40; the gate
    [5, 20] keeps only the 10.

    >>> values = np.array([[0.0], [10.0], [40.0]]); counts = np.ones(3)
    >>> float(gated_clustering_cost(values, counts, np.array([[0.0]]), (5.0, 20.0)))
    10.0
    """
    low, high = float(gate[0]), float(gate[1])
    distance, _ = nearest_centre_distance(values, centres)
    inside = (distance >= low) & (distance <= high)
    return np.where(inside, distance, 0.0) @ np.asarray(counts, dtype=np.float64)


@dataclass(frozen=True)
class ThesisClusters:
    """Result of :func:`genetic_clusters_thesis`.

    Attributes
    ----------
    centres : (K, C) float64 ndarray, in the GA's order (row 0 = the listing's region 1)
    labels : (H, W) int ndarray, each pixel's nearest centre (0 .. K - 1)
    cost : float, the gated cost of ``centres``
    gate : (TO1, TO2)
    generations : int, generations run
    evaluations : int, candidate centre sets evaluated (population x (generations + 1))
    """

    centres: np.ndarray
    labels: np.ndarray
    cost: float
    gate: tuple[float, float]
    generations: int
    evaluations: int


def genetic_clusters_thesis(
    image: np.ndarray,
    gate: tuple[float, float],
    *,
    n_clusters: int = THESIS_CLUSTERS,
    channels: int = THESIS_CHANNELS,
    population: int = THESIS_POPULATION,
    generations: int = THESIS_GENERATIONS,
    seed: int | np.random.Generator | None = 0,
) -> ThesisClusters:
    """GACluster.m: cluster a frame's pixels around ``n_clusters`` centres under the gated cost.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray, the IR frame (0-255 scale)
    gate : (TO1, TO2), the cost's distance gate (GACluster.m: ``OptimumThreshold(T1, T2, X)``,
        whose listing the thesis does not give; see ``preprocessing.trf_thesis``)
    n_clusters : int >= 1, ``k`` (2)
    channels : int, feature channels of a (H, W) frame, repeated (3, as the JPEG the listing reads)
    population : int >= 5, population size (200)
    generations : int >= 1 (50)
    seed : int, Generator or None; the same seed gives the same result

    Returns
    -------
    :class:`ThesisClusters`.

    Raises
    ------
    ValueError
        ``n_clusters < 1``, ``population < 5``, ``generations < 1``, ``TO1 > TO2``, or a frame
        that is not (H, W) / (H, W, C).
    """
    if n_clusters < 1 or population < 5 or generations < 1:
        raise ValueError(
            f"n_clusters ({n_clusters}) must be >= 1, population ({population}) >= 5 and "
            f"generations ({generations}) >= 1"
        )
    if float(gate[0]) > float(gate[1]):
        raise ValueError(f"gate must be (TO1, TO2) with TO1 <= TO2, got {tuple(gate)}")
    image = np.asarray(image)
    values, counts = distinct_values(image, None if image.ndim == 3 else channels)
    n_features = values.shape[1]
    # VarMin / VarMax of GACluster.m: each channel's range over the pixels, for every centre.
    low, high = values.min(axis=0), values.max(axis=0)
    high = np.where(high > low, high, low + 1.0)  # a constant channel still needs a bound
    bounds = [(float(low[c]), float(high[c])) for _ in range(n_clusters) for c in range(n_features)]
    rng = np.random.default_rng(seed)
    lower, upper = np.array(bounds).T
    start = rng.uniform(lower, upper, (population, lower.size))

    def population_cost(members: np.ndarray) -> np.ndarray:
        # SciPy's vectorised call passes (K * C, P): one column per population member.
        centres = members.T.reshape(-1, n_clusters, n_features)
        return gated_clustering_cost(values, counts, centres, gate)

    result = differential_evolution(
        population_cost,
        bounds=bounds,
        maxiter=generations,
        init=start,
        tol=0.0,
        polish=False,
        rng=rng,
        vectorized=True,
        updating="deferred",
    )
    centres = result.x.reshape(n_clusters, n_features)
    pixels = image.reshape(-1, image.shape[2]) if image.ndim == 3 else image.reshape(-1, 1)
    # Distances depend on a pixel's value only: label the distinct values, then the pixels.
    grey = image.ndim == 2
    if grey and image.dtype == np.uint8:
        lookup = np.zeros(256, np.int64)
        _, value_labels = nearest_centre_distance(values, centres)
        lookup[values[:, 0].astype(np.int64)] = value_labels
        labels = lookup[image]
    else:
        features = np.repeat(pixels, n_features, axis=1) if grey else pixels
        labels = nearest_centre_distance(features, centres)[1].reshape(image.shape[:2])
    return ThesisClusters(
        centres=centres,
        labels=labels,
        cost=float(gated_clustering_cost(values, counts, centres, gate)),
        gate=(float(gate[0]), float(gate[1])),
        generations=int(result.nit),
        evaluations=int(population * (result.nit + 1)),
    )
