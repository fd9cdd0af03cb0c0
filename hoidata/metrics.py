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
* Signed distance (:func:`signed_distance_to_mesh`) is **positive outside, negative inside**
  (the opposite of ``trimesh.proximity.signed_distance``).
* Meshes are triangle meshes ``verts (V,3)``, ``faces (F,3)``; the volume metrics need closed
  meshes (every directed edge matched by its reverse). Seal MANO's wrist first
  (:func:`seal_wrist`).

Inside tests
------------
Voxel centres lie on the lattice ``pitch * (i, j, k)`` (integers) of the object's local frame,
so results do not depend on the mesh's bounding box. Which lattice points a closed mesh contains
is decided by counting signed crossings of the mesh along each lattice column (a ray along +z)
with *exact* integer predicates (vertex xy quantised to 2^-16 voxel, i.e. ~30 nm at 2 mm) and a
symbolic perturbation for ties, so a column through an edge or vertex is never counted twice or
missed; the nonzero winding rule decides inside. The same routine voxelises the object once and,
per frame, runs the hand mesh's columns against the object's voxels (a prefix sum along z turns
each inside interval of the hand into a voxel count), so IV costs O(hand triangles) per frame.
:func:`points_inside` applies the same exact predicate to arbitrary points (triangles binned by
xy); it is the path for off-lattice centres and the inside test of the penetration depth.
:func:`winding_number` (generalised winding number, O(points x triangles)) is the independent
reference; the three agree except for points lying exactly on a surface.
"""

from __future__ import annotations

import hashlib
import warnings
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .geometry import to_local
from .mano import WRIST_RING_IDS

__all__ = [
    "mpjpe",
    "mpvpe",
    "per_frame_mpjpe",
    "per_frame_mpvpe",
    "mpjpe_root_aligned",
    "mpvpe_root_aligned",
    "seal_wrist",
    "winding_number",
    "points_inside",
    "object_voxel_centres",
    "intersection_volume",
    "intersection_volumes",
    "signed_distance_to_mesh",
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


# --------------------------------------------------------------------------- mesh topology


def _directed_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All directed edges of ``faces (F,3)``: ``(3F,)`` tails and heads, local edge order
    (v0->v1, v1->v2, v2->v0) face by face."""
    f = np.asarray(faces, dtype=np.int64)
    return f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)


def _unmatched_directed_edges(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges ``(u, v)`` whose count exceeds that of ``(v, u)`` (with multiplicity);
    empty for a closed mesh."""
    u, v = _directed_edges(faces)
    n = int(max(u.max(initial=-1), v.max(initial=-1))) + 1
    fwd = u * n + v
    keys, counts = np.unique(fwd, return_counts=True)
    rev = (keys % n) * n + keys // n
    pos = np.searchsorted(keys, rev)
    pos_c = np.minimum(pos, len(keys) - 1)
    rev_counts = np.where((pos < len(keys)) & (keys[pos_c] == rev), counts[pos_c], 0)
    excess = counts - rev_counts
    sel = excess > 0
    keys = np.repeat(keys[sel], excess[sel])
    return keys // n, keys % n


def _is_closed(faces: np.ndarray) -> bool:
    return _unmatched_directed_edges(faces)[0].size == 0


def seal_wrist(verts: np.ndarray, faces: np.ndarray, ring=WRIST_RING_IDS) -> tuple[np.ndarray, np.ndarray]:
    """Close MANO's open wrist with a fan around one new centre vertex.

    Parameters
    ----------
    verts : ``(V, 3)`` or ``(N, V, 3)`` vertices (V = 778 for MANO).
    faces : ``(F, 3)`` faces (F = 1538 for MANO), any consistent winding (right or mirrored left).
    ring : the vertex ids of the hole (any order; default MANO's 16 wrist ids).

    Returns
    -------
    verts2 : ``(V+1, 3)`` / ``(N, V+1, 3)``: the centre (mean of the ring, per frame) appended
        at index ``V``.
    faces2 : ``(F + len(ring), 3)``: for every boundary edge ``a -> b`` of ``faces`` between ring
        vertices, the face ``(b, a, centre)``, which holds the reversed edge and so is wound like
        its neighbour. The ring order and orientation come from the boundary edges, not from the
        order of ``ring``; the new faces follow the loop starting at ``ring[0]``.
    """
    v = np.asarray(verts)
    f = np.asarray(faces)
    ring_ids = np.asarray(ring, dtype=np.int64).ravel()
    k = ring_ids.size
    if k < 3 or np.unique(ring_ids).size != k:
        raise ValueError("ring must hold at least 3 distinct vertex ids")
    if v.shape[-1] != 3 or v.ndim not in (2, 3):
        raise ValueError(f"verts must be (V,3) or (N,V,3), got {v.shape}")
    n_v = v.shape[-2]
    tails, heads = _unmatched_directed_edges(f)
    in_ring = np.isin(tails, ring_ids) & np.isin(heads, ring_ids)
    tails, heads = tails[in_ring], heads[in_ring]
    if tails.size != k or np.unique(tails).size != k or not np.array_equal(np.sort(tails), np.sort(ring_ids)):
        raise ValueError(f"the ring vertices do not bound one hole of {k} boundary edges "
                         f"(found {tails.size} boundary edges among them)")
    nxt = dict(zip(tails.tolist(), heads.tolist()))
    loop = [int(ring_ids[0])]
    for _ in range(k - 1):
        loop.append(nxt[loop[-1]])
    if nxt[loop[-1]] != loop[0] or len(set(loop)) != k:
        raise ValueError("the boundary edges of the ring vertices do not form a single loop")
    a = np.array(loop, dtype=np.int64)
    b = np.roll(a, -1)  # boundary edge a -> b exists in faces
    fan = np.stack([b, a, np.full(k, n_v, dtype=np.int64)], axis=1).astype(f.dtype, copy=False)
    centre = v[..., ring_ids, :].mean(axis=-2, keepdims=True)
    return np.concatenate([v, centre.astype(v.dtype, copy=False)], axis=-2), np.concatenate([f, fan], axis=0)


# --------------------------------------------------------------------------- caching


def _digest(*arrays: np.ndarray, extra: tuple = ()) -> bytes:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str((a.dtype.str, a.shape)).encode())
        h.update(a.view(np.uint8).reshape(-1).data)
    h.update(repr(extra).encode())
    return h.digest()


class _LRU:
    def __init__(self, size: int):
        self.size = size
        self.data: OrderedDict = OrderedDict()

    def get(self, key, build):
        if key in self.data:
            self.data.move_to_end(key)
            return self.data[key]
        value = build()
        self.data[key] = value
        while len(self.data) > self.size:
            self.data.popitem(last=False)
        return value


_GRID_CACHE = _LRU(16)
_MESH_CACHE = _LRU(16)
_CLOSED_CACHE = _LRU(64)


def _faces_closed(faces: np.ndarray) -> bool:
    f = np.asarray(faces, dtype=np.int64)
    return _CLOSED_CACHE.get(_digest(f), lambda: _is_closed(f))


# --------------------------------------------------------------------------- winding number


def winding_number(points: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                   chunk_elems: int = 2_000_000) -> np.ndarray:
    """Generalised winding number of ``points (M, 3)`` w.r.t. the mesh ``verts (V,3)``, ``faces (F,3)``.

    Sum of the signed solid angles of the triangles (Van Oosterom & Strackee) over 4 pi:
    ``(M,)``, 1 inside / 0 outside an outward-wound closed mesh (-1 inside if inward-wound), ~0.5
    on the surface; for open meshes a smooth inside-ness. Vectorised over points x triangles in
    chunks of ``chunk_elems`` pairs (cost O(M F)).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(verts, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]  # (F,3,3)
    out = np.zeros(len(p))
    if len(p) == 0 or len(tri) == 0:
        return out
    step = max(1, chunk_elems // len(tri))
    for s in range(0, len(p), step):
        q = p[s:s + step, None, :]
        a, b, c = tri[None, :, 0] - q, tri[None, :, 1] - q, tri[None, :, 2] - q
        la, lb, lc = (np.sqrt(np.einsum("mfi,mfi->mf", x, x)) for x in (a, b, c))
        det = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("mfi,mfi->mf", a, b) * lc
               + np.einsum("mfi,mfi->mf", b, c) * la + np.einsum("mfi,mfi->mf", c, a) * lb)
        out[s:s + step] = np.arctan2(det, den).sum(axis=1) / (2.0 * np.pi)
    return out


# --------------------------------------------------------------------------- lattice columns

_FIX = 1 << 16        # fixed-point steps per voxel for the exact xy predicates
_MAX_EXTENT = 1 << 13  # voxels: keeps every product of the predicates inside int64


def _column_events(P: np.ndarray, faces: np.ndarray, vert_origin: np.ndarray,
                   col_ok=None):
    """Signed crossings of lattice columns with triangles.

    ``P (M,3)`` vertex coordinates in voxel units (lattice point ``(i,j,k)`` at ``(i,j,k)``),
    ``faces (F,3)`` into ``P`` (several frames may be stacked, each with its own vertices),
    ``vert_origin (M,2)`` an integer xy origin per vertex (the same for all vertices of one
    frame) that keeps the fixed-point numbers small. ``col_ok(ci, cj, face)`` may drop
    (triangle, column) pairs early.

    Returns ``face (E,)``, ``ci, cj (E,)`` absolute column indices, ``z (E,)`` crossing height in
    voxel units, ``w (E,)`` +1 where the column enters (face normal z < 0), -1 where it leaves.
    A column is the line ``(i + e, j + e^2, z)`` for an infinitesimal ``e > 0`` (symbolic
    perturbation), so with exact integer edge functions every column crosses a closed mesh a
    balanced number of times, also through edges and vertices.
    """
    faces = np.asarray(faces, dtype=np.int64)
    rel = P[:, :2] - vert_origin
    if rel.size and (rel.min() < -1 or rel.max() > _MAX_EXTENT):
        raise ValueError(f"mesh spans more than {_MAX_EXTENT} voxels; use a coarser pitch")
    X = np.rint(rel * _FIX).astype(np.int64)  # (M,2) exact per vertex
    fx, fy = X[faces, 0], X[faces, 1]  # (F,3)
    imin = -((-fx.min(axis=1)) // _FIX)
    imax = fx.max(axis=1) // _FIX
    jmin = -((-fy.min(axis=1)) // _FIX)
    jmax = fy.max(axis=1) // _FIX
    ni = np.maximum(imax - imin + 1, 0)
    nj = np.maximum(jmax - jmin + 1, 0)
    cnt = ni * nj
    total = int(cnt.sum())
    empty = (np.zeros(0, np.int64),) * 3 + (np.zeros(0), np.zeros(0, np.int64))
    if total == 0:
        return empty
    face = np.repeat(np.arange(len(faces)), cnt)
    off = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    nj_p = nj[face]
    ri = imin[face] + off // nj_p  # columns relative to the face's origin
    rj = jmin[face] + off % nj_p
    org = vert_origin[faces[face, 0]].astype(np.int64)
    ci, cj = ri + org[:, 0], rj + org[:, 1]
    if col_ok is not None:
        keep = col_ok(ci, cj, face)
        face, ri, rj, ci, cj = face[keep], ri[keep], rj[keep], ci[keep], cj[keep]
    if face.size == 0:
        return empty
    hit, z, w = _crossings(X, P[:, 2], faces, face, ri * _FIX, rj * _FIX)
    return face[hit], ci[hit], cj[hit], z, w


def _crossings(X: np.ndarray, zv: np.ndarray, faces: np.ndarray, face: np.ndarray,
               px: np.ndarray, py: np.ndarray):
    """Exact ray-triangle predicate for (triangle, vertical line) pairs.

    ``X (M,2) int64`` fixed-point vertex xy, ``zv (M,)`` vertex heights, ``faces (F,3)``;
    pair ``p`` tests triangle ``face[p]`` against the vertical line at fixed-point
    ``(px[p] + e, py[p] + e^2)`` (symbolic perturbation). Edge functions are evaluated in int64
    in a canonical direction (lower vertex id first), so an edge shared by two triangles gets
    bit-identical values in both and a line through it is counted exactly once.
    Returns ``hit (P,) bool``, and for the hits the crossing height ``z`` and weight ``w``
    (+1 where the triangle faces down, i.e. an upward line enters an outward-wound mesh).
    """
    signs, efun = [], []
    for e in range(3):
        u, v = faces[face, e], faces[face, (e + 1) % 3]
        swap = u > v  # canonical order lo -> hi
        lo, hi = np.where(swap, v, u), np.where(swap, u, v)
        lx, ly = X[lo, 0], X[lo, 1]
        dx, dy = X[hi, 0] - lx, X[hi, 1] - ly
        E = dx * (py - ly) - dy * (px - lx)  # exact: |values| < 2^62
        tie = np.where(dy != 0, -dy, dx)     # d/de of E at (px + e, py + e^2)
        s = np.sign(np.where(E != 0, E, tie))
        flip = np.where(swap, -1, 1)
        signs.append(s * flip)
        efun.append((E * flip).astype(np.float64))
    s0, s1, s2 = signs
    hit = (s0 != 0) & (s0 == s1) & (s1 == s2)
    e0, e1, e2 = efun[0][hit], efun[1][hit], efun[2][hit]
    zf = zv[faces[face[hit]]]  # (H,3)
    z = (e1 * zf[:, 0] + e2 * zf[:, 1] + e0 * zf[:, 2]) / (e0 + e1 + e2)
    return hit, z, -s0[hit].astype(np.int64)


@dataclass
class _XYBins:
    """Triangles binned by the xy cells their bounding boxes overlap (for point-in-mesh)."""

    lo: np.ndarray       # (2,) xy origin, metres
    cell: float          # cell edge, metres
    X: np.ndarray        # (V,2) int64 fixed-point vertex xy, _FIX steps per cell
    zv: np.ndarray       # (V,) vertex z
    faces: np.ndarray    # (F,3)
    shape: tuple         # (nx, ny) cells
    off: np.ndarray      # (nx*ny+1,) CSR offsets into tri
    tri: np.ndarray      # triangle ids, cell by cell (cell id = i * ny + j)
    zlo: np.ndarray      # (nx*ny,) lowest / highest vertex z of the cell's triangles: a point
    zhi: np.ndarray      # outside [zlo, zhi] has winding 0 (nothing below, or all below)


def _build_bins(verts: np.ndarray, faces: np.ndarray, cell: float | None = None) -> _XYBins:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    lo = v[:, :2].min(axis=0)
    ext = float((v[:, :2].max(axis=0) - lo).max())
    if cell is None:  # a third of the median edge: ~5 triangles per bin
        tri = v[f]
        cell = float(np.median(np.linalg.norm(tri[:, 1] - tri[:, 0], axis=1))) / 3
    cell = max(cell, ext / 2048, 1e-12)  # at most ~2048^2 bins
    X = np.rint((v[:, :2] - lo) / cell * _FIX).astype(np.int64)
    fx, fy = X[f, 0], X[f, 1]
    imin, imax = fx.min(axis=1) // _FIX, fx.max(axis=1) // _FIX
    jmin, jmax = fy.min(axis=1) // _FIX, fy.max(axis=1) // _FIX
    nx, ny = int(imax.max()) + 1, int(jmax.max()) + 1
    ni, nj = imax - imin + 1, jmax - jmin + 1
    cnt = ni * nj
    tri_id = np.repeat(np.arange(len(f)), cnt)
    o = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    cid = (imin[tri_id] + o // nj[tri_id]) * ny + (jmin[tri_id] + o % nj[tri_id])
    order = np.argsort(cid, kind="stable")
    off = np.zeros(nx * ny + 1, dtype=np.int64)
    np.cumsum(np.bincount(cid, minlength=nx * ny), out=off[1:])
    tri_sorted = tri_id[order]
    fz = v[:, 2][f]
    zlo = np.full(nx * ny, np.inf)
    zhi = np.full(nx * ny, -np.inf)
    full = np.flatnonzero(off[1:] > off[:-1])
    if full.size:
        zlo[full] = np.minimum.reduceat(fz.min(axis=1)[tri_sorted], off[full])
        zhi[full] = np.maximum.reduceat(fz.max(axis=1)[tri_sorted], off[full])
    return _XYBins(lo, cell, X, v[:, 2].copy(), f, (nx, ny), off, tri_sorted, zlo, zhi)


def _inside_binned(bins: _XYBins, pts: np.ndarray, pair_budget: int = 2_000_000) -> np.ndarray:
    """Exact inside test (nonzero winding along +z) of ``pts (M,3)`` against a closed mesh."""
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    out = np.zeros(len(pts), dtype=bool)
    nx, ny = bins.shape
    Q = np.rint((pts[:, :2] - bins.lo) / bins.cell * _FIX)
    ok = np.all((Q >= 0) & (Q < np.array([nx, ny]) * _FIX), axis=1)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return out
    Q = Q[idx].astype(np.int64)
    cid = (Q[:, 0] // _FIX) * ny + Q[:, 1] // _FIX
    zin = (pts[idx, 2] >= bins.zlo[cid]) & (pts[idx, 2] <= bins.zhi[cid])
    idx, Q, cid = idx[zin], Q[zin], cid[zin]
    if idx.size == 0:
        return out
    cnt = bins.off[cid + 1] - bins.off[cid]
    ends = np.cumsum(cnt)
    s = 0
    while s < len(idx):
        # a chunk of points whose pairs fit the budget (at least one point)
        e = max(s + 1, int(np.searchsorted(ends, (ends[s - 1] if s else 0) + pair_budget, "right")))
        c = cnt[s:e]
        pt = np.repeat(np.arange(s, e), c)
        o = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        face = bins.tri[bins.off[cid[pt]] + o]
        hit, z, w = _crossings(bins.X, bins.zv, bins.faces, face, Q[pt, 0], Q[pt, 1])
        ph = pt[hit]
        below = z < pts[idx[ph], 2]
        wind = np.bincount(ph[below] - s, weights=w[below], minlength=e - s)
        out[idx[s:e]] = wind != 0
        s = e
    return out


_BINS_CACHE = _LRU(16)


def points_inside(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Which of ``points (..., 3)`` lie inside the closed mesh ``verts (V,3)``, ``faces (F,3)``:
    ``(...) bool``, nonzero winding rule (any orientation; union for self-overlaps).

    Counts signed crossings of the vertical line through each point below it, with exact
    integer predicates (xy quantised to 2^-16 of a bin, a third of the median edge) and a symbolic
    perturbation, against the triangles binned by xy (cached per mesh). Cost ~ points x the
    triangles per bin. Points exactly on the surface follow the tie rule of
    :func:`object_voxel_centres`.
    """
    p = np.asarray(points, dtype=np.float64)
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    _check_finite("points", p)
    bins = _BINS_CACHE.get(_digest(v, f, extra=("bins",)), lambda: _build_bins(v, f))
    return _inside_binned(bins, p.reshape(-1, 3)).reshape(p.shape[:-1])


def _column_intervals(key: np.ndarray, z: np.ndarray, w: np.ndarray, open_top: float | None = None):
    """Inside intervals of lattice columns from their crossing events.

    Events are grouped by the integer ``key`` (one column of one frame). A lattice point at
    height ``k`` has winding ``sum(w of events with z < k)``; it is inside when that is nonzero.
    Returns ``(key, ka, kb, bad_keys)``: inside lattice heights ``ka..kb`` (inclusive; empty when
    ka > kb) per interval, and the keys of columns whose events do not sum to 0 (an open mesh).
    With ``open_top`` a last interval whose winding stays nonzero extends to ``open_top`` (for
    callers that dropped the events above their region of interest); otherwise it is dropped.
    """
    if key.size == 0:
        z0 = np.zeros(0, np.int64)
        return z0, z0, z0, z0
    order = np.lexsort((z, key))
    key, z, w = key[order], z[order], w[order]
    cum = np.cumsum(w)
    first = np.ones(len(key), bool)
    first[1:] = key[1:] != key[:-1]
    starts = np.flatnonzero(first)
    base = np.repeat(cum[starts] - w[starts], np.diff(np.append(starts, len(key))))
    wind = cum - base  # winding just above each event, within its column
    last = np.ones(len(key), bool)
    last[:-1] = key[1:] != key[:-1]
    bad_keys = key[last & (wind != 0)]
    z_next = np.empty_like(z)
    z_next[:-1] = z[1:]
    if open_top is not None:
        z_next[last] = open_top
        sel = wind != 0
    else:
        sel = (wind != 0) & ~last
    ka = np.floor(z[sel]).astype(np.int64) + 1
    kb = np.floor(z_next[sel]).astype(np.int64)
    return key[sel], ka, kb, bad_keys


@dataclass
class _VoxelGrid:
    """Solid voxelisation of one object at one pitch (local frame)."""

    pitch: float
    ijk: np.ndarray       # (K,3) int64 lattice indices of the voxel centres inside
    centres: np.ndarray   # (K,3) float64 = ijk * pitch, read-only
    lo: np.ndarray        # (3,) int64 smallest index of the box holding all centres
    shape: tuple          # (nx, ny, nz) of that box
    prefix: np.ndarray    # (nx, ny, nz+1) int32: voxels below height k in each column
    colmask: np.ndarray   # (nx, ny) bool: column holds at least one voxel


def _grid_from_ijk(ijk: np.ndarray, pitch: float) -> _VoxelGrid:
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    centres = ijk * float(pitch)
    centres.setflags(write=False)
    if len(ijk) == 0:
        lo, shape = np.zeros(3, np.int64), (0, 0, 0)
        return _VoxelGrid(pitch, ijk, centres, lo, shape, np.zeros((0, 0, 1), np.int32),
                          np.zeros((0, 0), bool))
    lo = ijk.min(axis=0)
    rel = ijk - lo
    shape = tuple(int(s) for s in rel.max(axis=0) + 1)
    occ = np.zeros(shape, dtype=bool)
    occ[rel[:, 0], rel[:, 1], rel[:, 2]] = True
    prefix = np.zeros(shape[:2] + (shape[2] + 1,), dtype=np.int32)
    np.cumsum(occ, axis=2, out=prefix[:, :, 1:])
    return _VoxelGrid(float(pitch), ijk, centres, lo, shape, prefix, occ.any(axis=2))


def _expand(ka: np.ndarray, kb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer ranges ``ka[i]..kb[i]`` (inclusive) -> (range index, value) per element."""
    n = np.maximum(kb - ka + 1, 0)
    rep = np.repeat(np.arange(len(ka)), n)
    return rep, ka[rep] + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))


def _voxelise(verts: np.ndarray, faces: np.ndarray, pitch: float) -> _VoxelGrid:
    V = np.asarray(verts, dtype=np.float64) / pitch
    f = np.asarray(faces, dtype=np.int64)
    none = _grid_from_ijk(np.zeros((0, 3), np.int64), pitch)
    if len(f) == 0:
        return none
    origin = np.floor(V[:, :2].min(axis=0)).astype(np.int64)
    face, ci, cj, z, w = _column_events(V, f, np.broadcast_to(origin, (len(V), 2)))
    if face.size == 0:
        return none
    ni = int(ci.max() - origin[0] + 1)
    key = (cj - origin[1]) * ni + (ci - origin[0])
    kkey, ka, kb, bad = _column_intervals(key, z, w)
    if bad.size:
        keep = ~np.isin(kkey, bad)
        kkey, ka, kb = kkey[keep], ka[keep], kb[keep]
    rep, kz = _expand(ka, kb)
    kk = kkey[rep]
    ijk = np.stack([kk % ni + origin[0], kk // ni + origin[1], kz], axis=1)
    closed = _faces_closed(f)
    if bad.size:
        # Unbalanced columns (holes): decide their lattice points by the winding number.
        # (the whole column inside the mesh's z range: the missing crossing may be anywhere)
        zlo = np.full(len(bad), int(np.ceil(V[:, 2].min())))
        zhi = np.full(len(bad), int(np.floor(V[:, 2].max())))
        rep2, kz2 = _expand(zlo, zhi)
        kk2 = bad[rep2]
        cand = np.stack([kk2 % ni + origin[0], kk2 // ni + origin[1], kz2], axis=1)
        wn = winding_number(cand * pitch, verts, f)
        ijk = np.concatenate([ijk, cand[np.abs(wn) >= 0.5]], axis=0)
    if not closed:
        warnings.warn("object mesh is not closed: its voxels may be wrong near holes (columns "
                      "through a hole were decided by the generalised winding number)",
                      RuntimeWarning, stacklevel=3)
    ijk = np.unique(ijk, axis=0)  # sorted by i, j, k
    return _grid_from_ijk(ijk, pitch)


def _object_grid(obj_verts: np.ndarray, obj_faces: np.ndarray, pitch: float) -> _VoxelGrid:
    v = np.asarray(obj_verts, dtype=np.float64)
    f = np.asarray(obj_faces, dtype=np.int64)
    return _GRID_CACHE.get(_digest(v, f, extra=("voxels", float(pitch))),
                           lambda: _voxelise(v, f, float(pitch)))


def object_voxel_centres(obj_verts: np.ndarray, obj_faces: np.ndarray, pitch: float = 0.002) -> np.ndarray:
    """Solid voxelisation of an object: the lattice points ``pitch * (i, j, k)`` (integers
    ``i, j, k``, in the object's own frame) inside the closed mesh ``obj_verts (V,3)`` metres,
    ``obj_faces (F,3)``. Returns ``(K, 3)`` float64 metres (read-only, sorted by ``i, j, k``),
    cached per (mesh, pitch). Points exactly on the surface follow a fixed tie rule (a point is
    inside iff it is inside after an infinitesimal shift by ``(+e, +e^2, -e^3)``), so a box whose
    faces lie on lattice planes holds exactly ``volume / pitch^3`` points.
    """
    return _object_grid(obj_verts, obj_faces, pitch).centres


def _hand_counts(grid: _VoxelGrid, hand_local: np.ndarray, hand_faces: np.ndarray,
                 chunk: int = 64) -> np.ndarray:
    """Number of the grid's voxel centres inside each closed hand mesh ``(N, V, 3)`` (object
    frame, metres)."""
    n, nv, _ = hand_local.shape
    out = np.zeros(n, dtype=np.int64)
    if grid.ijk.size == 0 or n == 0:
        return out
    f = np.asarray(hand_faces, dtype=np.int64)
    lo, (nx, ny, nz) = grid.lo, grid.shape
    top = float(lo[2] + nz)  # heights above the object's last voxel do not matter
    for s in range(0, n, chunk):
        P = hand_local[s:s + chunk] / grid.pitch  # (B,V,3) voxel units
        b = len(P)
        origin = np.floor(P[:, :, :2].min(axis=1)).astype(np.int64)  # (B,2)
        # cull whole triangles: above the object, or outside its column box
        fz_min = P[:, :, 2][:, f].min(axis=2)  # (B,F)
        Pxy = P[:, :, :2][:, f]  # (B,F,3,2)
        keep = ((fz_min <= top)
                & (Pxy[..., 0].max(axis=2) >= lo[0]) & (Pxy[..., 0].min(axis=2) <= lo[0] + nx - 1)
                & (Pxy[..., 1].max(axis=2) >= lo[1]) & (Pxy[..., 1].min(axis=2) <= lo[1] + ny - 1))
        fr, fi = np.nonzero(keep)
        if fr.size == 0:
            continue
        faces_b = f[fi] + (fr * nv)[:, None]
        Pf = P.reshape(-1, 3)
        vorg = np.repeat(origin, nv, axis=0)

        def col_ok(ci, cj, face, lo=lo, nx=nx, ny=ny):
            ri, rj = ci - lo[0], cj - lo[1]
            inb = (ri >= 0) & (ri < nx) & (rj >= 0) & (rj < ny)
            ok = np.zeros(len(ci), bool)
            ok[inb] = grid.colmask[ri[inb], rj[inb]]
            return ok

        face, ci, cj, z, w = _column_events(Pf, faces_b, vorg, col_ok)
        if face.size == 0:
            continue
        frame = fr[face]
        key = (frame * nx + (ci - lo[0])) * ny + (cj - lo[1])
        kkey, ka, kb, _ = _column_intervals(key, z, w, open_top=top + 1.0)
        cj_r = kkey % ny
        ci_r = (kkey // ny) % nx
        fr_k = kkey // (nx * ny)
        a = np.clip(ka - lo[2], 0, nz)
        bb = np.clip(kb - lo[2] + 1, 0, nz)
        cnt = np.where(bb > a, grid.prefix[ci_r, cj_r, bb] - grid.prefix[ci_r, cj_r, a], 0)
        out[s:s + b] += np.bincount(fr_k, weights=cnt, minlength=b).astype(np.int64)
    return out


def _check_finite(name: str, a: np.ndarray) -> None:
    if not np.isfinite(a).all():
        raise ValueError(f"{name} holds non-finite values (NaN/inf frames must be dropped first)")


def _check_closed_hand(hand_faces: np.ndarray) -> None:
    if not _faces_closed(hand_faces):
        raise ValueError("the hand mesh is not closed (unmatched edges): seal MANO's wrist first "
                         "(hoidata.metrics.seal_wrist)")


def intersection_volume(hand_verts: np.ndarray, hand_faces: np.ndarray, obj_verts: np.ndarray,
                        obj_faces: np.ndarray, pitch: float = 0.002) -> float:
    """Hand-object intersection volume of one frame, cm^3.

    The object ``obj_verts (Vo,3)`` metres, ``obj_faces (Fo,3)`` is voxelised solid at ``pitch``
    metres (:func:`object_voxel_centres`, cached; lattice of the frame the object is given in);
    the voxel centres inside the closed hand mesh ``hand_verts (V,3)`` (same frame),
    ``hand_faces (F,3)`` are counted; volume = count * pitch^3, in cm^3.
    """
    _check_closed_hand(hand_faces)
    hv = np.asarray(hand_verts, dtype=np.float64)[None]
    _check_finite("hand_verts", hv)
    _check_finite("obj_verts", np.asarray(obj_verts))
    grid = _object_grid(obj_verts, obj_faces, pitch)
    return float(_hand_counts(grid, hv, hand_faces)[0] * pitch ** 3 * _M3_TO_CM3)


def _grid_of_centres(centres: np.ndarray, pitch: float) -> _VoxelGrid | None:
    c = np.asarray(centres, dtype=np.float64)

    def build():
        ijk = np.rint(c / pitch)
        if c.size and np.abs(ijk * pitch - c).max() > 1e-3 * pitch:  # float32 copies pass
            return None
        return _grid_from_ijk(ijk.astype(np.int64), pitch)

    return _GRID_CACHE.get(_digest(c, extra=("centres", float(pitch))), build)


def _counts_per_frame(hand_verts: np.ndarray, hand_faces: np.ndarray, centres_per_frame,
                      method: str) -> np.ndarray:
    """Centres inside each hand, one mesh at a time (the centres in each hand's box only)."""
    out = np.zeros(len(hand_verts), dtype=np.int64)
    f = np.asarray(hand_faces, dtype=np.int64)
    for i, (hv, c) in enumerate(zip(hand_verts, centres_per_frame)):
        lo, hi = hv.min(axis=0), hv.max(axis=0)
        cand = c[np.all((c >= lo) & (c <= hi), axis=1)]
        if len(cand) == 0:
            continue
        if method == "winding":
            out[i] = int((np.abs(winding_number(cand, hv, f)) >= 0.5).sum())
        else:
            out[i] = int(_inside_binned(_build_bins(hv, f), cand).sum())
    return out


def intersection_volumes(hand_verts: np.ndarray, hand_faces: np.ndarray, centres,
                         pitch: float = 0.002, method: str = "auto", chunk: int = 32) -> np.ndarray:
    """Intersection volumes of N frames with one object's cached voxel centres, cm^3 ``(N,)``.

    Parameters
    ----------
    hand_verts : ``(N, V, 3)`` closed hand meshes, metres (world frame when ``centres`` is posed).
    hand_faces : ``(F, 3)``.
    centres : one of
        * ``(centres_local (K,3), R (N,3,3), t (N,3))``: the object's voxel centres in its local
          frame (:func:`object_voxel_centres`) and its pose, ``world = local @ R + t``. The hands
          are mapped into the object's frame, ``(v - t) @ R.T``, instead of posing the centres.
        * ``(K, 3)``: centres in the hands' frame, the same for every frame.
        * ``(N, K, 3)``: world centres per frame (arbitrary points; winding-number path).
    pitch : voxel edge (metres) the centres were made with; volume = count * pitch^3.
    method : ``"grid"``: exact column counting against the object's lattice (needs lattice
        centres ``pitch * integers``; O(hand triangles) per frame); ``"points"``: the exact
        per-point test of :func:`points_inside` on the centres in each hand's bounding box (any
        centres); ``"winding"``: generalised winding number of those centres (reference;
        O(candidates x F) per frame); ``"auto"``: grid when the centres allow it, else points.
        All three agree except for centres lying exactly on the hand's surface.
    """
    hv = np.asarray(hand_verts, dtype=np.float64)
    if hv.ndim != 3 or hv.shape[-1] != 3:
        raise ValueError(f"hand_verts must be (N, V, 3), got {hv.shape}")
    _check_finite("hand_verts", hv)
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
        grid = _grid_of_centres(c_local, pitch)
        if grid is None and method == "grid":
            raise ValueError("centres are not lattice points pitch * integers; use method='points'")
    if per_frame is not None and method == "grid":
        raise ValueError("method='grid' needs local centres (K,3) or a (centres, R, t) tuple")
    if grid is not None:
        counts = _hand_counts(grid, hl, hand_faces, chunk=chunk)
    else:
        frames = per_frame if per_frame is not None else (c_local for _ in range(n))
        counts = _counts_per_frame(hl, hand_faces, frames, "winding" if method == "winding" else "points")
    return counts * pitch ** 3 * _M3_TO_CM3


# --------------------------------------------------------------------------- signed distance


@dataclass
class _MeshIndex:
    """Per-mesh structures for exact closest-point queries (built once, cached)."""

    verts: np.ndarray
    faces: np.ndarray
    tri: np.ndarray         # (F,3,3)
    tree: cKDTree           # on triangle centroids
    r_max: float            # max centroid-to-vertex distance
    face_n: np.ndarray      # (F,3) unit normals
    edge_n: np.ndarray      # (F,3,3) edge pseudo-normals for local edges ab, bc, ca
    vert_n: np.ndarray      # (V,3) angle-weighted vertex pseudo-normals
    lo: np.ndarray
    hi: np.ndarray


def _unit(x: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(x, axis=-1, keepdims=True)
    return np.divide(x, n, out=np.zeros_like(x), where=n > 0)


def _build_index(verts: np.ndarray, faces: np.ndarray) -> _MeshIndex:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise ValueError("mesh has no faces")
    tri = v[f]
    cen = tri.mean(axis=1)
    r_max = float(np.linalg.norm(tri - cen[:, None], axis=2).max())
    fn = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    # edge pseudo-normals: sum of the normals of the two faces sharing the edge
    u, w = _directed_edges(f)
    n_v = len(v)
    key = u * n_v + w
    order = np.argsort(key)
    rev = w * n_v + u
    pos = np.searchsorted(key[order], rev)
    pos_c = np.minimum(pos, len(key) - 1)
    found = key[order][pos_c] == rev
    other = np.where(found, order[pos_c] // 3, np.arange(len(key)) // 3)  # boundary: own face
    own = np.arange(len(key)) // 3
    en = (fn[own] + fn[other]).reshape(-1, 3, 3)
    # vertex pseudo-normals: angle-weighted
    vn = np.zeros((n_v, 3))
    for c in range(3):
        e1 = _unit(tri[:, (c + 1) % 3] - tri[:, c])
        e2 = _unit(tri[:, (c + 2) % 3] - tri[:, c])
        ang = np.arccos(np.clip(np.einsum("fi,fi->f", e1, e2), -1.0, 1.0))
        for d in range(3):
            vn[:, d] += np.bincount(f[:, c], weights=ang * fn[:, d], minlength=n_v)
    return _MeshIndex(v, f, tri, cKDTree(cen), r_max, fn, en, vn, v.min(axis=0), v.max(axis=0))


def _mesh_index(verts: np.ndarray, faces: np.ndarray) -> _MeshIndex:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return _MESH_CACHE.get(_digest(v, f, extra=("index",)), lambda: _build_index(v, f))


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest points of ``p (...,3)`` on triangles ``a, b, c (...,3)`` (Ericson, RTCD 5.1.5).

    Returns ``q (...,3)`` and the feature ``region (...)``: 0 face interior, 1/2/3 vertex a/b/c,
    4/5/6 edge ab/bc/ca.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...i,...i->...", ab, ap)
    d2 = np.einsum("...i,...i->...", ac, ap)
    bp = p - b
    d3 = np.einsum("...i,...i->...", ab, bp)
    d4 = np.einsum("...i,...i->...", ac, bp)
    cp = p - c
    d5 = np.einsum("...i,...i->...", ab, cp)
    d6 = np.einsum("...i,...i->...", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    in_a = (d1 <= 0) & (d2 <= 0)
    in_b = (d3 >= 0) & (d4 <= d3)
    in_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    in_c = (d6 >= 0) & (d5 <= d6)
    in_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    in_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    region = np.select([in_a, in_b, in_ab, in_c, in_ac, in_bc], [1, 2, 4, 3, 6, 5], 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        den = va + vb + vc
        v_f = vb / den
        w_f = vc / den
    # parameters along ab and ac for every region (a + s ab + r ac)
    s = np.select([region == 1, region == 2, region == 3, region == 4, region == 5, region == 6],
                  [0.0, 1.0, 0.0, t_ab, 1.0 - t_bc, 0.0], v_f)
    r = np.select([region == 1, region == 2, region == 3, region == 4, region == 5, region == 6],
                  [0.0, 0.0, 1.0, 0.0, t_bc, t_ac], w_f)
    q = a + s[..., None] * ab + r[..., None] * ac
    return q, region


def _sd_candidates(idx: _MeshIndex, p: np.ndarray, k: int):
    """Best of the ``k`` triangles with the nearest centroids: signed distance, certified flag."""
    n_f = len(idx.faces)
    dc, fi = idx.tree.query(p, k=k)
    if k == 1:
        dc, fi = dc[:, None], fi[:, None]
    tri = idx.tri[fi]  # (m,k,3,3)
    q, region = _closest_on_triangles(p[:, None, :], tri[..., 0, :], tri[..., 1, :], tri[..., 2, :])
    diff = p[:, None, :] - q
    d = np.sqrt(np.einsum("mki,mki->mk", diff, diff))
    d = np.where(np.isfinite(d), d, np.inf)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(p))
    db = d[rows, best]
    certified = (k >= n_f) | (dc[:, -1] >= db + idx.r_max)
    f_best = fi[rows, best]
    reg = region[rows, best]
    vid = idx.faces[f_best, np.clip(reg - 1, 0, 2)]
    nrm = np.where((reg == 0)[:, None], idx.face_n[f_best],
                   np.where((reg >= 4)[:, None], idx.edge_n[f_best, np.clip(reg - 4, 0, 2)],
                            idx.vert_n[vid]))
    sgn = np.where(np.einsum("mi,mi->m", diff[rows, best], nrm) < 0, -1.0, 1.0)
    return sgn * db, certified


def _signed_distance_local(idx: _MeshIndex, pts: np.ndarray, k0: int = 8,
                           pair_budget: int = 131072) -> np.ndarray:
    """Exact signed distance (positive outside) of ``pts (M,3)`` to the indexed mesh."""
    out = np.empty(len(pts))
    n_f = len(idx.faces)
    todo = np.arange(len(pts))
    k = min(k0, n_f)
    while todo.size:
        step = max(1, pair_budget // k)
        left = []
        for s in range(0, todo.size, step):
            sel = todo[s:s + step]
            sd, ok = _sd_candidates(idx, pts[sel], k)
            out[sel[ok]] = sd[ok]
            left.append(sel[~ok])
        todo = np.concatenate(left)
        k = min(k * 4, n_f)
    return out


def signed_distance_to_mesh(points: np.ndarray, obj_verts: np.ndarray, obj_faces: np.ndarray) -> np.ndarray:
    """Exact signed distance of ``points (..., 3)`` metres to a closed mesh, ``(...)`` metres.

    **Positive outside, negative inside** (``trimesh.proximity.signed_distance`` uses the
    opposite sign). The closest point is exact: candidate triangles come from a KD-tree on
    triangle centroids, ``k`` nearest, with ``k`` grown until the k-th centroid is farther than
    the best exact point-triangle distance plus the largest centroid-to-vertex radius (so no
    unvisited triangle can be closer). The sign is that of ``(p - q) . n`` with the angle-weighted
    pseudo-normal ``n`` of the closest feature (face, edge or vertex; Baerentzen & Aanaes), exact
    for closed, consistently outward-wound meshes. The mesh structures are cached.
    """
    p = np.asarray(points, dtype=np.float64)
    _check_finite("points", p)
    idx = _mesh_index(obj_verts, obj_faces)
    return _signed_distance_local(idx, p.reshape(-1, 3)).reshape(p.shape[:-1])


# --------------------------------------------------------------------------- contact and penetration


def _to_object_frame(verts: np.ndarray, R, t) -> np.ndarray:
    v = np.asarray(verts, dtype=np.float64)
    _check_finite("hand vertices", v)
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
    idx = _mesh_index(obj_verts, obj_faces)
    pts = hv.reshape(-1, 3)
    # distance to the surface >= nearest centroid distance - r_max: most vertices leave here
    # (bounding box first: KD-tree queries of far points are slow unless bounded)
    near = np.flatnonzero(np.all((pts >= idx.lo - threshold) & (pts <= idx.hi + threshold), axis=1))
    if near.size:
        d1, _ = idx.tree.query(pts[near], k=1, distance_upper_bound=threshold + idx.r_max * (1 + 1e-9))
        near = near[d1 - idx.r_max <= threshold]
    mask = np.zeros(len(pts), dtype=bool)
    if near.size:
        sd = _signed_distance_local(idx, pts[near])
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
    idx = _mesh_index(obj_verts, obj_faces)
    pts = hv.reshape(-1, 3)
    cand = np.flatnonzero(np.all((pts >= idx.lo) & (pts <= idx.hi), axis=1))
    if cand.size:  # exact inside test first: distances only for the vertices inside
        cand = cand[points_inside(pts[cand], obj_verts, obj_faces)]
    depth = np.zeros(len(pts))
    if cand.size:
        sd = _signed_distance_local(idx, pts[cand])
        depth[cand] = np.maximum(-sd, 0.0)
    return depth.reshape(hv.shape[:-1]).max(axis=-1, initial=0.0) * _M_TO_MM
