"""MANO forward throughput (frames/s) for a few block sizes and thread counts.

    python benchmarks/mano_forward.py [--frames 8192]

Uses the synthetic MANO-format model (same layer as the pipeline). The baseline is a
block of 1 frame (a per-frame loop), run in the same process.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hoidata.mano import ManoLayer, load_mano  # noqa: E402
from hoidata.synth.hand_model import build_hand_arrays  # noqa: E402
from hoidata.synth.mano_file import write_mano_pkl  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8192)
    args = ap.parse_args()
    import torch

    with tempfile.TemporaryDirectory() as d:
        write_mano_pkl(build_hand_arrays("right"), Path(d) / "MANO_RIGHT.pkl")
        model = load_mano(d, "right")
    rng = np.random.default_rng(0)
    n = args.frames
    go, hp, tr = rng.normal(size=(n, 3)) * 0.3, rng.normal(size=(n, 24)), rng.normal(size=(n, 3))
    print(f"MANO forward, {n} frames, 24 PCA comps, torch {torch.__version__}")
    base = None
    for threads in (1, 2):
        torch.set_num_threads(threads)
        for block in (1, 64, 256, 1024, 4096):
            layer = ManoLayer(model, block=block)
            m = n if block >= 64 else 512  # the per-frame baseline on fewer frames
            layer(go[:64], hp[:64], tr[:64])  # warm-up
            t0 = time.perf_counter()
            layer(go[:m], hp[:m], tr[:m])
            rate = m / (time.perf_counter() - t0)
            if base is None:
                base = rate
            print(f"  threads {threads}  block {block:>5}: {rate:>9,.0f} frames/s  ({rate / base:5.1f}x block 1)")


if __name__ == "__main__":
    main()
