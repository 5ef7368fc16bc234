"""Vegetation indices from a visible band and an infrared band (near-IR or far-IR / thermal).

All functions are pure and elementwise. Bands may be uint8, uint16 or float:

- uint8 is taken as it is (0-255);
- uint16 is scaled by 255 / 65535 so that both integer depths share the 0-255 scale;
- float is taken to be on that 0-255 scale already (as ``preprocessing.image_io.read_thermal``
  returns thermal frames); pass both bands of a float pair in the same units.

Ratio indices (NDVI, MNDVI, blue NDVI) do not depend on the common scale; the difference indices
(DVI, PVI) are returned in units of full scale (the 0-255 scale divided by 255, so in [-1, 1]).
Where a ratio's denominator is 0 (both bands black) the index is 0, not NaN.

References
----------
Rouse et al. (1974), NDVI: (NIR - red) / (NIR + red).
The dissertation's MNDVI (chapter 3.2): the same ratio with the far-infrared (thermal) frame in
place of the near-infrared band; with a near-IR band it is the classical NDVI.
Richardson & Wiegand (1977), PVI: distance from the soil line NIR = a * red + b.
"""

from __future__ import annotations

import numpy as np

_UINT16_TO_8BIT_SCALE = np.float32(255.0 / 65535.0)


def as_band(band: np.ndarray, name: str = "band") -> np.ndarray:
    """One image band as float32 on the 0-255 scale (see the module docstring).

    Parameters
    ----------
    band : (H, W) ndarray, uint8, uint16 or float
    name : what to call the band in error messages

    Returns
    -------
    (H, W) float32 ndarray.

    Raises
    ------
    TypeError
        Another dtype (signed integers, bool, ...).
    ValueError
        A band that is not 2-D, or a float band with NaN/inf.
    """
    band = np.asarray(band)
    if band.ndim != 2:
        raise ValueError(
            f"{name} must be a single (H, W) band, got shape {band.shape}; pass one channel, "
            "e.g. rgb[:, :, 0] for red"
        )
    if band.dtype == np.uint8:
        return band.astype(np.float32)
    if band.dtype == np.uint16:
        return band.astype(np.float32) * _UINT16_TO_8BIT_SCALE
    if np.issubdtype(band.dtype, np.floating):
        out = band.astype(np.float32, copy=False)
        if not np.isfinite(out).all():
            raise ValueError(f"{name} contains NaN or inf values; clean or mask them first")
        return out
    raise TypeError(f"{name} has dtype {band.dtype}; expected uint8, uint16 or float")


def _pair(a: np.ndarray, b: np.ndarray, names: tuple[str, str]) -> tuple[np.ndarray, np.ndarray]:
    a, b = as_band(a, names[0]), as_band(b, names[1])
    if a.shape != b.shape:
        raise ValueError(
            f"{names[0]} has shape {a.shape} but {names[1]} has shape {b.shape}; resize one band "
            "so both cover the same pixels"
        )
    return a, b


def normalised_difference(high: np.ndarray, low: np.ndarray) -> np.ndarray:
    """``(high - low) / (high + low)`` on 0-255-scaled bands, 0 where the sum is 0, in [-1, 1].

    Parameters
    ----------
    high, low : (H, W) float32 ndarray, already on one scale (see :func:`as_band`)

    Returns
    -------
    (H, W) float32 ndarray in [-1, 1].
    """
    total = high + low
    difference = high - low
    out = np.zeros_like(total)
    np.divide(difference, total, out=out, where=total != 0)
    return np.clip(out, -1.0, 1.0, out=out)


def ndvi(red: np.ndarray, nir: np.ndarray) -> np.ndarray:
    """Normalised difference vegetation index ``(NIR - red) / (NIR + red)``.

    Parameters
    ----------
    red, nir : (H, W) ndarray, uint8/uint16/float (see module docstring)

    Returns
    -------
    (H, W) float32 ndarray in [-1, 1]; 0 where red + NIR = 0.

    Examples
    --------
    >>> ndvi(np.array([[10, 0]], np.uint8), np.array([[30, 0]], np.uint8)).tolist()
    [[0.5, 0.0]]
    """
    red_band, nir_band = _pair(red, nir, ("red", "nir"))
    return normalised_difference(nir_band, red_band)


def mndvi(red: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """The dissertation's modified NDVI: ``(IR - red) / (IR + red)`` with a far-IR (thermal) band.

    With a near-infrared band as ``ir`` this is :func:`ndvi`. A thermal band should carry the
    kit's thermal normalisation (``preprocessing.image_io.read_thermal``: 0-255 float) so that its
    scale matches the 8-bit red band.

    Parameters
    ----------
    red : (H, W) ndarray, uint8/uint16/float; the red channel of the visual frame
    ir : (H, W) ndarray, uint8/uint16/float; thermal or near-IR frame registered to ``red``

    Returns
    -------
    (H, W) float32 ndarray in [-1, 1]; 0 where red + IR = 0.

    References
    ----------
    Dissertation, chapter 3.2 (MNDVI with the O-D far-infrared camera).
    """
    red_band, ir_band = _pair(red, ir, ("red", "ir"))
    return normalised_difference(ir_band, red_band)


def blue_ndvi(blue: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """Blue-band variant ``(IR - blue) / (IR + blue)`` (vegdetect_IRR.m; "blue NDVI").

    Used when the red channel is contaminated by infrared (cameras without an IR-cut filter) or,
    as in vegdetect_IRR.m, as a second colour cue beside the red-band index.

    Parameters
    ----------
    blue, ir : (H, W) ndarray, uint8/uint16/float

    Returns
    -------
    (H, W) float32 ndarray in [-1, 1]; 0 where blue + IR = 0.
    """
    blue_band, ir_band = _pair(blue, ir, ("blue", "ir"))
    return normalised_difference(ir_band, blue_band)


def dvi(red: np.ndarray, nir: np.ndarray) -> np.ndarray:
    """Difference vegetation index ``NIR - red`` in units of full scale.

    Parameters
    ----------
    red, nir : (H, W) ndarray, uint8/uint16/float

    Returns
    -------
    (H, W) float32 ndarray in [-1, 1] for 0-255-scaled input (255 -> 1).

    Examples
    --------
    >>> dvi(np.array([[51]], np.uint8), np.array([[204]], np.uint8)).tolist()
    [[0.6000000238418579]]
    """
    red_band, nir_band = _pair(red, nir, ("red", "nir"))
    return (nir_band - red_band) / np.float32(255.0)


def pvi(
    red: np.ndarray, nir: np.ndarray, soil_slope: float = 1.0, soil_intercept: float = 0.0
) -> np.ndarray:
    """Perpendicular vegetation index: signed distance from the soil line.

    ``PVI = (NIR - a * red - b) / sqrt(1 + a^2)`` with the soil line ``NIR = a * red + b`` fitted
    on bare-soil pixels; bands in units of full scale (0-255 scale / 255).

    Parameters
    ----------
    red, nir : (H, W) ndarray, uint8/uint16/float
    soil_slope : float, the soil line's slope ``a`` (dimensionless), default 1
    soil_intercept : float, the soil line's intercept ``b`` in units of full scale, default 0

    Returns
    -------
    (H, W) float32 ndarray; positive above the soil line (vegetation).

    Raises
    ------
    ValueError
        A non-finite soil line.
    """
    if not (np.isfinite(soil_slope) and np.isfinite(soil_intercept)):
        raise ValueError(f"soil line must be finite, got a={soil_slope}, b={soil_intercept}")
    red_band, nir_band = _pair(red, nir, ("red", "nir"))
    scale = np.float32(1.0 / 255.0)
    distance = nir_band * scale - np.float32(soil_slope) * red_band * scale
    distance -= np.float32(soil_intercept)
    return distance / np.float32(np.sqrt(1.0 + soil_slope**2))
