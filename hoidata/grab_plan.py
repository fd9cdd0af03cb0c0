"""GRAB as a :class:`hoidata.source_plan.SourcePlan`: one task per sequence file.

:func:`grab_plan` lists a GRAB root's sequence files with their split (by object,
:func:`split_of`), and :func:`process_grab_file` (run on a worker) turns one file into the
clean-view frames of each requested hand (:func:`hoidata.clean_view.hand_frames`).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from .clean_view import HandFrames, hand_frames
from .errors import InputError
from .geometry import rodrigues
from .grab import GrabRoot, find_grab_root, load_hand_template, load_mesh, read_grab_sequence
from .mano import ManoLayer, load_mano
from .progress import logger
from .source_plan import SourcePlan, check_split_coverage, object_index
from .spans import Timed, span
from .splits import grab_split_of


def split_of(object_name: str, splits: dict[str, list[str]]) -> str | None:
    """The split an object belongs to: by ``splits`` (a ``--split-file``; None when it leaves the
    object out), else by the default split (:data:`hoidata.splits.GRAB_SPLITS`)."""
    if not splits:
        return grab_split_of(object_name)
    for split, names in splits.items():
        if object_name in names:
            return split
    return None


@functools.lru_cache(maxsize=4)
def _layer(mano_path: str, side: str) -> ManoLayer:
    import torch

    torch.set_num_threads(1)  # one thread per dask worker process: no oversubscription
    # blocks of 256 frames: ~10 % faster than 128 in one thread (the vertices are the same bytes)
    return ManoLayer(load_mano(mano_path, side), use_pca=True, num_pca_comps=24, flat_hand_mean=True, block=256)


def _template(path: str, field_name: str) -> np.ndarray:
    """The subject hand template at ``path``, read once per worker while the file is unchanged
    (GRAB's 10 subjects each have one per hand, shared by all their sequences)."""
    try:
        st = os.stat(path)
    except OSError:  # load_hand_template words the error
        return load_hand_template(path, path, field_name)
    return _read_template(path, field_name, st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=64)
def _read_template(path: str, field_name: str, mtime_ns: int, size: int) -> np.ndarray:
    return load_hand_template(path, path, field_name)


def process_grab_file(task: dict) -> list[HandFrames]:
    """Worker task: one GRAB sequence file -> the clean-view frames of each requested hand."""
    params = task["params"]
    root = GrabRoot(Path(task["root"]), Path(task["root"]), "root")
    with span("read"):
        seq = read_grab_sequence(task["file"], root, hands=params.hand_list(), step=params.step)
    out = []
    idx = np.arange(0, seq.n_frames, params.step)
    for hand in params.hand_list():
        h = seq.hands[hand]
        keep = ~seq.other_touch(hand)
        sf = idx[keep]
        key = "rhand" if hand == "right" else "lhand"
        with span("read"):
            tmpl = _template(str(h.vtemp), f"{key}.vtemp")
        meta = {"name": seq.name, "subject": seq.subject, "object_name": seq.object_name,
                "intent": seq.intent, "hand": hand, "source_fps": seq.framerate, "vtemp": str(h.vtemp)}
        with span("hand frames"):
            frames = hand_frames(
                hand=hand, source_frames=sf, global_orient=h.global_orient[sf], hand_pose=h.hand_pose[sf],
                transl=h.transl[sf], object_rotation=rodrigues(seq.object_rotvec[sf]),
                object_translation=seq.object_transl[sf], layer=Timed(_layer(task["mano"], hand), "MANO"),
                v_template=tmpl, betas=None,
                object_entry=task["entries"][hand], tree=object_index(task, hand), params=params.protocol(), meta=meta)
        frames.counts["source_frames"] = int(seq.n_frames)
        frames.counts["dropped_other_hand"] = int((~keep).sum())
        out.append(frames)
    return out


def grab_plan(root: str | os.PathLike, mano: str | os.PathLike, params) -> SourcePlan:
    """The plan of a GRAB root: its sequence files (``params.subjects`` only, when given) in a
    split by object, the contact meshes, the MANO models of ``params.hand_list()``.

    ``params`` is a ``pipelines.prepare.PrepareParams``. A root without sequence files, a split
    file that keeps none, an object without a contact mesh: one-line :class:`InputError`.
    """
    groot = find_grab_root(root)
    logger.info(f"GRAB root: {groot.root} (given as {groot.found_as})")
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
    check_split_coverage(params.splits, {f.name.split("_", 1)[0] for f in files}, "object")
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

    return SourcePlan(
        dataset="grab", root=groot.root, source_layout="grab",
        source=str(Path(root).resolve()), items=items, excluded=excluded, mesh=mesh, task_fn=process_grab_file,
        template=lambda meta: _template(meta["vtemp"], "vtemp"), pose_dim=24,
        param_attrs={"layer": "smplx MANO", "use_pca": True, "num_pca_comps": 24, "flat_hand_mean": True,
                     "betas": "zeros: the subject's template (sequences/v_template) carries the shape",
                     "left": "left-hand frames hold MANO_LEFT parameters; their vertices are mirrored"},
        attrs={"coordinate_frame": "GRAB world frame (z up), metres"}, models=models)
