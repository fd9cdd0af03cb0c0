"""The compiled loops of :mod:`hoidata.nearest`'s Delaunay walk (numba, cached on disk).

A module of their own so that numba is imported only when a walk runs, and so that
:func:`walk` and :func:`walk_offsets` share :func:`descend` as a module global (numba caches
a kernel that calls a global compiled function; one captured from a closure would be
recompiled in every process).
"""

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, inline="always")
def descend(points, indptr, neighbours, c, qx, qy, qz):  # pragma: no cover - compiled
    # from vertex c, step to the neighbour nearest the query while one is nearer:
    # (the vertex, its squared distance) where none is
    dx = points[c, 0] - qx
    dy = points[c, 1] - qy
    dz = points[c, 2] - qz
    dc = dx * dx + dy * dy + dz * dz
    while True:
        best, bd = c, dc
        for j in range(indptr[c], indptr[c + 1]):
            w = neighbours[j]
            dx = points[w, 0] - qx
            dy = points[w, 1] - qy
            dz = points[w, 2] - qz
            d = dx * dx + dy * dy + dz * dz
            if d < bd or (d == bd and w < best):  # ties: the lower index, as argmin
                best, bd = w, d
        if best == c:
            return c, dc
        c, dc = best, bd


@njit(cache=True, nogil=True)
def walk(points, indptr, neighbours, queries, start):  # pragma: no cover - compiled
    n_frames, n_verts = queries.shape[0], queries.shape[1]
    index = np.empty((n_frames, n_verts), np.int64)
    dist2 = np.empty((n_frames, n_verts), np.float64)
    current = start.copy()
    for f in range(n_frames):
        for v in range(n_verts):
            qx, qy, qz = queries[f, v, 0], queries[f, v, 1], queries[f, v, 2]
            c, dc = descend(points, indptr, neighbours, current[v], qx, qy, qz)
            index[f, v] = c
            dist2[f, v] = dc
            current[v] = c
    return index, dist2


@njit(cache=True, nogil=True)
def walk_offsets(points, indptr, neighbours, world, rotation, translation, start):  # pragma: no cover
    # walk() on the world points taken into the object's frame, and the nearest point's
    # offset taken back to the world, in one pass: the arithmetic, in its order, of
    # geometry.to_local, then walk(), then geometry.rotate_rows (no FMA: numba keeps
    # IEEE order without fastmath), so the results are those of the three, bit for bit
    n_frames, n_verts = world.shape[0], world.shape[1]
    offset = np.empty((n_frames, n_verts, 3), np.float32)
    index = np.empty((n_frames, n_verts), np.int32)
    current = start.copy()
    for f in range(n_frames):
        r00, r01, r02 = rotation[f, 0, 0], rotation[f, 0, 1], rotation[f, 0, 2]
        r10, r11, r12 = rotation[f, 1, 0], rotation[f, 1, 1], rotation[f, 1, 2]
        r20, r21, r22 = rotation[f, 2, 0], rotation[f, 2, 1], rotation[f, 2, 2]
        tx, ty, tz = translation[f, 0], translation[f, 1], translation[f, 2]
        for v in range(n_verts):
            d0 = np.float64(world[f, v, 0]) - tx
            d1 = np.float64(world[f, v, 1]) - ty
            d2 = np.float64(world[f, v, 2]) - tz
            qx = (d0 * r00 + d2 * r02) + d1 * r01  # to_local: x, z, then y
            qy = (d0 * r10 + d2 * r12) + d1 * r11
            qz = (d0 * r20 + d2 * r22) + d1 * r21
            c, _ = descend(points, indptr, neighbours, current[v], qx, qy, qz)
            current[v] = c
            index[f, v] = c
            ox = points[c, 0] - qx
            oy = points[c, 1] - qy
            oz = points[c, 2] - qz
            offset[f, v, 0] = np.float32((ox * r00 + oy * r10) + oz * r20)  # rotate_rows: x, y, z
            offset[f, v, 1] = np.float32((ox * r01 + oy * r11) + oz * r21)
            offset[f, v, 2] = np.float32((ox * r02 + oy * r12) + oz * r22)
    return offset, index
