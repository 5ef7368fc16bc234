"""The compact dense two-stream segmenter (``--segmenter-arch compact``): light encoders, U-Net decoder.

::

    visual  (None, H, W, 3) raw 0-255 -> visual_compact_preprocess  -> visual_pad
    thermal (None, H, W, 3) raw 0-255 -> thermal_compact_preprocess -> thermal_pad
        each stream: level 1 (stride 1): one 3x3 conv (bn, relu) -> widths[0] channels
                     level k (stride 2**(k-1)): 2x2 max pool, then ``convs_per_level``
                     depthwise-separable 3x3 convs (each: bn, relu), widths[k-1] channels; the
                     last level is the bottleneck
        fuse<k>: concatenate(visual level k, thermal level k) -> 1x1 conv (bn, relu)  every scale
        decoder: from the bottleneck, 2x2 transposed conv (x2, bn, relu), concatenate the fused
                 skip, depthwise-separable 3x3 conv (bn, relu), back to stride 1
        -> 1x1 conv: ``vegetation`` sigmoid (None, H, W, 1), or ``classes`` softmax (None, H, W, K)
        -> crop to the input's H x W

The same contract as the VGG16 segmenter (:func:`deepfusenet.models.segmenter.build_segmenter`):
inputs ``visual`` and ``thermal``, raw 0-255 float32 pixels of any H x W (padded inside the model
to the stride ``2 ** (len(widths) - 1)`` with :class:`~deepfusenet.models.segmenter.PadToMultiple`
and cropped back with :class:`~deepfusenet.models.segmenter.CropToReference`), the normalisation
inside the model (a frozen float32 1x1 convolution, so the export takes raw pixels), and the
missing-stream convention: the normalisation maps
:data:`~deepfusenet.models.segmenter.MISSING_STREAM_PIXEL` (what modality dropout writes and what
a camera that is down is fed) to exactly zero, as the caffe preprocessing does.

It is trained from scratch (no ImageNet or HED weights fit its layers).

Cost (:func:`compact_segmenter_gflops`, multiply-add = 2 FLOPs) per 640 x 480 frame pair, with
the default widths 16-32-64 and a 128 bottleneck: 5.66 GFLOP (against 238.7 for the VGG16
segmenter at 3 blocks).

Example
-------
>>> import numpy as np
>>> model = build_compact_segmenter()
>>> frames = {"visual": np.zeros((1, 37, 51, 3), "float32"),
...           "thermal": np.zeros((1, 37, 51, 3), "float32")}
>>> tuple(model.predict(frames, verbose=0).shape)
(1, 37, 51, 1)
"""

from __future__ import annotations

import keras
import numpy as np
from keras import layers

from deepfusenet.models.backbone import STREAMS
from deepfusenet.models.segmenter import (
    MISSING_STREAM_PIXEL,
    PadToMultiple,
    check_n_classes,
    conv_gflops,
    output_head,
)

#: Channels of each stream's levels at strides 1, 2, 4, 8 (the last is the bottleneck); the fused
#: features and the decoder use the same width at each scale.
COMPACT_WIDTHS = (16, 32, 64, 128)
#: Pixel scale of the normalisation: ``(pixel - MISSING_STREAM_PIXEL) / INPUT_SCALE``, about
#: [-2, 2] for 0-255 frames.
INPUT_SCALE = 64.0
#: Momentum of the batch normalisations' moving statistics: short CPU trainings (a few hundred
#: steps) need them to follow the weights faster than Keras's 0.99 lets them.
BN_MOMENTUM = 0.9
ARCH_NAME = "compact_deepfusenet"


def compact_preprocess_layer(name: str) -> layers.Conv2D:
    """A frozen float32 1x1 convolution: raw RGB 0-255 -> ``(RGB - MISSING_STREAM_PIXEL) / 64``.

    The missing-stream pixel maps to exactly 0 (the convention of
    :mod:`deepfusenet.models.segmenter`); channels stay in RGB order. The layer is built and its
    weights set here; its name must contain ``preprocess`` (the int8 export keeps it float32).
    """
    layer = layers.Conv2D(3, 1, name=name, trainable=False, dtype="float32")
    layer.build((None, None, None, 3))
    kernel = (np.eye(3, dtype=np.float32) / INPUT_SCALE).reshape(1, 1, 3, 3)
    bias = -np.asarray(MISSING_STREAM_PIXEL, dtype=np.float32) / np.float32(INPUT_SCALE)
    layer.set_weights([kernel, bias])
    return layer


def check_widths(widths: tuple[int, ...]) -> tuple[int, ...]:
    """``widths`` as ints, or a ValueError saying what is expected.

    Raises
    ------
    ValueError
        Fewer than 2 widths (one level and a bottleneck), or a width < 1.
    """
    try:
        values = tuple(int(width) for width in widths)
    except (TypeError, ValueError):
        raise ValueError(f"compact widths={widths!r}: expected a sequence of integers") from None
    if len(values) < 2 or min(values) < 1:
        raise ValueError(
            f"compact widths={widths!r}: need >= 2 positive channel counts, one per level and "
            f"the bottleneck last (default {COMPACT_WIDTHS})"
        )
    return values


def _bn_relu(x, name: str, batch_norm: bool):
    if batch_norm:
        x = layers.BatchNormalization(momentum=BN_MOMENTUM, name=f"{name}_bn")(x)
    return layers.ReLU(name=f"{name}_relu")(x)


def _conv(x, filters: int, name: str, *, batch_norm: bool, separable: bool = True):
    conv = layers.SeparableConv2D if separable else layers.Conv2D
    x = conv(filters, 3, padding="same", use_bias=not batch_norm, name=name)(x)
    return _bn_relu(x, name, batch_norm)


def _stream_encoder(
    x, stream: str, widths, convs_per_level: int, batch_norm: bool, separable: bool
) -> list:
    features = []
    for level, width in enumerate(widths):
        prefix = f"{stream}_level{level + 1}"
        if level > 0:
            x = layers.MaxPooling2D(2, name=f"{prefix}_pool")(x)
        if level == 0:  # 3 input channels (a separable conv is too weak there); full
            # resolution, where one more conv per stream would cost ~0.5 GFLOP per 640 x 480 pair
            x = _conv(x, width, f"{prefix}_conv1", batch_norm=batch_norm, separable=False)
        else:
            for index in range(convs_per_level):
                name = f"{prefix}_conv{index + 1}"
                x = _conv(x, width, name, batch_norm=batch_norm, separable=separable)
        features.append(x)
    return features


def build_compact_segmenter(
    *,
    widths: tuple[int, ...] = COMPACT_WIDTHS,
    convs_per_level: int = 2,
    batch_norm: bool = True,
    separable: bool = True,
    n_classes: int = 1,
    frame_shape: tuple[int, int] | None = None,
) -> keras.Model:
    """The compact two-stream segmenter ``compact_deepfusenet`` (module docstring).

    Parameters
    ----------
    widths : channels per level at strides 1, 2, 4, ... (default 16, 32, 64 and a 128
        bottleneck: stride 8); each stream's encoder, the fusion and the decoder use them
    convs_per_level : depthwise-separable 3x3 convolutions per encoder level after the first
        (>= 1; the first level has one plain 3x3 convolution)
    batch_norm : batch normalisation after every trained convolution (bias-free convs then)
    separable : depthwise-separable 3x3 convolutions (default) or plain ones (more FLOPs, but
        TensorFlow's CPU kernels train plain convolutions faster per FLOP)
    n_classes : 1 -> one sigmoid channel ``vegetation``; K >= 3 -> softmax ``classes`` over K ids
    frame_shape : static (H, W) of the frames, or None (default) for any frame size

    Returns
    -------
    keras.Model with inputs ``visual`` and ``thermal``, (None, H, W, 3) float32 raw 0-255 pixels
    (a thermal frame as 3 equal channels), and output (None, H, W, 1) float32 in [0, 1] (binary)
    or (None, H, W, K) float32 summing to 1 over K.

    Raises
    ------
    ValueError
        Bad ``widths``, ``convs_per_level`` or ``n_classes``.
    """
    widths = check_widths(widths)
    check_n_classes(n_classes)
    if int(convs_per_level) < 1:
        raise ValueError(f"convs_per_level={convs_per_level}: expected >= 1 (default 2)")
    stride = 2 ** (len(widths) - 1)
    height, width = frame_shape if frame_shape is not None else (None, None)
    inputs, features = {}, {}
    for stream in STREAMS:
        raw = keras.Input(shape=(height, width, 3), name=stream)
        inputs[stream] = raw
        normalised = compact_preprocess_layer(f"{stream}_compact_preprocess")(raw)
        padded = PadToMultiple(stride, name=f"{stream}_pad")(normalised)
        features[stream] = _stream_encoder(
            padded, stream, widths, int(convs_per_level), bool(batch_norm), bool(separable)
        )
    fused = []
    for scale, channels in enumerate(widths):
        name = f"fuse{scale + 1}"
        pair = layers.Concatenate(name=f"{name}_concat")(
            [features["visual"][scale], features["thermal"][scale]]
        )
        x = layers.Conv2D(channels, 1, use_bias=not batch_norm, name=name)(pair)
        fused.append(_bn_relu(x, name, batch_norm))
    x = fused[-1]
    for scale in range(len(widths) - 2, -1, -1):
        name = f"decoder{scale + 1}"
        x = layers.Conv2DTranspose(
            widths[scale], 2, strides=2, use_bias=not batch_norm, name=f"{name}_up"
        )(x)
        x = _bn_relu(x, f"{name}_up", batch_norm)
        x = layers.Concatenate(name=f"{name}_concat")([x, fused[scale]])
        x = _conv(x, widths[scale], name, batch_norm=batch_norm, separable=separable)
    outputs = output_head(x, n_classes, inputs["visual"])
    return keras.Model(inputs, outputs, name=ARCH_NAME)


def compact_segmenter_gflops(height: int = 480, width: int = 640, **options) -> float:
    """GFLOPs of one frame pair of ``height x width`` pixels through the compact segmenter.

    Builds it with a static frame shape (``options`` as :func:`build_compact_segmenter`) and
    counts its convolutions with :func:`deepfusenet.models.segmenter.conv_gflops`.
    """
    return conv_gflops(build_compact_segmenter(frame_shape=(int(height), int(width)), **options))
