"""Paired augmentation: one random geometry per pair applied to both images, photometry per stream.

The dissertation augmented with Keras's ``ImageDataGenerator(rotation_range=30,
width_shift_range=0.1, height_shift_range=0.1, shear_range=0.2, zoom_range=0.2,
horizontal_flip=True)``. Keras 3 has no ``ImageDataGenerator``, and two independent generators
would not give both streams the same geometry, so here every pair draws one affine map (rotation,
shift, shear, zoom, flip) and both its visual and its thermal image are warped with exactly that
map (``ImageProjectiveTransformV3``, bilinear, edges repeated as ``fill_mode="nearest"`` did).
Brightness and contrast are drawn independently for each stream: the two cameras have their own
exposure / gain control.

Parameter meanings follow ``ImageDataGenerator``: rotation in degrees, uniform in
``[-rotation, rotation]``; shifts as fractions of the image side; zoom factors drawn
independently for x and y in ``[1 - zoom, 1 + zoom]``. ``shear`` is an angle in radians (Keras 1
and the 2016 Keras tutorial this parameter set comes from; later Keras reads the same number as
degrees, i.e. almost no shear).

Augmentation is a pipeline step, never part of an exported model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import tensorflow as tf

FILL_MODES = ("nearest", "reflect", "wrap", "constant")


@dataclass(frozen=True)
class AugmentParams:
    """Ranges of the random augmentation (defaults: the dissertation's geometry, mild photometry).

    Attributes
    ----------
    rotation_deg : maximum rotation, degrees (thesis: 30)
    shift : maximum shift along x and along y, fraction of the side (thesis: 0.1)
    shear : maximum shear angle, radians (thesis: 0.2)
    zoom : zoom factors in ``[1 - zoom, 1 + zoom]``, independent for x and y (thesis: 0.2)
    horizontal_flip : mirror left-right with probability 1/2 (thesis: True)
    brightness : maximum brightness offset per stream, fraction of 255 (ours, not in the thesis)
    contrast : contrast factor in ``[1 - contrast, 1 + contrast]`` per stream (ours)
    fill_mode : how pixels mapped from outside the image are filled: ``"nearest"`` (Keras's
        default), ``"reflect"``, ``"wrap"`` or ``"constant"`` (zeros)
    """

    rotation_deg: float = 30.0
    shift: float = 0.1
    shear: float = 0.2
    zoom: float = 0.2
    horizontal_flip: bool = True
    brightness: float = 0.1
    contrast: float = 0.1
    fill_mode: str = "nearest"

    def __post_init__(self) -> None:
        ranges = {
            "rotation_deg": (self.rotation_deg, 180.0),
            "shift": (self.shift, 1.0),
            "shear": (self.shear, math.pi / 2 - 1e-3),
            "zoom": (self.zoom, 0.99),
            "brightness": (self.brightness, 1.0),
            "contrast": (self.contrast, 0.99),
        }
        for name, (value, upper) in ranges.items():
            if not 0.0 <= float(value) <= upper:
                raise ValueError(f"AugmentParams.{name} must be in [0, {upper:g}], got {value}")
        if self.fill_mode not in FILL_MODES:
            raise ValueError(
                f"AugmentParams.fill_mode must be one of {FILL_MODES}, got {self.fill_mode!r}"
            )

    @property
    def geometric(self) -> bool:
        """True when any geometric range is non-zero."""
        return bool(
            self.rotation_deg or self.shift or self.shear or self.zoom or self.horizontal_flip
        )

    @property
    def photometric(self) -> bool:
        """True when brightness or contrast changes are drawn."""
        return bool(self.brightness or self.contrast)


def random_affine_transforms(
    seed: tf.Tensor, batch: int | tf.Tensor, size: int, params: AugmentParams
) -> tf.Tensor:
    """Draw one affine map per image, as ``ImageProjectiveTransformV3`` rows.

    Each row ``[a0, a1, a2, b0, b1, b2, 0, 0]`` maps an *output* pixel ``(x, y)`` (x = column) to
    the input point ``(a0 x + a1 y + a2, b0 x + b1 y + b2)``:
    ``p_in = c + R(theta) Sh(phi) Z(zx, zy) F (p_out - c) + t``, with c the image centre, F the
    optional mirror, t the shift in pixels.

    Parameters
    ----------
    seed : (2,) int tensor, stateless-random seed
    batch : number of maps (a scalar tensor is accepted)
    size : side of the square images in pixels
    params : the ranges

    Returns
    -------
    (batch, 8) float32 tensor.
    """
    seeds = tf.random.experimental.stateless_split(seed, num=6)

    def uniform(index: int, limit: float) -> tf.Tensor:
        return tf.random.stateless_uniform([batch], seeds[index], -limit, limit, dtype=tf.float32)

    theta = uniform(0, math.radians(params.rotation_deg))
    phi = uniform(1, params.shear)
    zoom_x = 1.0 + uniform(2, params.zoom)
    zoom_y = 1.0 + uniform(3, params.zoom)
    shifts = tf.random.stateless_uniform(
        [batch, 2], seeds[4], -params.shift, params.shift, dtype=tf.float32
    ) * float(size)
    if params.horizontal_flip:
        coin = tf.random.stateless_uniform([batch], seeds[5], 0.0, 1.0, dtype=tf.float32)
        mirror = tf.where(coin < 0.5, -1.0, 1.0)
    else:
        mirror = tf.ones([batch], tf.float32)

    cos, sin = tf.cos(theta), tf.sin(theta)
    # R(theta) @ [[1, -sin(phi)], [0, cos(phi)]] @ diag(zoom_x * mirror, zoom_y)
    shear_x, shear_y = -tf.sin(phi), tf.cos(phi)
    a00 = cos * zoom_x * mirror
    a01 = (cos * shear_x - sin * shear_y) * zoom_y
    a10 = sin * zoom_x * mirror
    a11 = (sin * shear_x + cos * shear_y) * zoom_y
    centre = (size - 1) / 2.0
    a02 = centre + shifts[:, 0] - (a00 + a01) * centre
    a12 = centre + shifts[:, 1] - (a10 + a11) * centre
    zeros = tf.zeros_like(a00)
    return tf.stack([a00, a01, a02, a10, a11, a12, zeros, zeros], axis=1)


def warp(images: tf.Tensor, transforms: tf.Tensor, fill_mode: str = "nearest") -> tf.Tensor:
    """Warp a batch with one transform row each (bilinear).

    Parameters
    ----------
    images : (B, H, W, C) float32
    transforms : (B, 8) float32 from ``random_affine_transforms``
    fill_mode : see ``AugmentParams.fill_mode``

    Returns
    -------
    (B, H, W, C) float32.
    """
    return tf.raw_ops.ImageProjectiveTransformV3(
        images=images,
        transforms=transforms,
        output_shape=tf.shape(images)[1:3],
        fill_value=0.0,
        interpolation="BILINEAR",
        fill_mode=fill_mode.upper(),
    )


def adjust_photometric(images: tf.Tensor, seed: tf.Tensor, params: AugmentParams) -> tf.Tensor:
    """Random contrast about each image's mean, then a brightness offset; clipped to [0, 255].

    Parameters
    ----------
    images : (B, H, W, C) float32, 0-255
    seed : (2,) int tensor
    params : the ranges (``brightness``, ``contrast``)

    Returns
    -------
    (B, H, W, C) float32 in [0, 255].
    """
    batch = tf.shape(images)[0]
    seeds = tf.random.experimental.stateless_split(seed, num=2)
    factor = 1.0 + tf.random.stateless_uniform(
        [batch, 1, 1, 1], seeds[0], -params.contrast, params.contrast, dtype=tf.float32
    )
    offset = 255.0 * tf.random.stateless_uniform(
        [batch, 1, 1, 1], seeds[1], -params.brightness, params.brightness, dtype=tf.float32
    )
    mean = tf.reduce_mean(images, axis=[1, 2, 3], keepdims=True)
    return tf.clip_by_value((images - mean) * factor + mean + offset, 0.0, 255.0)


def augment_pair(
    visual: tf.Tensor, thermal: tf.Tensor, seed: tf.Tensor, params: AugmentParams
) -> tuple[tf.Tensor, tf.Tensor]:
    """Augment a batch of pairs: the same geometry for both images of a pair, own photometry each.

    Parameters
    ----------
    visual : (B, S, S, 3) float32, 0-255
    thermal : (B, S, S, C) float32, 0-255 (C = 1 or 3)
    seed : (2,) int tensor; the same seed gives the same augmentation
    params : the ranges

    Returns
    -------
    (visual, thermal) with the input shapes, float32 in [0, 255].
    """
    if visual.shape[1:3] != thermal.shape[1:3]:
        raise ValueError(
            f"the images of a pair must have the same size to share one geometry; got visual "
            f"{visual.shape} and thermal {thermal.shape} (resize both to S x S first)"
        )
    seeds = tf.random.experimental.stateless_split(seed, num=3)
    if params.geometric:
        size = visual.shape[1]
        if size is None or visual.shape[2] != size:
            raise ValueError(f"augment_pair needs square images of static size, got {visual.shape}")
        transforms = random_affine_transforms(seeds[0], tf.shape(visual)[0], size, params)
        # one warp of the stacked channels: the pair cannot get two geometries
        stacked = warp(tf.concat([visual, thermal], axis=-1), transforms, params.fill_mode)
        visual, thermal = stacked[..., :3], stacked[..., 3:]
    if params.photometric:
        visual = adjust_photometric(visual, seeds[1], params)
        thermal = adjust_photometric(thermal, seeds[2], params)
    return visual, thermal
