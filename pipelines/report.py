"""`hoi report`: the layout of the paper's tables, regenerated on a prepared store.

Table 1: the five GRAB tasks (translation 0.01 / 0.02 m, pose 0.3 / 0.5, balanced
0.01 m & 0.3), rows Perturbation, the smoothing baselines and each checkpoint (refined
with post-optimisation), columns MPJPE, MPVPE, IV, C-IoU (plus PD and acceleration).
Tables 3 and 4: the balanced task, one row per checkpoint labelled by its config; Table 4
adds the "w/o post-optimization" row of each checkpoint. Table 5: the same rows on a
store prepared with ``--max-distance 0.30`` (the models trained at 0.15).

Each row is a view of the split (``perturbed/<task>``, ``predictions/<task>-<row>``, about
as large as the split's clean hand each). By default the report makes them in a scratch
store, a local copy of the root attrs, ``objects/`` and the split's clean arrays (no other
split, no existing view) in a temp folder, and removes it at the end, on an error or on
Ctrl-C too: the user's store is only read, and may be remote (an fsspec URL). A perturbed
view the store already holds with the same mode, sigmas and seed is copied into the scratch
store instead of being made again. ``keep_views=True`` writes the views into the store
itself, where a rerun reuses the perturbed ones. docs/store.md describes the layout.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import stat
import tempfile
from dataclasses import asdict

from hoidata import open_store
from hoidata import store as st
from hoidata.errors import HoiError, InputError
from hoidata.features import ANCHORS
from hoidata.meshgeom.voxels import VOXELISATIONS
from hoidata.outputs import ZARR_PARTIAL
from hoidata.perturb import Sigmas
from hoidata.progress import logger, progress_bar, progress_enabled

from .baseline import run_baseline
from .evaluate import evaluate_store, format_table
from .features import compute_features
from .perturb import perturb_store
from .refine import refine_store

TASKS = [
    ("GRAB-T (0.01)", "translation", Sigmas(trans=0.01), "t-0.01"),
    ("GRAB-T (0.02)", "translation", Sigmas(trans=0.02), "t-0.02"),
    ("GRAB-R (0.3)", "pose", Sigmas(pose=0.3), "r-0.3"),
    ("GRAB-R (0.5)", "pose", Sigmas(pose=0.5), "r-0.5"),
    ("GRAB-B (0.01 & 0.3)", "balanced", Sigmas(trans=0.01, rot=0.05, pose=0.3), "b-0.01-0.3"),
]
#: (view suffix, method, options, row label, what it does as the progress sentence says it). The
#: object-frame row shows how much of a refiner's gain plain smoothing gets once it works relative
#: to the object (docs/hstnet.md).
BASELINES = (("gaussian", "gaussian", {"sigma": 2.0}, "Gaussian smoothing (sigma 2 frames)",
              "smoothing with a Gaussian (sigma 2 frames)"),
             ("savgol", "savgol", {"window": 9, "polyorder": 2}, "Savitzky-Golay (9, 2)",
              "smoothing with a Savitzky-Golay filter (window 9 frames, polynomial order 2)"),
             ("gaussian-object", "gaussian", {"sigma": 6.0, "frame": "object"},
              "Gaussian smoothing in the object's frame (sigma 6)",
              "smoothing with a Gaussian in the object's frame (sigma 6 frames)"))
#: Room a scratch store needs beyond its estimate (metadata, a consolidated zarr.json).
SCRATCH_SLACK_BYTES = 16 << 20
#: Views are noisier than the clean hand and compress worse: their room is estimated as
#: this many times the split's clean hand (and features) arrays.
VIEW_SIZE_FACTOR = 1.5


def _noise_words(sigmas: Sigmas) -> str:
    """``sigmas`` in words with units, e.g. ``"translation sigma 0.01 m"``."""
    words = []
    if sigmas.trans:
        words.append(f"translation sigma {sigmas.trans:g} m")
    if sigmas.rot:
        words.append(f"global orientation sigma {sigmas.rot:g} rad")
    if sigmas.pose:
        words.append(f"hand pose sigma {sigmas.pose:g} per coefficient")
    return ", ".join(words) or "no noise"


def _matching_perturbed(group, split: str, view: str, mode: str, sigmas: Sigmas, seed: int) -> bool:
    """The split holds ``view`` complete, made with ``mode``, ``sigmas`` and ``seed``."""
    if view not in group[split]:
        return False
    a = group[split][view].attrs
    return bool(a.get("complete")) and a.get("mode") == mode and a.get("sigmas") == asdict(sigmas) \
        and a.get("seed") == seed


def _label(ckpt_path: str) -> tuple[str, str]:
    """The row label of a checkpoint (its preset and the options that differ from the paper's)
    and the anchor of the features it reads (Tab. 3); the checkpoint is loaded and its model
    rebuilt, so a bad file fails before any view is made."""
    from hstnet.checkpoint import load_checkpoint, model_from_checkpoint

    ckpt = load_checkpoint(ckpt_path)
    model_from_checkpoint(ckpt, os.fspath(ckpt_path))
    cfg = ckpt.get("model_config", {})
    trained = ckpt.get("train_config") or {}
    anchor = trained.get("anchor", "closest-vertex")
    bits = [cfg.get("preset", "?")]
    if anchor != "closest-vertex":
        bits.append(f"anchor={anchor}")
    for key, default in (("spatial", "hierarchical"), ("temporal", "long-short"), ("window", 30), ("gate", "window")):
        if cfg.get(key, default) != default:
            bits.append(f"{key}={cfg[key]}")
    if cfg.get("feature_dim", 3) != 3:
        bits.append(f"features={cfg['feature_dim']}")
    if trained.get("ema"):  # the weights are a moving average (hoi train --ema)
        bits.append(f"ema={trained['ema']:g}")
    return f"HST-Net [{', '.join(bits)}]", anchor


# --------------------------------------------------------------------------- scratch store


def _fs(path: str):
    """``(filesystem, root path on it)`` of a local path or an fsspec URL."""
    import fsspec

    fs, root = fsspec.core.url_to_fs(path)
    return fs, root.rstrip("/")


def _files(fs, root: str, rel: str, skip: tuple[str, ...] = ()) -> dict[str, int]:
    """``{path relative to root: bytes}`` of every file under ``root/rel`` except those under
    ``root/rel/<s>`` for ``s`` in ``skip`` and zarr's temp files of writes in progress."""
    base = f"{root}/{rel}"
    if not fs.isdir(base):
        return {}
    out = {}
    for path, info in fs.find(base, detail=True).items():
        sub = path[len(base) + 1:]
        if sub.split("/", 1)[0] in skip or ZARR_PARTIAL.search(sub):  # a write in progress: not copied
            continue
        out[f"{rel}/{sub}"] = int(info.get("size") or 0)
    return out


def _copy(fs, root: str, files: list[str], dest: str) -> None:
    """Copy ``files`` (relative to ``root`` on ``fs``) to the same relative paths under ``dest``."""
    for rel in files:
        os.makedirs(os.path.dirname(os.path.join(dest, rel)), exist_ok=True)
    fs.get([f"{root}/{r}" for r in files], [os.path.join(dest, r) for r in files])


def _scratch_size(files: dict[str, int], split: str, views_per_task: int) -> int:
    """Bytes a scratch store needs: the copy (``files``: path -> bytes) plus one task's views
    (each estimated from the split's clean ``hand/`` and ``features/`` arrays among ``files``,
    times :data:`VIEW_SIZE_FACTOR`)."""
    per_view = sum(b for f, b in files.items() if f.startswith((f"{split}/hand/", f"{split}/features/")))
    return int(sum(files.values()) + views_per_task * per_view * VIEW_SIZE_FACTOR) + SCRATCH_SLACK_BYTES


def _host() -> str:
    """This host's name as it appears in scratch folder names (letters, digits, dots)."""
    return re.sub(r"[^A-Za-z0-9.]", "_", socket.gethostname()) or "host"


def _scratch_prefix() -> str:
    """``hoi-report-<host>-<pid>-``: the prefix of this process's scratch folders (the host, for a
    temp folder that several machines share)."""
    return f"hoi-report-{_host()}-{os.getpid()}-"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def remove_stale_scratch(where: str) -> list[str]:
    """Remove, from the folder ``where``, the scratch folders of ``hoi report`` runs on this host
    whose process is gone (killed with SIGKILL, or by a power cut, before it could clean up).
    Only real folders (no symlinks) owned by this user and named with :func:`_scratch_prefix`'s
    pattern are touched. Returns the removed paths."""
    pattern = re.compile(rf"^hoi-report-{re.escape(_host())}-(\d+)-[A-Za-z0-9_]+$")
    removed = []
    try:
        entries = os.listdir(where)
    except OSError:
        return removed
    for e in entries:
        m = pattern.match(e)
        full = os.path.join(where, e)
        if not m or int(m.group(1)) == os.getpid() or _alive(int(m.group(1))):
            continue
        try:
            info = os.lstat(full)
        except OSError:
            continue
        if stat.S_ISDIR(info.st_mode) and info.st_uid == os.getuid():
            shutil.rmtree(full, ignore_errors=True)
            removed.append(full)
    return removed


def _scratch_dir(path: str, need: int) -> str:
    """A new temp folder with ``need`` bytes free: in the system temp folder (``TMPDIR``), else
    beside a local store; a one-line :class:`HoiError` when neither has the room. Scratch
    folders of killed runs found there are removed first (:func:`remove_stale_scratch`)."""
    tried = []
    places = [tempfile.gettempdir()]
    if "://" not in path or path.startswith("file://"):
        places.append(os.path.dirname(os.path.abspath(path.removeprefix("file://"))) or ".")
    for where in places:
        stale = remove_stale_scratch(where)
        if stale:
            logger.info(f"Removed {len(stale)} scratch folder(s) of killed hoi report runs in {where}.")
        try:
            free = shutil.disk_usage(where).free
        except OSError:
            continue
        if free >= need:
            if tried:
                logger.info(f"The system temp folder {tried[0][0]} has {tried[0][1] / 1e6:,.0f} MB free, less than the "
                            f"{need / 1e6:,.0f} MB the scratch store needs; it goes beside the store, in {where}.")
            return tempfile.mkdtemp(prefix=_scratch_prefix(), dir=where)
        tried.append((where, free))
    room = "; ".join(f"{w} has {f / 1e6:,.0f} MB free" for w, f in tried)
    raise HoiError(f"{path}: hoi report needs about {need / 1e6:,.0f} MB for a scratch store (the split's clean "
                   f"arrays and one task's views) and {room}; set TMPDIR to a folder with room, or pass "
                   "--keep-views to write the views into the store itself")


def make_scratch_store(path: str, split: str, views_per_task: int = 1) -> tuple[str, str]:
    """A local scratch copy of the store at ``path`` (a local path or an fsspec URL) for one split.

    It holds the root ``zarr.json`` (the ``hoi`` attrs), ``objects/`` and ``<split>/`` without
    its ``perturbed/`` and ``predictions/`` views, copied file by file, with its metadata
    consolidated anew so that it names only what it holds. Returns ``(temp folder, store
    path)``; the caller removes the temp folder (``shutil.rmtree``). ``views_per_task``
    sizes the room it asks for (:func:`_scratch_size`).
    """
    fs, root = _fs(path)
    files = {"zarr.json": int(fs.size(f"{root}/zarr.json"))}
    files.update(_files(fs, root, "objects"))
    files.update(_files(fs, root, split, skip=st.VIEW_KINDS))
    need = _scratch_size(files, split, views_per_task)
    tmp = _scratch_dir(path, need)
    try:
        logger.info(f"Copying the {split} split's clean arrays ({sum(files.values()) / 1e6:,.1f} MB) into a scratch "
                    f"store in {tmp}; the report's views go there, not into {path}, and are removed at the end.")
        work = os.path.join(tmp, os.path.basename(root) or "store.zarr")
        _copy(fs, root, sorted(files), work)
        st.consolidate(work)
        st.open_group(work)  # the copy is a complete store of its own
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return tmp, work


def _copy_view(path: str, work: str, split: str, view: str) -> None:
    """Copy ``<split>/<view>`` (and its kind's group metadata) of the store at ``path`` into the
    local store ``work``, and consolidate ``work``."""
    fs, root = _fs(path)
    kind = view.split("/", 1)[0]
    files = [f"{split}/{kind}/zarr.json", *_files(fs, root, f"{split}/{view}")]
    _copy(fs, root, files, work)
    st.consolidate(work)


# --------------------------------------------------------------------------- the report


def _in_user_terms(err: HoiError, work: str, path: str) -> HoiError:
    """``err`` with the scratch store's path said as the user's store's scratch copy (a damaged
    chunk copied from the store, a checkpoint that does not fit the report's views)."""
    text = " ".join(str(err).replace(work, f"{path} (the report's scratch copy)").split())
    if isinstance(err, InputError):
        return InputError(None, None, text)
    try:
        return type(err)(text)
    except TypeError:
        return HoiError(text)


def _steps(tasks: list, table: int, checkpoints: list) -> int:
    """Steps of the progress bar: per task the perturbed view, each baseline (Table 1), each
    checkpoint and the evaluation."""
    return len(tasks) * (2 + (len(BASELINES) if table == 1 else 0) + len(checkpoints))


def report(path: str | os.PathLike, *, table: int = 1, checkpoints: list[str] | None = None, split: str = "test",
           seed: int = 0, frames_sample: int | None = None, post_opt_iterations: int = 200,
           smoke: bool = False, keep_views: bool = False, tips: str = "none", iv: str = "surface") -> dict:
    """Build one of the paper's tables on ``split`` of the store at ``path``.

    ``tips``: the joints of MPJPE and Accel as in :func:`pipelines.evaluate.evaluate_store`; the
    default ``none`` (the 16 MANO joints) is the paper's: it builds its hands with smplx's MANO,
    whose output has no fingertips (docs/formats.md, "Joints"). ``iv``: the object voxels the
    intersection volume counts, as in :func:`pipelines.evaluate.evaluate_store`; the default
    ``surface`` is the IV the paper's numbers follow (docs/formats.md, "Intersection volume").

    Returns ``{"table", "store", "split", "views_kept", "tasks": [{title, labels, result}], "text"}``;
    ``result`` is :func:`pipelines.evaluate.evaluate_store`'s (metrics in mm, cm^3 and %) and
    ``labels`` maps each view to its row. ``keep_views`` writes the views into the store (else
    they live in a scratch store that is removed, and the store is only read). One sentence per
    stage goes to :data:`hoidata.progress.logger` (INFO); a bar over all stages follows
    :func:`hoidata.progress.set_progress` (the stages draw none of their own).
    """
    p = os.fspath(path)
    checkpoints = [os.fspath(c) for c in (checkpoints or [])]
    tasks = TASKS if table == 1 else [TASKS[-1]]
    if iv not in VOXELISATIONS:  # before any work
        raise InputError(f"--iv: {iv!r} is not one of {', '.join(VOXELISATIONS)}")
    g = open_store(p).split(split, needs="hoi report evaluates against the clean hand").store.group
    labels_of, anchor_of = {}, {}
    for ck in checkpoints:  # every checkpoint checked before any work
        labels_of[ck], anchor_of[ck] = _label(ck)
    from hstnet.postopt import PostOptConfig

    per_task = 1 + (len(BASELINES) if table == 1 else 0) + 2 * len(checkpoints)
    tmp = None
    work = p
    out = {"table": table, "store": p, "split": split, "views_kept": bool(keep_views), "tasks": []}
    texts = []
    if smoke:
        texts.append("This is a smoke run (a tiny model, short training, small synthetic data): its numbers check "
                     "that the pipeline runs and are not a result.")
    kept: list[str] = []
    try:
        if not keep_views:
            tmp, work = make_scratch_store(p, split, per_task)
        with progress_bar(f"hoi report, table {table}", _steps(tasks, table, checkpoints), unit="steps") as advance, \
                progress_enabled(False):
            for title, mode, sig, name in tasks:
                view = f"perturbed/{name}"
                noise = f"{_noise_words(sig)}, seed {seed}"
                reuse = _matching_perturbed(g, split, view, mode, sig, seed)
                if reuse and keep_views:
                    logger.info(f"{title}: reusing the store's {view} (the {split} split with {noise}).")
                elif reuse:
                    logger.info(f"{title}: copying the store's {view} (the {split} split with {noise}) into the "
                                "scratch store.")
                    _copy_view(p, work, split, view)
                else:
                    logger.info(f"{title}: perturbing the {split} split ({noise}).")
                    perturb_store(work, mode=mode, sigmas=sig, name=name, seed=seed, splits=[split], workers=0,
                                  overwrite=True)
                advance()
                views, labels = [view], {view: "Perturbation"}
                if table == 1:
                    for suffix, method, kw, label, words in BASELINES:
                        bname = f"{name}-{suffix}"
                        logger.info(f"{title}: {words}.")
                        run_baseline(work, view=view, method=method, name=bname, splits=[split], overwrite=True, **kw)
                        views.append(f"predictions/{bname}")
                        labels[f"predictions/{bname}"] = label
                        advance()
                for k, ck in enumerate(checkpoints):
                    rname = f"{name}-ckpt{k}"
                    anchor = anchor_of[ck]
                    if ANCHORS[anchor] not in open_store(work)[split].view(view):
                        # a Tab. 3 checkpoint reads another anchor's offsets: perturb wrote the closest-vertex ones
                        logger.info(f"{title}: computing the {anchor} features {ck} reads.")
                        compute_features(work, view=view, anchor=anchor, splits=[split])
                    logger.info(f"{title}: refining with {ck} (post-optimisation {post_opt_iterations} iterations per "
                                "clip).")
                    refine_store(work, checkpoint=ck, view=view, split=split, name=rname, overwrite=True,
                                 postopt=PostOptConfig(iterations=post_opt_iterations))
                    lab = labels_of[ck]
                    views.append(f"predictions/{rname}")
                    labels[f"predictions/{rname}"] = lab
                    if table == 4:
                        views.append(f"predictions/{rname}-coarse")
                        labels[f"predictions/{rname}-coarse"] = f"{lab} w/o post-optimization"
                    advance()
                frames = st.split_frames(st.open_group(work)[split])
                sample = (f" (IV, C-IoU and PD on a seeded sample of {frames_sample} frames)"
                          if frames_sample is not None and frames_sample < frames else "")
                logger.info(f"{title}: evaluating {len(views)} view{'s' if len(views) != 1 else ''} on {frames} "
                            f"frames{sample}.")
                res = evaluate_store(work, split=split, views=views, frames_sample=frames_sample, seed=seed,
                                     workers=0, tips=tips, iv=iv)
                res["store"] = p
                advance()
                out["tasks"].append({"title": title, "labels": labels, "result": res})
                texts.append(format_table(res, labels, title=f"Table {table}, {title}: the {split} split with "
                                                             f"{noise}."))
                written = views + [f"predictions/{name}-ckpt{k}-coarse" for k in range(len(checkpoints))
                                   if table != 4]
                if keep_views:
                    kept += written
                else:  # one task's views at a time in the scratch store
                    wg = st.open_group(work, mode="r+")
                    for v in written:
                        st.remove_view(wg[split], v)
                    st.consolidate(work)
    except HoiError as err:
        if tmp is None or work not in str(err):
            raise
        raise _in_user_terms(err, work, p) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    if keep_views:
        n_pert = sum(v.startswith("perturbed/") for v in kept)
        texts.append(f"The report's {len(kept)} views ({n_pert} perturbed, {len(kept) - n_pert} predictions) are kept "
                     f"in the {split} split of {p}; hoi inspect lists them.")
    else:
        texts.append(f"The report's views were made in a scratch store and removed; {p} is unchanged "
                     "(--keep-views keeps them in the store).")
    out["text"] = "\n\n".join(texts)
    return out
