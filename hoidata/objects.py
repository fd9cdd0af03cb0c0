"""Object entries of a store: surface samples, normals and meshes, plain and mirrored."""

from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np

from .geometry import mirror_faces, mirror_points


#: Largest vertex coordinate (metres) of a mesh hoi reads: no hand or hand-held object is a
#: kilometre across, and much larger values overflow float32 (the store's dtype) to inf.
MAX_MESH_COORD_M = 1000.0


def check_mesh(vertices, faces, path, field: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V,3) float64, faces (F,3) int64)`` of a mesh file, or an :class:`InputError`
    naming ``path`` and ``field``: vertices that are not finite or beyond
    :data:`MAX_MESH_COORD_M`, faces that are not triangles of its vertices, or no surface
    (every triangle degenerate: nothing to sample, no closest point)."""
    from .errors import InputError

    src = str(path)
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3 or not len(v):
        raise InputError(src, field, f"vertices: expected (V, 3), got {tuple(v.shape)}")
    if not np.all(np.isfinite(v)):
        raise InputError(src, field, "vertices hold NaN or inf")
    big = float(np.abs(v).max())
    if big > MAX_MESH_COORD_M:
        raise InputError(src, field, f"a vertex coordinate of {big:.3g} m: beyond {MAX_MESH_COORD_M:g} m, "
                                     "absurd for a hand or a hand-held object (hoidata.objects.MAX_MESH_COORD_M)")
    if f.ndim != 2 or f.shape[1] != 3 or not len(f) or f.dtype.kind not in "iu":
        raise InputError(src, field, f"faces: expected integer triangles (F, 3), got {f.dtype} {tuple(f.shape)}")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise InputError(src, field, f"faces: vertex index {int(f.max() if f.max() >= len(v) else f.min())} "
                                     f"outside the {len(v)} vertices")
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if not np.any(area2 > 0):
        raise InputError(src, field, f"zero surface area (all {len(f)} triangles are degenerate)")
    return v, f


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on a triangle mesh.

    Returns ``points (n, 3)`` and their face ``normals (n, 3)`` (unit, float64). The same
    ``seed`` gives the same samples.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    if not np.any(area2 > 0):
        raise ValueError("mesh has zero surface area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area2)
    face = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right").clip(0, len(f) - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    pts = np.einsum("nk,nkj->nj", bary, tri[face])
    normals = cross[face] / np.maximum(area2[face], 1e-30)[:, None]
    return pts, normals


def object_seed(seed: int, name: str) -> int:
    """A per-object seed that does not depend on which other objects are present."""
    return (int(seed) * 1_000_003 + zlib.crc32(name.encode())) % (2**32)


@dataclass
class ObjectTable:
    """Object entries: entry ``2k`` is object k, ``2k+1`` its mirror (for left hands)."""

    names: list[str]
    mirrored: np.ndarray          # (O,) bool
    points: np.ndarray            # (O, P, 3) float32, local frame, metres
    normals: np.ndarray           # (O, P, 3) float32
    mesh_vertices: list[np.ndarray]
    mesh_faces: list[np.ndarray]

    def entry(self, name: str, mirrored: bool) -> int:
        return 2 * self.names[::2].index(name) + int(mirrored)


def build_object_table(meshes: dict[str, tuple[np.ndarray, np.ndarray]], n_points: int, seed: int,
                       order: list[str] | None = None) -> ObjectTable:
    """Sample ``n_points`` per object (seeded per name) and add mirrored entries.

    ``meshes`` maps object name -> (vertices (V,3), faces (F,3)); entries are sorted by name,
    or follow ``order`` (every name of ``meshes`` once) when given.
    """
    names, mirrored, points, normals, mv, mf = [], [], [], [], [], []
    if order is not None and sorted(order) != sorted(meshes):
        raise ValueError("order must name every object of meshes once")
    for name in (sorted(meshes) if order is None else order):
        v, f = meshes[name]
        p, nrm = sample_surface(v, f, n_points, object_seed(seed, name))
        for is_mirror in (False, True):
            names.append(name)
            mirrored.append(is_mirror)
            points.append(mirror_points(p) if is_mirror else p)
            normals.append(mirror_points(nrm) if is_mirror else nrm)
            mv.append((mirror_points(v) if is_mirror else np.asarray(v)).astype(np.float32))
            mf.append((mirror_faces(f) if is_mirror else np.asarray(f)).astype(np.int32))
    return ObjectTable(names, np.array(mirrored, bool), np.array(points, np.float32).reshape(-1, n_points, 3),
                       np.array(normals, np.float32).reshape(-1, n_points, 3), mv, mf)
