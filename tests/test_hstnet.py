"""HST-Net blocks against brute-force references, overfitting, and the trainer's files/resume/DDP."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from cli import cli
from hoidata.perturb import mode_sigmas
from hoidata.torchdata import ChunkAwareSampler, WindowDataset
from hstnet.bases import gaussian_lowpass
from hstnet.model import (HierarchicalTemporalEncoder, HSTNet, PointNetSpatialEncoder, ReconstructionDecoder,
                          SpatialBlock, ball_query, farthest_point_sample, preset)
from hstnet.checkpoint import load_checkpoint, model_from_checkpoint
from hstnet.train import TrainConfig, build_parser, stop_after, train
from pipelines.perturb import perturb_store

ROOT = Path(__file__).resolve().parents[1]


def fps_reference(x: np.ndarray, m: int) -> list[int]:
    """Textbook farthest point sampling, one point at a time, from index 0."""
    chosen = [0]
    d = np.full(len(x), np.inf)
    for _ in range(m - 1):
        d = np.minimum(d, ((x - x[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(np.argmax(d)))
    return chosen


def test_fps_matches_reference():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(3, 200, 3))
    got = farthest_point_sample(torch.tensor(x), 37).numpy()
    for b in range(3):
        assert got[b].tolist() == fps_reference(x[b], 37)


def test_ball_query_matches_brute_force():
    rng = np.random.default_rng(1)
    x = rng.random((2, 300, 3))
    c = x[:, :40]
    got = ball_query(torch.tensor(x), torch.tensor(c), 0.15, 8).numpy()
    for b in range(2):
        for i in range(40):
            d = np.linalg.norm(x[b] - c[b, i], axis=1)
            inside = set(np.flatnonzero(d <= 0.15).tolist())
            nearest = np.argsort(d, kind="stable")[:8]
            want = [j if d[j] <= 0.15 else nearest[0] for j in nearest]
            assert set(got[b, i].tolist()) <= inside | {int(nearest[0])}
            np.testing.assert_allclose(np.sort(d[got[b, i]]), np.sort(d[want]), atol=1e-12)


@pytest.fixture(scope="module")
def template():
    from hoidata.synth.hand_model import build_hand_arrays

    return torch.tensor(build_hand_arrays()["v_template"], dtype=torch.float32)


@pytest.mark.parametrize("name", ["paper", "tiny"])
def test_shapes_through_every_block(name, template):
    cfg = preset(name)
    b, t, v = 1, cfg.window, 778
    x = template[None, None].expand(b, t, v, 3).contiguous() + 0.001 * torch.randn(b, t, v, 3)
    feat = 0.01 * torch.randn(b, t, v, 3)
    net = HSTNet(cfg, template).eval()
    R, tr = _pose(b, t)
    xn, fn = net.normalise(x, feat, torch.zeros(b, 3), R, tr)
    r = torch.cat([fn, xn], -1)
    with torch.no_grad():
        blk = net.spatial.blocks[0]
        centre, f0 = blk(xn.reshape(b * t, v, 3), r.reshape(b * t, v, 6))
        assert centre.shape == (b * t, v // 2, 3) and f0.shape == (b * t, v // 2, cfg.spatial_dims[0])
        s = net.spatial(xn.reshape(b * t, v, 3), r.reshape(b * t, v, 6))
        assert s.shape == (b * t, cfg.d_model)
        s2 = net.temporal(s.reshape(b, t, -1))
        assert s2.shape == (b, t, cfg.d_model)
        lows = [gaussian_lowpass(xn, sg) - xn for sg in cfg.decoder_lowpass]
        if cfg.base == "mix":  # the window mean is one more track; the head adds a logit per track
            lows.append(xn.mean(dim=1, keepdim=True) - xn)
        out = net.decoder(s2, torch.cat([r] + lows, -1))
        assert out.shape == (b, t, v, 3 + (len(lows) if cfg.base == "mix" else 0))
        assert net(x, feat, torch.zeros(b, 3), R, tr).shape == (b, t, v, 3)
    if name == "paper":
        assert cfg.d_model == 256 and cfg.heads == 8 and cfg.ff == 1024 and cfg.layers == 4 and cfg.bin_size == 5
        assert len(net.spatial.blocks) == 4 and cfg.decoder_dims[-1] == 16


def test_ablation_switches(template):
    for temporal in ("short-long", "long-only"):
        enc = HierarchicalTemporalEncoder(preset("tiny", temporal=temporal))
        assert enc(torch.randn(2, 30, 64)).shape == (2, 30, 64)
    pn = PointNetSpatialEncoder(preset("tiny"), 6)
    assert pn(torch.randn(4, 778, 3), torch.randn(4, 778, 6)).shape == (4, 64)
    # bbox-corner features: 24 per vertex
    net = HSTNet(preset("tiny", feature_dim=24), template)
    out = net(torch.randn(1, 30, 778, 3) * 0.05, torch.randn(1, 30, 778, 24) * 0.05, torch.zeros(1, 3), *_pose(1, 30))
    assert out.shape[-1] == 3


def _pose(b: int, t: int, random: bool = False):
    """Object poses (B,T,3,3), (B,T,3): identity, or random proper rotations and shifts."""
    if not random:
        return torch.eye(3).expand(b, t, 3, 3).contiguous(), torch.zeros(b, t, 3)
    from scipy.spatial.transform import Rotation

    R = torch.tensor(Rotation.random(b * t, random_state=3).as_matrix(), dtype=torch.float32).reshape(b, t, 3, 3)
    return R, 0.3 * torch.randn(b, t, 3)


@pytest.mark.parametrize("frame", ["window", "object"])
def test_residual_net_starts_as_identity(template, frame):
    """Zero head, no low-pass: the output is the input, whatever the object's pose (the
    object frame's normalisation and its inverse cancel)."""
    net = HSTNet(preset("tiny", frame=frame, base="input"), template).eval()
    x = torch.randn(2, 30, 778, 3) * 0.05
    with torch.no_grad():
        out = net(x, torch.randn(2, 30, 778, 3) * 0.01, torch.zeros(2, 3), *_pose(2, 30, random=True))
    torch.testing.assert_close(out, x, atol=2e-6, rtol=0)


def test_fixed_base_starts_as_object_frame_smoothing(template):
    """base='lowpass': the correction is added to a Gaussian low-pass (base_sigma) of the
    input in the object's frame: at initialisation the output is that, computed with scipy."""
    from scipy.ndimage import gaussian_filter1d

    cfg = preset("tiny", base="lowpass", base_sigma=4.0)
    net = HSTNet(cfg, template).eval()
    x = torch.randn(1, 30, 778, 3, dtype=torch.float64) * 0.05
    R, t = (a.double() for a in _pose(1, 30, random=True))
    with torch.no_grad():
        out = net.double()(x, torch.zeros_like(x), torch.zeros(1, 3, dtype=torch.float64), R, t)
    xn, Rn, tn = x[0].numpy(), R[0].numpy(), t[0].numpy()
    local = np.einsum("fvj,fij->fvi", xn - tn[:, None], Rn)          # (w - t) R^T
    smooth = gaussian_filter1d(local, cfg.base_sigma, axis=0, mode="nearest")
    expect = np.einsum("fvi,fij->fvj", smooth, Rn) + tn[:, None]      # local R + t
    np.testing.assert_allclose(out[0].numpy(), expect, atol=1e-9)


def _object_frame_reference(x, R, t, tracks_fn):
    """Map ``x (T, V, 3)`` into the object's frame with numpy, apply ``tracks_fn`` there, map back."""
    local = np.einsum("fvj,fij->fvi", x - t[:, None], R)             # (w - t) R^T
    return [np.einsum("fvi,fij->fvj", tr, R) + t[:, None] for tr in tracks_fn(local)]


def test_base_mix_starts_as_even_mix_and_can_pick_the_window_mean(template):
    """base='mix': zero head -> the even mix of the object-frame Gaussian low-passes (scipy) and
    the window mean; a large logit on the last candidate -> exactly the window mean."""
    from scipy.ndimage import gaussian_filter1d

    cfg = preset("tiny")  # the CPU presets mix
    assert cfg.base == "mix" and cfg.base_sigma is None
    net = HSTNet(cfg, template).double().eval()
    x = torch.randn(1, 30, 778, 3, dtype=torch.float64) * 0.05
    R, t = (a.double() for a in _pose(1, 30, random=True))
    xn, Rn, tn = x[0].numpy(), R[0].numpy(), t[0].numpy()
    tracks = _object_frame_reference(xn, Rn, tn, lambda loc: [
        gaussian_filter1d(loc, sg, axis=0, mode="nearest") for sg in cfg.decoder_lowpass]
        + [np.broadcast_to(loc.mean(axis=0), loc.shape)])
    with torch.no_grad():
        out = net(x, torch.zeros_like(x), torch.zeros(1, 3, dtype=torch.float64), R, t)
        np.testing.assert_allclose(out[0].numpy(), np.mean(tracks, axis=0), atol=1e-9)
        net.decoder.head.bias[3:] = torch.tensor([0.0] * len(cfg.decoder_lowpass) + [80.0], dtype=torch.float64)
        out = net(x, torch.zeros_like(x), torch.zeros(1, 3, dtype=torch.float64), R, t)
    np.testing.assert_allclose(out[0].numpy(), tracks[-1], atol=1e-9)


def _gate_case(cfg, template):
    """A double-precision net of ``cfg``, a random 30-frame window ``x`` with object poses
    ``R, t``, and with numpy: the window in the object's frame ``local (T, V, 3)``, its scipy
    low-passes ``lows`` and each one's mean distance from the window mean ``dep (T, n) cm``."""
    from scipy.ndimage import gaussian_filter1d

    net = HSTNet(cfg, template).double().eval()
    x = torch.randn(1, 30, 778, 3, dtype=torch.float64) * 0.05
    R, t = (a.double() for a in _pose(1, 30, random=True))
    local = np.einsum("fvj,fij->fvi", x[0].numpy() - t[0].numpy()[:, None], R[0].numpy())
    lows = [gaussian_filter1d(local, sg, axis=0, mode="nearest") for sg in cfg.decoder_lowpass]
    dep = np.stack([np.linalg.norm(lo - local.mean(axis=0), axis=-1).mean(axis=-1) for lo in lows], -1) * 100
    return net, x, R, t, local, lows, dep


def test_frame_gate_reads_each_frames_departures_and_weighs_each_frame(template):
    """gate='frame': the gate's inputs are, per frame, each low-pass's mean distance (cm) from
    the window mean beside the window's average of it (numpy, object frame); its (B, T, K)
    logits weigh each frame's candidates: the window mean for the first half, sigma 1 after."""
    cfg = preset("tiny", gate="frame")
    net, x, R, t, local, lows, dep = _gate_case(cfg, template)
    Rn, tn = R[0].numpy(), t[0].numpy()
    feats = np.concatenate([dep, np.broadcast_to(dep.mean(axis=0), dep.shape)], -1)
    seen = {}
    pick = torch.zeros(1, 30, len(cfg.decoder_lowpass) + 1, dtype=torch.float64)
    pick[0, :15, -1], pick[0, 15:, 0] = 80.0, 80.0
    hooks = [net.mix_gate.mlp.register_forward_hook(lambda m, i, o: seen.setdefault("in", i[0])),
             net.mix_gate.register_forward_hook(lambda m, i, o: pick)]
    with torch.no_grad():
        out = net(x, torch.zeros_like(x), torch.zeros(1, 3, dtype=torch.float64), R, t)
    for h in hooks:
        h.remove()
    np.testing.assert_allclose(seen["in"][0].numpy(), np.concatenate([feats, np.log(feats)], -1), rtol=1e-9)
    want = np.concatenate([np.broadcast_to(local.mean(axis=0), local.shape)[:15], lows[0][15:]])
    np.testing.assert_allclose(out[0].numpy(), np.einsum("fvi,fij->fvj", want, Rn) + tn[:, None], atol=1e-9)


def test_temporal_gate_reads_departures_and_speeds_and_sees_its_neighbours(template):
    """gate='temporal': the gate's first convolution reads, per frame, the frame gate's
    departures, then the speed (mm/frame, central differences, edges replicated) of the mean
    vertex of the two widest low-passes, then the logs of all of them (numpy, object frame);
    its logits are per frame, and a change to one frame's inputs moves the logits of the
    frames within 8 of it (two 9-frame convolutions) and of no farther one."""
    cfg = preset("tiny", gate="temporal")
    net, x, R, t, local, lows, dep = _gate_case(cfg, template)
    widest = np.argsort(cfg.decoder_lowpass)[-2:]
    speed = []
    for i in widest:
        c = np.pad(lows[i].mean(axis=1), ((1, 1), (0, 0)), mode="edge")      # (T + 2, 3) metres
        speed.append(np.linalg.norm(c[2:] - c[:-2], axis=-1) / 2 * 1000)     # mm/frame
    feats = np.concatenate([dep, np.broadcast_to(dep.mean(axis=0), dep.shape), np.stack(speed, -1)], -1)
    seen = {}
    hook = net.mix_gate.mlp.register_forward_hook(lambda m, i, o: seen.update(inp=i[0], out=o))
    with torch.no_grad():
        for p in net.mix_gate.parameters():   # a gate that is not zero-initialised, so its logits vary
            p.copy_(torch.randn_like(p) * 0.3)
        net(x, torch.zeros_like(x), torch.zeros(1, 3, dtype=torch.float64), R, t)
        hook.remove()
        f = seen["inp"].clone()
        nudged = f.clone()
        nudged[:, :, 15] += 1.0                 # every input of one frame changed
        moved = (net.mix_gate.mlp(nudged) - net.mix_gate.mlp(f)).abs().amax(dim=1)[0]
    want = np.concatenate([feats, np.log(np.maximum(feats, 1e-2))], -1)
    np.testing.assert_allclose(seen["inp"][0].numpy().T, want, rtol=1e-9)
    assert seen["out"].shape == (1, len(cfg.decoder_lowpass) + 1, 30)
    assert (moved[7:24] > 1e-6).all() and (moved[:7] == 0).all() and (moved[24:] == 0).all()


def test_temporal_gate_needs_the_speeds_it_reads():
    from hstnet.bases import MixGate

    with pytest.raises(ValueError, match="needs the indices of the low-passes"):
        MixGate(4, 5, 10.0, kind="temporal")
    with pytest.raises(ValueError, match="gate must be one of window, frame, temporal"):
        MixGate(4, 5, 10.0, kind="vertex")


@pytest.mark.parametrize("overrides, message", [
    ({"base": "mix", "decoder_lowpass": ()}, "base='mix' needs at least one decoder_lowpass"),
    ({"base": "lowpass"}, "base='lowpass' needs base_sigma > 0"),
    ({"base": "lowpass", "base_sigma": 0.0}, "base='lowpass' needs base_sigma > 0"),
    ({"base": "mix", "base_sigma": 4.0}, "base_sigma is used only with base='lowpass', not base='mix'"),
    ({"base": "input", "base_sigma": 4.0}, "base_sigma is used only with base='lowpass'"),
    ({"base": "residual"}, "base must be one of none, input, lowpass, mix"),
    ({"decoder_lowpass": (1.0, 0.0)}, "decoder_lowpass sigmas must be > 0"),
    ({"gate": "vertex"}, "gate must be one of window, frame, temporal"),
])
def test_base_parameters_are_checked(template, overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        HSTNet(preset("tiny", **overrides), template)


def test_base_none_predicts_positions_outright(template):
    """base='none': the output is the decoder's output itself; with a zero head, the window's
    normalisation undone on zeros (the window centre), whatever the input."""
    net = HSTNet(preset("tiny", base="none", frame="window"), template).eval()
    centre = torch.tensor([[0.1, -0.2, 0.3]])
    with torch.no_grad():
        out = net(torch.randn(1, 30, 778, 3) * 0.05, torch.randn(1, 30, 778, 3) * 0.01, centre, *_pose(1, 30))
    torch.testing.assert_close(out, centre[:, None, None, :].expand_as(out), atol=0, rtol=0)


@pytest.fixture(scope="module")
def tstore(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("train") / "t.zarr"
    shutil.copytree(store, out)
    perturb_store(out, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    return out


def test_dataset_items_and_chunk_aware_order(tstore):
    ds = WindowDataset(tstore, "train", "perturbed/balanced")
    item = ds[3]
    assert item["verts_in"].shape == (30, 778, 3) and item["feat_in"].shape == (30, 778, 3)
    assert item["joints_gt"].shape == (30, 21, 3) and item["object_points"].shape[1] == 3
    import zarr

    g = zarr.open_group(str(tstore), mode="r")
    s = int(g["train/windows/start"][3])
    np.testing.assert_array_equal(item["verts_in"], g["train/perturbed/balanced/hand/verts"][s:s + 30])
    np.testing.assert_array_equal(item["verts_gt"], g["train/hand/verts"][s:s + 30])
    sampler = ChunkAwareSampler(ds, seed=1)
    order = list(sampler)
    assert sorted(order) == list(range(len(ds)))
    chunks = [ds.chunk_of(i) for i in order]
    assert sum(a != b for a, b in zip(chunks[:-1], chunks[1:])) == len(set(chunks)) - 1  # grouped by chunk
    sampler.set_epoch(1)
    assert list(sampler) != order
    ranks = [list(ChunkAwareSampler(ds, seed=1, num_replicas=2, rank=r)) for r in (0, 1)]
    assert len(ranks[0]) == len(ranks[1]) and set(ranks[0]) | set(ranks[1]) == set(range(len(ds)))


def test_overfits_a_window(tstore, template):
    """One 10-frame window, positions predicted outright (no residual): the loss must fall >= 10x."""
    torch.manual_seed(0)
    ds = WindowDataset(tstore, "train", "perturbed/balanced")
    batch = {k: torch.as_tensor(ds[0][k][None, :10])
             for k in ("verts_in", "feat_in", "verts_gt", "object_centre", "rotation", "translation")}
    net = HSTNet(preset("tiny", base="none", norm=True, window=10), template)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(250):
        pred = net(batch["verts_in"], batch["feat_in"], batch["object_centre"].mean(1), batch["rotation"],
                   batch["translation"])
        loss = (((pred - batch["verts_gt"]) / 0.1) ** 2).sum(-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert min(losses[-10:]) < losses[0] / 10, (losses[0], losses[-10:])


def test_tiny_run_writes_its_files_and_resumes(tstore, tmp_path):
    run = tmp_path / "run"
    args = ["train", str(tstore), "--view", "perturbed/balanced", "--out", str(run), "--preset", "tiny",
            "--steps", "6", "--batch-size", "4", "--val-every", "3", "--log-every", "2", "--quiet"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    for f in ("config.json", "log.jsonl", "last.pt", "best.pt"):
        assert (run / f).exists(), f
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["model_config"]["preset"] == "tiny" and cfg["store_params_hash"] and cfg["train"]["lr"] == 3e-4
    lines = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines()]
    assert {"step", "loss", "lr", "windows_per_s"} <= set(lines[0])
    assert any("val_mpjpe_mm" in ln for ln in lines)
    # without --resume an existing run is refused; with it, the step count continues
    r = CliRunner().invoke(cli, args)
    assert r.exit_code != 0 and "--resume" in r.output
    args[args.index("6")] = "10"
    r = CliRunner().invoke(cli, args + ["--resume"])
    assert r.exit_code == 0, r.output
    assert load_checkpoint(run / "last.pt")["step"] == 10
    steps = [ln["step"] for ln in map(json.loads, (run / "log.jsonl").read_text().splitlines()) if "loss" in ln]
    assert steps == sorted(steps) and steps[-1] == 10


def test_resume_mid_run_equals_uninterrupted(tstore, tmp_path):
    base = dict(store=str(tstore), view="perturbed/balanced", preset="tiny", steps=6, batch_size=4,
                val_every=100, log_every=1)
    train(TrainConfig(out=str(tmp_path / "a"), **base))
    with stop_after(4):
        train(TrainConfig(out=str(tmp_path / "b"), **base))
    assert load_checkpoint(tmp_path / "b" / "last.pt")["step"] == 4
    train(TrainConfig(out=str(tmp_path / "b"), **base), resume=True)
    a, b = load_checkpoint(tmp_path / "a" / "last.pt"), load_checkpoint(tmp_path / "b" / "last.pt")
    assert a["step"] == b["step"] == 6
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], atol=1e-6, rtol=1e-5)
    assert torch.equal(a["rng_torch"], b["rng_torch"])


def test_ema_checkpoint_holds_the_average_of_the_trained_weights(tstore, tmp_path):
    """With ``ema``, a checkpoint's "model" is the running average of the weights after each
    step (decay d: E1 = W1, Ek = d E(k-1) + (1 - d) Wk), computed here from the plain run's
    weights after each of its steps; "train_model" is the plain run's; a resumed EMA run
    equals an uninterrupted one."""
    base = dict(store=str(tstore), view="perturbed/balanced", preset="tiny", steps=4, batch_size=4,
                val_every=100, log_every=1)
    plain = []
    for k in range(1, 5):  # the plain run's weights after each step (a resume equals the whole run)
        with stop_after(1):
            train(TrainConfig(out=str(tmp_path / "plain"), **base), resume=k > 1)
        plain.append(load_checkpoint(tmp_path / "plain" / "last.pt")["model"])
    d = 0.7
    train(TrainConfig(out=str(tmp_path / "ema"), ema=d, **base))
    with stop_after(2):
        train(TrainConfig(out=str(tmp_path / "ema-r"), ema=d, **base))
    train(TrainConfig(out=str(tmp_path / "ema-r"), ema=d, **base), resume=True)
    ema, resumed = load_checkpoint(tmp_path / "ema" / "last.pt"), load_checkpoint(tmp_path / "ema-r" / "last.pt")
    assert ema["step"] == resumed["step"] == 4
    params = dict(model_from_checkpoint(ema, "ema.pt").named_parameters())
    moved = 0
    for name, w in plain[-1].items():
        if name not in params:
            torch.testing.assert_close(ema["model"][name], w)  # buffers: the model's
            continue
        expect = plain[0][name].double()
        for step in plain[1:]:
            expect = d * expect + (1 - d) * step[name].double()
        torch.testing.assert_close(ema["model"][name].double(), expect, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(ema["train_model"][name], w, atol=1e-6, rtol=1e-5)
        torch.testing.assert_close(resumed["model"][name], ema["model"][name], atol=1e-6, rtol=1e-5)
        moved += not torch.allclose(expect.float(), w)
    assert moved  # the average is not the last weights
    from hoidata.errors import HoiError

    with pytest.raises(HoiError, match="--ema"):
        TrainConfig(store=str(tstore), out=str(tmp_path / "x"), ema=1.0)


@pytest.mark.slow
def test_ddp_two_processes_on_cpu(tstore, tmp_path):
    run = tmp_path / "ddp"
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(29500 + os.getpid() % 1000), "-m", "hstnet.train", str(tstore), "--view",
           "perturbed/balanced", "--out", str(run), "--preset", "tiny", "--steps", "3", "--batch-size", "2",
           "--val-every", "3", "--device", "cpu", "--quiet"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-3000:]
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["world_size"] == 2
    assert load_checkpoint(run / "last.pt")["step"] == 3


def test_checkpoint_from_before_new_config_fields_loads_as_trained(template):
    """A tiny checkpoint written before frame/base_sigma/decoder_lowpass/base_mix existed
    rebuilds with HSTNetConfig's defaults (what it was trained with), not today's preset."""

    old = HSTNet(preset("tiny", frame="window", base="input", decoder_lowpass=()), template)
    cfg = {"preset": "tiny", **old.cfg.to_dict(), "residual": True}
    for key in ("frame", "base", "base_sigma", "decoder_lowpass"):
        del cfg[key]
    ckpt = {"model_name": "hstnet", "model_config": cfg, "model": old.state_dict(), "template": template}
    net = model_from_checkpoint(ckpt)
    assert net.cfg.frame == "window" and net.cfg.base == "input" and net.cfg.base_sigma is None
    assert net.cfg.decoder_lowpass == ()


def _switches_config(residual, base_sigma, base_mix, decoder_lowpass):
    """A tiny HST-Net model_config as checkpoints wrote it with the four switches (by hand)."""
    cfg = {"preset": "tiny", **preset("tiny").to_dict()}
    del cfg["base"]
    cfg.update(residual=residual, base_sigma=base_sigma, base_mix=base_mix, decoder_lowpass=list(decoder_lowpass))
    return cfg


@pytest.mark.parametrize("residual, base_sigma, base_mix, decoder_lowpass, base, sigma", [
    (True, 4.0, True, [1.0, 2.0, 4.0, 8.0], "mix", None),       # the tiny and small presets
    (True, 0.0, False, [], "input", None),                       # the paper preset
    (True, 4.0, False, [1.0, 2.0, 4.0, 8.0], "lowpass", 4.0),
    (True, 3.0, False, [], "lowpass", 3.0),
    (True, -1.0, False, [2.0], "input", None),                   # sigma <= 0 added the correction to the input
    (False, 4.0, False, [1.0, 2.0], "none", None),
    (False, 0.0, False, [], "none", None),
])
def test_checkpoint_switches_map_to_one_base(residual, base_sigma, base_mix, decoder_lowpass, base, sigma):
    from hstnet.checkpoint import hstnet_config

    old = _switches_config(residual, base_sigma, base_mix, decoder_lowpass)
    new = hstnet_config(old)
    assert new["base"] == base and new["base_sigma"] == sigma
    assert not {"residual", "base_mix"} & set(new)
    assert {k: v for k, v in new.items() if k not in ("base", "base_sigma")} == \
        {k: v for k, v in old.items() if k not in ("residual", "base_sigma", "base_mix")}


def test_checkpoint_switches_that_built_no_model_are_refused():
    from hoidata.errors import HoiError
    from hstnet.checkpoint import hstnet_config

    with pytest.raises(HoiError, match=r"^ck\.pt: field 'model_config': base_mix=True with residual=False"):
        hstnet_config(_switches_config(False, 4.0, True, [1.0]), "ck.pt")
    with pytest.raises(HoiError, match=r"^ck\.pt: field 'model_config': base_sigma is nan, not a finite number"):
        hstnet_config(_switches_config(True, float("nan"), False, []), "ck.pt")


@pytest.mark.parametrize("residual, base_sigma, base_mix, new", [
    (True, 3.0, False, {"base": "lowpass", "base_sigma": 3.0}),
    (False, 4.0, False, {"base": "none"}),
    (True, 4.0, True, {}),
])
def test_checkpoint_with_switches_gives_the_outputs_it_was_written_with(template, residual, base_sigma, base_mix, new):
    """A checkpoint whose model_config has the switches rebuilds a network with the same
    tensors and bit-identical outputs (eval and, with the same seed, dropout) as the network
    of the base they describe; the model_config of new checkpoints has ``base`` instead."""
    from hstnet.registry import build_model

    torch.manual_seed(0)
    ref, written = build_model("hstnet", {"preset": "tiny", "dropout": 0.1, **new}, template)
    assert written["base"] == new.get("base", "mix") and not {"residual", "base_mix"} & set(written)
    with torch.no_grad():  # off the zero-initialised head, so the base and the correction both show
        for p in ref.parameters():
            p.add_(0.01 * torch.randn_like(p))
    old = {**_switches_config(residual, base_sigma, base_mix, ref.cfg.decoder_lowpass), "dropout": 0.1}
    ckpt = {"model_name": "hstnet", "model_config": old, "model": ref.state_dict(), "template": template}
    net = model_from_checkpoint(ckpt)
    assert [(k, v.shape) for k, v in net.state_dict().items()] == [(k, v.shape) for k, v in ref.state_dict().items()]
    x = template[None, None] + 0.01 * torch.randn(2, 30, 778, 3)
    args = (x, 0.02 * torch.randn_like(x), torch.zeros(2, 3), *_pose(2, 30, random=True))
    for mode in ("eval", "train"):
        outs = []
        for m in (ref, net):
            getattr(m, mode)()
            torch.manual_seed(1)
            with torch.no_grad():
                outs.append(m(*args))
        assert torch.equal(outs[0], outs[1]), mode


# --------------------------------------------------------------------------- python -m hstnet.train


def _module(args, timeout=600):
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1")
    return subprocess.run([sys.executable, "-m", "hstnet.train", *map(str, args)], env=env, capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


def test_module_entry_trains_like_hoi_train(tstore, tmp_path):
    """``python -m hstnet.train`` (argparse, no click) runs the same run as ``hoi train`` with the
    same options: the same config, log and weights."""
    opts = ["--view", "perturbed/balanced", "--preset", "tiny", "--steps", "3", "--batch-size", "2",
            "--val-every", "3", "--log-every", "1", "--device", "cpu", "--seed", "2", "--quiet"]
    p = _module([tstore, "--out", tmp_path / "m", "--loader-workers", "0", *opts])
    assert p.returncode == 0, p.stderr[-3000:]
    assert p.stdout.strip().startswith(f"run {tmp_path / 'm'}: step 3, best val MPJPE")
    r = CliRunner().invoke(cli, ["train", str(tstore), "--out", str(tmp_path / "c"), "--loader-workers", "0", *opts])
    assert r.exit_code == 0, r.output
    a, b = load_checkpoint(tmp_path / "m" / "last.pt"), load_checkpoint(tmp_path / "c" / "last.pt")
    assert a["step"] == b["step"] == 3
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    ca = json.loads((tmp_path / "m" / "config.json").read_text())["train"]
    cb = json.loads((tmp_path / "c" / "config.json").read_text())["train"]
    assert ca.pop("out") != cb.pop("out") and ca == cb
    assert ca["seed"] == 2 and ca["batch_size"] == 2 and ca["preset"] == "tiny" and ca["workers"] == 0

    def losses(run):
        return [json.loads(ln)["loss"] for ln in (run / "log.jsonl").read_text().splitlines() if "loss" in ln]

    assert losses(tmp_path / "m") == losses(tmp_path / "c") and len(losses(tmp_path / "m")) == 3


def test_module_entry_errors_are_one_line(tstore, tmp_path):
    bad = [
        (["--out", tmp_path / "x", "--batch-size", "0"], "--batch-size", 2),
        (["--out", tmp_path / "x", "--lr", "nan"], "--lr", 2),
        (["--out", tmp_path / "x", "--bogus"], "--bogus", 2),
        (["--view", "perturbed/balanced"], "--out", 2),  # --out is required, as in hoi train
        (["--out", tmp_path / "x", "--resume", "--overwrite"], "exclude each other", 2),
        (["--out", tmp_path / "x", "--config", tmp_path / "none.json"], "none.json", 2),
    ]
    for args, named, code in bad:
        p = _module([tstore, *args], timeout=120)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == code and len(lines) == 1 and lines[0].startswith("error: "), (args, p.stderr)
        assert named in lines[0] and "Traceback" not in p.stderr and "usage:" not in p.stderr, (args, p.stderr)
    # a HoiError from the run (a view the store lacks): the very line and exit code of hoi train
    args = [str(tstore), "--view", "perturbed/nope", "--out", str(tmp_path / "y"), "--quiet"]
    p = _module(args, timeout=120)
    r = CliRunner().invoke(cli, ["train", *args])
    assert p.returncode == r.exit_code != 0
    assert p.stderr.strip() == r.stderr.strip() and "perturbed/nope" in p.stderr and len(p.stderr.splitlines()) == 1
    assert not (tmp_path / "y" / "last.pt").exists()


def test_module_parser_has_every_hoi_train_option(capsys):
    """Every option of ``hoi train`` exists in ``python -m hstnet.train`` with its default and
    choices; ``--workers`` is the old name of ``--loader-workers`` in both."""
    import click

    from hstnet.train import config_from_args, parse_args

    parser = build_parser()
    actions = {s: a for a in parser._actions for s in a.option_strings}
    command = cli.commands["train"]
    defaults = command.make_context("train", ["S", "--out", "o"]).params  # click's values when not given
    for param in command.params:
        if not isinstance(param, click.Option):
            continue
        for flag in param.opts:
            assert flag in actions, flag
            act = actions[flag]
            if param.required:
                assert act.required, flag
            else:
                assert act.default == defaults[param.name], (flag, act.default, defaults[param.name])
            if isinstance(param.type, click.Choice):
                assert list(act.choices) == list(param.type.choices), flag
            if param.is_flag:
                assert act.nargs == 0, flag
    assert parse_args(["S", "--out", "o", "--loader-workers", "3"]).workers == 3
    assert capsys.readouterr().err == ""
    assert parse_args(["S", "--out", "o", "--workers", "2"]).workers == 2
    assert capsys.readouterr().err.strip() == ("warning: python -m hstnet.train: --workers is now --loader-workers "
                                               "(the old name goes in the next release)")
    with pytest.raises(SystemExit) as e:
        parse_args(["S", "--out", "o", "--workers", "2", "--loader-workers", "1"])
    assert e.value.code == 2 and "give --loader-workers only" in capsys.readouterr().err
    cfg = config_from_args(parse_args(["S", "--out", "o", "--spatial", "pointnet", "--steps", "5"]))
    assert cfg.store == "S" and cfg.steps == 5 and cfg.model_overrides == {"spatial": "pointnet"}
    assert cfg.lr == TrainConfig(store="S").lr and cfg.val_every == TrainConfig(store="S").val_every
    assert cfg.workers == 0 and cfg.out == "o"
