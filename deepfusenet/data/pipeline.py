"""The paired tf.data pipeline: (visual, thermal) batches streamed from disk, pairs kept together.

Order of the stages::

    file paths + labels --shuffle(all pairs; paths only, cheap)--> decode + resize (parallel map,
    image_io readers) --[cache]--> batch --[augment: one geometry per pair, photometry per
    stream]--> ({"visual", "thermal"}, label) --prefetch-->

Only file paths are held for the whole dataset; images are decoded as they are needed, so memory
is bounded by the shuffle/prefetch buffers, not by the number of pairs. With ``cache`` the decoded
(resized) pairs are kept in memory (``cache=True``) or in a file (``cache=PATH``); the shuffle
then runs after the cache (the whole set for a memory cache, ``FILE_CACHE_SHUFFLE_BUFFER`` pairs
for a file cache, to keep memory bounded). A file cache is not invalidated when the images
change: put ``dataset.fingerprint(ds)`` in its name.

Images are decoded with ``image_io.read_visual`` / ``image_io.read_thermal`` (the one thermal
normalisation, 16-bit PNG/TIFF included, which ``tf.image`` cannot decode) through
``tf.numpy_function``, resized to ``image_size`` with ``image_io.resize_square``, and the thermal
frame is repeated on 3 channels. Pixels stay raw 0-255: the models rescale inside themselves.

Randomness is seeded: the same ``seed`` gives the same order and the same augmentation, and each
pass (epoch) over the dataset reshuffles and redraws augmentation deterministically.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import tensorflow as tf

from deepfusenet.data.augment import AugmentParams, augment_pair
from deepfusenet.data.dataset import Pair
from preprocessing import image_io

FILE_CACHE_SHUFFLE_BUFFER = 512
MIN_IMAGE_SIZE = 8


def load_pair(visual_path: str | Path, thermal_path: str | Path, image_size: int):
    """Read one pair as the pipeline does.

    Returns
    -------
    visual : (S, S, 3) uint8 RGB
    thermal : (S, S) float32, 0-255 (``image_io.read_thermal``'s normalisation)
    """
    visual = image_io.resize_square(image_io.read_visual(visual_path), image_size)
    thermal = image_io.resize_square(image_io.read_thermal(thermal_path), image_size)
    return np.ascontiguousarray(visual), np.ascontiguousarray(thermal, dtype=np.float32)


def load_pair_arrays(
    pairs: Sequence[Pair], image_size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Load a (small) set of pairs into arrays, without augmentation.

    Parameters
    ----------
    pairs : the pairs, in the order wanted
    image_size : side S in pixels

    Returns
    -------
    visual : (N, S, S, 3) float32, 0-255
    thermal : (N, S, S, 3) float32, 0-255 (normalised thermal repeated on 3 channels)
    labels : (N,) int32
    """
    pairs = _check_pairs(pairs)
    image_size = _check_positive_int("image_size", image_size, MIN_IMAGE_SIZE)
    visual = np.empty((len(pairs), image_size, image_size, 3), np.float32)
    thermal = np.empty((len(pairs), image_size, image_size, 3), np.float32)
    for index, pair in enumerate(pairs):
        visual_pixels, thermal_pixels = load_pair(pair.visual, pair.thermal, image_size)
        visual[index] = visual_pixels
        thermal[index] = thermal_pixels[:, :, None]
    labels = np.array([pair.label for pair in pairs], np.int32)
    return visual, thermal, labels


def make_paired_dataset(
    pairs: Sequence[Pair],
    image_size: int,
    batch_size: int,
    *,
    shuffle: bool,
    augment: bool | AugmentParams,
    seed: int = 0,
    cache: bool | str | Path = False,
    repeat: bool = False,
    drop_remainder: bool = False,
) -> tf.data.Dataset:
    """Build the paired training/evaluation pipeline (module docstring).

    Parameters
    ----------
    pairs : the pairs (``dataset.discover(root).splits[split]``)
    image_size : side S in pixels both images are resized to
    batch_size : pairs per batch
    shuffle : shuffle pairs (together) each pass
    augment : False for none, True for ``AugmentParams()`` (the thesis's ranges), or the params
    seed : seed of the shuffle and the augmentation
    cache : False, True (decoded pairs kept in memory) or a file path prefix for a file cache
    repeat : repeat forever (then pass ``steps_per_epoch`` to ``fit``)
    drop_remainder : drop a last, smaller batch

    Returns
    -------
    tf.data.Dataset of ``({"visual": (B, S, S, 3) float32, "thermal": (B, S, S, 3) float32},
    labels (B,) int32)``, pixels 0-255.

    Raises
    ------
    TypeError, ValueError
        Pairs that are not ``Pair`` objects, an empty list, non-positive sizes, a bad ``cache``.
    """
    pairs = _check_pairs(pairs)
    image_size = _check_positive_int("image_size", image_size, MIN_IMAGE_SIZE)
    batch_size = _check_positive_int("batch_size", batch_size, 1)
    params = _augment_params(augment)
    if not isinstance(cache, bool | str | Path):
        raise TypeError(f"cache must be False, True or a file path, got {type(cache).__name__}")

    count = len(pairs)
    paths = tf.data.Dataset.from_tensor_slices(
        (
            tf.constant([str(p.visual) for p in pairs]),
            tf.constant([str(p.thermal) for p in pairs]),
            tf.constant([p.label for p in pairs], tf.int32),
        )
    )
    if shuffle and cache is False:
        paths = paths.shuffle(count, seed=seed, reshuffle_each_iteration=True)

    def decode(visual_path: tf.Tensor, thermal_path: tf.Tensor, label: tf.Tensor):
        visual, thermal = tf.numpy_function(
            lambda v, t: load_pair(v.decode(), t.decode(), image_size),
            [visual_path, thermal_path],
            [tf.uint8, tf.float32],
            stateful=False,
        )
        visual.set_shape((image_size, image_size, 3))
        thermal.set_shape((image_size, image_size))
        return visual, thermal, label

    pairs_ds = paths.map(decode, num_parallel_calls=tf.data.AUTOTUNE)
    if cache is not False:
        pairs_ds = pairs_ds.cache("" if cache is True else str(cache))
        if shuffle:
            buffer = count if cache is True else min(count, FILE_CACHE_SHUFFLE_BUFFER)
            pairs_ds = pairs_ds.shuffle(buffer, seed=seed, reshuffle_each_iteration=True)
    if repeat:
        pairs_ds = pairs_ds.repeat()
    batches = pairs_ds.batch(batch_size, drop_remainder=drop_remainder)

    def to_float(visual: tf.Tensor, thermal: tf.Tensor, label: tf.Tensor):
        return tf.cast(visual, tf.float32), thermal[..., None], label

    batches = batches.map(to_float, num_parallel_calls=tf.data.AUTOTUNE)
    if params is not None:
        # One random int64 per batch; rerandomised deterministically on every pass.
        seeds = tf.data.Dataset.random(seed=seed, rerandomize_each_iteration=True)

        def augment_batch(batch, batch_seed: tf.Tensor):
            visual, thermal, label = batch
            pair_seed = tf.stack([batch_seed, tf.constant(seed, tf.int64)])
            visual, thermal = augment_pair(visual, thermal, pair_seed, params)
            return visual, thermal, label

        batches = tf.data.Dataset.zip((batches, seeds)).map(
            augment_batch, num_parallel_calls=tf.data.AUTOTUNE
        )

    def to_model_inputs(visual: tf.Tensor, thermal: tf.Tensor, label: tf.Tensor):
        return {"visual": visual, "thermal": tf.repeat(thermal, 3, axis=-1)}, label

    return batches.map(to_model_inputs, num_parallel_calls=tf.data.AUTOTUNE).prefetch(
        tf.data.AUTOTUNE
    )


def _augment_params(augment: bool | AugmentParams) -> AugmentParams | None:
    if isinstance(augment, AugmentParams):
        return augment
    if isinstance(augment, bool):
        return AugmentParams() if augment else None
    raise TypeError(f"augment must be a bool or AugmentParams, got {type(augment).__name__}")


def _check_pairs(pairs: Sequence[Pair]) -> list[Pair]:
    pairs = list(pairs)
    if not pairs:
        raise ValueError("no pairs given; check the split exists (dataset.discover(root).splits)")
    for index, pair in enumerate(pairs):
        if not isinstance(pair, Pair):
            raise TypeError(
                f"pairs[{index}] is a {type(pair).__name__}; expected deepfusenet.data.dataset.Pair"
            )
    return pairs


def _check_positive_int(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return int(value)
