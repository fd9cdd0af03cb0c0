"""`hoi prepare grab` throughput on a --full-size synthetic GRAB root (real proportions).

    python benchmarks/prepare.py [--root DIR] [--workers 2] [--sample 6]

Prints, on the same cores:
- the read floor: the time just to ``np.load`` every member of every source file
  (``workers`` processes), as source frames/s;
- the whole prepare (``workers`` dask workers), as source frames/s and its ratio to the
  read floor (target: within 1.25x, and >= 3,000 source frames/s on 2 cores);
- per stage on ``--sample`` files in one process: read, MANO, features, write, and the
  features with the KD-tree alone (the baseline the Delaunay walk replaced);
- peak memory of an in-process prepare on half the subjects and on all of them (flat
  memory: the two should match);
- bytes per stored frame on disk, next to TOCH's layout (about 330 KB per frame per copy).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _load_all(path: str) -> int:
    d = np.load(path, allow_pickle=True)  # the floor: numpy's own reader, every member
    n = int(d["n_frames"])
    for k in d.files:
        d[k]
    return n


def read_floor(files: list[str], workers: int) -> tuple[float, int]:
    from pipelines.runner import keep_large_allocations

    t0 = time.perf_counter()
    # the floor gets the same allocator setting as prepare's workers (the stricter baseline)
    with ProcessPoolExecutor(workers, initializer=keep_large_allocations) as ex:
        frames = sum(ex.map(_load_all, files))
    return time.perf_counter() - t0, frames


def stages(root: Path, files: list[Path]) -> dict:
    import zarr

    from hoidata import nearest
    from hoidata import store as st
    from hoidata.clean_view import ProtocolParams
    from hoidata.features import closest_point_features
    from hoidata.grab import GrabRoot, load_hand_template, load_mesh, read_grab_sequence
    from hoidata.mano import ManoLayer, load_mano
    from hoidata.objects import sample_surface
    from pipelines.framewriter import SplitWriter

    import torch

    torch.set_num_threads(1)
    g = GrabRoot(root, root, "root")
    layer = ManoLayer(load_mano(root / "mano", "right"))
    t = {"read": 0.0, "mano": 0.0, "features": 0.0, "write": 0.0, "triangulate": 0.0, "features_kd": 0.0}
    frames = 0
    tmp = tempfile.mkdtemp()
    grp = zarr.open_group(os.path.join(tmp, "s.zarr"), mode="w")
    w = SplitWriter(grp, {k: st.FRAME_SPECS[k] for k in ("hand/verts", "features/closest_offset",
                                                          "features/closest_index")}, 256)
    p = ProtocolParams()
    for f in files:
        t0 = time.perf_counter()
        seq = read_grab_sequence(f, g, hands=("right",), step=p.step)
        mesh = load_mesh(seq.object_mesh)
        tmpl = load_hand_template(seq.hands["right"].vtemp, f, "rhand.vtemp")
        t["read"] += time.perf_counter() - t0
        frames += seq.n_frames
        idx = np.arange(0, seq.n_frames, p.step)
        h = seq.hands["right"]
        t0 = time.perf_counter()
        v, _ = layer(h.global_orient[idx], h.hand_pose[idx], h.transl[idx], v_template=tmpl)
        t["mano"] += time.perf_counter() - t0
        pts, _ = sample_surface(mesh.vertices, mesh.faces, 8000, 0)
        from hoidata.geometry import rodrigues

        R, tr = rodrigues(seq.object_rotvec[idx]), seq.object_transl[idx]
        t0 = time.perf_counter()  # prepare triangulates each object once per run, as its own task
        graph = nearest.delaunay_graph(pts.astype(np.float32))
        t["triangulate"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        off, ind = closest_point_features(v, R, tr, nearest.ObjectIndex(pts.astype(np.float32), graph=graph))
        t["features"] += time.perf_counter() - t0
        # the baseline, same frames: the KD-tree alone (hoidata.nearest's walk switched off)
        kd_only = nearest.ObjectIndex(pts.astype(np.float32))
        kd_only.use_graph(None)  # never triangulate
        t0 = time.perf_counter()
        _, ind_kd = closest_point_features(v, R, tr, kd_only)
        t["features_kd"] += time.perf_counter() - t0
        assert np.array_equal(ind, ind_kd), "walk and KD-tree disagree"
        t0 = time.perf_counter()
        w.append({"hand/verts": v, "features/closest_offset": off, "features/closest_index": ind})
        w.flush()
        t["write"] += time.perf_counter() - t0
    return {"frames": frames, **t}


def peak_rss_prepare(root: Path, subjects: list[str]) -> float:
    """Peak RSS (MB) of an in-process prepare on ``subjects``, in a fresh process."""
    code = (
        "import resource, sys, tempfile; sys.path.insert(0, %r)\n"
        "from pipelines.prepare import PrepareParams, prepare_grab\n"
        "d = tempfile.mkdtemp()\n"
        "prepare_grab(%r, %r, d + '/s.zarr', params=PrepareParams(subjects=tuple(%r)), workers=0)\n"
        # VmHWM, not ru_maxrss: Linux carries ru_maxrss over from the forking parent across exec
        "print([int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM')][0] / 1024)\n"
    ) % (str(ROOT), str(root), str(root / "mano"), subjects)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def du(path: str) -> int:
    return sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(path) for f in fs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", default=os.path.join(tempfile.gettempdir(), "hoi-bench-grab-full"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sample", type=int, default=6)
    ap.add_argument("--skip-memory", action="store_true")
    args = ap.parse_args()
    root = Path(args.root)
    if not (root / "grab").is_dir():
        from pipelines.synth import synth_grab

        t0 = time.perf_counter()
        synth_grab(root, full_size=True, seed=0)
        print(f"wrote the full-size synthetic root in {time.perf_counter() - t0:.0f} s: {root}")
    files = sorted(str(p) for p in (root / "grab").glob("s*/*.npz"))
    src_bytes = sum(os.path.getsize(f) for f in files)
    print(f"{len(files)} sequence files, {src_bytes / 1e9:.2f} GB")

    floor_s, frames = read_floor(files, args.workers)
    print(f"read floor ({args.workers} processes, np.load of every member): {floor_s:.1f} s, "
          f"{frames / floor_s:,.0f} source frames/s ({frames:,} frames)")

    from pipelines.prepare import prepare_grab

    out = tempfile.mkdtemp()
    t0 = time.perf_counter()
    prepare_grab(root, root / "mano", os.path.join(out, "grab.zarr"), workers=args.workers)
    total = time.perf_counter() - t0
    print(f"prepare ({args.workers} dask workers): {total:.1f} s, {frames / total:,.0f} source frames/s, "
          f"{total / floor_s:.2f}x the read floor (target <= 1.25x; >= 3,000 frames/s on 2 cores)")
    import zarr

    g = zarr.open_group(os.path.join(out, "grab.zarr"), mode="r")
    stored = sum(g[s]["hand/verts"].shape[0] for s in ("train", "val", "test"))
    size = sum(du(os.path.join(out, "grab.zarr", s)) for s in ("train", "val", "test"))
    print(f"stored {stored:,} frames; {size / max(stored, 1) / 1e3:.1f} KB per frame on disk "
          f"(clean view: verts, joints, params, features, indices) vs TOCH's ~330 KB per frame per copy")

    st_ = stages(root, [Path(f) for f in files[: args.sample]])
    n = st_.pop("frames")
    print(f"stages, one process, {args.sample} files ({n:,} source frames, right hand):")
    kd, tri = st_.pop("features_kd"), st_.pop("triangulate")
    for k, v in st_.items():
        print(f"  {k:<9} {v:7.2f} s   {n / max(v, 1e-9):>10,.0f} source frames/s")
    print(f"  features with the KD-tree alone (baseline, same frames): {kd:.2f} s, "
          f"{n / max(kd, 1e-9):,.0f} source frames/s; the Delaunay walk is {kd / max(st_['features'], 1e-9):.1f}x faster, "
          f"after {tri:.2f} s of triangulations ({args.sample} objects; once per object per run)")

    if not args.skip_memory:
        subs = sorted({Path(f).parent.name for f in files}, key=lambda s: int(s[1:]))
        half = peak_rss_prepare(root, subs[: max(1, len(subs) // 2)])
        full = peak_rss_prepare(root, subs)
        print(f"peak memory, in-process prepare: {half:,.0f} MB on {len(subs) // 2} subjects, "
              f"{full:,.0f} MB on {len(subs)} (flat if equal)")
    print(f"(this process: peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:,.0f} MB)")


if __name__ == "__main__":
    main()
