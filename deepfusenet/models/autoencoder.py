"""The sparse autoencoder feature extractor (SAFE) of dissertation section 3.3.4, and SAFE-CNN.

Per stream, a convolutional autoencoder learns, without labels, to reconstruct its input:

    raw (S, S, 3) 0-255 -> Resizing(C, C) -> Rescaling(1/255)            = the target x
    -> Conv2D 32 3x3 stride 2 relu -> Conv2D F 3x3 stride 2 sigmoid       = code (C/4, C/4, F)
    -> [KLSparsity(rho, beta): the eq. 26-27 penalty, training only]
    -> Conv2DTranspose 32 3x3 stride 2 relu -> Conv2DTranspose 3 3x3 stride 2 sigmoid = x_hat

with cost (eq. 25, 27) ``J = mean_i 1/2 ||x_i - x_hat_i||^2 + beta * sum_j KL(rho || rho_hat_j)``:
the squared error *summed* over the C x C x 3 outputs of an example, averaged over the batch
(:func:`reconstruction_cost`). ``C`` is 64 by default (the code works on a downscaled image: the
classes differ in colour, temperature and texture statistics, not in fine detail, and it keeps
the SAFE stage cheap).

The autoencoder and SAFE-CNN compute in float32 whatever the global precision policy: under
bfloat16 the codes collapse (measured on CWFID: mean code activation 0.0004 against 0.10 in
float32, the sparsity target 0.05 missed by two orders of magnitude), and SAFE-CNN's
standardisation of codes of ~0.1 that vary by ~0.01 would keep only a few bits of them (8
significant bits in all): its start as the probe of its codes came out one test pair in 16 away
from the probe on the sample. Both models are small enough that bf16 saves nothing worth that.

SAFE-CNN feeds the two frozen encoders' code maps, concatenated along channels (and, with
``code_norm``, standardised per channel by a frozen BatchNormalization set to the training codes'
statistics, :func:`set_code_norm`), to a fusion CNN of two Conv2D + ReLU + MaxPool layers and a
softmax (section 3.3.5). Inputs ``visual`` and ``thermal`` take raw 0-255 pixels; the model
contains only standard layers (the penalty layer is not part of the encoders).
"""

from __future__ import annotations

import keras
import numpy as np
from keras import layers

from deepfusenet.models.bottleneck import HEAD_UNITS
from deepfusenet.models.frozen_norm import set_standardisation
from deepfusenet.models.logit_carry import carry_logits
from deepfusenet.models.model_io import saved_layer
from deepfusenet.models.probe_head import check_probe_shapes, probe_through_norm
from deepfusenet.models.sparsity import KLSparsity, validate_sparsity

DEFAULT_CODE_INPUT_SIZE = 64
DEFAULT_CODE_FILTERS = 16
#: An autoencoder is named ``autoencoder_<stream>`` (the stream is read back from the name).
AUTOENCODER_PREFIX = "autoencoder_"
#: Suffix of the layer that gives the resized, scaled input to reconstruct.
TARGET_SUFFIX = "_target"
#: Suffix of the layer that gives the sigmoid code.
CODE_SUFFIX = "_code"
#: The frozen standardisation of SAFE-CNN's concatenated codes.
CODE_NORM = "safe_code_norm"
#: The globally average-pooled codes of SAFE-CNN's probe skip, and the layer it feeds.
CODE_POOL = "safe_codes_pool"
SAFE_FC1 = "safe_fc1"
#: Its epsilon: sparse codes vary little (variances ~1e-3 at initialisation), which Keras'
#: default 1e-3 would damp to half
CODE_NORM_EPSILON = 1e-5
#: The autoencoders' and SAFE-CNN's compute dtype (see the module docstring for why not bf16).
SAFE_DTYPE = "float32"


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
    x = layers.Resizing(
        code_input_size, code_input_size, name=f"{stream}_resize", dtype=SAFE_DTYPE
    )(inputs)
    target = layers.Rescaling(1.0 / 255.0, name=f"{stream}{TARGET_SUFFIX}", dtype=SAFE_DTYPE)(x)
    x = layers.Conv2D(
        32,
        3,
        strides=2,
        padding="same",
        activation="relu",
        name=f"{stream}_enc1",
        dtype=SAFE_DTYPE,
    )(target)
    code = layers.Conv2D(
        code_filters,
        3,
        strides=2,
        padding="same",
        activation="sigmoid",
        name=f"{stream}{CODE_SUFFIX}",
        dtype=SAFE_DTYPE,
    )(x)
    x = KLSparsity(rho, beta, name=f"{stream}_sparsity", dtype=SAFE_DTYPE)(code)
    x = layers.Conv2DTranspose(
        32,
        3,
        strides=2,
        padding="same",
        activation="relu",
        name=f"{stream}_dec1",
        dtype=SAFE_DTYPE,
    )(x)
    outputs = layers.Conv2DTranspose(
        3,
        3,
        strides=2,
        padding="same",
        activation="sigmoid",
        name=f"{stream}_reconstruction",
        dtype=SAFE_DTYPE,
    )(x)
    return keras.Model(inputs, outputs, name=f"{AUTOENCODER_PREFIX}{stream}")


@keras.saving.register_keras_serializable(package="deepfusenet")
def reconstruction_cost(target, reconstruction):
    """Eq. 25: ``1/2 ||x - x_hat||^2`` per example, summed over its (C, C, 3) outputs -> (B,).

    Keras averages it over the batch, which is eq. 27's ``1/m`` sum. (A per-pixel mean instead
    would shrink the reconstruction term by ``C * C * 3 / 2`` = 6144 at C = 64 against the
    sparsity penalty, which then switches the code off: measured on CWFID, reconstruction MSE
    0.012 against 0.017 for the mean image, and a code probe 0.07 below this cost's.)
    """
    error = keras.ops.cast(reconstruction, "float32") - keras.ops.cast(target, "float32")
    return 0.5 * keras.ops.sum(keras.ops.square(error), axis=(1, 2, 3))


def compile_autoencoder(model: keras.Model, learning_rate: float = 1e-3) -> keras.Model:
    """Adam on :func:`reconstruction_cost` (the sparsity penalty is added by the model)."""
    model.compile(optimizer=keras.optimizers.Adam(learning_rate), loss=reconstruction_cost)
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
    visual_encoder: keras.Model,
    thermal_encoder: keras.Model,
    n_classes: int,
    code_norm: bool = False,
    probe_skip: bool = False,
) -> keras.Model:
    """SAFE-CNN: frozen encoders -> concatenated codes -> 2 x (Conv2D+ReLU+MaxPool) -> softmax.

    Parameters
    ----------
    visual_encoder, thermal_encoder : :func:`encoder_from_autoencoder` of each stream (frozen here)
    n_classes : number of classes K
    code_norm : a frozen per-channel standardisation ``safe_code_norm`` of the concatenated codes
        (set it with :func:`set_code_norm`): sparse codes are small (a mean near rho), so without
        it the first convolution sees inputs far from the scale its initialisation assumes
    probe_skip : the CNN's flattened output and the globally average-pooled (standardised)
        codes ``safe_codes_pool`` go side by side into ``safe_fc1`` (Dense 256 relu) before the
        softmax, so that SAFE-CNN can start as the linear probe of its own codes
        (:func:`init_safe_cnn_from_probe`); without it the flattened CNN output goes straight
        to the softmax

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
    codes = layers.Concatenate(name="safe_codes", dtype=SAFE_DTYPE)(
        [visual_encoder(visual), thermal_encoder(thermal)]
    )
    if code_norm:
        codes = layers.BatchNormalization(
            epsilon=CODE_NORM_EPSILON, name=CODE_NORM, trainable=False, dtype=SAFE_DTYPE
        )(codes)
    x = layers.Conv2D(
        32, 3, padding="same", activation="relu", name="safe_conv1", dtype=SAFE_DTYPE
    )(codes)
    x = layers.MaxPooling2D(2, name="safe_pool1", dtype=SAFE_DTYPE)(x)
    x = layers.Conv2D(
        64, 3, padding="same", activation="relu", name="safe_conv2", dtype=SAFE_DTYPE
    )(x)
    x = layers.MaxPooling2D(2, name="safe_pool2", dtype=SAFE_DTYPE)(x)
    x = layers.Flatten(name="safe_flatten", dtype=SAFE_DTYPE)(x)
    if probe_skip:
        pooled = layers.GlobalAveragePooling2D(name=CODE_POOL, dtype=SAFE_DTYPE)(codes)
        x = layers.Concatenate(name="safe_features", dtype=SAFE_DTYPE)([x, pooled])
        x = layers.Dense(HEAD_UNITS, activation="relu", name=SAFE_FC1, dtype=SAFE_DTYPE)(x)
    x = layers.Dropout(0.5, name="safe_dropout", dtype=SAFE_DTYPE)(x)
    outputs = layers.Dense(n_classes, activation="softmax", name="predictions", dtype=SAFE_DTYPE)(x)
    return keras.Model({"visual": visual, "thermal": thermal}, outputs, name="safe_cnn")


def safe_codes(safe_cnn: keras.Model, inputs: dict, batch_size: int) -> np.ndarray:
    """The concatenated codes SAFE-CNN sees: (N, C/4, C/4, 2F) float32, before ``code_norm``."""
    model = keras.Model(safe_cnn.input, saved_layer(safe_cnn, "safe_codes").output)
    return np.asarray(model.predict(inputs, batch_size=batch_size, verbose=0), dtype=np.float32)


def set_code_norm(safe_cnn: keras.Model, codes: np.ndarray) -> None:
    """Set ``safe_code_norm`` to the per-channel mean and variance of the training ``codes``.

    Parameters
    ----------
    safe_cnn : :func:`build_safe_cnn` with ``code_norm=True``
    codes : (N, H, W, 2F) training codes (:func:`safe_codes`)
    """
    set_standardisation(saved_layer(safe_cnn, CODE_NORM), codes)


def init_safe_cnn_from_probe(
    safe_cnn: keras.Model,
    mean: np.ndarray,
    std: np.ndarray,
    coef: np.ndarray,
    intercept: np.ndarray,
) -> None:
    """Start SAFE-CNN (``probe_skip=True``, its ``code_norm`` set) as the codes' linear probe.

    The probe (logistic regression on the globally average-pooled codes, standardised on the
    training split) is folded through ``safe_code_norm`` onto the ``safe_codes_pool`` rows of
    ``safe_fc1`` and carried through its relu signed (2K units,
    :func:`~deepfusenet.models.logit_carry.carry_logits`); the convolutional path's units start
    with zero weight into the softmax. SAFE-CNN's softmax is then the probe's ``predict_proba``.

    Parameters
    ----------
    safe_cnn : :func:`build_safe_cnn` with ``probe_skip=True``
    mean, std, coef, intercept : the probe of the concatenated codes ((C,), (C,), (K, C), (K,),
        C = 2F channels in the visual-then-thermal order of ``safe_codes``)
    """
    fc1, predictions = saved_layer(safe_cnn, SAFE_FC1), saved_layer(safe_cnn, "predictions")
    mean, std, coef, intercept = check_probe_shapes(
        mean, std, coef, intercept, predictions.kernel.shape[1]
    )
    names = {layer.name for layer in safe_cnn.layers}
    norm = saved_layer(safe_cnn, CODE_NORM) if CODE_NORM in names else None
    kernel, bias = probe_through_norm(norm, mean, std, coef, intercept)
    inputs = fc1.kernel.shape[0]
    rows = slice(inputs - len(mean), inputs)  # the pooled codes follow the flattened CNN output
    carry_logits(fc1, predictions, [(rows, kernel, bias)])
