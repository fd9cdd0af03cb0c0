"""Closest-object-point features of a store's split: Delaunay walk vs the KD-tree alone.

    python benchmarks/nearest.py STORE [--split train] [--frames 20000]

The work `hoi perturb`, `hoi features` and a tracker import do (and `hoi prepare` per
sequence): every frame's 778 hand vertices against its object's 8,000 points, grouped by
object entry. Prints, in one process on one core, frames/s of
- the KD-tree alone (``cKDTree``, Morton-ordered queries: the baseline),
- the Delaunay walk of hoidata/nearest.py, including each object's triangulation,
and checks that both give the same indices.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main() -> None:
    import zarr

    from hoidata import nearest
    from hoidata.features import closest_point_features

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store")
    ap.add_argument("--split", default="train")
    ap.add_argument("--frames", type=int, default=20000, help="first N frames of the split")
    args = ap.parse_args()
    g = zarr.open_group(args.store, mode="r")
    sg = g[args.split]
    n = min(args.frames, sg["hand/verts"].shape[0])
    verts = sg["hand/verts"][:n].astype(np.float64)
    R = sg["object/rotation"][:n].astype(np.float64)
    t = sg["object/translation"][:n].astype(np.float64)
    obj = sg["frame/object"][:n]
    points = g["objects/points"]
    entries = np.unique(obj)
    dist = []
    for o in entries:  # the distance of hand vertices to the surface is what makes a KD-tree slow
        sel = obj == o
        local = np.einsum("fvj,fkj->fvk", verts[sel][::50] - t[sel][::50, None], R[sel][::50])
        dist.append(nearest.ObjectIndex(points[o]).nearest_frames(local)[0].ravel())
    dist = np.concatenate(dist)
    print(f"{args.store} {args.split}: {n:,} frames, {len(entries)} object entries, {n * 778:,} queries; "
          f"hand vertices {1000 * np.median(dist):.0f} mm (median) from the object's points")

    def run(walk: bool) -> tuple[float, dict]:
        nearest._GRAPHS.clear()
        keep, nearest.MIN_WALK_QUERIES = nearest.MIN_WALK_QUERIES, 0  # the walk from the first batch
        out = {}
        t0 = time.perf_counter()
        for o in entries:
            sel = np.flatnonzero(obj == o)
            index = nearest.ObjectIndex(points[o])
            if not walk:
                index.use_graph(None)  # never triangulate
            out[o] = closest_point_features(verts[sel], R[sel], t[sel], index)[1]
        nearest.MIN_WALK_QUERIES = keep
        return time.perf_counter() - t0, out

    from hoidata.nearest import warm_walk

    warm_walk()
    kd_s, kd = run(False)
    walk_s, walk = run(True)
    assert all(np.array_equal(kd[o], walk[o]) for o in entries), "walk and KD-tree disagree"
    print(f"  KD-tree alone (baseline): {kd_s:6.2f} s  {n / kd_s:>9,.0f} frames/s  {1e6 * kd_s / (n * 778):.2f} us/query")
    print(f"  Delaunay walk:            {walk_s:6.2f} s  {n / walk_s:>9,.0f} frames/s  {1e6 * walk_s / (n * 778):.2f} us/query"
          f"  ({kd_s / walk_s:.1f}x; same indices)")
    t0 = time.perf_counter()
    for o in entries:
        nearest.delaunay_graph(points[o])
    tri = time.perf_counter() - t0
    print(f"  of which the triangulations: {tri:.2f} s for {len(entries)} entries "
          f"(mirrored entries share one per object within a process)")


if __name__ == "__main__":
    main()
