"""`hoi refine --tracker`: a tracker's output imported as a view (vertices or MANO parameters)."""

from __future__ import annotations

import shutil

import numpy as np
import zarr
from click.testing import CliRunner

from cli import cli
from hoidata.validate import validate_store


def _write_tracker(d, g, split, use_params):
    sg = g[split]
    names, hands = sg["sequences/name"][:], sg["sequences/hand"][:]
    seq, sf = sg["frame/sequence"][:], sg["frame/source_frame"][:]
    d.mkdir()
    for row in range(len(names)):
        sel = np.flatnonzero(seq == row)
        out = {"sequence": np.array(str(names[row])), "hand": np.array(str(hands[row])), "source_frame": sf[sel]}
        if use_params:
            for k in ("global_orient", "hand_pose", "transl"):
                out[k] = sg[f"hand/params/{k}"].get_orthogonal_selection((sel,))
        else:
            v = sg["hand/verts"].get_orthogonal_selection((sel,))
            out["verts"] = v * [-1, 1, 1] if hands[row] == "left" else v  # the hand's own side
        np.savez(d / f"{row}.npz", **out)


def test_import_vertices_and_parameters(store, tmp_path):
    out = tmp_path / "t.zarr"
    shutil.copytree(store, out)
    g = zarr.open_group(str(out), mode="r")
    _write_tracker(tmp_path / "verts", g, "test", use_params=False)
    _write_tracker(tmp_path / "params", g, "test", use_params=True)
    runner = CliRunner()
    for kind in ("verts", "params"):
        r = runner.invoke(cli, ["refine", str(out), "--tracker", str(tmp_path / kind), "--split", "test", "--name",
                                f"trk-{kind}"])
        assert r.exit_code == 0, r.output
    g = zarr.open_group(str(out), mode="r")
    clean = g["test/hand/verts"][:]
    np.testing.assert_allclose(g["test/perturbed/trk-verts/hand/verts"][:], clean, atol=1e-7)
    np.testing.assert_allclose(g["test/perturbed/trk-params/hand/verts"][:], clean, atol=2e-5)
    np.testing.assert_allclose(g["test/perturbed/trk-params/hand/joints"][:], g["test/hand/joints"][:], atol=2e-5)
    np.testing.assert_allclose(g["test/perturbed/trk-verts/features/closest_offset"][:],
                               g["test/features/closest_offset"][:], atol=1e-6)
    # a vertex-only tracker's joints: MANO's sparse regressor applied frame by frame, then the tip vertices
    from hoidata.mano import TIP_VERTEX_IDS, load_mano

    J = load_mano(g.attrs["hoi"]["mano_paths"]["right"], "right").arrays["J_regressor"]
    v = g["test/perturbed/trk-verts/hand/verts"][:].astype(np.float64)
    ref = np.concatenate([np.stack([J @ x for x in v]), v[:, list(TIP_VERTEX_IDS)]], axis=1)
    np.testing.assert_allclose(g["test/perturbed/trk-verts/hand/joints"][:], ref, atol=2e-6)
    assert validate_store(out) == []


def test_uncovered_frames_are_refused(store, tmp_path):
    out = tmp_path / "u.zarr"
    shutil.copytree(store, out)
    g = zarr.open_group(str(out), mode="r")
    _write_tracker(tmp_path / "v", g, "test", use_params=False)
    first = sorted((tmp_path / "v").glob("*.npz"))[0]
    first.unlink()
    r = CliRunner().invoke(cli, ["refine", str(out), "--tracker", str(tmp_path / "v"), "--name", "x"])
    assert r.exit_code != 0 and "not covered" in r.output and "source_frame" in r.output


# --------------------------------------------------------------------------- HO3D's evaluation split


def _flat_hand_tracker(d, g, mano_dir, use_params):
    """A stand-in tracker for the evaluation split (which has no hand): the flat MANO hand with
    its root joint on HO3D's root joint, as parameters or as vertices, one npz per sequence."""
    from hoidata.mano import ManoLayer, load_mano

    ev = g["evaluation"]
    layer = ManoLayer(load_mano(mano_dir, "right"), use_pca=False, flat_hand_mean=True)
    seq, sf, root = ev["frame/sequence"][:], ev["frame/source_frame"][:], ev["hand/root_joint"][:]
    d.mkdir()
    for row, name in enumerate(ev["sequences/name"][:]):
        sel = seq == row
        n = int(sel.sum())
        rng = np.random.default_rng(row)
        go, hp = rng.normal(0, 0.05, (n, 3)), rng.normal(0, 0.1, (n, 45))
        _, j0 = layer(go, hp, np.zeros((n, 3)))
        out = {"sequence": np.array(str(name)), "source_frame": sf[sel]}
        tr = root[sel] - j0[:, 0]
        if use_params:
            out.update(global_orient=go, hand_pose=hp, transl=tr)
        else:
            out["verts"] = layer(go, hp, tr)[0]
        np.savez(d / f"{row}.npz", **out)


def test_tracker_output_on_the_evaluation_split_is_imported_and_refined(ho3d_root, ho3d_eval_store, tmp_path):
    from helpers import ho3d_meta, nearest_distance, rodrigues

    out = tmp_path / "e.zarr"
    shutil.copytree(ho3d_eval_store, out)
    g = zarr.open_group(str(out), mode="r")
    mano_dir = ho3d_root / "mano"
    _flat_hand_tracker(tmp_path / "params", g, mano_dir, use_params=True)
    _flat_hand_tracker(tmp_path / "verts", g, mano_dir, use_params=False)
    runner = CliRunner()
    for kind in ("params", "verts"):
        r = runner.invoke(cli, ["refine", str(out), "--tracker", str(tmp_path / kind), "--split", "evaluation",
                                "--name", f"trk-{kind}"])
        assert r.exit_code == 0, r.output
    g = zarr.open_group(str(out), mode="r")
    ev = g["evaluation"]
    vp, vv = ev["perturbed/trk-params"], ev["perturbed/trk-verts"]
    assert vp.attrs["complete"] and "hand/params/hand_pose" in vp and vp["hand/params/hand_pose"].shape[1] == 45
    np.testing.assert_allclose(vv["hand/verts"][:], vp["hand/verts"][:], atol=2e-5)
    np.testing.assert_allclose(vp["hand/joints"][:, 0], ev["hand/root_joint"][:], atol=2e-5)  # the root on HO3D's
    # features against the evaluation split's object poses, recomputed from the meta pickles
    seq = str(ev["sequences/name"][0]).split("/")[1]
    F = ev["frame/source_frame"].shape[0]
    for f in (0, F // 2, F - 1):
        m = ho3d_meta(ho3d_root, "evaluation", seq, int(ev["frame/source_frame"][f]))
        pts = g["objects/points"][int(ev["frame/object"][f])].astype(np.float64)
        posed = (rodrigues(m["objRot"]) @ pts.T).T + np.asarray(m["objTrans"]).ravel()
        verts = vp["hand/verts"][f].astype(np.float64)
        off = vp["features/closest_offset"][f].astype(np.float64)
        np.testing.assert_allclose(np.linalg.norm(off, axis=1), nearest_distance(posed, verts), atol=2e-6)
        np.testing.assert_allclose(posed[vp["features/closest_index"][f]], verts + off, atol=2e-6)
    # eval still refuses the split: there is no clean hand to compare the tracker with
    r = runner.invoke(cli, ["eval", str(out), "--split", "evaluation", "--view", "perturbed/trk-params", "--quiet"])
    assert r.exit_code != 0 and "no hand ground truth" in r.output and "Traceback" not in r.output
    # a tiny checkpoint (trained on the clean train split), then refine the tracker view with post-opt
    run = tmp_path / "run"
    r = runner.invoke(cli, ["train", str(out), "--view", "clean", "--out", str(run), "--preset", "tiny", "--steps", "2",
                            "--batch-size", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    for kind in ("params", "verts"):  # post-opt from the tracker's parameters / from a flat start
        r = runner.invoke(cli, ["refine", str(out), "--checkpoint", str(run / "best.pt"), "--view",
                                f"perturbed/trk-{kind}", "--split", "evaluation", "--name", f"hst-{kind}",
                                "--iterations", "5", "--quiet"])
        assert r.exit_code == 0, r.output
    g = zarr.open_group(str(out), mode="r")
    for v in ("predictions/hst-params", "predictions/hst-params-coarse", "predictions/hst-verts"):
        vg = g["evaluation"][v]
        assert vg.attrs["complete"] and vg["hand/verts"].shape == (F, 778, 3)
        assert np.isfinite(vg["hand/verts"][:]).all()
    assert g["evaluation/predictions/hst-params"].attrs["input_view"] == "perturbed/trk-params"
    assert validate_store(out) == []
    # perturb's default splits are the ones with ground truth
    r = runner.invoke(cli, ["perturb", str(out), "--mode", "balanced", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(out), mode="r")
    assert "perturbed/balanced" in g["test"] and "perturbed/balanced" not in g["evaluation"]


def test_formats_md_evaluation_example_runs(ho3d_root, ho3d_eval_store, tmp_path):
    """docs/formats.md's HO3D evaluation example: its Python block and its tracker import, on the
    session's store (the synth/prepare lines are what made that store; train and refine are
    exercised above)."""
    import re
    import shlex
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "formats.md").read_text()
    section = text[text.index("### On HO3D's evaluation set"):]
    (code,) = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    bash = "\n".join(re.findall(r"```bash\n(.*?)```", section, flags=re.S)).replace("\\\n", " ")
    store = tmp_path / "e.zarr"
    shutil.copytree(ho3d_eval_store, store)
    subs = {"data/ho3d-eval.zarr": str(store), "data/ho3d-synth": str(ho3d_root),
            "data/tracker_out": str(tmp_path / "tracker_out")}

    def sub(s: str) -> str:
        for a, b in subs.items():
            s = s.replace(a, b)
        return s

    exec(compile(sub(code), "docs/formats.md", "exec"), {})
    lines = [shlex.split(sub(ln))[1:] for ln in bash.splitlines() if ln.startswith("hoi ")]
    for args in [a for a in lines if "--tracker" in a or a[0] == "validate"]:
        r = CliRunner().invoke(cli, args)
        assert r.exit_code == 0, (args, r.output)
    assert zarr.open_group(str(store), mode="r")["evaluation/perturbed/flat"].attrs["complete"]
