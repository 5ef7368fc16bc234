"""tf.data over scene datasets for the dense segmenter: random crops for training, full frames else.

A scene dataset has the scene layout of ``../shared/GUIDE.md`` (``visual/``, ``ir/``, ``masks/``),
read with :mod:`preprocessing.scene_io` (visual RGB uint8; IR through the kit's thermal
normalisation, (H, W) float32 0-255; frames of different sizes refused naming the files).
Splits are by scene, never by pixel: ``train:1-14,val:15-17,test:18-20``
(:func:`deepfusenet.scenes.scene_patches.parse_split_spec`).

Training batches: square ``crop`` x ``crop`` windows at random positions of random training scenes
(every scene equally likely), then the paired augmentation of :mod:`deepfusenet.data.augment`:
ONE random affine map per sample warps the visual crop, the thermal crop (bilinear) and the mask
(nearest neighbour, so labels stay labels), with the same fill mode; brightness and contrast are
drawn per stream. Then optional modality dropout (:mod:`deepfusenet.data.modality_dropout`).
The thermal frame is fed as 3 equal channels (:func:`preprocessing.image_io.thermal_to_rgb`).
With a registration (``reg.json`` of ``python -m preprocessing.register``) every scene is read
aligned (:func:`preprocessing.registration_file.load_registered_scene`: the thermal frame warped
onto the visual one, O-D frames unwrapped first) before any crop is cut.

Masks: binary (non-zero = vegetation) -> (B, S, S, 1) float32 0/1; with ``class_ids`` the stored
ids -> (B, S, S) int32.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tensorflow as tf

from deepfusenet.data.augment import AugmentParams, adjust_photometric, random_affine_transforms
from deepfusenet.data.modality_dropout import check_probability, drop_modalities
from deepfusenet.scenes.scene_patches import parse_split_spec
from preprocessing.image_io import read_mask_ids, thermal_to_rgb
from preprocessing.registration_file import Registration, load_registered_scene
from preprocessing.scene_io import discover_scenes, load_scene

#: The kit's default ranges (the dissertation's geometry, mild photometry).
DEFAULT_AUGMENT = AugmentParams()


@dataclass(frozen=True)
class SceneFrames:
    """One scene's pixels as the segmenter takes them.

    Attributes
    ----------
    name : str
    visual : (H, W, 3) uint8 RGB
    thermal : (H, W, 3) float32 0-255 (the normalised thermal frame, 3 equal channels)
    mask : (H, W) uint8 0/1 (binary) or the stored class ids (uint8/uint16)
    """

    name: str
    visual: np.ndarray
    thermal: np.ndarray
    mask: np.ndarray

    def inputs(self) -> dict[str, np.ndarray]:
        """The model's inputs for this frame: ``visual``, ``thermal`` (1, H, W, 3) float32."""
        return {
            "visual": self.visual[None].astype(np.float32),
            "thermal": self.thermal[None].astype(np.float32),
        }


def _check_binary_mask(path: Path) -> None:
    values = np.unique(read_mask_ids(path))
    if len(values) > 2:
        shown = ", ".join(str(v) for v in values[:8]) + (", ..." if len(values) > 8 else "")
        raise ValueError(
            f"mask {path} holds {len(values)} values ({shown}); a binary vegetation mask holds "
            "0 and one other value: save it as a lossless PNG without anti-aliasing, or train on "
            "class ids (class_ids=True)"
        )


def load_scene_frames(
    root: str | Path, *, class_ids: bool = False, registration: Registration | None = None
) -> list[SceneFrames]:
    """Read every scene of a scene-layout folder (masks required), sorted by name.

    Parameters
    ----------
    root : folder holding ``visual/``, ``ir/``, ``masks/``
    class_ids : keep the stored mask values as class ids instead of ``!= 0``
    registration : warp each thermal frame onto its visual frame (a fixed rig's or per-frame
        ``reg.json``, :func:`preprocessing.registration_file.read_registration`); None: as stored

    Raises
    ------
    preprocessing.scene_io.SceneError
        Missing folders, unpaired or duplicate files (all listed).
    ValueError
        An unreadable file, or frames/masks whose sizes differ (naming the files); with a
        registration also frames of other sizes than registered, or ``class_ids`` with an O-D
        rig's registration (its masks are unwrapped as binary); (``class_ids`` False) a mask with
        more than two values: anti-aliased or JPEG masks and class-id masks are not binary
        (naming the file).
    """
    root = Path(root)
    scenes = discover_scenes(root)
    if class_ids and registration is not None and registration.omni is not None:
        raise ValueError(
            f"registration {registration.path} unwraps O-D frames, and class-id masks are not "
            "unwrapped; train on binary masks, or register frames already unwrapped"
        )
    frames = []
    for scene in scenes:
        if registration is None:
            loaded = load_scene(scene)
        else:
            loaded = load_registered_scene(scene, registration)
        if class_ids:
            mask = read_mask_ids(scene.mask)
        else:
            _check_binary_mask(scene.mask)
            mask = loaded.mask.astype(np.uint8)
        frames.append(SceneFrames(scene.name, loaded.visual, thermal_to_rgb(loaded.ir), mask))
    return frames


def split_scene_frames(
    root: str | Path,
    split: str,
    *,
    class_ids: bool = False,
    registration: Registration | None = None,
) -> dict[str, list[SceneFrames]]:
    """The scenes of ``root`` per split of ``split`` (e.g. ``train:1-14,val:15-17,test:18-20``),
    aligned by ``registration`` when given (:func:`load_scene_frames`).

    Raises
    ------
    ValueError
        A bad split spec (see :func:`parse_split_spec`), or no ``train`` split.
    """
    frames = load_scene_frames(root, class_ids=class_ids, registration=registration)
    chosen = parse_split_spec(split, [frame.name for frame in frames])
    if not chosen.get("train"):
        raise ValueError(f"--split {split!r} selects no train scenes of {root}; name train:...")
    by_name = {frame.name: frame for frame in frames}
    return {name: [by_name[scene] for scene in members] for name, members in chosen.items()}


def _check_crop(scenes: list[SceneFrames], crop: int) -> None:
    if not scenes:
        raise ValueError("no training scenes given; check --split")
    if int(crop) < 8:
        raise ValueError(f"--crop {crop}: use at least 8 pixels")
    small = [f"{s.name} ({s.visual.shape[1]}x{s.visual.shape[0]})" for s in scenes]
    small = [text for s, text in zip(scenes, small, strict=True) if min(s.visual.shape[:2]) < crop]
    if small:
        raise ValueError(
            f"--crop {crop} is larger than training scene(s) {', '.join(small[:5])}; "
            "use a smaller --crop"
        )


def random_crops(
    scenes: list[SceneFrames], crop: int, seed: int
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Endless ``(visual, thermal, mask)`` crops of side ``crop`` at uniform random positions."""
    _check_crop(scenes, crop)
    rng = np.random.default_rng(seed)
    while True:
        scene = scenes[int(rng.integers(len(scenes)))]
        height, width = scene.mask.shape
        top = int(rng.integers(height - crop + 1))
        left = int(rng.integers(width - crop + 1))
        window = (slice(top, top + crop), slice(left, left + crop))
        yield (
            scene.visual[window].astype(np.float32),
            scene.thermal[window],
            scene.mask[window].astype(np.int32),
        )


def _warp(images: tf.Tensor, transforms: tf.Tensor, interpolation: str, fill_mode: str):
    return tf.raw_ops.ImageProjectiveTransformV3(
        images=images,
        transforms=transforms,
        output_shape=tf.shape(images)[1:3],
        fill_value=0.0,
        interpolation=interpolation,
        fill_mode=fill_mode.upper(),
    )


def augment_batch(
    visual: tf.Tensor,
    thermal: tf.Tensor,
    mask: tf.Tensor,
    seed: tf.Tensor,
    params: AugmentParams,
) -> tuple[tf.Tensor, tf.Tensor, tf.Tensor]:
    """One affine map per sample for both images and the mask; photometry per stream.

    Parameters
    ----------
    visual, thermal : (B, S, S, 3) float32 0-255
    mask : (B, S, S) int32 labels
    seed : (2,) int tensor
    params : the augmentation ranges

    Returns
    -------
    (visual, thermal, mask) of the input shapes; the mask warped nearest-neighbour.
    """
    seeds = tf.random.experimental.stateless_split(seed, num=3)
    if params.geometric:
        size = visual.shape[1]
        transforms = random_affine_transforms(seeds[0], tf.shape(visual)[0], size, params)
        stacked = _warp(tf.concat([visual, thermal], -1), transforms, "BILINEAR", params.fill_mode)
        visual, thermal = stacked[..., :3], stacked[..., 3:]
        labels = tf.cast(mask[..., None], tf.float32)
        mask = tf.cast(_warp(labels, transforms, "NEAREST", params.fill_mode)[..., 0], tf.int32)
    if params.photometric:
        visual = adjust_photometric(visual, seeds[1], params)
        thermal = adjust_photometric(thermal, seeds[2], params)
    return visual, thermal, mask


def training_dataset(
    scenes: list[SceneFrames],
    *,
    crop: int = 256,
    batch_size: int = 8,
    seed: int = 0,
    augment: AugmentParams | None = DEFAULT_AUGMENT,
    modality_dropout: float = 0.0,
    class_ids: bool = False,
    steps: int | None = None,
) -> tf.data.Dataset:
    """Endless training batches ``({"visual", "thermal"}, mask)`` (module docstring).

    Parameters
    ----------
    scenes : the training scenes (:func:`split_scene_frames` ``["train"]``)
    crop : side of the square crops in pixels (<= every scene's smaller side)
    batch_size : crops per batch
    seed : seeds the crop positions and the augmentation (same seed, same batches)
    augment : augmentation ranges, or None for none
    modality_dropout : chance in [0, 1] that a sample loses one stream
    class_ids : masks are class ids ((B, S, S) int32) instead of binary ((B, S, S, 1) float32)
    steps : None: endless batches, crops drawn by a Python generator; N: the first N batches of
        that same sequence, their crops drawn up front into arrays (``N * batch_size * S * S *
        28`` bytes). The batches are identical; the arrays avoid ``from_generator``, after which
        TensorFlow's CPU kernels in the same process spent about as much time in the kernel
        (page faults) as in computing: a compact segmenter's training step took ~1.4 s instead
        of ~0.5 s on a 2-core AVX2 EPYC

    Returns
    -------
    tf.data.Dataset of ``({"visual": (B, S, S, 3), "thermal": (B, S, S, 3)}, mask)``, float32
    raw 0-255 pixels.
    """
    _check_crop(scenes, crop)
    probability = check_probability(modality_dropout)
    crop = int(crop)
    if int(batch_size) < 1:
        raise ValueError(f"--batch-size {batch_size}: expected >= 1")
    signature = (
        tf.TensorSpec((crop, crop, 3), tf.float32),
        tf.TensorSpec((crop, crop, 3), tf.float32),
        tf.TensorSpec((crop, crop), tf.int32),
    )
    if steps is None:
        crops = tf.data.Dataset.from_generator(
            lambda: random_crops(scenes, crop, seed), output_signature=signature
        )
    else:
        if int(steps) < 1:
            raise ValueError(f"steps={steps}: expected >= 1 batches (or None for endless)")
        drawn = random_crops(scenes, crop, seed)
        samples = [next(drawn) for _ in range(int(steps) * int(batch_size))]
        crops = tf.data.Dataset.from_tensor_slices(
            tuple(np.stack([sample[part] for sample in samples]) for part in range(3))
        )
    batches = crops.batch(int(batch_size), drop_remainder=True).enumerate()

    def step(index, batch):
        visual, thermal, mask = batch
        seeds = tf.random.experimental.stateless_split(
            tf.stack([tf.cast(seed, tf.int64), index]), num=2
        )
        if augment is not None:
            visual, thermal, mask = augment_batch(visual, thermal, mask, seeds[0], augment)
        if probability > 0:
            visual, thermal, _ = drop_modalities(visual, thermal, seeds[1], probability)
        target = mask if class_ids else tf.cast(mask[..., None] != 0, tf.float32)
        return {"visual": visual, "thermal": thermal}, target

    return batches.map(step, num_parallel_calls=tf.data.AUTOTUNE).prefetch(2)
