"""The run folder written by ``python train.py --out RUN``: paths, JSON files, stage state.

Contract (shared with export.py and the comparison): ``run.json``, ``args.json``,
``metrics.json``, ``history.json``, the models ``deepfusenet.keras``, ``finetune_visual.keras``,
``finetune_thermal.keras``, ``safe_cnn.keras``, ``bottleneck_{visual,thermal}.keras``, plus
``autoencoder_{visual,thermal}.keras``, ``plots/*.png``, ``checkpoints/`` (per-epoch resume
state), ``state.json`` (which stages are finished) and ``linear_probe.npz`` (the fitted linear
probes' coefficients, :mod:`deepfusenet.training.probe_weights`). Every file is written
atomically.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from preprocessing.atomic_io import write_json_atomic


def json_safe(value: Any, *, nan_as_text: bool = False) -> Any:
    """``value`` made strict-JSON serialisable, recursively.

    Dict keys become ``str``, tuples and NumPy arrays lists, NumPy scalars Python numbers, paths
    ``str``; NaN and infinities become ``None`` (``null``), or with ``nan_as_text`` the text
    ``"nan"`` / ``"inf"`` / ``"-inf"``.

    Examples
    --------
    >>> json_safe({1: (float("nan"), Path("a"))})
    {'1': [None, 'a']}
    >>> json_safe([float("-inf")], nan_as_text=True)
    ['-inf']
    """
    if isinstance(value, dict):
        return {str(k): json_safe(v, nan_as_text=nan_as_text) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v, nan_as_text=nan_as_text) for v in value]
    if hasattr(value, "tolist") and callable(value.tolist):  # NumPy arrays and scalars
        return json_safe(value.tolist(), nan_as_text=nan_as_text)
    if isinstance(value, float) and not math.isfinite(value):
        return str(value) if nan_as_text else None
    if isinstance(value, Path):
        return str(value)
    return value


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically (NaN/inf become null)."""
    return write_json_atomic(path, json_safe(data), indent=2, allow_nan=False)


def read_json(path: str | Path, default: Any = None) -> Any:
    """Parsed JSON of ``path``, or ``default`` when the file does not exist."""
    path = Path(path)
    if not path.is_file():
        return default
    with open(path, encoding="utf-8") as stream:
        return json.load(stream)


class RunFolder:
    """Paths and bookkeeping of one run folder."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def model_path(self, name: str) -> Path:
        """``RUN/<name>.keras``"""
        return self.root / f"{name}.keras"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def plots(self) -> Path:
        return self.root / "plots"

    def state(self) -> dict:
        """``state.json``: {"completed_stages": [...]}."""
        return read_json(self.root / "state.json", {"completed_stages": []})

    def stage_done(self, stage: str) -> bool:
        return stage in self.state()["completed_stages"]

    def mark_stage_done(self, stage: str) -> None:
        state = self.state()
        if stage not in state["completed_stages"]:
            state["completed_stages"].append(stage)
        write_json(self.root / "state.json", state)

    def has_checkpoints(self, names: list[str]) -> bool:
        """Whether any of ``names`` has a resume checkpoint (its stage began, not finished)."""
        return any(any(self.checkpoints.glob(f"{name}-epoch*.keras")) for name in names)

    def remove_checkpoints(self, names: list[str]) -> None:
        """Delete the resume checkpoints of ``names`` (their stage is finished and saved)."""
        for name in names:
            for path in self.checkpoints.glob(f"{name}-epoch*.keras"):
                path.unlink(missing_ok=True)
            (self.checkpoints / f"{name}.json").unlink(missing_ok=True)
            # the fit's best epoch (deepfusenet.training.best_epoch)
            for path in self.checkpoints.glob(f"{name}-best.*"):
                path.unlink(missing_ok=True)

    def update_json(self, name: str, updates: dict) -> dict:
        """Merge ``updates`` into ``RUN/<name>`` (a JSON object) and write it back atomically."""
        data = read_json(self.root / name, {})
        data.update(updates)
        write_json(self.root / name, data)
        return data
