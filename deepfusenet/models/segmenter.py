"""Dense DeepFuseNet: a per-pixel two-stream fusion segmenter (VGG16 encoders, U-Net decoder).

::

    visual  (None, H, W, 3) raw 0-255 -> visual_caffe_preprocess  -> visual_pad  -> visual_vgg16
    thermal (None, H, W, 3) raw 0-255 -> thermal_caffe_preprocess -> thermal_pad -> thermal_vgg16
        each encoder returns its block outputs (before pooling) at strides 1, 2, 4, 8 ...
        fuse<k>: concatenate(visual block k, thermal block k) -> 1x1 conv (relu)   at every scale
        decoder: from the deepest fused scale, upsample x2 (2x2 transposed conv, relu), concatenate
                 the fused skip,
                 3x3 conv (relu), back to stride 1
        -> 1x1 conv: ``vegetation`` sigmoid (None, H, W, 1), or ``classes`` softmax (None, H, W, K)
        -> crop to the input's H x W

Fully convolutional: any H x W. Each stream is padded (bottom and right, zeros in the
*normalised* domain, i.e. the ImageNet mean pixel) to a multiple of the encoder stride
``2 ** (encoder_blocks - 1)`` inside the model, and the output is cropped back, so the output has
the input's H x W. The caffe preprocessing is the kit's frozen float32 1x1 convolution
(:func:`deepfusenet.models.backbone.caffe_preprocess_layer`): the exported graph takes raw pixels.

A missing stream is the zero tensor after the caffe preprocessing, which is what a raw frame
filled with the ImageNet mean pixel gives (:data:`MISSING_STREAM_PIXEL`); modality dropout in
training (:mod:`deepfusenet.data.modality_dropout`) writes that same pixel, so a camera that is
down at inference is fed exactly what the model saw during training.

Cost (computed by :func:`segmenter_gflops`, multiply-add = 2 FLOPs, convolutions and transposed
convolutions; pools and activations are < 0.5 % on top): per 640 x 480 frame pair,

==============  ==============  =====================
encoder_blocks  GFLOPs / pair   at ``--scale 0.5``
==============  ==============  =====================
2               121.1           30.3
3               238.7           59.7
4 (default)     356.4           89.1
==============  ==============  =====================

(decoder widths 16/32/64/128 at strides 1/2/4/8; the two VGG16 encoders are > 95 % of it.)

Example
-------
>>> import numpy as np
>>> model = build_segmenter(weights="none", encoder_blocks=2)
>>> frames = {"visual": np.zeros((1, 37, 51, 3), "float32"),
...           "thermal": np.zeros((1, 37, 51, 3), "float32")}
>>> tuple(model.predict(frames, verbose=0).shape)
(1, 37, 51, 1)
"""

from __future__ import annotations

import keras
import numpy as np
from keras import layers, ops

from deepfusenet.models.backbone import (
    IMAGENET_BGR_MEAN,
    STREAMS,
    build_conv_base,
    caffe_preprocess_layer,
)

#: Conv layers of the VGG16 blocks (keras.applications names); a block's output is its last conv.
VGG16_BLOCKS = (
    ("block1_conv1", "block1_conv2"),
    ("block2_conv1", "block2_conv2"),
    ("block3_conv1", "block3_conv2", "block3_conv3"),
    ("block4_conv1", "block4_conv2", "block4_conv3"),
    ("block5_conv1", "block5_conv2", "block5_conv3"),
)
#: Channels of the fused features and of the decoder at each scale (stride 1, 2, 4, 8, 16).
DECODER_WIDTHS = (16, 32, 64, 128, 128)
#: The raw RGB pixel that the caffe preprocessing maps to zero: what a missing stream is fed.
MISSING_STREAM_PIXEL = tuple(float(value) for value in IMAGENET_BGR_MEAN[::-1])
BINARY_OUTPUT = "vegetation"
CLASSES_OUTPUT = "classes"


@keras.saving.register_keras_serializable(package="deepfusenet")
class PadToMultiple(layers.Layer):
    """Zero-pad (B, H, W, C) at the bottom and right so that H and W are multiples of ``multiple``."""

    def __init__(self, multiple: int, **kwargs):
        super().__init__(**kwargs)
        if int(multiple) < 1:
            raise ValueError(f"PadToMultiple: multiple must be >= 1, got {multiple}")
        self.multiple = int(multiple)

    def call(self, inputs):
        if self.multiple == 1:
            return inputs
        shape = ops.shape(inputs)
        # non-negative operands only: ONNX's Mod (from tf2onnx) and floor-mod differ on (-H) % m
        pad_height = (self.multiple - shape[1] % self.multiple) % self.multiple
        pad_width = (self.multiple - shape[2] % self.multiple) % self.multiple
        # literal zeros, not tensors: TensorFlow's shape inference then keeps the static channel
        # count, without which the next Conv2D takes its XLA grouped-conv path (slow, and an op
        # tf2onnx cannot export)
        return ops.pad(inputs, [[0, 0], [0, pad_height], [0, pad_width], [0, 0]])

    def compute_output_shape(self, input_shape):
        def padded(size):
            return None if size is None else -(-size // self.multiple) * self.multiple

        return (input_shape[0], padded(input_shape[1]), padded(input_shape[2]), input_shape[3])

    def get_config(self):
        return {**super().get_config(), "multiple": self.multiple}


@keras.saving.register_keras_serializable(package="deepfusenet")
class CropToReference(layers.Layer):
    """``[x, reference]`` -> ``x[:, :H, :W]`` with H x W the reference's spatial size."""

    def call(self, inputs):
        tensor, reference = inputs
        shape = ops.shape(reference)
        return ops.slice(
            tensor,
            [0, 0, 0, 0],
            [ops.shape(tensor)[0], shape[1], shape[2], ops.shape(tensor)[3]],
        )

    def compute_output_shape(self, input_shapes):
        tensor, reference = input_shapes
        return (tensor[0], reference[1], reference[2], tensor[3])


def encoder_stride(encoder_blocks: int) -> int:
    """Stride of the deepest encoder block used: ``2 ** (encoder_blocks - 1)`` (no final pool)."""
    return 2 ** (int(encoder_blocks) - 1)


def check_n_classes(n_classes: int) -> None:
    """Refuse an ``n_classes`` that is neither 1 (sigmoid) nor >= 3 (softmax), with how to fix it."""
    if int(n_classes) < 1 or int(n_classes) == 2:
        raise ValueError(
            f"n_classes={n_classes}: use 1 for a binary vegetation mask (sigmoid) or >= 3 for "
            "class-id masks (softmax); a two-class mask is the binary case"
        )


def _check_options(encoder_blocks: int, freeze_blocks: int, n_classes: int) -> None:
    if not 1 <= int(encoder_blocks) <= len(VGG16_BLOCKS):
        raise ValueError(
            f"encoder_blocks={encoder_blocks}: expected 1..{len(VGG16_BLOCKS)} VGG16 blocks "
            "(4 = blocks 1-4, the default; fewer is faster)"
        )
    if not 0 <= int(freeze_blocks) <= int(encoder_blocks):
        raise ValueError(
            f"freeze_blocks={freeze_blocks}: expected 0..encoder_blocks ({encoder_blocks})"
        )
    check_n_classes(n_classes)


def stream_encoder(
    stream: str,
    *,
    weights: str = "none",
    encoder_blocks: int = 4,
    freeze_blocks: int = 0,
    frame_shape: tuple[int, int] | None = None,
) -> keras.Model:
    """``<stream>_vgg16``: caffe-preprocessed (None, H, W, 3) -> the outputs of blocks 1..n.

    The conv layers (and their weights) are those of the kit's VGG16 conv base
    (:func:`deepfusenet.models.backbone.build_conv_base`), applied to an input of any size.

    Parameters
    ----------
    stream : ``"visual"`` or ``"thermal"``
    weights : ``imagenet``, ``none`` or a weights/model path (``--weights``)
    encoder_blocks : number of VGG16 blocks used (1-5)
    freeze_blocks : the lowest blocks whose weights are not trained
    frame_shape : static (H, W) of the (padded) input, or None for any size

    Returns
    -------
    keras.Model with ``encoder_blocks`` outputs; block k is (None, H / 2**(k-1), W / 2**(k-1), C_k)
    with C = 64, 128, 256, 512, 512.
    """
    base = build_conv_base("vgg16", stream, 32, weights)
    height, width = frame_shape if frame_shape is not None else (None, None)
    inputs = keras.Input(shape=(height, width, 3), name=f"{stream}_normalised")
    x, outputs = inputs, []
    for index, names in enumerate(VGG16_BLOCKS[: int(encoder_blocks)]):
        if index > 0:
            x = base.get_layer(f"block{index}_pool")(x)
        for name in names:
            layer = base.get_layer(name)
            layer.trainable = index >= int(freeze_blocks)
            x = layer(x)
        outputs.append(x)
    return keras.Model(inputs, outputs, name=f"{stream}_vgg16")


def build_segmenter(
    *,
    weights: str = "none",
    encoder_blocks: int = 4,
    freeze_blocks: int = 0,
    n_classes: int = 1,
    decoder_widths: tuple[int, ...] = DECODER_WIDTHS,
    frame_shape: tuple[int, int] | None = None,
) -> keras.Model:
    """The dense two-stream segmenter ``dense_deepfusenet`` (module docstring).

    Parameters
    ----------
    weights : ``imagenet``, ``none`` or a path (the same for both streams); e.g.
        ``../shared/weights/vgg16_hed_bsds500_notop.weights.h5`` (HED edge detection, NOT ImageNet)
    encoder_blocks : VGG16 blocks per stream (1-5, default 4: blocks 1-4, stride 8)
    freeze_blocks : freeze the lowest blocks of both encoders (e.g. 2 for CPU training speed)
    n_classes : 1 -> one sigmoid channel ``vegetation``; K >= 3 -> softmax ``classes`` over K ids
    decoder_widths : channels of the fused features / decoder at strides 1, 2, 4, ...
    frame_shape : static (H, W) of the frames, or None (default) for any frame size

    Returns
    -------
    keras.Model with inputs ``visual`` and ``thermal``, (None, H, W, 3) float32 raw 0-255 pixels
    (a thermal frame as 3 equal channels), and output (None, H, W, 1) float32 in [0, 1] (binary)
    or (None, H, W, K) float32 summing to 1 over K.

    Raises
    ------
    ValueError
        Bad ``encoder_blocks``/``freeze_blocks``/``n_classes``/``decoder_widths`` or weights.
    """
    _check_options(encoder_blocks, freeze_blocks, n_classes)
    encoder_blocks = int(encoder_blocks)
    if len(decoder_widths) < encoder_blocks or min(decoder_widths) < 1:
        raise ValueError(
            f"decoder_widths={decoder_widths}: need {encoder_blocks} positive widths "
            "(one per encoder scale)"
        )
    stride = encoder_stride(encoder_blocks)
    height, width = frame_shape if frame_shape is not None else (None, None)
    padded_shape = None
    if frame_shape is not None:
        padded_shape = tuple(-(-int(size) // stride) * stride for size in frame_shape)
    inputs, features = {}, {}
    for stream in STREAMS:
        raw = keras.Input(shape=(height, width, 3), name=stream)
        inputs[stream] = raw
        normalised = caffe_preprocess_layer(f"{stream}_caffe_preprocess")(raw)
        padded = PadToMultiple(stride, name=f"{stream}_pad")(normalised)
        encoder = stream_encoder(
            stream,
            weights=weights,
            encoder_blocks=encoder_blocks,
            freeze_blocks=freeze_blocks,
            frame_shape=padded_shape,
        )
        blocks = encoder(padded)
        features[stream] = blocks if isinstance(blocks, list | tuple) else [blocks]
    fused = []
    for scale in range(encoder_blocks):
        pair = layers.Concatenate(name=f"fuse{scale + 1}_concat")(
            [features["visual"][scale], features["thermal"][scale]]
        )
        fused.append(
            layers.Conv2D(decoder_widths[scale], 1, activation="relu", name=f"fuse{scale + 1}")(
                pair
            )
        )
    x = fused[-1]
    for scale in range(encoder_blocks - 2, -1, -1):
        x = layers.Conv2DTranspose(
            decoder_widths[scale], 2, strides=2, activation="relu", name=f"decoder{scale + 1}_up"
        )(x)
        x = layers.Concatenate(name=f"decoder{scale + 1}_concat")([x, fused[scale]])
        x = layers.Conv2D(
            decoder_widths[scale], 3, padding="same", activation="relu", name=f"decoder{scale + 1}"
        )(x)
    outputs = output_head(x, n_classes, inputs["visual"])
    return keras.Model(inputs, outputs, name="dense_deepfusenet")


def output_head(x, n_classes: int, reference):
    """The segmenters' output: a float32 1x1 conv on the padded features, ``vegetation`` sigmoid
    (``n_classes`` 1) or ``classes`` softmax (K), cropped back to ``reference``'s H x W.

    The padded head is named ``<output>_padded`` (the int8 export keeps ``_padded`` float32)."""
    binary = int(n_classes) == 1
    name = BINARY_OUTPUT if binary else CLASSES_OUTPUT
    head = layers.Conv2D(
        1 if binary else int(n_classes),
        1,
        activation="sigmoid" if binary else "softmax",
        dtype="float32",
        name=f"{name}_padded",
    )(x)
    return CropToReference(name=name, dtype="float32")([head, reference])


#: the layers :func:`conv_gflops` counts
COUNTED_LAYERS = (
    layers.Conv2D,
    layers.Conv2DTranspose,
    layers.SeparableConv2D,
    layers.DepthwiseConv2D,
)


def _conv_layers(model: keras.Model):
    for layer in model.layers:
        if isinstance(layer, keras.Model):
            yield from _conv_layers(layer)
        elif isinstance(layer, COUNTED_LAYERS):
            yield layer


def conv_gflops(model: keras.Model) -> float:
    """GFLOPs of one call of ``model`` built with static spatial sizes (multiply-add = 2).

    Sums over its (nested models') convolutions, with ``k = k_h * k_w``:
    ``2 * H_out * W_out * k * C_in * C_out`` (Conv2D), ``2 * H_in * W_in * k * C_in * C_out``
    (Conv2DTranspose: each input pixel spreads k taps), ``2 * H_out * W_out * C_in * m * (k +
    C_out)`` (SeparableConv2D, depth multiplier m: depthwise then pointwise) and
    ``2 * H_out * W_out * k * C_in * m`` (DepthwiseConv2D). Pools, activations and batch
    normalisation (folded into the convolutions by the export) are left out.

    Raises
    ------
    ValueError
        A counted layer's spatial size is unknown (build the model with a static frame shape).
    """
    total = 0
    for layer in _conv_layers(model):
        node = layer._inbound_nodes[-1]  # a VGG16 layer is also called in its 32 px base model
        _, out_height, out_width, out_channels = node.outputs[0].shape
        _, in_height, in_width, in_channels = node.arguments.keras_tensors[0].shape
        if None in (out_height, out_width, in_height, in_width):
            raise ValueError(
                f"layer {layer.name!r} has no static spatial size; build the model with "
                "frame_shape=(H, W) to count its GFLOPs"
            )
        kernel = int(np.prod(layer.kernel_size))
        if isinstance(layer, layers.Conv2DTranspose):
            total += 2 * in_height * in_width * kernel * in_channels * out_channels
        elif isinstance(layer, layers.SeparableConv2D):
            depth = in_channels * int(layer.depth_multiplier)
            total += 2 * out_height * out_width * depth * (kernel + out_channels)
        elif isinstance(layer, layers.DepthwiseConv2D):
            total += 2 * out_height * out_width * kernel * in_channels * int(layer.depth_multiplier)
        else:
            total += 2 * out_height * out_width * kernel * in_channels * out_channels
    return total / 1e9


def segmenter_gflops(height: int = 480, width: int = 640, **options) -> float:
    """GFLOPs of one frame pair of ``height x width`` pixels (convolutions, multiply-add = 2).

    Builds the segmenter with a static frame shape (``options`` as :func:`build_segmenter`,
    weights ``none``) and counts its convolutions (the caffe preprocessing included) with
    :func:`conv_gflops`.
    """
    return conv_gflops(build_segmenter(frame_shape=(int(height), int(width)), **options))
