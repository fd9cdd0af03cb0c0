"""Metrics against closed forms and independent computations (brute force, winding numbers,
trimesh, analytic volumes)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from hoidata import metrics as M
from hoidata.geometry import pose_points, to_local
from hoidata.meshgeom.distance import signed_distance_to_mesh
from hoidata.meshgeom.inside import points_inside, winding_number
from hoidata.meshgeom.topology import is_closed, seal_wrist
from hoidata.meshgeom.voxels import object_voxel_centres

PITCH = 0.002


# --------------------------------------------------------------------------- helpers


def icosphere(radius: float, centre=(0.0, 0.0, 0.0), subdivisions: int = 3):
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(s.vertices) + np.asarray(centre), np.asarray(s.faces)


def box(extents, centre=(0.0, 0.0, 0.0)):
    b = trimesh.creation.box(extents=extents)
    return np.asarray(b.vertices) + np.asarray(centre), np.asarray(b.faces)


def lattice_box(lo, hi, pitch=PITCH):
    """All lattice points pitch * (i, j, k) in the closed box [lo, hi]."""
    rng = [np.arange(np.ceil(a / pitch) - 1, np.floor(b / pitch) + 2) for a, b in zip(lo, hi)]
    g = np.stack(np.meshgrid(*rng, indexing="ij"), -1).reshape(-1, 3) * pitch
    return g[np.all((g >= np.asarray(lo)) & (g <= np.asarray(hi)), axis=1)]


def brute_unsigned_distance(points, verts, faces):
    """Distance of each point to the nearest triangle, every (point, triangle) pair: the smaller
    of the distance to the triangle's plane (where the foot of the perpendicular lies inside the
    triangle, by the signs of the three edge cross products) and the distances to its three edges
    as clamped segments. Independent of the closest-feature regions of the code under test."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]  # (M,1,3)
    tri = np.asarray(verts, dtype=np.float64)[np.asarray(faces)][None]  # (1,F,3,3)
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    h = np.sum((p - a) * n, axis=-1)
    foot = p - h[..., None] * n
    signs = [np.sum(np.cross(y - x, foot - x) * n, axis=-1) for x, y in ((a, b), (b, c), (c, a))]
    inside = np.all([s >= 0 for s in signs], axis=0) | np.all([s <= 0 for s in signs], axis=0)
    d = np.where(inside, np.abs(h), np.inf)
    for x, y in ((a, b), (b, c), (c, a)):
        e = y - x
        u = np.clip(np.sum((p - x) * e, axis=-1) / np.sum(e * e, axis=-1), 0.0, 1.0)
        d = np.minimum(d, np.linalg.norm(p - (x + u[..., None] * e), axis=-1))
    return d.min(axis=1)


# --------------------------------------------------------------------------- MPJPE / MPVPE


def test_offset_hand_errors():
    rng = np.random.default_rng(0)
    joints = rng.normal(scale=0.05, size=(7, 21, 3))
    verts = rng.normal(scale=0.05, size=(7, 778, 3))
    d = np.array([0.003, -0.004, 0.012])
    norm_mm = np.linalg.norm(d) * 1000
    assert M.mpjpe(joints + d, joints) == pytest.approx(norm_mm, rel=1e-12)
    assert M.mpvpe(verts + d, verts) == pytest.approx(norm_mm, rel=1e-12)
    assert np.allclose(M.per_frame_mpjpe(joints + d, joints), norm_mm)
    assert M.mpjpe_root_aligned(joints + d, joints) == pytest.approx(0.0, abs=1e-9)
    assert M.mpvpe_root_aligned(verts + d, verts, joints[:, 0] + d, joints[:, 0]) == pytest.approx(0.0, abs=1e-9)


def test_errors_mean_over_joints_then_frames():
    gt = np.zeros((2, 21, 3))
    pred = gt.copy()
    pred[0, 0] = [0.021, 0, 0]  # frame 0: one joint off by 21 mm -> 1 mm mean
    pred[1] += [0, 0.002, 0]    # frame 1: all joints off by 2 mm
    assert np.allclose(M.per_frame_mpjpe(pred, gt), [1.0, 2.0])
    assert M.mpjpe(pred, gt) == pytest.approx(1.5)
    # root alignment removes frame 1's offset but not frame 0's (root moved, other joints not)
    assert M.mpjpe_root_aligned(pred, gt) == pytest.approx((20 * 21.0 / 21 + 0.0) / 2)
    with pytest.raises(ValueError):
        M.mpjpe(pred, gt[:, :20])


# --------------------------------------------------------------------------- seal_wrist


def _remove_vertex(verts, faces, vid):
    """Open a hole: drop vertex ``vid`` and its fan; returns the mesh and the ring's new ids."""
    keep = ~np.any(faces == vid, axis=1)
    ring = np.unique(faces[~keep])
    ring = ring[ring != vid]
    remap = np.cumsum(np.arange(len(verts)) != vid) - 1
    v2 = np.delete(verts, vid, axis=0)
    return v2, remap[faces[keep]], remap[ring]


@pytest.mark.parametrize("vid,k", [(0, 5), (20, 6)])
@pytest.mark.parametrize("flip", [False, True])
def test_seal_wrist_closes_a_hole(vid, k, flip):
    s = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    faces = np.asarray(s.faces)[:, ::-1] if flip else np.asarray(s.faces)  # inward / mirrored winding
    verts, f_open, ring = _remove_vertex(np.asarray(s.vertices), faces, vid)
    assert len(ring) == k
    assert not trimesh.Trimesh(verts, f_open, process=False).is_watertight
    ring = np.random.default_rng(vid).permutation(ring)  # the listed order carries no orientation
    v2, f2 = seal_wrist(verts, f_open, ring)
    assert v2.shape == (len(verts) + 1, 3) and f2.shape == (len(f_open) + k, 3)
    assert np.allclose(v2[-1], verts[ring].mean(axis=0))
    m = trimesh.Trimesh(v2, f2, process=False)
    assert m.is_watertight and m.is_winding_consistent
    assert (m.volume < 0) if flip else (m.volume > 0)
    assert is_closed(f2)
    # frames: (N, V, 3) -> (N, V+1, 3), same faces
    vn = np.stack([verts, verts * 2.0])
    vn2, fn2 = seal_wrist(vn, f_open, ring)
    assert vn2.shape == (2, len(verts) + 1, 3) and np.array_equal(fn2, f2)
    assert np.allclose(vn2[1, -1], 2.0 * verts[ring].mean(axis=0))


def test_seal_wrist_rejects_a_non_hole():
    s = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError):
        seal_wrist(np.asarray(s.vertices), np.asarray(s.faces), ring=(0, 1, 2, 3))


def test_seal_wrist_on_the_synthetic_hand():
    hand_model = pytest.importorskip("hoidata.synth.hand_model")
    if not hasattr(hand_model, "build_hand_arrays"):
        pytest.skip("synthetic hand model not available")
    from hoidata.geometry import mirror_faces, mirror_points

    arr = hand_model.build_hand_arrays("right", seed=0)
    v, f = np.asarray(arr["v_template"]), np.asarray(arr["f"])
    v2, f2 = seal_wrist(v, f)
    assert v2.shape == (779, 3) and f2.shape == (1554, 3)
    m = trimesh.Trimesh(v2, f2, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    vl, fl = seal_wrist(mirror_points(v), mirror_faces(f))  # left hand convention
    ml = trimesh.Trimesh(vl, fl, process=False)
    assert ml.is_watertight and ml.is_winding_consistent and ml.volume > 0


# --------------------------------------------------------------------------- voxels and IV


def test_aligned_box_voxel_count_is_exact():
    # faces on lattice planes: the tie rule counts each boundary point on one side only
    v, f = box((0.04, 0.04, 0.02))
    c = object_voxel_centres(v, f, PITCH)
    assert len(c) == 20 * 20 * 10
    assert np.allclose(c / PITCH, np.rint(c / PITCH))
    assert not c.flags.writeable


@pytest.mark.parametrize("shape", ["sphere", "torus"])
def test_voxel_centres_equal_winding_number_on_the_lattice(shape):
    if shape == "sphere":
        v, f = icosphere(0.012, centre=(0.0003, -0.0007, 0.0011), subdivisions=3)
    else:
        t = trimesh.creation.torus(0.012, 0.005, major_sections=24, minor_sections=12)
        rot = Rotation.from_euler("xyz", [0.3, 0.2, 0.1]).as_matrix()
        v, f = np.asarray(t.vertices) @ rot + [0.0004, 0.0002, -0.0009], np.asarray(t.faces)
    c = object_voxel_centres(v, f, PITCH)
    grid = lattice_box(v.min(axis=0), v.max(axis=0))
    inside = grid[winding_number(grid, v, f) > 0.5]
    assert len(c) > 50
    key = lambda a: set(map(tuple, np.rint(a / PITCH).astype(int)))  # noqa: E731
    assert key(c) == key(inside)


@pytest.mark.parametrize("shape", ["torus", "box"])
def test_points_inside_equals_winding_number(shape):
    rng = np.random.default_rng(11)
    if shape == "torus":
        t = trimesh.creation.torus(0.03, 0.01, major_sections=24, minor_sections=12)
        v, f = np.asarray(t.vertices), np.asarray(t.faces)
        pts = rng.uniform(-0.045, 0.045, size=(2000, 3)) * [1, 1, 0.3]
    else:
        v, f = box((0.04, 0.02, 0.02))
        pts = rng.uniform(-0.03, 0.03, size=(2000, 3))
    # vertices, edge midpoints and points straight above/below them: the degenerate lines
    tri = v[f]
    special = np.concatenate([v, (tri[:, 0] + tri[:, 1]) / 2]) * [1, 1, 0] + [0, 0, 1]
    special[:, 2] = rng.uniform(-0.03, 0.03, len(special))
    pts = np.concatenate([pts, special])
    wn = winding_number(pts, v, f)
    clear = np.abs(signed_distance_to_mesh(pts, v, f)) > 1e-9  # not on the surface
    inside = points_inside(pts, v, f)
    assert np.array_equal(inside[clear], wn[clear] > 0.5)
    assert np.array_equal(points_inside(pts, v, f[:, ::-1]), inside)  # any orientation
    assert points_inside(pts.reshape(-1, 1, 3), v, f).shape == (len(pts), 1)


def test_open_object_mesh_falls_back_to_the_winding_number():
    v, f = icosphere(0.012, centre=(0.0003, -0.0007, 0.0011), subdivisions=3)
    closed = object_voxel_centres(v, f, PITCH)
    # drop the faces around the top vertex: columns through the hole are unbalanced
    top = np.argmax(v[:, 2])
    f_open = f[~np.any(f == top, axis=1)]
    with pytest.warns(RuntimeWarning, match="not closed"):
        opened = object_voxel_centres(v, f_open, PITCH)
    assert np.array_equal(opened, closed)


def test_iv_of_two_boxes_matches_the_overlap():
    # offsets chosen so that no lattice point lies on a face: the count is then exactly the
    # number of lattice points inside the analytic overlap box
    va, fa = box((0.04, 0.04, 0.04), centre=(0.0003, 0.0001, -0.0007))
    vb, fb = box((0.03, 0.05, 0.02), centre=(0.0203, 0.0111, 0.0057))
    lo = np.maximum(va.min(0), vb.min(0))
    hi = np.minimum(va.max(0), vb.max(0))
    true_cm3 = np.prod(hi - lo) * 1e6
    n_lattice = len(lattice_box(lo, hi))
    iv = M.intersection_volume(vb, fb, va, fa, PITCH)
    assert iv == pytest.approx(n_lattice * PITCH ** 3 * 1e6, rel=1e-12)
    # discretisation: a box of sides s_i holds floor/ceil(s_i / p) lattice points per axis, so
    # |count p^3 - V| <= prod(s_i + p) - V; here that is < 25 % and the actual error is smaller
    bound = np.prod(hi - lo + PITCH) * 1e6 - true_cm3
    assert abs(iv - true_cm3) <= bound
    assert iv == pytest.approx(true_cm3, rel=0.10)
    # symmetric in which mesh is voxelised, up to discretisation
    assert M.intersection_volume(va, fa, vb, fb, PITCH) == pytest.approx(true_cm3, rel=0.10)


def test_iv_of_two_spheres_matches_the_lens():
    r, d = 0.02, 0.02
    c1 = np.array([0.0003, -0.0004, 0.0007])
    c2 = c1 + np.array([d, 0.0, 0.0]) @ Rotation.from_euler("z", 0.4).as_matrix()
    v1, f1 = icosphere(r, c1, subdivisions=4)
    v2, f2 = icosphere(r, c2, subdivisions=4)
    lens_cm3 = np.pi * (2 * r - d) ** 2 * (d ** 2 + 4 * d * r) / (12 * d) * 1e6  # equal radii
    iv = M.intersection_volume(v2, f2, v1, f1, PITCH)
    # exact bracket: each icosphere lies between its inscribed ball (radius r_in, the smallest
    # face-plane distance) and its circumscribed ball (radius r); count lattice points in both lenses
    tri = v1[f1] - c1
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    r_in = np.min(np.abs(np.einsum("fi,fi->f", tri[:, 0], n)) / np.linalg.norm(n, axis=1))
    g = lattice_box(np.minimum(c1, c2) - r, np.maximum(c1, c2) + r)
    d1, d2 = np.linalg.norm(g - c1, axis=1), np.linalg.norm(g - c2, axis=1)
    n_outer = np.sum((d1 <= r) & (d2 <= r))
    n_inner = np.sum((d1 < r_in) & (d2 < r_in))
    count = iv / (PITCH ** 3 * 1e6)
    assert n_inner <= round(count) <= n_outer
    # discretisation: 2 mm voxels on a 10.5 cm^3 lens; the worst-case (Steiner) bound
    # area * p * sqrt(3) / 2 is ~40 %, empirically the error is ~1 %: allow 5 %
    assert iv == pytest.approx(lens_cm3, rel=0.05)
    # disjoint spheres
    v3, f3 = icosphere(r, c1 + [0.05, 0.0, 0.0], subdivisions=2)
    assert M.intersection_volume(v3, f3, v1, f1, PITCH) == 0.0


def test_surface_voxels_of_a_box_are_its_lattice_shell():
    # a box of half-side 5.05 pitches: its faces round to the lattice planes +-5, so trimesh's
    # surface voxels are exactly the lattice points with max(|i|, |j|, |k|) = 5 (11^3 - 9^3)
    v, f = box((10.1 * PITCH,) * 3, centre=(0.0, 0.0, 0.0))
    got = object_voxel_centres(v, f, PITCH, voxels="surface")
    ijk = np.stack(np.meshgrid(*[np.arange(-5, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    shell = ijk[np.abs(ijk).max(axis=1) == 5]
    assert len(got) == 11 ** 3 - 9 ** 3
    assert np.array_equal(np.rint(got / PITCH).astype(int), shell[np.lexsort(shell.T[::-1])])
    assert not got.flags.writeable


def test_surface_iv_counts_the_shell_inside_the_hand():
    # object: a box with faces on the lattice planes +-5 (as above); hand: a box covering the
    # object's +x half, faces off the lattice. Counted by hand: shell points with i >= 1 whose
    # (i, j, k) lie in the hand box
    v, f = box((10.1 * PITCH,) * 3)
    hv, hf = box((8.3 * PITCH, 14.3 * PITCH, 6.3 * PITCH), centre=(4.75 * PITCH, 0.0, 0.0))
    ijk = np.stack(np.meshgrid(*[np.arange(-5, 6)] * 3, indexing="ij"), -1).reshape(-1, 3)
    shell = ijk[np.abs(ijk).max(axis=1) == 5] * PITCH
    inside = np.all((shell > hv.min(0)) & (shell < hv.max(0)), axis=1).sum()
    iv = M.intersection_volume(hv, hf, v, f, PITCH, voxels="surface")
    assert inside > 0 and iv == pytest.approx(inside * PITCH ** 3 * 1e6, rel=1e-12)
    # the solid IV of the same pair counts the whole overlap, more than the shell
    assert M.intersection_volume(hv, hf, v, f, PITCH) > iv
    with pytest.raises(ValueError, match="voxels must be one of"):
        M.intersection_volume(hv, hf, v, f, PITCH, voxels="hollow")


def test_iv_requires_a_closed_hand():
    v, f = icosphere(0.02, subdivisions=2)
    vb, fb = box((0.02, 0.02, 0.02))
    with pytest.raises(ValueError, match="not closed"):
        M.intersection_volume(v, f[1:], vb, fb)


def test_batched_iv_reuses_posed_centres():
    rng = np.random.default_rng(3)
    ov, of = box((0.03, 0.02, 0.025), centre=(0.001, 0.0, 0.0))
    hv0, hf = icosphere(0.012, subdivisions=2)
    n = 5
    R = Rotation.random(n, random_state=4).as_matrix()
    t = rng.normal(scale=0.1, size=(n, 3))
    hand_local = hv0[None] + rng.uniform(-0.015, 0.015, size=(n, 1, 3))
    hand_local[-1] += 0.2  # far away: 0
    hand_world = pose_points(hand_local, R, t)
    cen = object_voxel_centres(ov, of, PITCH)
    grid = M.intersection_volumes(hand_world, hf, (cen, R, t), pitch=PITCH)
    single = [M.intersection_volume(hl, hf, ov, of, PITCH) for hl in to_local(hand_world, R, t)]
    wind = M.intersection_volumes(hand_world, hf, (cen, R, t), pitch=PITCH, method="winding")
    points = M.intersection_volumes(hand_world, hf, (cen, R, t), pitch=PITCH, method="points")
    world = M.intersection_volumes(hand_world, hf, pose_points(cen, R, t), pitch=PITCH)
    same_frame = M.intersection_volumes(hand_local, hf, cen, pitch=PITCH)
    assert grid.shape == (n,) and grid[-1] == 0 and np.all(grid[:-1] > 0)
    assert np.allclose(grid, single) and np.allclose(grid, wind) and np.allclose(grid, points)
    assert np.allclose(grid, world) and np.allclose(grid, same_frame)
    with pytest.raises(ValueError):
        M.intersection_volumes(hand_world, hf, pose_points(cen, R, t), pitch=PITCH, method="grid")
    assert np.allclose(M.intersection_volumes(hand_world, hf, (cen, R, t), pitch=PITCH, chunk=2), grid)


# --------------------------------------------------------------------------- signed distance


def test_signed_distance_matches_brute_force_and_trimesh():
    rng = np.random.default_rng(1)
    tor = trimesh.creation.torus(0.03, 0.01, major_sections=24, minor_sections=12)
    v, f = np.asarray(tor.vertices), np.asarray(tor.faces)
    pts = rng.uniform(-0.05, 0.05, size=(150, 3)) * [1, 1, 0.5]
    sd = signed_distance_to_mesh(pts, v, f)
    assert np.allclose(np.abs(sd), brute_unsigned_distance(pts, v, f), rtol=0, atol=1e-12)
    wn = winding_number(pts, v, f)
    assert np.array_equal(sd < 0, wn > 0.5)
    ts = trimesh.proximity.signed_distance(tor, pts)  # trimesh: positive inside
    assert np.array_equal(np.sign(sd), -np.sign(ts))
    # trimesh's candidate search can miss the closest triangle by a few um; ours is exact
    assert np.all(np.abs(sd) <= np.abs(ts) + 1e-12)
    assert np.allclose(sd, -ts, atol=2e-5)
    # shapes: (..., 3) -> (...)
    assert signed_distance_to_mesh(pts.reshape(3, 50, 3), v, f).shape == (3, 50)


def test_signed_distance_box_and_sphere_closed_forms():
    rng = np.random.default_rng(2)
    v, f = box((0.1, 0.1, 0.1))
    pts = rng.uniform(-0.08, 0.08, size=(300, 3))
    q = np.abs(pts) - 0.05  # box SDF
    exact = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)
    assert np.allclose(signed_distance_to_mesh(pts, v, f), exact, atol=1e-12)
    r = 0.05
    vs, fs = icosphere(r, subdivisions=4)
    pts = rng.normal(size=(300, 3))
    pts *= rng.uniform(0.01, 0.09, size=(300, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    # the icosphere lies between radii r_in and r: |error| <= r - r_in (~0.04 mm here)
    tri = vs[fs]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    r_in = np.min(np.abs(np.einsum("fi,fi->f", tri[:, 0], n)) / np.linalg.norm(n, axis=1))
    sd = signed_distance_to_mesh(pts, vs, fs)
    assert np.all(np.abs(sd - (np.linalg.norm(pts, axis=1) - r)) <= (r - r_in) + 1e-12)


# --------------------------------------------------------------------------- contact IoU


def _points_at_top_face(dist_mm):
    """Points above (+) / below (-) the centre region of the top face of a 10 cm box."""
    dist = np.asarray(dist_mm, dtype=float) / 1000
    xy = np.linspace(-0.02, 0.02, dist.shape[-1])
    pts = np.zeros(dist.shape + (3,))
    pts[..., 0] = xy
    pts[..., 1] = -xy / 2
    pts[..., 2] = 0.05 + dist
    return pts


def test_contact_sets_and_iou_by_hand():
    v, f = box((0.1, 0.1, 0.1))
    pred_d = [[+1, -1, +5, +1, +5, -1],
              [+5, +5, +5, -5, +5, +2.5],   # no contact (-5 mm and +2.5 mm are outside the band)
              [+1, +1, +1, +1, +1, +1]]
    gt_d = [[+1, +5, -1, +1, +5, +5],
            [+5, -5, +5, +5, +2.5, +5],
            [-1, +5, +5, -5, +5, +5]]
    pred, gt = _points_at_top_face(pred_d), _points_at_top_face(gt_d)
    assert np.allclose(signed_distance_to_mesh(pred, v, f), np.asarray(pred_d) / 1000)
    pm = M.contact_masks(pred, v, f, 0.002)
    gm = M.contact_masks(gt, v, f, 0.002)
    assert pm.tolist() == [[True, True, False, True, False, True], [False] * 6, [True] * 6]
    assert gm.tolist() == [[True, False, True, True, False, False], [False] * 6,
                           [True, False, False, False, False, False]]
    # frame 0: {0,1,3,5} vs {0,2,3} -> 2/5; frame 1 both empty (skipped); frame 2: 1/6
    expect = (100 * 2 / 5 + 100 * 1 / 6) / 2
    ciou, used, skipped = M.contact_iou(pred, gt, v, f, 0.002)
    assert ciou == pytest.approx(expect) and used == 2 and skipped == 1
    assert np.allclose(M.per_frame_contact_iou(pm, gm), [40.0, np.nan, 100 / 6], equal_nan=True)
    # the same hands in the world, object posed per frame
    R = Rotation.random(3, random_state=5).as_matrix()
    t = np.random.default_rng(5).normal(size=(3, 3))
    res = M.contact_iou(pose_points(pred, R, t), pose_points(gt, R, t), v, f, 0.002, R=R, t=t)
    assert res[0] == pytest.approx(expect) and res[1:] == (2, 1)
    # no frame usable
    ciou, used, skipped = M.contact_iou(gt[1:2], gt[1:2], v, f)
    assert np.isnan(ciou) and (used, skipped) == (0, 1)


# --------------------------------------------------------------------------- penetration


def test_penetration_depth_by_hand():
    v, f = box((0.1, 0.1, 0.1))
    frames = _points_at_top_face([[-3, -7, +1, +4], [+1, +2, +3, +4], [-3, -7, +1, +4]])
    frames[2, 0] = [0.0, 0.0, 0.001]  # 49 mm under the top face, nearest face 49 mm away
    depth = M.penetration_depth(frames, v, f)
    assert depth.shape == (3,)
    assert np.allclose(depth, [7.0, 0.0, 49.0])
    R = Rotation.random(3, random_state=6).as_matrix()
    t = np.random.default_rng(6).normal(size=(3, 3))
    assert np.allclose(M.penetration_depth(pose_points(frames, R, t), v, f, R, t), [7.0, 0.0, 49.0])


# --------------------------------------------------------------------------- acceleration


def test_acceleration_error_closed_form_and_clip_boundaries():
    rng = np.random.default_rng(7)
    n_j = 4
    acc = rng.normal(scale=0.001, size=(n_j, 3))  # m/frame^2 per joint
    f = np.arange(20, dtype=float)[:, None, None]
    gt = 0.5 * acc * f ** 2 + rng.normal(size=(n_j, 3))
    pred = 0.01 * f * rng.normal(size=(n_j, 3))  # linear: zero acceleration
    # jump between clips: frames 10.. shifted by 1 m in pred only
    pred[10:] += 1.0
    starts, lengths = np.array([0, 10]), np.array([10, 10])
    expect = np.linalg.norm(acc, axis=1).mean() * 1000
    assert M.acceleration_error(pred, gt, starts, lengths) == pytest.approx(expect, rel=1e-9)
    # across the boundary the jump would count
    assert M.acceleration_error(pred, gt, [0], [20]) > expect + 10
    # a clip shorter than 3 frames contributes nothing; no frames -> NaN
    assert M.acceleration_error(pred, gt, [0, 10, 18], [10, 8, 2]) == pytest.approx(expect, rel=1e-9)
    assert np.isnan(M.acceleration_error(pred, gt, [0], [2]))
    assert M.acceleration_error(gt + 0.3, gt, starts, lengths) == pytest.approx(0.0, abs=1e-9)
