"""Saving and loading the kit's Keras models.

:func:`load_model` loads any model a run folder holds (``deepfusenet.keras``, the stream models,
``safe_cnn.keras``, the bottleneck top models, the autoencoders) with the kit's custom objects
registered. The inference models (``deepfusenet.keras``, ``finetune_*.keras``, ``safe_cnn.keras``)
contain only standard Keras layers; the autoencoders carry :class:`~deepfusenet.models.sparsity.KLSparsity`.
:func:`save_model` writes atomically: a temp ``.keras`` file in the same folder, then
``os.replace``, so a crash never leaves a truncated model behind.
"""

from __future__ import annotations

from pathlib import Path

import keras

from deepfusenet.models.sparsity import KLSparsity
from preprocessing.atomic_io import atomic_path

CUSTOM_OBJECTS = {"KLSparsity": KLSparsity}


def load_model(path: str | Path, *, compile: bool = True) -> keras.Model:
    """Load a ``.keras`` model written by the kit.

    Raises
    ------
    ValueError
        The file is missing or is not a ``.keras`` file.
    """
    path = Path(path)
    if path.suffix != ".keras":
        raise ValueError(f"model file {path}: expected a .keras file written by train.py")
    if not path.is_file():
        raise ValueError(f"model file {path} does not exist; train it with train.py first")
    return keras.saving.load_model(path, custom_objects=CUSTOM_OBJECTS, compile=compile)


def save_model(model: keras.Model, path: str | Path) -> Path:
    """Save ``model`` (with its optimizer state when compiled) atomically to ``path``."""
    path = Path(path)
    if path.suffix != ".keras":
        raise ValueError(f"model path {path}: the name must end in .keras")
    with atomic_path(path) as temporary:
        model.save(temporary)
    return path
