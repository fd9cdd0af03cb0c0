"""HO3D (v2/v3) as a :class:`hoidata.source_plan.SourcePlan`: one task per sequence.

:func:`ho3d_plan` lists the sequences of ``train.txt`` (and, with
``include_evaluation``, of ``evaluation.txt``) with their split;
:func:`process_ho3d_sequence` (run on a worker) turns one sequence's listed, annotated
frames into clean-view frames (MANO with the full 45-D pose and the frame's betas, right
hand only; objects posed from HO3D's column convention into the store's row convention).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from . import store as st
from .clean_view import HandFrames, hand_frames, root_joint_frames
from .errors import InputError
from .ho3d import find_ho3d_root, ho3d_to_store_pose, load_ycb_model, read_frame_list, read_ho3d_sequence, read_meta
from .mano import ManoLayer, load_mano
from .progress import logger
from .source_plan import SourcePlan, check_split_coverage, object_index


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
    if task.get("source_split", "train") == "evaluation":
        return process_ho3d_evaluation(task)
    params = task["params"]
    seq = read_ho3d_sequence(task["root"], task["seq"], task["frames"], split="train")
    keep = np.flatnonzero(seq.frame_ids % params.step == 0)
    fid = seq.frame_ids[keep]
    R_row, t = ho3d_to_store_pose(seq.obj_rot[keep], seq.obj_trans[keep])
    betas = seq.betas[keep[0]] if len(keep) else np.zeros(10)
    meta = {"name": f"train/{seq.seq}", "subject": seq.seq.rstrip("0123456789"), "object_name": seq.obj_name,
            "intent": "grasp", "hand": "right", "source_fps": float(task.get("fps", 30.0)), "vtemp": None,
            "betas": [float(b) for b in betas]}
    frames = hand_frames(hand="right", source_frames=fid, global_orient=seq.global_orient[keep],
                         hand_pose=seq.hand_pose[keep], transl=seq.transl[keep], object_rotation=R_row,
                         object_translation=t, layer=_full_pose_layer(task["mano"]), v_template=None, betas=betas,
                         object_entry=task["entries"]["right"], tree=object_index(task, "right"),
                         params=params.protocol(), meta=meta)
    frames.counts["source_frames"] = int(len(task["frames"]))
    frames.counts["unannotated"] = int(seq.n_unannotated)
    return [frames]


def process_ho3d_evaluation(task: dict) -> list[HandFrames]:
    """Worker task: one HO3D evaluation sequence (listed, annotated frames) -> frames without a hand.

    Object poses (row convention), the root joint and the bounding box; the distance filter
    on the root joint (:func:`hoidata.clean_view.root_joint_frames`); clips as for the GT splits.
    """
    params = task["params"]
    seq = read_ho3d_sequence(task["root"], task["seq"], task["frames"], split="evaluation")
    keep = np.flatnonzero(seq.frame_ids % params.step == 0)
    R_row, t = ho3d_to_store_pose(seq.obj_rot[keep], seq.obj_trans[keep])
    meta = {"name": f"evaluation/{seq.seq}", "subject": seq.seq.rstrip("0123456789"), "object_name": seq.obj_name,
            "intent": "grasp", "hand": "right", "source_fps": float(task.get("fps", 30.0)), "vtemp": None,
            "betas": None}
    frames = root_joint_frames(source_frames=seq.frame_ids[keep], root_joint=seq.hand_root[keep],
                               bounding_box=seq.hand_bbox[keep], object_rotation=R_row, object_translation=t,
                               object_entry=task["entries"]["right"], tree=object_index(task, "right"),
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


def ho3d_plan(root: str | os.PathLike, mano: str | os.PathLike, models: str | os.PathLike, params,
              fps: float = 30.0) -> SourcePlan:
    """The plan of an HO3D root: the sequences listed in ``train.txt`` (annotated frames) in a
    split by name (:func:`ho3d_split_of`), their YCB models from ``models``, the right MANO model.

    ``params`` is a ``pipelines.prepare.PrepareParams``; ``fps`` (Hz) is the source's frame
    rate. With ``params.include_evaluation`` the plan also holds the split ``evaluation``: the
    frames listed in ``evaluation.txt``, object poses and the hand's root joint, no hand ground
    truth (docs/store.md), after every ground-truth item. Left hands, a split file naming
    ``evaluation``, a bad ``fps``: one-line :class:`InputError`.
    """
    from .checks import FPS_MAX, check_number

    fps = check_number(fps, "--fps", lo=0, lo_open=True, hi=FPS_MAX)
    if params.hands != "right":
        raise InputError(root, "--hands", "HO3D has right hands only")
    if "evaluation" in params.splits:
        raise InputError("--split-file", "evaluation", "the name is reserved for HO3D's evaluation set, which has no "
                         "hand ground truth (prepare it with --include-evaluation); name the GT splits otherwise")
    hroot = find_ho3d_root(root)
    logger.info(f"HO3D root: {hroot}")
    lists = read_frame_list(hroot, "train")
    check_split_coverage(params.splits, lists, "sequence")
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
            logger.warning(f"warning: {hroot / 'evaluation.txt'} lists no frames; the evaluation split will be empty")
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
    return SourcePlan(
        dataset="ho3d", root=hroot, source_layout="ho3d",
        source=str(Path(root).resolve()), items=items, excluded=excluded, mesh=mesh, task_fn=process_ho3d_sequence,
        template=lambda meta: tmpl, pose_dim=45,
        param_attrs=param_attrs,
        attrs={"coordinate_frame": "HO3D OpenGL camera frame (x right, y up, z towards the viewer; "
                                   "objects at z < 0), metres; not reflected",
               "models": os.fspath(models), "source_fps": fps},
        models={"right": model}, extra_splits=extra_splits)
