"""Reading HO3D (v2/v3) roots: frame lists, meta pickles, YCB models.

Layout (docs/formats.md)::

    <root>/train/<SEQ>/meta/NNNN.pkl       handPose (48,), handTrans (3,), handBeta (10,),
                                           handJoints3D (21,3), objRot (3,1), objTrans (3,),
                                           objName, objLabel, camMat (3,3), objCorners3D[Rest] (8,3)
    <root>/evaluation/<SEQ>/meta/NNNN.pkl  no hand parameters: handJoints3D (3,) root only,
                                           handBoundingBox (4,), object fields, camMat
    <root>/train.txt, evaluation.txt       ``SEQ/NNNN`` per line
    <root>/models/<objName>/textured_simple.obj

Conventions:

* "world" for HO3D is the **OpenGL camera frame** of the sequence: x right, y up, z towards
  the viewer (the scene is at z < 0), metres. It is a proper rotation frame (no reflection);
  we keep coordinates in it unchanged. ``camMat`` projects after flipping y and z
  (``u = fx x / -z + cx``, ``v = -fy y / -z + cy``).
* the object pose is given for **column vectors**: ``v = R(objRot) @ v_model + objTrans``.
  hoi's store uses row vectors (``world = local @ R_row + t``, like GRAB); convert with
  :func:`ho3d_to_store_pose` (``R_row = R_col^T``).
* hand: right only, ``handPose[:3]`` global orient, ``handPose[3:]`` 45 axis-angle values fed to
  MANO without PCA and with ``flat_hand_mean=True``; ``handTrans``, ``handBeta`` (10).
* unannotated frames hold None in the hand fields: they are skipped and counted.

Meta pickles are untrusted: they are read with a restricted unpickler that resolves only
numpy arrays/scalars and harmless builtins (:data:`HO3D_GLOBALS`).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from .errors import InputError
from .grab import MAX_COORD_M, check_range
from .safe_pickle import BUILTIN_GLOBALS, NUMPY_GLOBALS, load_pickle

__all__ = [
    "HO3D_GLOBALS",
    "SPLITS",
    "Ho3dSequence",
    "find_ho3d_root",
    "read_frame_list",
    "read_meta",
    "read_ho3d_sequence",
    "load_ycb_model",
    "ho3d_to_store_pose",
]

#: Globals a HO3D meta pickle may name: numpy arrays/scalars and builtins, nothing else.
HO3D_GLOBALS: dict[tuple[str, str], Any] = {**NUMPY_GLOBALS, **BUILTIN_GLOBALS}
#: The largest meta pickle hoi reads: HO3D's hold a few arrays of at most 778 x 3 values
#: (tens of kB); 4 MiB leaves 100x headroom and refuses a huge file before it is read.
MAX_META_BYTES = 4 << 20

SPLITS = ("train", "evaluation")
HAND_KEYS = ("handPose", "handTrans", "handBeta")
_LINE = re.compile(r"^([A-Za-z0-9_\-]+)/(\d+)$")


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")


def find_ho3d_root(path: str | os.PathLike) -> Path:
    """The HO3D root at or directly below ``path``: the folder holding ``train/`` and ``train.txt``.

    Raises :class:`InputError` when neither ``path`` nor one of its subfolders is one.
    """
    p = Path(path)
    if not p.is_dir():
        raise InputError(p, None, "HO3D root does not exist or is not a folder")

    def is_root(d: Path) -> bool:
        return (d / "train").is_dir() and (d / "train.txt").is_file()

    if is_root(p):
        return p
    found = sorted(d for d in p.iterdir() if d.is_dir() and is_root(d))
    if len(found) == 1:
        return found[0]
    if len(found) > 1:
        raise InputError(p, None, f"several HO3D roots inside: {', '.join(d.name for d in found)}; name one")
    raise InputError(p, "train.txt", "not a HO3D root: expected train/ and train.txt here or in a subfolder")


def _meta_path(root: Path, split: str, seq: str, frame: int) -> Path:
    return root / split / seq / "meta" / f"{frame:04d}.pkl"


def read_frame_list(root: str | os.PathLike, split: str = "train") -> dict[str, list[int]]:
    """``{sequence: sorted frame ids}`` from ``<root>/<split>.txt``.

    Blank lines are ignored; a malformed line, or a listed frame whose meta pickle is missing,
    raises :class:`InputError` naming ``<split>.txt`` and ``line <n>``.
    """
    _check_split(split)
    root = Path(root)
    lst = root / f"{split}.txt"
    try:
        text = lst.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise InputError(lst, None, f"cannot read the frame list: {err.strerror or err}") from None
    frames: dict[str, set[int]] = {}
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line:
            continue
        m = _LINE.match(line)
        if not m:
            raise InputError(lst, f"line {n}", f"expected SEQ/NNNN, got {line[:60]!r}")
        seq, frame = m.group(1), int(m.group(2))
        if not _meta_path(root, split, seq, frame).is_file():
            raise InputError(lst, f"line {n}", f"{line}: no {split}/{seq}/meta/{frame:04d}.pkl")
        frames.setdefault(seq, set()).add(frame)
    return {seq: sorted(ids) for seq, ids in sorted(frames.items())}


def read_meta(path: str | os.PathLike) -> dict:
    """One meta pickle, through the restricted unpickler; must be a dict with str keys."""
    meta = load_pickle(path, HO3D_GLOBALS, max_bytes=MAX_META_BYTES)
    if not isinstance(meta, dict) or not all(isinstance(k, str) for k in meta):
        raise InputError(path, "pickle", f"not a HO3D meta: it holds a {type(meta).__name__}, not a dict")
    return meta


def _array(meta: dict, key: str, src: str, shapes: Iterable[tuple[int, ...]], target: tuple[int, ...],
           max_abs: float | None = None) -> np.ndarray:
    """``meta[key]`` as a finite float64 array of shape ``target`` (any of ``shapes`` accepted),
    inside float32's range and, with ``max_abs`` (coordinates: :data:`hoidata.grab.MAX_COORD_M`),
    within it."""
    if key not in meta:
        raise InputError(src, key, "missing")
    value = meta[key]
    if value is None:
        raise InputError(src, key, "is None")
    if not isinstance(value, (np.ndarray, np.generic, list, tuple, float, int)) or isinstance(value, bool):
        raise InputError(src, key, f"expected a numeric array, got {type(value).__name__}")
    try:
        arr = np.asarray(value)
    except Exception:  # pragma: no cover - ragged lists
        raise InputError(src, key, "not an array") from None
    if arr.dtype.kind not in "iuf":
        raise InputError(src, key, f"expected a numeric array, got dtype {arr.dtype}")
    shapes = tuple(tuple(s) for s in shapes)
    if arr.shape not in shapes:
        want = " or ".join(str(s) for s in shapes)
        raise InputError(src, key, f"expected shape {want}, got {arr.shape}")
    arr = arr.astype(np.float64).reshape(target)
    if not np.all(np.isfinite(arr)):
        raise InputError(src, key, "holds NaN or inf")
    mag = float(np.abs(arr).max()) if arr.size else 0.0
    if mag > (max_abs if max_abs is not None else np.inf) or mag > np.finfo(np.float32).max:
        check_range(arr.reshape(1, -1), src, key, max_abs, frames=False)  # one meta = one frame
    return arr


def _obj_name(meta: dict, src: str) -> str:
    if "objName" not in meta:
        raise InputError(src, "objName", "missing")
    name = meta["objName"]
    if isinstance(name, bytes):
        name = name.decode("latin1")
    if not isinstance(name, str) or not name or "/" in name or "\\" in name or name in (".", ".."):
        raise InputError(src, "objName", f"expected a YCB object name, got {name!r}")
    return name


@dataclass
class Ho3dSequence:
    """Stacked annotations of one HO3D sequence (N = annotated frames read).

    ``obj_rot`` is the column-convention rotation (``v = obj_rot @ v_model + obj_trans``); use
    :func:`ho3d_to_store_pose` for the row convention. Coordinates: OpenGL camera frame, metres.
    For ``split="evaluation"`` the hand parameters (``hand_pose``, ``global_orient``, ``transl``,
    ``betas``, ``hand_joints``) are None, ``hand_root`` holds the root joint and ``hand_bbox``
    the hand's image bounding box.
    """

    root: str
    split: str
    seq: str
    frame_ids: np.ndarray                 # (N,) int64
    obj_name: str
    obj_rot: np.ndarray                   # (N, 3, 3) column convention
    obj_trans: np.ndarray                 # (N, 3)
    cam_mat: np.ndarray                   # (3, 3)
    hand_root: np.ndarray                 # (N, 3): handJoints3D[0] (train) or handJoints3D (evaluation)
    hand_pose: np.ndarray | None = None   # (N, 45) axis-angle, flat mean
    global_orient: np.ndarray | None = None  # (N, 3)
    transl: np.ndarray | None = None      # (N, 3)
    betas: np.ndarray | None = None       # (N, 10)
    hand_joints: np.ndarray | None = None  # (N, 21, 3) handJoints3D as stored (HO3D's joint order)
    hand_bbox: np.ndarray | None = None   # (N, 4) evaluation only: handBoundingBox [u_min, v_min, u_max, v_max], px
    n_unannotated: int = 0
    unannotated_ids: list[int] = field(default_factory=list)

    def __len__(self) -> int:
        return int(len(self.frame_ids))


def read_ho3d_sequence(root: str | os.PathLike, seq: str, frame_ids: Iterable[int],
                       split: str = "train") -> Ho3dSequence:
    """Read and validate the metas of ``frame_ids`` of sequence ``seq``.

    Train frames whose ``handPose`` is None, and evaluation frames whose ``handJoints3D`` or
    ``objRot`` is None, are skipped and counted (``n_unannotated``).
    Every field is checked (presence, shape, numeric dtype, finite) with an :class:`InputError`
    naming the file and the field; ``objName`` and ``camMat`` must be constant over the sequence.
    """
    from scipy.spatial.transform import Rotation

    _check_split(split)
    root = Path(root)
    ids_in = sorted({int(i) for i in frame_ids})
    ids: list[int] = []
    skipped: list[int] = []
    rotvecs, trans, roots = [], [], []
    poses, trs, betas, joints, boxes = [], [], [], [], []
    obj_name: str | None = None
    cam: np.ndarray | None = None
    for i in ids_in:
        path = _meta_path(root, split, seq, i)
        src = str(path)
        meta = read_meta(path)
        if split == "train":
            if "handPose" not in meta:
                raise InputError(src, "handPose", "missing (evaluation metas belong in evaluation/)")
            if meta["handPose"] is None:
                skipped.append(i)
                continue
        elif meta.get("handJoints3D", 0) is None or meta.get("objRot", 0) is None:
            skipped.append(i)  # an evaluation frame without annotation
            continue
        name = _obj_name(meta, src)
        if obj_name is None:
            obj_name = name
        elif name != obj_name:
            raise InputError(src, "objName", f"{name!r} differs from {obj_name!r} earlier in sequence {seq}")
        cm = _array(meta, "camMat", src, [(3, 3)], (3, 3))
        if cam is None:
            cam = cm
        elif not np.allclose(cm, cam, rtol=1e-6, atol=1e-6):
            raise InputError(src, "camMat", f"differs from the camera matrix earlier in sequence {seq}")
        rotvecs.append(_array(meta, "objRot", src, [(3, 1), (3,), (1, 3)], (3,)))
        trans.append(_array(meta, "objTrans", src, [(3,), (3, 1), (1, 3)], (3,), MAX_COORD_M))
        if split == "train":
            hp = _array(meta, "handPose", src, [(48,), (1, 48)], (48,))
            poses.append(hp)
            trs.append(_array(meta, "handTrans", src, [(3,), (1, 3)], (3,), MAX_COORD_M))
            betas.append(_array(meta, "handBeta", src, [(10,), (1, 10)], (10,)))
            j = _array(meta, "handJoints3D", src, [(21, 3)], (21, 3), MAX_COORD_M)
            joints.append(j)
            roots.append(j[0])
        else:
            roots.append(_array(meta, "handJoints3D", src, [(3,), (1, 3), (21, 3)], (-1, 3), MAX_COORD_M)[0])
            boxes.append(_array(meta, "handBoundingBox", src, [(4,), (1, 4)], (4,)))
        ids.append(i)
    n = len(ids)
    rv = np.asarray(rotvecs, np.float64).reshape(n, 3)
    out = Ho3dSequence(
        root=str(root), split=split, seq=seq, frame_ids=np.asarray(ids, np.int64), obj_name=obj_name or "",
        obj_rot=Rotation.from_rotvec(rv).as_matrix().reshape(n, 3, 3) if n else np.zeros((0, 3, 3)),
        obj_trans=np.asarray(trans, np.float64).reshape(n, 3),
        cam_mat=cam if cam is not None else np.full((3, 3), np.nan),
        hand_root=np.asarray(roots, np.float64).reshape(n, 3),
        n_unannotated=len(skipped), unannotated_ids=skipped,
    )
    if split == "train":
        hp = np.asarray(poses, np.float64).reshape(n, 48)
        out.global_orient = hp[:, :3].copy()
        out.hand_pose = hp[:, 3:].copy()
        out.transl = np.asarray(trs, np.float64).reshape(n, 3)
        out.betas = np.asarray(betas, np.float64).reshape(n, 10)
        out.hand_joints = np.asarray(joints, np.float64).reshape(n, 21, 3)
    else:
        out.hand_bbox = np.asarray(boxes, np.float64).reshape(n, 4)
    return out


def load_ycb_model(models_dir: str | os.PathLike, obj_name: str) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V,3) float64, faces (F,3) int64)`` of ``<models_dir>/<obj_name>/textured_simple.obj``.

    Loaded with trimesh, ``process=False`` (vertex order as in the file; texture seams may
    duplicate vertices). Raises :class:`InputError` when missing or not a triangle mesh.
    """
    import trimesh

    path = Path(models_dir) / obj_name / "textured_simple.obj"
    if not path.is_file():
        raise InputError(path, "YCB model", f"missing: no model for objName {obj_name!r}")
    try:
        mesh = trimesh.load(path, process=False, force="mesh")
    except Exception as err:
        raise InputError(path, "YCB model", f"not a readable mesh ({type(err).__name__}: {err})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        raise InputError(path, "YCB model", "not a triangle mesh (no vertices or faces)")
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    if not np.all(np.isfinite(v)):
        raise InputError(path, "vertices", "hold NaN or inf")
    if f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
        raise InputError(path, "faces", "not triangles indexing the vertices")
    from .objects import check_mesh

    return check_mesh(v, f, path, "YCB model")  # coordinates a float32 store holds, a surface to sample


def ho3d_to_store_pose(R_col: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """HO3D's column-vector object pose to hoi's row-vector convention.

    HO3D: ``world = R_col @ local + t`` (column vectors). hoi (and GRAB): ``world = local @ R_row + t``
    (row vectors). Hence ``R_row = R_col^T`` (``R_col.transpose(0, 2, 1)``); ``t`` is unchanged.
    "world" stays the OpenGL camera frame (x right, y up, z towards the viewer; no reflection).

    Parameters: ``R_col (N,3,3)``, ``t (N,3)``. Returns ``(R_row (N,3,3), t (N,3))`` float64.
    """
    R_col = np.asarray(R_col, np.float64)
    t = np.asarray(t, np.float64)
    if R_col.ndim != 3 or R_col.shape[1:] != (3, 3) or t.shape != (R_col.shape[0], 3):
        raise ValueError(f"expected R_col (N,3,3) and t (N,3), got {R_col.shape} and {t.shape}")
    return np.ascontiguousarray(R_col.transpose(0, 2, 1)), t.copy()
