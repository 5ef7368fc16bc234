"""The sparse autoencoder feature extractor (SAFE) of dissertation section 3.3.4, and SAFE-CNN.

Per stream, a convolutional autoencoder learns, without labels, to reconstruct its input:

    raw (S, S, 3) 0-255 -> Resizing(C, C) -> Rescaling(1/255)            = the target x
    -> Conv2D 32 3x3 stride 2 relu -> Conv2D F 3x3 stride 2 sigmoid       = code (C/4, C/4, F)
    -> [KLSparsity(rho, beta): the eq. 26-27 penalty, training only]
    -> Conv2DTranspose 32 3x3 stride 2 relu -> Conv2DTranspose 3 3x3 stride 2 sigmoid = x_hat

with cost ``mean((x - x_hat)^2) + beta * sum_j KL(rho || rho_hat_j)``. ``C`` is 64 by default
(the code works on a downscaled image: the classes differ in colour, temperature and texture
statistics, not in fine detail, and it keeps the SAFE stage cheap).

SAFE-CNN feeds the two frozen encoders' code maps, concatenated along channels, to a fusion CNN of
two Conv2D + ReLU + MaxPool layers and a softmax. Inputs ``visual`` and ``thermal`` take raw 0-255
pixels; the model contains only standard layers (the penalty layer is not part of the encoders).
"""

from __future__ import annotations

import keras
import numpy as np
from keras import layers

from deepfusenet.models.bottleneck import compile_classifier
from deepfusenet.models.model_io import saved_layer
from deepfusenet.models.sparsity import KLSparsity, validate_sparsity

DEFAULT_CODE_INPUT_SIZE = 64
DEFAULT_CODE_FILTERS = 16
#: An autoencoder is named ``autoencoder_<stream>`` (the stream is read back from the name).
AUTOENCODER_PREFIX = "autoencoder_"
#: Suffix of the layer that gives the resized, scaled input to reconstruct.
TARGET_SUFFIX = "_target"
#: Suffix of the layer that gives the sigmoid code.
CODE_SUFFIX = "_code"


def _stream_of(autoencoder: keras.Model) -> str:
    if not autoencoder.name.startswith(AUTOENCODER_PREFIX):
        raise ValueError(
            f"model {autoencoder.name!r} is not an autoencoder built by build_autoencoder "
            f"(expected a name starting with {AUTOENCODER_PREFIX!r})"
        )
    return autoencoder.name.removeprefix(AUTOENCODER_PREFIX)


def build_autoencoder(
    image_size: int,
    stream: str,
    *,
    rho: float = 0.05,
    beta: float = 3.0,
    code_input_size: int = DEFAULT_CODE_INPUT_SIZE,
    code_filters: int = DEFAULT_CODE_FILTERS,
) -> keras.Model:
    """The sparse convolutional autoencoder of one stream (see module docstring).

    Parameters
    ----------
    image_size : side S of the raw (S, S, 3) input
    stream : ``"visual"`` or ``"thermal"``; the input is named after it
    rho, beta : sparsity target and weight of eq. 27
    code_input_size : side C the input is resized to (multiple of 4)
    code_filters : number F of code channels (hidden units)

    Returns
    -------
    keras.Model ``autoencoder_<stream>``: (None, S, S, 3) raw -> (None, C, C, 3) in [0, 1]. Its
    layer ``<stream>_target`` gives the resized, scaled input to reconstruct
    (:func:`reconstruction_target`); ``<stream>_code`` the sigmoid code
    (:func:`encoder_from_autoencoder`).

    Examples
    --------
    >>> model = build_autoencoder(32, "thermal", code_input_size=16, code_filters=8)
    >>> model.output.shape, encoder_from_autoencoder(model, "thermal").output.shape
    ((None, 16, 16, 3), (None, 4, 4, 8))
    """
    rho, beta = validate_sparsity(rho, beta)
    if code_input_size % 4 or code_input_size < 8:
        raise ValueError(f"code input size {code_input_size}: expected a multiple of 4, >= 8")
    inputs = keras.Input(shape=(image_size, image_size, 3), name=stream)
    x = layers.Resizing(code_input_size, code_input_size, name=f"{stream}_resize")(inputs)
    target = layers.Rescaling(1.0 / 255.0, name=f"{stream}{TARGET_SUFFIX}")(x)
    x = layers.Conv2D(32, 3, strides=2, padding="same", activation="relu", name=f"{stream}_enc1")(
        target
    )
    code = layers.Conv2D(
        code_filters,
        3,
        strides=2,
        padding="same",
        activation="sigmoid",
        name=f"{stream}{CODE_SUFFIX}",
    )(x)
    x = KLSparsity(rho, beta, name=f"{stream}_sparsity")(code)
    x = layers.Conv2DTranspose(
        32, 3, strides=2, padding="same", activation="relu", name=f"{stream}_dec1"
    )(x)
    outputs = layers.Conv2DTranspose(
        3,
        3,
        strides=2,
        padding="same",
        activation="sigmoid",
        name=f"{stream}_reconstruction",
        dtype="float32",
    )(x)
    return keras.Model(inputs, outputs, name=f"{AUTOENCODER_PREFIX}{stream}")


def compile_autoencoder(model: keras.Model, learning_rate: float = 1e-3) -> keras.Model:
    """Adam on the mean squared reconstruction error (the sparsity penalty is added by the model)."""
    model.compile(optimizer=keras.optimizers.Adam(learning_rate), loss="mse")
    return model


def reconstruction_target(autoencoder: keras.Model, images: np.ndarray, batch_size: int):
    """What the autoencoder reconstructs: ``images`` resized to C x C and scaled to [0, 1]."""
    target_layer = saved_layer(autoencoder, _stream_of(autoencoder) + TARGET_SUFFIX)
    model = keras.Model(autoencoder.input, target_layer.output)
    return np.asarray(model.predict(images, batch_size=batch_size, verbose=0), dtype=np.float32)


def encoder_from_autoencoder(autoencoder: keras.Model, stream: str) -> keras.Model:
    """The encoder half: raw (None, S, S, 3) -> sigmoid code (None, C/4, C/4, F), shared weights."""
    code = saved_layer(autoencoder, stream + CODE_SUFFIX)
    return keras.Model(autoencoder.input, code.output, name=f"{stream}_encoder")


def build_safe_cnn(
    visual_encoder: keras.Model, thermal_encoder: keras.Model, n_classes: int
) -> keras.Model:
    """SAFE-CNN: frozen encoders -> concatenated codes -> 2 x (Conv2D+ReLU+MaxPool) -> softmax.

    Returns
    -------
    keras.Model ``safe_cnn`` with inputs ``visual`` and ``thermal`` (None, S, S, 3) raw 0-255,
    output softmax (None, K).

    Examples
    --------
    >>> encoders = [
    ...     encoder_from_autoencoder(build_autoencoder(32, s, code_input_size=16), s)
    ...     for s in ("visual", "thermal")
    ... ]
    >>> build_safe_cnn(*encoders, n_classes=4).output.shape
    (None, 4)
    """
    for encoder in (visual_encoder, thermal_encoder):
        encoder.trainable = False
    shape = visual_encoder.input.shape[1:]
    visual = keras.Input(shape=shape, name="visual")
    thermal = keras.Input(shape=shape, name="thermal")
    codes = layers.Concatenate(name="safe_codes")(
        [visual_encoder(visual), thermal_encoder(thermal)]
    )
    x = layers.Conv2D(32, 3, padding="same", activation="relu", name="safe_conv1")(codes)
    x = layers.MaxPooling2D(2, name="safe_pool1")(x)
    x = layers.Conv2D(64, 3, padding="same", activation="relu", name="safe_conv2")(x)
    x = layers.MaxPooling2D(2, name="safe_pool2")(x)
    x = layers.Flatten(name="safe_flatten")(x)
    x = layers.Dropout(0.5, name="safe_dropout")(x)
    outputs = layers.Dense(n_classes, activation="softmax", name="predictions", dtype="float32")(x)
    return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="safe_cnn")


def compile_safe_cnn(model: keras.Model, learning_rate: float = 1e-3) -> keras.Model:
    """Adam with sparse categorical cross-entropy and accuracy."""
    return compile_classifier(model, keras.optimizers.Adam(learning_rate))
