"""Generate the corpus of bad and hostile inputs (one folder per case) from hoi's synthetic generators.

    python tests/data/make_bad_corpus.py [OUT]        # default: tests/data/bad/

The reliability suite (``tests/reliability/test_bad_inputs.py``) builds the same corpus
in a temporary folder and runs each case's command on it: every case must fail with one
line on stderr that names the file and the field, no traceback, no input or existing
store changed and, for hostile pickles, no code run (their payload would create the
case's ``PWNED`` file). Sequence-level cases must also be skipped and listed with
``--skip-bad``.

Base inputs (``OUT/_base``): a 2-sequence synthetic GRAB root with its MANO files, a
2-sequence HO3D root, a small store with a perturbed view, and a 1-step tiny checkpoint.
A case folder holds a hard-linked copy of the base input it damages (damaged files are
written anew, never through the link), so the corpus costs little disk.
"""

from __future__ import annotations

import json
import os
import pickle
import shlex
import shutil
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

GRAB_FIRST = "root/grab/s1/camera_takepicture_1.npz"  # the first sequence prepare reads
GRAB_OPTS = ["--workers", "0", "--quiet", "--points", "200", "--window", "10", "--stride", "5"]


@dataclass
class Case:
    """One bad input: where it is, the command that must refuse it and what the message must name."""

    id: str
    group: str                 # GRAB, HO3D, MANO, store
    what: str                  # what is wrong, in a few words
    command: str               # the hoi command run, e.g. "prepare grab"
    file: str                  # path, relative to the case folder, the message must name
    field: str                 # the field the message must name (after the file)
    args: list = field(default_factory=list)  # hoi arguments; "{case}" is the case folder
    skip_bad: bool = False     # a sequence-level problem: --skip-bad skips and lists it
    hostile: bool = False      # a pickle whose payload would create {case}/PWNED

    def argv(self, case_dir: Path) -> list[str]:
        return [a.replace("{case}", str(case_dir)) for a in self.args]


class Hostile:
    """Unpickling this runs ``touch MARKER`` (through ``os.system``): the classic hostile pickle."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(self.marker)}",))


# --------------------------------------------------------------------------- base inputs


def build_base(base: Path) -> None:
    """The synthetic inputs every case starts from (written once)."""
    from pipelines.perturb import perturb_store
    from pipelines.prepare import PrepareParams, prepare_grab
    from pipelines.synth import synth_grab, synth_ho3d
    from hoidata.perturb import mode_sigmas

    base.mkdir(parents=True, exist_ok=True)
    synth_grab(base / "grab", subjects=1, sequences_per_subject=2, frames=240, seed=0)
    synth_ho3d(base / "ho3d", sequences=2, frames=40, seed=0)
    store = base / "store.zarr"
    prepare_grab(base / "grab", base / "grab" / "mano", store, workers=0,
                 params=PrepareParams(points=200, window=10, stride=5))
    perturb_store(store, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    from hstnet.train import TrainConfig, train

    train(TrainConfig(store=str(store), out=str(base / "run"), preset="tiny", steps=1, batch_size=2, val_every=1))


def _link_copy(src: Path, dst: Path) -> None:
    """Hard-linked copy of a folder (files are replaced, never written through, by the cases)."""
    shutil.copytree(src, dst, copy_function=os.link)


def _replace_bytes(path: Path, data: bytes) -> None:
    path.unlink()  # break the hard link first: the base file stays intact
    path.write_bytes(data)


def _npz_dict(path: Path) -> dict:
    d = np.load(path, allow_pickle=True)  # our own generated file, trusted
    return {k: d[k].item() if d[k].dtype == object else d[k] for k in d.files}


def _write_npz(path: Path, data: dict) -> None:
    from hoidata.synth.grab import write_npz

    path.unlink()
    write_npz(path, data)


def _edit_npz(dotted: str, fn: Callable, file: str = GRAB_FIRST):
    """A GRAB case builder: apply ``fn(container, last_key)`` at ``dotted`` in the first sequence file."""

    def build(case: Path):
        path = case / file
        data = _npz_dict(path)
        parts = dotted.split(".")
        cur = data
        for p in parts[:-1]:
            cur = cur[p]
        fn(cur, parts[-1])
        _write_npz(path, data)

    return build


def _drop(c, k):
    del c[k]


def _nan_at(frame: int, value=np.nan):
    def fn(c, k):
        a = np.array(c[k], dtype=np.float64)
        a[frame, 0] = value
        c[k] = a
    return fn


def _setter(value):
    def fn(c, k):
        c[k] = value(c[k]) if callable(value) else value
    return fn


# --------------------------------------------------------------------------- the cases


def _grab(id, what, dotted=None, fn=None, *, file=GRAB_FIRST, field=None, skip_bad=True, build=None,
          hostile=False) -> tuple[Case, Callable]:
    case = Case(id=id, group="GRAB", what=what, command="prepare grab", file=file, field=field,
                args=["prepare", "grab", "{case}/root", "--mano", "{case}/root/mano", "--out", "{case}/out.zarr"]
                + GRAB_OPTS, skip_bad=skip_bad, hostile=hostile)
    return case, build or _edit_npz(dotted, fn)


def _truncate(case: Path):
    p = case / GRAB_FIRST
    _replace_bytes(p, p.read_bytes()[:5000])


def _corrupt_member(case: Path):
    """Flip bytes inside the deflated 'rhand' member, keeping the zip directory intact."""
    import zipfile

    p = case / GRAB_FIRST
    data = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as zf:
        info = zf.getinfo("rhand.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 200
    for i in range(start, start + 64):
        data[i] ^= 0xFF
    _replace_bytes(p, bytes(data))


def _not_a_mesh(rel: str):
    def build(case: Path):
        _replace_bytes(case / "root" / rel, b"ply\nthis is not a mesh\n\x00\x01\x02")
    return build


def _unknown_object(case: Path):
    src = case / GRAB_FIRST
    data = _npz_dict(src)
    data["obj_name"] = np.array("spaceship")
    data["object"]["object_mesh"] = "tools/object_meshes/contact_meshes/spaceship.ply"
    src.unlink()
    from hoidata.synth.grab import write_npz

    write_npz(case / "root/grab/s1/spaceship_lift_1.npz", data)


def _hostile_member(case: Path):
    p = case / GRAB_FIRST
    data = _npz_dict(p)
    data["rhand"] = np.array(Hostile(str(case / "PWNED")), dtype=object)
    p.unlink()
    with open(p, "wb") as fh:  # np.savez pickles the object member (our write_npz would too)
        np.savez(fh, **data)


def _symlink_loop(case: Path):
    p = case / GRAB_FIRST
    p.unlink()
    p.symlink_to(p.name)  # grab/s1/x.npz -> x.npz: ELOOP when opened


def write_bomb_member(zf, name: str, header: bytes, n_zero: int, chunk: int = 1 << 20) -> None:
    """A deflated zip member: ``header`` then ``n_zero`` zero bytes, in ~1 s for 6 GB.

    Deflate compresses 1 MiB of zeros to ~1 kB (the most it can: ~1000x); after a full flush
    that block is the same for every chunk, so the zeros are never compressed: the block is
    written once per chunk while zipfile counts the size and the CRC of the real bytes.
    """
    import zlib
    import zipfile

    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    zero = bytes(chunk)
    co = zlib.compressobj(9, zlib.DEFLATED, -15)
    block = co.compress(zero) + co.flush(zlib.Z_FULL_FLUSH)

    class Deflater:  # stands in for zipfile's compressor: the zero chunk's block is known
        def __init__(self):
            self.real = zlib.compressobj(9, zlib.DEFLATED, -15)

        def compress(self, data):
            if data is zero:
                return block
            return self.real.compress(data) + self.real.flush(zlib.Z_FULL_FLUSH)

        def flush(self):
            return self.real.flush()

    with zf.open(info, "w", force_zip64=True) as fh:
        fh._compressor = Deflater()
        fh.write(header)
        left = n_zero
        while left >= chunk:
            fh.write(zero)
            left -= chunk
        if left:
            fh.write(bytes(left))


def zip_bomb(path: Path, member: str = "contact", declared: int = 6 * 10**9) -> None:
    """Replace ``member`` of the GRAB file ``path`` by ~6 MB of deflate that inflates to 6 GB:
    an int8 array of (n_frames, ...) zeros, as an .npy member; every other member as it was."""
    import io
    import zipfile

    data = _npz_dict(path)
    T = int(data["n_frames"])
    path.unlink()
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key, value in data.items():
            if key == member:
                buf = io.BytesIO()
                np.lib.format.write_array_header_1_0(
                    buf, {"descr": "|i1", "fortran_order": False, "shape": (T, declared // T)})
                write_bomb_member(zf, f"{key}.npy", buf.getvalue(), declared // T * T)
            else:
                with zf.open(f"{key}.npy", "w", force_zip64=True) as fh:
                    np.lib.format.write_array(fh, np.asanyarray(value), allow_pickle=True)


def grab_cases() -> list[tuple[Case, Callable]]:
    T = 240
    return [
        _grab("grab-truncated", "npz cut to 5 kB", build=_truncate, field="npz archive"),
        _grab("grab-corrupt-member", "bytes of one member flipped", build=_corrupt_member, field="rhand"),
        _grab("grab-missing-key", "top-level key rhand missing", "rhand", _drop, field="rhand"),
        _grab("grab-missing-params", "rhand.params missing", "rhand.params", _drop, field="rhand.params"),
        _grab("grab-missing-transl", "rhand.params.transl missing", "rhand.params.transl", _drop,
              field="rhand.params.transl"),
        _grab("grab-missing-n-frames", "n_frames missing", "n_frames", _drop, field="n_frames"),
        _grab("grab-missing-contact", "contact.object missing", "contact.object", _drop, field="contact.object"),
        _grab("grab-missing-mesh-key", "object.object_mesh missing", "object.object_mesh", _drop,
              field="object.object_mesh"),
        _grab("grab-shape-pose", "hand_pose (T, 12) instead of (T, 24)", "rhand.params.hand_pose",
              _setter(lambda a: a[:, :12]), field="rhand.params.hand_pose"),
        _grab("grab-shape-frames", "object transl one frame short", "object.params.transl",
              _setter(lambda a: a[:-1]), field="object.params.transl"),
        _grab("grab-shape-contact", "contact.object 1-D", "contact.object", _setter(lambda a: a[:, 0]),
              field="contact.object"),
        _grab("grab-dtype-str", "transl holds strings", "lhand.params.transl",
              _setter(lambda a: a.astype(str)), field="lhand.params.transl"),
        _grab("grab-dtype-object", "hand_pose holds Python objects", "rhand.params.hand_pose",
              _setter(lambda a: np.array([{"x": 1}] * len(a), dtype=object)), field="rhand.params.hand_pose"),
        _grab("grab-dtype-framerate", "framerate is a string", "framerate", _setter(np.array("fast")),
              field="framerate"),
        _grab("grab-dtype-n-frames", "n_frames is a dict", "n_frames", _setter({"n": 240}), field="n_frames"),
        _grab("grab-nan-transl", "NaN in rhand.params.transl", "rhand.params.transl", _nan_at(3),
              field="rhand.params.transl"),
        _grab("grab-inf-orient", "inf in lhand.params.global_orient", "lhand.params.global_orient",
              _nan_at(7, np.inf), field="lhand.params.global_orient"),
        _grab("grab-nan-object", "NaN in object.params.transl", "object.params.transl", _nan_at(0),
              field="object.params.transl"),
        _grab("grab-nan-contact", "NaN in the float contact labels", "contact.object",
              _setter(lambda a: np.where(np.arange(a.shape[1]) == 5, np.nan, a.astype(np.float64))),
              field="contact.object"),
        _grab("grab-f32-overflow-transl", "rhand.params.transl 1e39 (finite, beyond float32)", "rhand.params.transl",
              _nan_at(3, 1e39), field="rhand.params.transl"),
        _grab("grab-f32-overflow-pose", "lhand.params.hand_pose 1e39 (finite, beyond float32)",
              "lhand.params.hand_pose", _nan_at(7, -1e39), field="lhand.params.hand_pose"),
        _grab("grab-absurd-transl", "rhand.params.transl moved by 1e5 m", "rhand.params.transl",
              _setter(lambda a: np.asarray(a, np.float64) + 1e5), field="rhand.params.transl"),
        _grab("grab-absurd-object", "object.params.transl moved by 1e5 m", "object.params.transl",
              _setter(lambda a: np.asarray(a, np.float64) + 1e5), field="object.params.transl"),
        _grab("grab-zero-frames", "zero frames", "n_frames", _setter(np.array(0)), field="n_frames"),
        _grab("grab-vtemp-missing", "vtemp names a file that does not exist", "rhand.vtemp",
              _setter("tools/subject_meshes/male/nobody_rhand.ply"), field="rhand.vtemp"),
        _grab("grab-vtemp-escape", "vtemp ../../etc/passwd", "rhand.vtemp", _setter("../../../../etc/passwd"),
              field="rhand.vtemp"),
        _grab("grab-vtemp-absolute", "vtemp /etc/passwd", "lhand.vtemp", _setter("/etc/passwd"),
              field="lhand.vtemp"),
        _grab("grab-mesh-missing", "object_mesh names a file that does not exist", "object.object_mesh",
              _setter("tools/object_meshes/contact_meshes/nothing.ply"), field="object.object_mesh"),
        _grab("grab-mesh-escape", "object_mesh ../../etc", "object.object_mesh", _setter("../../etc"),
              field="object.object_mesh"),
        _grab("grab-vtemp-not-a-mesh", "the subject's hand mesh is not a mesh",
              build=_not_a_mesh("tools/subject_meshes/male/s1_rhand.ply"),
              file="root/tools/subject_meshes/male/s1_rhand.ply", field="rhand.vtemp"),
        _grab("grab-object-mesh-not-a-mesh", "the contact mesh is not a mesh",
              build=_not_a_mesh("tools/object_meshes/contact_meshes/camera.ply"),
              file="root/tools/object_meshes/contact_meshes/camera.ply", field="object mesh", skip_bad=False),
        _grab("grab-unknown-object", "object 'spaceship' (no contact mesh), default split", build=_unknown_object,
              file="root/grab/s1/spaceship_lift_1.npz", field="obj_name", skip_bad=False),
        _grab("grab-obj-name-mismatch", "obj_name differs from the file name", "obj_name", _setter(np.array("mug")),
              field="obj_name"),
        _grab("grab-zip-bomb", "a 6 MB member that inflates to 6 GB (zip bomb)",
              build=lambda case: zip_bomb(case / GRAB_FIRST), field="contact"),
        _grab("grab-npz-symlink-loop", "the sequence file is a symbolic link to itself",
              build=_symlink_loop, field="symbolic link loop"),
        _grab("grab-hostile-member", "a member pickle that runs os.system", build=_hostile_member,
              field="pickled global posix.system", hostile=True),
    ]


# -- HO3D

HO3D_ARGS = ["prepare", "ho3d", "{case}/ho3d", "--mano", "{case}/ho3d/mano", "--models", "{case}/ho3d/models",
             "--out", "{case}/out.zarr", "--workers", "0", "--quiet", "--points", "200", "--window", "10",
             "--stride", "5"]
HO3D_META = "ho3d/train/SB10/meta/0005.pkl"
HO3D_MODEL = "ho3d/models/021_bleach_cleanser/textured_simple.obj"  # SB10's object


def _edit_meta(fn: Callable, rel: str = HO3D_META):
    def build(case: Path):
        p = case / rel
        with open(p, "rb") as fh:
            meta = pickle.load(fh)  # our own generated file, trusted
        out = fn(meta, case)
        _replace_bytes(p, out if isinstance(out, bytes) else pickle.dumps(meta, protocol=2))
    return build


def _ho3d(id, what, build, *, field, file=HO3D_META, skip_bad=True, hostile=False) -> tuple[Case, Callable]:
    return Case(id=id, group="HO3D", what=what, command="prepare ho3d", file=file, field=field, args=list(HO3D_ARGS),
                skip_bad=skip_bad, hostile=hostile), build


def _missing_listed(case: Path):
    p = case / "ho3d/train.txt"
    _replace_bytes(p, p.read_bytes() + b"SB10/0999\n")


def ho3d_cases() -> list[tuple[Case, Callable]]:
    def setkey(key, value):
        def fn(meta, case):
            meta[key] = value(meta[key]) if callable(value) else value
        return fn

    return [
        _ho3d("ho3d-foreign-class", "a meta pickle that runs os.system",
              _edit_meta(lambda m, case: pickle.dumps(Hostile(str(case / "PWNED")), protocol=2)),
              field="pickled global posix.system", hostile=True),
        _ho3d("ho3d-foreign-value", "a meta dict holding a foreign object",
              _edit_meta(lambda m, case: m.update(objName=Hostile(str(case / "PWNED"))) or None),
              field="pickled global posix.system", hostile=True),
        _ho3d("ho3d-missing-frame", "train.txt lists a frame whose meta does not exist", _missing_listed,
              file="ho3d/train.txt", field="line", skip_bad=False),
        _ho3d("ho3d-objrot-shape", "objRot (3, 3) instead of (3, 1)", _edit_meta(setkey("objRot", np.eye(3))),
              field="objRot"),
        _ho3d("ho3d-handpose-nan", "NaN in handPose", _edit_meta(setkey("handPose", lambda a: a * np.nan)),
              field="handPose"),
        _ho3d("ho3d-handpose-str", "handPose is a string", _edit_meta(setkey("handPose", "flat")), field="handPose"),
        _ho3d("ho3d-handtrans-absurd", "handTrans moved by 1e5 m",
              _edit_meta(setkey("handTrans", lambda a: np.asarray(a, np.float64) + 1e5)), field="handTrans"),
        _ho3d("ho3d-objtrans-f32-overflow", "objTrans 1e39 (finite, beyond float32)",
              _edit_meta(setkey("objTrans", lambda a: np.asarray(a, np.float64) * 0 + 1e39)), field="objTrans"),
        _ho3d("ho3d-objname-escape", "objName ../../etc", _edit_meta(setkey("objName", "../../etc")),
              field="objName"),
        _ho3d("ho3d-meta-not-dict", "the meta pickle holds a list", _edit_meta(lambda m, case: pickle.dumps([1, 2])),
              field="pickle"),
        _ho3d("ho3d-model-missing", "the YCB model an objName names is missing",
              lambda case: (case / HO3D_MODEL).unlink(), file=HO3D_MODEL, field="YCB model", skip_bad=False),
        _ho3d("ho3d-model-not-a-mesh", "the YCB model is not a mesh",
              lambda case: _replace_bytes(case / HO3D_MODEL, b"v 0 0\nf 1 2 x\n"), file=HO3D_MODEL,
              field="YCB model", skip_bad=False),
        _ho3d("ho3d-meta-huge", "a 5.6 MB meta pickle (HO3D's are kB)",
              _edit_meta(lambda m, case: pickle.dumps({**m, "pad": np.zeros(700_000)}, protocol=2)), field="pickle"),
        _ho3d("ho3d-meta-truncated", "meta pickle cut in half",
              _edit_meta(lambda m, case: pickle.dumps(m, protocol=2)[:200]), field="pickle"),
    ]


# -- MANO


def _mano_case(id, what, mutate=None, *, field, raw=None, hostile=False) -> tuple[Case, Callable]:
    def build(case: Path):
        from hoidata.synth.hand_model import build_hand_arrays
        from hoidata.synth.mano_file import dumps_mano

        case.mkdir(parents=True, exist_ok=True)
        if raw is not None:
            data = raw(case)
        else:
            arrays = build_hand_arrays("right", seed=0)
            mutate(arrays)
            data = dumps_mano(arrays)
        (case / "MANO_RIGHT.pkl").write_bytes(data)

    return Case(id=id, group="MANO", what=what, command="mano", file="MANO_RIGHT.pkl", field=field,
                args=["mano", "{case}/MANO_RIGHT.pkl"], hostile=hostile), build


def mano_cases() -> list[tuple[Case, Callable]]:
    def pop(key):
        return lambda a: a.pop(key)

    def reshape(key, fn):
        def m(a):
            a[key] = fn(np.asarray(a[key]))
        return m

    return [
        _mano_case("mano-missing-key", "no v_template", pop("v_template"), field="v_template"),
        _mano_case("mano-wrong-keys", "a dict of other keys", None, field="v_template",
                   raw=lambda case: pickle.dumps({"vertices": np.zeros((778, 3)), "faces": np.zeros((1538, 3))},
                                                 protocol=2)),
        _mano_case("mano-shape-faces", "f (1538, 4)", reshape("f", lambda f: np.concatenate([f, f[:, :1]], 1)),
                   field="f"),
        _mano_case("mano-shape-posedirs", "posedirs (778, 3, 100)", reshape("posedirs", lambda p: p[:, :, :100]),
                   field="posedirs"),
        _mano_case("mano-nan-weights", "NaN in weights", reshape("weights", lambda w: w * np.nan), field="weights"),
        _mano_case("mano-faces-range", "face indices past the vertices", reshape("f", lambda f: f + 778),
                   field="f"),
        _mano_case("mano-foreign-class", "a pickle that runs os.system", None, field="pickled global posix.system",
                   raw=lambda case: pickle.dumps({"v_template": Hostile(str(case / "PWNED"))}, protocol=2),
                   hostile=True),
        _mano_case("mano-not-a-pickle", "a text file", None, field="pickle",
                   raw=lambda case: b"MANO model, honest\n"),
    ]


# -- stores and checkpoints


def _store_case(id, what, args, *, file, field, damage=None, hostile=False, checkpoint=None,
                command=None) -> tuple[Case, Callable]:
    def build(case: Path, base: Path = None):
        shutil.copytree(base / "store.zarr", case / "store.zarr")
        for suffix in (".hoi-ledger.json",):
            assert not (case / f"store.zarr{suffix}").exists()
        if checkpoint is not None:
            checkpoint(case, base)
        if damage is not None:
            damage(case / "store.zarr")

    return Case(id=id, group="store", what=what, command=command or args[0], file=file, field=field,
                args=args, hostile=hostile), build


def _set_schema(store: Path):
    import zarr

    g = zarr.open_group(str(store), mode="r+", use_consolidated=False)
    a = dict(g.attrs["hoi"])
    a["schema"] = 2
    g.attrs["hoi"] = a
    zarr.consolidate_metadata(str(store))


def _drop_array(rel: str):
    def damage(store: Path):
        shutil.rmtree(store / rel)
    return damage


def _ckpt(edit: Callable):
    def make(case: Path, base: Path):
        import torch

        ck = torch.load(base / "run" / "best.pt", map_location="cpu", weights_only=True)
        out = edit(ck, case)
        torch.save(out if out is not None else ck, case / "model.ckpt")
    return make


def _ckpt_bytes(data: Callable):
    def make(case: Path, base: Path):
        (case / "model.ckpt").write_bytes(data(case))
    return make


def _other_preset(ck, case):
    from hstnet.registry import build_model

    model, cfg = build_model("hstnet", {"preset": "small", "feature_dim": 3, "window": 10}, ck["template"])
    ck["model"] = model.state_dict()  # small's weights under tiny's config


def _run_of_other_preset(case: Path, base: Path):
    """The base run, as if started on this case's store (so only the preset differs)."""
    import torch

    shutil.copytree(base / "run", case / "run")
    for name in ("last.pt", "best.pt"):
        ck = torch.load(case / "run" / name, map_location="cpu", weights_only=True)
        ck["train_config"]["store"] = str(case / "store.zarr")
        torch.save(ck, case / "run" / name)


def store_cases() -> list[tuple[Case, Callable]]:
    S = "{case}/store.zarr"
    refine = ["refine", S, "--checkpoint", "{case}/model.ckpt", "--view", "perturbed/balanced", "--split", "test",
              "--name", "x", "--no-post-opt", "--quiet"]
    train = ["train", S, "--view", "perturbed/balanced", "--out", "{case}/run", "--preset", "tiny", "--steps", "1",
             "--batch-size", "2", "--quiet"]
    return [
        _store_case("store-schema-inspect", "root attrs say schema 2", ["inspect", S], file="store.zarr",
                    field="hoi.schema", damage=_set_schema),
        _store_case("store-schema-train", "root attrs say schema 2", train, file="store.zarr", field="hoi.schema",
                    damage=_set_schema),
        _store_case("store-missing-array-train", "train/hand/verts deleted", train, file="store.zarr",
                    field="train/hand/verts", damage=_drop_array("train/hand/verts")),
        _store_case("store-missing-array-perturb", "test/hand/params/transl deleted",
                    ["perturb", S, "--mode", "pose", "--workers", "0", "--quiet"], file="store.zarr",
                    field="test/hand/params/transl", damage=_drop_array("test/hand/params/transl")),
        _store_case("store-missing-view-array", "a view's hand/verts deleted",
                    ["eval", S, "--view", "perturbed/balanced", "--quiet"], file="store.zarr",
                    field="perturbed/balanced/hand/verts", damage=_drop_array("test/perturbed/balanced/hand/verts")),
        _store_case("store-no-such-view-train", "--view perturbed/nope",
                    [a if a != "perturbed/balanced" else "perturbed/nope" for a in train], file="store.zarr",
                    field="view 'perturbed/nope'"),
        _store_case("store-no-such-view-eval", "--view perturbed/nope", ["eval", S, "--view", "perturbed/nope",
                                                                          "--quiet"],
                    file="store.zarr", field="view 'perturbed/nope'"),
        _store_case("store-bad-view-name", "--view hands", [a if a != "perturbed/balanced" else "hands" for a in train],
                    file="store.zarr", field="view 'hands'"),
        _store_case("store-not-a-store", "a folder that is not a store", ["inspect", "{case}/store.zarr/train/hand"],
                    file="store.zarr/train/hand", field="hoi"),
        _store_case("ckpt-other-model", "checkpoint of a model that is not registered", refine, file="model.ckpt",
                    field="model_name", checkpoint=_ckpt(lambda ck, case: ck.update(model_name="othernet")),
                    command="refine"),
        _store_case("ckpt-other-preset", "small's weights under tiny's config", refine, file="model.ckpt",
                    field="'model'", checkpoint=_ckpt(_other_preset), command="refine"),
        _store_case("ckpt-missing-field", "a torch file without model_config", refine, file="model.ckpt",
                    field="model_config", checkpoint=_ckpt(lambda ck, case: ck.pop("model_config") and None),
                    command="refine"),
        _store_case("ckpt-huge-config", "model_config asks for d_model 16384 (a 17 GB model)", refine,
                    file="model.ckpt", field="model_config", command="refine",
                    checkpoint=_ckpt(lambda ck, case: ck["model_config"].update(d_model=16384))),
        _store_case("ckpt-nan-config", "model_config scale NaN (predicts NaN)", refine, file="model.ckpt",
                    field="model_config", command="refine",
                    checkpoint=_ckpt(lambda ck, case: ck["model_config"].update(scale=float("nan")))),
        _store_case("ckpt-not-torch", "a text file", refine, file="model.ckpt", field="checkpoint",
                    checkpoint=_ckpt_bytes(lambda case: b"not a checkpoint\n"), command="refine"),
        _store_case("ckpt-hostile", "a checkpoint pickle that runs os.system", refine, file="model.ckpt",
                    field="posix.system", hostile=True, command="refine",
                    checkpoint=_ckpt(lambda ck, case: {**ck, "extra": Hostile(str(case / "PWNED"))})),
        _store_case("ckpt-resume-other-preset", "train --resume with another preset than the run's",
                    [a if a != "tiny" else "small" for a in train] + ["--resume"], file="run/last.pt",
                    field="train_config", checkpoint=_run_of_other_preset),
    ]


# --------------------------------------------------------------------------- build


def all_cases() -> list[tuple[Case, Callable]]:
    return grab_cases() + ho3d_cases() + mano_cases() + store_cases()


def build(out: str | os.PathLike) -> list[Case]:
    """Write the corpus under ``out`` (base inputs, then one folder per case); returns the cases."""
    out = Path(out)
    base = out / "_base"
    if not (base / "run" / "best.pt").exists():
        build_base(base)
    cases = []
    for case, fn in all_cases():
        d = out / case.id
        if d.exists():
            shutil.rmtree(d)
        if case.group == "GRAB":
            d.mkdir(parents=True)
            _link_copy(base / "grab", d / "root")
            fn(d)
        elif case.group == "HO3D":
            d.mkdir(parents=True)
            _link_copy(base / "ho3d", d / "ho3d")
            fn(d)
        elif case.group == "MANO":
            fn(d)
        else:
            d.mkdir(parents=True)
            fn(d, base)
        cases.append(case)
    (out / "cases.json").write_text(json.dumps([asdict(c) for c in cases], indent=1) + "\n")
    return cases


if __name__ == "__main__":  # pragma: no cover
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent / "bad"
    built = build(target)
    print(f"wrote {len(built)} cases under {target}")
