"""`hoi prepare ho3d` on the synthetic HO3D root, against independent computations."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
import zarr
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cli import cli
from hoidata.validate import validate_store


@pytest.fixture(scope="module")
def ho3d(tmp_path_factory):
    from pipelines.synth import synth_ho3d

    d = tmp_path_factory.mktemp("ho3d")
    root = d / "ho3d"
    synth_ho3d(root, frames=300, seed=0)
    out = d / "ho3d.zarr"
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
    root, out = ho3d
    runner = CliRunner()
    r = runner.invoke(cli, ["perturb", str(out), "--mode", "balanced", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(cli, ["eval", str(out), "--split", "test", "--pred", "perturbed/balanced", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    assert zarr.open_group(str(out), mode="r")["train/windows/start"].shape[0] > 0
    r = runner.invoke(cli, ["train", str(out), "--out", str(tmp_path / "run"), "--preset", "tiny", "--steps", "2",
                            "--batch-size", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "best.pt").exists()


def test_foreign_class_in_a_meta_pickle_is_refused(ho3d, tmp_path):
    import shutil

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
