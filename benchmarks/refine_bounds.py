"""How far a window-limited refiner can get on a store's test split (docs/results.md, "Bounds").

A refiner that sees ``T`` frames at a time and whose output is a mix of low-passes of its
input (the shape of HST-Net's ``base="mix"`` output, docs/hstnet.md) cannot do better than
the same mix chosen with the ground truth in hand. This script measures, on one perturbed
view, in one process, the MPJPE (16 MANO joints) and MPVPE in mm, unaligned, of:

- ``perturbed``: the input itself;
- ``gaussian-object sigma S``: the object-frame Gaussian (``hoi baseline --frame object``)
  for each S; the best of them is the smoothing baseline of Table 1;
- ``oracle gate, T frames``: per window, the one candidate (Gaussian low-passes of sigma
  1, 2, 4, 8 frames and the window mean, as HST-Net's tiny preset mixes) closest to the
  ground truth; windows every ``--stride`` frames, blended as ``hoi refine`` blends them;
- ``oracle per frame, T frames``: the same, the candidate picked per frame;
- ``oracle translation + sigma S``: each frame's translation noise removed exactly (the
  hand's mean vertex moved onto the truth's), then the object-frame Gaussian;
- ``oracle rigid + sigma S``: each frame's rigid noise (translation and rotation, Kabsch on
  the vertices) removed exactly, then the Gaussian: only the finger pose noise is left.

The oracle rows use the ground truth and are bounds, not methods: a learned model that
reads only its window can reach the gate rows at best by smoothing; below them it has to
recover each frame's noise from what the frame itself shows.

    python benchmarks/refine_bounds.py data/res.zarr --view perturbed/b --window 30 --window 120
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import gaussian_filter1d

from hoidata import open_store
from hstnet.model import PRESETS
from hstnet.refine import blend, clip_window_starts, longest_window

#: the candidates the tiny preset mixes: its decoder_lowpass sigmas, then the window mean
GATE_SIGMAS = PRESETS["tiny"].decoder_lowpass
BIN_SIZE = PRESETS["tiny"].bin_size


def window_candidates(x: np.ndarray, idx: np.ndarray) -> list[np.ndarray]:
    """The gate's candidates for the windows ``idx (W, T)`` of a clip ``x (L, V, 3)``: each
    ``(W, T, V, 3)``, the low-passes (edges replicated, as inside the model) then the mean."""
    w = x[idx]
    cands = [gaussian_filter1d(w, s, axis=1, mode="nearest") for s in GATE_SIGMAS]
    return cands + [np.broadcast_to(w.mean(axis=1, keepdims=True), w.shape)]


def oracle_gate(x: np.ndarray, gt: np.ndarray, window: int, stride: int, per_frame: bool) -> np.ndarray:
    """Blended oracle-gated estimate ``(L, V, 3)`` of one clip (``x``, ``gt`` in the object's frame)."""
    window = longest_window(len(x), window, BIN_SIZE)  # a shorter clip: as hoi refine windows it
    starts = clip_window_starts(len(x), window, stride)
    idx = starts[:, None] + np.arange(window)[None]
    g = gt[idx]
    best, best_err = None, None
    for c in window_candidates(x, idx):
        e = np.linalg.norm(c - g, axis=-1).mean(axis=-1)          # (W, T)
        if not per_frame:
            e = np.broadcast_to(e.mean(axis=1, keepdims=True), e.shape)
        if best is None:
            best, best_err = np.array(c), e.copy()
        else:
            take = e < best_err
            best[take], best_err[take] = c[take], e[take]
    return blend(best, starts, len(x))


def kabsch_onto(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Each frame of ``p (F, V, 3)`` moved rigidly onto ``q (F, V, 3)`` (least squares)."""
    pc, qc = p.mean(axis=1, keepdims=True), q.mean(axis=1, keepdims=True)
    h = np.einsum("fvi,fvj->fij", p - pc, q - qc)
    u, _, vt = np.linalg.svd(h)
    d = np.ones((len(p), 3))
    d[:, 2] = np.sign(np.linalg.det(u @ vt))
    rot = np.einsum("fij,fj,fjk->fik", u, d, vt)
    return np.einsum("fvi,fij->fvj", p - pc, rot) + qc


def bounds(store_path: str, view: str, split: str = "test", windows=(30,), stride: int = 15,
           sigmas=(2.0, 4.0, 6.0, 8.0, 12.0)) -> dict[str, tuple[float, float]]:
    """``{row: (MPJPE, MPVPE)}`` in mm over every frame of ``split`` (rows as in the module doc)."""
    sp = open_store(store_path)[split]
    x = sp.object_frame_verts(view)  # object frame: distances unchanged
    gt = sp.object_frame_verts("clean")
    jreg = sp.joint_regressor().astype(np.float64)
    starts, lengths = sp.clips

    def score(est: np.ndarray) -> tuple[float, float]:
        mpjpe = np.linalg.norm(np.einsum("jv,fvk->fjk", jreg, est - gt), axis=-1).mean()
        return 1000 * float(mpjpe), 1000 * float(np.linalg.norm(est - gt, axis=-1).mean())

    def per_clip(fn, arr: np.ndarray) -> np.ndarray:
        out = np.empty_like(arr)
        for a, n in zip(starts, lengths):
            out[a:a + n] = fn(arr[a:a + n], gt[a:a + n])
        return out

    def gauss(s):
        return lambda c, _g: gaussian_filter1d(c, s, axis=0, mode="nearest")

    rows = {"perturbed": score(x)}
    for s in sigmas:
        rows[f"gaussian-object sigma {s:g}"] = score(per_clip(gauss(s), x))
    for T in windows:
        rows[f"oracle gate, {T} frames"] = score(per_clip(lambda c, g: oracle_gate(c, g, T, stride, False), x))
        rows[f"oracle per frame, {T} frames"] = score(per_clip(lambda c, g: oracle_gate(c, g, T, stride, True), x))
    moved = x - (x.mean(axis=1, keepdims=True) - gt.mean(axis=1, keepdims=True))
    rigid = kabsch_onto(x, gt)
    for name, est in (("oracle translation", moved), ("oracle rigid", rigid)):
        for s in (2.0, 4.0, 6.0):
            rows[f"{name} + sigma {s:g}"] = score(per_clip(gauss(s), est))
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("store")
    ap.add_argument("--view", required=True, help="the perturbed view, e.g. perturbed/balanced")
    ap.add_argument("--split", default="test")
    ap.add_argument("--window", type=int, action="append", help="T, frames (repeatable; default 30)")
    ap.add_argument("--stride", type=int, default=15, help="frames between windows (hoi refine's --stride)")
    a = ap.parse_args(argv)
    rows = bounds(a.store, a.view, a.split, tuple(a.window or (30,)), a.stride)
    best = min((v for k, v in rows.items() if k.startswith("gaussian-object")), key=lambda v: v[0])
    print(f"{a.store} {a.split} {a.view}: MPJPE (16 joints) / MPVPE, mm; ratio = MPJPE / best smoother's")
    for k, (j, v) in rows.items():
        print(f"  {k:<36s} {j:7.3f} {v:7.3f}   {j / best[0]:.3f}")
    print(f"  {'40 % below the best smoother':<36s} {0.6 * best[0]:7.3f}")


if __name__ == "__main__":
    main()
