"""Hypothesis fuzz of the GRAB and HO3D readers over random structures and damaged bytes.

A valid synthetic GRAB sequence (cut to 40 frames) and a valid HO3D meta are mutated at
random places (a key dropped or replaced by any value: None, numbers, strings, bytes,
lists, nested dicts, numpy arrays of any dtype and shape), or replaced by a random
structure, or have their bytes damaged. The readers must either succeed or raise
:class:`hoidata.errors.InputError`; any other exception is a bug.
"""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

from hoidata.errors import InputError
from hoidata.grab import GrabRoot, find_grab_root, load_npz, read_grab_sequence
from hoidata.ho3d import read_ho3d_sequence, read_meta

pytestmark = pytest.mark.slow

SETTINGS = settings(max_examples=200, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
T = 40


# --------------------------------------------------------------------------- values

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.sampled_from(["../../etc/passwd", "/etc/passwd", "tools", "", "."]),
    st.binary(max_size=12),
)
dtypes = st.sampled_from([np.float32, np.float64, np.int8, np.int32, np.int64, np.uint8, np.bool_, np.complex64,
                          np.dtype("U3")])
shapes = st.one_of(st.just(()), hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=4),
                   st.tuples(st.sampled_from([T, T - 1, 0, 1]), st.sampled_from([1, 3, 12, 24, 45, 48])))
arrays = dtypes.flatmap(lambda dt: hnp.arrays(dt, shapes))
values = st.recursive(scalars | arrays, lambda kids: st.lists(kids, max_size=3)
                      | st.dictionaries(st.text(max_size=6), kids, max_size=3), max_leaves=6)


def _paths(tree, prefix=()):
    """Every key path of a nested dict."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))


def _mutate(tree: dict, data) -> dict:
    for _ in range(data.draw(st.integers(1, 3), label="mutations")):
        paths = list(_paths(tree))
        path = data.draw(st.sampled_from(paths), label="path")
        parent = tree
        for k in path[:-1]:
            parent = parent[k]
        if data.draw(st.booleans(), label="drop"):
            del parent[path[-1]]
        else:
            parent[path[-1]] = data.draw(values, label="value")
    return tree


# --------------------------------------------------------------------------- GRAB


@pytest.fixture(scope="module")
def grab_fuzz(tmp_path_factory):
    from pipelines.synth import synth_grab

    d = tmp_path_factory.mktemp("fuzz-grab")
    synth_grab(d / "root", subjects=1, sequences_per_subject=1, frames=120, seed=1)
    src = sorted((d / "root" / "grab" / "s1").glob("*.npz"))[0]
    raw = np.load(src, allow_pickle=True)
    base = {k: raw[k].item() if raw[k].dtype == object else raw[k] for k in raw.files}
    base.pop("body", None)      # large and never read
    base["contact"].pop("body", None)
    base["n_frames"] = np.array(T)

    def cut(tree):
        for k, v in list(tree.items()):
            if isinstance(v, dict):
                cut(v)
            elif isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == 120:
                tree[k] = v[:T]

    cut(base)
    src.unlink()
    root = find_grab_root(d / "root")
    return root, base, src


def _write_npz(path: Path, data: dict) -> bool:
    try:
        with open(path, "wb") as fh:
            np.savez(fh, **data)
        return True
    except (ValueError, TypeError, OverflowError):  # numpy cannot even save it (ragged lists...)
        return False


def _read_grab(path: Path, root: GrabRoot) -> None:
    try:
        seq = read_grab_sequence(path, root, hands=("right", "left"), step=4)
    except InputError as err:
        event(f"InputError {err.field}")
        return
    event("read")
    assert seq.n_frames > 0 and seq.object_rotvec.shape == (seq.n_frames, 3)


@SETTINGS
@given(data=st.data())
def test_grab_reader_on_mutated_sequences(grab_fuzz, data):
    import copy

    root, base, path = grab_fuzz
    tree = _mutate(copy.deepcopy(base), data)
    if _write_npz(path, tree):
        _read_grab(path, root)


@SETTINGS
@given(tree=st.dictionaries(st.sampled_from(["n_frames", "framerate", "rhand", "lhand", "object", "contact",
                                             "obj_name", "sbj_id", "gender", "motion_intent", "n_comps", "x"]),
                            values, max_size=8))
def test_grab_reader_on_random_structures(grab_fuzz, tree):
    root, _, path = grab_fuzz
    if _write_npz(path, tree):
        _read_grab(path, root)


@SETTINGS
@given(data=st.data())
def test_grab_reader_on_damaged_bytes(grab_fuzz, data):
    root, base, path = grab_fuzz
    _write_npz(path, base)
    blob = bytearray(path.read_bytes())
    for _ in range(data.draw(st.integers(1, 8), label="flips")):
        i = data.draw(st.integers(0, len(blob) - 1), label="at")
        blob[i] = data.draw(st.integers(0, 255), label="byte")
    if data.draw(st.booleans(), label="truncate"):
        blob = blob[:data.draw(st.integers(0, len(blob)), label="length")]
    path.write_bytes(bytes(blob))
    try:
        load_npz(path)
    except InputError:
        return
    _read_grab(path, root)


# --------------------------------------------------------------------------- HO3D


@pytest.fixture(scope="module")
def ho3d_fuzz(tmp_path_factory):
    from pipelines.synth import synth_ho3d

    d = tmp_path_factory.mktemp("fuzz-ho3d")
    synth_ho3d(d / "root", sequences=1, frames=20, seed=0)
    root = d / "root"
    seq = sorted(p.name for p in (root / "train").iterdir())[0]
    metas = sorted((root / "train" / seq / "meta").glob("*.pkl"))
    valid = None
    for m in metas:
        with open(m, "rb") as fh:
            meta = pickle.load(fh)
        if meta.get("handPose") is not None:
            valid = (m, meta)
            break
    return root, seq, valid


def _read_ho3d(root, seq, path) -> None:
    fid = int(path.stem)
    try:
        out = read_ho3d_sequence(root, seq, [fid], split="train")
    except InputError as err:
        event(f"InputError {err.field}")
        return
    event("read")
    assert len(out) + out.n_unannotated == 1


def _dump(obj) -> bytes | None:
    try:
        return pickle.dumps(obj, protocol=2)
    except Exception:
        return None


@SETTINGS
@given(data=st.data())
def test_ho3d_reader_on_mutated_metas(ho3d_fuzz, data):
    import copy

    root, seq, (path, meta) = ho3d_fuzz
    blob = _dump(_mutate(copy.deepcopy(meta), data))
    if blob is not None:
        path.write_bytes(blob)
        _read_ho3d(root, seq, path)


@SETTINGS
@given(obj=values)
def test_ho3d_reader_on_random_structures(ho3d_fuzz, obj):
    root, seq, (path, _) = ho3d_fuzz
    blob = _dump(obj)
    if blob is not None:
        path.write_bytes(blob)
        _read_ho3d(root, seq, path)


@SETTINGS
@given(data=st.data())
def test_ho3d_reader_on_damaged_bytes(ho3d_fuzz, data):
    root, seq, (path, meta) = ho3d_fuzz
    blob = bytearray(pickle.dumps(meta, protocol=2))
    for _ in range(data.draw(st.integers(1, 6), label="flips")):
        i = data.draw(st.integers(0, len(blob) - 1), label="at")
        blob[i] = data.draw(st.integers(0, 255), label="byte")
    path.write_bytes(bytes(blob))
    try:
        read_meta(path)
    except InputError:
        return
    _read_ho3d(root, seq, path)
