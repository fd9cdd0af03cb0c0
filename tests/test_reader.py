"""The read API (hoidata.open_store) against plain zarr reads of the same store."""

from __future__ import annotations

import os
import shutil
import warnings

import numpy as np
import pytest
import zarr

from hoidata import Split, Store, open_store
from hoidata.errors import StoreError

M = np.array([-1.0, 1.0, 1.0])


@pytest.fixture(scope="module")
def plain(store):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return zarr.open_group(str(store), mode="r")


@pytest.fixture(scope="module")
def api(store):
    return open_store(store)


def _rows_of(plain, split, name, hand):
    g = plain[split]
    names = np.asarray([str(x) for x in g["sequences/name"][:]])
    hands = np.asarray([str(x) for x in g["sequences/hand"][:]])
    row = int(np.flatnonzero((names == name) & (hands == hand))[0])
    return row, np.flatnonzero(g["frame/sequence"][:] == row)


def _left(api, split="train"):
    return next(s for s in api[split].sequences if s[1] == "left")


def test_store_level_reads_match_zarr(api, plain):
    assert isinstance(api, Store)
    assert api.splits == [s for s in ("train", "val", "test") if s in plain]
    assert api.attrs == dict(plain.attrs["hoi"])
    assert api.objects == [str(n) for n in plain["objects/names"][:]]
    assert isinstance(api["test"], Split) and "test" in api and "nope" not in api
    np.testing.assert_array_equal(api.object_points, plain["objects/points"][:])


def test_object_meshes_are_the_ragged_rows(api, plain):
    vo, fo = plain["objects/mesh_vertex_offsets"][:], plain["objects/mesh_face_offsets"][:]
    name = api.objects[0]
    for mirrored in (False, True):
        o = api.object_entry(name, mirrored)
        assert bool(plain["objects/mirrored"][o]) == mirrored and str(plain["objects/names"][o]) == name
        mesh = api.object_mesh(name, mirrored=mirrored)
        np.testing.assert_array_equal(mesh.vertices, plain["objects/mesh_vertices"][vo[o]:vo[o + 1]].astype(np.float64))
        np.testing.assert_array_equal(mesh.faces, plain["objects/mesh_faces"][fo[o]:fo[o + 1]])
    plain_mesh, mirror = api.object_mesh(name), api.object_mesh(name, mirrored=True)
    np.testing.assert_array_equal(mirror.vertices, plain_mesh.vertices * M)  # x-negated, re-wound outward
    assert plain_mesh.volume > 0 and mirror.volume > 0
    with pytest.raises(StoreError, match="no object 'nope'"):
        api.object_mesh("nope")


def test_sequences_and_views(api, plain):
    for split in api.splits:
        g = plain[split]
        assert api[split].sequences == list(zip([str(x) for x in g["sequences/name"][:]],
                                                [str(x) for x in g["sequences/hand"][:]]))
        want = ["clean"] + [f"{k}/{n}" for k in ("perturbed", "predictions") if k in g for n in sorted(g[k].group_keys())]
        assert api[split].views == want


def test_sequence_dataset_matches_zarr(api, plain):
    split = "test"
    name, hand = api[split].sequences[0]
    ds = api[split].sequence(name, hand=hand)
    row, frames = _rows_of(plain, split, name, hand)
    g = plain[split]
    assert ds["verts"].dims == ("frame", "vertex", "xyz") and ds["joints"].dims == ("frame", "joint", "xyz")
    assert ds["object_points"].dims == ("point", "xyz")
    np.testing.assert_array_equal(ds["frame"].values, frames)
    np.testing.assert_array_equal(ds["verts"].values, g["hand/verts"][:][frames])
    np.testing.assert_array_equal(ds["joints"].values, g["hand/joints"][:][frames])
    np.testing.assert_array_equal(ds["closest_offset"].values, g["features/closest_offset"][:][frames])
    np.testing.assert_array_equal(ds["closest_index"].values, g["features/closest_index"][:][frames])
    np.testing.assert_array_equal(ds["object_rotation"].values, g["object/rotation"][:][frames])
    np.testing.assert_array_equal(ds["hand_pose"].values, g["hand/params/hand_pose"][:][frames])
    src = g["frame/source_frame"][:][frames]
    np.testing.assert_array_equal(ds["source_frame"].values, src)
    np.testing.assert_allclose(ds["time"].values, src / g["sequences/source_fps"][row])
    # clip of each frame: the clip whose [start, start + length) holds it
    cs, cl = g["clips/start"][:], g["clips/length"][:]
    clip = np.array([int(np.flatnonzero((cs <= f) & (f < cs + cl))[0]) for f in frames])
    np.testing.assert_array_equal(ds["clip"].values, clip)
    o = int(g["frame/object"][frames[0]])
    np.testing.assert_array_equal(ds["object_points"].values, plain["objects/points"][o])
    assert ds["verts"].attrs["units"] == "m" and ds.attrs["sequence"] == name and ds.attrs["hand"] == hand


def test_perturbed_view_of_a_sequence(store, tmp_path):
    from hoidata.perturb import Sigmas
    from pipelines.perturb import perturb_store

    copy = tmp_path / "grab.zarr"
    shutil.copytree(store, copy)
    perturb_store(copy, mode="balanced", sigmas=Sigmas(trans=0.01, rot=0.05, pose=0.3), splits=["test"], workers=0)
    split = open_store(copy)["test"]
    assert split.views == ["clean", "perturbed/balanced"]
    name, hand = split.sequences[-1]
    ds = split.sequence(name, hand=hand, view="perturbed/balanced")
    g = zarr.open_group(str(copy), mode="r")
    _, frames = _rows_of(g, "test", name, hand)
    np.testing.assert_array_equal(ds["verts"].values, g["test/perturbed/balanced/hand/verts"][:][frames])
    np.testing.assert_array_equal(ds["closest_offset"].values,
                                  g["test/perturbed/balanced/features/closest_offset"][:][frames])
    np.testing.assert_array_equal(ds["object_rotation"].values, g["test/object/rotation"][:][frames])
    assert split.view("perturbed/balanced").attrs["mode"] == "balanced"


def test_world_frame_unmirrors_left_hands(api, plain):
    split = "train"
    name, hand = _left(api, split)
    stored = api[split].sequence(name, hand=hand)
    world = api[split].sequence(name, hand=hand, world=True)
    _, frames = _rows_of(plain, split, name, hand)
    g = plain[split]
    np.testing.assert_array_equal(world["verts"].values, g["hand/verts"][:][frames] * M.astype(np.float32))
    np.testing.assert_array_equal(world["joints"].values, g["hand/joints"][:][frames] * M.astype(np.float32))
    # the posed object: the original entry posed in world == the mirror of the stored (mirrored) posed entry
    o = int(g["frame/object"][frames[0]])
    assert bool(plain["objects/mirrored"][o])
    P_m = plain["objects/points"][o].astype(np.float64)
    R, t = g["object/rotation"][:][frames].astype(np.float64), g["object/translation"][:][frames].astype(np.float64)
    posed_stored = np.einsum("pi,nij->npj", P_m, R) + t[:, None]
    P = world["object_points"].values.astype(np.float64)
    posed_world = np.einsum("pi,nij->npj", P, world["object_rotation"].values.astype(np.float64)) \
        + world["object_translation"].values.astype(np.float64)[:, None]
    np.testing.assert_allclose(posed_world, posed_stored * M, atol=1e-6)
    assert not api.group["objects/mirrored"][world.attrs["object_entry"]]
    # right hands are the same either way
    rname, rhand = next(s for s in api[split].sequences if s[1] == "right")
    a, b = api[split].sequence(rname, hand=rhand), api[split].sequence(rname, hand=rhand, world=True)
    np.testing.assert_array_equal(a["verts"].values, b["verts"].values)
    assert stored.attrs["hand"] == "left"


def test_world_left_hand_is_mano_left_of_the_source_parameters(api, plain, smplx_layers):
    """Independent: smplx's left MANO on the stored (never mirrored) parameters gives the world hand."""
    import torch

    split = "train"
    name, hand = _left(api, split)
    world = api[split].sequence(name, hand=hand, world=True)
    row, frames = _rows_of(plain, split, name, hand)
    g = plain[split]
    layer = smplx_layers["left"]
    k = frames[:4]
    layer.v_template = torch.tensor(g["sequences/v_template"][row], dtype=torch.float32)  # the subject's hand
    with torch.no_grad():
        out = layer(global_orient=torch.tensor(g["hand/params/global_orient"][:][k], dtype=torch.float32),
                    hand_pose=torch.tensor(g["hand/params/hand_pose"][:][k], dtype=torch.float32),
                    transl=torch.tensor(g["hand/params/transl"][:][k], dtype=torch.float32),
                    betas=torch.zeros(len(k), 10))
    np.testing.assert_allclose(world["verts"].values[:4], out.vertices.numpy(), atol=2e-5)


def test_to_xarray_dims_and_coords(api, plain):
    split = "test"
    ds = api[split].to_xarray()
    g = plain[split]
    n = g["frame/source_frame"].shape[0]
    assert ds.sizes["frame"] == n and ds["verts"].dims == ("frame", "vertex", "xyz")
    names = np.asarray([str(x) for x in g["sequences/name"][:]])
    np.testing.assert_array_equal(ds["sequence"].values, names[g["frame/sequence"][:]])
    np.testing.assert_array_equal(ds["is_left"].values, g["frame/is_left"][:])
    np.testing.assert_array_equal(ds["verts"][5:9].values, g["hand/verts"][5:9])
    assert hasattr(ds["verts"].data, "dask")  # lazy
    name, hand = api[split].sequences[1]
    sub = ds.where((ds.sequence == name) & (ds.hand == hand), drop=True)
    np.testing.assert_allclose(sub["verts"].values, api[split].sequence(name, hand=hand)["verts"].values)


def test_windows_are_a_torch_dataset_for_a_dataloader_with_workers(api, plain):
    import torch

    ds = api["train"].windows(view="clean")
    assert isinstance(ds, torch.utils.data.Dataset)
    loader = torch.utils.data.DataLoader(ds, batch_size=3, num_workers=2, shuffle=False)
    batch = next(iter(loader))
    starts = plain["train/windows/start"][:3]
    T = int(plain["train/windows/start"].attrs["length"])
    gt = plain["train/hand/verts"][:]
    for i, s in enumerate(starts):
        np.testing.assert_array_equal(batch["verts_gt"][i].numpy(), gt[s:s + T])
    # the object centre fed to the model: the mean of the object's samples, posed
    s = int(starts[0])
    o = int(plain["train/frame/object"][s])
    c = plain["objects/points"][o].astype(np.float64).mean(axis=0)
    R, t = plain["train/object/rotation"][s:s + T].astype(np.float64), plain["train/object/translation"][s:s + T]
    np.testing.assert_allclose(batch["object_centre"][0].numpy(), np.einsum("i,nij->nj", c, R) + t, atol=1e-5)
    np.testing.assert_allclose(api["train"].object_centres(slice(s, s + T)), np.einsum("i,nij->nj", c, R) + t,
                               atol=1e-9)


def test_object_frame_verts_pose_back_onto_the_stored_hand(api, plain):
    world = plain["test/hand/verts"][:].astype(np.float64)
    R = plain["test/object/rotation"][:].astype(np.float64)
    t = plain["test/object/translation"][:].astype(np.float64)
    local = api["test"].object_frame_verts()
    assert local.shape == world.shape and local.dtype == np.float64
    # float32 rotations are orthonormal to ~1e-7: 0.1 micrometre
    np.testing.assert_allclose(np.einsum("fvi,fij->fvj", local, R) + t[:, None], world, atol=1e-7)
    idx = np.array([5, 2, 40])
    np.testing.assert_array_equal(api["test"].object_frame_verts("clean", idx), local[idx])


def test_mano_layer_and_regressor(api, plain, smplx_layers):
    split = api["train"]
    reg = split.joint_regressor()
    assert reg.shape == (16, 778)
    # the model's own regressor (the generator's arrays, not our loader): rest joints J = R @ v_template
    from hoidata.synth.hand_model import build_hand_arrays

    arrays = build_hand_arrays("right", seed=0)
    np.testing.assert_allclose(reg, np.asarray(arrays["J_regressor"].todense()), atol=1e-7)
    np.testing.assert_allclose(reg @ arrays["v_template"], arrays["J"], atol=1e-6)
    layer = split.mano_layer("right")
    assert split.mano_layer("right") is layer  # built once
    assert layer.pose_dim == plain["train/hand/params/hand_pose"].shape[1]
    np.testing.assert_array_equal(api.hand_faces, smplx_layers["right"].faces.astype(np.int64))


def test_row_errors_name_the_choices(api):
    split = api["test"]
    with pytest.raises(StoreError, match="no sequence 'nope'.*--sequences"):
        split.frames("nope")
    name, hand = split.sequences[0]
    with pytest.raises(StoreError, match=f"no {'left' if hand == 'right' else 'right'} hand"):
        split.frames(name, "left" if hand == "right" else "right")


def test_a_name_with_both_hands_needs_the_hand(two_hands):
    path, split, name, rows, _ = two_hands
    two = open_store(path)[split]
    with pytest.raises(StoreError, match="has hands .*choose one"):
        two.frames(name)
    g = zarr.open_group(str(path), mode="r")
    seq = g[f"{split}/frame/sequence"][:]
    for hand, row in rows.items():
        np.testing.assert_array_equal(two.frames(name, hand), np.flatnonzero(seq == row))


def test_open_store_refuses_what_open_group_refuses(api, store, tmp_path):
    (tmp_path / "notastore").mkdir()
    with pytest.raises(StoreError, match="not a Zarr store|not a hoi store"):
        open_store(tmp_path / "notastore")
    copy = tmp_path / "incomplete.zarr"
    shutil.copytree(store, copy)
    g = zarr.open_group(str(copy), mode="r+")
    g.attrs["hoi"] = {**dict(g.attrs["hoi"]), "complete": False}
    with pytest.raises(StoreError, match="hoi.complete.*incomplete"):
        open_store(copy)
    with pytest.raises(StoreError, match="view 'perturbed/none': does not exist in split 'test'"):
        api["test"].view("perturbed/none")
    with pytest.raises(StoreError, match="split 'nope': not in this store"):
        api["nope"]


def _memory_copy(store, name: str) -> str:
    import fsspec

    fs = fsspec.filesystem("memory")
    for dirpath, _, files in os.walk(store):
        for f in files:
            rel = os.path.relpath(os.path.join(dirpath, f), store)
            with open(os.path.join(dirpath, f), "rb") as fh:
                fs.pipe(f"/{name}/{rel}", fh.read())
    return f"memory://{name}"


def test_a_store_at_an_fsspec_url(api, store):
    url = _memory_copy(store, "hoi-test-url.zarr")
    remote = open_store(url)
    assert remote.splits == api.splits and remote.objects == api.objects
    name, hand = api["test"].sequences[0]
    a, b = api["test"].sequence(name, hand=hand), remote["test"].sequence(name, hand=hand)
    np.testing.assert_array_equal(a["verts"].values, b["verts"].values)
    np.testing.assert_array_equal(remote.object_mesh(0).vertices, api.object_mesh(0).vertices)
    batch = remote["train"].windows(view="clean")[0]
    np.testing.assert_array_equal(batch["verts_gt"], api["train"].windows(view="clean")[0]["verts_gt"])
    # the commands that read accept what open_store accepts
    from click.testing import CliRunner

    from cli import cli

    r = CliRunner().invoke(cli, ["inspect", url])
    assert r.exit_code == 0, r.output
    assert "test" in r.output
    r = CliRunner().invoke(cli, ["validate", url, "--sample", "4"])
    assert r.exit_code == 0 and "valid" in r.output, r.output
    r = CliRunner().invoke(cli, ["inspect", "memory://no-such-store.zarr"])
    assert r.exit_code != 0 and "error: memory://no-such-store.zarr" in r.output


def test_training_reads_a_store_at_an_fsspec_url(store, tmp_path):
    from click.testing import CliRunner

    from cli import cli

    url = _memory_copy(store, "hoi-test-train.zarr")
    r = CliRunner().invoke(cli, ["train", url, "--view", "clean", "--out", str(tmp_path / "run"), "--preset", "tiny",
                                 "--steps", "2", "--batch-size", "2", "--val-every", "2", "--quiet"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "best.pt").exists()


def test_a_left_only_store_has_faces_and_regressor(grab_root, mano_dir, tmp_path, smplx_layers):
    """A store prepared with left hands only records the left MANO file alone; the triangles and
    the joint regressor (shared by both sides) come from it."""
    from pipelines.prepare import PrepareParams, prepare_grab
    from hoidata.synth.hand_model import build_hand_arrays

    out = tmp_path / "left.zarr"
    prepare_grab(grab_root, mano_dir, out, params=PrepareParams(hands="left"), workers=0)
    left = open_store(out)
    assert list(left.mano_paths) == ["left"]
    np.testing.assert_array_equal(left.hand_faces, smplx_layers["right"].faces.astype(np.int64))
    arrays = build_hand_arrays("left", seed=0)
    np.testing.assert_allclose(left.joint_regressor, np.asarray(arrays["J_regressor"].todense()), atol=1e-7)
