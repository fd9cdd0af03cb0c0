"""Evaluation metrics of the protocol (docs/results.md), pure numpy/scipy.

Units: inputs are metres; MPJPE/MPVPE/penetration are returned in mm, acceleration error in
mm/frame^2, intersection volume in cm^3, contact IoU in %.

Conventions
-----------
* Rigid poses follow the store (row vectors): ``world = local @ R + t`` with ``R (N,3,3)``,
  ``t (N,3)``; world points map into an object's local frame as ``(world - t) @ R.T``
  (:func:`hoidata.geometry.to_local`). Functions that take ``R, t`` map the *hand* into the
  object's frame so that the object's structures (voxels, KD-tree, normals) are built once per
  object and cached (keyed by a hash of the arrays).
* Signed distance (:func:`hoidata.meshgeom.distance.signed_distance_to_mesh`) is **positive
  outside, negative inside** (the opposite of ``trimesh.proximity.signed_distance``).
* Meshes are triangle meshes ``verts (V,3)``, ``faces (F,3)``; the volume metrics need closed
  meshes (every directed edge matched by its reverse). Seal MANO's wrist first
  (:func:`hoidata.meshgeom.topology.seal_wrist`).

The mesh geometry these metrics stand on (exact inside tests, voxelisation, signed distance)
is :mod:`hoidata.meshgeom`.
"""

from __future__ import annotations

import numpy as np

from .geometry import to_local
from .meshgeom.distance import mesh_index, signed_distance_local
from .meshgeom.inside import points_inside
from .meshgeom.topology import check_finite, faces_closed
from .meshgeom.voxels import centres_inside, grid_of_centres, object_grid, voxels_inside

__all__ = [
    "mpjpe",
    "mpvpe",
    "per_frame_mpjpe",
    "per_frame_mpvpe",
    "mpjpe_root_aligned",
    "mpvpe_root_aligned",
    "intersection_volume",
    "intersection_volumes",
    "contact_masks",
    "per_frame_contact_iou",
    "contact_iou",
    "penetration_depth",
    "acceleration_error",
]

_M_TO_MM = 1000.0
_M3_TO_CM3 = 1e6


# --------------------------------------------------------------------------- joint/vertex errors


def _per_frame_error(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"expected two (N, J, 3) arrays of the same shape, got {p.shape} and {g.shape}")
    return np.linalg.norm(p - g, axis=-1).mean(axis=-1) * _M_TO_MM


def per_frame_mpjpe(pred_joints: np.ndarray, gt_joints: np.ndarray) -> np.ndarray:
    """Per-frame mean joint error: ``(N, J, 3)`` metres (J = 21) -> ``(N,)`` mm, unaligned."""
    return _per_frame_error(pred_joints, gt_joints)


def per_frame_mpvpe(pred_verts: np.ndarray, gt_verts: np.ndarray) -> np.ndarray:
    """Per-frame mean vertex error: ``(N, V, 3)`` metres (V = 778) -> ``(N,)`` mm, unaligned."""
    return _per_frame_error(pred_verts, gt_verts)


def mpjpe(pred_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    """Mean per-joint position error in mm: Euclidean distance per joint of ``(N, 21, 3)`` metre
    arrays, mean over joints, then over frames; unaligned (world frame)."""
    return float(per_frame_mpjpe(pred_joints, gt_joints).mean())


def mpvpe(pred_verts: np.ndarray, gt_verts: np.ndarray) -> float:
    """Mean per-vertex position error in mm over ``(N, 778, 3)`` metre arrays; as :func:`mpjpe`."""
    return float(per_frame_mpvpe(pred_verts, gt_verts).mean())


def mpjpe_root_aligned(pred_joints: np.ndarray, gt_joints: np.ndarray) -> float:
    """MPJPE (mm) after subtracting joint 0 (the wrist) of each hand from its joints; ``(N,21,3)`` m."""
    p = np.asarray(pred_joints, dtype=np.float64)
    g = np.asarray(gt_joints, dtype=np.float64)
    return mpjpe(p - p[:, :1], g - g[:, :1])


def mpvpe_root_aligned(pred_verts: np.ndarray, gt_verts: np.ndarray,
                       pred_root: np.ndarray, gt_root: np.ndarray) -> float:
    """MPVPE (mm) after subtracting each hand's root joint: verts ``(N, 778, 3)``, roots ``(N, 3)``
    metres (joint 0 of the same hand)."""
    p = np.asarray(pred_verts, dtype=np.float64) - np.asarray(pred_root, dtype=np.float64)[:, None, :]
    g = np.asarray(gt_verts, dtype=np.float64) - np.asarray(gt_root, dtype=np.float64)[:, None, :]
    return mpvpe(p, g)


def acceleration_error(pred_joints: np.ndarray, gt_joints: np.ndarray,
                       clip_starts: np.ndarray, clip_lengths: np.ndarray) -> float:
    """Acceleration error in mm/frame^2.

    ``a[f] = x[f+1] - 2 x[f] + x[f-1]`` for the frames ``f`` strictly inside a clip (clip ``c``
    covers frames ``start[c] .. start[c] + length[c] - 1``; second differences never straddle a
    clip boundary, clips shorter than 3 frames contribute nothing). Error = mean over those
    frames and the joints of ``|| a_pred - a_gt ||``. Inputs ``(N, J, 3)`` metres,
    ``clip_starts``/``clip_lengths`` ``(C,)`` ints. NaN when no frame qualifies.
    """
    p = np.asarray(pred_joints, dtype=np.float64)
    g = np.asarray(gt_joints, dtype=np.float64)
    if p.shape != g.shape or p.ndim != 3:
        raise ValueError(f"expected two (N, J, 3) arrays of the same shape, got {p.shape} and {g.shape}")
    starts = np.asarray(clip_starts, dtype=np.int64).ravel()
    lengths = np.asarray(clip_lengths, dtype=np.int64).ravel()
    if starts.shape != lengths.shape:
        raise ValueError("clip_starts and clip_lengths differ in length")
    if np.any(starts < 0) or np.any(starts + lengths > len(p)):
        raise ValueError("a clip extends past the frames given")
    inner = np.maximum(lengths - 2, 0)  # frames with both neighbours in the clip
    total = int(inner.sum())
    if total == 0:
        return float("nan")
    offs = np.arange(total) - np.repeat(np.cumsum(inner) - inner, inner)
    centre = np.repeat(starts + 1, inner) + offs
    d = p - g  # acceleration is linear: a_pred - a_gt = second difference of (pred - gt)
    acc = d[centre + 1] - 2.0 * d[centre] + d[centre - 1]
    return float(np.linalg.norm(acc, axis=-1).mean() * _M_TO_MM)


# --------------------------------------------------------------------------- intersection volume


def _check_closed_hand(hand_faces: np.ndarray) -> None:
    if not faces_closed(hand_faces):
        raise ValueError("the hand mesh is not closed (unmatched edges): seal MANO's wrist first "
                         "(hoidata.meshgeom.topology.seal_wrist)")


def intersection_volume(hand_verts: np.ndarray, hand_faces: np.ndarray, obj_verts: np.ndarray,
                        obj_faces: np.ndarray, pitch: float = 0.002, voxels: str = "solid") -> float:
    """Hand-object intersection volume of one frame, cm^3.

    The object ``obj_verts (Vo,3)`` metres, ``obj_faces (Fo,3)`` is voxelised at ``pitch``
    metres on the lattice of the frame it is given in (cached;
    :func:`hoidata.meshgeom.voxels.object_voxel_centres`): ``voxels="solid"``, the voxels inside
    it, or ``"surface"``, the voxels its surface passes through as ``trimesh``'s ``voxelized``
    makes them (the definition most papers' IV uses, docs/formats.md). The voxel centres inside the closed hand mesh
    ``hand_verts (V,3)`` (same frame), ``hand_faces (F,3)`` are counted; volume = count *
    pitch^3, in cm^3.
    """
    _check_closed_hand(hand_faces)
    hv = np.asarray(hand_verts, dtype=np.float64)[None]
    check_finite("hand_verts", hv)
    check_finite("obj_verts", np.asarray(obj_verts))
    grid = object_grid(obj_verts, obj_faces, pitch, voxels)
    return float(voxels_inside(grid, hv, hand_faces)[0] * pitch ** 3 * _M3_TO_CM3)


def intersection_volumes(hand_verts: np.ndarray, hand_faces: np.ndarray, centres,
                         pitch: float = 0.002, method: str = "auto", chunk: int = 32) -> np.ndarray:
    """Intersection volumes of N frames with one object's cached voxel centres, cm^3 ``(N,)``.

    Parameters
    ----------
    hand_verts : ``(N, V, 3)`` closed hand meshes, metres (world frame when ``centres`` is posed).
    hand_faces : ``(F, 3)``.
    centres : one of
        * ``(centres_local (K,3), R (N,3,3), t (N,3))``: the object's voxel centres in its local
          frame (:func:`hoidata.meshgeom.voxels.object_voxel_centres`, solid or surface) and its pose,
          ``world = local @ R + t``. The hands are mapped into the object's frame,
          ``(v - t) @ R.T``, instead of posing the centres.
        * ``(K, 3)``: centres in the hands' frame, the same for every frame.
        * ``(N, K, 3)``: world centres per frame (arbitrary points; winding-number path).
    pitch : voxel edge (metres) the centres were made with; volume = count * pitch^3.
    method : ``"grid"``: exact column counting against the object's lattice (needs lattice
        centres ``pitch * integers``; O(hand triangles) per frame); ``"points"``: the exact
        per-point test of :func:`hoidata.meshgeom.inside.points_inside` on the centres in each
        hand's bounding box (any centres); ``"winding"``: generalised winding number of those
        centres (reference; O(candidates x F) per frame); ``"auto"``: grid when the centres
        allow it, else points.
        All three agree except for centres lying exactly on the hand's surface.
    """
    hv = np.asarray(hand_verts, dtype=np.float64)
    if hv.ndim != 3 or hv.shape[-1] != 3:
        raise ValueError(f"hand_verts must be (N, V, 3), got {hv.shape}")
    check_finite("hand_verts", hv)
    _check_closed_hand(hand_faces)
    n = len(hv)
    if isinstance(centres, tuple):
        c_local, R, t = centres
        c_local = np.asarray(c_local, dtype=np.float64)
        R = np.asarray(R, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        hl = to_local(hv, R, t)
        per_frame = None
    else:
        c = np.asarray(centres, dtype=np.float64)
        if c.ndim == 2:
            c_local, hl, per_frame = c, hv, None
        elif c.ndim == 3 and len(c) == n:
            c_local, hl, per_frame = None, hv, c
        else:
            raise ValueError(f"centres must be (K,3), (N,K,3) or a (centres, R, t) tuple, got {c.shape}")
    if method not in ("auto", "grid", "points", "winding"):
        raise ValueError(f"unknown method {method!r}")
    grid = None
    if c_local is not None and method in ("auto", "grid"):
        grid = grid_of_centres(c_local, pitch)
        if grid is None and method == "grid":
            raise ValueError("centres are not lattice points pitch * integers; use method='points'")
    if per_frame is not None and method == "grid":
        raise ValueError("method='grid' needs local centres (K,3) or a (centres, R, t) tuple")
    if grid is not None:
        counts = voxels_inside(grid, hl, hand_faces, chunk=chunk)
    else:
        frames = per_frame if per_frame is not None else (c_local for _ in range(n))
        counts = centres_inside(hl, hand_faces, frames, "winding" if method == "winding" else "points")
    return counts * pitch ** 3 * _M3_TO_CM3


# --------------------------------------------------------------------------- contact and penetration


def _to_object_frame(verts: np.ndarray, R, t) -> np.ndarray:
    v = np.asarray(verts, dtype=np.float64)
    check_finite("hand vertices", v)
    if (R is None) != (t is None):
        raise ValueError("give both R and t, or neither")
    if R is None:
        return v
    return to_local(v, np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64))


def contact_masks(hand_verts: np.ndarray, obj_verts: np.ndarray, obj_faces: np.ndarray,
                  threshold: float = 0.002, R=None, t=None) -> np.ndarray:
    """Contact vertices ``(N, V) bool``: ``|signed distance| <= threshold`` (metres) to the
    object surface. ``hand_verts (N, V, 3)`` metres in the object's frame, or in the world with
    the object's pose ``R (N,3,3)``, ``t (N,3)`` (``world = local @ R + t``)."""
    hv = _to_object_frame(hand_verts, R, t)
    idx = mesh_index(obj_verts, obj_faces)
    pts = hv.reshape(-1, 3)
    # distance to the surface >= nearest centroid distance - r_max: most vertices leave here
    # (bounding box first: KD-tree queries of far points are slow unless bounded)
    near = np.flatnonzero(np.all((pts >= idx.lo - threshold) & (pts <= idx.hi + threshold), axis=1))
    if near.size:
        d1, _ = idx.tree.query(pts[near], k=1, distance_upper_bound=threshold + idx.r_max * (1 + 1e-9))
        near = near[d1 - idx.r_max <= threshold]
    mask = np.zeros(len(pts), dtype=bool)
    if near.size:
        sd = signed_distance_local(idx, pts[near])
        mask[near] = np.abs(sd) <= threshold
    return mask.reshape(hv.shape[:-1])


def per_frame_contact_iou(pred_mask: np.ndarray, gt_mask: np.ndarray) -> np.ndarray:
    """IoU in % of ``(N, V)`` bool contact sets per frame; NaN where both sets are empty."""
    p = np.asarray(pred_mask, dtype=bool)
    g = np.asarray(gt_mask, dtype=bool)
    inter = (p & g).sum(axis=-1)
    union = (p | g).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, 100.0 * inter / np.maximum(union, 1), np.nan)


def contact_iou(pred_verts: np.ndarray, gt_verts: np.ndarray, obj_verts: np.ndarray,
                obj_faces: np.ndarray, threshold: float = 0.002, R=None, t=None) -> tuple[float, int, int]:
    """Contact IoU (C-IoU) of predicted vs ground-truth hands.

    Contact = hand vertices whose signed distance to the object surface lies in
    ``[-threshold, +threshold]`` metres. ``pred_verts``, ``gt_verts`` ``(N, V, 3)`` metres, in the
    object's frame, or in the world with the object's pose ``R (N,3,3)``, ``t (N,3)`` (row
    vectors, ``world = local @ R + t``; the hands are mapped to ``(v - t) @ R.T`` so the object's
    KD-tree and normals are built once). Per frame IoU = |P & G| / |P | G| * 100; frames where
    both sets are empty are skipped.

    Returns ``(ciou_pct, n_frames_used, n_skipped)``: mean IoU (%) over the used frames (NaN if
    none), the number of frames averaged, the number skipped.
    """
    p = contact_masks(pred_verts, obj_verts, obj_faces, threshold, R, t)
    g = contact_masks(gt_verts, obj_verts, obj_faces, threshold, R, t)
    iou = per_frame_contact_iou(p, g)
    used = np.isfinite(iou)
    n_used = int(used.sum())
    return (float(iou[used].mean()) if n_used else float("nan")), n_used, int(len(iou) - n_used)


def penetration_depth(hand_verts: np.ndarray, obj_verts: np.ndarray, obj_faces: np.ndarray,
                      R=None, t=None) -> np.ndarray:
    """Per-frame penetration depth ``(N,)`` mm: the largest distance to the object surface of a
    hand vertex inside the (closed) object, 0 when no vertex is inside. ``hand_verts (N, V, 3)``
    metres in the object's frame, or world with the object's pose ``R (N,3,3)``, ``t (N,3)``."""
    hv = _to_object_frame(hand_verts, R, t)
    idx = mesh_index(obj_verts, obj_faces)
    pts = hv.reshape(-1, 3)
    cand = np.flatnonzero(np.all((pts >= idx.lo) & (pts <= idx.hi), axis=1))
    if cand.size:  # exact inside test first: distances only for the vertices inside
        cand = cand[points_inside(pts[cand], obj_verts, obj_faces)]
    depth = np.zeros(len(pts))
    if cand.size:
        sd = signed_distance_local(idx, pts[cand])
        depth[cand] = np.maximum(-sd, 0.0)
    return depth.reshape(hv.shape[:-1]).max(axis=-1, initial=0.0) * _M_TO_MM
