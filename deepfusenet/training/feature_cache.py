"""An on-disk cache of feature arrays, keyed so that a stale cache is never reused.

Layout: ``CACHE_ROOT/<key>/<name>.npy`` plus ``CACHE_ROOT/<key>/key.json`` (the fields the key was
made from, for humans). The key is the sha256 of every input that changes the features (dataset
fingerprint, backbone, weights identity, image size, precision, layer, augmentation copy...):
change any of them and a different folder is used. Arrays are written atomically (temp file in
the same folder, then ``os.replace``) and read with ``allow_pickle=False``.

A cache damaged on disk is rebuilt, never used and never a crash: an array that does not load
(truncated or garbled ``.npy``) is removed and recomputed, and a key folder whose ``key.json`` is
unreadable, missing beside arrays, or records other fields than the key's is emptied; each case
is announced on the console (standard error) naming the file.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from collections.abc import Callable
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


def warn_on_console(message: str) -> None:
    """Print ``warning: MESSAGE`` on standard error (the cache's default announcement)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


class FeatureCache:
    """Named arrays stored under one key folder.

    Parameters
    ----------
    root : the cache root folder
    fields : everything the cached features depend on (see module docstring)
    warn : called with a message when a damaged cache file is found and rebuilt
    """

    def __init__(
        self,
        root: str | Path,
        fields: dict[str, Any],
        warn: Callable[[str], None] = warn_on_console,
    ):
        self.fields = dict(fields)
        self.key = cache_key(self.fields)
        self.folder = Path(root) / self.key
        self.warn = warn
        self._key_checked = False

    def _recorded_fields(self) -> dict:
        """``fields`` as ``key.json`` stores them (JSON round trip, ``default=str``)."""
        return json.loads(json.dumps(self.fields, sort_keys=True, default=str))

    def _check_key_file(self) -> None:
        """Empty the key folder when its ``key.json`` does not vouch for its arrays (once)."""
        if self._key_checked or not self.folder.is_dir():
            self._key_checked = True
            return
        self._key_checked = True
        key_file = self.folder / "key.json"
        arrays = list(self.folder.glob("*.npy"))
        problem = None
        if key_file.is_file():
            try:
                recorded = json.loads(key_file.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
                problem = f"is not readable JSON ({error})"
            else:
                if recorded != self._recorded_fields():
                    problem = "records other settings than its key"
        elif arrays:
            problem = "is missing beside cached arrays"
        if problem is not None:
            self.warn(
                f"feature cache {key_file} {problem}; the {len(arrays)} cached arrays of "
                f"{self.folder} are not trusted, they are removed and recomputed"
            )
            shutil.rmtree(self.folder)

    def path(self, name: str) -> Path:
        """File of array ``name``."""
        return self.folder / f"{name}.npy"

    def load(self, name: str) -> np.ndarray | None:
        """The cached array, or None when it is not (fully) written yet or damaged (removed)."""
        self._check_key_file()
        path = self.path(name)
        if not path.is_file():
            return None
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError, EOFError) as error:
            self.warn(f"feature cache {path} is damaged ({error}); it is removed and recomputed")
            path.unlink(missing_ok=True)
            return None

    def save(self, name: str, array: np.ndarray) -> None:
        """Store ``array`` atomically; also records ``key.json`` the first time."""
        self._check_key_file()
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
