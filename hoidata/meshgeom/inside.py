"""Exact inside tests of closed meshes: signed crossings along vertical lines with integer
predicates (:func:`column_events` for lattice columns, :func:`points_inside` for arbitrary
points) and the generalised winding number (:func:`winding_number`, the reference).

Coordinates are metres; lattice columns are in voxel units (lattice point ``(i,j,k)`` at
``(i,j,k)``). The method is described in :mod:`hoidata.meshgeom`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..cache import BoundedCache, array_digest
from .topology import check_finite

__all__ = ["winding_number", "column_events", "XYBins", "build_bins", "inside_binned", "points_inside"]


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


# --------------------------------------------------------------------------- vertical lines

_FIX = 1 << 16        # fixed-point steps per voxel for the exact xy predicates
_MAX_EXTENT = 1 << 13  # voxels: keeps every product of the predicates inside int64


def column_events(P: np.ndarray, faces: np.ndarray, vert_origin: np.ndarray,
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
class XYBins:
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


def build_bins(verts: np.ndarray, faces: np.ndarray, cell: float | None = None) -> XYBins:
    """The triangles of ``verts (V,3)``, ``faces (F,3)`` binned by xy cells of ``cell`` metres
    (default a third of the median edge, at most ~2048^2 cells), for :func:`inside_binned`."""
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
    return XYBins(lo, cell, X, v[:, 2].copy(), f, (nx, ny), off, tri_sorted, zlo, zhi)


def inside_binned(bins: XYBins, pts: np.ndarray, pair_budget: int = 2_000_000) -> np.ndarray:
    """Exact inside test (nonzero winding along +z) of ``pts (M,3)`` against the closed mesh
    binned in ``bins`` (:func:`build_bins`): ``(M,) bool``, ``pair_budget`` (point, triangle)
    pairs at a time."""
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


_BINS_CACHE = BoundedCache(16)


def points_inside(points: np.ndarray, verts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Which of ``points (..., 3)`` lie inside the closed mesh ``verts (V,3)``, ``faces (F,3)``:
    ``(...) bool``, nonzero winding rule (any orientation; union for self-overlaps).

    Counts signed crossings of the vertical line through each point below it, with exact
    integer predicates (xy quantised to 2^-16 of a bin, a third of the median edge) and a symbolic
    perturbation, against the triangles binned by xy (cached per mesh). Cost ~ points x the
    triangles per bin. Points exactly on the surface follow the tie rule of
    :func:`hoidata.meshgeom.voxels.object_voxel_centres`.
    """
    p = np.asarray(points, dtype=np.float64)
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    check_finite("points", p)
    bins = _BINS_CACHE.get(array_digest(v, f, extra=("bins",)), lambda: build_bins(v, f))
    return inside_binned(bins, p.reshape(-1, 3)).reshape(p.shape[:-1])
