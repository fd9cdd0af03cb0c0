"""The synthetic GRAB-layout dataset (hoidata.synth.grab, hoidata.synth.objects).

Everything is checked independently of the generator: files are read with plain
``numpy.load(..., allow_pickle=True)`` / trimesh, hands are posed with MANO from the written
model files (and once with smplx), objects with GRAB's row-vector convention, distances are
brute force.
"""

from __future__ import annotations

import hashlib
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from hoidata.splits import GRAB_TEST_OBJECTS, GRAB_VAL_OBJECTS, grab_split_of
from hoidata.synth import objects as O
from hoidata.synth.grab import write_grab_root

RIGHT = [22] + list(range(41, 56))
LEFT = [21] + list(range(26, 41))
N_BODY = 10475
BODY_PARAMS = {"transl": 3, "global_orient": 3, "body_pose": 63, "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3,
               "left_hand_pose": 24, "right_hand_pose": 24, "fullpose": 165, "expression": 10}
HAND_PARAMS = {"global_orient": 3, "hand_pose": 24, "transl": 3, "fullpose": 45}
TOP_KEYS = {"gender", "sbj_id", "obj_name", "motion_intent", "framerate", "n_frames", "n_comps",
            "body", "lhand", "rhand", "object", "table", "contact"}


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def synth(tmp_path_factory):
    """The default dataset (seed 0) and its summary; progress calls recorded."""
    out = tmp_path_factory.mktemp("synth") / "grab"
    calls = []
    summary = write_grab_root(out, seed=0, progress=lambda d, n: calls.append((d, n)))
    return out, summary, calls


def _load(path: Path) -> dict:
    d = np.load(path, allow_pickle=True)
    return {k: d[k].item() for k in d.files}


def _brute_min(a: np.ndarray, b: np.ndarray) -> float:
    """Smallest distance between the point sets a (N,3) and b (M,3), over all N x M pairs."""
    return float(np.sqrt(cdist(np.asarray(a, np.float64), np.asarray(b, np.float64), "sqeuclidean").min()))


@pytest.fixture(scope="session")
def seqs(synth):
    """Every sequence: raw dict, summary info, object mesh, posed hands (both) in the world."""
    from hoidata.mano import ManoLayer, load_mano

    root, summary, _ = synth
    layers = {s: ManoLayer(load_mano(root / "mano", s)) for s in ("right", "left")}
    out = []
    for info in summary["sequences"]:
        d = _load(root / info["path"])
        mesh = trimesh.load(root / d["object"]["object_mesh"], process=False)
        hands = {}
        for side, key in (("right", "rhand"), ("left", "lhand")):
            p = d[key]["params"]
            tmpl = np.asarray(trimesh.load(root / d[key]["vtemp"], process=False).vertices)
            hands[side], _ = layers[side](p["global_orient"], p["hand_pose"], p["transl"], v_template=tmpl)
        out.append({"d": d, "info": info, "mesh": mesh, "hands": hands, "path": root / info["path"]})
    return out


def _posed_object(d: dict, mesh: trimesh.Trimesh, f: int) -> np.ndarray:
    """GRAB: world = local @ R(global_orient) + transl (row vectors)."""
    R = Rotation.from_rotvec(d["object"]["params"]["global_orient"][f]).as_matrix()
    return np.asarray(mesh.vertices) @ R + d["object"]["params"]["transl"][f]


# --------------------------------------------------------------------------- layout and format


def test_layout_and_names(synth):
    root, summary, _ = synth
    files = sorted((root / "grab").rglob("*.npz"))
    assert len(files) == summary["n_sequences"] == 12
    assert sorted(p.name for p in (root / "grab").iterdir()) == ["s1", "s2"]
    for p in files:
        m = re.fullmatch(r"([a-z]+)_([a-z]+)_(\d+)\.npz", p.name)
        assert m, p.name
        assert m.group(1) in O.OBJECT_NAMES
    for side in ("RIGHT", "LEFT"):
        assert (root / "mano" / f"MANO_{side}.pkl").is_file()
    meshes = root / "tools/object_meshes/contact_meshes"
    assert (meshes / "table.ply").is_file()
    for obj in summary["objects"]:
        assert (meshes / f"{obj}.ply").is_file()
    for s, gender in summary["subjects"].items():
        for suffix in ("", "_rhand", "_lhand"):
            assert (root / "tools/subject_meshes" / gender / f"{s}{suffix}.ply").is_file()
    assert summary["subjects"] == {"s1": "male", "s2": "female"}
    assert summary["n_frames"] == 12 * 480 and summary["seed"] == 0


def test_npz_keys_shapes_dtypes(synth):
    root, summary, _ = synth
    for info in summary["sequences"]:
        path = root / info["path"]
        raw = np.load(path, allow_pickle=True)
        assert set(raw.files) == TOP_KEYS
        assert all(raw[k].shape == () for k in raw.files)  # 0-d arrays, as GRAB
        d = {k: raw[k].item() for k in raw.files}
        T = d["n_frames"]
        assert isinstance(T, int) and T == 480 == info["frames"]
        assert d["framerate"] == 120.0 and d["n_comps"] == 24
        assert d["sbj_id"] == path.parent.name
        assert d["obj_name"] == path.name.split("_")[0]
        assert d["motion_intent"] == path.stem.split("_")[1]
        assert d["gender"] in ("male", "female")
        g, s = d["gender"], d["sbj_id"]
        assert d["body"]["vtemp"] == f"tools/subject_meshes/{g}/{s}.ply"
        assert d["rhand"]["vtemp"] == f"tools/subject_meshes/{g}/{s}_rhand.ply"
        assert d["lhand"]["vtemp"] == f"tools/subject_meshes/{g}/{s}_lhand.ply"
        assert d["object"]["object_mesh"] == f"tools/object_meshes/contact_meshes/{d['obj_name']}.ply"
        assert d["table"]["table_mesh"] == "tools/object_meshes/contact_meshes/table.ply"
        for rel in (d["body"]["vtemp"], d["rhand"]["vtemp"], d["lhand"]["vtemp"], d["object"]["object_mesh"],
                    d["table"]["table_mesh"]):
            assert (root / rel).is_file(), rel
        assert set(d["body"]["params"]) == set(BODY_PARAMS)
        for k, n in BODY_PARAMS.items():
            a = d["body"]["params"][k]
            assert a.shape == (T, n) and a.dtype == np.float64, k
        for hand in ("rhand", "lhand"):
            assert set(d[hand]["params"]) == set(HAND_PARAMS)
            for k, n in HAND_PARAMS.items():
                a = d[hand]["params"][k]
                assert a.shape == (T, n) and a.dtype == np.float64 and np.isfinite(a).all(), (hand, k)
        for k in ("object", "table"):
            assert set(d[k]["params"]) == {"global_orient", "transl"}
            for a in d[k]["params"].values():
                assert a.shape == (T, 3) and a.dtype == np.float64
        mesh = trimesh.load(root / d["object"]["object_mesh"], process=False)
        c = d["contact"]
        assert set(c) == {"body", "object"}
        assert c["object"].shape == (T, len(mesh.vertices)) and c["object"].dtype.kind in "iu"
        assert c["body"].shape == (T, N_BODY) and c["body"].dtype.kind in "iu"


def test_zip_entries_have_fixed_timestamps(synth):
    root, summary, _ = synth
    with zipfile.ZipFile(root / summary["sequences"][0]["path"]) as zf:
        infos = zf.infolist()
    assert [i.filename for i in infos][:3] == ["gender.npy", "sbj_id.npy", "obj_name.npy"]
    assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in infos)
    assert all(i.compress_type == zipfile.ZIP_DEFLATED for i in infos)


def test_meshes(synth):
    from hoidata.mano import load_mano

    root, summary, _ = synth
    faces = {s: load_mano(root / "mano", s).faces for s in ("right", "left")}
    for s, gender in summary["subjects"].items():
        folder = root / "tools/subject_meshes" / gender
        body = trimesh.load(folder / f"{s}.ply", process=False)
        assert len(body.vertices) == N_BODY and body.is_watertight
        for side, suffix in (("right", "rhand"), ("left", "lhand")):
            hand = trimesh.load(folder / f"{s}_{suffix}.ply", process=False)
            assert hand.vertices.shape == (778, 3)
            np.testing.assert_array_equal(hand.faces, faces[side])
    # subjects differ in shape by a few per cent
    r1 = trimesh.load(root / "tools/subject_meshes/male/s1_rhand.ply", process=False).vertices
    r2 = trimesh.load(root / "tools/subject_meshes/female/s2_rhand.ply", process=False).vertices
    l1 = trimesh.load(root / "tools/subject_meshes/male/s1_lhand.ply", process=False).vertices
    size = lambda v: np.linalg.norm(v - v.mean(0), axis=1).mean()  # noqa: E731
    assert 0.002 < abs(size(r1) / size(r2) - 1) < 0.15
    np.testing.assert_allclose(l1 * [-1, 1, 1], r1, atol=1e-6)  # the left hand mirrors the right
    table = trimesh.load(root / "tools/object_meshes/contact_meshes/table.ply", process=False)
    assert table.is_watertight and abs(table.vertices[:, 2].max()) < 1e-6
    for obj in summary["objects"]:
        m = trimesh.load(root / f"tools/object_meshes/contact_meshes/{obj}.ply", process=False)
        assert 1000 <= len(m.vertices) <= 4000 and m.is_watertight
        # the file is what objects.object_mesh builds, and loading with processing keeps it
        ref = O.object_mesh(obj)
        np.testing.assert_array_equal(np.asarray(m.vertices), np.asarray(ref.vertices))
        assert len(trimesh.load(root / f"tools/object_meshes/contact_meshes/{obj}.ply").vertices) == len(ref.vertices)


def test_mano_files_hold_the_synthetic_model(synth):
    from hoidata.mano import load_mano
    from hoidata.synth.hand_model import build_hand_arrays

    root, _, _ = synth
    for side in ("right", "left"):
        model = load_mano(root / "mano", side)
        ref = build_hand_arrays(side, 0)
        np.testing.assert_allclose(model.arrays["v_template"], ref["v_template"])
        np.testing.assert_allclose(model.arrays["hands_components"], ref["hands_components"])


def test_fullpose_consistent_with_pca(seqs, synth):
    from hoidata.mano import load_mano

    root = synth[0]
    comps = {s: np.asarray(load_mano(root / "mano", s).arrays["hands_components"])[:24] for s in ("right", "left")}
    for s in seqs:
        d = s["d"]
        for side, key in (("right", "rhand"), ("left", "lhand")):
            p = d[key]["params"]
            np.testing.assert_allclose(p["fullpose"], p["hand_pose"] @ comps[side], atol=1e-10)
        b = d["body"]["params"]
        np.testing.assert_array_equal(b["right_hand_pose"], d["rhand"]["params"]["hand_pose"])
        np.testing.assert_array_equal(b["left_hand_pose"], d["lhand"]["params"]["hand_pose"])
        np.testing.assert_array_equal(b["fullpose"][:, 75:120], d["lhand"]["params"]["fullpose"])
        np.testing.assert_array_equal(b["fullpose"][:, 120:], d["rhand"]["params"]["fullpose"])
        np.testing.assert_array_equal(b["fullpose"][:, :3], b["global_orient"])


# --------------------------------------------------------------------------- motion


def test_grasp_is_near_the_surface_and_starts_far_smplx(grab_root, smplx_layers):
    """Independent of hoi's MANO: smplx forward of both hands of the first s1 sequence of the
    `hoi synth grab` root, distance to the posed mesh vertices (KD-tree)."""
    from scipy.spatial import cKDTree

    from helpers import raw_sequence, smplx_forward

    f = sorted((grab_root / "grab" / "s1").glob("*.npz"))[0]
    raw = raw_sequence(grab_root, f"s1/{f.stem}")
    mesh = trimesh.load(grab_root / raw["object"]["object_mesh"], process=False)
    T = int(raw["n_frames"])
    best = None
    for hand, key in (("right", "rhand"), ("left", "lhand")):
        p = raw[key]["params"]
        frames = np.arange(0, T, 8)
        v, _ = smplx_forward(smplx_layers[hand], grab_root / raw[key]["vtemp"], p["global_orient"][frames],
                             p["hand_pose"][frames], p["transl"][frames])
        R = Rotation.from_rotvec(raw["object"]["params"]["global_orient"][frames]).as_matrix()
        posed = np.einsum("pi,nij->npj", np.asarray(mesh.vertices), R) + raw["object"]["params"]["transl"][frames][:, None]
        d = np.array([cKDTree(posed[i]).query(v[i])[0].min() for i in range(len(frames))])
        if best is None or d.min() < best.min():
            best = d
    assert best.min() < 0.008  # the active hand grasps: a vertex within a few mm of the surface
    assert best[0] > 0.2       # and it started far from the object


def test_start_far_and_grasp_close(seqs):
    for s in seqs:
        d, info, hand = s["d"], s["info"], s["hands"][s["info"]["hand"]]
        assert _brute_min(hand[0], _posed_object(d, s["mesh"], 0)) >= 0.30, info["name"]
        g0, g1 = info["grasp"]
        assert g1 - g0 > 0.4 * d["n_frames"]
        for f in np.linspace(g0, g1 - 1, 12).round().astype(int):
            dist = _brute_min(hand[f], _posed_object(d, s["mesh"], f))
            assert dist <= 0.0055, (info["name"], f, dist)


def test_object_rests_on_table_then_moves_with_the_hand(seqs):
    for s in seqs:
        d, info = s["d"], s["info"]
        g0, g1 = info["grasp"]
        table_z = d["table"]["params"]["transl"][:, 2]
        assert np.ptp(table_z) == 0 and 0.7 <= table_z[0] <= 0.8
        tr = d["object"]["params"]["transl"]
        go = d["object"]["params"]["global_orient"]
        assert np.ptp(tr[:g0], axis=0).max() == 0 and np.ptp(go[:g0], axis=0).max() == 0  # at rest
        for f in (0, g1, d["n_frames"] - 1):
            low = _posed_object(d, s["mesh"], f)[:, 2].min()
            assert abs(low - table_z[0]) < 2e-4, (info["name"], f)
        assert tr[:, 2].max() - tr[0, 2] > 0.1  # lifted
        # rigid hold: hand vertices are fixed in the object frame
        hand = s["hands"][info["hand"]]
        rel = []
        for f in (g0 + 5, (g0 + g1) // 2, g1 - 5):
            R = Rotation.from_rotvec(go[f]).as_matrix()
            rel.append((hand[f] - tr[f]) @ R.T)  # back to the object's local frame
        np.testing.assert_allclose(rel[0], rel[1], atol=2e-4)
        np.testing.assert_allclose(rel[0], rel[2], atol=2e-4)


def test_other_hand_stays_away(seqs):
    n_bimanual = 0
    for s in seqs:
        d, info = s["d"], s["info"]
        other = "left" if info["hand"] == "right" else "right"
        T = d["n_frames"]
        frames = np.arange(0, T, 16)
        if info["bimanual"]:
            n_bimanual += 1
            w0, w1 = info["touch_window"]
            frames = frames[(frames < w0) | (frames > w1)]
        for f in frames:
            assert _brute_min(s["hands"][other][f], _posed_object(d, s["mesh"], f)) > 0.2, (info["name"], f)
    assert n_bimanual >= 1


def test_active_hand_per_sequence(seqs):
    hands = [s["info"]["hand"] for s in seqs]
    assert hands.count("left") == 3 and hands.count("right") == 9
    for s in seqs:
        c = s["d"]["contact"]["object"]
        ids = RIGHT if s["info"]["hand"] == "right" else LEFT
        assert np.isin(c, ids).any(axis=1).sum() > 0.4 * len(c)


def test_enough_frames_for_windows(seqs):
    """Every 4th frame, wrist within 15 cm of the object, other hand not touching: >= 30 in a row."""
    from hoidata.mano import wrist_centre

    for s in seqs:
        d, info = s["d"], s["info"]
        hand = info["hand"]
        other_ids = LEFT if hand == "right" else RIGHT
        wc = wrist_centre(s["hands"][hand])
        keep = []
        for f in range(0, d["n_frames"], 4):
            obj = _posed_object(d, s["mesh"], f)
            near = np.sqrt(((obj - wc[f]) ** 2).sum(1).min()) <= 0.15
            keep.append(near and not np.isin(d["contact"]["object"][f], other_ids).any())
        runs, cur = [], 0
        for k in keep:
            cur = cur + 1 if k else 0
            runs.append(cur)
        assert max(runs) >= 30, (info["name"], max(runs))


# --------------------------------------------------------------------------- contacts


def test_contact_labels(seqs):
    for s in seqs:
        d, info = s["d"], s["info"]
        c, body = d["contact"]["object"], d["contact"]["body"]
        assert set(np.unique(c)) <= {0, *RIGHT, *LEFT}
        assert set(np.unique(body)) <= {0, *RIGHT, *LEFT}
        act, oth = (RIGHT, LEFT) if info["hand"] == "right" else (LEFT, RIGHT)
        g0, g1 = info["grasp"]
        assert np.isin(c[g0:g1], act).any(axis=1).all(), info["name"]  # labels all through the grasp
        assert not np.isin(c[:g0 - 40], act).any()  # none while the hand is far
        other_touch = np.isin(c, oth).any(axis=1)
        if info["bimanual"]:
            t0, t1 = info["touch"]
            assert other_touch[t0:t1].all()
            w0, w1 = info["touch_window"]
            assert not other_touch[:w0].any() and not other_touch[w1 + 1:].any()
        else:
            assert not other_touch.any()
        # the body marks the labels that touch the object
        touching = (c > 0).any(axis=1)
        assert ((body > 0).any(axis=1) == touching).all()
        f = (g0 + g1) // 2
        assert set(np.unique(body[f])) - {0} == set(np.unique(c[f])) - {0}


def test_contact_labels_match_the_nearest_hand_part(seqs, synth):
    """Labelled object vertices have a hand vertex within 5 mm whose part gives the label."""
    from hoidata.mano import load_mano

    root = synth[0]
    part = {s: np.asarray(load_mano(root / "mano", s).arrays["weights"]).argmax(1) for s in ("right", "left")}
    agree = total = 0
    for s in seqs[:6]:
        d, info = s["d"], s["info"]
        side = info["hand"]
        f = (info["grasp"][0] + info["grasp"][1]) // 2
        obj = _posed_object(d, s["mesh"], f)
        lab = d["contact"]["object"][f]
        ids = np.flatnonzero(lab)
        assert len(ids) >= 3, info["name"]
        d2 = ((obj[ids, None, :] - s["hands"][side][f][None]) ** 2).sum(-1)
        nearest = d2.argmin(1)
        assert np.sqrt(d2.min(1)).max() <= 0.0052
        p = part[side][nearest]
        expect = np.where(p == 0, 22 if side == "right" else 21, (40 if side == "right" else 25) + p)
        agree += int((expect == lab[ids]).sum())
        total += len(ids)
    assert agree >= 0.95 * total


def test_grasps_rest_on_fingertip_pads(seqs, synth):
    """At mid-grasp the active hand touches the object (|signed distance| <= 2 mm, trimesh's
    closest points on the object mesh) with the pads of its distal phalanges, not only with a
    vertex or two of the middle phalanges."""
    from hoidata.mano import load_mano

    root = synth[0]
    part = {s: np.asarray(load_mano(root / "mano", s).arrays["weights"]).argmax(1) for s in ("right", "left")}
    distal_joints = [3, 6, 9, 12, 15]
    n_touch, n_distal, digits = [], [], []  # per sequence: vertices touching, of them on pads, digits
    for s in seqs:
        d, info = s["d"], s["info"]
        side = info["hand"]
        f = (info["grasp"][0] + info["grasp"][1]) // 2
        R = Rotation.from_rotvec(d["object"]["params"]["global_orient"][f]).as_matrix()
        local = (s["hands"][side][f] - d["object"]["params"]["transl"][f]) @ R.T  # into the mesh's frame
        _, dist, _ = trimesh.proximity.closest_point(s["mesh"], local)
        touch = dist <= 0.002
        pads = np.isin(part[side], distal_joints)
        n_touch.append(int(touch.sum()))
        n_distal.append(int((touch & pads).sum()))
        digits.append(len(np.unique(part[side][touch & pads])))
    n_touch, n_distal, digits = map(np.array, (n_touch, n_distal, digits))
    assert n_distal.sum() >= 0.4 * n_touch.sum(), (n_touch, n_distal)
    side = np.array([s["info"]["mode"] == "side" for s in seqs])  # wrapping grasps (top ones rest flat)
    assert side.sum() >= 4 and (digits[side] >= 2).mean() >= 0.6, (digits, side)
    # contact patches, not a vertex or two: on average. (Per sequence the counts follow the grasp
    # search to the last bit of its floats, which differs between CPUs' vector units: on one
    # machine the median of these 12 is 5.5, on another 6 or more.)
    assert n_touch.mean() >= 6, n_touch


def test_splits_all_represented(synth):
    _, summary, _ = synth
    splits = summary["splits"]
    assert len(splits["train"]) >= 3 and len(splits["test"]) >= 2 and len(splits["val"]) >= 1
    for info in summary["sequences"]:
        assert info["split"] == grab_split_of(info["object"])
        assert info["name"] in splits[info["split"]]


def test_progress_called_per_sequence(synth):
    _, summary, calls = synth
    n = summary["n_sequences"]
    assert calls == [(i, n) for i in range(1, n + 1)]


# --------------------------------------------------------------------------- determinism


def _digests(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_data(tmp_path, monkeypatch):
    """`hoi synth grab` with one seed twice (an absolute OUT, then a relative one): the same
    files, byte for byte (hoi-synthetic.json included); another seed: no sequence file in
    common, another hand model."""
    from click.testing import CliRunner

    from cli import cli

    monkeypatch.chdir(tmp_path)
    for out, seed in ((str(tmp_path / "a"), 5), ("b", 5), (str(tmp_path / "c"), 6)):
        r = CliRunner().invoke(cli, ["synth", "grab", out, "--subjects", "1",
                                     "--sequences-per-subject", "3", "--frames", "240", "--seed", str(seed)])
        assert r.exit_code == 0, r.output
    a, b, c = (_digests(tmp_path / n) for n in "abc")
    assert a == b and "hoi-synthetic.json" in a
    seq_a = {k: v for k, v in a.items() if k.startswith("grab/")}
    seq_c = {k: v for k, v in c.items() if k.startswith("grab/")}
    assert len(seq_c) == 3 and not set(seq_a.values()) & set(seq_c.values())
    assert a["mano/MANO_RIGHT.pkl"] != c["mano/MANO_RIGHT.pkl"]
    assert all(_load(tmp_path / "c" / k)["n_frames"] == 240 for k in seq_c)


def test_rewrite_removes_stale_sequences_and_refuses_foreign_roots(tmp_path):
    out = tmp_path / "root"
    write_grab_root(out, subjects=2, sequences_per_subject=2, frames=240)
    assert len(list((out / "grab").rglob("*.npz"))) == 4
    s = write_grab_root(out, subjects=1, sequences_per_subject=1, frames=240)
    assert sorted(str(p.relative_to(out)) for p in (out / "grab").rglob("*.npz")) == [s["sequences"][0]["path"]]
    assert sorted(p.name for p in (out / "grab").iterdir()) == ["s1"]
    foreign = tmp_path / "real"
    (foreign / "grab" / "s1").mkdir(parents=True)
    (foreign / "grab" / "s1" / "mug_drink_1.npz").write_bytes(b"not ours")
    with pytest.raises(FileExistsError):
        write_grab_root(foreign, subjects=1, sequences_per_subject=1, frames=240)
    assert (foreign / "grab" / "s1" / "mug_drink_1.npz").read_bytes() == b"not ours"


# --------------------------------------------------------------------------- objects module


def test_object_meshes_all_build():
    assert len(O.OBJECT_NAMES) == 51 and len(set(O.OBJECT_NAMES)) == 51
    assert set(GRAB_TEST_OBJECTS) == {"mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste"}
    assert set(GRAB_VAL_OBJECTS) == {"apple", "toothbrush", "elephant", "hand"}
    assert set(GRAB_TEST_OBJECTS + GRAB_VAL_OBJECTS) < set(O.OBJECT_NAMES)
    for name in O.OBJECT_NAMES:
        m = O.object_mesh(name)
        assert 1000 <= len(m.vertices) <= 4000, name
        assert m.is_watertight and m.is_winding_consistent, name
        assert all(part.volume > 0 for part in m.split(only_watertight=False)), name
        ext = m.extents
        assert 0.005 <= ext.min() and ext.max() <= 0.45, (name, ext)
        np.testing.assert_allclose((m.bounds[0] + m.bounds[1]) / 2, 0, atol=1e-6)
    mug = O.object_mesh("mug").extents
    assert 0.075 <= mug[1] <= 0.085 and 0.095 <= mug[2] <= 0.105  # 8 cm wide, 10 cm tall
    assert 0.17 <= O.object_mesh("wineglass").extents[2] <= 0.21
    assert O.object_mesh("fryingpan").extents[0] > 0.3


def test_full_size_meshes():
    for name in ("mug", "binoculars", "apple"):
        m = O.object_mesh(name, full_size=True)
        assert 20000 <= len(m.vertices) <= 50000 and m.is_watertight


def test_full_size_sequence(tmp_path):
    s = write_grab_root(tmp_path / "full", subjects=1, sequences_per_subject=1, full_size=True, seed=2)
    assert s["n_sequences"] == 1 and s["full_size"]
    info = s["sequences"][0]
    assert 491 <= info["frames"] <= 4460
    d = _load(tmp_path / "full" / info["path"])
    assert d["n_frames"] == info["frames"]
    V = d["contact"]["object"].shape[1]
    assert 20000 <= V <= 50000
