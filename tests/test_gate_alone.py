"""benchmarks/gate_alone.py: its figures are the gate's only if its mix is the model's."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

from hstnet.bases import CorrectionBase
from hstnet.model import PRESETS

_spec = importlib.util.spec_from_file_location(
    "gate_alone", Path(__file__).resolve().parents[1] / "benchmarks" / "gate_alone.py")
ga = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ga)


def test_mix_on_joints_is_the_joints_of_the_models_mix():
    """The script mixes joint candidates; the model mixes vertex tracks (CorrectionBase.add with a
    zero decoder). With a linear regressor the two agree: checked against scipy's low-pass and
    a random regressor, with a gate that is not an even mix."""
    cfg = PRESETS["tiny"]
    base = CorrectionBase("mix", None, cfg.decoder_lowpass, cfg.scale, "temporal")
    torch.manual_seed(0)
    gate = base.gate().double()
    with torch.no_grad():
        for p in gate.parameters():
            p.copy_(torch.randn_like(p) * 0.3)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 30, 778, 3)) * 0.05
    jreg = rng.random((16, 778))
    jreg /= jreg.sum(axis=1, keepdims=True)
    xt = torch.as_tensor(x)
    with torch.no_grad():
        got = ga.mixed(gate, base, xt, torch.as_tensor(np.einsum("jv,btvk->btjk", jreg, x))).numpy()
        tracks = base.tracks(xt)
        verts = base.add(torch.zeros(2, 30, 778, 3 + base.n_logits, dtype=torch.float64), tracks, gate).numpy()
    np.testing.assert_allclose(got, np.einsum("jv,btvk->btjk", jreg, verts), atol=1e-12)
    j = np.einsum("jv,btvk->btjk", jreg, x)
    cands = ga.candidates(torch.as_tensor(j), cfg.decoder_lowpass).numpy()
    for k, s in enumerate(cfg.decoder_lowpass):
        np.testing.assert_allclose(cands[..., k], gaussian_filter1d(j, s, axis=1, mode="nearest"), atol=1e-12)
    np.testing.assert_allclose(cands[..., -1], np.broadcast_to(j.mean(axis=1, keepdims=True), j.shape), atol=1e-12)
