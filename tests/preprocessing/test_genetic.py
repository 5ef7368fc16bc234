"""The histogram clustering cost equals ClusteringCost2.m's pixel-wise cost; the search is seeded."""

from __future__ import annotations

import numpy as np
import pytest

from preprocessing.genetic import clustering_cost_histogram, genetic_thresholds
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
