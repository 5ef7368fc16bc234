"""Saving and loading the kit's Keras models.

:func:`load_model` loads any model a run folder holds (``deepfusenet.keras``, the stream models,
``safe_cnn.keras``, the bottleneck top models, the autoencoders, the dense ``segmenter.keras``
and its checkpoints) with the kit's custom objects registered. The window models
(``deepfusenet.keras``, ``finetune_*.keras``, ``safe_cnn.keras``) contain only standard Keras
layers; the autoencoders carry :class:`~deepfusenet.models.sparsity.KLSparsity`; the segmenter
carries :class:`~deepfusenet.models.segmenter.PadToMultiple` and
:class:`~deepfusenet.models.segmenter.CropToReference` (the compact segmenter of
:mod:`deepfusenet.models.compact_segmenter` too: no other custom layer), and its compiled
checkpoints the loss :class:`~deepfusenet.models.segmenter_loss.BceDiceLoss`.
:func:`save_model` writes atomically: a temp ``.keras`` file in the same folder, then
``os.replace``, so a crash never leaves a truncated model behind.

:func:`saved_layer` is the one place the kit reaches a layer by its name. A ``.keras`` file
restores a model's layers and the names its builder gave them, not the Python handles the
builder held, so the later stages (fine-tuning a reloaded model, fusing reloaded streams,
resuming a run) can only find a layer of a model loaded from disk by that name. The names are
constants of the builder modules (e.g. :data:`deepfusenet.models.fusion.FUSION_FC1`); code holding
a model it built uses the handles the builders give (e.g.
:class:`deepfusenet.models.bottleneck.Head`).
"""

from __future__ import annotations

from pathlib import Path

import keras

from deepfusenet.models.sparsity import KLSparsity
from preprocessing.atomic_io import atomic_path

CUSTOM_OBJECTS = {"KLSparsity": KLSparsity}


def custom_objects() -> dict[str, type]:
    """Every custom class a kit ``.keras`` file may hold, by name.

    The segmenter's and the autoencoder's are imported here, on first use: their modules import
    this one (importing registers them, ``deepfusenet>reconstruction_cost`` included).
    """
    from deepfusenet.models.autoencoder import reconstruction_cost
    from deepfusenet.models.segmenter import CropToReference, PadToMultiple
    from deepfusenet.models.segmenter_loss import BceDiceLoss

    return {
        **CUSTOM_OBJECTS,
        "reconstruction_cost": reconstruction_cost,
        "PadToMultiple": PadToMultiple,
        "CropToReference": CropToReference,
        "BceDiceLoss": BceDiceLoss,
    }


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
    return keras.saving.load_model(path, custom_objects=custom_objects(), compile=compile)


def saved_layer(model: keras.Model, name: str) -> keras.layers.Layer:
    """The layer of ``model`` called ``name``, in a model built here or loaded from ``.keras``.

    Parameters
    ----------
    model : keras.Model
        A kit model (built, or loaded with :func:`load_model`).
    name : str
        The layer's name, one of the builder modules' layer-name constants.

    Returns
    -------
    keras.layers.Layer

    Raises
    ------
    ValueError
        ``model`` has no layer of that name (the message lists the names it has).

    Examples
    --------
    >>> model = keras.Sequential([keras.Input((2,)), keras.layers.Dense(1, name="fc")])
    >>> saved_layer(model, "fc").units
    1
    """
    for layer in model.layers:
        if layer.name == name:
            return layer
    raise ValueError(
        f"model {model.name!r} has no layer {name!r}; its layers are "
        f"{[layer.name for layer in model.layers]} (was it built by another version of the kit?)"
    )


def save_model(model: keras.Model, path: str | Path) -> Path:
    """Save ``model`` (with its optimizer state when compiled) atomically to ``path``."""
    path = Path(path)
    if path.suffix != ".keras":
        raise ValueError(f"model path {path}: the name must end in .keras")
    with atomic_path(path) as temporary:
        model.save(temporary)
    return path
