"""One sequence's hand -> the clean view's frames (pure; the pipeline runs it per task).

The TOCH / HST-Net protocol (docs/formats.md), in order, for one sequence and one hand:

1. keep every ``step``-th source frame;
2. drop frames where the *other* hand touches the object (GRAB contact labels);
3. MANO forward with the subject's template (24 PCA comps, flat mean, betas 0);
4. pose the object (row vectors); mirror left hands (x -> -x) and refer to the
   mirrored object entry with ``M R M`` and ``t M``;
5. drop frames whose wrist centre is farther than ``max_distance`` from the nearest
   posed object point;
6. cut clips (runs of consecutive kept source frames at least ``window`` long) and
   keep only frames inside clips;
7. closest-point features with one KD-tree per object.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .features import closest_point_features, nearest_point_distance
from .clips import clip_runs
from .geometry import MIRROR, mirror_points, mirror_rotation
from .mano import ManoLayer, wrist_centre


@dataclass(frozen=True)
class ProtocolParams:
    """Frame selection parameters (the protocol's defaults)."""

    step: int = 4
    max_distance: float = 0.15
    window: int = 30
    stride: int = 15


@dataclass
class HandFrames:
    """The kept frames of one sequence and hand, ready to append to a split.

    ``arrays`` maps store array names (``hand/verts``, ``features/closest_offset``...) to
    ``(n, ...)`` arrays; ``clips`` holds ``(start, length)`` local to these n frames.
    """

    hand: str
    meta: dict
    arrays: dict[str, np.ndarray]
    clips: list[tuple[int, int]]
    counts: dict[str, int] = field(default_factory=dict)
    v_template: np.ndarray | None = None  # (778, 3) float32, the subject's template (unmirrored)

    @property
    def n(self) -> int:
        return int(self.arrays["frame/source_frame"].shape[0]) if self.arrays else 0


def pose_object_frames(rotation: np.ndarray, translation: np.ndarray,
                       is_left: bool) -> tuple[np.ndarray, np.ndarray]:
    """Object pose per frame in the store convention (row vectors, ``world = local @ R + t``):
    ``rotation (N,3,3)``, ``translation (N,3)`` -> the same as float64, mirrored (``M R M``,
    ``t M``) for a left hand."""
    R = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    if is_left:
        return mirror_rotation(R), t @ MIRROR
    return R, t


def _keep_in_clips(source_frames: np.ndarray, near: np.ndarray, params: ProtocolParams,
                   counts: dict) -> tuple[np.ndarray, np.ndarray]:
    """Steps 5-6 after the distance test ``near (N,)``: indices of the frames that lie in
    clips (runs of consecutive kept source frames at least ``params.window`` long) and the
    clips' lengths; ``counts`` gets the dropped and kept numbers."""
    counts["dropped_distance"] = int(len(near) - near.sum())
    sel = np.flatnonzero(near)
    starts, lengths = clip_runs(source_frames[sel], params.step, params.window)
    in_clip = np.concatenate([np.arange(s, s + l) for s, l in zip(starts, lengths)]) if len(starts) else np.zeros(0, int)
    counts["dropped_short_runs"] = int(len(sel) - len(in_clip))
    keep = sel[in_clip]
    counts["kept"] = int(len(keep))
    return keep, lengths


def hand_frames(*, hand: str, source_frames: np.ndarray, global_orient: np.ndarray, hand_pose: np.ndarray,
                transl: np.ndarray, object_rotation: np.ndarray, object_translation: np.ndarray,
                layer: ManoLayer, v_template: np.ndarray | None, betas: np.ndarray | None,
                object_entry: int, tree, params: ProtocolParams, meta: dict) -> HandFrames:
    """Steps 3-7 for frames that passed downsampling and the contact filter.

    Parameters are indexed by the candidate frames already (``(N, ...)``);
    ``source_frames (N,)`` gives their source frame numbers; ``object_rotation (N,3,3)`` and
    ``object_translation (N,3)`` (metres) pose the object in the store's row convention
    (``world = local @ R + t``), not mirrored; ``tree`` is the KD-tree of the object entry's
    local points (the mirrored entry for a left hand).
    """
    is_left = hand == "left"
    counts = {"candidates": int(len(source_frames))}
    n = len(source_frames)
    if n:
        verts, joints = layer(global_orient, hand_pose, transl, betas=betas, v_template=v_template)
        R, t = pose_object_frames(object_rotation, object_translation, is_left)
        if is_left:
            verts, joints = mirror_points(verts), mirror_points(joints)
        near = nearest_point_distance(wrist_centre(verts)[:, None, :], R, t, tree)[:, 0] <= params.max_distance
    else:
        near = np.zeros(0, bool)
    keep, lengths = _keep_in_clips(np.asarray(source_frames), near, params, counts)
    arrays: dict[str, np.ndarray] = {}
    if len(keep):
        offset, index = closest_point_features(verts[keep], R[keep], t[keep], tree)
        arrays = {
            "frame/source_frame": np.asarray(source_frames)[keep].astype(np.int32),
            "frame/is_left": np.full(len(keep), is_left),
            "frame/object": np.full(len(keep), object_entry, np.int32),
            "object/rotation": R[keep].astype(np.float32),
            "object/translation": t[keep].astype(np.float32),
            "hand/verts": verts[keep],
            "hand/joints": joints[keep],
            "hand/params/global_orient": np.asarray(global_orient, np.float64)[keep],
            "hand/params/hand_pose": np.asarray(hand_pose, np.float64)[keep],
            "hand/params/transl": np.asarray(transl, np.float64)[keep],
            "features/closest_offset": offset,
            "features/closest_index": index,
        }
    clips = [(int(s), int(l)) for s, l in zip(np.cumsum(np.r_[0, lengths[:-1]]), lengths)]
    tmpl = None if v_template is None else np.asarray(v_template, np.float32)
    return HandFrames(hand=hand, meta=meta, arrays=arrays, clips=clips, counts=counts, v_template=tmpl)


def root_joint_frames(*, source_frames: np.ndarray, root_joint: np.ndarray, bounding_box: np.ndarray,
                      object_rotation: np.ndarray, object_translation: np.ndarray, object_entry: int, tree,
                      params: ProtocolParams, meta: dict) -> HandFrames:
    """Frames of a right hand without ground truth (HO3D's evaluation set): steps 5-6 on the root joint.

    No MANO hand exists for these frames, so the distance filter measures the source's root
    (wrist) joint ``root_joint (N, 3)`` to the nearest posed object point instead of the
    wrist centre (the mean of the 16 wrist-ring vertices; 8 mm from the root joint on hoi's
    synthetic hand), with the same ``max_distance``. Then clips of consecutive frames at least ``window``
    long, as for the clean view. ``object_rotation (N,3,3)``, ``object_translation (N,3)``
    are in the store's row convention already; ``bounding_box (N, 4)`` is kept as given.
    """
    n = len(source_frames)
    counts = {"candidates": int(n)}
    R = np.asarray(object_rotation, np.float64).reshape(n, 3, 3)
    t = np.asarray(object_translation, np.float64).reshape(n, 3)
    root = np.asarray(root_joint, np.float64).reshape(n, 3)
    if n:
        near = nearest_point_distance(root[:, None, :], R, t, tree)[:, 0] <= params.max_distance
    else:
        near = np.zeros(0, bool)
    keep, lengths = _keep_in_clips(np.asarray(source_frames), near, params, counts)
    arrays: dict[str, np.ndarray] = {}
    if len(keep):
        arrays = {
            "frame/source_frame": np.asarray(source_frames)[keep].astype(np.int32),
            "frame/is_left": np.zeros(len(keep), bool),
            "frame/object": np.full(len(keep), object_entry, np.int32),
            "object/rotation": R[keep].astype(np.float32),
            "object/translation": t[keep].astype(np.float32),
            "hand/root_joint": root[keep].astype(np.float32),
            "hand/bounding_box": np.asarray(bounding_box, np.float64).reshape(n, 4)[keep].astype(np.float32),
        }
    clips = [(int(s), int(l)) for s, l in zip(np.cumsum(np.r_[0, lengths[:-1]]), lengths)]
    return HandFrames(hand="right", meta=meta, arrays=arrays, clips=clips, counts=counts)
