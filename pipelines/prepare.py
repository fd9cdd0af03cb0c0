"""`hoi prepare grab`: a GRAB root -> a chunked Zarr store (schema v1), on dask, resumable.

One task per sequence file computes the clean-view frames of its hands
(:func:`hoidata.clean_view.hand_frames`) on a worker; this process consumes the
results in file order and appends them to each split with a :class:`SplitWriter`
(whole chunks, one writer), so the store does not depend on the number of workers.
A ledger inside the store records what is safely on disk; ``--resume`` continues
from it and produces the same bytes as an uninterrupted run. The root attr
``hoi.complete`` is set only after every array is written.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import shutil
import time
import uuid
from dataclasses import asdict, dataclass, field
from typing import Any, Callable
from pathlib import Path
import numpy as np

from hoidata import __version__
from hoidata.clean_view import HandFrames, ProtocolParams, hand_frames
from hoidata.clips import window_starts
from hoidata.errors import HoiError, InputError, StoreError
from hoidata.grab import GrabRoot, find_grab_root, load_hand_template, load_mesh, read_grab_sequence
from hoidata.mano import ManoLayer, load_mano
from hoidata.objects import ObjectTable, build_object_table
from hoidata import store as st

from .framewriter import SplitWriter
from .outputs import check_store_out, remove_store_debris
from .ledger import read_ledger, remove_all_ledgers, remove_ledger, remove_partial_writes, write_ledger
from hoidata.nearest import delaunay_graph
from hoidata.progress import progress_bar
from .runner import dask_client, keep_large_allocations, run_in_order

#: TOCH / HST-Net split of GRAB by object (docs/formats.md); every other object is train.
DEFAULT_SPLITS = {
    "test": ["mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste"],
    "val": ["apple", "toothbrush", "elephant", "hand"],
}
SYNTHETIC_MARKER = "hoi-synthetic.json"


@dataclass(frozen=True)
class PrepareParams:
    """Every parameter that shapes the store (recorded in root attrs ``hoi.prepare``)."""

    step: int = 4
    hands: str = "both"
    max_distance: float = 0.15
    points: int = 8000
    window: int = 30
    stride: int = 15
    splits: dict = field(default_factory=dict)
    subjects: tuple = ()
    seed: int = 0
    chunk: int = st.DEFAULT_FRAME_CHUNK
    skip_bad: bool = False
    include_evaluation: bool = False  # HO3D: also prepare the evaluation set (no hand ground truth)

    def __post_init__(self):
        # NaN passes `> 0` and filters out every frame; it would also be written into zarr.json
        from hoidata.checks import check_number

        object.__setattr__(self, "max_distance", check_number(self.max_distance, "--max-distance", lo=0,
                                                              lo_open=True))
        if self.splits:
            check_splits(self.splits, "--split-file")

    def protocol(self) -> ProtocolParams:
        return ProtocolParams(step=self.step, max_distance=self.max_distance, window=self.window, stride=self.stride)

    def hand_list(self) -> tuple[str, ...]:
        return {"both": ("right", "left"), "right": ("right",), "left": ("left",)}[self.hands]

    def to_json(self) -> dict:
        d = asdict(self)
        d["subjects"] = list(self.subjects)
        if not d["include_evaluation"]:
            # recorded only when set: stores prepared without it keep their prepare attrs and params_hash
            del d["include_evaluation"]
        return st.json_safe(d)


#: Root groups of a store besides the splits (hoidata/store.py): a split of that name would be
#: written into them, and readers would not list it as a split.
RESERVED_SPLIT_NAMES = ("objects",)


def load_splits(path: str | os.PathLike | None, what: str = "object") -> dict[str, list[str]]:
    """Read a ``--split-file`` JSON file (split -> ``what`` names: objects for GRAB, sequences for
    HO3D); None -> the default split.

    Refused with a one-line :class:`InputError` naming the file and the split: ``{}``, a split
    named twice, a name that is no identifier or is a store group (``objects``), two names that
    differ only in case, a split listing nothing, and a name listed in two splits.
    """
    if path is None:
        return {}

    def no_duplicates(pairs):
        out = {}
        for k, v in pairs:
            if k in out:
                raise InputError(path, k, "split named twice in the file (JSON keeps only the last)")
            out[k] = v
        return out

    try:
        with open(path) as fh:
            data = json.load(fh, object_pairs_hook=no_duplicates)
    except OSError as err:
        raise InputError(path, None, f"cannot read splits file: {err.strerror or err}") from None
    except ValueError as err:
        raise InputError(path, None, f"not JSON: {err}") from None
    if not isinstance(data, dict) or not all(isinstance(v, list) and all(isinstance(x, str) for x in v)
                                             for v in data.values()):
        raise InputError(path, None, f"expected a JSON object mapping split name -> list of {what} names")
    if not data:
        raise InputError(path, None, f"no splits (an empty object); list {what} names per split, or leave "
                                     "--split-file out for the default split")
    check_splits(data, path, what)
    return {k: list(v) for k, v in data.items()}


def check_splits(data: dict, source: str | os.PathLike = "splits", what: str = "object") -> None:
    """The checks of :func:`load_splits` on a split mapping (also run on ``PrepareParams.splits``
    given through the Python API)."""
    owner: dict[str, str] = {}
    folded: dict[str, str] = {}
    for name, names in data.items():
        if not name.isidentifier():
            raise InputError(source, name, "split names must be simple identifiers (train, val, test, ...)")
        if name in RESERVED_SPLIT_NAMES:
            raise InputError(source, name, f"the name of the store's {name}/ group; name the split otherwise")
        if name.lower() in folded:
            raise InputError(source, name, f"differs from split {folded[name.lower()]!r} only in case (one folder "
                                           "on case-insensitive file systems)")
        folded[name.lower()] = name
        if not isinstance(names, (list, tuple)) or not all(isinstance(x, str) for x in names):
            raise InputError(source, name, f"expected a list of {what} names")
        if not names:
            raise InputError(source, name, f"lists no {what}s")
        for x in names:
            if owner.get(x, name) != name:
                raise InputError(source, name, f"{what} {x!r} is also in split {owner[x]!r}: each {what} "
                                               "belongs to one split")
            owner[x] = name


def check_split_coverage(splits: dict[str, list[str]], found, what: str = "object", log=print) -> None:
    """``--split-file`` against the names the source holds: a split none of whose names is there
    would be empty, a one-line :class:`InputError`; names that are not there are one warning
    line per split (a split file shared by several roots or ``--subjects`` may list more)."""
    found = set(found)
    for split, names in (splits or {}).items():
        unknown = [n for n in names if n not in found]
        if len(unknown) == len(names):
            have = ", ".join(sorted(found)[:12]) + (", ..." if len(found) > 12 else "")
            raise InputError("--split-file", split, f"names no {what} of this source ({', '.join(unknown[:6])}"
                                                f"{', ...' if len(unknown) > 6 else ''}); {what}s here: {have}")
        if unknown:
            log(f"warning: --split-file: split {split!r}: {len(unknown)} {what}(s) not in this source, ignored: "
                f"{', '.join(unknown[:6])}{', ...' if len(unknown) > 6 else ''}")


def split_of(object_name: str, splits: dict[str, list[str]]) -> str | None:
    """The split an object belongs to; None when a custom split file leaves it out."""
    if not splits:
        for split, names in DEFAULT_SPLITS.items():
            if object_name in names:
                return split
        return "train"
    for split, names in splits.items():
        if object_name in names:
            return split
    return None


# --------------------------------------------------------------------------- worker side


@functools.lru_cache(maxsize=4)
def _layer(mano_path: str, side: str) -> ManoLayer:
    import torch

    torch.set_num_threads(1)  # one thread per dask worker process: no oversubscription
    return ManoLayer(load_mano(mano_path, side), use_pca=True, num_pca_comps=24, flat_hand_mean=True)


@functools.lru_cache(maxsize=64)
def _tree(points_bytes: bytes):
    from hoidata.features import object_tree

    return object_tree(np.frombuffer(points_bytes, dtype=np.float32).reshape(-1, 3))


def _index(task: dict, hand: str):
    """The nearest-point index of the task's object for ``hand`` (kept per worker), with the
    object's Delaunay triangulation when the client had it computed once for the whole run
    (``task["graphs"]``) instead of once per worker."""
    index = _tree(task["points"][hand].tobytes())
    graph = task.get("graphs", {}).get(hand)
    if graph is not None:
        index.use_graph(graph)
    return index


@functools.lru_cache(maxsize=64)
def _template(path: str, source: str, field_name: str) -> np.ndarray:
    return load_hand_template(path, source, field_name)


def process_grab_file(task: dict) -> list[HandFrames]:
    """Worker task: one GRAB sequence file -> the clean-view frames of each requested hand."""
    keep_large_allocations()
    params: PrepareParams = task["params"]
    root = GrabRoot(Path(task["root"]), Path(task["root"]), "root")
    seq = read_grab_sequence(task["file"], root, hands=params.hand_list(), step=params.step)
    out = []
    src = str(seq.path)
    idx = np.arange(0, seq.n_frames, params.step)
    for hand in params.hand_list():
        h = seq.hands[hand]
        keep = ~seq.other_touch(hand)
        sf = idx[keep]
        key = "rhand" if hand == "right" else "lhand"
        tmpl = _template(str(h.vtemp), src, f"{key}.vtemp")
        points = task["points"][hand]
        meta = {"name": seq.name, "subject": seq.subject, "object_name": seq.object_name,
                "intent": seq.intent, "hand": hand, "source_fps": seq.framerate, "vtemp": str(h.vtemp)}
        frames = hand_frames(
            hand=hand, source_frames=sf, global_orient=h.global_orient[sf], hand_pose=h.hand_pose[sf],
            transl=h.transl[sf], object_rotvec=seq.object_rotvec[sf], object_transl=seq.object_transl[sf],
            layer=_layer(task["mano"], hand), v_template=tmpl, betas=None,
            object_entry=task["entries"][hand], tree=_index(task, hand), params=params.protocol(), meta=meta)
        frames.counts["source_frames"] = int(seq.n_frames)
        frames.counts["dropped_other_hand"] = int((~keep).sum())
        out.append(frames)
    return out


# --------------------------------------------------------------------------- client side


def _params_hash(params: PrepareParams, mano_sha: dict) -> str:
    text = json.dumps({"params": params.to_json(), "mano": mano_sha}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _remove_store(path: str) -> None:
    # marked incomplete first: a reader opening the store while its files go is refused,
    # it never finds the old store complete with chunks missing (fill values)
    # and only a store that is provably hoi's (root attrs 'hoi'), never through a link:
    # anything else raises before a byte changes
    if "://" not in path or path.startswith("file://"):
        check_store_out(path)
    st.set_hoi_attrs(st.open_group(path, mode="r+", require_complete=False), complete=False, writing=True)
    if "://" in path and not path.startswith("file://"):
        import fsspec

        fs, _, paths = fsspec.get_fs_token_paths(path)
        if fs.exists(paths[0]):
            fs.rm(paths[0], recursive=True)
    elif os.path.exists(path):
        shutil.rmtree(path)


def _fresh_store(out: str, attributes: dict):
    """An empty group at ``out`` holding ``attributes``, replacing what is there.

    Local stores are built beside ``out`` and renamed into place, so a kill at any moment
    leaves no store, the old one or the new one with its root attrs, never a folder of
    debris that --resume would refuse as 'not a hoi store' (zarr's mode="w" deletes the old
    files one by one, then writes zarr.json). Leftovers of a killed replacement are removed
    when they are provably hoi's (:func:`pipelines.outputs.remove_store_debris`); what is at
    ``out`` is checked again (:func:`pipelines.outputs.check_store_out`): only an empty
    folder or a hoi store is ever replaced.
    """
    import zarr

    if "://" in out and not out.startswith("file://"):
        return zarr.open_group(out, mode="w", attributes=attributes)
    base = (out[len("file://"):] if out.startswith("file://") else out).rstrip("/")
    check_store_out(base)
    remove_store_debris(base)
    tmp = f"{base}.hoi-tmp-{uuid.uuid4().hex[:8]}"
    zarr.open_group(tmp, mode="w", attributes=attributes)
    old = None
    if os.path.exists(base):
        old = f"{tmp}-old"
        os.rename(base, old)
    os.rename(tmp, base)
    if old:
        shutil.rmtree(old, ignore_errors=True)
    return zarr.open_group(base, mode="r+")


def _write_objects(group, table: ObjectTable, paths: dict[str, str]) -> None:
    g = group.require_group("objects")
    g.attrs["description"] = ("object entries shared by all splits; entry 2k is an object, 2k+1 its mirror "
                              "(points x-negated, faces re-wound) used by left-hand frames")
    st.write_strings(g, "names", table.names, "object", "object name (GRAB: text before the first _ of the file)")
    st.write_array(g, "mirrored", table.mirrored, ("object",), "entry is the x -> -x mirror of the object")
    st.write_array(g, "points", table.points, ("object", "point", "xyz"),
                   "surface samples in the object's local frame (area-weighted, seeded)", "m",
                   chunks=(1,) + table.points.shape[1:])
    st.write_array(g, "normals", table.normals, ("object", "point", "xyz"), "unit outward normals of the samples",
                   chunks=(1,) + table.normals.shape[1:])
    vo = np.cumsum([0] + [len(v) for v in table.mesh_vertices]).astype(np.int64)
    fo = np.cumsum([0] + [len(f) for f in table.mesh_faces]).astype(np.int64)
    st.write_array(g, "mesh_vertices", np.concatenate(table.mesh_vertices).astype(np.float32),
                   ("mesh_vertex", "xyz"), "full object meshes, ragged: rows mesh_vertex_offsets[o]:[o+1]", "m")
    st.write_array(g, "mesh_faces", np.concatenate(table.mesh_faces).astype(np.int32), ("mesh_face", "corner"),
                   "triangles, indices local to each object's vertices; rows mesh_face_offsets[o]:[o+1]")
    st.write_array(g, "mesh_vertex_offsets", vo, ("object_edge",), "start row of each object's vertices (O+1)")
    st.write_array(g, "mesh_face_offsets", fo, ("object_edge",), "start row of each object's faces (O+1)")
    g.attrs["source_meshes"] = paths


def _write_split_tables(group, split: str, records: list[dict], params: PrepareParams,
                        templates: dict[int, list]) -> dict:
    """sequences/*, clips/*, windows/* of a split from the ledger records."""
    g = group[split]
    rows = [r for r in records if r["n"] > 0]
    seqg = g.require_group("sequences")
    seqg.attrs["description"] = "one row per source sequence and hand; frame/sequence indexes these rows"
    for key, desc in (("name", "sequence name, e.g. s1/mug_drink_1"), ("subject", "subject id"),
                      ("object_name", "object name"), ("intent", "motion intent"),
                      ("hand", "right or left (left frames are mirrored)")):
        st.write_strings(seqg, key, [r["meta"][key] for r in rows], "sequence", desc)
    st.write_array(seqg, "source_fps", np.array([r["meta"]["source_fps"] for r in rows], np.float64),
                   ("sequence",), "frame rate of the source file", "Hz")
    tmpl = np.array([templates[r["row"]] for r in rows], np.float32).reshape(len(rows), 778, 3)
    st.write_array(seqg, "v_template", tmpl, ("sequence", "vertex", "xyz"),
                   "MANO v_template used for this sequence (the subject's hand mesh, not mirrored)", "m",
                   chunks=(max(1, min(len(rows), 64)), 778, 3))
    betas = np.array([r["meta"].get("betas") or [0.0] * 10 for r in rows], np.float32).reshape(len(rows), 10)
    st.write_array(seqg, "betas", betas, ("sequence", "beta"),
                   "MANO shape coefficients (GRAB: zeros, the template carries the shape; HO3D: handBeta)")
    cs, cl = [], []
    for r in rows:
        for s, length in r["clips"]:
            cs.append(r["offset"] + s)
            cl.append(length)
    cs_a, cl_a = np.array(cs, np.int64), np.array(cl, np.int64)
    cg = g.require_group("clips")
    cg.attrs["description"] = "maximal runs of frames of one sequence and hand, consecutive after downsampling"
    st.write_array(cg, "start", cs_a, ("clip",), "first frame of the clip (index into this split's frames)")
    st.write_array(cg, "length", cl_a, ("clip",), "frames in the clip (>= window length)")
    ws = window_starts(cs_a, cl_a, params.window, params.stride)
    wg = g.require_group("windows")
    st.write_array(wg, "start", ws, ("window",), "first frame of each training window",
                   attrs={"length": params.window, "stride": params.stride})
    wg.attrs.update({"length": params.window, "stride": params.stride})
    total = int(sum(r["n"] for r in rows))
    return {"frames": total, "sequences": len(rows), "clips": int(len(cs_a)), "windows": int(len(ws))}


@dataclass
class SourcePlan:
    """What a dataset reader hands the generic prepare runner.

    ``items``: one task dict per source unit (a GRAB file, an HO3D sequence), each with at
    least ``split``, ``object`` and ``label`` (shown in skip lists), in a fixed order;
    ``mesh(object) -> (V, F, rel_path)``; ``task_fn(task) -> list[HandFrames]`` runs on the
    workers; ``template(meta) -> (778, 3)`` gives a record's MANO template (for the
    sequences table); ``param_attrs`` describe ``hand/params``; ``attrs`` are extra root attrs.
    ``extra_splits`` maps the name of a split without hand ground truth to ``{"specs": its
    per-frame arrays, "attrs": its group attrs, "array_attrs": {array: attrs to update}}``;
    its items come after every ground-truth item, and objects only it uses get the object
    entries after the ground-truth splits' ones (so those splits do not change).
    """

    dataset: str
    source_layout: str
    source: str
    items: list
    excluded: list
    mesh: Callable
    task_fn: Callable
    template: Callable
    pose_dim: int
    param_attrs: dict
    attrs: dict
    models: dict
    extra_splits: dict = field(default_factory=dict)


def prepare_grab(root: str | os.PathLike, mano: str | os.PathLike, out: str | os.PathLike, *,
                 params: PrepareParams | None = None, workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, overwrite: bool = False, show_progress: bool | None = None,
                 log=print, _fail_after: int | None = None) -> dict:
    """Convert a GRAB root into a store at ``out``; returns a summary dict.

    ``_fail_after`` (tests only) raises after that many files have been consumed, to
    simulate a crash between writes.
    """
    params = params or PrepareParams()
    check_store_out(out)  # a refused --out fails before any input is read (run_prepare checks again)
    groot = find_grab_root(root)
    log(f"GRAB root: {groot.root} (given as {groot.found_as})")
    files = groot.sequences(list(params.subjects) or None)
    if not files:
        raise InputError(groot.grab_dir, None, "no sequence files (grab/s*/<obj>_<intent>*.npz)")
    models = {side: load_mano(mano, side) for side in params.hand_list()}
    items, excluded = [], []
    first_file: dict[str, Path] = {}  # the first sequence of each object (named when its mesh is missing)
    for f in files:
        obj = f.name.split("_", 1)[0]
        split = split_of(obj, params.splits)
        if split is None:
            excluded.append(str(f.relative_to(groot.grab_dir)))
            continue
        items.append({"file": str(f), "root": str(groot.root), "mano": os.fspath(mano), "split": split,
                      "object": obj, "label": str(f)})
        first_file.setdefault(obj, f)
    check_split_coverage(params.splits, {f.name.split("_", 1)[0] for f in files}, "object", log)
    if not items:
        raise InputError(params.splits and "--split-file" or groot.grab_dir, None, "no sequence belongs to any split")

    def mesh(obj: str):
        rel = f"tools/object_meshes/contact_meshes/{obj}.ply"
        p = groot.root / rel
        if not p.is_file():
            raise InputError(first_file.get(obj, p), "obj_name",
                             f"object {obj!r} has no contact mesh {rel} in this GRAB root (an unknown object; "
                             "the default split would put it in train)")
        m = load_mesh(p, p, "object mesh")
        return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64), rel

    plan = SourcePlan(
        dataset="synthetic" if (groot.root / SYNTHETIC_MARKER).exists() else "grab", source_layout="grab",
        source=str(Path(root).resolve()), items=items, excluded=excluded, mesh=mesh, task_fn=process_grab_file,
        template=lambda meta: _template(meta["vtemp"], meta["name"], "vtemp"), pose_dim=24,
        param_attrs={"layer": "smplx MANO", "use_pca": True, "num_pca_comps": 24, "flat_hand_mean": True,
                     "betas": "zeros: the subject's template (sequences/v_template) carries the shape",
                     "left": "left-hand frames hold MANO_LEFT parameters; their vertices are mirrored"},
        attrs={"coordinate_frame": "GRAB world frame (z up), metres"}, models=models)
    return run_prepare(plan, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                       overwrite=overwrite, show_progress=show_progress, log=log, _fail_after=_fail_after)


def _warm_worker(_: int) -> bool:
    """Import and compile what a prepare task needs, once per worker process (the result is unused)."""
    import smplx  # noqa: F401
    import torch  # noqa: F401

    from hoidata.nearest import warm_walk

    keep_large_allocations()
    warm_walk()  # the features' compiled nearest-point walk
    return True


def run_prepare(plan: SourcePlan, out: str | os.PathLike, *, params: PrepareParams, workers: int | None = None,
                scheduler: str | None = None, resume: bool = False, overwrite: bool = False,
                show_progress: bool | None = None, log=print, _fail_after: int | None = None) -> dict:
    """The source-independent part of every ``hoi prepare``: store, ledger, dask tasks, writes."""
    out = os.fspath(out)
    t0 = time.perf_counter()
    keep_large_allocations()  # this process decodes every result (and, with --workers 0, reads)
    models = plan.models
    mano_sha = {side: m.sha256 for side, m in models.items()}
    phash = _params_hash(params, mano_sha)
    excluded = plan.excluded
    split_names = [s for s in (list(params.splits) or list(st.SPLITS))] + list(plan.extra_splits)

    def specs_of(split: str) -> dict:
        extra = plan.extra_splits.get(split)
        return extra["specs"] if extra else st.frame_specs(plan.pose_dim)
    # the store: fresh, resumed or refused. Only a hoi store is ever replaced or resumed: a
    # link, a file, a foreign folder or Zarr store, a path inside a store are refused untouched
    place = check_store_out(out)
    exists = place == "store" or (place == "remote" and st.store_exists(out))
    ledger = read_ledger(out) if exists else None
    if exists and not overwrite:
        group = st.open_group(out, mode="r+", require_complete=False)
        attrs = st.hoi_attrs(group)
        if attrs.get("complete") and not resume:
            raise StoreError(f"{out}: a complete store already exists; use --overwrite to replace it "
                             "(or --resume to check it is complete)")
        if attrs.get("complete") and resume:
            if ledger is not None:  # killed after the last array, before its metadata and ledger were done
                st.consolidate(out)
            remove_partial_writes(out)  # killed while writing metadata: zarr's temp files
            remove_ledger(out)  # and the temp files of its killed ledger writes, if any
            log(f"{out}: already complete; nothing to do")
            return {"store": out, "already_complete": True}
        if not resume:
            raise StoreError(f"{out}: an incomplete store exists (an interrupted run?); "
                             "rerun with --resume to finish it or --overwrite to start again")
        if attrs.get("params_hash") != phash:
            raise StoreError(f"{out}: root attrs 'hoi.params_hash': the store was started with other "
                             "parameters or MANO files; use the same options or --overwrite")
        views = [f"{s}/{v}" for s in st.split_groups(group) for v in st.list_views(group[s]) if v != "clean"]
        if ledger is None and views:
            # prepare never leaves an incomplete store with views: a resume would rebuild it
            # from scratch and delete them
            raise StoreError(f"{out}: root attrs 'hoi.complete': the store is incomplete but holds views "
                             f"({', '.join(views[:3])}{', ...' if len(views) > 3 else ''}) that rebuilding it "
                             "would delete, and no ledger to resume from; --overwrite rebuilds it anyway")
    else:
        if overwrite and exists:
            _remove_store(out)
        remove_all_ledgers(out)
        ledger = None
    # start the workers now: they import torch and smplx (seconds) while this process
    # samples the objects and sets the store up, instead of after it
    with dask_client(workers, scheduler) as client:
        if client is not None:
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            warm = [client.submit(_warm_worker, k, pure=False, key=f"hoi-warm-{uuid.uuid4().hex[:8]}-{k}")
                    for k in range(n_workers)]  # held, or dask would drop them unrun
        import zarr

        if ledger is None:
            # the root attrs come with the group: a store killed before its ledger exists is still
            # a hoi store, incomplete, that --resume starts again
            group = _fresh_store(out, {"hoi": st.json_safe({
                "schema": st.SCHEMA_VERSION, "params_hash": phash, "complete": False, "writing": True})})
            # objects first: every frame refers to them
            meshes, mesh_paths = {}, {}
            for item in plan.items:
                obj = item["object"]
                if obj not in meshes:
                    v, f, rel = plan.mesh(obj)
                    meshes[obj], mesh_paths[obj] = (v, f), rel
            # entries of the ground-truth splits' objects first (sorted), then objects only the
            # splits without ground truth use: adding such a split leaves the others' bytes alone
            gt_objects = sorted({it["object"] for it in plan.items if it["split"] not in plan.extra_splits})
            order = gt_objects + sorted(set(meshes) - set(gt_objects))
            table = build_object_table(meshes, params.points, params.seed, order=order)
            _write_objects(group, table, mesh_paths)
            st.set_hoi_attrs(group, schema=st.SCHEMA_VERSION, dataset=plan.dataset, source_layout=plan.source_layout,
                             created_by=f"hoi {__version__}", source=plan.source, **plan.attrs,
                             mano=mano_sha, mano_paths={side: m.path for side, m in models.items()},
                             prepare=params.to_json(), params_hash=phash,
                             fps=None, complete=False, writing=True)
            for split in split_names:
                sg = group.require_group(split)
                if split in plan.extra_splits:
                    sg.attrs.update(st.json_safe(plan.extra_splits[split]["attrs"]))
                else:
                    sg.attrs["description"] = f"the {split} split; this group is the clean (ground-truth) view"
                    pg = sg.require_group("hand/params")
                    pg.attrs.update(plan.param_attrs)
                SplitWriter(sg, specs_of(split), params.chunk)  # creates the empty arrays
            ledger = {"params_hash": phash, "files_done": 0, "splits": {s: {"flushed": 0, "records": []}
                                                                         for s in split_names}, "skipped": []}
            write_ledger(out, ledger)
        else:
            group = zarr.open_group(out, mode="r+")
            remove_partial_writes(out)
            log(f"resuming {out}: {ledger['files_done']} of {len(plan.items)} items done before")

        objects = group["objects"]
        names = list(objects["names"][:])
        mirrored = objects["mirrored"][:]
        points = objects["points"]
        entry_of = {(n, bool(m)): i for i, (n, m) in enumerate(zip(names, mirrored))}

        # trust only what is flushed: records wholly below 'flushed' survive, the rest is redone
        resume_from = ledger["files_done"]
        for split, sd in ledger["splits"].items():
            safe = [r for r in sd["records"] if r["offset"] + r["n"] <= sd["flushed"]]
            if len(safe) < len(sd["records"]):
                first_unsafe = sd["records"][len(safe)]["file_index"]
                resume_from = min(resume_from, first_unsafe)
        for split, sd in ledger["splits"].items():
            sd["records"] = [r for r in sd["records"] if r["file_index"] < resume_from]
        ledger["skipped"] = [s for s in ledger["skipped"] if s["file_index"] < resume_from]
        ledger["files_done"] = resume_from
        writers = {}
        rows = {split: sum(1 for r in sd["records"] if r["n"] > 0) for split, sd in ledger["splits"].items()}
        for split, sd in ledger["splits"].items():
            start = sd["records"][-1]["offset"] + sd["records"][-1]["n"] if sd["records"] else 0
            writers[split] = SplitWriter(group[split], specs_of(split), params.chunk, flushed=sd["flushed"],
                                         start=start, create=False)

        tasks = []
        for item in plan.items:
            obj = item["object"]
            tasks.append({**item, "params": params,
                          "entries": {h: entry_of[(obj, h == "left")] for h in params.hand_list()},
                          "points": {h: np.asarray(points[entry_of[(obj, h == "left")]]) for h in params.hand_list()}})
        todo = list(range(resume_from, len(tasks)))
        if client is not None:
            # one triangulation per object for the whole run (hoidata/nearest.py), computed
            # first on the workers; every sequence task of the object gets the same result
            # (an object and its mirrored entry share it)
            graphs: dict[str, Any] = {}
            for i in todo:
                obj = tasks[i]["object"]
                if obj not in graphs:
                    pts = next(iter(tasks[i]["points"].values()))
                    graphs[obj] = client.submit(delaunay_graph, pts, pure=False,
                                                key=f"hoi-graph-{uuid.uuid4().hex[:8]}-{obj}")
                tasks[i]["graphs"] = {h: graphs[obj] for h in tasks[i]["points"]}

        def on_error(i: int, exc: BaseException) -> bool:
            return params.skip_bad and isinstance(exc, InputError)

        counts: dict[str, int] = {}
        src_frames = 0
        consumed = 0
        with progress_bar(f"prepare {plan.source_layout}", len(tasks), unit="sequences", enabled=show_progress,
                             rate_label="source frames") as advance:
            advance(resume_from)
            run = run_in_order(client, plan.task_fn, [tasks[i] for i in todo],
                               key_prefix=f"hoi-prepare-{uuid.uuid4().hex[:8]}", on_error=on_error)
            for j, result in run:
                i = todo[j]
                if isinstance(result, BaseException):
                    ledger["skipped"].append({"file_index": i, "file": tasks[i]["label"], "error": str(result)})
                    log(f"skipped: {result}")
                else:
                    split = tasks[i]["split"]
                    sd = ledger["splits"][split]
                    for hf in result:
                        for k, v in hf.counts.items():
                            k = f"{split}_{k}" if split in plan.extra_splits else k
                            counts[k] = counts.get(k, 0) + v
                        row = rows[split]  # sequences-table row of this hand's frames (if it keeps any)
                        rows[split] += 1 if hf.n else 0
                        rec = {"file_index": i, "n": hf.n, "clips": hf.clips, "meta": hf.meta, "row": row,
                               "offset": writers[split].total}
                        if hf.n:
                            arrays = dict(hf.arrays)
                            arrays["frame/sequence"] = np.full(hf.n, row, np.int32)
                            writers[split].append(arrays)
                        sd["records"].append(rec)
                    src_frames += result[0].counts.get("source_frames", 0) if result else 0
                for split, w in writers.items():
                    ledger["splits"][split]["flushed"] = w.flush()
                ledger["files_done"] = i + 1
                write_ledger(out, ledger)
                consumed += 1
                advance(1, frames=src_frames)
                src_frames = 0
                if _fail_after is not None and consumed >= _fail_after:
                    raise RuntimeError("injected failure (test)")

        # finalise: tails, tables, attrs, consolidated metadata; then the ledger goes
        summary: dict[str, Any] = {"store": out, "splits": {}}
        for split, w in writers.items():
            ledger["splits"][split]["flushed"] = w.flush(final=True)
            templates = {r["row"]: plan.template(r["meta"]) for r in ledger["splits"][split]["records"] if r["n"] > 0}
            summary["splits"][split] = _write_split_tables(group, split, ledger["splits"][split]["records"], params,
                                                           templates)
            for name, a in plan.extra_splits.get(split, {}).get("array_attrs", {}).items():
                group[split][name].attrs.update(st.json_safe(a))
        fps = sorted({r["meta"]["source_fps"] for sd in ledger["splits"].values() for r in sd["records"]})
        if len(fps) > 1:
            log(f"warning: source frame rates differ ({fps}); root attr fps is that of the first")
        st.set_hoi_attrs(group, fps=(fps[0] / params.step) if fps else None,
                         skipped=[{"file": s["file"], "error": s["error"]} for s in ledger["skipped"]],
                         excluded=excluded, complete=True, writing=False)
        st.consolidate(out)
        remove_ledger(out)
        summary["skipped"] = [s["file"] for s in ledger["skipped"]]
        summary["excluded"] = excluded
        summary["counts"] = counts
        summary["elapsed_s"] = time.perf_counter() - t0
        return summary


# --------------------------------------------------------------------------- HO3D

#: A documented default split of HO3D's train sequences by object (the evaluation set has no
#: hand ground truth and stays out of the GT splits): sequence-name prefixes per split.
HO3D_DEFAULT_SPLITS = {"test": ("SM", "MC", "ShSu"), "val": ("SB", "GSF")}


def ho3d_split_of(seq: str, splits: dict[str, list[str]]) -> str | None:
    """Split of an HO3D sequence: ``--split-file`` lists sequence names; default by name prefix."""
    if splits:
        for split, names in splits.items():
            if seq in names:
                return split
        return None
    stem = seq.rstrip("0123456789")
    for split, prefixes in HO3D_DEFAULT_SPLITS.items():
        if stem in prefixes:
            return split
    return "train"


@functools.lru_cache(maxsize=4)
def _full_pose_layer(mano_path: str) -> ManoLayer:
    import torch

    torch.set_num_threads(1)
    return ManoLayer(load_mano(mano_path, "right"), use_pca=False, flat_hand_mean=True)


def process_ho3d_sequence(task: dict) -> list[HandFrames]:
    """Worker task: one HO3D sequence (its listed, annotated frames) -> clean-view frames
    (or, for an evaluation sequence, :func:`process_ho3d_evaluation`)."""
    from scipy.spatial.transform import Rotation

    from hoidata.ho3d import ho3d_to_store_pose, read_ho3d_sequence

    if task.get("source_split", "train") == "evaluation":
        return process_ho3d_evaluation(task)
    params: PrepareParams = task["params"]
    seq = read_ho3d_sequence(task["root"], task["seq"], task["frames"], split="train")
    keep = np.flatnonzero(seq.frame_ids % params.step == 0)
    fid = seq.frame_ids[keep]
    R_row, t = ho3d_to_store_pose(seq.obj_rot[keep], seq.obj_trans[keep])
    # hand_frames poses objects from GRAB-style rotation vectors (world = local @ R(rv) + t)
    rotvec = Rotation.from_matrix(R_row).as_rotvec() if len(keep) else np.zeros((0, 3))
    betas = seq.betas[keep[0]] if len(keep) else np.zeros(10)
    meta = {"name": f"train/{seq.seq}", "subject": seq.seq.rstrip("0123456789"), "object_name": seq.obj_name,
            "intent": "grasp", "hand": "right", "source_fps": float(task.get("fps", 30.0)), "vtemp": None,
            "betas": [float(b) for b in betas]}
    frames = hand_frames(hand="right", source_frames=fid, global_orient=seq.global_orient[keep],
                         hand_pose=seq.hand_pose[keep], transl=seq.transl[keep], object_rotvec=rotvec,
                         object_transl=t, layer=_full_pose_layer(task["mano"]), v_template=None, betas=betas,
                         object_entry=task["entries"]["right"], tree=_index(task, "right"),
                         params=params.protocol(), meta=meta)
    frames.counts["source_frames"] = int(len(task["frames"]))
    frames.counts["unannotated"] = int(seq.n_unannotated)
    return [frames]


def process_ho3d_evaluation(task: dict) -> list[HandFrames]:
    """Worker task: one HO3D evaluation sequence (listed, annotated frames) -> frames without a hand.

    Object poses (row convention), the root joint and the bounding box; the distance filter
    on the root joint (:func:`hoidata.clean_view.root_joint_frames`); clips as for the GT splits.
    """
    from hoidata.clean_view import root_joint_frames
    from hoidata.ho3d import ho3d_to_store_pose, read_ho3d_sequence

    params: PrepareParams = task["params"]
    seq = read_ho3d_sequence(task["root"], task["seq"], task["frames"], split="evaluation")
    keep = np.flatnonzero(seq.frame_ids % params.step == 0)
    R_row, t = ho3d_to_store_pose(seq.obj_rot[keep], seq.obj_trans[keep])
    meta = {"name": f"evaluation/{seq.seq}", "subject": seq.seq.rstrip("0123456789"), "object_name": seq.obj_name,
            "intent": "grasp", "hand": "right", "source_fps": float(task.get("fps", 30.0)), "vtemp": None,
            "betas": None}
    frames = root_joint_frames(source_frames=seq.frame_ids[keep], root_joint=seq.hand_root[keep],
                               bounding_box=seq.hand_bbox[keep], object_rotation=R_row, object_translation=t,
                               object_entry=task["entries"]["right"], tree=_index(task, "right"),
                               params=params.protocol(), meta=meta)
    frames.counts["source_frames"] = int(len(task["frames"]))
    frames.counts["unannotated"] = int(seq.n_unannotated)
    return [frames]


#: Group attrs of the ``evaluation`` split (``--include-evaluation``); see docs/store.md.
HO3D_EVALUATION_ATTRS = {
    "description": "HO3D's evaluation set (prepare ho3d --include-evaluation): the frames listed in "
                   "evaluation.txt with object poses, the hand's root joint and bounding box, sequences, clips "
                   "and windows. No hand ground truth: no hand/verts, hand/joints, hand/params or features in "
                   "this group. Import a tracker's output as a view (hoi refine --tracker FILE --split "
                   "evaluation) to refine it against these object poses.",
    "ground_truth": False,
    "ground_truth_reason": "HO3D's evaluation metas hold no hand parameters, only the root joint and a "
                           "bounding box",
    "distance_filter": "the root joint (hand/root_joint) within prepare.max_distance of the nearest posed object "
                       "point (the GT splits use the wrist centre of the MANO hand)",
}


def prepare_ho3d(root: str | os.PathLike, mano: str | os.PathLike, models: str | os.PathLike,
                 out: str | os.PathLike, *, params: PrepareParams | None = None, fps: float = 30.0,
                 workers: int | None = None, scheduler: str | None = None, resume: bool = False,
                 overwrite: bool = False, show_progress: bool | None = None, log=print,
                 _fail_after: int | None = None) -> dict:
    """Convert an HO3D (v2/v3) root into a store at ``out`` with the same stages as GRAB.

    Frames listed in ``train.txt`` and annotated; MANO with the full 45-D pose and the
    frame's betas (right hand only); objects posed from HO3D's column convention into the
    store's row convention (``rotation = R^T``); coordinates stay in HO3D's OpenGL camera
    frame (no reflection). ``params.step`` defaults to 1 here (no downsampling).

    With ``params.include_evaluation`` the store also gets the split ``evaluation``: the
    frames listed in ``evaluation.txt``, object poses and the hand's root joint, no hand
    ground truth (docs/store.md); the train/val/test splits are byte-identical to a run
    without it.
    """
    from hoidata.ho3d import find_ho3d_root, load_ycb_model, read_frame_list, read_meta

    params = params or PrepareParams(step=1, hands="right")
    check_store_out(out)  # a refused --out fails before any input is read (run_prepare checks again)
    from hoidata.checks import FPS_MAX, check_number

    fps = check_number(fps, "--fps", lo=0, lo_open=True, hi=FPS_MAX)
    if params.hands != "right":
        raise InputError(root, "--hands", "HO3D has right hands only")
    if "evaluation" in params.splits:
        raise InputError("--split-file", "evaluation", "the name is reserved for HO3D's evaluation set, which has no "
                         "hand ground truth (prepare it with --include-evaluation); name the GT splits otherwise")
    hroot = find_ho3d_root(root)
    log(f"HO3D root: {hroot}")
    lists = read_frame_list(hroot, "train")
    check_split_coverage(params.splits, lists, "sequence", log)
    model = load_mano(mano, "right")
    items, excluded = [], []
    for seq in sorted(lists):
        split = ho3d_split_of(seq, params.splits)
        if split is None:
            excluded.append(seq)
            continue
        first = hroot / "train" / seq / "meta" / f"{lists[seq][0]:04d}.pkl"
        obj = read_meta(first).get("objName")
        if not isinstance(obj, str):
            raise InputError(first, "objName", "missing or not a string")
        items.append({"root": str(hroot), "seq": seq, "frames": list(lists[seq]), "mano": os.fspath(mano),
                      "split": split, "object": obj, "label": f"train/{seq}", "fps": fps})
    if not items:
        raise InputError(hroot / "train.txt", None, "no listed sequence belongs to any split")
    extra_splits = {}
    if params.include_evaluation:
        ev = read_frame_list(hroot, "evaluation")
        if not ev:
            log(f"warning: {hroot / 'evaluation.txt'} lists no frames; the evaluation split will be empty")
        for seq in sorted(ev):
            first = hroot / "evaluation" / seq / "meta" / f"{ev[seq][0]:04d}.pkl"
            obj = read_meta(first).get("objName")
            if not isinstance(obj, str):
                raise InputError(first, "objName", "missing or not a string")
            items.append({"root": str(hroot), "seq": seq, "frames": list(ev[seq]), "mano": os.fspath(mano),
                          "split": "evaluation", "source_split": "evaluation", "object": obj,
                          "label": f"evaluation/{seq}", "fps": fps})

    def mesh(obj: str):
        v, f = load_ycb_model(models, obj)
        return v, f, f"{obj}/textured_simple.obj"

    tmpl = model.v_template
    param_attrs = {"layer": "smplx MANO", "use_pca": False, "num_pca_comps": 45, "flat_hand_mean": True,
                   "betas": "per sequence in sequences/betas (HO3D handBeta); template: the model's"}
    if params.include_evaluation:
        extra_splits["evaluation"] = {
            "specs": st.no_ground_truth_specs(),
            "attrs": {**HO3D_EVALUATION_ATTRS,
                      "mano_layer": {**param_attrs, "pose_dim": 45,
                                     "betas": "unknown (zeros in sequences/betas): a tracker's may be given"}},
            "array_attrs": {
                "sequences/betas": {"description": "zeros: HO3D's evaluation metas hold no handBeta (a tracker's "
                                                   "output may carry its own)"},
                "sequences/v_template": {"description": "the MANO model's v_template, which a tracker's MANO "
                                                        "parameters are posed with (no subject template)"}}}
    plan = SourcePlan(
        dataset="synthetic" if (hroot / SYNTHETIC_MARKER).exists() else "ho3d", source_layout="ho3d",
        source=str(Path(root).resolve()), items=items, excluded=excluded, mesh=mesh, task_fn=process_ho3d_sequence,
        template=lambda meta: tmpl, pose_dim=45,
        param_attrs=param_attrs,
        attrs={"coordinate_frame": "HO3D OpenGL camera frame (x right, y up, z towards the viewer; "
                                   "objects at z < 0), metres; not reflected",
               "models": os.fspath(models), "source_fps": fps},
        models={"right": model}, extra_splits=extra_splits)
    return run_prepare(plan, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                       overwrite=overwrite, show_progress=show_progress, log=log, _fail_after=_fail_after)
