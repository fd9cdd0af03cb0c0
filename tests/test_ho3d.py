"""HO3D: the synthetic root (hoidata.synth.ho3d) and the reader (hoidata.ho3d), checked against
independent computations (plain pickle, scipy, trimesh, smplx built directly)."""

from __future__ import annotations

import hashlib
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hoidata.errors import InputError
from hoidata.ho3d import (HO3D_GLOBALS, find_ho3d_root, ho3d_to_store_pose, load_ycb_model,
                          read_frame_list, read_ho3d_sequence)
from hoidata.synth.ho3d import write_ho3d_root

FRAMES = 40
TRAIN_KEYS = ["handPose", "handTrans", "handBeta", "handJoints3D", "objRot", "objTrans", "objName",
              "objLabel", "camMat", "objCorners3DRest", "objCorners3D"]
EVAL_KEYS = ["handJoints3D", "handBoundingBox", "objRot", "objTrans", "objName", "objLabel", "camMat",
             "objCorners3D", "objCorners3DRest"]


@pytest.fixture(scope="module")
def ho3d(tmp_path_factory):
    out = tmp_path_factory.mktemp("ho3d") / "HO3D_v3"
    summary = write_ho3d_root(out, sequences=2, frames=FRAMES, seed=0)
    return out, summary


def _raw(path: Path) -> dict:
    with open(path, "rb") as fh:
        return pickle.load(fh)  # our own generated files: plain pickle as an independent reader


def _digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_keys_and_types(ho3d):
    root, s = ho3d
    assert find_ho3d_root(root) == root and find_ho3d_root(root.parent) == root
    assert len(s["train"]) == 2 and len(s["evaluation"]) == 1
    for seq, info in s["train"].items():
        files = sorted((root / "train" / seq / "meta").glob("*.pkl"))
        assert [p.name for p in files] == [f"{i:04d}.pkl" for i in range(FRAMES)]
        meta = _raw(files[0 if 0 not in info["unannotated"] else 1])
        assert list(meta) == TRAIN_KEYS
        for key, shape in [("handPose", (48,)), ("handTrans", (3,)), ("handBeta", (10,)), ("handJoints3D", (21, 3)),
                           ("objRot", (3, 1)), ("objTrans", (3,)), ("camMat", (3, 3)),
                           ("objCorners3DRest", (8, 3)), ("objCorners3D", (8, 3))]:
            assert isinstance(meta[key], np.ndarray) and meta[key].shape == shape and meta[key].dtype == np.float64, key
        assert isinstance(meta["objName"], str) and meta["objName"] == info["obj_name"]
        assert type(meta["objLabel"]) is int
        assert -0.85 < meta["objTrans"][2] < -0.5  # OpenGL camera frame: in front = z < 0
        assert (root / "models" / meta["objName"] / "textured_simple.obj").is_file()
        # corners: rest box of the model, posed with the column convention
        v, _ = load_ycb_model(root / "models", meta["objName"])
        np.testing.assert_allclose(meta["objCorners3DRest"].min(0), v.min(0), atol=1e-9)
        R = Rotation.from_rotvec(meta["objRot"].ravel()).as_matrix()
        np.testing.assert_allclose(meta["objCorners3D"], meta["objCorners3DRest"] @ R.T + meta["objTrans"], atol=1e-12)
    (seq,) = s["evaluation"]
    meta = _raw(root / "evaluation" / seq / "meta" / "0000.pkl")
    assert sorted(meta) == sorted(EVAL_KEYS)
    assert meta["handJoints3D"].shape == (3,) and meta["handBoundingBox"].shape == (4,)
    u0, v0, u1, v1 = meta["handBoundingBox"]
    assert u0 < u1 and v0 < v1
    ev = read_frame_list(root, "evaluation")
    assert ev == {seq: list(range(FRAMES))}
    es = read_ho3d_sequence(root, seq, ev[seq], split="evaluation")
    assert es.hand_pose is None and len(es) == FRAMES
    np.testing.assert_array_equal(es.hand_root[0], meta["handJoints3D"])


def test_frame_list_and_unannotated(ho3d):
    root, s = ho3d
    lists = read_frame_list(root)
    assert sorted(lists) == sorted(s["train"])
    for seq, info in s["train"].items():
        unann, unlisted = set(info["unannotated"]), set(info["unlisted"])
        assert unann and len(unlisted) == 2
        for i in unann:
            m = _raw(root / "train" / seq / "meta" / f"{i:04d}.pkl")
            assert all(m[k] is None for k in ("handPose", "handTrans", "handBeta", "handJoints3D"))
            assert m["objTrans"].shape == (3,)
        assert lists[seq] == [i for i in range(FRAMES) if i not in unann | unlisted]
        # the list is respected: unlisted frames are not read
        sq = read_ho3d_sequence(root, seq, lists[seq])
        assert sq.n_unannotated == 0 and not set(sq.frame_ids.tolist()) & (unann | unlisted)
        assert len(sq) == len(lists[seq]) and sq.hand_pose.shape == (len(sq), 45)
        # None frames are skipped and counted
        full = read_ho3d_sequence(root, seq, range(FRAMES))
        assert full.n_unannotated == len(unann) and full.unannotated_ids == sorted(unann)
        assert full.frame_ids.tolist() == [i for i in range(FRAMES) if i not in unann]
        assert full.obj_name == info["obj_name"] and full.cam_mat.shape == (3, 3)
        for arr, shape in [(full.global_orient, (3,)), (full.transl, (3,)), (full.betas, (10,)),
                           (full.obj_rot, (3, 3)), (full.obj_trans, (3,))]:
            assert arr.shape == (len(full),) + shape
        m = _raw(root / "train" / seq / "meta" / f"{int(full.frame_ids[3]):04d}.pkl")
        np.testing.assert_array_equal(full.global_orient[3], m["handPose"][:3])
        np.testing.assert_array_equal(full.hand_pose[3], m["handPose"][3:])


def test_missing_listed_frame(ho3d, tmp_path):
    root, s = ho3d
    copy = tmp_path / "r"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("models", "mano"))
    seq = sorted(s["train"])[0]
    lines = (copy / "train.txt").read_text().splitlines()
    gone = lines[5]
    (copy / "train" / (gone + ".pkl").replace("/", "/meta/")).unlink()
    with pytest.raises(InputError) as e:
        read_frame_list(copy)
    assert e.value.path.endswith("train.txt") and e.value.field == "line 6" and gone.split("/")[0] == seq


def test_object_pose_convention(ho3d):
    root, s = ho3d
    seq = sorted(s["train"])[1]
    ids = read_frame_list(root)[seq]
    sq = read_ho3d_sequence(root, seq, ids)
    v, f = load_ycb_model(root / "models", sq.obj_name)
    assert v.dtype == np.float64 and f.dtype == np.int64 and f.shape[1] == 3
    R_row, t = ho3d_to_store_pose(sq.obj_rot, sq.obj_trans)
    for k in (0, len(ids) // 2, len(ids) - 1):
        m = _raw(root / "train" / seq / "meta" / f"{ids[k]:04d}.pkl")
        R = Rotation.from_rotvec(m["objRot"].ravel()).as_matrix()
        expected = (R @ v.T).T + m["objTrans"]          # HO3D: v = R v_model + t (column vectors)
        np.testing.assert_allclose(v @ R_row[k] + t[k], expected, atol=1e-12)
        np.testing.assert_allclose(sq.obj_rot[k], R, atol=1e-12)
        assert np.all(expected[:, 2] < 0)
    with pytest.raises(InputError):
        load_ycb_model(root / "models", "999_nothing")


def test_joints_match_direct_smplx(ho3d):
    import smplx
    import torch
    from smplx.utils import Struct

    from hoidata.synth.hand_model import build_hand_arrays

    root, s = ho3d
    arr = build_hand_arrays("right")
    arr["shapedirs"] = np.asarray(arr["shapedirs"])
    layer = smplx.MANO("unused", data_struct=Struct(**arr), use_pca=False, flat_hand_mean=True, batch_size=1)
    seq = sorted(s["train"])[0]
    ids = read_frame_list(root)[seq]
    for i in (ids[0], ids[len(ids) // 2], ids[-1]):
        m = _raw(root / "train" / seq / "meta" / f"{i:04d}.pkl")
        t = lambda a: torch.tensor(np.asarray(a, np.float32)[None])  # noqa: E731
        with torch.no_grad():
            out = layer(global_orient=t(m["handPose"][:3]), hand_pose=t(m["handPose"][3:]),
                        transl=t(m["handTrans"]), betas=t(m["handBeta"]))
        np.testing.assert_allclose(m["handJoints3D"][:16], out.joints[0].numpy(), atol=2e-6)
    # the approach starts far from the object and the hand ends in contact
    first = _raw(root / "train" / seq / "meta" / f"{ids[0]:04d}.pkl")
    v, _ = load_ycb_model(root / "models", first["objName"])
    R = Rotation.from_rotvec(first["objRot"].ravel()).as_matrix()
    obj = v @ R.T + first["objTrans"]
    d0 = np.linalg.norm(first["handJoints3D"][:, None] - obj[None], axis=2).min()
    assert d0 > 0.3


class _Evil:
    def __init__(self, cmd):
        self.cmd = cmd

    def __reduce__(self):
        return (os.system, (self.cmd,))


def test_restricted_unpickler_refuses_foreign_class(ho3d, tmp_path):
    root, s = ho3d
    assert ("os", "system") not in HO3D_GLOBALS and ("posix", "system") not in HO3D_GLOBALS
    copy = tmp_path / "r"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("models", "mano"))
    seq = sorted(s["train"])[0]
    ids = read_frame_list(copy)[seq]
    target = copy / "train" / seq / "meta" / f"{ids[0]:04d}.pkl"
    marker = tmp_path / "pwned"
    meta = _raw(target)
    meta["objTrans"] = _Evil(f"touch {marker}")
    target.write_bytes(pickle.dumps(meta, protocol=2))
    with pytest.raises(InputError) as e:
        read_ho3d_sequence(copy, seq, ids[:3])
    assert e.value.path == str(target) and "system" in str(e.value)
    assert not marker.exists()


def test_bad_field_shape_names_field(ho3d, tmp_path):
    root, s = ho3d
    copy = tmp_path / "r"
    shutil.copytree(root, copy, ignore=shutil.ignore_patterns("models", "mano"))
    seq = sorted(s["train"])[0]
    ids = read_frame_list(copy)[seq]
    target = copy / "train" / seq / "meta" / f"{ids[1]:04d}.pkl"
    meta = _raw(target)
    meta["objRot"] = np.zeros((3, 3))
    target.write_bytes(pickle.dumps(meta, protocol=2))
    with pytest.raises(InputError) as e:
        read_ho3d_sequence(copy, seq, ids[:3])
    assert e.value.field == "objRot" and e.value.path == str(target)
    meta["objRot"] = np.zeros((3, 1))
    meta["handTrans"] = np.array([0.0, np.nan, 0.0])
    target.write_bytes(pickle.dumps(meta, protocol=2))
    with pytest.raises(InputError) as e:
        read_ho3d_sequence(copy, seq, ids[:3])
    assert e.value.field == "handTrans"
    meta["handTrans"] = np.zeros(3)
    meta["objName"] = "025_mug" if meta["objName"] != "025_mug" else "011_banana"
    target.write_bytes(pickle.dumps(meta, protocol=2))
    with pytest.raises(InputError) as e:
        read_ho3d_sequence(copy, seq, ids[:3])
    assert e.value.field == "objName"


def test_same_seed_same_bytes(ho3d, tmp_path):
    root, _ = ho3d
    again = tmp_path / "HO3D_v3"
    write_ho3d_root(again, sequences=2, frames=FRAMES, seed=0)
    assert _digest(again) == _digest(root)
    other = tmp_path / "other"
    write_ho3d_root(other, sequences=1, frames=20, seed=1)
    assert (other / "train.txt").read_text() != (root / "train.txt").read_text()
