"""An on-disk cache of feature arrays, keyed so that a stale cache is never reused.

Layout: ``CACHE_ROOT/<key>/<name>.npy`` plus ``CACHE_ROOT/<key>/key.json`` (the fields the key was
made from, for humans). The key is the sha256 of every input that changes the features (dataset
fingerprint, backbone, weights identity, image size, precision, layer, augmentation copy...):
change any of them and a different folder is used. Arrays are written atomically (temp file in
the same folder, then ``os.replace``) and read with ``allow_pickle=False``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from preprocessing.atomic_io import atomic_path, write_json_atomic


def cache_key(fields: dict[str, Any]) -> str:
    """sha256 (first 20 hex digits) of ``fields`` serialised as sorted JSON."""
    text = json.dumps(fields, sort_keys=True, default=str)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def model_weights_digest(model) -> str:
    """sha256 (first 16 hex digits) of a model's weight values, in order."""
    digest = hashlib.sha256()
    for weight in model.weights:
        value = np.ascontiguousarray(np.asarray(weight.numpy(), dtype=np.float32))
        digest.update(str(value.shape).encode())
        digest.update(value.tobytes())
    return digest.hexdigest()[:16]


def atomic_save_npy(path: Path, array: np.ndarray) -> None:
    """``np.save`` into a temp file beside ``path`` then rename it to ``path``."""
    with atomic_path(path) as temporary, open(temporary, "wb") as stream:
        np.save(stream, np.ascontiguousarray(array), allow_pickle=False)  # any name works


class FeatureCache:
    """Named arrays stored under one key folder.

    Parameters
    ----------
    root : the cache root folder
    fields : everything the cached features depend on (see module docstring)
    """

    def __init__(self, root: str | Path, fields: dict[str, Any]):
        self.fields = dict(fields)
        self.key = cache_key(self.fields)
        self.folder = Path(root) / self.key

    def path(self, name: str) -> Path:
        """File of array ``name``."""
        return self.folder / f"{name}.npy"

    def load(self, name: str) -> np.ndarray | None:
        """The cached array, or None when it is not (fully) written yet."""
        path = self.path(name)
        if not path.is_file():
            return None
        return np.load(path, allow_pickle=False)

    def save(self, name: str, array: np.ndarray) -> None:
        """Store ``array`` atomically; also records ``key.json`` the first time."""
        key_file = self.folder / "key.json"
        if not key_file.is_file():
            write_json_atomic(key_file, self.fields, indent=2, sort_keys=True, default=str)
        atomic_save_npy(self.path(name), array)

    def get_or_compute(self, name: str, compute) -> tuple[np.ndarray, bool]:
        """Return ``(array, was_cached)``; ``compute()`` is called only on a miss."""
        cached = self.load(name)
        if cached is not None:
            return cached, True
        array = np.asarray(compute())
        self.save(name, array)
        return array, False
