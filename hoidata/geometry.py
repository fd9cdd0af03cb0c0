"""Rigid transforms and mirroring, in the store's row-vector convention.

GRAB poses objects with row vectors: ``world = local @ R + t`` where ``R`` is the
Rodrigues matrix of ``global_orient``. Left hands are mirrored into the right-hand
convention by ``M = diag(-1, 1, 1)`` (x -> -x); a mirrored frame refers to the
mirrored object entry (points x-negated) posed with ``M R M`` and ``t M``, so
``(local M) @ (M R M) + t M = (local @ R + t) M``: one formula poses every frame.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

MIRROR = np.diag([-1.0, 1.0, 1.0])


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle ``(..., 3)`` radians -> rotation matrices ``(..., 3, 3)`` (float64)."""
    rv = np.asarray(rotvec, dtype=np.float64)
    flat = rv.reshape(-1, 3)
    mats = Rotation.from_rotvec(flat).as_matrix()
    return mats.reshape(rv.shape[:-1] + (3, 3))


def pose_points(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Row-vector pose: ``points (P,3)`` or ``(N,P,3)``, ``rotation (N,3,3)``, ``translation (N,3)``
    -> ``(N, P, 3)`` world points ``points @ R + t``."""
    pts = np.asarray(points)
    if pts.ndim == 2:
        return np.einsum("pi,nij->npj", pts, rotation) + translation[:, None, :]
    return np.einsum("npi,nij->npj", pts, rotation) + translation[:, None, :]


def to_local(world: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_points`: ``(N,P,3)`` world -> object local ``(world - t) @ R^T``."""
    d = world - translation[:, None, :]
    R = np.asarray(rotation)[:, None]
    out = np.empty(d.shape, np.result_type(d, R))
    # three multiply-adds per point instead of einsum (4x faster on (N, 778, 3)), summed x, z,
    # then y: the order einsum sums C-ordered float64 in, so the stores keep their bytes
    for i in range(3):
        np.add(d[..., 0] * R[..., i, 0] + d[..., 2] * R[..., i, 2], d[..., 1] * R[..., i, 1], out=out[..., i])
    return out


def rotate_rows(vectors: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """``(N, P, 3)`` row vectors times ``(N, 3, 3)`` rotations, per frame: ``vectors @ R``
    (a displacement posed with the object; three multiply-adds per vector, summed x, y, z)."""
    R = np.asarray(rotation)[:, None]
    out = np.empty(vectors.shape, np.result_type(vectors, R))
    for j in range(3):
        np.add(vectors[..., 0] * R[..., 0, j] + vectors[..., 1] * R[..., 1, j], vectors[..., 2] * R[..., 2, j],
               out=out[..., j])
    return out


def mirror_points(points: np.ndarray) -> np.ndarray:
    """x -> -x on the last axis (a copy)."""
    out = np.array(points, copy=True)
    out[..., 0] *= -1
    return out


def mirror_rotation(rotation: np.ndarray) -> np.ndarray:
    """``M R M`` for ``(..., 3, 3)``: the rotation that poses mirrored points (still proper)."""
    return MIRROR @ np.asarray(rotation) @ MIRROR


def mirror_faces(faces: np.ndarray) -> np.ndarray:
    """Re-wind triangles so normals stay outward after a reflection."""
    return np.asarray(faces)[:, ::-1].copy()
