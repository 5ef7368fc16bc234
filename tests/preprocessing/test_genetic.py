"""The clustering costs equal their pixel-wise evaluation (ungated and ClusteringCost2.m's gated);
the searches are seeded; the gate changes the answer."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.genetic import (
    THESIS_CHANNELS,
    THESIS_CLUSTERS,
    THESIS_GENERATIONS,
    THESIS_POPULATION,
    clustering_cost_histogram,
    distinct_values,
    gated_clustering_cost,
    genetic_clusters_thesis,
    genetic_thresholds,
)
from preprocessing.thermal import histogram


def _clustering_cost_pixels(values, centres) -> float:
    """ClusteringCost2.m as written: ``sum_i min_k |x_i - m_k|`` over every pixel (the reference
    the histogram cost must equal)."""
    x = np.asarray(values, dtype=np.float64).ravel()
    m = np.asarray(centres, dtype=np.float64).ravel()
    return float(np.abs(x[:, None] - m[None, :]).min(axis=1).sum())


def _two_temperatures(seed=0):
    rng = np.random.default_rng(seed)
    values = np.concatenate([rng.normal(70, 8, 1200), rng.normal(170, 10, 800)])
    return np.clip(values, 0, 255).astype(np.uint8).reshape(40, 50)


def test_histogram_cost_equals_pixel_cost_exactly_on_integer_centres():
    image = _two_temperatures()
    counts, edges = histogram(image)
    levels = 0.5 * (edges[:-1] + edges[1:])
    for centres in ([70.0, 170.0], [0.0, 128.0, 255.0], [100.0], [69.5, 170.5]):
        centres = np.array(centres)
        # Every term is an integer or half-integer: both sums are exact, so equal bit for bit.
        assert float(clustering_cost_histogram(counts, levels, centres)) == _clustering_cost_pixels(
            image, centres
        )


def test_histogram_cost_equals_pixel_cost_on_random_centres_and_population():
    image = _two_temperatures(1)
    counts, edges = histogram(image)
    levels = 0.5 * (edges[:-1] + edges[1:])
    population = np.random.default_rng(2).uniform(0, 255, (16, 3))
    batched = clustering_cost_histogram(counts, levels, population)
    assert batched.shape == (16,)
    for member, cost in zip(population, batched, strict=True):
        assert cost == pytest.approx(_clustering_cost_pixels(image, member), rel=1e-12)


def test_genetic_thresholds_finds_the_two_modes_and_is_repeatable():
    image = _two_temperatures()
    result = genetic_thresholds(image, 2, seed=5)
    assert result.generations == 50
    assert result.centres[0] == pytest.approx(70, abs=3)
    assert result.centres[1] == pytest.approx(170, abs=3)
    assert 100 < result.thresholds[0] < 140
    again = genetic_thresholds(image, 2, seed=5)
    np.testing.assert_array_equal(result.centres, again.centres)
    # The search reaches the optimum of the exact cost over a grid of integer centre pairs.
    counts, edges = histogram(image)
    levels = 0.5 * (edges[:-1] + edges[1:])
    grid = np.array([(a, b) for a in range(50, 100) for b in range(150, 200)], float)
    assert result.cost <= clustering_cost_histogram(counts, levels, grid).min() * (1 + 1e-6)


def test_genetic_thresholds_three_clusters_sorted():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.normal(m, 6, 700) for m in (30, 120, 220)])
    image = np.clip(values, 0, 255).astype(np.uint8).reshape(30, 70)
    result = genetic_thresholds(image, 3, seed=0)
    np.testing.assert_allclose(result.centres, [30, 120, 220], atol=4)
    assert np.all(np.diff(result.thresholds) > 0)


def test_genetic_thresholds_rejects_bad_arguments():
    with pytest.raises(ValueError, match="n_clusters must be >= 2"):
        genetic_thresholds(np.zeros((4, 4), np.uint8), 1)
    with pytest.raises(ValueError, match="single grey level"):
        genetic_thresholds(np.zeros((4, 4), np.uint8), 2)


# The thesis's genetic clustering: GACluster.m with ClusteringCost2.m's gated cost.


def _gated_cost_pixels(image, centres, gate, channels=3) -> float:
    """ClusteringCost2.m as written: over every pixel, ``d = min_k ||x - m_k||`` (pdist2 + min),
    summed where ``TO1 <= d <= TO2`` (the reference the distinct-value cost must equal)."""
    x = np.asarray(image, dtype=np.float64).reshape(-1, 1).repeat(channels, axis=1)
    m = np.asarray(centres, dtype=np.float64)
    total = 0.0
    for pixel in x:
        d = min(float(np.sqrt(((pixel - centre) ** 2).sum())) for centre in m)
        if gate[0] <= d <= gate[1]:
            total += d
    return total


def test_gated_cost_hand_worked_example():
    # Grey levels 0, 10, 40, 40 read as 3 equal channels; one centre at (0, 0, 0): distances
    # 0, 10 sqrt(3) = 17.32, 40 sqrt(3) = 69.28 (twice). Gate [5, 20] keeps 17.32 only; gate
    # [0, 100] keeps all: 17.32 + 2 * 69.28 = 155.88.
    image = np.array([[0, 10, 40, 40]], np.uint8)
    values, counts = distinct_values(image, channels=3)
    np.testing.assert_array_equal(values, [[0, 0, 0], [10, 10, 10], [40, 40, 40]])
    np.testing.assert_array_equal(counts, [1, 1, 2])
    centre = np.zeros((1, 3))
    assert float(gated_clustering_cost(values, counts, centre, (5, 20))) == pytest.approx(
        10 * np.sqrt(3)
    )
    assert float(gated_clustering_cost(values, counts, centre, (0, 100))) == pytest.approx(
        90 * np.sqrt(3)
    )
    # The gate is closed on both ends, as the listing's (TO1 <= d) && (d <= TO2).
    assert float(gated_clustering_cost(values, counts, centre, (0, 0))) == 0.0
    assert float(gated_clustering_cost(values[:2], counts[:2], centre, (10 * np.sqrt(3), 50))) == (
        pytest.approx(10 * np.sqrt(3))
    )


@pytest.mark.parametrize("gate", [(0.0, 1e9), (20.0, 90.0), (60.0, 150.0), (0.0, 0.0)])
@pytest.mark.parametrize("dtype", [np.uint8, np.float32])
def test_gated_cost_on_distinct_values_equals_pixel_wise(gate, dtype):
    rng = np.random.default_rng(3)
    image = _two_temperatures(4)[:12, :20].astype(dtype)
    if dtype == np.float32:
        image = image + rng.uniform(0, 1, image.shape).astype(np.float32)  # non-integer levels
    values, counts = distinct_values(image, channels=3)
    assert counts.sum() == image.size
    population = rng.uniform(0, 255, (8, 2, 3))
    batched = gated_clustering_cost(values, counts, population, gate)
    assert batched.shape == (8,)
    for member, cost in zip(population, batched, strict=True):
        assert cost == pytest.approx(_gated_cost_pixels(image, member, gate), rel=1e-12, abs=1e-9)


def test_the_gate_changes_the_answer():
    """Dropping ClusteringCost2.m's gate does change the optimum (the old docstring said not)."""
    image = _two_temperatures()  # grey-level modes near 70 and 170
    ungated = genetic_thresholds(image, 2, seed=0)
    np.testing.assert_allclose(ungated.centres, [70, 170], atol=3)
    gate = (0.0, 50.0)  # count only pixels within 50 grey levels (x sqrt 3) of their centre
    gated = genetic_clusters_thesis(image, gate, seed=0)
    values, counts = distinct_values(image, channels=3)
    at_modes = np.repeat(ungated.centres[:, None], 3, axis=1)
    cost_at_modes = float(gated_clustering_cost(values, counts, at_modes, gate))
    # The gated search beats the modes by pushing pixels out of the gate, far from the modes.
    assert gated.cost < 0.1 * cost_at_modes
    grey_centres = np.sort(gated.centres.mean(axis=1))
    assert np.abs(grey_centres - np.array([70, 170])).max() > 20
    # With a gate that lets every pixel count, the thesis's search finds the modes as well.
    everything = genetic_clusters_thesis(image, (0.0, np.inf), seed=0)
    np.testing.assert_allclose(np.sort(everything.centres.mean(axis=1)), [70, 170], atol=3)


def test_genetic_clusters_thesis_settings_labels_and_repeatability():
    image = _two_temperatures()
    result = genetic_clusters_thesis(image, (0.0, np.inf), seed=7)
    assert result.centres.shape == (THESIS_CLUSTERS, THESIS_CHANNELS) == (2, 3)
    assert (THESIS_POPULATION, THESIS_GENERATIONS) == (200, 50)
    assert result.generations == 50 and result.evaluations == 200 * 51
    # Labels: nearest centre of each pixel, computed pixel by pixel.
    pixels = image.reshape(-1, 1).repeat(3, axis=1).astype(float)
    distance = np.linalg.norm(pixels[:, None, :] - result.centres[None], axis=2)
    np.testing.assert_array_equal(result.labels.ravel(), distance.argmin(axis=1))
    again = genetic_clusters_thesis(image, (0.0, np.inf), seed=7)
    np.testing.assert_array_equal(result.centres, again.centres)
    with pytest.raises(ValueError, match="TO1 <= TO2"):
        genetic_clusters_thesis(image, (10.0, 5.0))
    with pytest.raises(ValueError, match="population"):
        genetic_clusters_thesis(image, (0.0, 1.0), population=2)
