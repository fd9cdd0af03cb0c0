"""How much of a checkpoint's output its learned decoder makes (docs/results.md, Tables 3 and 4).

With ``base="mix"`` (the CPU presets) HST-Net's output is the decoder's correction added to a
mix of low-passed tracks, weighted by the window-level ``MixGate`` plus per-vertex logits from
the decoder's head (docs/hstnet.md). This script refines every clip of a view three times in
one process and prints the coarse MPVPE (mm, before post-optimisation) of each:

- ``full``: the network as trained;
- ``no correction``: the decoder's 3 correction channels set to zero (its logits kept);
- ``gate only``: every decoder output set to zero (the MixGate's mix of low-passes alone).

When the three agree, the encoder (and so the anchor, the spatial and the temporal blocks the
ablations swap) does not reach the output, and an ablation row measures the gate.

    python benchmarks/decoder_share.py data/res.zarr --view perturbed/balanced runs/abl-cv/best.pt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from hoidata import open_store
from hoidata.features import ANCHORS
from hstnet.checkpoint import load_checkpoint, model_from_checkpoint
from hstnet.refine import refine_clip

MODES = ("full", "no correction", "gate only")


def coarse_mpvpe(store_path: str, view: str, checkpoint: str, split: str = "test", stride: int = 15) -> dict:
    """Coarse MPVPE (mm) over every clip of ``split`` for each of :data:`MODES`."""
    sp = open_store(store_path)[split]
    src, clean = sp.view(view), sp.clean
    ckpt = load_checkpoint(checkpoint)
    model = model_from_checkpoint(ckpt, checkpoint).eval()
    window = int(ckpt["model_config"].get("window", 30))
    feat_name = ANCHORS[(ckpt.get("train_config") or {}).get("anchor", "closest-vertex")]
    clips = []
    for a, n in zip(*sp.clips):
        sl = slice(int(a), int(a + n))
        R = clean["object/rotation"][sl].astype(np.float64)
        t = clean["object/translation"][sl].astype(np.float64)
        clips.append((src["hand/verts"][sl], src[feat_name][sl], sp.object_centres(sl, R, t).astype(np.float32),
                      R.astype(np.float32), t.astype(np.float32), clean["hand/verts"][sl]))
    out = {}
    for mode in MODES:
        def zero(module, inputs, output, mode=mode):
            output = output.clone()
            output[..., :3] = 0  # the correction
            if mode == "gate only":
                output[..., 3:] = 0  # the per-vertex logits
            return output

        hook = model.decoder.register_forward_hook(zero) if mode != "full" else None
        err = [np.linalg.norm(refine_clip(model, v, f, c, window, stride, rotation=R, translation=t) - gt, axis=-1)
               .mean(axis=-1) for v, f, c, R, t, gt in clips]
        if hook is not None:
            hook.remove()
        out[mode] = 1000 * float(np.concatenate(err).mean())
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("store")
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--view", default="perturbed/balanced")
    ap.add_argument("--split", default="test")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"coarse MPVPE, mm, {args.split} split, view {args.view}")
    print(f"{'checkpoint':<40}" + "".join(f"{m:>15}" for m in MODES) + f"{'decoder share':>15}")
    for ck in args.checkpoints:
        r = coarse_mpvpe(args.store, args.view, ck, args.split)
        share = (r["gate only"] - r["full"]) / r["gate only"]
        print(f"{ck:<40}" + "".join(f"{r[m]:>15.3f}" for m in MODES) + f"{100 * share:>14.1f}%")


if __name__ == "__main__":
    main()
