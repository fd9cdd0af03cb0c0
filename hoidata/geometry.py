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
    return np.einsum("npj,nij->npi", world - translation[:, None, :], rotation)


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
