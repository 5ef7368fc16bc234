"""The windowed-inference loop on a NumPy stand-in model: padding, pooling regions, batches."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.runtime.windowed_inference import (
    frame_window_origins,
    probability_map,
    resolve_label_region,
    resolve_windows,
)


def red_share(visual: np.ndarray, thermal: np.ndarray) -> np.ndarray:
    """Vegetation probability of each window: the share of its pixels with red > 128."""
    assert visual.dtype == thermal.dtype == np.float32 and visual.shape == thermal.shape
    return (visual[..., 0] > 128).mean(axis=(1, 2))


def test_defaults_and_refusals_of_the_window_geometry():
    assert resolve_windows(8) == (8, 4)
    assert resolve_windows(8, 5) == (5, 2)
    assert resolve_windows(8, 1) == (1, 1)
    with pytest.raises(ValueError, match="must be positive"):
        resolve_windows(8, 4, -1)


@pytest.mark.parametrize(
    ("override", "trained", "expected"),
    [(None, None, None), (None, 4, 4), (None, 8, None), (None, 24, None), (6, 4, 6), (8, 4, 8)],
)
def test_the_label_region_is_the_override_else_the_models_own_when_smaller(
    override, trained, expected
):
    assert resolve_label_region(8, override, trained) == expected


def test_an_override_outside_the_window_is_refused():
    with pytest.raises(ValueError, match=r"label_region \(9\) must lie in 1..window \(8\)"):
        resolve_label_region(8, 9, None)


def test_a_frame_smaller_than_the_window_is_padded_by_edge_replication():
    visual = np.zeros((3, 5, 3), np.uint8)
    visual[:, -1, 0] = 255  # the last column is red; padding replicates it to the right
    origins = frame_window_origins((3, 5), 8, 4)
    assert origins.tolist() == [[0, 0]]
    probability = probability_map(red_share, visual, np.zeros((3, 5)), image_size=8)
    # window 8 x 8: columns 4..7 red (the last column and its 3 copies) -> half the pixels
    np.testing.assert_allclose(probability, 0.5)
    assert probability.shape == (3, 5) and probability.dtype == np.float32


def test_centre_pooling_and_batching_do_not_depend_on_batch_size():
    rng = np.random.default_rng(1)
    visual = rng.integers(0, 256, (20, 30, 3), dtype=np.uint8)
    thermal = rng.random((20, 30)).astype(np.float32) * 255
    maps = [
        probability_map(red_share, visual, thermal, image_size=8, batch_size=b, label_region=4)
        for b in (1, 7, 1000)
    ]
    np.testing.assert_array_equal(maps[0], maps[1])
    np.testing.assert_array_equal(maps[0], maps[2])
    whole = probability_map(red_share, visual, thermal, image_size=8)
    assert not np.array_equal(maps[0], whole)
    trained = probability_map(red_share, visual, thermal, image_size=8, trained_label_region=4)
    np.testing.assert_array_equal(trained, maps[0])


def test_windows_are_resized_to_the_model_input_and_the_answer_is_checked():
    seen = []

    def predict(visual, thermal):
        seen.append(visual.shape)
        return np.zeros(len(visual))

    probability_map(predict, np.zeros((12, 12, 3), np.uint8), np.zeros((12, 12)), image_size=4,
                    window=12)  # fmt: skip
    assert seen == [(1, 4, 4, 3)]
    with pytest.raises(ValueError, match=r"predict returned shape \(1, 2\) for 1 windows"):
        probability_map(
            lambda v, t: np.zeros((len(v), 2)),
            np.zeros((4, 4, 3), np.uint8),
            np.zeros((4, 4)),
            image_size=4,
        )
    with pytest.raises(ValueError, match="differ in size"):
        probability_map(red_share, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5)), image_size=4)
    with pytest.raises(ValueError, match="must be positive"):
        probability_map(
            red_share, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4)), image_size=4, batch_size=0
        )


def test_progress_bar_of_the_batches(capsys):
    probability_map(
        red_share,
        np.zeros((8, 40, 3), np.uint8),
        np.zeros((8, 40)),
        image_size=8,
        batch_size=1,
        show_progress=True,
    )
    assert "windows [" in capsys.readouterr().err
