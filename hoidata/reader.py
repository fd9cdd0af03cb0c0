"""The store as a library: :func:`open_store` returns a :class:`Store`, a read-only view of a
hoi store (schema 1) that every command and any outside project reads through.

    >>> from hoidata import open_store
    >>> store = open_store("demo-out/grab.zarr")
    >>> split = store["test"]
    >>> name, hand = split.sequences[0]
    >>> ds = split.sequence(name, hand=hand, view="perturbed/balanced")   # xarray.Dataset
    >>> ds["verts"].dims
    ('frame', 'vertex', 'xyz')

A :class:`Store` holds the root attrs, the object table (meshes as ``trimesh.Trimesh``),
the MANO model the store was prepared with (its layer, faces and joint regressor) and
its splits. A :class:`Split` lists its sequences and views, returns one sequence-hand as
an ``xarray.Dataset`` (``world=True`` un-mirrors left hands back to the source's frame),
the whole split as one lazy Dataset, and the training windows as a
``torch.utils.data.Dataset``. A :class:`View` is one view's arrays, read through
:class:`hoidata.checked.CheckedArray` (a missing or damaged chunk is a one-line error, never
fill values). Nothing here writes: the commands that add views open the store with
``mode="r+"`` and write into ``split.group`` (hoidata/store.py holds the schema). The layout itself is in docs/store.md. (The module is
the whole public read API, one concept; it is over 500 lines for the docstrings its users
read.)
"""

from __future__ import annotations

import os
from functools import cached_property
from typing import Iterator

import numpy as np

from . import store as st
from .checked import checked
from .errors import StoreError
from .geometry import mirror_points, mirror_rotation, to_local

#: MANO parameter arrays of a view, with their Dataset names.
PARAM_ARRAYS = ("global_orient", "hand_pose", "transl")


def open_store(path: str | os.PathLike, *, mano: str | os.PathLike | None = None, mode: str = "r") -> "Store":
    """Open the hoi store at ``path`` (a local path or an fsspec URL such as ``memory://`` or
    ``s3://``) for reading; ``mode="r+"`` also lets the caller add views through
    ``split.group`` (the commands that write views open it so).

    Refused with a one-line :class:`hoidata.errors.StoreError` naming the path and the field
    when it is not a hoi store of schema 1, is incomplete or being written, or (local
    stores) lacks an array of the contract. ``mano`` overrides the MANO files recorded at
    prepare time (their sha256 must match the store's).
    """
    p = os.fspath(path)
    return Store(p, st.open_group(p, mode=mode), mano=mano)


class Store:
    """A complete hoi store. Build it with :func:`open_store`.

    ``store.group`` is the underlying ``zarr.Group`` (plain zarr reads, docs/store.md).
    """

    def __init__(self, path: str, group, mano: str | os.PathLike | None = None):
        self.path = path
        self.group = group
        self._mano = None if mano is None else os.fspath(mano)
        self._layers: dict = {}
        self._meshes: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __repr__(self) -> str:
        return f"<hoi Store {self.path!r}: {self.attrs.get('dataset')}, splits {', '.join(self.splits)}>"

    # -- attrs and splits
    @cached_property
    def attrs(self) -> dict:
        """The root ``hoi`` attrs (schema, dataset, source, mano, prepare, fps, ...)."""
        return st.hoi_attrs(self.group)

    @property
    def fps(self) -> float:
        """Frame rate of the stored frames, Hz (after downsampling)."""
        return float(self.attrs.get("fps") or 30.0)

    @cached_property
    def splits(self) -> list[str]:
        """Split names in train/val/test order (``evaluation`` last, where present)."""
        return st.split_groups(self.group)

    @property
    def ground_truth_splits(self) -> list[str]:
        """The splits with a clean hand (all but HO3D's ``evaluation``)."""
        return st.ground_truth_splits(self.group)

    def __contains__(self, split: str) -> bool:
        return split in self.splits

    def __iter__(self) -> Iterator[str]:
        return iter(self.splits)

    def __getitem__(self, split: str) -> "Split":
        return Split(self, split)

    def split(self, name: str, needs: str | None = None) -> "Split":
        """The split ``name``; with ``needs`` (what the caller does with the clean hand) it must
        have hand ground truth, else a one-line error quoting ``needs``."""
        sp = Split(self, name)
        if needs is not None:
            st.require_ground_truth(sp.group, self.path, needs)
        return sp

    # -- objects
    @cached_property
    def objects(self) -> list[str]:
        """Object entry names, index ``o`` of ``frame/object``: entry ``2k`` is object k,
        ``2k+1`` its x-mirrored copy (for left hands), so each name appears twice."""
        return [str(n) for n in self.group["objects/names"][:]]

    @cached_property
    def _mirrored(self) -> np.ndarray:
        return np.asarray(self.group["objects/mirrored"][:], bool)

    def object_entry(self, name: str, mirrored: bool = False) -> int:
        """Row of ``objects/*`` of object ``name`` (its mirrored entry with ``mirrored``)."""
        for o, (n, m) in enumerate(zip(self.objects, self._mirrored)):
            if n == name and bool(m) == bool(mirrored):
                return o
        raise StoreError(f"{self.path}: objects/names: no object {name!r} (objects: "
                         f"{', '.join(sorted(set(self.objects)))})")

    def _entry(self, obj: str | int, mirrored: bool) -> int:
        if isinstance(obj, (int, np.integer)):
            o = int(obj)
            if not 0 <= o < len(self.objects):
                raise StoreError(f"{self.path}: objects: entry {o} out of range (0..{len(self.objects) - 1})")
            return o
        return self.object_entry(obj, mirrored)

    def object_mesh_arrays(self, obj: str | int, mirrored: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (V, 3) float64 m, faces (F, 3) int64)`` of an object entry (a name, or
        the row ``o`` of ``frame/object``) in its local frame: rows ``mesh_*_offsets[o]:[o+1]``
        of the ragged ``objects/mesh_*`` arrays. Cached per entry; do not modify."""
        o = self._entry(obj, mirrored)
        if o not in self._meshes:
            g = checked(self.group["objects"], self.path)
            vo, fo = g["mesh_vertex_offsets"][o:o + 2], g["mesh_face_offsets"][o:o + 2]
            v = np.asarray(g["mesh_vertices"][int(vo[0]):int(vo[1])], np.float64)
            f = np.asarray(g["mesh_faces"][int(fo[0]):int(fo[1])], np.int64)
            v.setflags(write=False)
            f.setflags(write=False)
            self._meshes[o] = (v, f)
        return self._meshes[o]

    def object_mesh(self, obj: str | int, mirrored: bool = False):
        """The object's full mesh as a ``trimesh.Trimesh`` in its local frame, metres (the
        mirrored entry with ``mirrored``: x-negated, faces re-wound). Pose it for frame ``f``
        with ``mesh.vertices @ R + t`` (``object/rotation[f]``, ``object/translation[f]``)."""
        import trimesh

        v, f = self.object_mesh_arrays(obj, mirrored)
        return trimesh.Trimesh(np.array(v), np.array(f), process=False)

    @cached_property
    def object_points(self) -> np.ndarray:
        """``(O, P, 3) float32`` surface samples of every entry, local frame, metres."""
        return np.asarray(checked(self.group["objects/points"], self.path)[...])

    @cached_property
    def object_centroids(self) -> np.ndarray:
        """``(O, 3) float64``: the mean of each entry's surface samples, local frame, metres.
        The object centre HST-Net's windows are normalised around (:meth:`Split.object_centres`)."""
        return self.object_points.astype(np.float64).mean(axis=1)

    # -- MANO
    @cached_property
    def mano_paths(self) -> dict[str, str]:
        """MANO file per side (``right``, ``left``) the store was prepared with, or the override
        given to :func:`open_store`; each file's sha256 is checked against the store's."""
        from .mano import resolve_mano

        return resolve_mano(self.group, self._mano, self.path)

    def mano_model(self, side: str = "right"):
        """The :class:`hoidata.mano.ManoModel` of ``side`` (the right one when the store has
        only one side: the left model mirrors it vertex for vertex)."""
        from .mano import load_mano

        paths = self.mano_paths
        if side not in paths:
            if side != "right" and "right" in paths:
                side = "right"
            else:
                raise StoreError(f"{self.path}: root attrs 'hoi.mano': no {side} MANO model recorded")
        key = ("model", side)
        if key not in self._layers:
            self._layers[key] = load_mano(paths[side], side)
        return self._layers[key]

    @cached_property
    def hand_faces(self) -> np.ndarray:
        """``(1538, 3) int64`` MANO triangles wound outward for the stored hands (right hands, and
        left hands mirrored to right ones): the right model's, or in a left-only store the left
        model's, re-wound where they face inward on its mirrored template (a MANO-format left file
        may wind its triangles either way)."""
        model = self.mano_model(self._model_side)
        faces = model.faces
        if self._model_side == "left":
            tri = mirror_points(np.asarray(model.arrays["v_template"], np.float64))[faces]
            if np.einsum("ij,ij->", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) < 0:  # 6x signed volume
                faces = faces[:, [0, 2, 1]]  # the first corner kept, as MANO files re-wind
        return faces

    @property
    def _model_side(self) -> str:
        """The side whose MANO file gives what both sides share (faces, joint regressor): the
        right one, or the left one in a store prepared with left hands only."""
        paths = self.mano_paths
        return "right" if "right" in paths or not paths else next(iter(paths))

    @cached_property
    def joint_regressor(self) -> np.ndarray:
        """``(16, 778) float32`` MANO joint regressor (the same for both sides).
        :func:`hoidata.mano.joints_from_verts` gives the 21 joints of hand vertices with it."""
        return np.asarray(self.mano_model(self._model_side).arrays["J_regressor"].todense(), dtype=np.float32)

    def mano_layer(self, side: str = "right", *, use_pca: bool = True, num_pca_comps: int = 24,
                   flat_hand_mean: bool = True):
        """A :class:`hoidata.mano.ManoLayer` of the store's model for ``side`` (built once per
        setting). :meth:`Split.mano_layer` gives the one the split's parameters are in."""
        from .mano import ManoLayer

        key = ("layer", side, bool(use_pca), int(num_pca_comps), bool(flat_hand_mean))
        if key not in self._layers:
            model = self.mano_model(side)
            if model.side != side:
                raise StoreError(f"{self.path}: root attrs 'hoi.mano': no {side} MANO model recorded")
            self._layers[key] = ManoLayer(model, use_pca=use_pca, num_pca_comps=num_pca_comps,
                                          flat_hand_mean=flat_hand_mean)
        return self._layers[key]


class View:
    """One view of a split (``clean``, ``perturbed/<name>``, ``predictions/<name>``): its arrays
    read through :class:`hoidata.checked.CheckedArray`. ``view["hand/verts"]`` is ``(F, 778, 3)
    float32``, metres, one row per frame of the split; ``view.attrs`` say what made it."""

    def __init__(self, split: "Split", name: str, group):
        self.split = split
        self.name = name
        self.zarr_group = group
        self._checked = checked(group, split.store.path)

    def __repr__(self) -> str:
        return f"<hoi View {self.split.name}/{self.name}>"

    @property
    def attrs(self) -> dict:
        """What made the view: a perturbed view's mode, sigmas, seed; a prediction's method or
        checkpoint and input view; ``complete``."""
        return dict(self.zarr_group.attrs)

    def __getitem__(self, name: str):
        return self._checked[name]

    def __contains__(self, name: str) -> bool:
        return name in self.zarr_group

    @property
    def has_params(self) -> bool:
        """The view holds MANO parameters (``hand/params/*``)."""
        return "hand/params/hand_pose" in self.zarr_group


class Split:
    """One split of a store (``train``, ``val``, ``test``, ``evaluation``): its frames,
    sequences, clips, windows and views. Get it with ``store[name]``."""

    def __init__(self, store: Store, name: str):
        self.store = store
        self.name = name
        self.group = st.split_group(store.group, name, store.path)

    def __repr__(self) -> str:
        return f"<hoi Split {self.name!r}: {len(self)} frames, {len(self.sequences)} sequence-hands>"

    def __len__(self) -> int:
        return st.split_frames(self.group)

    @property
    def ground_truth(self) -> bool:
        """False for a split without hand ground truth (HO3D's ``evaluation``)."""
        return st.has_ground_truth(self.group)

    def require_ground_truth(self, needs: str) -> None:
        """A one-line error quoting ``needs`` when the split has no clean hand."""
        st.require_ground_truth(self.group, self.store.path, needs)

    @property
    def chunk(self) -> int:
        """Frames per chunk of the split's per-frame arrays."""
        return st.split_chunk(self.group)

    def __getitem__(self, name: str):
        """A per-frame array or table of the split's own group (the clean view), checked."""
        return self.clean[name]

    def __contains__(self, name: str) -> bool:
        return name in self.group

    # -- tables
    @cached_property
    def table(self) -> dict[str, np.ndarray]:
        """The ``sequences/*`` table as arrays (``name``, ``subject``, ``object_name``, ``intent``,
        ``hand`` as str; ``source_fps`` Hz; not the templates), one row per sequence-hand."""
        g = self.group["sequences"]
        cols = {k: np.asarray([str(x) for x in g[k][:]], dtype=object)
                for k in ("name", "subject", "object_name", "intent", "hand")}
        cols["source_fps"] = np.asarray(g["source_fps"][:], np.float64)
        return cols

    @property
    def sequences(self) -> list[tuple[str, str]]:
        """``(name, hand)`` of every row of ``sequences/*``, in table order."""
        return list(zip(self.table["name"].tolist(), self.table["hand"].tolist()))

    @cached_property
    def frame_rows(self) -> np.ndarray:
        """``(F,) int32``: the ``sequences/*`` row of every frame (``frame/sequence``)."""
        return np.asarray(self.clean["frame/sequence"][...])

    @cached_property
    def clips(self) -> tuple[np.ndarray, np.ndarray]:
        """``(start (C,) int64, length (C,) int64)``: the clips, in frames of the split."""
        return (np.asarray(self.group["clips/start"][:], np.int64), np.asarray(self.group["clips/length"][:], np.int64))

    @cached_property
    def frame_clip(self) -> np.ndarray:
        """``(F,) int64``: the clip of every frame (every stored frame lies in one)."""
        start, length = self.clips
        return np.repeat(np.arange(len(start), dtype=np.int64), length)

    @cached_property
    def sequence_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """``(frames (S,) int64, clips (S,) int64)``: how many frames and clips of the split
        each ``sequences/*`` row has (``S`` rows, table order; a clip belongs to the row of its
        first frame). A ``frame/sequence`` beyond the table is a one-line error."""
        S = len(self.table["name"])
        rows = self.frame_rows
        if len(rows) and (int(rows.min()) < 0 or int(rows.max()) >= S):
            raise StoreError(f"{self.store.path}: {self.name}/frame/sequence: rows {int(rows.min())}.."
                             f"{int(rows.max())} outside the {S} rows of sequences/*")
        start, _ = self.clips
        return (np.bincount(rows, minlength=S).astype(np.int64),
                np.bincount(rows[start], minlength=S).astype(np.int64))

    def row(self, name: str, hand: str | None = None) -> int:
        """The ``sequences/*`` row of sequence ``name`` and ``hand``; ``hand`` may be left out
        when the sequence has one hand in this split. One-line errors list the choices."""
        names, hands = self.table["name"], self.table["hand"]
        rows = np.flatnonzero(names == name)
        if not len(rows):
            have = sorted(set(names.tolist()))
            shown = ", ".join(have[:20]) + (f", ... ({len(have)} in all)" if len(have) > 20 else "")
            raise StoreError(f"{self.store.path}: split {self.name!r}: no sequence {name!r} (sequences: "
                             f"{shown}; hoi inspect {self.store.path} --sequences lists them)")
        if hand is None:
            if len(rows) > 1:
                raise StoreError(f"{self.store.path}: split {self.name!r}: sequence {name!r} has hands "
                                 f"{', '.join(hands[rows])}: choose one (hand=... / --hand)")
            return int(rows[0])
        hit = rows[hands[rows] == hand]
        if not len(hit):
            raise StoreError(f"{self.store.path}: split {self.name!r}: sequence {name!r} has no {hand} hand "
                             f"(hands: {', '.join(hands[rows])})")
        return int(hit[0])

    def frames(self, name: str, hand: str | None = None) -> np.ndarray:
        """``(n,) int64`` frame indices of one sequence-hand in the split, in time order."""
        return np.flatnonzero(self.frame_rows == self.row(name, hand)).astype(np.int64)

    # -- views
    @property
    def views(self) -> list[str]:
        """``clean`` (where the split has ground truth) and every perturbed/prediction view."""
        vs = st.list_views(self.group)
        return vs if self.ground_truth else vs[1:]

    @cached_property
    def clean(self) -> View:
        """The split's own group: the clean view, and the frame, object and table arrays."""
        return View(self, "clean", self.group)

    def view(self, name: str = "clean", require_complete: bool = True) -> View:
        """A complete view (any view, being written or not, with ``require_complete=False``); a
        one-line error names the views there are otherwise."""
        try:
            vp = st.view_path(name)
        except StoreError as err:
            raise StoreError(f"{self.store.path}: {err}") from None
        if vp == "":
            return self.clean
        return View(self, name, st.open_view(self.group, name, self.store.path, require_complete))

    # -- objects and MANO in this split's terms
    def object_centres(self, frames, rotation: np.ndarray | None = None,
                       translation: np.ndarray | None = None) -> np.ndarray:
        """``(n, 3) float64``: the posed centre of the frames' object (the mean of its surface
        samples, :attr:`Store.object_centroids`), world frame, metres; ``frames`` are split
        frame indices (a slice or an index array). ``rotation (n, 3, 3)`` and ``translation
        (n, 3)``: the frames' object pose, when the caller has read it already."""
        c = self.clean
        o = np.asarray(c["frame/object"][frames])
        R = np.asarray(c["object/rotation"][frames] if rotation is None else rotation, np.float64)
        t = np.asarray(c["object/translation"][frames] if translation is None else translation, np.float64)
        return np.einsum("ni,nij->nj", self.store.object_centroids[o], R) + t

    def object_frame_verts(self, view: str = "clean", frames=slice(None)) -> np.ndarray:
        """``(n, 778, 3) float64``, metres: the hand vertices of ``view`` in their frame's
        object frame, ``(world - t) @ R.T`` (the inverse of the stored pose, ``world = local @ R
        + t``). Distances to the object and the hand's shape are those of the world frame; the
        object's own motion is gone, so a smoother or a model sees the hand's motion relative
        to the object. ``frames``: split frame indices (a slice or an index array)."""
        c = self.clean
        R = np.asarray(c["object/rotation"][frames], np.float64)
        t = np.asarray(c["object/translation"][frames], np.float64)
        return to_local(np.asarray(self.view(view)["hand/verts"][frames], np.float64), R, t)

    @cached_property
    def layer_config(self) -> dict:
        """``{"use_pca", "num_pca_comps", "flat_hand_mean"}`` of the split's MANO parameters
        (``hand/params`` attrs; the ``mano_layer`` attr in a split without ground truth)."""
        a = st.hand_layer_attrs(self.group)
        return {"use_pca": bool(a.get("use_pca", True)), "num_pca_comps": int(a.get("num_pca_comps", 24)),
                "flat_hand_mean": bool(a.get("flat_hand_mean", True))}

    def mano_layer(self, side: str = "right"):
        """The store's MANO layer for ``side`` with this split's parameter convention (GRAB: 24
        PCA coefficients, flat mean; HO3D: 45-D axis-angle): ``layer(global_orient,
        hand_pose, transl, v_template=...)`` reproduces the clean hand before mirroring."""
        return self.store.mano_layer(side, **self.layer_config)

    def mano_layers(self) -> dict:
        """``{side: layer}`` for each side the store has a MANO model of."""
        return {side: self.mano_layer(side) for side in self.store.mano_paths}

    def joint_regressor(self) -> np.ndarray:
        """``(16, 778) float32`` MANO joint regressor (:attr:`Store.joint_regressor`)."""
        return self.store.joint_regressor

    # -- xarray
    def sequence(self, name: str, hand: str | None = None, view: str = "clean", world: bool = False):
        """One sequence-hand of ``view`` as an ``xarray.Dataset`` (read into memory).

        Dims ``frame``, ``vertex`` (778), ``joint`` (21), ``xyz``, ``row``/``col`` (3x3) and
        ``point`` (the object's P surface samples). Coords: ``frame`` (index in the split),
        ``source_frame``, ``time`` (s, ``source_frame / source_fps``) and ``clip``. Data, metres:
        ``verts``, ``joints``, ``object_rotation``, ``object_translation`` (world = points @ R
        + t), ``object_points`` (local), ``closest_offset`` and ``closest_index`` where the view
        has features, and ``global_orient``, ``hand_pose``, ``transl`` where it has MANO
        parameters (as the source gives them: never mirrored).

        Stored left hands are mirrored x -> -x into the right-hand convention, their object
        entry too. ``world=True`` undoes it: hand arrays and offsets x-negated, the object's
        original (not mirrored) entry posed with ``M R M`` and ``t M`` (``M = diag(-1, 1, 1)``),
        so the result is in the source's frame. Right hands are the same either way.
        """
        row = self.row(name, hand)
        frames = np.flatnonzero(self.frame_rows == row)
        return self._dataset(frames, view, world=world, row=row)

    def _dataset(self, frames: np.ndarray, view: str, world: bool, row: int):
        import xarray as xr

        v = self.view(view)
        c = self.clean
        n = len(frames)
        sl = slice(int(frames[0]), int(frames[-1]) + 1) if n else slice(0, 0)  # a sequence-hand is contiguous
        contiguous = n == 0 or (sl.stop - sl.start == n)
        sel = sl if contiguous else frames

        def read(src, key):
            return np.asarray(src[key][sel])

        left = bool(self.table["hand"][row] == "left")
        flip = world and left
        data, coords = {}, {}
        source = read(c, "frame/source_frame")
        coords["frame"] = ("frame", frames.astype(np.int64), {"description": f"frame index in split {self.name!r}"})
        coords["source_frame"] = ("frame", source, {"description": "frame number in the source file"})
        fps = float(self.table["source_fps"][row])
        coords["time"] = ("frame", source / fps, {"description": "source_frame / source_fps", "units": "s"})
        coords["clip"] = ("frame", self.frame_clip[frames], {"description": "row of clips/* holding the frame"})
        for key, out in (("hand/verts", "verts"), ("hand/joints", "joints")):
            if key in v:
                a = read(v, key)
                data[out] = (v[key].metadata.dimension_names, mirror_points(a) if flip else a, _var_attrs(v[key]))
        if "features/closest_offset" in v:
            a = read(v, "features/closest_offset")
            data["closest_offset"] = (("frame", "vertex", "xyz"), mirror_points(a) if flip else a,
                                      _var_attrs(v["features/closest_offset"]))
            data["closest_index"] = (("frame", "vertex"), read(v, "features/closest_index"),
                                     _var_attrs(v["features/closest_index"]))
        if v.has_params:
            for k in PARAM_ARRAYS:
                arr = v[f"hand/params/{k}"]
                data[k] = (arr.metadata.dimension_names, read(v, f"hand/params/{k}"), _var_attrs(arr))
        for key in ("hand/root_joint", "hand/bounding_box"):  # a split without ground truth
            if view == "clean" and key in c:
                a = read(c, key)
                if flip and key == "hand/root_joint":
                    a = mirror_points(a)
                data[key.split("/")[1]] = (c[key].metadata.dimension_names, a, _var_attrs(c[key]))
        R = read(c, "object/rotation")
        t = read(c, "object/translation")
        o = int(read(c, "frame/object")[0]) if n else self.store.object_entry(str(self.table["object_name"][row]))
        if flip:
            R = mirror_rotation(R).astype(np.float32)  # M R M poses the original entry
            t = mirror_points(t)
            o = self.store.object_entry(self.store.objects[o], mirrored=False)
        data["object_rotation"] = (("frame", "row", "col"), R, _var_attrs(c["object/rotation"]))
        data["object_translation"] = (("frame", "xyz"), t, _var_attrs(c["object/translation"]))
        data["object_points"] = (("point", "xyz"), self.store.object_points[o],
                                 {"description": "the object's surface samples, local frame", "units": "m"})
        attrs = {"store": self.store.path, "split": self.name, "view": view, "sequence": str(self.table["name"][row]),
                 "hand": str(self.table["hand"][row]), "subject": str(self.table["subject"][row]),
                 "object_name": str(self.table["object_name"][row]), "intent": str(self.table["intent"][row]),
                 "object_entry": o, "source_fps": fps,
                 "frame_convention": ("source (left hands un-mirrored)" if world else
                                      "stored: right-hand convention (left hands mirrored x -> -x)")}
        return xr.Dataset(data, coords=coords, attrs=attrs)

    def to_xarray(self, view: str = "clean"):
        """The whole split's per-frame arrays of ``view`` as one lazy ``xarray.Dataset`` (dask
        arrays, one chunk per zarr chunk; nothing is read until used).

        Dims and data as :meth:`sequence` (``verts``, ``joints``, ``closest_offset``, ... in the
        stored right-hand convention) plus ``object`` (the entry per frame); coords ``frame``,
        ``sequence`` (name), ``hand``, ``is_left``, ``source_frame``, ``time`` (s) and ``clip``,
        so ``ds.where(ds.sequence == name, drop=True)`` or ``ds.groupby("sequence")`` work.
        """
        import dask.array as da
        import xarray as xr

        v = self.view(view)
        c = self.clean
        n = len(self)
        rows = self.frame_rows
        source = np.asarray(c["frame/source_frame"][...])
        fps = self.table["source_fps"][rows] if n else np.zeros(0)
        coords = {
            "frame": ("frame", np.arange(n, dtype=np.int64), {"description": f"frame index in split {self.name!r}"}),
            "sequence": ("frame", self.table["name"][rows].astype(str), {"description": "sequences/name of the frame"}),
            "hand": ("frame", self.table["hand"][rows].astype(str), {"description": "sequences/hand of the frame"}),
            "is_left": ("frame", np.asarray(c["frame/is_left"][...], bool),
                        {"description": "a left hand, mirrored x -> -x into the right-hand convention"}),
            "source_frame": ("frame", source, {"description": "frame number in the source file"}),
            "time": ("frame", source / np.where(fps > 0, fps, 1.0), {"description": "source_frame / source_fps",
                                                                     "units": "s"}),
            "clip": ("frame", self.frame_clip, {"description": "row of clips/* holding the frame"}),
        }

        def lazy(group, key):
            arr = group.zarr_group[key]
            return (tuple(arr.metadata.dimension_names), da.from_array(group[key], chunks=arr.chunks,
                                                                      asarray=True, lock=False),
                    _var_attrs(arr))

        data = {}
        names = {"hand/verts": "verts", "hand/joints": "joints", "features/closest_offset": "closest_offset",
                 "features/closest_index": "closest_index",
                 **{f"hand/params/{k}": k for k in PARAM_ARRAYS}}
        for key, out in names.items():
            if key in v:
                data[out] = lazy(v, key)
        for key in ("hand/root_joint", "hand/bounding_box"):
            if view == "clean" and key in c:
                data[key.split("/")[1]] = lazy(c, key)
        data["object_rotation"] = lazy(c, "object/rotation")
        data["object_translation"] = lazy(c, "object/translation")
        data["object"] = lazy(c, "frame/object")
        return xr.Dataset(data, coords=coords, attrs={"store": self.store.path, "split": self.name, "view": view})

    # -- torch
    def windows(self, view: str = "perturbed/balanced", anchor: str = "closest-vertex", cache_mb: float = 1024):
        """The training windows of the split as a ``torch.utils.data.Dataset``
        (:class:`hoidata.torchdata.WindowDataset`): inputs from ``view``, targets from the clean
        view; works with ``DataLoader(num_workers=N)``."""
        from .torchdata import WindowDataset

        return WindowDataset(self.store.path, self.name, view=view, anchor=anchor, cache_mb=cache_mb)


def _var_attrs(arr) -> dict:
    """A stored array's ``description`` and ``units`` (for a Dataset variable)."""
    a = arr.attrs
    return {k: a[k] for k in ("description", "units") if k in a}
