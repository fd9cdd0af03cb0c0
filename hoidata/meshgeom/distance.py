"""Exact closest points and signed distance to a closed triangle mesh (metres).

**Positive outside, negative inside** (``trimesh.proximity.signed_distance`` uses the opposite
sign). A mesh's :class:`MeshIndex` (KD-tree on triangle centroids, face, edge and vertex
pseudo-normals) is built once and kept per process (:func:`mesh_index`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..cache import BoundedCache, array_digest
from .topology import check_finite, directed_edges

__all__ = ["MeshIndex", "mesh_index", "signed_distance_local", "signed_distance_to_mesh"]

_MESH_CACHE = BoundedCache(16)


@dataclass
class MeshIndex:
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


def _build_index(verts: np.ndarray, faces: np.ndarray) -> MeshIndex:
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if len(f) == 0:
        raise ValueError("mesh has no faces")
    tri = v[f]
    cen = tri.mean(axis=1)
    r_max = float(np.linalg.norm(tri - cen[:, None], axis=2).max())
    fn = _unit(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    # edge pseudo-normals: sum of the normals of the two faces sharing the edge
    u, w = directed_edges(f)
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
    return MeshIndex(v, f, tri, cKDTree(cen), r_max, fn, en, vn, v.min(axis=0), v.max(axis=0))


def mesh_index(verts: np.ndarray, faces: np.ndarray) -> MeshIndex:
    """The :class:`MeshIndex` of ``verts (V,3)``, ``faces (F,3)``, kept per process for the last
    16 meshes asked for."""
    v = np.asarray(verts, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return _MESH_CACHE.get(array_digest(v, f, extra=("index",)), lambda: _build_index(v, f))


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


def _sd_candidates(idx: MeshIndex, p: np.ndarray, k: int):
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


def signed_distance_local(idx: MeshIndex, pts: np.ndarray, k0: int = 8,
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
    check_finite("points", p)
    idx = mesh_index(obj_verts, obj_faces)
    return signed_distance_local(idx, p.reshape(-1, 3)).reshape(p.shape[:-1])
