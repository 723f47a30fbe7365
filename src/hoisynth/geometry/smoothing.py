"""Gaussian smoothing of time series, without importing scipy.ndimage (~0.25 s).

:func:`gaussian_smooth` gives the same numbers as ``scipy.ndimage.gaussian_filter1d(x, sigma,
axis, mode="nearest", truncate=4.0)``: a normalised kernel ``exp(-k^2 / (2 sigma^2))`` for
``|k| <= int(truncate * sigma + 0.5)``, the series extended by repeating its end values.
"""

from __future__ import annotations

import numpy as np


def gaussian_kernel(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """(2r + 1,) float64 weights summing to 1, ``r = int(truncate * sigma + 0.5)``."""
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma!r}")
    radius = int(truncate * float(sigma) + 0.5)
    k = np.arange(-radius, radius + 1, dtype=np.float64)
    w = np.exp(-0.5 * (k / float(sigma)) ** 2)
    return w / w.sum()


def gaussian_smooth(
    x: np.ndarray, sigma: float, axis: int = 0, truncate: float = 4.0
) -> np.ndarray:
    """``x`` (any shape) smoothed along ``axis`` by a Gaussian of ``sigma`` samples (float64);
    the ends are extended with their edge values (scipy's ``mode="nearest"``)."""
    arr = np.moveaxis(np.asarray(x, dtype=np.float64), axis, 0)
    w = gaussian_kernel(sigma, truncate)
    radius = (len(w) - 1) // 2
    n = arr.shape[0]
    if n == 0:
        return np.moveaxis(arr.copy(), 0, axis)
    padded = np.concatenate(
        [np.repeat(arr[:1], radius, axis=0), arr, np.repeat(arr[-1:], radius, axis=0)], axis=0
    )
    out = np.zeros_like(arr)
    for j, weight in enumerate(w):  # a short kernel: a few vectorised slices
        out += weight * padded[j : j + n]
    return np.moveaxis(out, 0, axis)
