"""The on-disk feature cache: hits, invalidation by key, atomic writes, no pickles."""

from __future__ import annotations

import numpy as np
import pytest

from deepfusenet.training.feature_cache import FeatureCache, cache_key


def test_hit_after_miss_and_key_invalidation(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return np.arange(6, dtype=np.float32).reshape(2, 3)

    fields = {"data_fingerprint": "abc", "backbone": "vgg16", "image_size": 32}
    first, hit = FeatureCache(tmp_path, fields).get_or_compute("train", compute)
    again, hit_again = FeatureCache(tmp_path, fields).get_or_compute("train", compute)
    assert (hit, hit_again, len(calls)) == (False, True, 1)
    np.testing.assert_array_equal(first, again)
    for change in ({"data_fingerprint": "abd"}, {"image_size": 64}, {"backbone": "resnet50"}):
        _, hit = FeatureCache(tmp_path, {**fields, **change}).get_or_compute("train", compute)
        assert not hit
    assert len(calls) == 4
    assert cache_key(fields) == cache_key(dict(reversed(fields.items())))


def test_atomic_files_and_no_pickle(tmp_path):
    cache = FeatureCache(tmp_path, {"k": 1})
    cache.save("x", np.ones((3,), dtype=np.float32))
    assert sorted(p.name for p in cache.folder.iterdir()) == ["key.json", "x.npy"]
    with pytest.raises(ValueError):
        cache.save("objects", np.array([{"a": 1}], dtype=object))
    assert sorted(p.name for p in cache.folder.iterdir()) == ["key.json", "x.npy"]  # no temp left
    assert cache.load("objects") is None
