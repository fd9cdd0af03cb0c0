"""Run a trained refiner over whole clips: overlapping windows, blended.

Windows of T frames every ``stride`` frames cover each clip; the last window is moved
to end exactly at the clip's end, so every frame is covered. A clip shorter than T is
refined with the longest window the model takes (``HSTNet.window_for``: a whole number
of its short-term bins), e.g. a 47-frame clip with 45-frame windows by a T = 120 model. Overlapping predictions
are averaged with a weight that peaks at the window's centre (a window's edge frames
see only one side of their context); the weights are normalised per frame, so a
constant prediction blends to exactly that constant.
"""

from __future__ import annotations

import numpy as np
import torch


def longest_window(length: int, window: int, bin_size: int) -> int | None:
    """The longest window of at most ``length`` frames for a model of ``window`` frames whose
    windows are whole bins of ``bin_size`` frames; None when ``length`` is under one bin."""
    w = min(int(length), int(window))
    w -= w % int(bin_size)
    return w or None


def clip_window_starts(length: int, window: int, stride: int) -> np.ndarray:
    """Window starts covering ``[0, length)``: every ``stride``, plus one ending at the clip end."""
    if length < window:
        raise ValueError(f"clip of {length} frames is shorter than the window ({window})")
    starts = list(range(0, length - window + 1, stride))
    if starts[-1] != length - window:
        starts.append(length - window)
    return np.asarray(starts, np.int64)


def blend_weights(window: int) -> np.ndarray:
    """(T,) positive weights, largest at the centre (a raised triangle)."""
    x = (np.arange(window) + 0.5) / window
    return 1.0 - np.abs(2 * x - 1) + 1e-3


def blend(preds: np.ndarray, starts: np.ndarray, length: int) -> np.ndarray:
    """Blend window predictions ``(W, T, ...)`` starting at ``starts`` into ``(length, ...)``."""
    w = blend_weights(preds.shape[1])
    out = np.zeros((length,) + preds.shape[2:], np.float64)
    tot = np.zeros(length, np.float64)
    for p, s in zip(preds, starts):  # one vectorised add per window
        out[s:s + len(w)] += p * w.reshape((-1,) + (1,) * (preds.ndim - 2))
        tot[s:s + len(w)] += w
    return (out / tot.reshape((-1,) + (1,) * (preds.ndim - 2))).astype(preds.dtype)


@torch.no_grad()
def refine_clip(model, verts_in: np.ndarray, feat_in: np.ndarray, centres: np.ndarray, window: int,
                stride: int, batch_size: int = 16, device: str | torch.device = "cpu",
                rotation: np.ndarray | None = None, translation: np.ndarray | None = None) -> np.ndarray:
    """Coarse refined vertices ``(L, 778, 3)`` for one clip (``L < window``: see the module doc).

    ``verts_in (L,778,3)`` and ``feat_in (L,778,F)`` metres are the view's inputs,
    ``centres (L,3)`` the object's posed centroid per frame (each window is centred on
    the mean over its frames, as in training); ``rotation (L,3,3)``, ``translation (L,3)``
    the object's pose per frame, for models that work in the object's frame.
    """
    from .model import run_model

    L = len(verts_in)
    if L < window:  # a clip shorter than the training window: the longest window the model takes, if any
        shorter = getattr(getattr(model, "module", model), "window_for", lambda n: None)(L)
        if shorter is None:
            raise ValueError(f"clip of {L} frames is shorter than the window ({window})")
        window = shorter
    starts = clip_window_starts(L, window, stride)
    preds = []
    for i in range(0, len(starts), batch_size):
        ss = starts[i:i + batch_size]
        idx = ss[:, None] + np.arange(window)[None]
        v = torch.as_tensor(verts_in[idx], device=device)
        f = torch.as_tensor(feat_in[idx], device=device)
        c = torch.as_tensor(centres[idx].mean(axis=1), device=device, dtype=v.dtype)
        R = None if rotation is None else torch.as_tensor(rotation[idx], device=device, dtype=v.dtype)
        t = None if translation is None else torch.as_tensor(translation[idx], device=device, dtype=v.dtype)
        preds.append(run_model(model, v, f, c, R, t).float().cpu().numpy())
    return blend(np.concatenate(preds), starts, L)
