"""Clips (maximal runs of consecutive kept frames) and training windows inside them."""

from __future__ import annotations

import numpy as np


def clip_runs(source_frames: np.ndarray, step: int, min_length: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs of kept frames whose source frame numbers advance by exactly ``step``.

    Parameters
    ----------
    source_frames : (N,) int, increasing source frame numbers of the kept frames of one
        sequence and hand.
    step : the downsampling step (consecutive after downsampling = ``step`` apart).
    min_length : runs shorter than this (the window length) are dropped.

    Returns
    -------
    starts, lengths : (C,) int64 indices into ``source_frames`` and run lengths.
    """
    sf = np.asarray(source_frames, dtype=np.int64)
    if sf.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    breaks = np.flatnonzero(np.diff(sf) != step) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [sf.size]])
    lengths = ends - starts
    keep = lengths >= min_length
    return starts[keep].astype(np.int64), lengths[keep].astype(np.int64)


def window_starts(clip_starts: np.ndarray, clip_lengths: np.ndarray, window: int, stride: int) -> np.ndarray:
    """Start frames of every window of ``window`` frames, every ``stride``, inside each clip.

    A clip of length L holds ``1 + (L - window) // stride`` windows starting at the clip
    start; a window never crosses a clip boundary. Returns (W,) int64, sorted.
    """
    cs = np.asarray(clip_starts, dtype=np.int64)
    cl = np.asarray(clip_lengths, dtype=np.int64)
    ok = cl >= window
    cs, cl = cs[ok], cl[ok]
    if cs.size == 0:
        return np.zeros(0, np.int64)
    counts = 1 + (cl - window) // stride
    offsets = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    return np.repeat(cs, counts) + offsets * stride
