"""Clips, windows, poses and features against brute force and hand-made cases."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as hst
from scipy.spatial.transform import Rotation

from hoidata.clips import clip_runs, window_starts
from hoidata.features import closest_point_features, object_tree
from hoidata.geometry import MIRROR, mirror_points, mirror_rotation, pose_points, rodrigues, to_local
from hoidata.objects import build_object_table, sample_surface


def test_clip_runs_by_hand():
    sf = np.array([0, 4, 8, 12, 20, 24, 28, 32, 36, 100])
    starts, lengths = clip_runs(sf, step=4, min_length=3)
    assert starts.tolist() == [0, 4] and lengths.tolist() == [4, 5]
    assert clip_runs(sf, 4, 6)[0].size == 0
    assert clip_runs(np.zeros(0, int), 4, 1)[0].size == 0


@given(hst.lists(hst.tuples(hst.integers(0, 3000), hst.integers(1, 200)), max_size=20),
       hst.integers(1, 40), hst.integers(1, 20))
@settings(max_examples=150, deadline=None)
def test_windows_lie_inside_clips(clips, window, stride):
    starts, lengths = [], []
    pos = 0
    for gap, length in clips:  # disjoint clips
        pos += gap
        starts.append(pos)
        lengths.append(length)
        pos += length
    ws = window_starts(np.array(starts, int), np.array(lengths, int), window, stride)
    expected = [s + k for s, n in zip(starts, lengths) for k in range(0, n - window + 1, stride)]
    assert ws.tolist() == sorted(expected)


def test_rodrigues_and_row_convention():
    rv = np.array([[0, 0, np.pi / 2]])
    R = rodrigues(rv)
    np.testing.assert_allclose(R[0], Rotation.from_rotvec(rv[0]).as_matrix())
    # row vectors: world = local @ R, i.e. R^T acts on column vectors (Rz(90)^T maps x -> -y)
    p = np.array([[1.0, 0, 0]])
    world = pose_points(p, R, np.array([[0, 0, 1.0]]))
    np.testing.assert_allclose(world[0, 0], [0, -1, 1], atol=1e-12)
    np.testing.assert_allclose(to_local(world, R, np.array([[0, 0, 1.0]])), p[None], atol=1e-12)


def test_mirror_poses_the_mirrored_object():
    rng = np.random.default_rng(0)
    R = Rotation.random(5, random_state=1).as_matrix()
    t = rng.normal(size=(5, 3))
    pts = rng.normal(size=(40, 3))
    world = pose_points(pts, R, t)
    mirrored = pose_points(mirror_points(pts), mirror_rotation(R), t @ MIRROR)
    np.testing.assert_allclose(mirrored, mirror_points(world), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(mirror_rotation(R)), 1.0)


def test_features_equal_brute_force():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * 0.05
    R = Rotation.random(7, random_state=2).as_matrix()
    t = rng.normal(size=(7, 3)) * 0.2
    hand = rng.normal(size=(7, 50, 3)) * 0.1
    off, idx = closest_point_features(hand, R, t, object_tree(pts))
    posed = pose_points(pts, R, t)
    d = np.linalg.norm(hand[:, :, None] - posed[:, None], axis=-1)
    np.testing.assert_array_equal(idx, d.argmin(axis=2))
    want = np.take_along_axis(posed, d.argmin(axis=2)[..., None].repeat(3, -1), axis=1) - hand
    np.testing.assert_allclose(off, want, atol=1e-6)
    assert off.dtype == np.float32 and idx.dtype == np.int32


def test_surface_samples_are_area_weighted_and_seeded():
    # two unit squares' worth of triangles, one 3x the area: ~3/4 of samples fall on it
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 1, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p, n = sample_surface(v, f, 20000, seed=3)
    share = np.mean(p[:, 0] >= 10)
    assert abs(share - 0.75) < 0.02
    np.testing.assert_allclose(np.abs(n[:, 2]), 1.0)
    p2, _ = sample_surface(v, f, 20000, seed=3)
    np.testing.assert_array_equal(p, p2)


def test_object_table_mirrors():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    table = build_object_table({"b": (v, f), "a": (v * 2, f)}, 64, seed=0)
    assert table.names == ["a", "a", "b", "b"] and table.mirrored.tolist() == [False, True, False, True]
    np.testing.assert_allclose(table.points[1], table.points[0] * [-1, 1, 1])
    assert table.entry("b", True) == 3
    # per-object seeding: the samples of 'b' do not depend on 'a' being present
    alone = build_object_table({"b": (v, f)}, 64, seed=0)
    np.testing.assert_array_equal(alone.points[0], table.points[2])
