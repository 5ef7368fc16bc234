"""``--engine auto``'s decision cache: what it measured for one model file on one CPU, as JSON.

A decision is only valid for the same model file(s) (resolved path, size, modification time), the
same CPU (model name, feature flags, cores), the same engine versions (onnxruntime, OpenVINO) and
the same request (``--engine-precision``, ``--threads``): :func:`decision_key`. One JSON file per
model path (:func:`decision_file`) holds the key and the decision; a later open whose key equals
it reuses the decision, one whose key differs measures again and replaces it (naming what
changed). Written atomically (temp + rename, :func:`preprocessing.atomic_io.write_bytes_atomic`),
so a crash never leaves half a decision.

Folder: ``~/.cache/deepfusenet/auto_engine/`` beside OpenVINO's compiled-model cache
(``~/.cache/deepfusenet/openvino/``), or ``<cache_dir>/auto_engine/`` where the runtime is given a
cache folder (``--engine-cache``). NumPy-free, TensorFlow-free.
"""

from __future__ import annotations

import hashlib
import json
from importlib import metadata
from pathlib import Path
from typing import Any

from preprocessing.atomic_io import write_bytes_atomic

#: the folder decisions go to when no cache folder is given
DEFAULT_DIR = Path.home() / ".cache" / "deepfusenet" / "auto_engine"
#: the sub-folder of a given cache folder (``--engine-cache``) that holds them
SUBFOLDER = "auto_engine"
#: the decision file's format; another one is measured again
VERSION = 1


def decisions_dir(cache_dir: str | Path | None) -> Path:
    """Where decisions are kept: :data:`DEFAULT_DIR`, or ``cache_dir / auto_engine``."""
    return DEFAULT_DIR if cache_dir is None else Path(cache_dir) / SUBFOLDER


def _version(package: str) -> str | None:
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def file_identity(path: Path) -> dict[str, Any]:
    """``{"path", "size", "mtime_ns"}`` of a model file: it changes when the file is rewritten."""
    stat = path.stat()
    return {"path": str(path.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}


def decision_key(
    files: list[Path], cpu: Any, *, precision: str | None, threads: int | None
) -> dict[str, Any]:
    """Everything a decision depends on.

    Parameters
    ----------
    files : the model files measured (the given one, and the int8 / fp32 file beside it)
    cpu : :class:`deepfusenet.runtime.hardware.Cpu`
    precision, threads : the ``--engine-precision`` and ``--threads`` asked for
    """
    return {
        "version": VERSION,
        "files": [file_identity(path) for path in files],
        "cpu": cpu.model,
        "flags": sorted(cpu.flags),
        "cores": cpu.cores,
        "onnxruntime": _version("onnxruntime"),
        "openvino": _version("openvino"),
        "precision": precision,
        "threads": threads,
    }


def decision_file(directory: Path, model: Path) -> Path:
    """The decision file of ``model`` in ``directory``: its stem and a hash of its resolved path."""
    digest = hashlib.sha1(str(model.resolve()).encode()).hexdigest()[:12]
    return directory / f"{model.stem}-{digest}.json"


def read_decision(
    directory: Path, model: Path, key: dict[str, Any]
) -> tuple[dict[str, Any] | None, str]:
    """The cached decision of ``model`` if its key is ``key``, and why not otherwise.

    Returns
    -------
    decision : the ``"decision"`` object written by :func:`write_decision`, or None
    status : ``"reused"``, ``"none cached"``, ``"unreadable (...)"`` or ``"key changed (cpu,
        files, ...)"``: what the line printed says
    """
    path = decision_file(directory, model)
    if not path.is_file():
        return None, "none cached"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        cached_key, decision = document["key"], document["decision"]
    except (OSError, ValueError, KeyError, TypeError) as error:
        return None, f"unreadable ({path}: {error})"
    if cached_key != key:
        changed = sorted(
            name for name in set(key) | set(cached_key) if key.get(name) != cached_key.get(name)
        )
        return None, f"key changed ({', '.join(changed)})"
    return decision, "reused"


def write_decision(
    directory: Path, model: Path, key: dict[str, Any], decision: dict[str, Any]
) -> Path:
    """Write ``{"key": key, "decision": decision}`` for ``model`` atomically; its path."""
    path = decision_file(directory, model)
    document = {"key": key, "decision": decision}
    return write_bytes_atomic(path, json.dumps(document, indent=2).encode())
