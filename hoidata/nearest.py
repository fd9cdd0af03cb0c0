"""Exact nearest object point for many frames of hand vertices: a walk on the Delaunay graph.

Why not only a KD-tree: hand vertices are typically centimetres from the object's
surface (median 43 mm on the synthetic GRAB set), where a KD-tree query over 8,000
surface samples visits many leaves: 1.1-4 us per query with scipy's ``cKDTree``, which
made the features the largest cost of ``hoi prepare`` (docs/benchmarks.md).

What this does instead: in a Delaunay triangulation, a point that is not the nearest
to a query always has a Delaunay neighbour strictly nearer to it (the query lies outside
its Voronoi cell, and the segment towards the query leaves the cell through a face it
shares with a Delaunay neighbour). So a greedy walk from *any* start - move to the
nearest neighbour while that is nearer - ends at the exact nearest point. Hand vertices
move little from one frame to the next, so starting each vertex at its answer of the
previous frame, the walk checks one point's neighbours (~15 distances) per query:
0.05-0.17 us, 8-38x faster than the KD-tree, with the same answers (tested against
brute force on curved and flat-faced objects).

The triangulation (scipy's Qhull, exact options, no joggle) costs 0.1-1.3 s per object
of 8,000 points, so it pays off from a few hundred frames per object; below that, and
when Qhull leaves a point out of the triangulation (duplicates), :class:`ObjectIndex`
answers with its KD-tree instead. The walk itself is a compiled loop (numba) over
frames and vertices: nothing here loops per frame in Python.
"""

from __future__ import annotations

import hashlib

import numpy as np
from scipy.spatial import Delaunay, QhullError, cKDTree

from .cache import BoundedCache
from .geometry import rotate_rows, to_local


def _spread_bits(x: np.ndarray) -> np.ndarray:
    x = (x | (x << np.uint64(16))) & np.uint64(0x030000FF)
    x = (x | (x << np.uint64(8))) & np.uint64(0x0300F00F)
    x = (x | (x << np.uint64(4))) & np.uint64(0x030C30C3)
    return (x | (x << np.uint64(2))) & np.uint64(0x09249249)


def spatial_order(points: np.ndarray, cell: float = 0.005) -> np.ndarray:
    """A permutation putting ``(M, 3)`` points in Morton (Z-curve) order of ``cell``-sized voxels.

    Querying a KD-tree in this order keeps consecutive queries near each other, so the
    tree's nodes stay in cache: about 2x faster than the mesh's vertex order, same answers.
    """
    k = np.floor((points - points.min(axis=0)) / cell).astype(np.int64).clip(0, 1023).astype(np.uint64)
    code = _spread_bits(k[:, 0]) | (_spread_bits(k[:, 1]) << np.uint64(1)) | (_spread_bits(k[:, 2]) << np.uint64(2))
    return np.argsort(code, kind="stable")


def query_nearest(tree, points: np.ndarray, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest neighbours of ``(M, 3)`` points, queried in spatial order: ``(dist, index)``."""
    if len(points) == 0:
        return np.zeros(0), np.zeros(0, np.int64)
    order = spatial_order(points)
    d, i = tree.query(points[order], k=1, workers=workers)
    dist = np.empty_like(d)
    idx = np.empty_like(i)
    dist[order], idx[order] = d, i
    return dist, idx


#: queries of one object (per process) from which its triangulation is built: below, the
#: KD-tree answers (0.1-1.3 s of Qhull against ~1.5 us per KD-tree query)
MIN_WALK_QUERIES = 300_000


def delaunay_graph(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The Delaunay graph of ``(P, 3)`` points as CSR ``(indptr (P+1,), neighbours)``, int64.

    ``None`` when the triangulation does not hold every point as a vertex (duplicate or
    degenerate input), where the greedy walk would not be exact. An isometry of the
    points (a mirror, a rotation) has the same graph.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 5:
        return None
    try:
        tri = Delaunay(p)  # scipy's default Qhull options: "Qbb Qc Qz Q12 Qt", no joggle
    except (QhullError, ValueError):
        return None
    indptr, neighbours = tri.vertex_neighbor_vertices
    if len(tri.coplanar) or np.any(np.diff(indptr) == 0):
        return None
    return indptr.astype(np.int64), neighbours.astype(np.int64)


_GRAPHS = BoundedCache(64)  # ~1 MB each for 8,000 points


def _graph_key(points: np.ndarray) -> bytes:
    a, b = points.tobytes(), (points * np.array([-1.0, 1.0, 1.0])).tobytes()
    return hashlib.sha1(min(a, b)).digest()


def shared_delaunay_graph(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`delaunay_graph`, kept per process for the 64 objects asked for most recently. An
    object and its mirror (x -> -x, the left-hand entries of a store) share one triangulation."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    return _GRAPHS.get(_graph_key(p), lambda: delaunay_graph(p))


def _walk_kernel():
    from .walk_kernels import walk  # numba is imported here, on first use

    return walk


def _walk_offsets_kernel():
    from .walk_kernels import walk_offsets

    return walk_offsets


def warm_walk() -> None:
    """Compile (or load from numba's cache) the walks now: ~1 s per process, e.g. while a
    dask worker waits for its first task."""
    pts = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    graph = (np.array([0, 1, 2, 3, 4, 4]), np.array([1, 0, 0, 0]))
    walk_nearest(pts, graph, np.zeros((2, 1, 3)), np.zeros(1, np.int64))
    for dtype in (np.float32, np.float64):  # hand vertices come as either
        walk_offsets(pts, graph, np.zeros((2, 1, 3), dtype), np.tile(np.eye(3), (2, 1, 1)), np.zeros((2, 3)),
                     np.zeros(1, np.int64))


def walk_nearest(points: np.ndarray, graph: tuple[np.ndarray, np.ndarray], queries: np.ndarray,
                 start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest of ``points (P, 3)`` for ``queries (N, V, 3)`` (same frame and units).

    ``graph`` from :func:`delaunay_graph`; ``start (V,)`` indices where frame 0's walks
    begin (any valid index is correct; a good one is fast); frame k starts at frame k-1's
    answers. Returns ``(distance (N, V) float64, index (N, V) int64)``.
    """
    indptr, neighbours = graph
    q = np.ascontiguousarray(queries, dtype=np.float64)
    index, dist2 = _walk_kernel()(np.ascontiguousarray(points, dtype=np.float64), indptr, neighbours, q,
                                  np.ascontiguousarray(start, dtype=np.int64))
    return np.sqrt(dist2), index


def walk_offsets(points: np.ndarray, graph: tuple[np.ndarray, np.ndarray], world: np.ndarray,
                 rotation: np.ndarray, translation: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`walk_nearest` of ``world (N, V, 3)`` points (float32 or float64, metres) taken into
    the frame of ``points (P, 3)`` (the object posed by ``rotation (N, 3, 3)``, ``translation
    (N, 3)``: world = local @ R + t), and each nearest point's offset in the world frame:
    ``(offset (N, V, 3) float32, nearest posed point minus world point; index (N, V) int32)``.

    One compiled pass, bit for bit what :func:`hoidata.geometry.to_local`, the walk and
    :func:`hoidata.geometry.rotate_rows` give in three (tested); ``start (V,)`` as for
    :func:`walk_nearest` (frame 0's local points).
    """
    indptr, neighbours = graph
    world = np.ascontiguousarray(world)
    if world.dtype not in (np.float32, np.float64):
        world = world.astype(np.float64)
    return _walk_offsets_kernel()(np.ascontiguousarray(points, dtype=np.float64), indptr, neighbours, world,
                                  np.ascontiguousarray(rotation, dtype=np.float64),
                                  np.ascontiguousarray(translation, dtype=np.float64),
                                  np.ascontiguousarray(start, dtype=np.int64))


class ObjectIndex:
    """Exact nearest-point queries against one object's local points ``(P, 3)`` (metres).

    A KD-tree (``tree``, also used for single queries and small batches) and, built on
    the first large batch or given (``graph``), the Delaunay graph for the walk.
    ``data`` is the points as float64, like ``cKDTree.data``.
    """

    def __init__(self, points: np.ndarray, graph: tuple[np.ndarray, np.ndarray] | None = None,
                 leafsize: int = 32):
        self.data = np.ascontiguousarray(points, dtype=np.float64)
        # leaves of 32 points: for queries centimetres away, ~15 % faster than scipy's 16
        self.tree = cKDTree(self.data, leafsize=leafsize)
        self._graph = graph
        self._graph_tried = graph is not None
        self._queries = 0
        self._graph_key: bytes | None = None

    def _key(self) -> bytes:
        if self._graph_key is None:  # hashing the points once, not on every batch
            self._graph_key = _graph_key(self.data)
        return self._graph_key

    def use_graph(self, graph: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Take a triangulation computed elsewhere (:func:`delaunay_graph` of these points or
        of their mirror), unless this index already has one."""
        if not self._graph_tried:
            self._graph, self._graph_tried = graph, True

    def query(self, points: np.ndarray, k: int = 1, workers: int = 1):
        """``cKDTree.query`` on the KD-tree (flat ``(M, 3)`` queries)."""
        return self.tree.query(points, k=k, workers=workers)

    @property
    def graph(self) -> tuple[np.ndarray, np.ndarray] | None:
        if not self._graph_tried:
            self._graph_tried = True
            self._graph = shared_delaunay_graph(self.data)
        return self._graph

    def _walk_graph(self, n: int, v: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The graph to walk for ``n`` frames of ``v`` queries, or None (the KD-tree answers)."""
        self._queries += n * v
        # the walk once the triangulation is paid for: queries so far (this object, this
        # process) make it worth building, or another index already built it
        if not self._graph_tried and (self._queries >= MIN_WALK_QUERIES or self._key() in _GRAPHS):
            _ = self.graph
        return self._graph if n > 1 else None

    def nearest_frames(self, local: np.ndarray, workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Nearest point of every vertex of ``local (N, V, 3)`` (the object's frame):
        ``(distance (N, V) float64 metres, index (N, V) int64)``, exact."""
        n, v = local.shape[:2]
        graph = self._walk_graph(n, v)
        if graph is not None:
            _, start = self.tree.query(local[0], k=1)
            return walk_nearest(self.data, graph, local, start)
        d, i = query_nearest(self.tree, local.reshape(-1, 3), workers=workers)
        return d.reshape(n, v), i.reshape(n, v)

    def nearest_offsets(self, world: np.ndarray, rotation: np.ndarray, translation: np.ndarray,
                        workers: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Nearest posed point of every world point ``world (N, V, 3)`` (metres; the object posed by
        ``rotation (N, 3, 3)``, ``translation (N, 3)``): ``(offset (N, V, 3) float32, world frame,
        nearest point minus world point; index (N, V) int32)``, exact. The walk in one pass
        (:func:`walk_offsets`) where it runs, else the KD-tree on the local points."""
        n, v = world.shape[:2]
        R = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64)
        graph = self._walk_graph(n, v)
        if graph is not None:
            first = to_local(np.asarray(world[:1], np.float64), R[:1], t[:1])[0]
            _, start = self.tree.query(first, k=1)
            return walk_offsets(self.data, graph, world, R, t, start)
        local = to_local(np.asarray(world, dtype=np.float64), R, t)
        _, idx = query_nearest(self.tree, local.reshape(-1, 3), workers=workers)
        idx = idx.reshape(n, v)
        # a displacement maps with R alone: (p @ R + t) - (l @ R + t) = (p - l) @ R
        offset = rotate_rows(self.data[idx] - local, R)
        return offset.astype(np.float32), idx.astype(np.int32)
