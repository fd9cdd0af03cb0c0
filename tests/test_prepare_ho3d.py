"""`hoi prepare ho3d` on the synthetic HO3D root, against independent computations."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest
import torch
import zarr
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cli import cli
from hoidata.errors import StoreError
from hoidata.validate import validate_store
from helpers import (HO3D_EVAL_UNLISTED, ho3d_meta, nearest_distance, obj_vertices, rodrigues, tree_digest)


@pytest.fixture(scope="module")
def ho3d(ho3d_root, tmp_path_factory):
    """The session's synthetic HO3D root and a store of it prepared through the CLI, without
    the evaluation set; treat as read-only (tests that add views work on a copy)."""
    root = ho3d_root
    out = tmp_path_factory.mktemp("ho3d-gt") / "ho3d.zarr"
    r = CliRunner().invoke(cli, ["prepare", "ho3d", str(root), "--mano", str(root / "mano"), "--models",
                                 str(root / "models"), "--out", str(out), "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    return root, out


def _meta(root, seq, fid):
    with open(root / "train" / seq / "meta" / f"{fid:04d}.pkl", "rb") as fh:
        return pickle.load(fh)


def test_store_is_valid_and_recorded(ho3d):
    root, out = ho3d
    assert validate_store(out) == []
    g = zarr.open_group(str(out), mode="r")
    a = g.attrs["hoi"]
    assert a["source_layout"] == "ho3d" and "OpenGL" in a["coordinate_frame"] and a["fps"] == 30.0
    assert g["test/hand/params"].attrs["use_pca"] is False
    assert g["test/hand/params/hand_pose"].shape[1] == 45
    assert sum(g[s]["hand/verts"].shape[0] for s in ("train", "val", "test")) > 0


def test_vertices_equal_smplx_with_full_pose_and_betas(ho3d):
    import smplx
    from smplx.utils import Struct

    from hoidata.synth.hand_model import build_hand_arrays

    root, out = ho3d
    arr = build_hand_arrays("right")
    arr["shapedirs"] = np.asarray(arr["shapedirs"])
    layer = smplx.MANO("unused", data_struct=Struct(**arr), use_pca=False, flat_hand_mean=True, batch_size=1)
    g = zarr.open_group(str(out), mode="r")
    for split in ("train", "val", "test"):
        sg = g[split]
        if not sg["hand/verts"].shape[0]:
            continue
        seq = str(sg["sequences/name"][0]).split("/")[1]
        frames = np.arange(0, sg["hand/verts"].shape[0], 11)
        for f in frames:
            fid = int(sg["frame/source_frame"][f])
            m = _meta(root, seq, fid)
            pose = torch.tensor(np.asarray(m["handPose"], np.float32)[None])
            with torch.no_grad():
                o = layer(global_orient=pose[:, :3], hand_pose=pose[:, 3:],
                          transl=torch.tensor(np.asarray(m["handTrans"], np.float32)[None]),
                          betas=torch.tensor(np.asarray(m["handBeta"], np.float32)[None]))
            np.testing.assert_allclose(sg["hand/verts"][f], o.vertices[0].numpy(), atol=2e-5)
            # the object: R v + t (column convention) on the model's points
            o_ = int(sg["frame/object"][f])
            pts = g["objects/points"][o_].astype(np.float64)
            R = Rotation.from_rotvec(np.asarray(m["objRot"]).ravel()).as_matrix()
            want = pts @ R.T + np.asarray(m["objTrans"]).ravel()
            got = pts @ sg["object/rotation"][f].astype(np.float64) + sg["object/translation"][f]
            np.testing.assert_allclose(got, want, atol=2e-6)


def test_only_listed_annotated_frames(ho3d):
    root, out = ho3d
    listed = {}
    for line in (root / "train.txt").read_text().split():
        seq, fid = line.split("/")
        listed.setdefault(seq, set()).add(int(fid))
    g = zarr.open_group(str(out), mode="r")
    for split in ("train", "val", "test"):
        sg = g[split]
        names = sg["sequences/name"][:]
        for row in range(len(names)):
            seq = str(names[row]).split("/")[1]
            fids = sg["frame/source_frame"][:][sg["frame/sequence"][:] == row]
            assert set(fids.tolist()) <= listed[seq]
            for fid in fids[::9]:
                assert _meta(root, seq, int(fid))["handPose"] is not None


def test_perturb_train_eval_run_unchanged(ho3d, tmp_path):
    root, store = ho3d
    out = tmp_path / "copy.zarr"
    shutil.copytree(store, out)
    runner = CliRunner()
    r = runner.invoke(cli, ["perturb", str(out), "--mode", "balanced", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(cli, ["eval", str(out), "--split", "test", "--view", "perturbed/balanced", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    assert zarr.open_group(str(out), mode="r")["train/windows/start"].shape[0] > 0
    r = runner.invoke(cli, ["train", str(out), "--out", str(tmp_path / "run"), "--preset", "tiny", "--steps", "2",
                            "--batch-size", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "best.pt").exists()


def test_foreign_class_in_a_meta_pickle_is_refused(ho3d, tmp_path):
    root, _ = ho3d
    bad = tmp_path / "bad"
    shutil.copytree(root, bad)
    seq, fid = (bad / "train.txt").read_text().split()[0].split("/")

    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("touch /tmp/hoi-ho3d-pwned",))

    (bad / "train" / seq / "meta" / f"{fid}.pkl").write_bytes(pickle.dumps({"handPose": Evil()}, protocol=2))
    r = CliRunner().invoke(cli, ["prepare", "ho3d", str(bad), "--mano", str(bad / "mano"), "--models",
                                 str(bad / "models"), "--out", str(tmp_path / "x.zarr"), "--workers", "0", "--quiet"])
    assert r.exit_code != 0 and f"{fid}.pkl" in r.output and "system" in r.output
    import os

    assert not os.path.exists("/tmp/hoi-ho3d-pwned")


# --------------------------------------------------------------------------- --include-evaluation


def _eval_lists(root):
    """{seq: (listed frame ids, every frame id with a meta)} of the evaluation set, from the files."""
    listed = {}
    for line in (root / "evaluation.txt").read_text().split():
        seq, fid = line.split("/")
        listed.setdefault(seq, []).append(int(fid))
    return {seq: (sorted(ids), sorted(int(p.stem) for p in (root / "evaluation" / seq / "meta").glob("*.pkl")))
            for seq, ids in listed.items()}


def test_evaluation_object_poses_root_joint_and_box_equal_the_metas(ho3d_root, ho3d_eval_store):
    root, g = ho3d_root, zarr.open_group(str(ho3d_eval_store), mode="r")
    ev = g["evaluation"]
    assert ev.attrs["ground_truth"] is False and "no hand parameters" in ev.attrs["ground_truth_reason"]
    for name in ("hand/verts", "hand/joints", "hand/params", "features"):
        assert name not in ev
    F = ev["frame/source_frame"].shape[0]
    assert F > 0 and not ev["frame/is_left"][:].any()
    names = ev["sequences/name"][:]
    vo = g["objects/mesh_vertex_offsets"][:]
    for f in np.linspace(0, F - 1, 12).round().astype(int):
        seq = str(names[int(ev["frame/sequence"][f])]).split("/")[1]
        m = ho3d_meta(root, "evaluation", seq, int(ev["frame/source_frame"][f]))
        R = rodrigues(m["objRot"])  # HO3D, column vectors: v = R v_model + t
        t = np.asarray(m["objTrans"], np.float64).ravel()
        o = int(ev["frame/object"][f])
        assert g["objects/names"][o] == m["objName"] and not g["objects/mirrored"][o]
        R_s = ev["object/rotation"][f].astype(np.float64)
        t_s = ev["object/translation"][f].astype(np.float64)
        # the model's own vertices (parsed from the OBJ), posed both ways
        model = obj_vertices(root / "models" / m["objName"] / "textured_simple.obj")
        np.testing.assert_allclose(g["objects/mesh_vertices"][int(vo[o]):int(vo[o + 1])], model, atol=1e-7)
        np.testing.assert_allclose(model @ R_s + t_s, model @ R.T + t, atol=2e-6)
        pts = g["objects/points"][o].astype(np.float64)
        np.testing.assert_allclose(pts @ R_s + t_s, (R @ pts.T).T + t, atol=2e-6)
        np.testing.assert_allclose(ev["hand/root_joint"][f], np.asarray(m["handJoints3D"]).ravel(), atol=1e-6)
        np.testing.assert_allclose(ev["hand/bounding_box"][f], m["handBoundingBox"], rtol=1e-6)


def test_evaluation_frames_are_the_listed_ones_near_the_object(ho3d_root, ho3d_eval_store):
    """Independently: listed frames whose root joint is within 0.15 m of the posed object
    points, in runs of >= 30 consecutive ids; the unlisted ones are never read."""
    root, g = ho3d_root, zarr.open_group(str(ho3d_eval_store), mode="r")
    ev = g["evaluation"]
    lists = _eval_lists(root)
    assert len(lists) == 1
    (seq, (listed, metas)), = lists.items()
    unlisted = sorted(set(metas) - set(listed))
    assert unlisted == list(HO3D_EVAL_UNLISTED)
    o = int(ev["frame/object"][0])
    pts = g["objects/points"][o].astype(np.float64)
    near = []
    for fid in listed:
        m = ho3d_meta(root, "evaluation", seq, fid)
        posed = (rodrigues(m["objRot"]) @ pts.T).T + np.asarray(m["objTrans"]).ravel()
        if nearest_distance(posed, np.asarray(m["handJoints3D"], np.float64).reshape(1, 3))[0] <= 0.15:
            near.append(fid)
    runs, cur = [], [near[0]]
    for a in near[1:]:
        if a == cur[-1] + 1:
            cur.append(a)
        else:
            runs.append(cur)
            cur = [a]
    runs.append(cur)
    want = [r for r in runs if len(r) >= 30]
    got = ev["frame/source_frame"][:]
    assert got.tolist() == [fid for r in want for fid in r]
    assert not set(got.tolist()) & set(unlisted)
    assert ev["clips/length"][:].tolist() == [len(r) for r in want] and len(want) >= 2  # the gap splits a clip
    ws = ev["windows/start"][:]
    assert len(ws) == sum(1 + (len(r) - 30) // 15 for r in want)
    assert str(ev["sequences/name"][0]) == f"evaluation/{seq}"
    np.testing.assert_array_equal(ev["sequences/betas"][:], 0)


def test_ground_truth_splits_are_byte_identical_with_and_without_the_evaluation_set(ho3d, ho3d_eval_store):
    _, gt_store = ho3d
    a, b = tree_digest(gt_store), tree_digest(ho3d_eval_store)
    for split in ("train", "val", "test"):
        sa = {k: v for k, v in a.items() if k.startswith(f"{split}/")}
        sb = {k: v for k, v in b.items() if k.startswith(f"{split}/")}
        assert sa and sa == sb, split
    ga, gb = zarr.open_group(str(gt_store), mode="r"), zarr.open_group(str(ho3d_eval_store), mode="r")
    n = ga["objects/names"].shape[0]
    assert gb["objects/names"][:n].tolist() == ga["objects/names"][:].tolist()  # new objects come after
    np.testing.assert_array_equal(gb["objects/points"][:n], ga["objects/points"][:])
    assert gb.attrs["hoi"]["prepare"]["include_evaluation"] is True
    assert "include_evaluation" not in ga.attrs["hoi"]["prepare"]


def test_evaluation_store_validates_and_inspect_marks_it(ho3d_eval_store, tmp_path):
    assert validate_store(ho3d_eval_store) == []
    r = CliRunner().invoke(cli, ["inspect", str(ho3d_eval_store)])
    assert r.exit_code == 0, r.output
    line = [ln for ln in r.output.splitlines() if ln.strip().startswith("evaluation")]
    assert len(line) == 1 and "no ground truth" in line[0]
    info = json.loads(CliRunner().invoke(cli, ["inspect", str(ho3d_eval_store), "--json"]).output)
    assert info["splits"]["evaluation"]["ground_truth"] is False and info["splits"]["test"]["ground_truth"] is True
    # a clean hand planted in the split contradicts its attrs; a NaN root joint is found
    bad = tmp_path / "bad.zarr"
    shutil.copytree(ho3d_eval_store, bad)
    g = zarr.open_group(str(bad), mode="r+")
    g["evaluation"].create_array("hand/verts", shape=(1, 778, 3), dtype="f4")
    g["evaluation/hand/root_joint"][3] = np.nan
    problems = validate_store(bad)
    assert any("evaluation/hand/verts" in p and "ground_truth" in p for p in problems), problems
    assert any("evaluation/hand/root_joint" in p and "NaN" in p for p in problems), problems


def test_commands_that_need_ground_truth_refuse_the_evaluation_split(ho3d_eval_store, tmp_path):
    s = str(ho3d_eval_store)
    before = tree_digest(ho3d_eval_store)
    runner = CliRunner()
    for args in (["eval", s, "--split", "evaluation", "--quiet"],
                 ["train", s, "--train-split", "evaluation", "--view", "clean", "--out", str(tmp_path / "r"),
                  "--preset", "tiny", "--steps", "1", "--quiet"],
                 ["baseline", s, "--view", "clean", "--method", "gaussian", "--splits", "evaluation", "--quiet"],
                 ["perturb", s, "--mode", "balanced", "--splits", "evaluation", "--workers", "0", "--quiet"]):
        r = runner.invoke(cli, args)
        assert r.exit_code != 0, (args, r.output)
        assert "split 'evaluation' has no hand ground truth" in r.output, (args, r.output)
        assert "Traceback" not in r.output and len(r.output.strip().splitlines()) == 1, (args, r.output)
    assert tree_digest(ho3d_eval_store) == before


def test_evaluation_is_not_a_splits_file_name(ho3d_root, tmp_path):
    sp = tmp_path / "splits.json"
    sp.write_text(json.dumps({"train": ["SM2"], "evaluation": ["ND2"]}))
    r = CliRunner().invoke(cli, ["prepare", "ho3d", str(ho3d_root), "--mano", str(ho3d_root / "mano"), "--models",
                                 str(ho3d_root / "models"), "--out", str(tmp_path / "x.zarr"), "--splits", str(sp),
                                 "--workers", "0", "--quiet"])
    assert r.exit_code != 0 and "--include-evaluation" in r.output and "Traceback" not in r.output


def test_bad_evaluation_meta_names_file_and_field(ho3d_root, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(ho3d_root, bad)
    seq, fid = (bad / "evaluation.txt").read_text().split()[40].split("/")
    m = ho3d_meta(bad, "evaluation", seq, int(fid))
    m["handBoundingBox"] = np.zeros(3)
    (bad / "evaluation" / seq / "meta" / f"{fid}.pkl").write_bytes(pickle.dumps(m, protocol=2))
    sp = tmp_path / "splits.json"
    sp.write_text(json.dumps({"train": [sorted(p.name for p in (bad / "train").iterdir())[0]]}))
    r = CliRunner().invoke(cli, ["prepare", "ho3d", str(bad), "--mano", str(bad / "mano"), "--models",
                                 str(bad / "models"), "--out", str(tmp_path / "x.zarr"), "--splits", str(sp),
                                 "--include-evaluation", "--workers", "0", "--quiet"])
    assert r.exit_code != 0 and f"{fid}.pkl" in r.output and "handBoundingBox" in r.output and "(3,)" in r.output
    assert "Traceback" not in r.output


def test_evaluation_resumes_on_two_workers_to_the_same_bytes(ho3d_root, ho3d_eval_store, tmp_path):
    from pipelines.ledger import inject_failure
    from pipelines.prepare import PrepareParams, prepare_ho3d

    out = tmp_path / "crashed.zarr"
    params = PrepareParams(step=1, hands="right", include_evaluation=True)
    args = (ho3d_root, ho3d_root / "mano", ho3d_root / "models", out)
    with inject_failure(after=3), pytest.raises(RuntimeError, match="injected"):  # the 3 train sequences done
        prepare_ho3d(*args, params=params, workers=0)
    with pytest.raises(StoreError, match="started with other parameters"):
        prepare_ho3d(*args, params=PrepareParams(step=1, hands="right"), workers=0, resume=True)
    prepare_ho3d(*args, params=params, workers=2, resume=True)
    assert tree_digest(out) == tree_digest(ho3d_eval_store)
