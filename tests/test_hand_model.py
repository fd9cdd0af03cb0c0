"""Checks of the synthetic MANO-format hand model (hoidata.synth.hand_model).

The checks recompute everything from the returned arrays (topology from the
faces, extremes from the vertices, forward passes through smplx) instead of
trusting the construction code.
"""

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from hoidata.synth.hand_model import (
    GRASP_CYLINDER,
    TIP_IDS,
    WRIST_RING_IDS,
    PCA_SCALE,
    pca_row_norms,
    build_hand_arrays,
    digit_grasp_coefficients,
    grasp_pose_coefficients,
)

FINGER_JOINTS = {
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "pinky": (7, 8, 9),
    "ring": (10, 11, 12),
    "thumb": (13, 14, 15),
}
MIRROR = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def right():
    return build_hand_arrays("right", seed=0)


@pytest.fixture(scope="module")
def left():
    return build_hand_arrays("left", seed=0)


def _edges(f):
    f = f.astype(np.int64)
    return np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])


def _boundary_cycle(f):
    """Directed boundary edges (as they appear in the faces) chained into cycles."""
    directed = _edges(f)
    und = np.sort(directed, axis=1)
    _, inv, counts = np.unique(und, axis=0, return_inverse=True, return_counts=True)
    bnd = directed[counts[inv.ravel()] == 1]
    nxt = dict(map(tuple, bnd))
    assert len(nxt) == len(bnd), "a boundary vertex has two outgoing boundary edges"
    cycles, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        cyc, v = [], start
        while v not in seen:
            seen.add(v)
            cyc.append(v)
            v = nxt[v]
        cycles.append(cyc)
    return cycles


def _seal(v, f, side="right"):
    """Close the wrist with a centre vertex and the usual MANO fan."""
    ids = np.array(WRIST_RING_IDS)
    fan = np.stack([np.roll(ids, 1), ids, np.full(16, len(v))], axis=1)
    if side == "left":
        fan = fan[:, [0, 2, 1]]
    return np.vstack([v, v[ids].mean(0)]), np.vstack([f.astype(np.int64), fan])


def _assert_no_self_intersection(mesh, eps=5e-4):
    """Cheap probe: just inside every face is inside the solid, just outside is outside."""
    centre, normal = mesh.triangles_center, mesh.face_normals
    assert mesh.contains(centre - eps * normal).all()
    assert not mesh.contains(centre + eps * normal).any()


def _mano(arr, side="right", n_comps=24, flat=True, batch=1, dtype=None):
    import smplx
    import torch
    from smplx.utils import Struct

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return smplx.MANO(
            model_path="unused", is_rhand=side == "right", data_struct=Struct(**arr),
            use_pca=n_comps < 45, num_pca_comps=n_comps, flat_hand_mean=flat,
            batch_size=batch, dtype=dtype or torch.float32,
        )


def _forward(model, hand_pose, global_orient=None, betas=None):
    import torch

    hand_pose = torch.as_tensor(np.atleast_2d(hand_pose), dtype=model.v_template.dtype)
    b = hand_pose.shape[0]
    go = torch.zeros(b, 3) if global_orient is None else torch.as_tensor(global_orient)
    be = torch.zeros(b, 10) if betas is None else torch.as_tensor(betas)
    out = model(global_orient=go.to(hand_pose.dtype), hand_pose=hand_pose,
                betas=be.to(hand_pose.dtype), transl=torch.zeros(b, 3, dtype=hand_pose.dtype))
    return out.vertices.detach().numpy().astype(np.float64), out.joints.detach().numpy()


# ---------------------------------------------------------------- layout


def test_keys_shapes_dtypes(right):
    expected = {
        "v_template": ((778, 3), np.float64),
        "f": ((1538, 3), np.uint32),
        "kintree_table": ((2, 16), np.int64),
        "J": ((16, 3), np.float64),
        "weights": ((778, 16), np.float64),
        "posedirs": ((778, 3, 135), np.float64),
        "shapedirs": ((778, 3, 10), np.float64),
        "hands_components": ((45, 45), np.float64),
        "hands_mean": ((45,), np.float64),
        "hands_coeffs": ((1554, 45), np.float64),
    }
    for key, (shape, dtype) in expected.items():
        assert right[key].shape == shape, key
        assert right[key].dtype == dtype, key
    assert sp.isspmatrix_csc(right["J_regressor"])
    assert right["J_regressor"].shape == (16, 778)
    assert right["bs_style"] == "lbs" and right["bs_type"] == "lrotmin"
    kt = right["kintree_table"]
    assert kt[0, 0] == 4294967295
    assert list(kt[0, 1:]) == [0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
    assert list(kt[1]) == list(range(16))


# -------------------------------------------------------------- topology


def test_topology_is_a_disk_with_the_wrist_ring(right):
    f = right["f"].astype(np.int64)
    assert f.min() == 0 and f.max() == 777
    assert len(np.unique(f)) == 778
    assert (f[:, 0] != f[:, 1]).all() and (f[:, 1] != f[:, 2]).all() and (f[:, 0] != f[:, 2]).all()
    directed = _edges(f)
    # oriented manifold: no directed edge twice, no undirected edge in > 2 faces
    assert len(np.unique(directed, axis=0)) == len(directed)
    und, counts = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert counts.max() == 2
    assert (counts == 1).sum() == 16
    assert 778 - len(und) + len(f) == 1  # Euler characteristic of a disk
    cycles = _boundary_cycle(f)
    assert len(cycles) == 1 and len(cycles[0]) == 16
    cyc = cycles[0]
    # MANO order; the faces run along the ring backwards (ids[i+1] -> ids[i])
    rev = list(WRIST_RING_IDS[::-1])
    k = rev.index(cyc[0])
    assert cyc == rev[k:] + rev[:k]


def test_sealed_mesh_is_a_closed_volume(right):
    trimesh = pytest.importorskip("trimesh")
    v, f = _seal(right["v_template"], right["f"])
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.is_volume
    assert mesh.euler_number == 2
    assert 250e-6 < mesh.volume < 550e-6  # m^3
    # regressed joints lie inside the hand
    assert mesh.contains(right["J"]).all()
    _assert_no_self_intersection(mesh)


def test_real_hand_dimensions(right):
    v, j = right["v_template"], right["J"]
    assert np.linalg.norm(j[0]) < 0.01  # wrist joint at the origin
    hand_length = v[TIP_IDS["middle"], 0] - j[0, 0]
    assert 0.17 < hand_length < 0.195
    palm = v[right["weights"][:, 0] > 0.95]
    assert 0.075 < np.ptp(palm[:, 2]) < 0.1  # palm width
    assert 0.024 < np.ptp(palm[palm[:, 0] > 0.04, 1]) < 0.035  # palm thickness
    # fingers along +x, thumb on +z, palm facing -y (fingers curl towards -y)
    assert all(v[TIP_IDS[n], 0] > 0.14 for n in ("index", "middle", "ring"))
    assert v[TIP_IDS["thumb"], 2] > v[TIP_IDS["index"], 2] + 0.02
    fn = np.cross(*(np.diff(v[right["f"].astype(np.int64)], axis=1).transpose(1, 0, 2)))
    centre = v[right["f"].astype(np.int64)].mean(1)
    palm_side = (centre[:, 0] > 0.03) & (centre[:, 0] < 0.07) & (np.abs(centre[:, 2]) < 0.02)
    normals = fn[palm_side] / np.linalg.norm(fn[palm_side], axis=1, keepdims=True)
    assert (normals[centre[palm_side, 1] < 0, 1] < -0.8).all()


def test_fingertips_are_the_extreme_vertices(right):
    v, j, w = right["v_template"], right["J"], right["weights"]
    owner = w.argmax(1)
    for name, (j1, _, j3) in FINGER_JOINTS.items():
        tip = TIP_IDS[name]
        assert owner[tip] == j3
        direction = (j[j3] - j[j1]) / np.linalg.norm(j[j3] - j[j1])
        members = np.flatnonzero(np.isin(owner, FINGER_JOINTS[name]))
        reach = (v[members] - j[0]) @ direction
        assert members[np.argmax(reach)] == tip, name


# ----------------------------------------------------- regressor & weights


def test_regressor_and_weights(right):
    reg = right["J_regressor"].toarray()
    assert (reg >= 0).all()
    np.testing.assert_allclose(reg.sum(1), 1.0, atol=1e-12)
    assert ((reg > 0).sum(1) <= 30).all()  # a small set of vertices per joint
    np.testing.assert_allclose(reg @ right["v_template"], right["J"], atol=1e-12)
    w = right["weights"]
    assert (w >= 0).all()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-12)
    assert set(np.unique(w.argmax(1))) == set(range(16))  # every bone owns vertices
    # vertices near a finger joint blend both sides, far ones are rigid
    assert (w.max(1) > 0.999).mean() > 0.5


def test_joint_chain_is_anatomical(right):
    j = right["J"]
    for name, (j1, j2, j3) in FINGER_JOINTS.items():
        bones = np.linalg.norm(np.diff(j[[j1, j2, j3]], axis=0), axis=1)
        assert (bones > 0.015).all() and (bones < 0.05).all(), name
    # MCPs of the four fingers across the knuckles, ordered index -> pinky along -z
    mcp_z = j[[1, 4, 10, 7], 2]
    assert (np.diff(mcp_z) < 0).all()


# --------------------------------------------------------- blend shapes


def test_pca_rows_are_orthogonal_with_the_calibrated_norm(right):
    h = right["hands_components"]
    np.testing.assert_allclose(h @ h.T, np.diag(pca_row_norms() ** 2), atol=1e-10)
    assert (pca_row_norms() >= PCA_SCALE).all()
    # the sample coefficients are in the same units: their poses stay within a plausible range
    poses = right["hands_coeffs"] @ h
    assert np.abs(poses).max() < 3.0


def test_blend_shape_magnitudes(right):
    pd = np.linalg.norm(right["posedirs"], axis=1)
    assert 1e-4 < pd.max() <= 2e-3
    sd = right["shapedirs"]
    scale = np.linalg.norm(sd[..., 0], axis=1).max() / np.linalg.norm(
        right["v_template"] - right["J"][0], axis=1).max()
    np.testing.assert_allclose(scale, 0.03, rtol=1e-6)
    assert np.linalg.norm(sd, axis=1).max() < 0.01  # at most 1 cm per unit beta


def test_left_is_the_mirror_of_right(right, left):
    np.testing.assert_array_equal(left["v_template"], right["v_template"] * MIRROR)
    np.testing.assert_array_equal(left["J"], right["J"] * MIRROR)
    np.testing.assert_array_equal(left["f"], right["f"][:, [0, 2, 1]])
    np.testing.assert_array_equal(left["weights"], right["weights"])
    assert (left["J_regressor"] != right["J_regressor"]).nnz == 0
    np.testing.assert_array_equal(left["shapedirs"], right["shapedirs"] * MIRROR[None, :, None])
    aa = np.tile([1.0, -1.0, -1.0], 15)
    np.testing.assert_array_equal(left["hands_components"], right["hands_components"] * aa)
    np.testing.assert_array_equal(left["hands_mean"], right["hands_mean"] * aa)
    trimesh = pytest.importorskip("trimesh")
    v, f = _seal(left["v_template"], left["f"], side="left")
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_volume and mesh.volume > 0


def test_deterministic_for_a_seed():
    a, b, c = build_hand_arrays(seed=5), build_hand_arrays(seed=5), build_hand_arrays(seed=6)
    for key in ("v_template", "f", "weights", "posedirs", "shapedirs", "hands_components", "hands_coeffs"):
        np.testing.assert_array_equal(a[key], b[key])
    np.testing.assert_array_equal(a["v_template"], c["v_template"])
    assert not np.allclose(a["posedirs"], c["posedirs"])
    np.testing.assert_array_equal(a["hands_components"][:10], c["hands_components"][:10])
    np.testing.assert_allclose(
        grasp_pose_coefficients(0.7) @ a["hands_components"][:24],
        grasp_pose_coefficients(0.7) @ c["hands_components"][:24])


# ------------------------------------------------------- smplx forward


def test_smplx_zero_pose_is_the_template(right):
    pytest.importorskip("smplx")
    model = _mano(right, batch=4)
    verts, joints = _forward(model, np.zeros((4, 24)))
    np.testing.assert_allclose(verts, np.broadcast_to(right["v_template"], verts.shape), atol=1e-6)
    np.testing.assert_allclose(joints[0, :16], right["J"], atol=1e-6)


def test_smplx_flexion_closes_the_hand(right):
    pytest.importorskip("smplx")
    model = _mano(right, batch=1)
    rest = right["v_template"]
    pose = np.zeros((1, 24))
    pose[0, 0] = 2.0 / PCA_SCALE  # 2 rad along the flexion synergy
    flexed, _ = _forward(model, pose)
    flexed = flexed[0]
    tips = [TIP_IDS[n] for n in ("index", "middle", "ring", "pinky")]
    move = flexed[tips] - rest[tips]
    assert (np.linalg.norm(move, axis=1) > 0.03).all()
    assert (move[:, 1] < -0.02).all()  # towards the palm side
    # fingertips get closer to the palm centre
    palm_pts = (right["weights"][:, 0] > 0.99) & (rest[:, 1] < -0.01) & (rest[:, 0] > 0.04)
    palm_centre = rest[palm_pts].mean(0)
    assert (np.linalg.norm(flexed[tips] - palm_centre, axis=1)
            < np.linalg.norm(rest[tips] - palm_centre, axis=1) - 0.01).all()
    # no explosion: edges keep their length within a factor 2
    e = _edges(right["f"])
    ratio = (np.linalg.norm(flexed[e[:, 0]] - flexed[e[:, 1]], axis=1)
             / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1))
    assert 0.4 < ratio.min() and ratio.max() < 2.0


def test_grasp_coefficients_wrap_the_cylinder(right):
    pytest.importorskip("smplx")
    model = _mano(right, batch=3)
    closures = [0.0, 0.5, 1.0]
    verts, _ = _forward(model, np.stack([grasp_pose_coefficients(c) for c in closures]))
    np.testing.assert_allclose(verts[0], right["v_template"], atol=1e-6)
    r = GRASP_CYLINDER["radius"]
    cx, cy = GRASP_CYLINDER["axis_xy"]
    gap = np.hypot(verts[..., 0] - cx, verts[..., 1] - cy) - r
    # closure 1: every digit touches the cylinder, nothing sinks in
    owner = right["weights"].argmax(1)
    for name, (_, j2, j3) in FINGER_JOINTS.items():
        distal = np.isin(owner, (j2, j3))
        assert gap[2, distal].min() < 0.004, name
    assert gap[2].min() > -0.005
    # fingertips close monotonically; the thumb ends on the far side of the cylinder
    tips = [TIP_IDS[n] for n in ("index", "middle", "ring", "pinky")]
    assert (gap[0, tips] > gap[1, tips]).all() and (gap[1, tips] > gap[2, tips]).all()
    assert verts[2, TIP_IDS["thumb"], 1] < cy < verts[0, TIP_IDS["thumb"], 1]
    trimesh = pytest.importorskip("trimesh")
    v, f = _seal(verts[2], right["f"])
    _assert_no_self_intersection(trimesh.Trimesh(v, f, process=False))


def test_digit_closures_pose_each_digit_alone(right):
    """24 coefficients of per-digit closures give exactly the 45-D pose with each digit's joints
    at its closure times the power grasp's angles (smplx without PCA), and closing one digit
    leaves the other digits where they were."""
    pytest.importorskip("smplx")
    closures = np.array([0.9, 0.2, 0.5, 0.7, 0.4])  # index, middle, ring, pinky, thumb
    verts, _ = _forward(_mano(right), digit_grasp_coefficients(closures))
    grasp = grasp_pose_coefficients(1.0) @ right["hands_components"][:24]  # axis-angle, 45
    pose = np.zeros(45)
    for c, name in zip(closures, ("index", "middle", "ring", "pinky", "thumb")):
        for j in FINGER_JOINTS[name]:
            pose[3 * (j - 1): 3 * j] = c * grasp[3 * (j - 1): 3 * j]
    ref, _ = _forward(_mano(right, n_comps=45), pose)
    np.testing.assert_allclose(verts, ref, atol=1e-6)
    # only the index closes: the other digits' vertices do not move
    alone, _ = _forward(_mano(right), digit_grasp_coefficients([0.9, 0, 0, 0, 0]))
    owner = right["weights"].argmax(1)
    moved = np.linalg.norm(alone[0] - right["v_template"], axis=1)
    assert np.median(moved[np.isin(owner, FINGER_JOINTS["index"][1:])]) > 0.02
    others = np.isin(owner, FINGER_JOINTS["middle"] + FINGER_JOINTS["ring"] + FINGER_JOINTS["pinky"]
                     + FINGER_JOINTS["thumb"])
    unskinned = right["weights"][:, list(FINGER_JOINTS["index"])].sum(1) == 0
    assert others.sum() > 300 and unskinned[others].mean() > 0.9
    assert moved[others & unskinned].max() < 5e-4  # (pose correctives reach a few mm across a joint)
    with pytest.raises(ValueError, match="cannot express"):
        digit_grasp_coefficients(closures, n_comps=6)


def test_grasp_coefficients_respect_hands_mean(right):
    pytest.importorskip("smplx")
    flat, _ = _forward(_mano(right, flat=True), grasp_pose_coefficients(0.6))
    relative, _ = _forward(_mano(right, flat=False), grasp_pose_coefficients(0.6, flat_hand_mean=False))
    np.testing.assert_allclose(flat, relative, atol=1e-5)


def test_smplx_left_is_the_mirror_of_right(right, left):
    pytest.importorskip("smplx")
    import torch

    rng = np.random.default_rng(1)
    pose = rng.normal(size=(2, 45)) * 0.5
    orient = rng.normal(size=(2, 3)) * 0.5
    betas = rng.normal(size=(2, 10))
    flip = np.array([1.0, -1.0, -1.0])
    vr, _ = _forward(_mano(right, n_comps=45, batch=2, dtype=torch.float64), pose, orient, betas)
    vl, _ = _forward(_mano(left, side="left", n_comps=45, batch=2, dtype=torch.float64),
                     (pose.reshape(2, 15, 3) * flip).reshape(2, 45), orient * flip, betas)
    np.testing.assert_allclose(vl, vr * MIRROR, atol=1e-9)


def test_betas_stay_plausible(right):
    pytest.importorskip("smplx")
    model = _mano(right, batch=20)
    betas = np.zeros((20, 10))
    betas[np.arange(10), np.arange(10)] = 2.0
    betas[10 + np.arange(10), np.arange(10)] = -2.0
    verts, _ = _forward(model, np.zeros((20, 24)), betas=betas)
    disp = np.linalg.norm(verts - right["v_template"], axis=2)
    assert disp.max() < 0.015
    length = verts[:, TIP_IDS["middle"], 0] - right["J"][0, 0]
    assert length[0] > 0.19 and length[10] < 0.175  # beta 0 scales the hand
