"""The Zarr store, schema version 1 (see docs/store.md): its layout, opening, views and attrs.

A store is a Zarr v3 group with consolidated metadata::

    objects/            names, mirrored, points, normals, mesh_* (ragged meshes)
    <split>/            train | val | test; the split group is the clean view
      frame/            sequence, source_frame, is_left, object
      object/           rotation (F,3,3), translation (F,3): world = points @ R + t
      hand/             verts (F,778,3), joints (F,21,3), params/*
      features/         closest_offset (F,778,3), closest_index (F,778)
      sequences/        name, subject, object_name, intent, hand, source_fps, v_template, betas
      clips/            start, length
      windows/          start (attrs length, stride)
      perturbed/<name>/ and predictions/<name>/: views with hand/ and features/
    evaluation/         (HO3D --include-evaluation) a split without hand ground truth: frame/,
                        object/, hand/root_joint, hand/bounding_box, sequences/, clips/, windows/;
                        attrs ground_truth false (see :func:`has_ground_truth`)

Every array carries ``dimension_names`` and ``description`` / ``units`` attributes, so
a stranger can open a store with plain ``zarr`` or ``xarray``. Root attrs ``hoi`` hold
``schema``, ``dataset``, ``created_by``, ``source``, ``mano``, ``prepare``, ``fps`` and
``complete``; a store is reported complete only once every array is written.
"""

from __future__ import annotations

import json
import os
import re
import warnings
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np

from .errors import StoreError

SCHEMA_VERSION = 1
SPLITS = ("train", "val", "test")
#: Frames per chunk along the frame axis of every per-frame array. A window of 30
#: frames then touches at most two chunks, and the loader reads whole chunks and cuts
#: windows inside them (Zarr's per-read overhead dominates small reads).
DEFAULT_FRAME_CHUNK = 256
VIEW_KINDS = ("perturbed", "predictions")
#: A view name (``perturbed/<name>``, ``predictions/<name>``): one path component.
_VIEW_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,99}")


def check_view_name(name: Any, what: str = "--name") -> str:
    """``name`` if it can name a view: ONE path component of letters, digits, ``-``, ``_``
    and ``.``, not starting with ``.`` (so no ``..``, ``/``, empty or hidden names), at
    most 100 characters; otherwise a one-line :class:`StoreError` naming ``what`` (the
    option or the view it came from). Every command's ``--name`` and ``--view`` goes
    through this (``--view`` through :func:`view_path`)."""
    if not isinstance(name, str) or not _VIEW_NAME.fullmatch(name):
        raise StoreError(f"{what} {name!r}: a view name is one path component of letters, digits, '-', '_' "
                         "or '.', not starting with '.' (at most 100 characters)")
    return name


@dataclass(frozen=True)
class ArraySpec:
    """One per-frame array of a view or split: trailing shape, dtype, dims, meaning."""

    tail: tuple[int, ...]
    dtype: str
    dims: tuple[str, ...]
    description: str
    units: str | None = None


def _frame_specs(pose_dim: int = 24) -> dict[str, ArraySpec]:
    return {
        "frame/sequence": ArraySpec((), "int32", ("frame",), "row of sequences/* this frame comes from"),
        "frame/source_frame": ArraySpec((), "int32", ("frame",), "frame number in the source file (before downsampling)"),
        "frame/is_left": ArraySpec((), "bool", ("frame",), "the hand is a left hand, mirrored x -> -x into the right-hand convention"),
        "frame/object": ArraySpec((), "int32", ("frame",), "row of objects/* (the mirrored entry for left hands)"),
        "object/rotation": ArraySpec((3, 3), "float32", ("frame", "row", "col"),
                                     "object rotation R, row-vector convention: world = objects/points[o] @ R + t; proper (det +1)"),
        "object/translation": ArraySpec((3,), "float32", ("frame", "xyz"), "object translation t (world = local @ R + t)", "m"),
        "hand/verts": ArraySpec((778, 3), "float32", ("frame", "vertex", "xyz"),
                                "MANO hand vertices, world frame, right-hand convention (left hands mirrored x -> -x)", "m"),
        "hand/joints": ArraySpec((21, 3), "float32", ("frame", "joint", "xyz"),
                                 "16 MANO joints (0 wrist, 1-3 index, 4-6 middle, 7-9 pinky, 10-12 ring, 13-15 thumb) "
                                 "then tips of thumb, index, middle, ring, pinky (vertices 745, 317, 444, 556, 673)", "m"),
        "hand/params/global_orient": ArraySpec((3,), "float64", ("frame", "axis_angle"),
                                               "source MANO global orientation (axis-angle, not mirrored)", "rad"),
        "hand/params/hand_pose": ArraySpec((pose_dim,), "float64", ("frame", "pose_param"),
                                           "source MANO hand pose (PCA coefficients or 45-D axis-angle, see hand/params attrs)"),
        "hand/params/transl": ArraySpec((3,), "float64", ("frame", "xyz"), "source MANO translation (not mirrored)", "m"),
        "features/closest_offset": ArraySpec((778, 3), "float32", ("frame", "vertex", "xyz"),
                                             "c_i = o_hat - h_i: offset from hand vertex i to the nearest posed object point", "m"),
        "features/closest_index": ArraySpec((778,), "int32", ("frame", "vertex"),
                                            "index of that nearest point into objects/points[frame/object]"),
    }


FRAME_SPECS = _frame_specs()
#: Arrays every view (perturbed/*, predictions/*) holds, like the clean view.
VIEW_ARRAYS = ("hand/verts", "hand/joints")


def frame_specs(pose_dim: int = 24) -> dict[str, ArraySpec]:
    """Per-frame array specs for a store whose hand pose has ``pose_dim`` values."""
    return _frame_specs(pose_dim)


#: Arrays a split without hand ground truth must not hold in its own group (its clean view).
GROUND_TRUTH_ARRAYS = ("hand/verts", "hand/joints", "hand/params", "features")


def no_ground_truth_specs() -> dict[str, ArraySpec]:
    """Per-frame arrays of a split without hand ground truth (HO3D's evaluation set).

    The frame and object arrays of :func:`frame_specs` (same conventions), plus the hand's
    root joint and image bounding box as the source gives them; no hand vertices, joints,
    parameters or features.
    """
    base = _frame_specs()
    specs = {k: base[k] for k in ("frame/sequence", "frame/source_frame", "frame/is_left", "frame/object",
                                  "object/rotation", "object/translation")}
    specs["hand/root_joint"] = ArraySpec(
        (3,), "float32", ("frame", "xyz"),
        "the hand's root (wrist) joint as the source gives it (HO3D evaluation metas: handJoints3D), world "
        "frame; the only 3D hand annotation of this split", "m")
    specs["hand/bounding_box"] = ArraySpec(
        (4,), "float32", ("frame", "box"),
        "the hand's image bounding box as the source gives it (HO3D handBoundingBox): u_min, v_min, u_max, "
        "v_max", "px")
    return specs


def has_ground_truth(split_group) -> bool:
    """False for a split whose attrs say ``ground_truth: false`` (no clean hand); True otherwise."""
    return split_group.attrs.get("ground_truth", True) is not False


def split_group(group, split: str, store_path: str, needs: str | None = None):
    """The group of ``split``, or a one-line :class:`StoreError` naming the splits there are;
    with ``needs`` (what the caller does with the clean hand) it must have hand ground truth."""
    if split not in group:
        raise StoreError(f"{store_path}: split {split!r}: not in this store (splits: {', '.join(split_groups(group))})")
    sg = group[split]
    if needs is not None:
        require_ground_truth(sg, store_path, needs)
    return sg


def require_ground_truth(split_group, store_path: str, needs: str) -> None:
    """Raise a one-line :class:`StoreError` when the split has no hand ground truth.

    ``needs`` says what the caller does with it, e.g. ``"hoi eval compares views with the clean hand"``.
    """
    if not has_ground_truth(split_group):
        why = split_group.attrs.get("ground_truth_reason", "no hand annotation in the source")
        raise StoreError(f"{store_path}: split {split_group.basename!r} has no hand ground truth ({why}); "
                         f"{needs}")


def ground_truth_splits(group) -> list[str]:
    """:func:`split_groups` that have hand ground truth (the default of commands that need it)."""
    return [s for s in split_groups(group) if has_ground_truth(group[s])]


def split_frames(split_group) -> int:
    """Number of frames of a split (any split: read from ``frame/source_frame``)."""
    return int(split_group["frame/source_frame"].shape[0])


def split_chunk(split_group) -> int:
    """Frames per chunk of a split's per-frame arrays (``frame/source_frame`` is chunked like all)."""
    return int(split_group["frame/source_frame"].chunks[0])


def hand_layer_attrs(split_group) -> dict:
    """The MANO layer of the split's hands: ``hand/params`` attrs, or, in a split without
    ground truth, its ``mano_layer`` attr (the layer its GT siblings use)."""
    if "hand/params" in split_group:
        return dict(split_group["hand/params"].attrs)
    return dict(split_group.attrs.get("mano_layer", {}))


def hand_pose_dim(split_group) -> int:
    """Length of a hand pose vector of the split's MANO layer (24 PCA for GRAB, 45 for HO3D)."""
    if "hand/params/hand_pose" in split_group:
        return int(split_group["hand/params/hand_pose"].shape[1])
    a = split_group.attrs.get("mano_layer", {})
    return int(a.get("pose_dim", a.get("num_pca_comps", 24)))


def compressors():
    """lz4 through blosc with byte shuffle: float32 vertices compress only ~1.2-1.3x, and
    lz4 decodes ~5x faster than zstd at the same ratio (docs/store.md, Chunking)."""
    import zarr

    return zarr.codecs.BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")


def fill_value(dtype: str) -> Any:
    """NaN for floats so an unwritten chunk is visible; -1 for ints; False for bool."""
    kind = np.dtype(dtype).kind
    return np.nan if kind == "f" else (False if kind == "b" else -1)


def create_array(group, name: str, shape: tuple[int, ...], dtype: str, dims: Iterable[str],
                 description: str, units: str | None = None, chunks: tuple[int, ...] | None = None,
                 attrs: dict | None = None):
    """Create (overwrite) an array with dimension names, description and units."""
    attributes = {"description": description}
    if units:
        attributes["units"] = units
    if attrs:
        attributes.update(attrs)
    kwargs: dict[str, Any] = {}
    if np.dtype(dtype).kind != "U" and dtype != "str":
        kwargs["fill_value"] = fill_value(dtype)
        kwargs["compressors"] = compressors()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # variable-length strings are flagged as not yet in the v3 spec
        return group.create_array(name, shape=shape, dtype=dtype if dtype != "str" else str,
                                  chunks=chunks if chunks else "auto", dimension_names=list(dims),
                                  attributes=attributes, overwrite=True, **kwargs)


def create_frame_array(group, name: str, spec: ArraySpec, n_frames: int, chunk: int = DEFAULT_FRAME_CHUNK):
    """Create a per-frame array of ``spec`` with ``n_frames`` rows, chunked along frames only."""
    shape = (n_frames,) + spec.tail
    chunks = (max(1, chunk),) + spec.tail
    return create_array(group, name, shape, spec.dtype, spec.dims, spec.description, spec.units, chunks)


def write_strings(group, name: str, values: Iterable[str], dim: str, description: str):
    """Write a 1-D string array (variable-length UTF-8)."""
    vals = np.array(list(values), dtype=str) if values else np.zeros((0,), dtype=str)
    arr = create_array(group, name, (len(vals),), "str", (dim,), description)
    if len(vals):
        arr[:] = vals
    return arr


def write_array(group, name: str, values: np.ndarray, dims: Iterable[str], description: str,
                units: str | None = None, attrs: dict | None = None, chunks: tuple[int, ...] | None = None):
    """Write a whole (small) numeric array in one go."""
    values = np.asarray(values)
    arr = create_array(group, name, values.shape, values.dtype.str if values.dtype.kind != "b" else "bool",
                       dims, description, units, chunks=chunks or (tuple(max(1, s) for s in values.shape) or None),
                       attrs=attrs)
    if values.size:
        arr[...] = values
    return arr


def json_safe(obj: Any, _where: str = "") -> Any:
    """Attrs must be plain JSON: convert numpy scalars/arrays and tuples recursively.

    NaN and infinities are refused (``ValueError`` naming the key): Python's json writes
    them as the bare words ``NaN`` / ``Infinity``, which are not JSON, so other readers of
    the store's ``zarr.json`` would fail on it. Every number a command records is checked
    where it is given (a CLI option, a function parameter); this is the last guard.
    """
    if isinstance(obj, dict):
        return {str(k): json_safe(v, f"{_where}.{k}" if _where else str(k)) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v, f"{_where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist(), _where)
    if isinstance(obj, np.generic):
        return json_safe(obj.item(), _where)
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, float) and not np.isfinite(obj):
        raise ValueError(f"attrs {_where or 'value'}: {obj!r} is not a JSON number (NaN and infinities are not "
                         "valid JSON); refused before it is written to zarr.json")
    return obj


# --------------------------------------------------------------------------- opening


def store_exists(path: str | os.PathLike) -> bool:
    """True when ``path`` holds a Zarr group (complete or not)."""
    import zarr

    try:
        zarr.open_group(os.fspath(path), mode="r", use_consolidated=False)
        return True
    except Exception:
        return False


def hoi_attrs(group) -> dict:
    """The root ``hoi`` attrs dict ({} when absent)."""
    return dict(group.attrs.get("hoi", {}))


def open_group(path: str | os.PathLike, mode: str = "r", require_complete: bool = True):
    """The zarr group of a store, checked to be a hoi store of schema 1 (and complete).

    The writers' door (``mode="r+"``) and the raw group under :func:`hoidata.open_store`, which
    readers use (docs/store.md).

    Raises :class:`StoreError` with the path and the reason otherwise. ``mode="r+"`` opens
    for adding views; metadata is read without the consolidated copy so it is current.
    """
    import zarr

    p = os.fspath(path)
    try:
        group = zarr.open_group(p, mode="r" if mode == "r" else "r+", use_consolidated=False)
    except Exception as err:
        raise StoreError(f"{p}: not a Zarr store ({type(err).__name__})") from None
    attrs = hoi_attrs(group)
    if not attrs:
        raise StoreError(f"{p}: root attrs 'hoi': missing: not a hoi store")
    schema = attrs.get("schema")
    if schema != SCHEMA_VERSION:
        raise StoreError(f"{p}: root attrs 'hoi.schema': this store has schema {schema!r}; "
                         f"this hoi reads schema {SCHEMA_VERSION}")
    if require_complete and not attrs.get("complete"):
        state = "being written" if attrs.get("writing") else "incomplete"
        raise StoreError(f"{p}: root attrs 'hoi.complete': the store is {state}; "
                         "wait for the writer or rerun its command with --resume")
    if require_complete:
        _check_arrays(group, p)
    return group


#: Arrays of ``objects/`` and the per-split tables besides the per-frame arrays (every split has them).
OBJECT_ARRAYS = ("names", "mirrored", "points", "normals", "mesh_vertices", "mesh_faces", "mesh_vertex_offsets",
                 "mesh_face_offsets")
TABLE_ARRAYS = ("sequences/name", "sequences/subject", "sequences/object_name", "sequences/intent", "sequences/hand",
                "sequences/source_fps", "sequences/v_template", "sequences/betas", "clips/start", "clips/length",
                "windows/start")


def _local_root(path: str) -> str | None:
    if path.startswith("file://"):
        return path[len("file://"):]
    return None if "://" in path else path


def _missing(root: str | None, rel: str) -> bool:
    return root is not None and not os.path.isfile(os.path.join(root, rel, "zarr.json"))


def _unreadable(root: str, rel: str) -> str | None:
    """Why ``rel``'s zarr.json does not parse (a damaged store), or None."""
    try:
        with open(os.path.join(root, rel, "zarr.json"), "rb") as fh:
            json.loads(fh.read())
    except (OSError, ValueError) as err:
        return f"{type(err).__name__}: {err}"
    return None


def _check_arrays(group, p: str) -> None:
    """A complete store holds every array of the contract: a missing one (a damaged copy) is a
    one-line error naming it, not a KeyError deep in a command. Local stores only (a stat per
    array); remote stores are checked by ``hoi validate``."""
    root = _local_root(p)
    if root is None:
        return
    names = [f"objects/{n}" for n in OBJECT_ARRAYS]
    for split in split_groups(group):
        specs = frame_specs() if has_ground_truth(group[split]) else no_ground_truth_specs()
        names += [f"{split}/{n}" for n in (*specs, *TABLE_ARRAYS)]
    for name in names:
        if _missing(root, name):
            raise StoreError(f"{p}: {name}: missing (a damaged store; hoi validate lists what is wrong)")
        why = _unreadable(root, name)
        if why:
            raise StoreError(f"{p}: {name}: unreadable metadata ({why}): a damaged store, hoi validate lists "
                             "what is wrong")


def split_groups(group) -> list[str]:
    """Names of the splits present in a store, in train/val/test order."""
    keys = set(group.group_keys())
    return [s for s in SPLITS if s in keys] + sorted(k for k in keys if k not in SPLITS and k != "objects")


def view_path(view: str) -> str:
    """Normalise a view name: ``clean`` -> ``""``, ``perturbed/x`` and ``predictions/x`` as given."""
    if view in ("", "clean", "gt"):
        return ""
    kind = view.split("/", 1)[0]
    if kind not in VIEW_KINDS or "/" not in view:
        raise StoreError(f"view {view!r}: a view is 'clean', 'perturbed/<name>' or 'predictions/<name>'")
    name = view.split("/", 1)[1]
    if not _VIEW_NAME.fullmatch(name):
        check_view_name(name, f"view {view!r}: name")
    return view


def open_view(split_group, view: str, store_path: str = "", require_complete: bool = True):
    """The group of ``view`` inside a split (the split group itself for the clean view)."""
    try:
        vp = view_path(view)
    except StoreError as err:
        raise StoreError(f"{store_path}: {err}" if store_path else str(err)) from None
    if not vp:
        return split_group
    try:
        g = split_group[vp]
    except KeyError:
        have = list_views(split_group)
        raise StoreError(f"{store_path}: view {view!r}: does not exist in split "
                         f"{split_group.basename!r} (views: {', '.join(have) or 'clean only'})") from None
    if require_complete and not g.attrs.get("complete", False):
        raise StoreError(f"{store_path}: view {view!r}: incomplete or being written; rerun its command with --resume")
    if require_complete and store_path:
        for name in VIEW_ARRAYS:
            rel = f"{split_group.path}/{vp}/{name}"
            if _missing(_local_root(store_path), rel):
                raise StoreError(f"{store_path}: {rel}: missing (a damaged view; hoi validate lists what is wrong)")
    return g


def list_views(split_group) -> list[str]:
    """``clean`` plus every ``perturbed/*`` and ``predictions/*`` view of a split."""
    views = ["clean"]
    keys = set(split_group.group_keys())
    for kind in VIEW_KINDS:
        if kind in keys:
            views += [f"{kind}/{name}" for name in sorted(split_group[kind].group_keys())]
    return views


def consolidate(path: str | os.PathLike) -> None:
    """Re-consolidate metadata (stale after any array is added)."""
    import zarr

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zarr.consolidate_metadata(os.fspath(path))


def set_hoi_attrs(group, **updates: Any) -> dict:
    """Merge ``updates`` into the root ``hoi`` attrs (plain JSON) and return them."""
    attrs = hoi_attrs(group)
    attrs.update(json_safe(updates))
    group.attrs["hoi"] = attrs
    return attrs


def remove_view(split_group, view: str) -> None:
    """Delete a view (``--overwrite``) so that no reader opening it meanwhile finds it complete:
    it is marked incomplete first, then its arrays go."""
    if view in split_group:
        split_group[view].attrs["complete"] = False
        del split_group[view]
