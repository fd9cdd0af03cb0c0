"""The synthetic GRAB root has GRAB's real layout, loads with plain numpy, and is seeded."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

from cli import cli

KEYS = {"gender", "sbj_id", "obj_name", "motion_intent", "framerate", "n_frames", "n_comps", "body", "lhand",
        "rhand", "object", "table", "contact"}
BODY_PARAMS = {"transl": 3, "global_orient": 3, "body_pose": 63, "jaw_pose": 3, "leye_pose": 3, "reye_pose": 3,
               "left_hand_pose": 24, "right_hand_pose": 24, "fullpose": 165, "expression": 10}
HAND_PARAMS = {"global_orient": 3, "hand_pose": 24, "transl": 3, "fullpose": 45}


def _digest(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_keys_shapes_and_paths(grab_root):
    files = sorted((grab_root / "grab").glob("s*/*.npz"))
    assert len(files) == 12 and {f.parent.name for f in files} == {"s1", "s2"}
    objects = set()
    for f in files:
        d = np.load(f, allow_pickle=True)
        assert set(d.files) == KEYS
        item = {k: d[k].item() for k in d.files}  # GRAB: every value is a 0-d array
        T = int(item["n_frames"])
        assert float(item["framerate"]) == 120.0 and int(item["n_comps"]) == 24
        assert f.name.split("_")[0] == item["obj_name"]
        objects.add(item["obj_name"])
        for k, n in BODY_PARAMS.items():
            assert item["body"]["params"][k].shape == (T, n), k
        for hand in ("lhand", "rhand"):
            for k, n in HAND_PARAMS.items():
                assert item[hand]["params"][k].shape == (T, n), (hand, k)
            assert item[hand]["vtemp"] == f"tools/subject_meshes/{item['gender']}/{item['sbj_id']}_{hand}.ply"
            v = trimesh.load(grab_root / item[hand]["vtemp"], process=False).vertices
            assert v.shape == (778, 3)
        assert item["object"]["object_mesh"] == f"tools/object_meshes/contact_meshes/{item['obj_name']}.ply"
        assert item["table"]["table_mesh"] == "tools/object_meshes/contact_meshes/table.ply"
        for rel in (item["object"]["object_mesh"], item["table"]["table_mesh"], item["body"]["vtemp"]):
            assert (grab_root / rel).is_file(), rel
        mesh = trimesh.load(grab_root / item["object"]["object_mesh"], process=False)
        assert item["contact"]["object"].shape == (T, len(mesh.vertices))
        assert item["contact"]["body"].shape == (T, 10475)
        labels = set(np.unique(item["contact"]["object"]).tolist())
        assert labels <= {0, 21, 22} | set(range(26, 56)) and len(labels) > 1
    # every split of the default (TOCH) split has objects
    assert objects & {"mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste"}
    assert objects & {"apple", "toothbrush", "elephant", "hand"}
    assert (grab_root / "mano" / "MANO_RIGHT.pkl").is_file() and (grab_root / "mano" / "MANO_LEFT.pkl").is_file()


def test_grasp_is_near_the_surface_and_starts_far(grab_root, smplx_layers):
    """Independent check: smplx forward of the active hand, distance to the posed mesh vertices."""
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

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


def test_same_seed_same_bytes_other_seed_other_data(tmp_path):
    runner = CliRunner()
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        r = runner.invoke(cli, ["synth", "grab", str(tmp_path / name), "--subjects", "1",
                                "--sequences-per-subject", "2", "--frames", "240", "--seed", str(seed)])
        assert r.exit_code == 0, r.output
    a, b, c = (_digest(tmp_path / n) for n in "abc")
    assert a == b
    assert a != c  # another seed: other objects, motions and files
