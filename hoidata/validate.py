"""Check a store against the schema-1 contract (``hoi validate``).

Every chunk of every per-frame array is read (so a truncated or missing chunk is
found), index ranges and shapes are checked, rotations must be proper, windows must
lie inside clips and clips inside one sequence, and the stored features are compared
with a brute-force nearest-point recomputation on a random sample of frames.

A split whose attrs say ``ground_truth: false`` (HO3D's evaluation set) is checked
against its reduced array list (:func:`hoidata.store.no_ground_truth_specs`) and must
not hold a clean hand; its views (a tracker's output, refined predictions) are checked
like any other.
"""

from __future__ import annotations

import os

import numpy as np

from . import store as st
from .checked import CheckedArray
from .errors import StoreError
from .geometry import pose_points


def _read_blocks(arr, chunk: int):
    """Yield (start, block) over the frame axis, chunk by chunk; a chunk whose size does not match
    its blosc header is refused before it is decoded (blosc may read past a short chunk's end and
    return garbage or crash, see :class:`hoidata.checked.CheckedArray`)."""
    arr = CheckedArray(arr, missing=False, headers=True)
    n = arr.shape[0]
    for s in range(0, n, chunk):
        yield s, arr[s:min(n, s + chunk)]


def validate_store(path: str | os.PathLike, sample: int = 64, seed: int = 0, tol: float = 1e-5) -> list[str]:
    """Return the list of contract violations (empty when the store is valid)."""
    p = os.fspath(path)
    problems: list[str] = []
    try:
        group = st.open_group(p)
    except StoreError as err:
        return [str(err)]
    attrs = st.hoi_attrs(group)
    for key in ("schema", "dataset", "created_by", "source", "mano", "prepare", "fps"):
        if key not in attrs:
            problems.append(f"root attrs 'hoi.{key}': missing")
    if "objects" not in group:
        return problems + ["objects/: missing"]
    obj = group["objects"]
    try:
        names = obj["names"][:]
        mirrored = obj["mirrored"][:]
        points = obj["points"][:]
        vo = obj["mesh_vertex_offsets"][:]
        fo = obj["mesh_face_offsets"][:]
    except Exception as err:
        return problems + [f"objects/: unreadable ({type(err).__name__}: {err})"]
    n_obj = len(names)
    if points.shape[0] != n_obj or points.ndim != 3 or points.shape[2] != 3 or points.dtype != np.float32:
        problems.append(f"objects/points: expected (O={n_obj}, P, 3) float32, got {points.dtype} {points.shape}")
    if len(vo) != n_obj + 1 or len(fo) != n_obj + 1:
        problems.append("objects/mesh_*_offsets: expected O+1 entries")
    for i in range(n_obj):
        if mirrored[i]:
            twin = [j for j in range(n_obj) if names[j] == names[i] and not mirrored[j]]
            if twin and not np.allclose(points[i] * [-1, 1, 1], points[twin[0]], atol=1e-7):
                problems.append(f"objects/points[{i}]: mirrored entry of {names[i]!r} is not the x-negated points")
    _check_dims(obj, "objects", problems)

    for split in st.split_groups(group):
        before = len(problems)
        try:
            _validate_split(group[split], split, n_obj, mirrored, points, attrs, problems, sample, seed, tol)
        except Exception as err:  # damaged data found past the chunk scan: report, never crash
            if len(problems) == before:
                problems.append(f"{split}: unreadable data ({type(err).__name__}: {err})")
    return problems


def _brute_nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each row of ``a (V,3)`` to its nearest row of ``b (P,3)``, all pairs."""
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T
    return np.sqrt(np.maximum(d2.min(axis=1), 0.0))


def _check_dims(g, prefix: str, problems: list[str]) -> None:
    for name, arr in g.arrays():
        dims = getattr(arr.metadata, "dimension_names", None)
        if not dims or len(dims) != arr.ndim:
            problems.append(f"{prefix}/{name}: missing dimension_names")
        if "description" not in arr.attrs:
            problems.append(f"{prefix}/{name}: missing description attribute")


def _validate_split(g, split: str, n_obj: int, mirrored: np.ndarray, points: np.ndarray, attrs: dict,
                    problems: list[str], sample: int, seed: int, tol: float) -> None:
    gt = st.has_ground_truth(g)
    if gt:
        pose_dim = None
        if "hand/params/hand_pose" in g:
            pose_dim = g["hand/params/hand_pose"].shape[1]
        specs = st.frame_specs(pose_dim or 24)
    else:
        specs = st.no_ground_truth_specs()
        for name in st.GROUND_TRUTH_ARRAYS:
            if name in g:
                problems.append(f"{split}/{name}: present, but the split's attrs say ground_truth: false")
    F = None
    chunk = st.DEFAULT_FRAME_CHUNK
    for name, spec in specs.items():
        try:
            if name not in g:
                problems.append(f"{split}/{name}: missing")
                continue
            arr = g[name]
        except Exception as err:  # its zarr.json is damaged: name the array, go on with the others
            problems.append(f"{split}/{name}: unreadable metadata ({type(err).__name__}: {err})")
            continue
        if F is None:
            F = arr.shape[0]
            chunk = arr.chunks[0]
        if arr.shape != (F,) + spec.tail or arr.dtype != np.dtype(spec.dtype):
            problems.append(f"{split}/{name}: expected ({F},{','.join(map(str, spec.tail))}) {spec.dtype}, "
                            f"got {arr.shape} {arr.dtype}")
            continue
        # read every chunk: a truncated/missing chunk fails here or shows as the fill value
        try:
            for s, block in _read_blocks(arr, max(chunk, 1)):
                if block.dtype.kind == "f" and not np.all(np.isfinite(block)):
                    bad = s + int(np.flatnonzero(~np.isfinite(block.reshape(len(block), -1)).all(axis=1))[0])
                    problems.append(f"{split}/{name}: NaN/inf at frame {bad} (an unwritten or damaged chunk?)")
                    break
        except Exception as err:
            problems.append(f"{split}/{name}: unreadable chunk ({type(err).__name__}: {err})")
    if F is None:
        return
    _check_dims(g, split, problems)
    try:
        seq = g["frame/sequence"][:]
        objf = g["frame/object"][:]
        left = g["frame/is_left"][:]
        sf = g["frame/source_frame"][:]
        S = g["sequences/name"].shape[0]
    except Exception as err:
        problems.append(f"{split}: frame index arrays unreadable ({type(err).__name__}: {err})")
        return
    if F and (seq.min() < 0 or seq.max() >= S):
        problems.append(f"{split}/frame/sequence: values outside 0..{S - 1}")
    if F and (objf.min() < 0 or objf.max() >= n_obj):
        problems.append(f"{split}/frame/object: values outside 0..{n_obj - 1}")
        return
    if F and np.any(mirrored[objf] != left):
        problems.append(f"{split}/frame/object: left-hand frames must refer to mirrored object entries")
    if F and sf.min() < 0:
        problems.append(f"{split}/frame/source_frame: negative frame numbers")
    for s, R in _read_blocks(g["object/rotation"], chunk):
        det = np.linalg.det(R.astype(np.float64))
        orth = np.abs(np.einsum("nij,nkj->nik", R, R) - np.eye(3)).max() if len(R) else 0.0
        if len(R) and (np.abs(det - 1).max() > 1e-4 or orth > 1e-4):
            problems.append(f"{split}/object/rotation: not a proper rotation near frame {s} "
                            f"(max |det-1| {np.abs(det - 1).max():.2e})")
            break
    # clips and windows
    step = int((attrs.get("prepare") or {}).get("step", 1))
    try:
        cs, cl = g["clips/start"][:], g["clips/length"][:]
        ws = g["windows/start"][:]
        wlen = int(g["windows/start"].attrs.get("length", g["windows"].attrs.get("length")))
    except Exception as err:
        problems.append(f"{split}/clips or windows: unreadable ({type(err).__name__}: {err})")
        return
    if len(cs):
        if cs.min() < 0 or (cs + cl).max() > F:
            problems.append(f"{split}/clips: outside the {F} frames")
        order = np.argsort(cs)
        if np.any(cs[order][1:] < (cs + cl)[order][:-1]):
            problems.append(f"{split}/clips: clips overlap")
        if cl.min() < wlen:
            problems.append(f"{split}/clips/length: a clip is shorter than the window ({wlen})")
        clip_id = np.full(F, -1)
        for i, (a, n) in enumerate(zip(cs, cl)):
            clip_id[a:a + n] = i
        inside = clip_id >= 0
        same = (seq[1:] == seq[:-1]) & (clip_id[1:] == clip_id[:-1]) & inside[1:]
        if np.any(same & (sf[1:] - sf[:-1] != step)):
            problems.append(f"{split}/clips: source frames inside a clip are not consecutive (step {step})")
        first = cs
        if np.any([np.unique(seq[a:a + n]).size != 1 for a, n in zip(first, cl)]):
            problems.append(f"{split}/clips: a clip spans two sequences")
        if len(ws):
            cw = clip_id[np.clip(ws, 0, F - 1)]
            end_ok = (ws + wlen - 1 < F) & (cw >= 0)
            ok = end_ok.copy()
            ok[end_ok] = clip_id[ws[end_ok] + wlen - 1] == cw[end_ok]
            if not np.all(ok):
                problems.append(f"{split}/windows/start: {int((~ok).sum())} windows not inside one clip")
    elif len(ws):
        problems.append(f"{split}/windows: windows without clips")
    # features against brute force
    views = ([("", g)] if gt else []) + [(v, g[v]) for v in st.list_views(g)[1:]]
    rng = np.random.default_rng(seed)
    frames = np.sort(rng.choice(F, size=min(sample, F), replace=False)) if F else np.zeros(0, int)
    for vname, vg in views:
        if "features/closest_offset" not in vg:
            if vname:
                continue
            problems.append(f"{split}/features/closest_offset: missing")
            continue
        for name in st.VIEW_ARRAYS:
            if name in vg and vg[name].shape[0] != F:
                problems.append(f"{split}/{vname}/{name}: {vg[name].shape[0]} frames, the split has {F}")
        if not len(frames):
            continue
        # brute force on a random subset of vertices of each sampled frame (all pairs is costly)
        vsel = np.sort(rng.choice(778, size=96, replace=False))
        verts = vg["hand/verts"].get_orthogonal_selection((frames, vsel)).astype(np.float64)
        off = vg["features/closest_offset"].get_orthogonal_selection((frames, vsel)).astype(np.float64)
        idx = vg["features/closest_index"].get_orthogonal_selection((frames, vsel))
        R = g["object/rotation"].get_orthogonal_selection((frames,)).astype(np.float64)
        t = g["object/translation"].get_orthogonal_selection((frames,)).astype(np.float64)
        posed = pose_points(points[objf[frames]].astype(np.float64), R, t)  # (n, P, 3)
        best = np.stack([_brute_nearest(verts[k], posed[k]) for k in range(len(frames))])  # sampled frames only
        got = np.linalg.norm(off, axis=2)
        where = f"{split}/{vname + '/' if vname else ''}features"
        if np.abs(got - best).max() > tol + 1e-6 * best.max():
            problems.append(f"{where}/closest_offset: differs from brute force by up to "
                            f"{np.abs(got - best).max() * 1000:.4f} mm")
        chosen = np.take_along_axis(posed, idx.astype(np.int64)[..., None].repeat(3, -1), axis=1)
        if np.abs(chosen - verts - off).max() > tol:
            problems.append(f"{where}/closest_index: offset is not point[index] - vertex")
