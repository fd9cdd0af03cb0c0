"""The Delaunay walk (hoidata/nearest.py) against brute-force nearest neighbours."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from hoidata import nearest
from hoidata.features import closest_point_features, object_tree
from hoidata.nearest import ObjectIndex, delaunay_graph, walk_nearest


def brute_force(points: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest of ``points (P, 3)`` for ``queries (N, V, 3)`` by comparing every pair."""
    q = queries.reshape(-1, 3)
    d2 = ((q[:, None, :] - points[None, :, :]) ** 2).sum(-1)
    i = d2.argmin(axis=1)
    return np.sqrt(d2[np.arange(len(q)), i]).reshape(queries.shape[:2]), i.reshape(queries.shape[:2])


def surface(kind: str, n: int = 1500) -> np.ndarray:
    mesh = {"box": trimesh.creation.box((0.1, 0.06, 0.04)),  # flat faces: coplanar samples
            "cylinder": trimesh.creation.cylinder(0.03, 0.12),
            "torus": trimesh.creation.torus(0.05, 0.015),
            "sphere": trimesh.creation.icosphere(3, 0.05)}[kind]
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=1)
    return np.asarray(pts, np.float64)


def tracks(rng, frames: int = 40, verts: int = 60, jump: float = 0.002) -> np.ndarray:
    """Query tracks around an object: 0-20 cm from its centre, moving ``jump`` per frame,
    plus a few frames that jump anywhere (the walk then starts far from the answer)."""
    base = rng.normal(size=(verts, 3))
    base *= rng.uniform(0.0, 0.2, (verts, 1)) / np.linalg.norm(base, axis=1, keepdims=True)
    q = base[None] + np.cumsum(rng.normal(scale=jump, size=(frames, 1, 3)), axis=0)
    q[frames // 2] = rng.normal(scale=0.1, size=(verts, 3))
    return q + rng.normal(scale=0.0005, size=q.shape)


@pytest.mark.parametrize("kind", ["box", "cylinder", "torus", "sphere"])
def test_walk_equals_brute_force(kind):
    rng = np.random.default_rng(0)
    pts = surface(kind)
    graph = delaunay_graph(pts)
    assert graph is not None
    q = tracks(rng)
    q[3, :5] = pts[rng.integers(0, len(pts), 5)]  # queries exactly on points: distance 0
    q[4, :3] = 1.0                                 # a metre away
    start = rng.integers(0, len(pts), q.shape[1])  # any start is correct
    d, i = walk_nearest(pts, graph, q, start)
    d_ref, i_ref = brute_force(pts, q)
    np.testing.assert_array_equal(i, i_ref)
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-15)


def test_mirrored_points_have_the_same_graph():
    pts = surface("torus", 800)
    a, b = delaunay_graph(pts), delaunay_graph(pts * np.array([-1.0, 1.0, 1.0]))
    np.testing.assert_array_equal(a[0], b[0])
    for k in range(len(pts)):  # neighbour order within a row may differ
        assert set(a[1][a[0][k]:a[0][k + 1]]) == set(b[1][b[0][k]:b[0][k + 1]])


def test_duplicate_points_fall_back_to_the_kd_tree(monkeypatch):
    pts = surface("sphere", 500)
    pts[10] = pts[20]  # Qhull keeps one of two equal points as a vertex: no exact walk
    assert delaunay_graph(pts) is None
    monkeypatch.setattr(nearest, "MIN_WALK_QUERIES", 0)
    index = ObjectIndex(pts)
    q = tracks(np.random.default_rng(1), frames=5, verts=30)
    d, i = index.nearest_frames(q)
    d_ref, _ = brute_force(pts, q)
    np.testing.assert_allclose(d, d_ref, rtol=0, atol=1e-15)  # index of the pair may be either


@pytest.mark.parametrize("walk", [False, True])
def test_closest_point_features_walk_and_kd_tree_agree_with_brute_force(monkeypatch, walk):
    """Features in world coordinates for posed frames, through either path of ObjectIndex."""
    from scipy.spatial.transform import Rotation

    monkeypatch.setattr(nearest, "MIN_WALK_QUERIES", 0 if walk else 10**12)
    rng = np.random.default_rng(2)
    pts = surface("cylinder", 1000)
    local = tracks(rng, frames=25, verts=50)
    R = Rotation.random(25, random_state=3).as_matrix()
    t = rng.normal(scale=0.5, size=(25, 3))
    world = np.einsum("fvi,fij->fvj", local, R) + t[:, None]
    index = object_tree(pts)
    off, idx = closest_point_features(world, R, t, index)
    assert index._graph_tried == walk  # the triangulation is only built for the walk
    _, i_ref = brute_force(pts, local)
    np.testing.assert_array_equal(idx, i_ref)
    expect = np.einsum("fvi,fij->fvj", pts[i_ref], R) + t[:, None] - world
    np.testing.assert_allclose(off, expect, atol=1e-6)


def test_an_object_and_its_mirror_share_one_triangulation():
    from hoidata.nearest import shared_delaunay_graph

    pts = surface("torus", 600)
    assert shared_delaunay_graph(pts) is shared_delaunay_graph(pts * np.array([-1.0, 1.0, 1.0]))
    assert shared_delaunay_graph(pts) is not shared_delaunay_graph(pts + 1.0)


def test_object_trees_builds_each_entry_once():
    from hoidata.features import object_trees

    pts = np.stack([surface("torus", 300), surface("torus", 300) + 1.0])
    tree_of = object_trees(pts)
    a = tree_of(0)
    assert tree_of(0) is a and tree_of(np.int64(0)) is a
    b = tree_of(1)
    assert b is not a and tree_of(0) is a
    np.testing.assert_array_equal(b.data, pts[1].astype(np.float64))
