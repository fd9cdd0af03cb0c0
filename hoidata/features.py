"""The hand-centric representation: per hand vertex, the offset to the nearest object point.

``c_i = o_hat - h_i`` where ``o_hat`` is the posed object point nearest to hand vertex
``h_i`` (the paper's Eq. 1). The index (:class:`~hoidata.nearest.ObjectIndex`: a KD-tree
and a Delaunay walk) is built once per object in its local frame; hand vertices of all
frames are mapped into that frame and queried in one call, so there is no per-frame
tree and no per-frame Python loop.
"""

from __future__ import annotations

import numpy as np

from .cache import BoundedCache
from .geometry import to_local
from .nearest import ObjectIndex, query_nearest, spatial_order  # noqa: F401  (re-exported)


def object_tree(points: np.ndarray) -> ObjectIndex:
    """The exact nearest-point index of an object's local points ``(P, 3)``: a KD-tree, and
    for large batches of frames the Delaunay walk (:mod:`hoidata.nearest`)."""
    return ObjectIndex(points)


def object_trees(points):
    """``tree_of(o)``: the :func:`object_tree` of ``points[o]`` (e.g. a store's ``objects/points``),
    built the first time entry ``o`` is asked for and kept (one per entry of ``points``)."""
    trees = BoundedCache(max(1, np.shape(points)[0]))

    def tree_of(o: int) -> ObjectIndex:
        return trees.get(o, lambda: object_tree(points[o]))

    return tree_of


def closest_point_features(hand_verts: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                           tree: ObjectIndex, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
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
    return tree.nearest_offsets(np.asarray(hand_verts), rotation, translation, workers=workers)


def nearest_point_distance(points_world: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                           tree: ObjectIndex, workers: int = 1) -> np.ndarray:
    """Distance from each of ``(N, K, 3)`` world points to the nearest object point: ``(N, K)`` metres."""
    local = to_local(np.asarray(points_world, dtype=np.float64), np.asarray(rotation, np.float64),
                     np.asarray(translation, np.float64))
    d, _ = tree.nearest_frames(local, workers=workers)
    return d


#: The paper's alternative anchors (Tab. 3) and the store array each one fills.
ANCHORS = {
    "closest-vertex": "features/closest_offset",
    "object-center": "features/object_center_offset",
    "bbox-corners": "features/bbox_corners_offset",
}


def anchor_points(points: np.ndarray, anchor: str) -> np.ndarray:
    """Fixed anchors of an object in its local frame: ``(1, 3)`` centre or ``(8, 3)`` box corners.

    The centre is the mean of the surface samples (area-weighted, so the surface centroid);
    the corners are those of the samples' axis-aligned bounding box in the local frame.
    """
    p = np.asarray(points, dtype=np.float64)
    if anchor == "object-center":
        return p.mean(axis=0, keepdims=True)
    if anchor == "bbox-corners":
        lo, hi = p.min(axis=0), p.max(axis=0)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        return corners
    raise ValueError(f"anchor must be object-center or bbox-corners, got {anchor!r}")


def fixed_anchor_offsets(hand_verts: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                         anchors_local: np.ndarray) -> np.ndarray:
    """Offsets from each hand vertex to each posed anchor.

    ``hand_verts (N, V, 3)``, pose ``(N,3,3)``/``(N,3)``, ``anchors_local (A, 3)`` ->
    ``(N, V, 3*A)`` float32, metres (anchor-major: columns ``3a:3a+3`` are anchor a).
    """
    posed = np.einsum("ai,nij->naj", anchors_local, rotation) + np.asarray(translation)[:, None, :]
    off = posed[:, None, :, :] - np.asarray(hand_verts, np.float64)[:, :, None, :]  # (N, V, A, 3)
    return off.reshape(off.shape[0], off.shape[1], -1).astype(np.float32)
