"""Voxelisations of an object on the lattice ``pitch * (i, j, k)`` of its own frame (solid, or
surface as ``trimesh``'s ``voxelized`` makes it: :func:`object_voxel_centres`), and counts of
lattice centres inside hand meshes (the intersection volume's numerator).

Metres throughout; lattice indices are int64. An object's grid (:func:`object_grid`) is built
once per (mesh, pitch) and kept per process. The exact column counting is described in
:mod:`hoidata.meshgeom`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..cache import BoundedCache, array_digest
from .inside import build_bins, column_events, inside_binned, winding_number
from .topology import faces_closed

__all__ = ["VoxelGrid", "VOXELISATIONS", "object_grid", "object_voxel_centres", "grid_of_centres",
           "voxels_inside", "centres_inside"]

_GRID_CACHE = BoundedCache(16)
#: The object voxelisations an intersection volume can count (``hoi eval --iv``).
VOXELISATIONS = ("solid", "surface")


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
class VoxelGrid:
    """Solid voxelisation of one object at one pitch (local frame)."""

    pitch: float
    ijk: np.ndarray       # (K,3) int64 lattice indices of the voxel centres inside
    centres: np.ndarray   # (K,3) float64 = ijk * pitch, read-only
    lo: np.ndarray        # (3,) int64 smallest index of the box holding all centres
    shape: tuple          # (nx, ny, nz) of that box
    prefix: np.ndarray    # (nx, ny, nz+1) int32: voxels below height k in each column
    colmask: np.ndarray   # (nx, ny) bool: column holds at least one voxel


def _grid_from_ijk(ijk: np.ndarray, pitch: float) -> VoxelGrid:
    ijk = np.asarray(ijk, dtype=np.int64).reshape(-1, 3)
    centres = ijk * float(pitch)
    centres.setflags(write=False)
    if len(ijk) == 0:
        lo, shape = np.zeros(3, np.int64), (0, 0, 0)
        return VoxelGrid(pitch, ijk, centres, lo, shape, np.zeros((0, 0, 1), np.int32),
                          np.zeros((0, 0), bool))
    lo = ijk.min(axis=0)
    rel = ijk - lo
    shape = tuple(int(s) for s in rel.max(axis=0) + 1)
    occ = np.zeros(shape, dtype=bool)
    occ[rel[:, 0], rel[:, 1], rel[:, 2]] = True
    prefix = np.zeros(shape[:2] + (shape[2] + 1,), dtype=np.int32)
    np.cumsum(occ, axis=2, out=prefix[:, :, 1:])
    return VoxelGrid(float(pitch), ijk, centres, lo, shape, prefix, occ.any(axis=2))


def _expand(ka: np.ndarray, kb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integer ranges ``ka[i]..kb[i]`` (inclusive) -> (range index, value) per element."""
    n = np.maximum(kb - ka + 1, 0)
    rep = np.repeat(np.arange(len(ka)), n)
    return rep, ka[rep] + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))


def _voxelise(verts: np.ndarray, faces: np.ndarray, pitch: float) -> VoxelGrid:
    V = np.asarray(verts, dtype=np.float64) / pitch
    f = np.asarray(faces, dtype=np.int64)
    none = _grid_from_ijk(np.zeros((0, 3), np.int64), pitch)
    if len(f) == 0:
        return none
    origin = np.floor(V[:, :2].min(axis=0)).astype(np.int64)
    face, ci, cj, z, w = column_events(V, f, np.broadcast_to(origin, (len(V), 2)))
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
    closed = faces_closed(f)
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


def _surface_voxelise(verts: np.ndarray, faces: np.ndarray, pitch: float) -> VoxelGrid:
    import trimesh  # imported here: the solid voxelisation does not need it

    if len(faces) == 0:
        return _grid_from_ijk(np.zeros((0, 3), np.int64), pitch)
    # trimesh's voxelize_subdivide: the mesh's vertices, subdivided until every edge is shorter
    # than pitch / 2, rounded to the lattice pitch * integers (lattice points up to float error)
    points = trimesh.Trimesh(verts, faces, process=False).voxelized(pitch).points
    return _grid_from_ijk(np.unique(np.rint(points / pitch).astype(np.int64), axis=0), pitch)


def object_grid(obj_verts: np.ndarray, obj_faces: np.ndarray, pitch: float, voxels: str = "solid") -> VoxelGrid:
    """The voxelisation ``voxels`` (one of :data:`VOXELISATIONS`) of the mesh ``obj_verts (V,3)``
    metres, ``obj_faces (F,3)`` at ``pitch`` metres (see :func:`object_voxel_centres`), kept per
    process per (mesh, pitch, voxels)."""
    if voxels not in VOXELISATIONS:
        raise ValueError(f"voxels must be one of {', '.join(VOXELISATIONS)}, got {voxels!r}")
    v = np.asarray(obj_verts, dtype=np.float64)
    f = np.asarray(obj_faces, dtype=np.int64)
    build = _voxelise if voxels == "solid" else _surface_voxelise
    return _GRID_CACHE.get(array_digest(v, f, extra=("voxels" if voxels == "solid" else "surface-voxels",
                                                     float(pitch))),
                           lambda: build(v, f, float(pitch)))


def object_voxel_centres(obj_verts: np.ndarray, obj_faces: np.ndarray, pitch: float = 0.002,
                         voxels: str = "solid") -> np.ndarray:
    """Voxelisation of an object on the lattice ``pitch * (i, j, k)`` (integers ``i, j, k``, in the
    object's own frame): the lattice points of its voxels. ``obj_verts (V,3)`` metres,
    ``obj_faces (F,3)``; returns ``(K, 3)`` float64 metres (read-only, sorted by ``i, j, k``),
    cached per (mesh, pitch, voxels).

    ``voxels="solid"``: the lattice points inside the closed mesh. Points exactly on the
    surface follow a fixed tie rule (a point is inside iff it is inside after an infinitesimal
    shift by ``(+e, +e^2, -e^3)``), so a box whose faces lie on lattice planes holds exactly
    ``volume / pitch^3`` points.

    ``voxels="surface"``: the voxels the surface passes through, as
    ``trimesh.Trimesh.voxelized(pitch)`` makes them (trimesh >= 3: the mesh is subdivided until
    every edge is shorter than ``pitch / 2`` and its vertices are rounded to the lattice; the
    voxels are not filled). It is the voxel set of the intersection volume most hand-object
    papers report (docs/formats.md, "Intersection volume"): about ``area / pitch^2`` voxels, so
    the volume they count inside a hand is about ``pitch`` times the object surface inside it.
    """
    return object_grid(obj_verts, obj_faces, pitch, voxels).centres


def voxels_inside(grid: VoxelGrid, hand_local: np.ndarray, hand_faces: np.ndarray,
                  chunk: int = 64) -> np.ndarray:
    """Number of the grid's voxel centres inside each closed hand mesh ``hand_local (N, V, 3)``
    (object frame, metres), ``hand_faces (F,3)``: ``(N,)`` int64, ``chunk`` frames at a time."""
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

        face, ci, cj, z, w = column_events(Pf, faces_b, vorg, col_ok)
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


def grid_of_centres(centres: np.ndarray, pitch: float) -> VoxelGrid | None:
    """The grid of given voxel centres ``(K,3)`` metres, or ``None`` when they are not lattice
    points ``pitch * integers`` (within 1e-3 pitch, so float32 copies pass); kept per process."""
    c = np.asarray(centres, dtype=np.float64)

    def build():
        ijk = np.rint(c / pitch)
        if c.size and np.abs(ijk * pitch - c).max() > 1e-3 * pitch:  # float32 copies pass
            return None
        return _grid_from_ijk(ijk.astype(np.int64), pitch)

    return _GRID_CACHE.get(array_digest(c, extra=("centres", float(pitch))), build)


def centres_inside(hand_verts: np.ndarray, hand_faces: np.ndarray, centres_per_frame,
                   method: str) -> np.ndarray:
    """Number of centres inside each closed hand ``(N,)`` int64: ``hand_verts (N,V,3)``,
    ``hand_faces (F,3)``, ``centres_per_frame`` N arrays ``(K,3)`` (same frame and units), one
    mesh at a time and only the centres in each hand's box; ``method`` ``"winding"``
    (:func:`~hoidata.meshgeom.inside.winding_number` >= 0.5) or ``"points"`` (the exact test)."""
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
            out[i] = int(inside_binned(build_bins(hv, f), cand).sum())
    return out
