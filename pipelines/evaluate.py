"""`hoi eval`: compare views of a split against its clean view (the paper's Table 1 metrics).

MPJPE / MPVPE (mm) and acceleration error (mm/frame^2, inside clips) use every frame.
MPJPE and the acceleration error use the store's 21 joints; ``tips="ho3d"`` takes joints
16-20 of both the view and the clean hand from HO3D's fingertip vertices instead, and
``tips="none"`` uses the 16 MANO joints alone, smplx's joint set (docs/formats.md, "Joints").
The geometric metrics, intersection volume (cm^3, the object's 2 mm voxels, solid or
surface (``iv``), whose centres lie inside the wrist-sealed hand), contact IoU (%, signed
distance within +-2 mm) and penetration depth (mm), cost far more per frame: they run as
dask tasks over blocks of frames, optionally on a seeded subsample (``frames_sample``),
and the report says how many frames they used.
"""

from __future__ import annotations

import os
import uuid

import numpy as np
import zarr

from hoidata import metrics as M
from hoidata import Store, open_store
from hoidata import store as st
from hoidata.checked import checked
from hoidata.errors import InputError, StoreError
from hoidata.mano import TIP_CONVENTIONS, TIP_VERTEX_IDS, with_tips
from hoidata.meshgeom.topology import seal_wrist
from hoidata.meshgeom.voxels import VOXELISATIONS, object_voxel_centres
from hoidata.progress import progress_bar
from .runner import dask_client, run_in_order

COLUMNS = (("mpjpe_mm", "MPJPE mm"), ("mpvpe_mm", "MPVPE mm"), ("iv_cm3", "IV cm^3"), ("ciou_pct", "C-IoU %"),
           ("pd_mm", "PD mm"), ("accel_mm", "Accel mm/f^2"))


def geometric_block(task: dict) -> dict:
    """Worker task: IV, PD and per-frame contact IoU of each view on some frames."""
    # the client opened the store through open_store and verified every chunk the task reads: the
    # worker takes the group as it is (no second check of the contract per task), and a chunk that
    # does not decode is still named here
    p = task["store"]
    store = Store(p, zarr.open_group(p, mode="r", use_consolidated=False))
    sp = store[task["split"]]
    sg = checked(sp.group, store.path, missing=False)
    frames = np.asarray(task["frames"])
    objs = sg["frame/object"].get_orthogonal_selection((frames,))
    R = sg["object/rotation"].get_orthogonal_selection((frames,)).astype(np.float64)
    t = sg["object/translation"].get_orthogonal_selection((frames,)).astype(np.float64)
    faces = np.asarray(task["hand_faces"], np.int64)
    gt = sg["hand/verts"].get_orthogonal_selection((frames,)).astype(np.float64)
    out: dict[str, dict[str, np.ndarray]] = {}
    gt_contact = np.zeros(gt.shape[:2], bool)
    meshes = {int(o): store.object_mesh_arrays(int(o)) for o in np.unique(objs)}
    for o, (ov, of) in meshes.items():
        sel = objs == o
        gt_contact[sel] = M.contact_masks(gt[sel], ov, of, task["threshold"], R[sel], t[sel])
    for view in task["views"]:
        vg = sg if view == "clean" else checked(sp.group[view], store.path, missing=False)
        v = vg["hand/verts"].get_orthogonal_selection((frames,)).astype(np.float64)
        iv = np.zeros(len(frames))
        pd = np.zeros(len(frames))
        ciou = np.zeros(len(frames))
        for o, (ov, of) in meshes.items():
            sel = objs == o
            sv, sf = seal_wrist(v[sel], faces)
            centres = object_voxel_centres(ov, of, task["pitch"], task["iv"])
            iv[sel] = M.intersection_volumes(sv, sf, (centres, R[sel], t[sel]), pitch=task["pitch"])
            pd[sel] = M.penetration_depth(v[sel], ov, of, R[sel], t[sel])
            pc = M.contact_masks(v[sel], ov, of, task["threshold"], R[sel], t[sel])
            ciou[sel] = M.per_frame_contact_iou(pc, gt_contact[sel])
        out[view] = {"iv": iv, "pd": pd, "ciou": ciou}
    return out


def evaluate_store(path: str | os.PathLike, *, split: str = "test", views: list[str] | None = None,
                   frames_sample: int | None = None, seed: int = 0, mano: str | os.PathLike | None = None,
                   threshold: float = 0.002, pitch: float = 0.002, block: int = 64, workers: int | None = 0,
                   scheduler: str | None = None, tips: str = "mano", iv: str = "solid") -> dict:
    """Metrics of each view against the clean view of ``split``.

    ``tips``: the fingertip convention of joints 16-20 in MPJPE and the acceleration error, a key
    of :data:`hoidata.mano.TIP_CONVENTIONS` (``mano``: the store's joints as stored; ``ho3d``: the
    vertices of HO3D's ``handJoints3D`` tips, for the view and the clean hand alike; ``none``: the
    16 MANO joints, no tips).

    ``iv``: the object's voxels the intersection volume counts inside the hand, one of
    :data:`hoidata.meshgeom.voxels.VOXELISATIONS`: ``solid`` (its volume inside the hand) or
    ``surface`` (the voxels its surface passes through, as ``trimesh``'s ``voxelized`` makes
    them: the IV most papers report, about 2 mm times the object surface inside the hand;
    docs/formats.md, "Intersection volume").

    Returns ``{"split", "frames", "frames_geometric", "sampled", "iv_voxels", "tips": {convention,
    vertex_ids}, "views": {view: {mpjpe_mm, mpvpe_mm, iv_cm3, ciou_pct, pd_mm, accel_mm, frames,
    ciou_frames, ciou_skipped}}}``.
    """
    if tips not in TIP_CONVENTIONS:
        raise InputError(f"--tips: {tips!r} is not one of {', '.join(TIP_CONVENTIONS)}")
    if iv not in VOXELISATIONS:
        raise InputError(f"--iv: {iv!r} is not one of {', '.join(VOXELISATIONS)}")
    tip_ids = TIP_CONVENTIONS[tips]
    p = os.fspath(path)
    store = open_store(p, mano=mano)
    sp = store.split(split, needs="hoi eval compares views with the clean hand")
    views = views or sp.views[1:]
    if not views:
        raise StoreError(f"{p}: split {split!r} has no views to evaluate; run hoi perturb or hoi baseline first")
    views = ["clean" if st.view_path(v) == "" else st.view_path(v) for v in views]
    # each view exists and is complete; every read is checked: a missing chunk (it reads as NaN /
    # -1) or one that does not decode is a one-line error naming the array and its frames
    vgs = {v: sp.view(v) for v in views}
    sg = sp.clean
    F = sg["hand/verts"].shape[0]
    if F == 0:
        raise StoreError(f"{p}: split {split!r} has no frames")
    # the arrays the dask tasks read are verified here
    for name in ("frame/object", "object/rotation", "object/translation"):
        sg[name].verify()
    for v in views:
        vgs[v]["hand/verts"].verify()
        vgs[v]["hand/joints"].verify()
    chunk = sg["hand/verts"].chunks[0]
    cs, cl = sg["clips/start"][:], sg["clips/length"][:]
    # joints 16-20 as stored (the ids the split's hand group records), else retaken from the vertices
    retipped = tuple(tip_ids) != tuple(sg.zarr_group["hand"].attrs.get("tip_vertex_ids", TIP_VERTEX_IDS))

    def joints_of(vg):  # (F, 21, 3): the view's joints, tips of the chosen convention ((F, 16, 3): none)
        j = vg["hand/joints"][:]
        if not tip_ids:
            return j[:, :16]
        if not retipped:
            return j
        return with_tips(j, vg["hand/verts"].get_orthogonal_selection((slice(None), list(tip_ids), slice(None))))

    gt_joints = joints_of(sg)
    res: dict[str, dict] = {}
    for v in views:
        vg = vgs[v]
        joints = joints_of(vg)
        vert_err = np.concatenate([M.per_frame_mpvpe(vg["hand/verts"][a:a + chunk], sg["hand/verts"][a:a + chunk])
                                   for a in range(0, F, chunk)])
        res[v] = {"mpjpe_mm": float(M.per_frame_mpjpe(joints, gt_joints).mean()),
                  "mpvpe_mm": float(vert_err.mean()),
                  "accel_mm": float(M.acceleration_error(joints, gt_joints, cs, cl)), "frames": int(F)}
    # geometric metrics on all frames or a seeded subsample
    if frames_sample and frames_sample < F:
        frames = np.sort(np.random.default_rng(seed).choice(F, size=frames_sample, replace=False))
    else:
        frames = np.arange(F)
    faces = store.hand_faces
    tasks = [{"store": p, "split": split, "views": views, "frames": frames[i:i + block].tolist(),
              "hand_faces": faces, "threshold": threshold, "pitch": pitch, "iv": iv} for i in range(0, len(frames), block)]
    parts: dict[str, dict[str, list]] = {v: {"iv": [], "pd": [], "ciou": []} for v in views}
    with dask_client(workers, scheduler) as client, \
            progress_bar(f"eval {split}", len(frames), unit="frames") as advance:
        for i, out in run_in_order(client, geometric_block, tasks, key_prefix=f"hoi-eval-{uuid.uuid4().hex[:8]}"):
            for v in views:
                for k in ("iv", "pd", "ciou"):
                    parts[v][k].append(out[v][k])
            advance(len(tasks[i]["frames"]))
    for v in views:
        vol, pd, ciou = (np.concatenate(parts[v][k]) for k in ("iv", "pd", "ciou"))
        used = np.isfinite(ciou)
        res[v].update(iv_cm3=float(vol.mean()), pd_mm=float(pd.mean()),
                      ciou_pct=float(ciou[used].mean()) if used.any() else float("nan"),
                      ciou_frames=int(used.sum()), ciou_skipped=int((~used).sum()))
    return {"store": p, "split": split, "frames": int(F), "frames_geometric": int(len(frames)),
            "sampled": bool(len(frames) < F), "seed": seed, "threshold_m": threshold, "pitch_m": pitch,
            "iv_voxels": iv,
            "tips": {"convention": tips, "vertex_ids": list(tip_ids)}, "views": res}


def format_table(result: dict, labels: dict[str, str] | None = None, title: str | None = None) -> str:
    """The paper's Table 1 layout: rows = views, columns MPJPE, MPVPE, IV, C-IoU, PD, Accel."""
    labels = labels or {}
    rows = [(labels.get(v, v), m) for v, m in result["views"].items()]
    width = max([len(r[0]) for r in rows] + [12])
    head = f"{'':<{width}}  " + "  ".join(f"{name:>12}" for _, name in COLUMNS)
    lines = []
    if title:
        lines.append(title)
    tips = result.get("tips") or {"convention": "mano"}
    lines.append(f"split {result['split']}: {result['frames']} frames"
                 + (f"; IV, C-IoU and PD on a seeded sample of {result['frames_geometric']} frames"
                    if result["sampled"] else "")
                 + ("; MPJPE and Accel over the 16 MANO joints (no fingertips)" if tips["convention"] == "none"
                    else f"; MPJPE and Accel with {tips['convention']} fingertips (vertices "
                    f"{', '.join(map(str, tips['vertex_ids']))})" if tips["convention"] != "mano" else "")
                 + ("; IV counts the object's surface voxels (the papers' IV)"
                    if result.get("iv_voxels") == "surface" else ""))
    lines.append(head)
    for label, m in rows:
        lines.append(f"{label:<{width}}  " + "  ".join(f"{m[key]:>12.3f}" for key, _ in COLUMNS))
    skipped = {v: m.get("ciou_skipped", 0) for v, m in result["views"].items()}
    if any(skipped.values()):
        lines.append("C-IoU skips frames where neither hand has contact: "
                     + ", ".join(f"{labels.get(v, v)} {n}" for v, n in skipped.items()))
    return "\n".join(lines)
