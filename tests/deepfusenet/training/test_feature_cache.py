"""The on-disk feature cache: hits, invalidation by key, atomic writes, no pickles."""

from __future__ import annotations

import json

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


def _filled_cache(root, warnings: list[str]) -> FeatureCache:
    cache = FeatureCache(root, {"k": 1, "size": 32}, warn=warnings.append)
    cache.save("train", np.arange(1000, dtype=np.float32))
    cache.save("val", np.arange(10, dtype=np.float32))
    return cache


@pytest.mark.parametrize("keep", [0, 40, 500])  # bytes kept: empty, inside the header, in the data
def test_a_truncated_array_is_announced_and_recomputed(tmp_path, keep):
    warnings: list[str] = []
    cache = _filled_cache(tmp_path, warnings)
    path = cache.path("train")
    path.write_bytes(path.read_bytes()[:keep])
    again = FeatureCache(tmp_path, {"k": 1, "size": 32}, warn=warnings.append)
    array, hit = again.get_or_compute("train", lambda: np.full(1000, 7.0, np.float32))
    assert not hit and np.all(array == 7.0)
    assert len(warnings) == 1 and str(path) in warnings[0] and "damaged" in warnings[0]
    assert np.all(np.load(path) == 7.0)  # rebuilt on disk
    assert again.get_or_compute("val", lambda: None)[1]  # the intact array is still a hit


@pytest.mark.parametrize(
    "damage, said",
    [
        ('{"k": 1, "size": 64}', "records other settings"),
        ('{"k": 1, "si', "not readable JSON"),
        (None, "missing beside cached arrays"),
    ],
)
def test_a_bad_key_file_empties_the_key_folder(tmp_path, damage, said):
    warnings: list[str] = []
    cache = _filled_cache(tmp_path, warnings)
    key_file = cache.folder / "key.json"
    if damage is None:
        key_file.unlink()
    else:
        key_file.write_text(damage)
    calls = []
    again = FeatureCache(tmp_path, {"k": 1, "size": 32}, warn=warnings.append)
    for name in ("train", "val"):
        _, hit = again.get_or_compute(name, lambda: calls.append(1) or np.zeros(3, np.float32))
        assert not hit
    assert len(calls) == 2 and len(warnings) == 1
    assert str(key_file) in warnings[0] and said in warnings[0]
    assert json.loads(key_file.read_text()) == {"k": 1, "size": 32}  # a true key.json again


def test_the_default_warning_goes_to_the_console(tmp_path, capsys):
    cache = FeatureCache(tmp_path, {"k": 1})
    cache.save("x", np.ones(3, np.float32))
    cache.path("x").write_bytes(b"garbage")
    assert FeatureCache(tmp_path, {"k": 1}).load("x") is None
    err = capsys.readouterr().err
    assert err.startswith("warning: feature cache ") and str(cache.path("x")) in err
