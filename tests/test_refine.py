"""`hoi refine`: window cover and blending, post-optimisation, and a valid prediction view."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
import zarr
from click.testing import CliRunner

from cli import cli
from hoidata.mano import ManoLayer, load_mano
from hoidata.perturb import mode_sigmas
from hoidata.validate import validate_store
from hstnet.postopt import PostOptConfig, fit_clip
from hstnet.refine import blend, clip_window_starts, refine_clip
from pipelines.perturb import perturb_store


def test_windows_cover_every_clip_frame():
    for length in (30, 31, 44, 45, 46, 100):
        s = clip_window_starts(length, 30, 15)
        assert s[0] == 0 and s[-1] == length - 30 and np.all(np.diff(s) > 0)
        covered = np.zeros(length, bool)
        for a in s:
            covered[a:a + 30] = True
        assert covered.all()
    with pytest.raises(ValueError):
        clip_window_starts(29, 30, 15)


def test_a_clip_shorter_than_the_window_gets_the_longest_window_the_model_takes():
    """A T = 60 HST-Net refines a 47-frame clip with 45-frame windows (9 short-term bins);
    with a zero head and base='input' its output is its input, so every frame is covered
    once blended. A model without ``window_for`` keeps the error."""
    from scipy.spatial.transform import Rotation

    from hstnet.model import HSTNet, preset

    rng = np.random.default_rng(0)
    net = HSTNet(preset("tiny", window=60, base="input", decoder_lowpass=()),
                 rng.normal(size=(778, 3)).astype(np.float32) * 0.03).eval()
    assert (net.window_for(47), net.window_for(200), net.window_for(4)) == (45, 60, None)
    seen = []
    net.temporal.register_forward_hook(lambda m, i, o: seen.append(tuple(i[0].shape)))
    verts = rng.normal(size=(47, 778, 3)).astype(np.float32) * 0.05
    R = Rotation.random(47, random_state=1).as_matrix().astype(np.float32)
    t = rng.normal(size=(47, 3)).astype(np.float32) * 0.1
    out = refine_clip(net, verts, np.zeros_like(verts), np.zeros((47, 3), np.float32), 60, 15,
                      rotation=R, translation=t)
    assert [s[1] for s in seen] == [45] and seen[0][0] == len(clip_window_starts(47, 45, 15)) == 2
    np.testing.assert_allclose(out, verts, atol=1e-5)

    class Fixed(torch.nn.Module):
        def forward(self, v, f, c):
            return v

    with pytest.raises(ValueError, match="clip of 20 frames is shorter than the window \\(30\\)"):
        refine_clip(Fixed(), verts[:20], verts[:20], np.zeros((20, 3), np.float32), 30, 15)


def test_blending_is_exact_on_a_constant():
    starts = clip_window_starts(77, 30, 15)
    preds = np.full((len(starts), 30, 778, 3), 0.123, np.float32)
    np.testing.assert_array_equal(blend(preds, starts, 77), np.full((77, 778, 3), 0.123, np.float32))

    class Constant(torch.nn.Module):
        def forward(self, v, f, c):
            return torch.full_like(v, -0.5)

    out = refine_clip(Constant(), np.random.rand(77, 778, 3).astype(np.float32),
                      np.random.rand(77, 778, 3).astype(np.float32), np.zeros((77, 3), np.float32), 30, 15, 4)
    np.testing.assert_array_equal(out, -0.5)
    # a linear ramp in time is also reproduced exactly (weights are normalised per frame)
    ramp = np.arange(77, dtype=np.float64)[:, None, None] * np.ones((1, 778, 3))
    preds = np.stack([ramp[a:a + 30] for a in starts])
    np.testing.assert_allclose(blend(preds, starts, 77), ramp)


def _accel(j):
    return np.linalg.norm(j[2:] - 2 * j[1:-1] + j[:-2], axis=-1).mean() * 1000


def test_post_optimisation_removes_jitter_and_stays_close(store):
    g = zarr.open_group(str(store), mode="r")
    sg = g["test"]
    a = int(sg["clips/start"][0])
    n = 40
    sl = slice(a, a + n)
    left = bool(sg["frame/is_left"][a])
    row = int(sg["frame/sequence"][a])
    clean = sg["hand/verts"][sl]
    rng = np.random.default_rng(0)
    coarse = (clean + rng.normal(scale=0.004, size=(n, 1, 3)) + rng.normal(scale=0.001, size=clean.shape)).astype(np.float32)
    init = {k: sg[f"hand/params/{k}"][sl] for k in ("global_orient", "hand_pose", "transl")}
    init["transl"] = init["transl"] + rng.normal(scale=0.004, size=(n, 3))
    layer = ManoLayer(load_mano(g.attrs["hoi"]["mano_paths"]["left" if left else "right"], "left" if left else "right"))
    fit = fit_clip(layer, coarse, init, is_left=left, v_template=sg["sequences/v_template"][row],
                   cfg=PostOptConfig(iterations=80))
    assert fit["verts"].shape == (n, 778, 3) and fit["joints"].shape == (n, 21, 3)
    assert fit["info"]["iterations"] <= 80
    coarse_j = sg["hand/joints"][sl] + (coarse - clean)[:, :21]  # same per-frame noise on joints
    assert _accel(fit["joints"]) < 0.5 * _accel(coarse_j), (_accel(fit["joints"]), _accel(coarse_j))
    # stated distance: the fit stays within 6 mm (mean per vertex) of the coarse input
    assert np.linalg.norm(fit["verts"] - coarse, axis=-1).mean() < 0.006
    assert np.linalg.norm(fit["verts"] - clean, axis=-1).mean() < np.linalg.norm(coarse - clean, axis=-1).mean()


def test_post_optimisation_start_is_aligned_and_never_worse(store):
    """Initial translations 3 cm off: the closed-form shift puts the start on the coarse
    centroid, and the fit returned is the best iterate (so never worse than the start)."""
    g = zarr.open_group(str(store), mode="r")
    sg = g["test"]
    a, n = int(sg["clips/start"][0]), 30
    sl = slice(a, a + n)
    left = bool(sg["frame/is_left"][a])
    row = int(sg["frame/sequence"][a])
    clean = sg["hand/verts"][sl]
    init = {k: sg[f"hand/params/{k}"][sl] for k in ("global_orient", "hand_pose", "transl")}
    init["transl"] = init["transl"] + np.array([0.03, -0.02, 0.01])
    layer = ManoLayer(load_mano(g.attrs["hoi"]["mano_paths"]["left" if left else "right"], "left" if left else "right"))
    tmpl = sg["sequences/v_template"][row]

    def err(cfg):
        fit = fit_clip(layer, clean, init, is_left=left, v_template=tmpl, cfg=cfg)
        return np.linalg.norm(fit["verts"] - clean, axis=-1).mean()

    assert err(PostOptConfig(iterations=1, align_init=False, init_sigma=0)) > 0.02
    assert err(PostOptConfig(iterations=1, init_sigma=0)) < 0.002
    # huge steps make Adam worse than its start; the best iterate (the start) comes back
    assert err(PostOptConfig(iterations=5, lr=1.0, lr_transl=1.0, init_sigma=0)) < 0.002


@pytest.fixture(scope="module")
def refined(store, tmp_path_factory):
    d = tmp_path_factory.mktemp("refine")
    out = d / "r.zarr"
    shutil.copytree(store, out)
    perturb_store(out, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    run = d / "run"
    r = CliRunner().invoke(cli, ["train", str(out), "--view", "perturbed/balanced", "--out", str(run), "--preset",
                                 "tiny", "--steps", "2", "--batch-size", "4", "--quiet"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["refine", str(out), "--checkpoint", str(run / "best.pt"), "--view",
                                 "perturbed/balanced", "--split", "test", "--name", "tiny", "--iterations", "15",
                                 "--quiet"])
    assert r.exit_code == 0, r.output
    assert "ms per 30-frame window" in r.output
    return out, run


def test_refine_writes_valid_views(refined):
    out, run = refined
    assert validate_store(out) == []
    g = zarr.open_group(str(out), mode="r")
    for v in ("predictions/tiny", "predictions/tiny-coarse"):
        vg = g["test"][v]
        assert vg.attrs["complete"] and vg.attrs["input_view"] == "perturbed/balanced"
        assert len(vg.attrs["checkpoint_sha256"]) == 64
        assert vg["hand/verts"].shape == g["test/hand/verts"].shape
        assert np.isfinite(vg["hand/verts"][:]).all()
    assert g["test/predictions/tiny"].attrs["post_opt"]["iterations"] == 15
    assert g["test/predictions/tiny"].attrs["post_opt_s_per_30_frames"] > 0


def test_refine_refuses_to_replace_and_bad_checkpoint(refined, tmp_path):
    out, run = refined
    r = CliRunner().invoke(cli, ["refine", str(out), "--checkpoint", str(run / "best.pt"), "--name", "tiny"])
    assert r.exit_code != 0 and "--overwrite" in r.output
    bad = tmp_path / "bad.pt"
    torch.save({"something": torch.zeros(3)}, bad)
    r = CliRunner().invoke(cli, ["refine", str(out), "--checkpoint", str(bad), "--name", "x"])
    assert r.exit_code != 0 and "bad.pt" in r.output and "model_name" in r.output and "Traceback" not in r.output


def test_report_table_4_rows(refined):
    out, run = refined
    r = CliRunner().invoke(cli, ["report", str(out), "--table", "4", "--checkpoint", str(run / "best.pt"),
                                 "--iterations", "5", "--smoke", "--json", "--keep-views"])
    assert r.exit_code == 0, r.output
    import json

    tables = json.loads(r.output[r.output.index("["):])
    assert [t["title"] for t in tables] == ["GRAB-B (0.01 & 0.3)"]
    rows = tables[0]["rows"]
    assert set(rows) == {"Perturbation", "HST-Net [tiny]", "HST-Net [tiny] w/o post-optimization"}
    assert all({"mpjpe_mm", "mpvpe_mm", "iv_cm3", "ciou_pct"} <= set(m) for m in rows.values())
    g = zarr.open_group(str(out), mode="r")
    assert g["test/perturbed/b-0.01-0.3"].attrs["sigmas"] == {"trans": 0.01, "rot": 0.05, "pose": 0.3}


def test_object_centre_is_the_same_in_training_and_in_refine(refined, tmp_path, monkeypatch):
    """The object centre a window is normalised around: the training Dataset's ``object_centre``
    and the centres refine feeds the model for the same frames are the same numbers, and both are
    the mean of ``objects/points`` posed with the frame's R, t (read by plain zarr)."""
    import hstnet.model as hm
    import pipelines.refine as pr
    from hoidata import open_store

    out, run = refined
    store = tmp_path / "c.zarr"
    shutil.copytree(out, store)
    per_frame, fed = [], []  # refine's (L, 3) centres per clip; the (B, 3) window centres the model gets
    real_clip, real_run = pr.refine_clip, hm.run_model

    def clip_spy(model, verts_in, feat_in, centres, *a, **k):
        per_frame.append(np.array(centres))
        return real_clip(model, verts_in, feat_in, centres, *a, **k)

    def run_spy(model, v, f, c, R=None, t=None):
        fed.append(c.detach().cpu().numpy().copy())
        return real_run(model, v, f, c, R, t)

    monkeypatch.setattr(pr, "refine_clip", clip_spy)
    monkeypatch.setattr(hm, "run_model", run_spy)
    pr.refine_store(store, checkpoint=run / "best.pt", view="perturbed/balanced", split="test", name="centres",
                    post_opt=False, stride=15, batch_size=4)
    g = zarr.open_group(str(store), mode="r")
    sg = g["test"]
    cs, cl = sg["clips/start"][:], sg["clips/length"][:]
    assert len(per_frame) == len(cs)
    refine_centres = np.concatenate(per_frame)  # (F, 3): clips tile the split in order
    # independent: every frame's object surface samples posed (row vectors: p @ R + t), then averaged
    o, R, t = sg["frame/object"][:], sg["object/rotation"][:].astype(np.float64), sg["object/translation"][:]
    pts = g["objects/points"][:].astype(np.float64)
    ref = np.stack([(pts[o[f]] @ R[f] + t[f]).mean(axis=0) for f in range(len(o))])
    np.testing.assert_allclose(refine_centres, ref, atol=1e-6)
    ds = open_store(store)["test"].windows("perturbed/balanced")
    T = ds.length
    assert len(ds) > 0
    for i in range(len(ds)):
        s = int(ds.starts[i])
        item = ds[i]
        assert item["object_centre"].shape == (T, 3)
        np.testing.assert_array_equal(item["object_centre"], refine_centres[s:s + T])
    # the window centre the model gets: the mean over the window's frames, as the trainer takes it
    starts = np.concatenate([a + clip_window_starts(int(n), T, 15) for a, n in zip(cs, cl)])
    fed = np.concatenate(fed)
    assert len(fed) == len(starts)
    shared = 0
    for i in range(len(ds)):
        hit = np.flatnonzero(starts == ds.starts[i])
        if len(hit):
            shared += 1
            train_c = torch.as_tensor(ds[i]["object_centre"])[None].mean(dim=1)[0].numpy()
            # numpy (refine) and torch (trainer) sum 30 float32 values in their own orders: a few ulps
            np.testing.assert_allclose(fed[hit[0]], train_c, atol=4e-7, rtol=0)
            np.testing.assert_allclose(fed[hit[0]], ref[int(ds.starts[i]):int(ds.starts[i]) + T].mean(0), atol=1e-6)
    assert shared >= len(ds) // 2
