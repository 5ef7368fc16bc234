"""Modality dropout: whole streams, at the right rate, never both."""

from __future__ import annotations

import numpy as np
import pytest
import tensorflow as tf

from deepfusenet.data.modality_dropout import drop_modalities
from deepfusenet.models.segmenter import MISSING_STREAM_PIXEL


@pytest.mark.parametrize("probability", [0.0, 0.3, 1.0])
def test_whole_streams_are_dropped_at_the_rate_and_never_both(probability):
    batch = 4000
    visual = tf.fill([batch, 4, 5, 3], 10.0)
    thermal = tf.fill([batch, 4, 5, 3], 200.0)
    seed = tf.constant([1, 2], tf.int64)
    out_visual, out_thermal, present = drop_modalities(visual, thermal, seed, probability)
    out_visual, out_thermal, present = map(np.asarray, (out_visual, out_thermal, present))
    missing = np.asarray(MISSING_STREAM_PIXEL, np.float32)
    visual_dropped = np.all(out_visual == missing, axis=(1, 2, 3))
    thermal_dropped = np.all(out_thermal == missing, axis=(1, 2, 3))
    # a sample is either untouched or entirely replaced
    assert np.all(visual_dropped | np.all(out_visual == 10.0, axis=(1, 2, 3)))
    assert np.all(thermal_dropped | np.all(out_thermal == 200.0, axis=(1, 2, 3)))
    assert not np.any(visual_dropped & thermal_dropped)
    np.testing.assert_array_equal(present, np.stack([~visual_dropped, ~thermal_dropped], 1))
    tolerance = 4 * np.sqrt(0.25 / batch)
    assert visual_dropped.mean() == pytest.approx(probability / 2, abs=tolerance)
    assert thermal_dropped.mean() == pytest.approx(probability / 2, abs=tolerance)


def test_a_probability_outside_zero_one_is_refused():
    images = tf.zeros([1, 2, 2, 3])
    with pytest.raises(ValueError, match="modality_dropout=1.5"):
        drop_modalities(images, images, tf.constant([0, 0], tf.int64), 1.5)
