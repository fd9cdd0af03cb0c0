"""HST-Net's mix gate trained alone: what each ``gate`` kind can learn (docs/hstnet.md).

With ``base="mix"`` HST-Net's output is a mix of low-passes of its window plus the decoder's
correction, and the decoder's share of the output is small (``benchmarks/decoder_share.py``).
So the gate's design can be judged without the network around it, in a minute or two per
gate instead of a training run: this script trains :class:`hstnet.bases.MixGate` of each
``--gate`` kind (the tiny preset's candidates) by itself on windows of the train split's
perturbed view every T/4 frames (in the object's frame, as the CPU presets see it), then refines the test split with it (windows every ``--stride`` frames,
blended as ``hoi refine`` blends them) and prints the MPJPE (16 joints, mm) of the mix.

The gate reads the same tracks as inside the model (all 778 vertices); the mix is taken
on the joints (the regressor is linear, so the joints of a mix are the mix of the joints).
No decoder, no per-vertex logits, no post-optimisation: the figures are the gate's part.

    python benchmarks/gate_alone.py data/res120.zarr --view perturbed/balanced \\
        --test-store data/res.zarr --test-view perturbed/balanced --window 120 --gate frame --gate temporal
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from hoidata import open_store
from hstnet.bases import GATES, CorrectionBase, gaussian_lowpass
from hstnet.model import PRESETS
from hstnet.refine import blend, clip_window_starts, longest_window


def object_frame(store_path: str, split: str, view: str):
    """``(x, gt, jreg, starts, lengths)``: the view's and the truth's vertices in the object's
    frame ``(F, 778, 3)`` float32 metres, the joint regressor ``(16, 778)``, the clips."""
    sp = open_store(store_path)[split]
    x = sp.object_frame_verts(view).astype(np.float32)
    gt = sp.object_frame_verts("clean").astype(np.float32)
    starts, lengths = sp.clips
    return x, gt, sp.joint_regressor().astype(np.float32), starts, lengths


def candidates(joints: torch.Tensor, sigmas) -> torch.Tensor:
    """The mix's candidates for windows of joints ``(B, T, J, 3)``: ``(B, T, J, 3, K)``, the
    low-passes then the window mean (the order of ``CorrectionBase.tracks``)."""
    out = [gaussian_lowpass(joints, s) for s in sigmas]
    return torch.stack(out + [joints.mean(dim=1, keepdim=True).expand_as(joints)], dim=-1)


def mixed(gate, base: CorrectionBase, x: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """The gate's mix of ``joints (B, T, J, 3)``, its logits read from the tracks of ``x (B, T, V, 3)``."""
    w = torch.softmax(gate(base.tracks(x).decoder), dim=-1)          # (B, 1 or T, K)
    return (candidates(joints, base.lowpass) * w[:, :, None, None, :]).sum(dim=-1)


def train_and_test(train: tuple, test: tuple, gate_kind: str, window: int, steps: int, batch_size: int,
                   lr: float, seed: int, stride: int) -> tuple[float, float]:
    """Train one gate on ``train``'s windows, return (test MPJPE in mm, seconds of training)."""
    cfg = PRESETS["tiny"]
    base = CorrectionBase("mix", None, cfg.decoder_lowpass, cfg.scale, gate_kind)
    torch.manual_seed(seed)
    gate = base.gate()
    x, gt, jreg, starts, lengths = train
    idx = np.concatenate([a + clip_window_starts(n, window, window // 4)[:, None] + np.arange(window)
                          for a, n in zip(starts, lengths) if n >= window])
    xs = torch.as_tensor(x[idx] / cfg.scale)                         # (N, T, V, 3) normalised
    js = torch.as_tensor(np.einsum("jv,ntvk->ntjk", jreg, x[idx]))
    gj = torch.as_tensor(np.einsum("jv,ntvk->ntjk", jreg, gt[idx]))
    opt = torch.optim.Adam(gate.parameters(), lr=lr)
    g = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        b = torch.randint(0, len(idx), (batch_size,), generator=g)
        loss = (mixed(gate, base, xs[b], js[b]) - gj[b]).norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - t0
    x, gt, jreg, starts, lengths = test
    errs = []
    with torch.no_grad():
        for a, n in zip(starts, lengths):
            w = longest_window(n, window, cfg.bin_size)
            ss = clip_window_starts(n, w, stride)
            ii = a + ss[:, None] + np.arange(w)
            out = mixed(gate, base, torch.as_tensor(x[ii] / cfg.scale),
                        torch.as_tensor(np.einsum("jv,ntvk->ntjk", jreg, x[ii]))).numpy()
            est = blend(out, ss, n)
            errs.append(np.linalg.norm(est - np.einsum("jv,tvk->tjk", jreg, gt[a:a + n]), axis=-1).mean(axis=-1))
    return 1000 * float(np.concatenate(errs).mean()), seconds


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("store", help="the store whose train split the gate is fitted on")
    ap.add_argument("--view", required=True, help="its perturbed view, e.g. perturbed/balanced")
    ap.add_argument("--test-store", help="the store of the test split (default: the same)")
    ap.add_argument("--test-view", help="its perturbed view (default: --view)")
    ap.add_argument("--window", type=int, default=30, help="T, frames")
    ap.add_argument("--gate", action="append", choices=GATES,
                    help="the gate kinds to compare (repeatable; default all)")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--batch-size", type=int, default=2)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seeds", type=int, default=1, help="train each kind this many times (seeds 0..N-1)")
    ap.add_argument("--stride", type=int, default=15, help="frames between test windows (hoi refine's --stride)")
    a = ap.parse_args(argv)
    train = object_frame(a.store, "train", a.view)
    test = object_frame(a.test_store or a.store, "test", a.test_view or a.view)
    print(f"gate alone: train {a.store} {a.view}, test {a.test_store or a.store} {a.test_view or a.view}, "
          f"T={a.window}, {a.steps} steps x {a.batch_size}, lr {a.lr:g}; test MPJPE (16 joints), mm")
    for kind in a.gate or GATES:
        for seed in range(a.seeds):
            err, s = train_and_test(train, test, kind, a.window, a.steps, a.batch_size, a.lr, seed, a.stride)
            print(f"  gate={kind:<9s} seed {seed}: {err:7.3f}   ({s:.0f} s of training)", flush=True)


if __name__ == "__main__":
    main()
