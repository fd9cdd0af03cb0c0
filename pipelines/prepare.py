"""`hoi prepare`: a source dataset -> a chunked Zarr store (schema v1), on dask, resumable.

A dataset hands :func:`run_prepare` a :class:`hoidata.source_plan.SourcePlan`
(:func:`hoidata.grab_plan.grab_plan`, :func:`hoidata.ho3d_plan.ho3d_plan`). One task per
source unit (a GRAB file, an HO3D sequence) computes the clean-view frames of its hands on a
worker; this process consumes the results in plan order and appends them to each split with
a :class:`SplitWriter` (whole chunks, one writer), so the store does not depend on the
number of workers. A ledger beside the store records what is safely on disk; ``--resume``
continues from it and produces the same bytes as an uninterrupted run. The root attr
``hoi.complete`` is set only after every array is written.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hoidata import __version__
from hoidata.clean_view import HandFrames, ProtocolParams
from hoidata.errors import InputError, StoreError
from hoidata.grab_plan import grab_plan
from hoidata.ho3d_plan import ho3d_plan
from hoidata.nearest import delaunay_graph
from hoidata.objects import build_object_table
from hoidata.progress import logger, progress_bar
from hoidata import spans
# the --split-file checks are the command's (cli, tests) as much as the plans'
from hoidata.source_plan import SourcePlan, check_split_coverage, check_splits, load_splits  # noqa: F401
from hoidata import store as st
from hoidata.store_write import write_objects, write_split_tables

from .framewriter import SplitWriter
from hoidata.outputs import SYNTHETIC_MARKER, check_store_out, remove_store_debris, remove_store_folder
from .ledger import Ledger, remove_all_ledgers, remove_partial_writes
from .runner import dask_client, keep_large_allocations, prestart_workers, run_in_order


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
        remove_store_folder(path)


def _fresh_store(out: str, attributes: dict):
    """An empty group at ``out`` holding ``attributes``, replacing what is there.

    Local stores are built beside ``out`` and renamed into place, so a kill at any moment
    leaves no store, the old one or the new one with its root attrs, never a folder of
    debris that --resume would refuse as 'not a hoi store' (zarr's mode="w" deletes the old
    files one by one, then writes zarr.json). Leftovers of a killed replacement are removed
    when they are provably hoi's (:func:`hoidata.outputs.remove_store_debris`); what is at
    ``out`` is checked again (:func:`hoidata.outputs.check_store_out`): only an empty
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
        remove_store_folder(old, ignore_errors=True)
    return zarr.open_group(base, mode="r+")


def prepare_grab(root: str | os.PathLike, mano: str | os.PathLike, out: str | os.PathLike, *,
                 params: PrepareParams | None = None, workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, overwrite: bool = False, timings: list | None = None) -> dict:
    """Convert a GRAB root into a store at ``out``; returns a summary dict (``timings``: see
    :func:`run_prepare`)."""
    params = params or PrepareParams()
    check_store_out(out)  # a refused --out fails before any input is read (run_prepare checks again)
    if timings is not None:
        spans.start()
    try:
        prestart_workers(workers, scheduler)  # the workers' imports overlap the plan and the setup
        with spans.span("plan"):
            plan = grab_plan(root, mano, params)
        return run_prepare(plan, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                           overwrite=overwrite, timings=timings)
    except BaseException:
        spans.stop()  # a failed run leaves nothing recording in this process
        raise


def prepare_ho3d(root: str | os.PathLike, mano: str | os.PathLike, models: str | os.PathLike,
                 out: str | os.PathLike, *, params: PrepareParams | None = None, fps: float = 30.0,
                 workers: int | None = None, scheduler: str | None = None, resume: bool = False,
                 overwrite: bool = False) -> dict:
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
    params = params or PrepareParams(step=1, hands="right")
    check_store_out(out)  # a refused --out fails before any input is read (run_prepare checks again)
    prestart_workers(workers, scheduler)
    plan = ho3d_plan(root, mano, models, params, fps=fps)
    return run_prepare(plan, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                       overwrite=overwrite)


#: With ``timings``: the spans a prepare's worker processes record, and the wall-time
#: account's category of every span it records (:func:`hoidata.spans.wall_account`).
WORKER_SPANS = frozenset({"warm-up", "triangulation", "task", "read", "hand frames", "MANO"})
ACCOUNT_CATEGORIES = {"plan": "startup/warm-up", "cluster start": "startup/warm-up", "warm-up": "startup/warm-up",
                      "setup": "objects, store setup", "triangulation": "triangulation",
                      "triangulation (client)": "triangulation", "read": "read",
                      "MANO": "MANO", "hand frames": "features", "task": "other task work", "write": "write",
                      "finalise": "finalise", "cluster close": "finalise"}


def _run_task(task_fn: Callable[[dict], list[HandFrames]], task: dict) -> list[HandFrames]:
    """``task_fn(task)`` on a worker, with glibc keeping the large blocks a source file decodes into."""
    keep_large_allocations()
    with spans.span("task"):
        return task_fn(task)


def warm_up() -> None:
    """Import and compile what a prepare task needs (seconds, once per process): local
    workers are forked from a server that ran this (``pipelines/worker_preload.py``)."""
    import smplx  # noqa: F401
    import torch  # noqa: F401

    from hoidata.grab import touch_masks
    from hoidata.nearest import warm_walk

    keep_large_allocations()
    warm_walk()  # the features' compiled nearest-point walk
    touch_masks(np.zeros((1, 1), np.int8))  # and the contact labels' loop (GRAB's int8)


def _warm_worker(_: int) -> bool:
    """:func:`warm_up` on a worker (the result is unused)."""
    with spans.span("warm-up"):
        warm_up()
    return True


def _given(value: Any) -> Any:
    """A value computed in this process, as the result of a task (recomputable where lost)."""
    return value


def _triangulate(points: np.ndarray, span: str = "triangulation"):
    """:func:`hoidata.nearest.delaunay_graph` of an object's points (a worker task, or in a
    thread of this process while the cluster starts: ``span`` names it so)."""
    with spans.span(span):
        return delaunay_graph(points)


def run_prepare(plan: SourcePlan, out: str | os.PathLike, *, params: PrepareParams, workers: int | None = None,
                scheduler: str | None = None, resume: bool = False, overwrite: bool = False,
                timings: list | None = None) -> dict:
    """The source-independent part of every ``hoi prepare``: store, ledger, dask tasks, writes.

    ``timings``: a list that receives the run's spans, ``(pid, name, t0, t1)``, from this
    process and every worker (:mod:`hoidata.spans`; names: :data:`ACCOUNT_CATEGORIES`); a run
    that fails stops the recording in this process (a local cluster's workers end with it).
    """
    if timings is not None and not spans.recording():
        spans.start()
    try:
        return _run_prepare(plan, out, params=params, workers=workers, scheduler=scheduler, resume=resume,
                            overwrite=overwrite, timings=timings)
    except BaseException:
        if timings is not None:
            spans.stop()
        raise


def _run_prepare(plan: SourcePlan, out: str | os.PathLike, *, params: PrepareParams, workers: int | None,
                 scheduler: str | None, resume: bool, overwrite: bool, timings: list | None) -> dict:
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
    ledger = Ledger(out)
    found = ledger.load() if exists else False
    if exists and not overwrite:
        group = st.open_group(out, mode="r+", require_complete=False)
        attrs = st.hoi_attrs(group)
        if attrs.get("complete") and not resume:
            raise StoreError(f"{out}: a complete store already exists; use --overwrite to replace it "
                             "(or --resume to check it is complete)")
        if attrs.get("complete") and resume:
            if found:  # killed after the last array, before its metadata and ledger were done
                st.consolidate(out)
            remove_partial_writes(out)  # killed while writing metadata: zarr's temp files
            ledger.remove()  # and the temp files of its killed ledger writes, if any
            logger.info(f"{out}: already complete; nothing to do")
            return {"store": out, "already_complete": True}
        if not resume:
            raise StoreError(f"{out}: an incomplete store exists (an interrupted run?); "
                             "rerun with --resume to finish it or --overwrite to start again")
        if attrs.get("params_hash") != phash:
            raise StoreError(f"{out}: root attrs 'hoi.params_hash': the store was started with other "
                             "parameters or MANO files; use the same options or --overwrite")
        views = [f"{s}/{v}" for s in st.split_groups(group) for v in st.list_views(group[s]) if v != "clean"]
        if not found and views:
            # prepare never leaves an incomplete store with views: a resume would rebuild it
            # from scratch and delete them
            raise StoreError(f"{out}: root attrs 'hoi.complete': the store is incomplete but holds views "
                             f"({', '.join(views[:3])}{', ...' if len(views) > 3 else ''}) that rebuilding it "
                             "would delete, and no ledger to resume from; --overwrite rebuilds it anyway")
    else:
        if overwrite and exists:
            _remove_store(out)
        remove_all_ledgers(out)
        found = False
    with ExitStack() as stack:
        t_setup = time.time()
        import zarr

        if not found:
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
            write_objects(group, table, mesh_paths)
            dataset = "synthetic" if (Path(plan.root) / SYNTHETIC_MARKER).exists() else plan.dataset
            st.set_hoi_attrs(group, schema=st.SCHEMA_VERSION, dataset=dataset, source_layout=plan.source_layout,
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
            ledger.begin(phash, split_names)
        else:
            group = zarr.open_group(out, mode="r+")
            remove_partial_writes(out)
            logger.info(f"resuming {out}: {ledger.done} of {len(plan.items)} items done before")

        objects = group["objects"]
        names = list(objects["names"][:])
        mirrored = objects["mirrored"][:]
        points = np.asarray(objects["points"][...])  # (O, P, 3), read once: every task takes its entries
        entry_of = {(n, bool(m)): i for i, (n, m) in enumerate(zip(names, mirrored))}

        # trust only what is flushed: items whose frames are wholly on disk survive, the rest is redone
        resume_from = ledger.trusted()
        records = {split: [r for r in ledger.records if r.get("split") == split] for split in split_names}
        writers = {}
        rows = {split: sum(1 for r in recs if r["n"] > 0) for split, recs in records.items()}
        for split, recs in records.items():
            start = recs[-1]["offset"] + recs[-1]["n"] if recs else 0
            writers[split] = SplitWriter(group[split], specs_of(split), params.chunk, flushed=ledger.flushed[split],
                                         start=start, create=False)

        tasks = []
        for item in plan.items:
            obj = item["object"]
            tasks.append({**item, "params": params,
                          "entries": {h: entry_of[(obj, h == "left")] for h in params.hand_list()},
                          "points": {h: np.asarray(points[entry_of[(obj, h == "left")]]) for h in params.hand_list()}})
        todo = list(range(resume_from, len(tasks)))
        # one triangulation per object for the whole run (hoidata/nearest.py); every sequence task
        # of the object gets the same result (an object and its mirrored entry share it). This
        # process starts them in a thread (Qhull releases the GIL) while the cluster starts; the
        # ones not begun by the time the workers are up are computed first on the workers
        object_points: dict[str, np.ndarray] = {}
        for i in todo:
            object_points.setdefault(tasks[i]["object"], next(iter(tasks[i]["points"].values())))
        early = {}
        if workers != 0 or scheduler:
            pool = stack.enter_context(ThreadPoolExecutor(1, thread_name_prefix="hoi-triangulation"))
            early = {obj: pool.submit(_triangulate, pts, "triangulation (client)") for obj, pts in object_points.items()}
            # on an error or a Ctrl-C, the pool's exit waits for the one running, not for the rest
            stack.callback(lambda: [f.cancel() for f in early.values()])
        spans.add("setup", t_setup)
        # the cluster after the store's setup: a local cluster's workers are forked from a
        # server that has been importing torch and smplx since the command started
        # (pipelines.runner.prestart_workers), in parallel with the setup
        with spans.span("cluster start"):
            client = stack.enter_context(dask_client(workers, scheduler))
        t_setup = time.time()
        if client is not None:
            if timings is not None:
                client.run(spans.start)
            n_workers = max(1, len(client.scheduler_info().get("workers", {})))
            warm = [client.submit(_warm_worker, k, pure=False, key=f"hoi-warm-{uuid.uuid4().hex[:8]}-{k}")
                    for k in range(n_workers)]  # held, or dask would drop them unrun
            # the ones not begun here go to the workers first (cancelled here, all of them before
            # waiting for the one running: the workers are idle until their first graph)
            graphs: dict[str, Any] = {
                obj: client.submit(_triangulate, pts, pure=False, key=f"hoi-graph-{uuid.uuid4().hex[:8]}-{obj}")
                for obj, pts in object_points.items() if early[obj].cancel()}
            for obj in object_points:
                if obj not in graphs:  # begun here (done within a second or so), handed over as a task:
                    # unlike scattered data, a task's result lost with its worker is computed again
                    graphs[obj] = client.submit(_given, early[obj].result(), pure=False,
                                                key=f"hoi-graph-{uuid.uuid4().hex[:8]}-{obj}")
            for i in todo:
                tasks[i]["graphs"] = {h: graphs[tasks[i]["object"]] for h in tasks[i]["points"]}

        spans.add("setup", t_setup)

        def on_error(i: int, exc: BaseException) -> bool:
            return params.skip_bad and isinstance(exc, InputError)

        counts: dict[str, int] = {}
        src_frames = 0
        with progress_bar(f"prepare {plan.source_layout}", len(tasks), unit="sequences",
                             rate_label="source frames") as advance:
            advance(resume_from)
            # results are consumed in plan order: 4 tasks in flight per worker, so that a long
            # sequence holds up the others less (2 per worker left a worker idle ~10 % of the run)
            run = run_in_order(client, functools.partial(_run_task, plan.task_fn), [tasks[i] for i in todo],
                               window=4 * n_workers if client is not None else None,
                               key_prefix=f"hoi-prepare-{uuid.uuid4().hex[:8]}", on_error=on_error)
            for j, result in run:
                t_write = time.time()
                i = todo[j]
                recs, needs = [], {}
                if isinstance(result, BaseException):
                    recs.append({"file": tasks[i]["label"], "error": str(result)})
                    logger.warning(f"skipped: {result}")
                else:
                    split = tasks[i]["split"]
                    for hf in result:
                        for k, v in hf.counts.items():
                            k = f"{split}_{k}" if split in plan.extra_splits else k
                            counts[k] = counts.get(k, 0) + v
                        row = rows[split]  # sequences-table row of this hand's frames (if it keeps any)
                        rows[split] += 1 if hf.n else 0
                        rec = {"split": split, "n": hf.n, "clips": hf.clips, "meta": hf.meta, "row": row,
                               "offset": writers[split].total}
                        if hf.n:
                            arrays = dict(hf.arrays)
                            arrays["frame/sequence"] = np.full(hf.n, row, np.int32)
                            writers[split].append(arrays)
                        recs.append(rec)
                        needs[split] = rec["offset"] + rec["n"]
                        records[split].append(rec)
                    src_frames += result[0].counts.get("source_frames", 0) if result else 0
                ledger.commit(recs, needs, {split: w.flush() for split, w in writers.items()})
                advance(1, frames=src_frames)
                src_frames = 0
                spans.add("write", t_write)

        # finalise: tails, tables, attrs, consolidated metadata; then the ledger goes
        t_final = time.time()
        summary: dict[str, Any] = {"store": out, "splits": {}}
        for split, w in writers.items():
            w.flush(final=True)
            templates = {r["row"]: plan.template(r["meta"]) for r in records[split] if r["n"] > 0}
            summary["splits"][split] = write_split_tables(group, split, records[split], params.window, params.stride,
                                                          templates)
            for name, a in plan.extra_splits.get(split, {}).get("array_attrs", {}).items():
                group[split][name].attrs.update(st.json_safe(a))
        fps = sorted({r["meta"]["source_fps"] for recs in records.values() for r in recs})
        if len(fps) > 1:
            logger.warning(f"warning: source frame rates differ ({fps}); root attr fps is that of the first")
        skipped = [{"file": r["file"], "error": r["error"]} for r in ledger.records if "error" in r]
        st.set_hoi_attrs(group, fps=(fps[0] / params.step) if fps else None, skipped=skipped,
                         excluded=excluded, complete=True, writing=False)
        st.consolidate(out)
        ledger.remove()
        summary["skipped"] = [r["file"] for r in skipped]
        summary["excluded"] = excluded
        summary["counts"] = counts
        spans.add("finalise", t_final)
        if timings is not None and client is not None:
            for worker_spans in client.run(spans.stop).values():
                timings.extend(worker_spans)
        t_close = time.time()
    spans.add("cluster close", t_close)
    if timings is not None:
        timings.extend(spans.stop())
    summary["elapsed_s"] = time.perf_counter() - t0
    return summary
