"""The convolutional base of one stream (VGG16 by default, ResNet50/101/152 selectable).

Each stream (``visual``, ``thermal``) gets its own copy of the base, named ``<stream>_<backbone>``
(e.g. ``visual_vgg16``) so that two of them fit in one Keras 3 model without clashing names.

The network takes RAW 0-255 RGB pixels. The caffe-style preprocessing the ImageNet backbones were
trained with (RGB -> BGR, then subtract the ImageNet BGR mean) is a frozen 1x1 ``Conv2D`` named
``<stream>_caffe_preprocess`` placed in front of the base: a standard layer, so saved models load
without custom code and convert to ONNX as an ordinary convolution. It computes in float32 even
under the ``mixed_bfloat16`` policy (bfloat16 cannot hold 0-255 pixels minus a mean exactly).

Weights (``--weights``):

- ``auto`` (train.py's default): ImageNet when Keras has the file cached (``~/.keras/models/``)
  or can download it, otherwise random initialisation (:func:`resolve_weights` decides, once per
  run, and says which);
- ``imagenet``: the keras.applications download (fails offline: :class:`WeightsUnavailableError`);
- ``none``: random initialisation;
- a path to a ``.h5`` / ``.weights.h5`` file of the base, or a ``.keras`` model containing layers
  with the base's layer names (copied by name).

Freezing: everything up to and including the *freeze boundary* layer is frozen, the last
convolutional block stays trainable. For VGG16 the kit's boundary is ``block4_pool`` (layers
0-14, as A.13's comment "the first 15 layers" says); A.13's code, ``for layer in
model.layers[:16]``, also freezes ``block5_conv1``, which ``--recipe thesis`` passes as
``boundary``. For the ResNets it is the last layer of stage 4 (``conv4_block*_out``), so stage 5 is
the trainable block.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import keras
import numpy as np
from keras import layers

from deepfusenet.models.model_io import saved_layer

STREAMS = ("visual", "thermal")
IMAGENET_BGR_MEAN = (103.939, 116.779, 123.68)


@dataclass(frozen=True)
class BackboneSpec:
    """What we need to know about one keras.applications conv base."""

    constructor_name: str
    freeze_boundary: str
    min_size: int


BACKBONES: dict[str, BackboneSpec] = {
    "vgg16": BackboneSpec("VGG16", "block4_pool", 32),
    "resnet50": BackboneSpec("ResNet50", "conv4_block6_out", 32),
    "resnet101": BackboneSpec("ResNet101", "conv4_block23_out", 32),
    "resnet152": BackboneSpec("ResNet152", "conv4_block36_out", 32),
}
WEIGHT_SUFFIXES = (".weights.h5", ".h5", ".keras")


AUTO = "auto"
IMAGENET_UNAVAILABLE = "ImageNet unavailable"


class WeightsUnavailableError(RuntimeError):
    """The requested pretrained weights cannot be obtained (e.g. no internet for ``imagenet``)."""


@dataclass(frozen=True)
class WeightsChoice:
    """What ``--weights`` asked for and what the conv bases are initialised from.

    Attributes
    ----------
    requested : the validated ``--weights`` value (``auto``, ``imagenet``, ``none`` or a path)
    resolved : ``imagenet``, ``none`` or the path: what :func:`build_conv_base` is given
    reason : why ``auto`` fell back to ``none`` (the download error), else ``None``
    """

    requested: str
    resolved: str
    reason: str | None = None

    @property
    def label(self) -> str:
        """One line for the console, run.json readers and plot titles.

        ``imagenet``, ``none``, ``none (ImageNet unavailable)`` or the weights file path.
        """
        if self.requested == AUTO and self.resolved == "none":
            return f"none ({IMAGENET_UNAVAILABLE})"
        return self.resolved


def conv_base_name(stream: str, backbone: str) -> str:
    """``<stream>_<backbone>``, the name of a stream's conv base (e.g. ``visual_vgg16``)."""
    return f"{stream}_{validate_backbone_name(backbone)}"


def validate_backbone_name(backbone: str) -> str:
    """Return ``backbone`` lower-cased, or raise ValueError listing the supported names."""
    name = str(backbone).lower()
    if name not in BACKBONES:
        raise ValueError(
            f"unknown backbone {backbone!r}; expected one of {sorted(BACKBONES)} (--backbone)"
        )
    return name


def validate_weights(weights: str | Path) -> str:
    """Check a ``--weights`` value: ``auto``, ``imagenet``, ``none`` or an existing weights file.

    Returns
    -------
    ``"auto"``, ``"imagenet"``, ``"none"`` or the absolute path as a string.

    Raises
    ------
    ValueError
        An unknown keyword, a missing file, or a file with an unsupported suffix.
    """
    text = str(weights)
    if text.lower() in (AUTO, "imagenet", "none"):
        return text.lower()
    path = Path(text).expanduser()
    if not path.name.endswith(WEIGHT_SUFFIXES):
        raise ValueError(
            f"--weights {text!r}: expected 'imagenet', 'none', 'auto' or a path ending in "
            f"{', '.join(WEIGHT_SUFFIXES)}"
        )
    if not path.is_file():
        raise ValueError(f"--weights file {path} does not exist; give an existing file or 'none'")
    return str(path.resolve())


def resolve_weights(weights: str | Path, backbone: str) -> WeightsChoice:
    """Decide what ``--weights`` gives: ``auto`` becomes ``imagenet`` or ``none`` here.

    ``auto`` builds the ImageNet conv base once at its smallest input size, through the same
    keras.applications call :func:`build_conv_base` makes, so a file in Keras' cache
    (``~/.keras/models/``) or a working download means ``imagenet``; any failure means ``none``
    with the error as the reason. Other values are only validated.

    Parameters
    ----------
    weights : a ``--weights`` value (see :func:`validate_weights`)
    backbone : one of :data:`BACKBONES`

    Returns
    -------
    WeightsChoice

    Raises
    ------
    ValueError
        An invalid ``weights`` or ``backbone`` (:func:`validate_weights`).
    """
    requested = validate_weights(weights)
    if requested != AUTO:
        return WeightsChoice(requested, requested)
    backbone = validate_backbone_name(backbone)
    spec = BACKBONES[backbone]
    constructor = getattr(keras.applications, spec.constructor_name)
    try:
        constructor(
            include_top=False,
            weights="imagenet",
            input_shape=(spec.min_size, spec.min_size, 3),
            name=f"probe_{backbone}",
        )
    except Exception as error:  # keras' get_file raises a bare Exception on fetch failure
        return WeightsChoice(AUTO, "none", f"{IMAGENET_UNAVAILABLE}: {error}")
    return WeightsChoice(AUTO, "imagenet")


def caffe_preprocess_layer(name: str) -> layers.Conv2D:
    """A frozen float32 1x1 convolution: raw RGB 0-255 -> BGR minus the ImageNet mean.

    Equivalent to ``keras.applications.vgg16.preprocess_input`` (mode ``caffe``) for
    (..., 3) inputs. The layer is built and its weights set here.
    """
    layer = layers.Conv2D(3, 1, name=name, trainable=False, dtype="float32")
    layer.build((None, None, None, 3))
    kernel = np.zeros((1, 1, 3, 3), dtype=np.float32)
    for out_channel in range(3):
        kernel[0, 0, 2 - out_channel, out_channel] = 1.0  # BGR[out] = RGB[2 - out]
    bias = -np.asarray(IMAGENET_BGR_MEAN, dtype=np.float32)
    layer.set_weights([kernel, bias])
    return layer


#: ``--recipe``'s input scalings: ``caffe`` (the ImageNet backbones' own), ``unit`` (pixels / 255,
#: the dissertation's ``ImageDataGenerator(rescale=1. / 255)``, A.11-A.14)
INPUT_SCALINGS = ("caffe", "unit")


def unit_scale_layer(name: str) -> layers.Conv2D:
    """A frozen float32 1x1 convolution: raw RGB 0-255 -> RGB / 255 in [0, 1] (A.11-A.14's rescale).

    Built like :func:`caffe_preprocess_layer` (a standard layer, an ordinary convolution in ONNX).
    """
    layer = layers.Conv2D(3, 1, name=name, trainable=False, dtype="float32")
    layer.build((None, None, None, 3))
    kernel = (np.eye(3, dtype=np.float32) / 255.0).reshape(1, 1, 3, 3)
    layer.set_weights([kernel, np.zeros(3, dtype=np.float32)])
    return layer


def input_preprocess_layer(stream: str, scaling: str = "caffe") -> layers.Conv2D:
    """The stream's input layer for ``scaling`` (one of :data:`INPUT_SCALINGS`).

    ``caffe``: :func:`caffe_preprocess_layer` named ``<stream>_caffe_preprocess``; ``unit``:
    :func:`unit_scale_layer` named ``<stream>_unit_preprocess``.

    Raises
    ------
    ValueError
        Unknown ``scaling``.
    """
    if scaling == "caffe":
        return caffe_preprocess_layer(f"{stream}_caffe_preprocess")
    if scaling == "unit":
        return unit_scale_layer(f"{stream}_unit_preprocess")
    raise ValueError(f"input scaling {scaling!r}: expected one of {INPUT_SCALINGS}")


def _imagenet_unavailable(backbone: str, error: Exception) -> WeightsUnavailableError:
    return WeightsUnavailableError(
        f"the ImageNet weights of {backbone} cannot be downloaded here ({error}). "
        "Put the Keras ImageNet file into ~/.keras/models/ (copied from a machine that has it), "
        "pass a local file of the conv base with --weights PATH (.h5, .weights.h5 or .keras), "
        "use --weights auto (ImageNet when available, otherwise random initialisation), or "
        "train from random initialisation with --weights none"
    )


def _leaf_layers(model: keras.Model) -> dict[str, keras.layers.Layer]:
    found: dict[str, keras.layers.Layer] = {}
    for layer in model.layers:
        if isinstance(layer, keras.Model):
            found.update(_leaf_layers(layer))
        else:
            found.setdefault(layer.name, layer)
    return found


def _copy_base_weights_from_model(base: keras.Model, path: str) -> None:
    source = keras.saving.load_model(path, compile=False)
    available = _leaf_layers(source)
    missing = [layer.name for layer in base.layers if layer.weights and layer.name not in available]
    if missing:
        raise ValueError(
            f"--weights {path}: the model has no layers named {missing[:5]} "
            f"({len(missing)} missing); expected a model containing the {base.name} conv base"
        )
    for layer in base.layers:
        if layer.weights:
            source_weights = available[layer.name].get_weights()
            shapes = [w.shape for w in layer.get_weights()]
            if [w.shape for w in source_weights] != shapes:
                raise ValueError(
                    f"--weights {path}: layer {layer.name} has weight shapes "
                    f"{[w.shape for w in source_weights]}, expected {shapes}"
                )
            layer.set_weights(source_weights)


def build_conv_base(
    backbone: str, stream: str, image_size: int, weights: str = "none"
) -> keras.Model:
    """The keras.applications conv base of one stream, named ``<stream>_<backbone>``.

    Parameters
    ----------
    backbone : one of :data:`BACKBONES`
    stream : ``"visual"`` or ``"thermal"``
    image_size : side S of the (S, S, 3) input in pixels
    weights : as returned by :func:`validate_weights`, ``auto`` excepted (resolve it first with
        :func:`resolve_weights`)

    Returns
    -------
    keras.Model mapping caffe-preprocessed (None, S, S, 3) float32 to the last conv features.
    All its layers are trainable; call :func:`freeze_lower_layers` to freeze as the thesis.

    Raises
    ------
    WeightsUnavailableError
        ``imagenet`` requested and the download fails.
    ValueError
        Bad backbone/stream/size, or a weights file that does not fit.

    Examples
    --------
    >>> base = build_conv_base("vgg16", "visual", 32, weights="none")
    >>> base.name, base.output.shape
    ('visual_vgg16', (None, 1, 1, 512))
    """
    backbone = validate_backbone_name(backbone)
    if stream not in STREAMS:
        raise ValueError(f"unknown stream {stream!r}; expected one of {STREAMS}")
    spec = BACKBONES[backbone]
    if int(image_size) < spec.min_size:
        raise ValueError(
            f"--image-size {image_size} is too small for {backbone}; use >= {spec.min_size}"
        )
    weights = validate_weights(weights)
    if weights == AUTO:
        raise ValueError("weights 'auto' must be resolved first (resolve_weights)")
    constructor = getattr(keras.applications, spec.constructor_name)
    name = conv_base_name(stream, backbone)
    shape = (int(image_size), int(image_size), 3)
    if weights == "imagenet":
        try:
            return constructor(include_top=False, weights="imagenet", input_shape=shape, name=name)
        except Exception as error:  # keras' get_file raises a bare Exception on fetch failure
            raise _imagenet_unavailable(backbone, error) from error
    base = constructor(include_top=False, weights=None, input_shape=shape, name=name)
    if weights == "none":
        return base
    if weights.endswith(".keras"):
        _copy_base_weights_from_model(base, weights)
    else:
        try:
            base.load_weights(weights)
        except Exception as error:
            raise ValueError(
                f"--weights {weights}: cannot load it into {backbone} ({error}); expected the "
                f"weights of a keras.applications {spec.constructor_name} with include_top=False"
            ) from error
    return base


def freeze_boundary_of(backbone: str, boundary: str | None = None) -> str:
    """The last frozen layer: ``boundary`` when given, else the backbone's own (module docstring)."""
    return boundary or BACKBONES[validate_backbone_name(backbone)].freeze_boundary


def freeze_lower_layers(base: keras.Model, backbone: str, boundary: str | None = None) -> int:
    """Freeze every layer up to and including the freeze boundary; the rest stay trainable.

    Parameters
    ----------
    base : the conv base
    backbone : its name (gives the default boundary)
    boundary : another last frozen layer, e.g. ``block5_conv1`` (A.13's ``layers[:16]``)

    Returns
    -------
    Number of layers frozen (15 for VGG16 by default: the input and blocks 1-4; 16 with
    ``block5_conv1``).

    Raises
    ------
    ValueError
        ``boundary`` is not a layer of ``base``.
    """
    boundary = freeze_boundary_of(backbone, boundary)
    names = [layer.name for layer in base.layers]
    if boundary not in names:
        raise ValueError(f"freeze boundary {boundary!r} is not a layer of {base.name}")
    cut = names.index(boundary) + 1
    for index, layer in enumerate(base.layers):
        layer.trainable = index >= cut
    return cut


def split_at_freeze_boundary(
    base: keras.Model, backbone: str, boundary: str | None = None
) -> tuple[keras.Model, keras.Model]:
    """Split a conv base into its frozen prefix and its trainable last block.

    The two models share layers (and weights) with ``base``; ``boundary`` as in
    :func:`freeze_lower_layers`.

    Returns
    -------
    prefix : keras.Model, base input -> freeze-boundary features, e.g. (None, 14, 14, 512) for
        VGG16 at 224 px; named ``<base>_prefix``.
    last_block : keras.Model, freeze-boundary features -> base output; named ``<base>_last_block``.

    Examples
    --------
    >>> base = build_conv_base("vgg16", "visual", 32, weights="none")
    >>> prefix, last_block = split_at_freeze_boundary(base, "vgg16")
    >>> prefix.output.shape, last_block.output.shape
    ((None, 2, 2, 512), (None, 1, 1, 512))
    """
    boundary = freeze_boundary_of(backbone, boundary)
    # The boundary is a keras.applications layer name; the base may come from a .keras file.
    boundary_output = saved_layer(base, boundary).output
    prefix = keras.Model(base.input, boundary_output, name=f"{base.name}_prefix")
    last_block = keras.Model(boundary_output, base.output, name=f"{base.name}_last_block")
    return prefix, last_block
