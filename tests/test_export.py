"""`hoi export`: per-frame hand and object meshes, checked against plain zarr reads of the store."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import trimesh
import zarr
from click.testing import CliRunner

from cli import cli
from hoidata.errors import HoiError
from pipelines.export import export_sequence

M = np.array([-1.0, 1.0, 1.0])


def _raw(store, split: str, name: str, hand: str) -> dict:
    """The sequence-hand's arrays, read with plain zarr (no hoi code)."""
    g = zarr.open_group(str(store), mode="r")
    s = g[split]
    names = np.array([str(x) for x in s["sequences/name"][:]])
    hands = np.array([str(x) for x in s["sequences/hand"][:]])
    row = int(np.flatnonzero((names == name) & (hands == hand))[0])
    frames = np.flatnonzero(np.asarray(s["frame/sequence"][:]) == row)
    o = np.asarray(s["frame/object"][:])[frames]
    assert (o == o[0]).all()
    vo, fo = np.asarray(g["objects/mesh_vertex_offsets"][:]), np.asarray(g["objects/mesh_face_offsets"][:])

    def mesh(e):
        return (np.asarray(g["objects/mesh_vertices"][int(vo[e]):int(vo[e + 1])], np.float64),
                np.asarray(g["objects/mesh_faces"][int(fo[e]):int(fo[e + 1])], np.int64))

    obj_names = [str(x) for x in g["objects/names"][:]]
    mirrored = np.asarray(g["objects/mirrored"][:], bool)
    plain = next(e for e in range(len(obj_names)) if obj_names[e] == obj_names[o[0]] and not mirrored[e])
    return {"frames": frames, "verts": np.asarray(s["hand/verts"][:])[frames],
            "R": np.asarray(s["object/rotation"][:])[frames].astype(np.float64),
            "t": np.asarray(s["object/translation"][:])[frames].astype(np.float64),
            "source": np.asarray(s["frame/source_frame"][:])[frames], "entry": int(o[0]), "mesh": mesh(int(o[0])),
            "plain_entry": plain, "plain_mesh": mesh(plain), "object": obj_names[o[0]]}


def _pick(store, hand: str) -> tuple[str, str]:
    """(split, name) of the first sequence with only ``hand`` in its split, the test split first."""
    g = zarr.open_group(str(store), mode="r")
    for split in ("test", "val", "train"):
        hands = [str(x) for x in g[f"{split}/sequences/hand"][:]]
        names = [str(x) for x in g[f"{split}/sequences/name"][:]]
        for nm, h in zip(names, hands):
            if h == hand and names.count(nm) == 1:
                return split, nm
    pytest.skip(f"no {hand} hand in the store")


def _mano_faces() -> np.ndarray:
    """The synthetic MANO model's triangles, from its generator (not hoi's model loader)."""
    from hoidata.synth.hand_model import build_hand_arrays

    return np.asarray(build_hand_arrays("right", seed=0)["f"], np.int64)


def _load(path) -> trimesh.Trimesh:
    m = trimesh.load(str(path), process=False, force="mesh")
    assert isinstance(m, trimesh.Trimesh)
    return m


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    """Volume by the divergence theorem after closing every boundary loop with a fan around the
    mean of the boundary vertices (MANO's open wrist); positive for outward normals."""
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = set(map(tuple, e.tolist()))
    boundary = np.array([(a, b) for a, b in e.tolist() if (b, a) not in key], np.int64).reshape(-1, 2)
    if len(boundary):
        c = len(v)
        v = np.vstack([v, v[np.unique(boundary)].mean(axis=0)])
        f = np.vstack([f, np.column_stack([boundary[:, 1], boundary[:, 0], np.full(len(boundary), c)])])
    a, b, cc = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, cc)).sum() / 6.0)


def _check_export(out, raw, fmt, local, *, world_left=False, atol):
    hand_f = _mano_faces()[:, ::-1] if world_left else _mano_faces()
    obj_v, obj_f = raw["plain_mesh"] if world_left else raw["mesh"]
    for i in local:
        h = _load(out / f"hand_{i:05d}.{fmt}")
        want = raw["verts"][i] * M if world_left else raw["verts"][i]
        np.testing.assert_allclose(h.vertices, want, rtol=0, atol=atol)
        np.testing.assert_array_equal(h.faces, hand_f)
        assert _signed_volume(np.asarray(h.vertices), np.asarray(h.faces)) > 0  # outward normals
        o = _load(out / f"object_{i:05d}.{fmt}")
        R, t = raw["R"][i], raw["t"][i]
        if world_left:
            R, t = np.diag(M) @ R @ np.diag(M), t * M
        np.testing.assert_allclose(o.vertices, obj_v @ R + t, rtol=0, atol=atol)
        np.testing.assert_array_equal(o.faces, obj_f)
        assert _signed_volume(np.asarray(o.vertices), np.asarray(o.faces)) > 0


@pytest.mark.parametrize("fmt,atol", [("ply", 1e-6), ("obj", 2e-8)])
def test_export_matches_plain_zarr(store, tmp_path, fmt, atol):
    split, name = _pick(store, "right")
    raw = _raw(store, split, name, "right")
    n = len(raw["frames"])
    local = [0, n // 2, n - 1]
    out = tmp_path / "meshes"
    res = export_sequence(store, split=split, sequence=name, fmt=fmt, out=out, frames=local)
    _check_export(out, raw, fmt, local, atol=atol)
    assert sorted(os.listdir(out)) == sorted(["export.json"] + [f"{k}_{i:05d}.{fmt}" for i in local
                                                                for k in ("hand", "object")])
    rec = json.loads((out / "export.json").read_text())
    assert rec["complete"] and rec["hoi"] == "export" and rec["units"] == "m" and rec["format"] == fmt
    assert (rec["split"], rec["sequence"], rec["hand"], rec["view"], rec["world"]) == (split, name, "right", "clean", False)
    assert rec["frame_count"] == 3 and rec["frames"] == local
    assert rec["source_frames"] == [int(raw["source"][i]) for i in local]
    assert rec["split_frames"] == [int(raw["frames"][i]) for i in local]
    assert rec["store"] == os.path.abspath(store) and rec["hoi_version"] and rec["object"] == raw["object"]
    assert res["frame_count"] == 3 and res["path"] == str(out)


def test_left_hand_stored_and_world(store, tmp_path):
    split, name = _pick(store, "left")
    raw = _raw(store, split, name, "left")
    n = len(raw["frames"])
    local = [0, n - 1]
    export_sequence(store, split=split, sequence=name, hand="left", out=tmp_path / "stored", frames=local)
    _check_export(tmp_path / "stored", raw, "ply", local, atol=1e-6)  # mirrored entry, right-hand faces
    assert raw["entry"] != raw["plain_entry"]
    res = export_sequence(store, split=split, sequence=name, hand="left", world=True, out=tmp_path / "world",
                          frames=local)
    _check_export(tmp_path / "world", raw, "ply", local, world_left=True, atol=1e-6)
    assert res["world"] and res["object_entry"] == raw["plain_entry"]
    for i in local:  # the world export is the stored one x-negated, vertex for vertex
        for kind in ("hand", "object"):
            a = _load(tmp_path / "stored" / f"{kind}_{i:05d}.ply").vertices
            b = _load(tmp_path / "world" / f"{kind}_{i:05d}.ply").vertices
            np.testing.assert_allclose(b, a * M, rtol=0, atol=2e-6)


def test_a_right_hand_is_the_same_in_world(store, tmp_path):
    split, name = _pick(store, "right")
    for w in (False, True):
        export_sequence(store, split=split, sequence=name, world=w, out=tmp_path / str(w), frames=[1])
    for kind in ("hand", "object"):
        assert (tmp_path / "False" / f"{kind}_00001.ply").read_bytes() == (tmp_path / "True" / f"{kind}_00001.ply").read_bytes()


def test_overwrite_rules(store, tmp_path):
    split, name = _pick(store, "right")

    def run(out, **kw):
        return export_sequence(store, split=split, sequence=name, out=out, **kw)

    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    for ow in (False, True):
        with pytest.raises(HoiError, match="not a hoi export"):
            run(foreign, frames=[0], overwrite=ow)
    assert os.listdir(foreign) == ["notes.txt"]

    fake = tmp_path / "fake"
    fake.mkdir()
    (fake / "export.json").write_text('{"something": "else"}')
    with pytest.raises(HoiError, match="not a record of hoi export"):
        run(fake, frames=[0], overwrite=True)
    assert (fake / "export.json").read_text() == '{"something": "else"}'

    real = tmp_path / "real"
    real.mkdir()
    link = tmp_path / "link"
    link.symlink_to(real)
    for ow in (False, True):
        with pytest.raises(HoiError, match="symbolic link"):
            run(link, frames=[0], overwrite=ow)
    assert os.listdir(real) == []
    with pytest.raises(HoiError, match="inside the store"):
        run(store / "exported", frames=[0], overwrite=True)
    assert not (store / "exported").exists()
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(HoiError, match="existing file"):
        run(afile, frames=[0], overwrite=True)

    out = tmp_path / "out"
    run(out, frames=[0, 1, 2])
    (out / "notes.txt").write_text("mine")
    before = (out / "hand_00001.ply").read_bytes()
    with pytest.raises(HoiError, match="previous hoi export.*--overwrite"):
        run(out, frames=[1], fmt="obj")
    assert (out / "hand_00001.ply").read_bytes() == before and not (out / "hand_00001.obj").exists()
    with pytest.raises(HoiError, match="frames 0"):  # a bad read leaves the previous export as it was
        run(out, frames=[10 ** 6], overwrite=True)
    assert len(json.loads((out / "export.json").read_text())["files"]) == 6
    run(out, frames=[1], fmt="obj", overwrite=True)
    assert sorted(os.listdir(out)) == ["export.json", "hand_00001.obj", "notes.txt", "object_00001.obj"]
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "export.json").read_text())["files"] == ["hand_00001.obj", "object_00001.obj"]

    (out / "hand_00002.obj").write_text("the user's own file")  # not listed in the record
    with pytest.raises(HoiError, match="hand_00002.obj exists"):
        run(out, frames=[1, 2], fmt="obj", overwrite=True)
    assert (out / "hand_00002.obj").read_text() == "the user's own file" and (out / "hand_00001.obj").exists()

    empty = tmp_path / "empty"
    empty.mkdir()
    run(empty, frames=[0])
    assert (empty / "hand_00000.ply").exists()


def test_the_cli(store, tmp_path):
    split, name = _pick(store, "right")
    raw = _raw(store, split, name, "right")
    n = len(raw["frames"])
    runner = CliRunner()
    out = tmp_path / "cli"
    r = runner.invoke(cli, ["export", str(store), "--split", split, "--sequence", name, "--format", "ply",
                            "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == f"wrote {n} frames of {name} (right hand, view clean) as ply to {out}"
    assert len([f for f in os.listdir(out) if f.startswith("hand_")]) == n
    _check_export(out, raw, "ply", [n - 1], atol=1e-6)

    r = runner.invoke(cli, ["export", str(store), "--split", split, "--sequence", name, "--out", str(out)])
    assert r.exit_code != 0 and "--overwrite" in r.output and "Traceback" not in r.output
    r = runner.invoke(cli, ["export", str(store), "--split", split, "--sequence", name, "--out", str(out),
                            "--overwrite", "--frames", "0,2", "--world", "--format", "obj", "--quiet"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == f"wrote 2 frames of {name} (right hand, view clean, world frame) as obj to {out}"
    assert sorted(os.listdir(out)) == ["export.json", "hand_00000.obj", "hand_00002.obj", "object_00000.obj",
                                       "object_00002.obj"]
    _check_export(out, raw, "obj", [0, 2], atol=2e-8)

    for args, says in ((["--sequence", "s9/nope_1"], "nope_1"), (["--sequence", name, "--hand", "left"], "no left hand"),
                       (["--sequence", name, "--view", "predictions/none"], "predictions/none"),
                       (["--sequence", name, "--frames", "0,x"], "--frames"),
                       (["--sequence", name, "--frames", "99999"], "--frames")):
        r = runner.invoke(cli, ["export", str(store), "--split", split, *args, "--out", str(tmp_path / "bad")])
        assert r.exit_code != 0, (args, r.output)
        assert r.output.startswith("error:") and len(r.output.strip().splitlines()) == 1, r.output
        assert says in r.output and "Traceback" not in r.output
    assert not (tmp_path / "bad").exists()

    r = runner.invoke(cli, ["export", "--help"])
    assert r.exit_code == 0 and "MeshLab" in r.output and "Blender" in r.output and "hoi export" in r.output
