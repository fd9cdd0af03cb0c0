"""`hoi prepare grab` throughput on a synthetic GRAB root: --full-size, or --grab-proportions.

    python benchmarks/prepare.py [--root DIR] [--workers 2] [--sample 6]
    python benchmarks/prepare.py --grab-proportions [--seed 0] [--workers 2] [--repeat 5]
                                 [--objects 7 --per-object 26]

``--full-size`` (the default root): ``hoi synth grab --full-size``, 50 files, ~2 sequences per
object. ``--grab-proportions``: GRAB's proportions, by default 7 objects in 26 sequences each
(GRAB's count per object) of 1,250-2,000 source frames, 292,760 source frames in all
(:func:`grab_proportions_root`, cached by seed and shape), so that the once-per-object
triangulations, and the cluster's start, weigh nearly what they weigh on GRAB.

Prints, on the same cores:
- the read floor: the time just to ``np.load`` every member of every source file
  (``workers`` processes), as source frames/s; and the same files through
  :func:`hoidata.npz.load_npz` (what prepare reads with), as a ratio to the floor;
- the whole prepare (``workers`` dask workers), as source frames/s and its ratio to the
  read floor measured right before it (target: within 1.5x; ``--repeat N``: N such pairs
  and their median), and the wall-time account of that run (where every
  second of it went: :func:`hoidata.spans.wall_account`), with the projection to GRAB's
  1.6M source frames;
- per stage on ``--sample`` files in one process: read, MANO, features, write, and the
  features with the KD-tree alone (the baseline the Delaunay walk replaced);
- peak memory of an in-process prepare on half the subjects and on all of them (flat
  memory: the two should match);
- bytes per stored frame on disk, next to TOCH's layout (about 330 KB per frame per copy).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


#: GRAB's size: source frames in all (1,334 sequences at 120 fps).
GRAB_SOURCE_FRAMES = 1_600_000


def _load_all(path: str) -> int:
    d = np.load(path, allow_pickle=True)  # the floor: numpy's own reader, every member
    n = int(d["n_frames"])
    for k in d.files:
        d[k]
    return n


def _load_fast(path: str) -> int:
    from hoidata.grab import GRAB_LIMITS, load_npz

    return int(load_npz(path, GRAB_LIMITS)["n_frames"])  # prepare's reader, every member


def read_floor(files: list[str], workers: int, reader=_load_all) -> tuple[float, int]:
    from pipelines.runner import keep_large_allocations

    # the floor gets the same allocator setting as prepare's workers (the stricter baseline)
    with ProcessPoolExecutor(workers, initializer=keep_large_allocations) as ex:
        list(ex.map(abs, range(workers)))  # processes started before the clock
        t0 = time.perf_counter()
        frames = sum(ex.map(reader, files))
        return time.perf_counter() - t0, frames


def _cut(tree, a: int, b: int, T: int):
    """``tree`` (a GRAB sequence's nested dict) with every array of T frames cut to frames a..b-1."""
    if isinstance(tree, dict):
        return {k: _cut(v, a, b, T) for k, v in tree.items()}
    if isinstance(tree, np.ndarray) and tree.ndim and tree.shape[0] == T:
        return tree[a:b]
    return tree


def grab_proportions_root(seed: int, cache: Path, objects: int = 7, per_object: int = 26) -> Path:
    """A synthetic root with GRAB's proportions, written once under ``cache`` (keyed by seed).

    ``hoi synth grab --full-size`` (3 subjects x 4 sequences: GRAB-size contact meshes,
    491-4,460-frame sequences) gives the motions; the ``objects`` objects with the longest
    ones (of as many splits as there are) each get ``per_object`` sequences: windows of
    1,250-2,000 frames cut from their sequences at seeded offsets (every array of the
    sequence's frames cut alike, ``n_frames`` the window's), in their subject's folder.
    """
    from hoidata.outputs import SYNTHETIC_MARKER
    from hoidata.splits import grab_split_of
    from hoidata.synth.files import write_npz
    from pipelines.synth import synth_grab

    shape = "" if (objects, per_object) == (4, 20) else f"-{objects}x{per_object}"
    root = cache / f"hoi-bench-grab-proportions-seed{seed}{shape}"
    made_by = f"generator {_generator_digest()}\n"  # a root an older generator wrote is rebuilt
    if (root / "READY").is_file() and (root / "READY").read_text().endswith(made_by):
        return root
    src = cache / f"hoi-bench-grab-proportions-seed{seed}-motions"
    if not ((src / "READY").is_file() and (src / "READY").read_text() == made_by):
        synth_grab(src, subjects=3, sequences_per_subject=4, full_size=True, seed=seed)
        (src / "READY").write_text(made_by)
    sources: dict[str, list[tuple[int, Path]]] = {}
    for f in sorted((src / "grab").glob("s*/*.npz")):
        with np.load(f) as d:
            n = int(d["n_frames"])
        if n >= 2000:
            sources.setdefault(f.name.split("_", 1)[0], []).append((n, f))
    longest = sorted(sources, key=lambda o: -max(sources[o])[0])
    chosen: list[str] = []
    for obj in longest:  # one object of each split first, then the longest of the rest
        if grab_split_of(obj) not in {grab_split_of(c) for c in chosen}:
            chosen.append(obj)
    chosen += [o for o in longest if o not in chosen][: max(0, objects - len(chosen))]
    chosen = chosen[:objects]
    if root.exists():
        shutil.rmtree(root)
    shutil.copytree(src / "tools", root / "tools")
    shutil.copytree(src / "mano", root / "mano")
    shutil.copy(src / SYNTHETIC_MARKER, root / SYNTHETIC_MARKER)
    rng = np.random.default_rng([seed, 1334])
    total = 0
    for obj in chosen:
        for k in range(per_object):
            T, f = sources[obj][k % len(sources[obj])]
            with np.load(f, allow_pickle=True) as d:
                data = {key: d[key].item() if d[key].dtype.hasobject else d[key] for key in d.files}
            n = int(rng.integers(1250, 2001))
            a = int(rng.integers(0, T - n + 1))
            data = _cut(data, a, a + n, T)
            data["n_frames"] = np.array(n)
            out = root / "grab" / f.parent.name / f"{obj}_{data['motion_intent']}_{k + 1}.npz"
            out.parent.mkdir(parents=True, exist_ok=True)
            write_npz(out, data)
            total += n
    (root / "READY").write_text(f"{len(chosen)} objects ({', '.join(chosen)}), {per_object} sequences each, "
                                f"{total:,} source frames\n{made_by}")
    return root


def _generator_digest() -> str:
    """sha256 (16 hex digits) of the synthetic generator's source files."""
    import hashlib

    import hoidata.synth

    h = hashlib.sha256()
    for f in sorted(Path(hoidata.synth.__file__).parent.glob("*.py")):
        h.update(f.name.encode() + b"\0" + f.read_bytes())
    return h.hexdigest()[:16]


def print_account(timings: list, t0: float, t1: float, workers: int) -> None:
    """The wall-time account of a prepare run (``timings`` from ``prepare_grab(timings=...)``)."""
    from hoidata.spans import wall_account
    from pipelines.prepare import ACCOUNT_CATEGORIES, WORKER_SPANS

    acc = wall_account(timings, t0, t1, set(WORKER_SPANS), ACCOUNT_CATEGORIES)
    wall = t1 - t0
    order = ["startup/warm-up", "objects, store setup", "triangulation", "read", "MANO", "features",
             "other task work", "write", "scheduling/idle", "finalise"]
    print(f"wall-time account ({workers} worker time lines, mean; a worker's idle time is what the client did then):")
    for k in order + sorted(set(acc) - set(order)):
        print(f"  {k:<22} {acc.get(k, 0.0):6.2f} s  {acc.get(k, 0.0) / wall:6.1%}")
    total = sum(acc.values())
    print(f"  {'sum':<22} {total:6.2f} s  vs measured wall {wall:.2f} s ({(total - wall) / wall:+.1%})")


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

    from pipelines.prepare import warm_up

    torch.set_num_threads(1)
    warm_up()  # the compiled loops loaded before the clock, as prepare's workers have them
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


def prepare_cold(root: Path, out: str, workers: int) -> tuple[list, float, float]:
    """``prepare_grab`` in a fresh process, as the command runs (the workers' server starts
    cold; in this process it would run on from the first prepare): its spans and the
    wall-clock times of the call's start and end (the process's own start and imports not
    counted, as for an in-process call)."""
    code = (
        "import json, sys, time; sys.path.insert(0, %r)\n"
        "from pipelines.prepare import prepare_grab\n"
        "if __name__ == '__main__':\n"
        "    timings = []\n"
        "    t0 = time.time()\n"
        "    prepare_grab(%r, %r, %r, workers=%d, timings=timings)\n"
        "    t1 = time.time()\n"
        "    print(json.dumps({'timings': timings, 't0': t0, 't1': t1}))\n"
    ) % (str(ROOT), str(root), str(root / "mano"), out, workers)
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as fh:  # a file: the workers import __main__
        fh.write(code)
    try:
        res = subprocess.run([sys.executable, fh.name], capture_output=True, text=True, check=True)
    finally:
        os.remove(fh.name)
    d = json.loads(res.stdout.strip().splitlines()[-1])
    return [tuple(s) for s in d["timings"]], d["t0"], d["t1"]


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
    ap.add_argument("--root", default=None, help="the --full-size root (written there when missing)")
    ap.add_argument("--grab-proportions", action="store_true", help="GRAB's proportions (cached by --seed)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--sample", type=int, default=6)
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--objects", type=int, default=7, help="--grab-proportions: objects (at most 7 here)")
    ap.add_argument("--per-object", type=int, default=26, help="--grab-proportions: sequences per object (GRAB's ~26)")
    ap.add_argument("--repeat", type=int, default=1, help="pairs of floor and prepare runs (the median is reported)")
    args = ap.parse_args()
    if args.grab_proportions:
        t0 = time.perf_counter()
        root = grab_proportions_root(args.seed, Path(args.root or tempfile.gettempdir()), args.objects, args.per_object)
        print(f"GRAB-proportions root ({time.perf_counter() - t0:.0f} s): {root}: {(root / 'READY').read_text().splitlines()[0]}")
    else:
        root = Path(args.root or os.path.join(tempfile.gettempdir(), "hoi-bench-grab-full"))
    # the default root in the temp folder is rewritten when an older generator wrote it
    made_by = f"generator {_generator_digest()}\n"
    stale = args.root is None and not args.grab_proportions and not (
        (root / "READY").is_file() and (root / "READY").read_text() == made_by)
    if not (root / "grab").is_dir() or stale:
        from pipelines.synth import synth_grab

        t0 = time.perf_counter()
        synth_grab(root, full_size=True, seed=0)
        if args.root is None:
            (root / "READY").write_text(made_by)
        print(f"wrote the full-size synthetic root in {time.perf_counter() - t0:.0f} s: {root}")
    files = sorted(str(p) for p in (root / "grab").glob("s*/*.npz"))
    src_bytes = sum(os.path.getsize(f) for f in files)
    print(f"{len(files)} sequence files, {src_bytes / 1e9:.2f} GB")

    target = "1.5x" if args.grab_proportions else "1.25x"
    runs = []  # (ratio, floor s, prepare s, timings, t0, t1): --repeat pairs of floor and prepare
    for k in range(args.repeat):
        # the floor right before each prepare: on a machine whose speed drifts, a ratio of
        # two times measured far apart says more about the drift than about prepare
        floor_s, frames = read_floor(files, args.workers)
        print(f"read floor ({args.workers} processes, np.load of every member): {floor_s:.1f} s, "
              f"{frames / floor_s:,.0f} source frames/s ({frames:,} frames)")
        if k == 0:
            fast_s, _ = read_floor(files, args.workers, _load_fast)
            print(f"prepare's reader ({args.workers} processes, hoidata.npz.load_npz of every member): {fast_s:.1f} s, "
                  f"{frames / fast_s:,.0f} source frames/s, {fast_s / floor_s:.2f}x the read floor")
        out = tempfile.mkdtemp()
        timings, t0, t1 = prepare_cold(root, os.path.join(out, "grab.zarr"), args.workers)
        total = t1 - t0
        print(f"prepare ({args.workers} dask workers): {total:.1f} s, {frames / total:,.0f} source frames/s, "
              f"{total / floor_s:.2f}x the read floor (target <= {target})")
        runs.append((total / floor_s, floor_s, total, timings, t0, t1))
        if k < args.repeat - 1:
            shutil.rmtree(out, ignore_errors=True)
    ratio, floor_s, total, timings, t0, t1 = sorted(runs, key=lambda r: r[0])[(len(runs) - 1) // 2]
    if args.repeat > 1:
        print(f"median of {len(runs)} runs: {ratio:.2f}x the read floor (runs: "
              f"{', '.join(f'{r[0]:.2f}x' for r in runs)}); the account and projection are the median run's")
    print(f"projection for GRAB ({GRAB_SOURCE_FRAMES / 1e6:.1f}M source frames) on {args.workers} workers at this rate: "
          f"{GRAB_SOURCE_FRAMES / (frames / total) / 60:.1f} min")
    print_account(timings, t0, t1, max(1, args.workers))
    import zarr

    g = zarr.open_group(os.path.join(out, "grab.zarr"), mode="r")
    stored = sum(g[s]["hand/verts"].shape[0] for s in ("train", "val", "test"))
    size = sum(du(os.path.join(out, "grab.zarr", s)) for s in ("train", "val", "test"))
    print(f"stored {stored:,} frames; {size / max(stored, 1) / 1e3:.1f} KB per frame on disk "
          f"(clean view: verts, joints, params, features, indices) vs TOCH's ~330 KB per frame per copy")
    shutil.rmtree(out, ignore_errors=True)

    # GRAB proportions: files of every object (the first ones are all of one object)
    sample = files[:: max(1, len(files) // args.sample)] if args.grab_proportions else files
    st_ = stages(root, [Path(f) for f in sample[: args.sample]])
    n = st_.pop("frames")
    print(f"stages, one process, {args.sample} files ({n:,} source frames, right hand):")
    kd, tri = st_.pop("features_kd"), st_.pop("triangulate")
    for k, v in st_.items():
        print(f"  {k:<9} {v:7.2f} s   {n / max(v, 1e-9):>10,.0f} source frames/s")
    print(f"  features with the KD-tree alone (baseline, same frames): {kd:.2f} s, "
          f"{n / max(kd, 1e-9):,.0f} source frames/s; the Delaunay walk is {kd / max(st_['features'], 1e-9):.1f}x faster, "
          f"after {tri:.2f} s of triangulations ({args.sample} files' objects; once per object per run)")

    if not args.skip_memory:
        subs = sorted({Path(f).parent.name for f in files}, key=lambda s: int(s[1:]))
        half = peak_rss_prepare(root, subs[: max(1, len(subs) // 2)])
        full = peak_rss_prepare(root, subs)
        n_half = sum(1 for f in files if Path(f).parent.name in subs[: max(1, len(subs) // 2)])
        print(f"peak memory, in-process prepare: {half:,.0f} MB on {max(1, len(subs) // 2)} subjects ({n_half} files), "
              f"{full:,.0f} MB on {len(subs)} ({len(files)} files) (flat if equal)")
    print(f"(this process: peak {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:,.0f} MB)")


if __name__ == "__main__":
    main()
