"""Read a hoi store as a library (run by `make demo`): what another project does with one.

    python scripts/read_store.py demo-out/grab.zarr [--split test] [--view perturbed/balanced]

Prints the splits and views, the per-sequence joint error of the view against the clean
hand (mm), and as its last line the name and hand of the sequence-hand with the largest
error: the demo looks at that one with `hoi show` and `hoi export`.
"""

from __future__ import annotations

import argparse

import numpy as np

from hoidata import open_store


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--split", default="test")
    ap.add_argument("--view", default="perturbed/balanced")
    args = ap.parse_args()

    store = open_store(args.store)
    split = store[args.split]
    print(f"{store.path}: splits {', '.join(store.splits)}; {args.split} holds {len(split)} frames, "
          f"{len(split.sequences)} sequence-hands, views {', '.join(split.views)}")
    worst, worst_mm = None, -1.0
    for name, hand in split.sequences:
        clean = split.sequence(name, hand=hand)
        view = split.sequence(name, hand=hand, view=args.view)
        mm = 1000 * float(np.linalg.norm(view["joints"].values - clean["joints"].values, axis=-1).mean())
        seconds = float(clean["time"][-1] - clean["time"][0])
        print(f"  {name} ({hand} hand): {clean.sizes['frame']} frames over {seconds:.1f} s, "
              f"{args.view} MPJPE {mm:.1f} mm")
        if mm > worst_mm:
            worst, worst_mm = (name, hand), mm
    print(f"{worst[0]} {worst[1]}")


if __name__ == "__main__":
    main()
