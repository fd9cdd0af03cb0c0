"""`hoi prepare grab` against independent computations on the synthetic dataset."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from click.testing import CliRunner
from scipy.spatial.transform import Rotation

from cli import cli
from hoidata.errors import StoreError
from hoidata.validate import validate_store
from pipelines.ledger import inject_failure
from pipelines.prepare import prepare_grab

from helpers import LEFT_LABELS, RIGHT_LABELS, WRIST, raw_sequence, smplx_forward, tree_digest



def test_store_is_valid_and_has_every_split(store):
    assert validate_store(store) == []
    g = zarr.open_group(str(store), mode="r")
    attrs = g.attrs["hoi"]
    assert attrs["schema"] == 1 and attrs["complete"] is True and attrs["dataset"] == "synthetic"
    assert attrs["fps"] == 30.0 and len(attrs["mano"]["right"]) == 64
    assert attrs["prepare"]["step"] == 4 and attrs["prepare"]["max_distance"] == 0.15
    for split in ("train", "val", "test"):
        assert g[split]["hand/verts"].shape[0] > 0, split
        assert g[split]["windows/start"].shape[0] > 0, split
        arr = g[split]["hand/verts"]
        assert tuple(arr.metadata.dimension_names) == ("frame", "vertex", "xyz")
        assert arr.attrs["units"] == "m" and arr.attrs["description"]


def test_vertices_equal_a_direct_smplx_forward(store, grab_root, smplx_layers):
    g = zarr.open_group(str(store), mode="r")
    checked = {"right": 0, "left": 0}
    for split in ("train", "val", "test"):
        sg = g[split]
        names = sg["sequences/name"][:]
        hands = sg["sequences/hand"][:]
        seq = sg["frame/sequence"][:]
        sf = sg["frame/source_frame"][:]
        for row in range(len(names)):
            frames = np.flatnonzero(seq == row)[::7]
            raw = raw_sequence(grab_root, names[row])
            key = "rhand" if hands[row] == "right" else "lhand"
            p = raw[key]["params"]
            s = sf[frames]
            v, j = smplx_forward(smplx_layers[hands[row]], grab_root / raw[key]["vtemp"],
                                 p["global_orient"][s], p["hand_pose"][s], p["transl"][s])
            if hands[row] == "left":
                v, j = v * [-1, 1, 1], j * [-1, 1, 1]
            np.testing.assert_allclose(sg["hand/verts"].get_orthogonal_selection((frames,)), v, atol=2e-5)
            np.testing.assert_allclose(sg["hand/joints"].get_orthogonal_selection((frames,)), j, atol=2e-5)
            np.testing.assert_allclose(sg["hand/params/hand_pose"].get_orthogonal_selection((frames,)),
                                       p["hand_pose"][s])
            checked[hands[row]] += 1
    assert checked["right"] > 0 and checked["left"] > 0


def test_object_pose_follows_grab_convention(store, grab_root):
    """Stored points posed by the store formula == GRAB's world = local @ R + t on the mesh samples."""
    g = zarr.open_group(str(store), mode="r")
    pts = g["objects/points"][:]
    names = g["objects/names"][:]
    for split in ("train", "test"):
        sg = g[split]
        for f in np.linspace(0, sg["frame/source_frame"].shape[0] - 1, 9).astype(int):
            row = sg["frame/sequence"][f]
            raw = raw_sequence(grab_root, sg["sequences/name"][row])
            s = sg["frame/source_frame"][f]
            R = Rotation.from_rotvec(raw["object"]["params"]["global_orient"][s]).as_matrix()
            t = raw["object"]["params"]["transl"][s]
            o = sg["frame/object"][f]
            assert names[o] == sg["sequences/object_name"][row]
            local = pts[o].astype(np.float64)
            if sg["frame/is_left"][f]:
                local_unmirrored = local * [-1, 1, 1]
                want = (local_unmirrored @ R + t) * [-1, 1, 1]
            else:
                want = local @ R + t
            got = local @ sg["object/rotation"][f].astype(np.float64) + sg["object/translation"][f]
            np.testing.assert_allclose(got, want, atol=2e-6)
    # the samples lie on the object's mesh surface (in its local frame)
    import trimesh

    mesh = trimesh.load(grab_root / "tools/object_meshes/contact_meshes" / f"{names[0]}.ply", process=False)
    _, dist, _ = trimesh.proximity.closest_point(mesh, pts[0][:200].astype(np.float64))
    assert dist.max() < 1e-6


def expected_frames(grab_root, store_group, smplx_layers, name, hand, step=4, max_d=0.15, window=30):
    """The protocol re-implemented independently: which source frames should be kept."""
    raw = raw_sequence(grab_root, name)
    T = int(raw["n_frames"])
    frames = np.arange(0, T, step)
    other = LEFT_LABELS if hand == "right" else RIGHT_LABELS
    touch = np.isin(raw["contact"]["object"][frames], other).any(axis=1)
    frames = frames[~touch]
    key = "rhand" if hand == "right" else "lhand"
    p = raw[key]["params"]
    v, _ = smplx_forward(smplx_layers[hand], grab_root / raw[key]["vtemp"], p["global_orient"][frames],
                         p["hand_pose"][frames], p["transl"][frames])
    R = Rotation.from_rotvec(raw["object"]["params"]["global_orient"][frames]).as_matrix()
    t = raw["object"]["params"]["transl"][frames]
    names = list(store_group["objects/names"][:])
    mirrored = store_group["objects/mirrored"][:]
    o = [i for i in range(len(names)) if names[i] == raw["obj_name"] and not mirrored[i]][0]
    pts = store_group["objects/points"][o].astype(np.float64)
    # distances are mirror-invariant: the unmirrored hand against the unmirrored object
    world = np.einsum("pi,nij->npj", pts, R) + t[:, None]
    wrist = v[:, WRIST].mean(axis=1)
    d = np.sqrt(((world - wrist[:, None]) ** 2).sum(-1)).min(axis=1)
    frames = frames[d <= max_d]
    keep = []
    run = [frames[0]] if len(frames) else []
    for a, b in zip(frames[:-1], frames[1:]):
        if b - a == step:
            run.append(b)
        else:
            if len(run) >= window:
                keep += run
            run = [b]
    if len(run) >= window:
        keep += run
    return np.array(keep, int)


def test_kept_frames_follow_the_rules(store, grab_root, smplx_layers):
    g = zarr.open_group(str(store), mode="r")
    seen = 0
    for split in ("train", "val", "test"):
        sg = g[split]
        names, hands = sg["sequences/name"][:], sg["sequences/hand"][:]
        seq, sf = sg["frame/sequence"][:], sg["frame/source_frame"][:]
        for row in range(len(names)):
            want = expected_frames(grab_root, g, smplx_layers, names[row], hands[row])
            np.testing.assert_array_equal(sf[seq == row], want, err_msg=f"{names[row]} {hands[row]}")
            seen += 1
    # sequences whose hand kept no frame are not rows; check one such hand has none expected
    assert seen >= 6


def test_features_equal_brute_force_nearest(store):
    g = zarr.open_group(str(store), mode="r")
    sg = g["train"]
    pts = g["objects/points"][:].astype(np.float64)
    for f in (0, sg["hand/verts"].shape[0] // 2, sg["hand/verts"].shape[0] - 1):
        o = sg["frame/object"][f]
        world = pts[o] @ sg["object/rotation"][f].astype(np.float64) + sg["object/translation"][f]
        h = sg["hand/verts"][f].astype(np.float64)
        d = np.linalg.norm(h[:, None] - world[None], axis=-1)
        nearest = d.argmin(axis=1)
        np.testing.assert_allclose(np.linalg.norm(sg["features/closest_offset"][f], axis=1), d.min(axis=1),
                                   atol=1e-6)
        np.testing.assert_allclose(sg["features/closest_offset"][f], world[nearest] - h, atol=1e-6)


def test_windows_inside_clips_and_clips_in_sequences(store):
    g = zarr.open_group(str(store), mode="r")
    for split in ("train", "val", "test"):
        sg = g[split]
        cs, cl, ws = sg["clips/start"][:], sg["clips/length"][:], sg["windows/start"][:]
        seq, sf = sg["frame/sequence"][:], sg["frame/source_frame"][:]
        assert sg["windows/start"].attrs["length"] == 30 and sg["windows/start"].attrs["stride"] == 15
        for w in ws:
            inside = [(a, n) for a, n in zip(cs, cl) if a <= w and w + 30 <= a + n]
            assert len(inside) == 1
        for a, n in zip(cs, cl):
            assert n >= 30 and len(set(seq[a:a + n])) == 1 and np.all(np.diff(sf[a:a + n]) == 4)
        assert sum(cl) == sg["hand/verts"].shape[0]  # only frames inside clips are stored


def test_resume_after_a_crash_gives_the_same_bytes(store, grab_root, mano_dir, tmp_path):
    out = tmp_path / "crashed.zarr"
    with inject_failure(after=5), pytest.raises(RuntimeError, match="injected"):
        prepare_grab(grab_root, mano_dir, out, workers=0)
    with pytest.raises(StoreError, match="hoi.complete|incomplete"):
        from hoidata.store import open_group

        open_group(out)
    with pytest.raises(StoreError, match="--resume"):
        prepare_grab(grab_root, mano_dir, out, workers=0)
    prepare_grab(grab_root, mano_dir, out, workers=0, resume=True)
    a, b = tree_digest(store), tree_digest(out)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_complete_store_is_not_overwritten_silently(store, grab_root, mano_dir):
    before = tree_digest(store)
    with pytest.raises(StoreError, match="--overwrite"):
        prepare_grab(grab_root, mano_dir, store, workers=0)
    assert tree_digest(store) == before


def test_two_local_workers_give_the_same_store(store, grab_root, mano_dir, tmp_path):
    out = tmp_path / "two.zarr"
    prepare_grab(grab_root, mano_dir, out, workers=2)
    assert tree_digest(out) == tree_digest(store)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_external_dask_scheduler_gives_the_same_store(store, grab_root, mano_dir, tmp_path):
    port = _free_port()
    bindir = Path(sys.executable).parent
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]), OMP_NUM_THREADS="1")
    sched = subprocess.Popen([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        addr = f"tcp://127.0.0.1:{port}"
        worker = subprocess.Popen([str(bindir / "dask"), "worker", addr, "--nthreads", "1", "--nworkers", "1",
                                   "--no-dashboard", "--host", "127.0.0.1"], env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        from distributed import Client

        deadline = time.time() + 60
        while True:  # wait for the worker to register
            try:
                with Client(addr, timeout="5s") as c:
                    if c.scheduler_info()["workers"]:
                        break
            except OSError:
                pass
            assert time.time() < deadline, "dask worker did not start"
            time.sleep(0.5)
        out = tmp_path / "sched.zarr"
        result = CliRunner().invoke(cli, ["prepare", "grab", str(grab_root), "--mano", str(mano_dir), "--out",
                                          str(out), "--scheduler", addr, "--quiet"])
        assert result.exit_code == 0, result.output
        assert tree_digest(out) == tree_digest(store)
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)


def test_cli_prepare_inspect_validate(grab_root, mano_dir, tmp_path):
    out = tmp_path / "cli.zarr"
    runner = CliRunner()
    r = runner.invoke(cli, ["prepare", "grab", str(grab_root / "grab"), "--mano", str(mano_dir / "MANO_RIGHT.pkl"),
                            "--out", str(out), "--workers", "0", "--hands", "right", "--subjects", "s1"])
    assert r.exit_code == 0, r.output
    assert "(given as root/grab)" in r.output
    info = json.loads(runner.invoke(cli, ["inspect", str(out), "--json"]).output)
    assert info["complete"] and info["prepare"]["hands"] == "right" and info["prepare"]["subjects"] == ["s1"]
    assert sum(d["left_frames"] for d in info["splits"].values()) == 0
    assert runner.invoke(cli, ["validate", str(out)]).exit_code == 0


def test_validate_catches_a_truncated_chunk(store, tmp_path):
    copy = tmp_path / "damaged.zarr"
    shutil.copytree(store, copy)
    chunk = sorted((copy / "train" / "hand" / "verts" / "c").rglob("*"))
    chunk = [c for c in chunk if c.is_file()][0]
    chunk.write_bytes(chunk.read_bytes()[: len(chunk.read_bytes()) // 2])
    r = CliRunner().invoke(cli, ["validate", str(copy)])
    assert r.exit_code == 1 and "train/hand/verts" in r.output


@pytest.mark.parametrize("damage, field", [
    ("drop:rhand", "rhand"),
    ("nan:rhand.params.transl", "rhand.params.transl"),
    ("shape:object.params.global_orient", "object.params.global_orient"),
    ("escape:rhand.vtemp", "rhand.vtemp"),
    ("truncate", None),
])
def test_bad_sequence_files(grab_root, mano_dir, tmp_path, damage, field):
    root = tmp_path / "bad-root"
    shutil.copytree(grab_root, root)
    victim = sorted((root / "grab" / "s1").glob("*.npz"))[0]
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:200])
    else:
        d = dict(np.load(victim, allow_pickle=True))
        data = {k: d[k].item() if d[k].dtype == object else d[k] for k in d}
        kind, path = damage.split(":")
        parts = path.split(".")
        if kind == "drop":
            data.pop(parts[0])
        else:
            cur = data
            for p in parts[:-1]:
                cur = cur[p]
            if kind == "nan":
                cur[parts[-1]] = cur[parts[-1]].copy()
                cur[parts[-1]][3] = np.nan
            elif kind == "shape":
                cur[parts[-1]] = cur[parts[-1]][:, :2]
            elif kind == "escape":
                cur[parts[-1]] = "../../../etc/passwd"
        np.savez(victim, **{k: np.array(v, dtype=object) if isinstance(v, (dict, str)) else v
                            for k, v in data.items()})
    out = tmp_path / "bad.zarr"
    runner = CliRunner()
    r = runner.invoke(cli, ["prepare", "grab", str(root), "--mano", str(mano_dir), "--out", str(out),
                            "--workers", "0", "--quiet"])
    assert r.exit_code != 0
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and victim.name in lines[0] and "Traceback" not in r.output
    if field:
        assert field in lines[0]
    # with --skip-bad the file is skipped and listed, the rest is written
    r = runner.invoke(cli, ["prepare", "grab", str(root), "--mano", str(mano_dir), "--out", str(out),
                            "--workers", "0", "--quiet", "--skip-bad", "--overwrite"])
    assert r.exit_code == 0, r.output
    info = json.loads(runner.invoke(cli, ["inspect", str(out), "--json"]).output)
    assert [s["file"] for s in info["skipped"]] == [str(victim)]


def test_mano_that_is_not_mano(grab_root, tmp_path):
    bad = tmp_path / "MANO_RIGHT.pkl"
    bad.write_bytes(b"\x80\x02}q\x00.")  # an empty dict
    r = CliRunner().invoke(cli, ["prepare", "grab", str(grab_root), "--mano", str(bad), "--out",
                                 str(tmp_path / "x.zarr"), "--workers", "0", "--hands", "right"])
    assert r.exit_code != 0 and "MANO_RIGHT.pkl" in r.output and "v_template" in r.output
    assert not (tmp_path / "x.zarr").exists()


def test_a_store_deletion_killed_half_way_leaves_a_hoi_store(store, tmp_path, monkeypatch):
    """The old store a replacement deletes keeps its root zarr.json to the last, so a kill during
    the deletion leaves debris that is still provably hoi's: the next run removes it."""
    import shutil as sh

    import hoidata.outputs as outputs

    base = tmp_path / "k.zarr"
    old = tmp_path / "k.zarr.hoi-tmp-0123abcd-old"
    sh.copytree(store, old)
    calls = []
    real = sh.rmtree

    def killed_after_one(path, *a, **k):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the process dies here
        return real(path, *a, **k)

    monkeypatch.setattr(outputs.shutil, "rmtree", killed_after_one)
    with pytest.raises(KeyboardInterrupt):
        outputs.remove_store_folder(str(old))
    monkeypatch.setattr(outputs.shutil, "rmtree", real)
    assert old.is_dir() and (old / "zarr.json").is_file() and len(calls) == 2
    assert outputs.hoi_store_state(str(old)) == "hoi"
    outputs.remove_store_debris(str(base))
    assert not old.exists()
