"""Non-learned temporal baselines: smoothing inside each clip (never across clip boundaries).

These are the honest floor a learned refiner must beat: identity (the input as is),
a Gaussian filter and a Savitzky-Golay filter along time, applied per clip to every
coordinate of every vertex and joint at once (one vectorised call per clip).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter

METHODS = ("identity", "gaussian", "savgol")


def smooth_clip(x: np.ndarray, method: str, sigma: float = 2.0, window: int = 9, polyorder: int = 2) -> np.ndarray:
    """Smooth ``x (T, ...)`` along axis 0.

    ``gaussian``: ``sigma`` in frames, edges by reflection of the nearest frame;
    ``savgol``: odd ``window`` frames (clamped to the clip length), polynomial order ``polyorder``.
    """
    x = np.asarray(x)
    if method == "identity" or len(x) < 3:
        return x.copy()
    if method == "gaussian":
        return gaussian_filter1d(x.astype(np.float64), sigma=sigma, axis=0, mode="nearest").astype(x.dtype)
    if method == "savgol":
        w = min(int(window) | 1, len(x) if len(x) % 2 else len(x) - 1)
        if w <= polyorder:
            return x.copy()
        return savgol_filter(x.astype(np.float64), w, polyorder, axis=0, mode="interp").astype(x.dtype)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def smooth_in_clips(x: np.ndarray, clip_starts: np.ndarray, clip_lengths: np.ndarray, method: str,
                    **kw) -> np.ndarray:
    """Apply :func:`smooth_clip` to each clip of ``x (F, ...)``; frames outside clips are copied."""
    out = np.array(x, copy=True)
    for s, n in zip(np.asarray(clip_starts), np.asarray(clip_lengths)):
        out[s:s + n] = smooth_clip(x[s:s + n], method, **kw)
    return out
