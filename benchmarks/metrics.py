"""Throughput (frames/s) of the evaluation metrics, with per-frame trimesh baselines.

    python benchmarks/metrics.py [--frames 300] [--subdiv 5] [--baseline-frames 4]

Hand: the synthetic MANO-layout hand (``hoidata.synth.hand_model.build_hand_arrays`` +
``seal_wrist``, 779 vertices / 1554 faces) when available, otherwise a closed 779-vertex
lat-long ellipsoid of the same size. Object: an icosphere (``--subdiv`` 5: 10,242 vertices,
6: 40,962) of radius 4 cm with a smooth bumpy deformation, posed per frame (world = local @ R + t).
Each hand approaches the object until its deepest vertex is -8..+3 mm from the surface, so most
frames touch or intersect it. Baselines run in the same
process on the first ``--baseline-frames`` frames: trimesh voxelize + fill + ``contains`` per
frame for IV (and ``contains`` on our cached centres), ``trimesh.proximity.signed_distance`` per
frame for C-IoU and penetration. trimesh's ``contains`` uses Embree when ``embreex`` is
importable (the project does not depend on it; e.g. ``pip install --target DIR embreex`` and run
with ``PYTHONPATH=DIR``); the header line says which ray engine was used.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import trimesh  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from hoidata import metrics as M  # noqa: E402
from hoidata.geometry import pose_points, to_local  # noqa: E402
from hoidata.meshgeom import distance, voxels  # noqa: E402
from hoidata.meshgeom.distance import signed_distance_to_mesh  # noqa: E402
from hoidata.meshgeom.topology import seal_wrist  # noqa: E402
from hoidata.meshgeom.voxels import object_voxel_centres  # noqa: E402


def _ellipsoid_hand(n_lon: int = 37, n_lat: int = 21, axes=(0.09, 0.045, 0.025)):
    """Closed lat-long ellipsoid: n_lon * n_lat + 2 = 779 vertices, 1554 faces, outward."""
    th = np.linspace(0, np.pi, n_lat + 2)[1:-1]
    ph = np.linspace(0, 2 * np.pi, n_lon, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    v = np.concatenate([ring, [[0, 0, 1], [0, 0, -1]]]) * np.asarray(axes)
    top, bot = n_lon * n_lat, n_lon * n_lat + 1
    faces = []
    for r in range(n_lat - 1):
        for c in range(n_lon):
            a, b = r * n_lon + c, r * n_lon + (c + 1) % n_lon
            a2, b2 = a + n_lon, b + n_lon
            faces += [[a, a2, b2], [a, b2, b]]
    for c in range(n_lon):
        faces.append([top, c, (c + 1) % n_lon])
        last = (n_lat - 1) * n_lon
        faces.append([bot, last + (c + 1) % n_lon, last + c])
    f = np.array(faces)
    if trimesh.Trimesh(v, f, process=False).volume < 0:
        f = f[:, ::-1]
    return v, f


def make_hand():
    try:
        from hoidata.synth.hand_model import build_hand_arrays

        arr = build_hand_arrays("right", seed=0)
        v, f = seal_wrist(np.asarray(arr["v_template"]), np.asarray(arr["f"]))
        return v - v.mean(axis=0), f, "synthetic MANO hand, wrist sealed"
    except Exception as exc:  # noqa: BLE001 - optional module
        v, f = _ellipsoid_hand()
        return v, f, f"lat-long ellipsoid ({type(exc).__name__} loading the synthetic hand)"


OBJ_RADIUS = 0.04


def _bump(u: np.ndarray) -> np.ndarray:
    """Radial scale of the object along unit directions ``u (..., 3)``."""
    return 1 + 0.15 * np.sin(3 * u[..., 0]) * np.cos(2 * u[..., 1]) + 0.1 * u[..., 2] ** 2


def _radial_excess(p: np.ndarray) -> np.ndarray:
    """|p| minus the object's radius along p (metres, < 0 inside): a proxy for signed distance."""
    r = np.linalg.norm(p, axis=-1)
    return r - OBJ_RADIUS * _bump(p / r[..., None])


def make_object(subdiv: int):
    s = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    u = np.asarray(s.vertices)
    return u * _bump(u)[:, None] * OBJ_RADIUS, np.asarray(s.faces)


def timeit(fn, repeat: int = 1):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--subdiv", type=int, default=5)
    ap.add_argument("--baseline-frames", type=int, default=4)
    ap.add_argument("--pitch", type=float, default=0.002)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n, pitch = args.frames, args.pitch

    hv0, hf, hand_kind = make_hand()
    ov, of = make_object(args.subdiv)
    try:
        import embreex  # noqa: F401
        engine = "embreex"
    except ImportError:
        engine = "rtree/triangle (no embreex)"
    print(f"hand: {hand_kind}: {len(hv0)} verts, {len(hf)} faces; object: {len(ov)} verts, "
          f"{len(of)} faces; {n} frames; pitch {pitch * 1e3:g} mm; trimesh {trimesh.__version__}, "
          f"ray engine {engine}")

    # poses: object R, t per frame; the hand (random rotation) approaches the object along a
    # random direction until its deepest vertex reaches a target radial depth in -8..+3 mm
    # (negative: intersecting), using the object's analytic radial function
    R = Rotation.random(n, random_state=1).as_matrix()
    t = rng.normal(scale=0.2, size=(n, 3))
    hr = Rotation.random(n, random_state=2).as_matrix()
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    rot = np.einsum("vi,nji->nvj", hv0, hr)
    target = rng.uniform(-0.008, 0.003, size=n)
    lo_s, hi_s = np.zeros(n), np.full(n, 0.3)
    for _ in range(40):  # bisection on the offset along dirs
        mid = 0.5 * (lo_s + hi_s)
        depth = _radial_excess(rot + (dirs * mid[:, None])[:, None, :]).min(axis=1)
        far = depth > target
        hi_s = np.where(far, mid, hi_s)
        lo_s = np.where(far, lo_s, mid)
    hand_local = rot + (dirs * hi_s[:, None])[:, None, :]  # in the object's frame
    gt_world = pose_points(hand_local, R, t)
    pred_world = gt_world + rng.normal(scale=0.004, size=(n, 1, 3)) + rng.normal(scale=0.001, size=gt_world.shape)
    obj_world = lambda i: trimesh.Trimesh(ov @ R[i] + t[i], of, process=False)  # noqa: E731
    hand_mesh = lambda v: trimesh.Trimesh(v, hf, process=False)  # noqa: E731

    rows = []

    def report(name, secs, frames, base=None):
        fps = frames / secs
        rows.append((name, fps))
        ratio = f"  {fps / base:9.1f}x baseline" if base else ""
        print(f"  {name:<60s} {fps:11.2f} frames/s {secs / frames * 1e3:10.2f} ms/frame{ratio}")
        return fps

    # MPJPE / MPVPE
    pj, gj = pred_world[:, :21], gt_world[:, :21]
    big = 100
    s, _ = timeit(lambda: M.mpjpe(np.tile(pj, (big, 1, 1)), np.tile(gj, (big, 1, 1))), 3)
    report("mpjpe (21 joints)", s, n * big)
    s, _ = timeit(lambda: M.mpvpe(np.tile(pred_world, (big // 10, 1, 1)), np.tile(gt_world, (big // 10, 1, 1))), 3)
    report("mpvpe (vertices)", s, n * big // 10)

    # IV
    print("intersection volume")
    s_vox, cen = timeit(lambda: object_voxel_centres(ov, of, pitch))
    print(f"  object voxelisation (once per object): {s_vox * 1e3:.1f} ms, {len(cen)} centres")
    voxels._GRID_CACHE.clear()
    s, iv = timeit(lambda: M.intersection_volumes(gt_world, hf, (object_voxel_centres(ov, of, pitch), R, t), pitch=pitch))
    print(f"  frames intersecting: {(iv > 0).sum()}/{n}, mean IV {iv.mean():.2f} cm^3")
    nb = args.baseline_frames

    def in_box(i, pts):
        lo, hi = gt_world[i].min(axis=0), gt_world[i].max(axis=0)
        return pts[np.all((pts >= lo) & (pts <= hi), axis=1)]

    s_tm, iv_tm = timeit(lambda: np.array([
        hand_mesh(gt_world[i]).contains(in_box(i, trimesh.voxel.creation.voxelize(obj_world(i), pitch).fill().points)).sum()
        * pitch ** 3 * 1e6 for i in range(nb)]))
    base = report("baseline A: trimesh voxelize+fill, contains (bbox-culled)", s_tm, nb)
    cen_w = [cen @ R[i] + t[i] for i in range(nb)]
    s_c, iv_c = timeit(lambda: np.array([hand_mesh(gt_world[i]).contains(in_box(i, cen_w[i])).sum() * pitch ** 3 * 1e6
                                         for i in range(nb)]))
    base_b = report("baseline B: trimesh contains on our cached centres", s_c, nb, base)
    report("intersection_volumes (grid), incl. voxelisation", s, n, base)
    s, _ = timeit(lambda: M.intersection_volumes(gt_world, hf, (cen, R, t), pitch=pitch), 3)
    fps = report("intersection_volumes (grid), voxels cached", s, n, base)
    print(f"  {'':<60s} {'':>11s}          {'':>10s}          {fps / base_b:9.1f}x baseline B")
    m = min(n, 20)
    cen_world = pose_points(cen, R[:m], t[:m])
    s, iv_p = timeit(lambda: M.intersection_volumes(gt_world[:m], hf, cen_world, pitch=pitch))
    report("intersection_volumes (points_inside), world centres (N,K,3)", s, m, base)
    m = min(n, 1)
    s, iv_w = timeit(lambda: M.intersection_volumes(gt_world[:m], hf, (cen, R[:m], t[:m]), pitch=pitch, method="winding"))
    report("intersection_volumes (winding number), voxels cached", s, m, base)
    s1, _ = timeit(lambda: [M.intersection_volume(to_local(gt_world[i:i + 1], R[i:i + 1], t[i:i + 1])[0], hf, ov, of, pitch)
                            for i in range(n)])
    report("intersection_volume one frame per call, voxels cached", s1, n, base)
    print(f"  check: grid vs winding |diff| max {np.abs(iv[:m] - iv_w).max():.2e} cm^3, vs points "
          f"{np.abs(iv[:len(iv_p)] - iv_p).max():.2e} cm^3; "
          f"grid vs trimesh contains on the same centres {np.abs(iv[:nb] - iv_c).max():.2e} cm^3; "
          f"vs trimesh's own voxel grid {np.abs(iv[:nb] - iv_tm).max():.3f} cm^3 (different lattice)")

    # C-IoU
    print("contact IoU (both hands: pred and gt)")
    distance._MESH_CACHE.clear()
    s, (ciou, used, skipped) = timeit(lambda: M.contact_iou(pred_world, gt_world, ov, of, 0.002, R, t))
    print(f"  C-IoU {ciou:.1f} % over {used} frames, {skipped} skipped")
    s_tm, d_tm = timeit(lambda: [(trimesh.proximity.signed_distance(obj_world(i), pred_world[i]),
                                  trimesh.proximity.signed_distance(obj_world(i), gt_world[i])) for i in range(nb)])
    base = report("baseline: trimesh signed_distance per frame", s_tm, nb)
    report("contact_iou, incl. KD-tree/normals build", s, n, base)
    s, _ = timeit(lambda: M.contact_iou(pred_world, gt_world, ov, of, 0.002, R, t), 3)
    report("contact_iou, object cached", s, n, base)
    gm = M.contact_masks(gt_world[:nb], ov, of, 0.002, R[:nb], t[:nb])
    tm_mask = np.stack([np.abs(d[1]) <= 0.002 for d in d_tm])
    print(f"  check: contact sets equal trimesh's on {np.mean(gm == tm_mask) * 100:.3f} % of vertices")

    # penetration
    print("penetration depth")
    s, pen = timeit(lambda: M.penetration_depth(gt_world, ov, of, R, t), 3)
    s_tm, pen_tm = timeit(lambda: np.array([max(0.0, trimesh.proximity.signed_distance(obj_world(i), gt_world[i]).max())
                                            * 1e3 for i in range(nb)]))
    base = report("baseline: trimesh signed_distance per frame", s_tm, nb)
    report("penetration_depth, object cached", s, n, base)
    print(f"  mean depth {pen.mean():.2f} mm; check vs trimesh |diff| max {np.abs(pen[:nb] - pen_tm).max():.2e} mm")

    # signed distance alone
    pts = gt_world.reshape(-1, 3)
    loc = to_local(gt_world, R, t).reshape(-1, 3)
    s, _ = timeit(lambda: signed_distance_to_mesh(loc, ov, of))
    print(f"  signed_distance_to_mesh, all {len(pts)} hand vertices (no contact pruning): "
          f"{len(pts) / s:.0f} points/s = {n / s:.1f} frames/s")


if __name__ == "__main__":
    main()
