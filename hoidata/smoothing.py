"""Non-learned temporal baselines: smoothing inside each clip (never across clip boundaries).

These are the honest floor a learned refiner must beat: identity (the input as is),
a Gaussian filter and a Savitzky-Golay filter along time, applied per clip to every
coordinate of every vertex and joint at once (one vectorised call per clip).

``frame="object"`` smooths in the object's own frame instead of the world's: points are
mapped to ``(world - t) R^T`` per frame, smoothed, and posed back. A hand holding an
object barely moves in that frame while both move in the world, so much wider filters
pay off there (the same idea HST-Net's CPU presets use; docs/hstnet.md).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter

from .geometry import pose_points, to_local

METHODS = ("identity", "gaussian", "savgol")
FRAMES = ("world", "object")


def check_params(method: str, sigma: float = 2.0, window: int = 9, polyorder: int = 2) -> None:
    """Refuse parameters that would not smooth (one-line :class:`InputError` naming the option).

    ``gaussian``: ``sigma`` finite, ``0 < sigma <= GAUSS_SIGMA_MAX`` frames. ``savgol``: ``window``
    an odd whole number >= 3 (the filter is centred on each frame), ``0 <= polyorder < window``: a
    polynomial of order >= window - 1 passes through every sample, so the output would equal the
    input while the attrs said savgol.
    """
    from .checks import GAUSS_SIGMA_MAX, check_number
    from .errors import InputError

    if method not in METHODS:
        raise InputError(None, "--method", f"{method!r}: one of {', '.join(METHODS)}")
    if method == "gaussian":
        check_number(sigma, "--sigma", lo=0, lo_open=True, hi=GAUSS_SIGMA_MAX)
    if method == "savgol":
        for name, v in (("--window", window), ("--polyorder", polyorder)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(None, name, f"expected a whole number, got {v!r}")
        if window < 3 or window % 2 == 0:
            raise InputError(None, "--window", f"{window}: a Savitzky-Golay window is an odd number of frames >= 3 "
                                               f"(centred on each frame); use {max(3, window + 1 - window % 2)}")
        if not 0 <= polyorder < window - 1:
            raise InputError(None, "--polyorder", f"{polyorder}: must be 0 to {window - 2} with --window {window}: a "
                                                  f"polynomial of order {window - 1} or more passes through all "
                                                  f"{window} frames and would return the input unchanged")


def effective_window(window: int, length: int) -> int:
    """The Savitzky-Golay window used on a clip of ``length`` frames: ``window`` clamped to the
    largest odd number that fits the clip."""
    return min(int(window) | 1, length if length % 2 else length - 1)


def smooth_clip(x: np.ndarray, method: str, sigma: float = 2.0, window: int = 9, polyorder: int = 2) -> np.ndarray:
    """Smooth ``x (T, ...)`` along axis 0.

    ``gaussian``: ``sigma`` in frames, edges by reflection of the nearest frame;
    ``savgol``: odd ``window`` frames (clamped to the clip length, :func:`effective_window`),
    polynomial order ``polyorder``; a clamped window that a polynomial of that order would fit
    exactly is a ``ValueError`` (the output would be the input), not a silent copy.
    """
    x = np.asarray(x)
    if method == "identity" or len(x) < 3:
        return x.copy()
    if method == "gaussian":
        return gaussian_filter1d(x.astype(np.float64), sigma=sigma, axis=0, mode="nearest").astype(x.dtype)
    if method == "savgol":
        w = effective_window(window, len(x))
        if w - 1 <= polyorder:
            raise ValueError(f"savgol: a clip of {len(x)} frames leaves a window of {w} frames, which polyorder "
                             f"{polyorder} fits exactly (no smoothing)")
        return savgol_filter(x.astype(np.float64), w, polyorder, axis=0, mode="interp").astype(x.dtype)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def smooth_clip_in_frame(x: np.ndarray, method: str, rotation: np.ndarray | None = None,
                         translation: np.ndarray | None = None, **kw) -> np.ndarray:
    """:func:`smooth_clip` of world points ``x (T, P, 3)``, in the object's frame when its pose
    ``rotation (T,3,3)``, ``translation (T,3)`` (world = local @ R + t) is given, else as is."""
    if rotation is None:
        return smooth_clip(x, method, **kw)
    R, t = np.asarray(rotation, np.float64), np.asarray(translation, np.float64)
    local = to_local(np.asarray(x, np.float64), R, t)
    return pose_points(smooth_clip(local, method, **kw), R, t).astype(np.asarray(x).dtype)
