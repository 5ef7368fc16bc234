"""Reading visual and thermal frames, and the one way thermal input is normalised.

NumPy/OpenCV only: the training pipeline, the exporter's verification and the robot runtime all
call these functions, so a frame means the same thing everywhere.

Thermal normalisation (recorded as ``THERMAL_NORMALISATION`` in run folders and ONNX metadata):

- 8-bit grey: used as it is (the camera's own gain control already mapped it to 0-255);
- 8-bit RGB-encoded grey (R == G == B up to ``RGB_GREY_TOLERANCE``): the mean of the channels;
  a false-colour palette (channels that differ) is refused, since it does not encode temperature;
- 16-bit radiometric PNG/TIFF: a per-frame linear stretch that maps the 0.5th and 99.5th
  percentiles of the frame to 0 and 255, clipped (what a camera's automatic gain control does when
  it writes 8-bit frames, so 16-bit and 8-bit sources look alike to the network).

The network's thermal stream receives the normalised frame repeated on 3 channels.

Truncated files are refused rather than half-decoded: OpenCV returns a partial JPEG (grey lower
part, a warning on stderr) where its PNG and TIFF readers fail, so ``find_truncation`` checks the
end markers of PNG and JPEG byte streams before decoding.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

THERMAL_NORMALISATION = (
    "8-bit grey as is; 8-bit RGB-encoded grey -> channel mean; 16-bit -> per-frame linear "
    "stretch of percentiles 0.5..99.5 to 0..255, clipped; repeated on 3 channels"
)
RGB_GREY_TOLERANCE = 8
STRETCH_PERCENTILES = (0.5, 99.5)

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"})


def is_image_file(path: str | Path) -> bool:
    """True for a file name with an image suffix we read (not ``.DS_Store``, notes, ...)."""
    name = Path(path).name
    return not name.startswith(".") and Path(name).suffix.lower() in IMAGE_SUFFIXES


def images_by_stem(folder: str | Path) -> tuple[dict[str, Path], list[tuple[Path, Path]]]:
    """The image files of ``folder`` keyed by stem, and the files whose stem is already taken.

    Parameters
    ----------
    folder : str or Path
        An existing folder. Sub-folders and non-image files (:func:`is_image_file`) are skipped.

    Returns
    -------
    by_stem : dict
        stem -> the first image with that stem in sorted name order.
    duplicates : list of (kept, skipped) Path pairs
        Every later image whose stem ``kept`` already holds, in sorted order; callers report them
        (a pair matched by stem would be ambiguous).
    """
    by_stem: dict[str, Path] = {}
    duplicates: list[tuple[Path, Path]] = []
    for path in sorted(Path(folder).iterdir()):
        if not (path.is_file() and is_image_file(path)):
            continue
        if path.stem in by_stem:
            duplicates.append((by_stem[path.stem], path))
        else:
            by_stem[path.stem] = path
    return by_stem, duplicates


def find_truncation(data: bytes) -> str | None:
    """Why a PNG or JPEG byte stream is incomplete, or None when it ends as it should.

    PNG must end with its ``IEND`` chunk; a JPEG's last end-of-image marker (``FF D9``) must come
    after its last start-of-scan marker (``FF DA``), which also catches a truncated main image
    behind a complete EXIF thumbnail. Other formats return None (their decoders fail on
    truncation themselves).

    Examples
    --------
    >>> find_truncation(b"\\xff\\xd8\\xff\\xda" + bytes(10)) is not None
    True
    >>> find_truncation(b"\\xff\\xd8\\xff\\xda" + bytes(10) + b"\\xff\\xd9") is None
    True
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if data.rfind(b"IEND", max(len(data) - 64, 0)) < 0:
            return "PNG stream has no IEND chunk at its end (file truncated)"
    elif data[:2] == b"\xff\xd8":
        if data.rfind(b"\xff\xd9") < data.rfind(b"\xff\xda"):
            return "JPEG stream stops before its end-of-image marker (file truncated)"
    return None


def _decode(data: np.ndarray, path: Path) -> np.ndarray | None:
    """``cv2.imdecode`` unchanged; None for no bytes; a header OpenCV refuses is a ValueError."""
    if not data.size:
        return None
    try:
        return cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    except cv2.error as error:  # e.g. a header claiming more than CV_IO_MAX_IMAGE_PIXELS
        reason = str(error).strip().splitlines()[-1]
        raise ValueError(
            f"image file {path} cannot be decoded ({reason}); its header may claim an "
            "impossible size: re-export it or remove it"
        ) from None


def _read_unchanged(path: str | Path) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"image file {path} does not exist")
    data = np.fromfile(str(path), dtype=np.uint8)
    truncation = find_truncation(data.tobytes())
    if truncation is not None:
        raise ValueError(f"image file {path}: {truncation}; re-export or remove it")
    image = _decode(data, path)
    if image is None:
        raise ValueError(
            f"image file {path} cannot be decoded (unreadable, truncated or not an image); "
            "re-export it as PNG or remove it"
        )
    if image.dtype not in (np.uint8, np.uint16):
        raise ValueError(
            f"image file {path} has pixel type {image.dtype}; expected 8-bit or 16-bit integers"
        )
    return image


def read_visual(path: str | Path) -> np.ndarray:
    """Read a colour frame.

    Returns
    -------
    image : (H, W, 3) uint8 ndarray, RGB order. Grey frames are repeated on 3 channels, an alpha
        channel is dropped, 16-bit frames are scaled to 8 bits.

    Raises
    ------
    ValueError
        The file is missing, cannot be decoded, or is not 8/16-bit.
    """
    image = _read_unchanged(path)
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    elif image.shape[2] == 4:
        image = image[:, :, :3]
    elif image.shape[2] != 3:
        raise ValueError(f"image file {path} has {image.shape[2]} channels; expected 1, 3 or 4")
    return np.ascontiguousarray(image[:, :, ::-1])


def normalise_thermal(image: np.ndarray, source: str = "thermal frame") -> np.ndarray:
    """Normalise a thermal frame as documented in this module.

    Parameters
    ----------
    image : (H, W) or (H, W, 3|4) uint8, or (H, W) uint16 ndarray
    source : name used in error messages (usually the file path)

    Returns
    -------
    (H, W) float32 ndarray in [0, 255].

    Raises
    ------
    ValueError
        A colour (false-colour palette) image, or an unsupported dtype / channel count.
    """
    if image.ndim == 3:
        if image.dtype != np.uint8:
            raise ValueError(f"{source}: multi-channel thermal frames must be 8-bit")
        channels = image[:, :, :3].astype(np.int16)
        spread = int(np.max(channels.max(axis=2) - channels.min(axis=2))) if channels.size else 0
        if spread > RGB_GREY_TOLERANCE:
            raise ValueError(
                f"{source}: thermal frame has 3 different channels (max spread {spread}); a "
                "colour photograph or a false-colour palette does not encode temperature. Give "
                "the thermal camera's grey 8-bit or 16-bit radiometric output instead"
            )
        return channels.mean(axis=2).astype(np.float32)
    if image.ndim != 2:
        raise ValueError(
            f"{source}: expected a (H, W) or (H, W, 3) thermal frame, got {image.shape}"
        )
    if image.dtype == np.uint8:
        return image.astype(np.float32)
    if image.dtype == np.uint16:
        low, high = np.percentile(image, STRETCH_PERCENTILES)
        scale = 255.0 / max(float(high - low), 1.0)
        stretched = (image.astype(np.float32) - np.float32(low)) * np.float32(scale)
        return np.clip(stretched, 0.0, 255.0)
    raise ValueError(f"{source}: thermal pixel type {image.dtype} is not supported (uint8, uint16)")


def read_thermal(path: str | Path) -> np.ndarray:
    """Read and normalise a thermal frame: (H, W) float32 in [0, 255] (see module docstring)."""
    return normalise_thermal(_read_unchanged(path), source=f"thermal image file {path}")


def thermal_bit_depth(path: str | Path) -> int:
    """8 or 16: the bit depth of a thermal file as stored."""
    return 16 if _read_unchanged(path).dtype == np.uint16 else 8


def resize_square(image: np.ndarray, size: int) -> np.ndarray:
    """Resize a frame or patch to ``size x size`` pixels (aspect ratio not kept).

    Area averaging when shrinking (no aliasing), bilinear when enlarging; an image already of that
    size is returned unchanged, so resizing never alters pixels it does not have to.

    Parameters
    ----------
    image : (H, W) or (H, W, C) ndarray (uint8, uint16 or float32)
    size : side of the output in pixels, >= 1

    Returns
    -------
    (size, size) or (size, size, C) ndarray of the input's dtype.
    """
    if size < 1:
        raise ValueError(f"resize size must be a positive number of pixels, got {size}")
    height, width = image.shape[:2]
    if (height, width) == (size, size):
        return image
    shrinking = height >= size and width >= size
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    resized = cv2.resize(image, (size, size), interpolation=interpolation)
    if image.ndim == 3 and resized.ndim == 2:  # OpenCV drops a single channel axis
        resized = resized[:, :, None]
    return resized


def thermal_to_rgb(thermal: np.ndarray) -> np.ndarray:
    """(H, W) -> (H, W, 3): the thermal stream's 3-channel input for VGG16-like backbones."""
    return np.repeat(thermal[:, :, None], 3, axis=2)


def read_mask_ids(path: str | Path) -> np.ndarray:
    """Read a ground-truth mask as stored: (H, W) uint8 or uint16 ndarray.

    Non-zero means vegetation, or the values are class ids; callers decide which.

    Raises
    ------
    ValueError
        The file is missing, undecodable, or has more than one channel.
    """
    path = Path(path)
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else np.zeros(0, np.uint8)
    mask = _decode(data, path)
    if mask is None:
        raise ValueError(
            f"mask file {path} is missing or cannot be decoded; save masks as single-channel PNG"
        )
    if mask.ndim != 2:
        raise ValueError(
            f"mask file {path} has shape {mask.shape}; masks must be single-channel (H, W) PNG "
            "(non-zero = vegetation, or class ids). Convert it with cv2.cvtColor(..., COLOR_BGR2GRAY)"
        )
    return mask
