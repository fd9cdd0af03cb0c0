"""Build a view's hand and features from per-frame parameters (used by perturb, refine, import).

Frames of a block may come from several sequences (templates) and objects; the work
is grouped by sequence for MANO and by object entry for the KD-tree queries, never
looped per frame.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .features import closest_point_features
from .geometry import mirror_points
from .mano import ManoLayer


def hands_from_params(layers: dict[str, ManoLayer], global_orient: np.ndarray, hand_pose: np.ndarray,
                      transl: np.ndarray, is_left: np.ndarray, sequence: np.ndarray,
                      templates: np.ndarray, betas: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """MANO forward for N frames of mixed sequences and hands, mirrored like the clean view.

    Parameters
    ----------
    layers : ``{"right": ManoLayer, "left": ManoLayer}`` (only the sides present are needed).
    global_orient, hand_pose, transl : (N,3), (N,D), (N,3) source-convention parameters.
    is_left : (N,) bool; left frames use the left layer and are mirrored x -> -x.
    sequence : (N,) int row into ``templates`` / ``betas``.
    templates : (S, 778, 3) v_template per sequence row, metres; ``betas`` (S, 10) or None.

    Returns verts (N,778,3) and joints (N,21,3), float32, metres, right-hand convention.
    """
    n = len(sequence)
    verts = np.empty((n, 778, 3), np.float32)
    joints = np.empty((n, 21, 3), np.float32)
    is_left = np.asarray(is_left, bool)
    sequence = np.asarray(sequence)
    groups = np.unique(np.stack([sequence, is_left.astype(sequence.dtype)], axis=1), axis=0) if n else []
    for row, left in groups:
        sel = np.flatnonzero((sequence == row) & (is_left == bool(left)))
        layer = layers["left" if left else "right"]
        b = None if betas is None else betas[row]
        v, j = layer(global_orient[sel], hand_pose[sel], transl[sel], betas=b, v_template=templates[row])
        if left:
            v, j = mirror_points(v), mirror_points(j)
        verts[sel], joints[sel] = v, j
    return verts, joints


def features_for_frames(verts: np.ndarray, objects: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                        tree_of: Callable[[int], object]) -> tuple[np.ndarray, np.ndarray]:
    """Closest-point features for frames of several objects: one KD-tree query per object entry.

    ``tree_of(o)`` returns the (cached) KD-tree of ``objects/points[o]``.
    """
    n = len(objects)
    offset = np.empty((n, verts.shape[1], 3), np.float32)
    index = np.empty((n, verts.shape[1]), np.int32)
    for o in np.unique(objects):
        sel = np.flatnonzero(objects == o)
        offset[sel], index[sel] = closest_point_features(verts[sel], rotation[sel], translation[sel], tree_of(int(o)))
    return offset, index
