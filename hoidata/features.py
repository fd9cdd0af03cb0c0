"""The hand-centric representation: per hand vertex, the offset to the nearest object point.

``c_i = o_hat - h_i`` where ``o_hat`` is the posed object point nearest to hand vertex
``h_i`` (the paper's Eq. 1). The KD-tree is built once per object in its local frame;
hand vertices of all frames are mapped into that frame and queried in one call, so
there is no per-frame tree and no per-frame Python loop.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .geometry import to_local


def object_tree(points: np.ndarray) -> cKDTree:
    """KD-tree over an object's local points ``(P, 3)``."""
    return cKDTree(np.asarray(points, dtype=np.float64))


def closest_point_features(hand_verts: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                           tree: cKDTree, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Closest-object-point features of N frames of one object.

    Parameters
    ----------
    hand_verts : (N, V, 3) world-frame hand vertices, metres.
    rotation, translation : (N, 3, 3), (N, 3): the object's pose (world = local @ R + t).
    tree : :func:`object_tree` of the object's local points (P, 3).

    Returns
    -------
    offset : (N, V, 3) float32, metres, world frame: nearest posed point minus hand vertex.
    index : (N, V) int32 into the object's points.
    """
    hv = np.asarray(hand_verts, dtype=np.float64)
    n, v, _ = hv.shape
    R = np.asarray(rotation, dtype=np.float64)
    local = to_local(hv, R, np.asarray(translation, dtype=np.float64))
    _, idx = tree.query(local.reshape(-1, 3), k=1, workers=workers)
    idx = idx.reshape(n, v)
    offset_local = tree.data[idx] - local
    # a displacement maps with R alone: (p @ R + t) - (l @ R + t) = (p - l) @ R
    offset = np.einsum("nvi,nij->nvj", offset_local, R)
    return offset.astype(np.float32), idx.astype(np.int32)


def nearest_point_distance(points_world: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                           tree: cKDTree, workers: int = 1) -> np.ndarray:
    """Distance from each of ``(N, K, 3)`` world points to the nearest object point: ``(N, K)`` metres."""
    local = to_local(np.asarray(points_world, dtype=np.float64), np.asarray(rotation, np.float64),
                     np.asarray(translation, np.float64))
    d, _ = tree.query(local.reshape(-1, 3), k=1, workers=workers)
    return d.reshape(local.shape[:2])
