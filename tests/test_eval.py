"""`hoi eval` and `hoi baseline` through the CLI on a perturbed synthetic store."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import zarr
from click.testing import CliRunner
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter

from cli import cli
from hoidata.perturb import mode_sigmas
from pipelines.perturb import perturb_store


@pytest.fixture(scope="module")
def estore(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "e.zarr"
    shutil.copytree(store, out)
    perturb_store(out, mode="translation", sigmas=mode_sigmas("translation"), seed=1, workers=0,
                  splits=["test"])
    r = CliRunner().invoke(cli, ["baseline", str(out), "--view", "perturbed/translation", "--method", "gaussian",
                                 "--sigma", "2", "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["baseline", str(out), "--view", "perturbed/translation", "--method", "savgol",
                                 "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    return out


def test_eval_json_and_sanity(estore):
    r = CliRunner().invoke(cli, ["eval", str(estore), "--view", "clean", "--view", "perturbed/translation",
                                 "--view", "predictions/gaussian", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)["views"]
    keys = {"mpjpe_mm", "mpvpe_mm", "iv_cm3", "ciou_pct", "pd_mm", "accel_mm", "frames"}
    assert all(keys <= set(v) for v in res.values())
    assert res["clean"]["mpjpe_mm"] == 0 and res["clean"]["mpvpe_mm"] == 0 and res["clean"]["accel_mm"] == 0
    assert res["clean"]["ciou_pct"] == 100.0
    # translation-only noise: every joint and vertex moves by the same N(0, s^2 I) vector
    n = res["perturbed/translation"]["frames"]
    expected, se = 10 * np.sqrt(8 / np.pi), 10 * np.sqrt(3 - 8 / np.pi) / np.sqrt(n)
    assert abs(res["perturbed/translation"]["mpjpe_mm"] - expected) < 4 * se
    assert abs(res["perturbed/translation"]["mpvpe_mm"] - res["perturbed/translation"]["mpjpe_mm"]) < 1e-3
    # smoothing i.i.d. noise must help on positions and a lot on jitter
    assert res["predictions/gaussian"]["mpjpe_mm"] < res["perturbed/translation"]["mpjpe_mm"]
    assert res["predictions/gaussian"]["accel_mm"] < 0.2 * res["perturbed/translation"]["accel_mm"]


def test_eval_table_and_sample(estore):
    r = CliRunner().invoke(cli, ["eval", str(estore), "--frames-sample", "40", "--quiet"])
    assert r.exit_code == 0, r.output
    assert "seeded sample of 40 frames" in r.output
    for col in ("MPJPE mm", "MPVPE mm", "IV cm^3", "C-IoU %", "PD mm"):
        assert col in r.output
    assert "predictions/savgol" in r.output and "perturbed/translation" in r.output


def test_baselines_smooth_inside_clips_only(estore):
    g = zarr.open_group(str(estore), mode="r")
    sg = g["test"]
    x = sg["perturbed/translation/hand/joints"][:]
    cs, cl = sg["clips/start"][:], sg["clips/length"][:]
    got = sg["predictions/gaussian/hand/joints"][:]
    sav = sg["predictions/savgol/hand/joints"][:]
    for a, n in zip(cs, cl):
        want = gaussian_filter1d(x[a:a + n].astype(np.float64), 2.0, axis=0, mode="nearest")
        np.testing.assert_allclose(got[a:a + n], want, atol=1e-6)
        np.testing.assert_allclose(sav[a:a + n], savgol_filter(x[a:a + n].astype(np.float64), 9, 2, axis=0),
                                   atol=1e-6)
    assert sg["predictions/gaussian"].attrs["sigma_frames"] == 2.0
    assert sg["predictions/gaussian"].attrs["input_view"] == "perturbed/translation"


def test_object_frame_baseline_smooths_in_the_objects_frame(estore):
    """--frame object: each frame mapped to (w - t) R^T, filtered, posed back; recomputed here."""
    r = CliRunner().invoke(cli, ["baseline", str(estore), "--view", "perturbed/translation", "--method", "gaussian",
                                 "--sigma", "6", "--frame", "object", "--name", "gobj", "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(estore), mode="r")
    sg = g["test"]
    x = sg["perturbed/translation/hand/verts"][:].astype(np.float64)
    R, t = sg["object/rotation"][:].astype(np.float64), sg["object/translation"][:].astype(np.float64)
    got = sg["predictions/gobj/hand/verts"][:]
    a, n = int(sg["clips/start"][0]), int(sg["clips/length"][0])
    local = np.einsum("fvj,fij->fvi", x[a:a + n] - t[a:a + n, None], R[a:a + n])
    want = np.einsum("fvi,fij->fvj", gaussian_filter1d(local, 6.0, axis=0, mode="nearest"), R[a:a + n]) + t[a:a + n, None]
    np.testing.assert_allclose(got[a:a + n], want, atol=2e-6)
    assert sg["predictions/gobj"].attrs["frame"] == "object"
    # not the world-frame filter: the object moves in these clips
    world = gaussian_filter1d(x[a:a + n], 6.0, axis=0, mode="nearest")
    assert np.abs(got[a:a + n] - world).max() > 1e-3


def test_eval_unknown_view_is_one_line(estore):
    r = CliRunner().invoke(cli, ["eval", str(estore), "--view", "perturbed/nope"])
    assert r.exit_code != 0 and "perturbed/nope" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_baseline_refuses_to_replace_without_overwrite(estore):
    r = CliRunner().invoke(cli, ["baseline", str(estore), "--view", "perturbed/translation", "--method", "gaussian",
                                 "--splits", "test"])
    assert r.exit_code != 0 and "--overwrite" in r.output


def test_eval_ho3d_tips_recomputed_from_plain_zarr(store, tmp_path):
    """--tips ho3d: joints 16-20 of view and clean hand are HO3D's tip vertices; pose noise moves
    the two tip sets differently, so the figure differs from the stored convention's."""
    out = tmp_path / "tips.zarr"
    shutil.copytree(store, out)
    perturb_store(out, mode="pose", sigmas=mode_sigmas("pose"), seed=2, workers=0, splits=["test"])
    res, tables = {}, {}
    for tips in ("mano", "ho3d", "none"):
        args = ["eval", str(out), "--view", "perturbed/pose", "--tips", tips, "--frames-sample", "2", "--quiet"]
        r = CliRunner().invoke(cli, args + ["--json"])
        assert r.exit_code == 0, r.output
        res[tips] = json.loads(r.output)
        tables[tips] = CliRunner().invoke(cli, args).output
    g = zarr.open_group(str(out), mode="r")["test"]
    ids = [744, 333, 444, 555, 672]

    def joints(prefix):
        j, v = g[f"{prefix}hand/joints"][:].astype(np.float64), g[f"{prefix}hand/verts"][:].astype(np.float64)
        return np.concatenate([j[:, :16], v[:, ids]], axis=1)

    want = np.linalg.norm(joints("perturbed/pose/") - joints(""), axis=2).mean() * 1000
    ho3d, mano = res["ho3d"]["views"]["perturbed/pose"], res["mano"]["views"]["perturbed/pose"]
    assert abs(ho3d["mpjpe_mm"] - want) < 1e-3
    assert abs(ho3d["mpjpe_mm"] - mano["mpjpe_mm"]) > 0.05
    assert ho3d["mpvpe_mm"] == mano["mpvpe_mm"]
    assert res["ho3d"]["tips"] == {"convention": "ho3d", "vertex_ids": ids}
    assert "ho3d fingertips (vertices 744, 333, 444, 555, 672)" in tables["ho3d"]
    assert "fingertips" not in tables["mano"]
    # none: the 16 MANO joints alone
    j16 = np.linalg.norm(g["perturbed/pose/hand/joints"][:, :16].astype(np.float64)
                         - g["hand/joints"][:, :16].astype(np.float64), axis=2).mean() * 1000
    assert abs(res["none"]["views"]["perturbed/pose"]["mpjpe_mm"] - j16) < 1e-3
    assert res["none"]["tips"] == {"convention": "none", "vertex_ids": []}
    assert "over the 16 MANO joints (no fingertips)" in tables["none"]
    r = CliRunner().invoke(cli, ["eval", str(out), "--tips", "freihand"])
    assert r.exit_code != 0 and "--tips" in r.output and "Traceback" not in r.output


def test_surface_iv_is_the_intersect_vox_of_hand_object_papers(estore):
    """--iv surface against the IV of obman-style evaluation code, written out with trimesh: the
    object's ``voxelized(pitch).points`` (its surface voxels) tested by ``hand.contains``, times
    pitch^3 (here in the object's frame, where hoi voxelises it)."""
    import trimesh

    from hoidata import open_store
    from hoidata.geometry import to_local
    from hoidata.meshgeom.topology import seal_wrist

    r = CliRunner().invoke(cli, ["eval", str(estore), "--view", "perturbed/translation", "--iv", "surface",
                                 "--frames-sample", "6", "--json", "--quiet"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    assert res["iv_voxels"] == "surface"
    s = open_store(estore)
    sp = s.split("test")
    F = sp.clean["hand/verts"].shape[0]
    frames = np.sort(np.random.default_rng(0).choice(F, size=6, replace=False))  # the seeded sample
    verts = sp.view("perturbed/translation")["hand/verts"][:][frames].astype(np.float64)
    objs = sp.clean["frame/object"][:][frames]
    R = sp.clean["object/rotation"][:][frames].astype(np.float64)
    t = sp.clean["object/translation"][:][frames].astype(np.float64)
    pitch, vols = 0.002, []
    for v, o, Ri, ti in zip(verts, objs, R, t):
        ov, of = s.object_mesh_arrays(int(o))
        points = trimesh.Trimesh(ov, of, process=False).voxelized(pitch).points
        hv, hf = seal_wrist(to_local(v[None], Ri[None], ti[None])[0], s.hand_faces)
        near = points[np.all((points >= hv.min(0)) & (points <= hv.max(0)), axis=1)]  # the rest is outside
        inside = trimesh.Trimesh(hv, hf, process=False).contains(near) if len(near) else []
        vols.append(np.sum(inside) * pitch ** 3 * 1e6)
    assert max(vols) > 0  # the translation noise pushes some hands into their object
    assert res["views"]["perturbed/translation"]["iv_cm3"] == pytest.approx(np.mean(vols), abs=2 * pitch ** 3 * 1e6)
    solid = CliRunner().invoke(cli, ["eval", str(estore), "--view", "perturbed/translation",
                                     "--frames-sample", "6", "--json", "--quiet"])
    assert json.loads(solid.output)["iv_voxels"] == "solid"
    r = CliRunner().invoke(cli, ["eval", str(estore), "--iv", "hollow"])
    assert r.exit_code != 0 and "--iv" in r.output and "Traceback" not in r.output


def test_hand_group_records_the_tip_vertices(store):
    """The ids in each split's hand attrs are the vertices that joints 16-20 hold (plain zarr)."""
    g = zarr.open_group(str(store), mode="r")
    for split in ("train", "val", "test"):
        hg = g[split]["hand"]
        ids = hg.attrs["tip_vertex_ids"]
        assert ids == [745, 317, 444, 556, 673] and hg.attrs["tip_digits"] == ["thumb", "index", "middle", "ring", "pinky"]
        np.testing.assert_array_equal(hg["joints"][:, 16:], hg["verts"][:][:, ids])
