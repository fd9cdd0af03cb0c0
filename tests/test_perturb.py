"""`hoi perturb`: noise statistics, determinism across partitions, resume, and MANO consistency."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import zarr
from click.testing import CliRunner

from cli import cli
from hoidata.errors import StoreError
from hoidata.perturb import Sigmas, frame_normals, mode_sigmas
from hoidata.validate import validate_store
from pipelines.ledger import inject_failure
from pipelines.perturb import perturb_store

from helpers import raw_sequence, smplx_forward, tree_digest


@pytest.fixture(scope="module")
def pstore(store, tmp_path_factory):
    """A copy of the session store with a balanced view and a translation view."""
    out = tmp_path_factory.mktemp("perturbed") / "p.zarr"
    shutil.copytree(store, out)
    perturb_store(out, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    perturb_store(out, mode="translation", sigmas=mode_sigmas("translation"), seed=0, workers=0)
    return out


def _view_digest(store_path, view):
    return {k: v for k, v in tree_digest(store_path).items() if f"/{view}/" in f"/{k}"}


def test_translation_noise_gives_sigma_sqrt_8_over_pi(pstore):
    """|N(0, s^2 I_3)| has mean s*sqrt(8/pi) (16.0 mm at 1 cm), whatever the data."""
    g = zarr.open_group(str(pstore), mode="r")
    d = np.concatenate([np.linalg.norm(g[s]["perturbed/translation/hand/joints"][:] - g[s]["hand/joints"][:], axis=-1)
                        .mean(axis=1) for s in ("train", "val", "test")]) * 1000
    expected = 10 * np.sqrt(8 / np.pi)
    se = 10 * np.sqrt(3 - 8 / np.pi) / np.sqrt(len(d))  # standard error of the mean of a chi(3) * sigma
    assert abs(d.mean() - expected) < 4 * se, (d.mean(), expected, se)
    # and every joint moved by the same vector (translation only)
    a = g["train"]["perturbed/translation/hand/joints"][:]
    b = g["train"]["hand/joints"][:]
    np.testing.assert_allclose((a - b).std(axis=1), 0, atol=2e-6)


def test_noise_depends_only_on_seed_split_and_frame():
    a = frame_normals(3, "test", 0, 1000, 30)
    b = np.concatenate([frame_normals(3, "test", s, min(1000, s + 77), 30) for s in range(0, 1000, 77)])
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(frame_normals(3, "train", 0, 10, 30), frame_normals(3, "test", 0, 10, 30))
    assert not np.array_equal(frame_normals(4, "test", 0, 10, 30), a[:10])


def test_same_view_for_any_partition_and_workers(pstore, tmp_path):
    other = tmp_path / "q.zarr"
    shutil.copytree(pstore, other)
    perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=2, block_chunks=1,
                  overwrite=True)
    assert _view_digest(other, "perturbed/balanced") == _view_digest(pstore, "perturbed/balanced")


def test_mano_override_reaches_the_workers(pstore, mano_dir, tmp_path):
    """With the MANO files recorded at prepare time gone, ``mano=`` (``--mano``) is what the
    dask workers build their layers from: the same view as with the recorded files; without
    it, or with another model, a one-line error before any view is begun."""
    from hoidata import store as st
    from hoidata.errors import InputError

    other = tmp_path / "m.zarr"
    shutil.copytree(pstore, other)
    g = zarr.open_group(str(other), mode="r+", use_consolidated=False)
    attrs = dict(g.attrs["hoi"])
    attrs["mano_paths"] = {side: str(tmp_path / "gone" / f"MANO_{side.upper()}.pkl") for side in attrs["mano"]}
    g.attrs["hoi"] = attrs
    st.consolidate(other)
    moved = tmp_path / "mano-moved"
    shutil.copytree(mano_dir, moved)
    with pytest.raises(StoreError, match="pass --mano"):
        perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, name="b2", workers=0)
    assert "perturbed/b2" not in zarr.open_group(str(other), mode="r")["test"]
    wrong = tmp_path / "mano-wrong"
    wrong.mkdir()
    for f in moved.iterdir():  # the left file as both sides: a model the store was not prepared with
        shutil.copy(moved / "MANO_LEFT.pkl", wrong / f.name)
    with pytest.raises(InputError, match="sha256"):
        perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, name="b2", mano=wrong,
                      workers=0)
    assert "perturbed/b2" not in zarr.open_group(str(other), mode="r")["test"]
    perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, name="b2", mano=moved, workers=2,
                  block_chunks=1)
    a = {k.replace("perturbed/b2", "perturbed/balanced"): v for k, v in _view_digest(other, "perturbed/b2").items()}
    assert len(a) > 0 and a == _view_digest(pstore, "perturbed/balanced")


def test_resume_after_a_crash(pstore, store, tmp_path):
    other = tmp_path / "r.zarr"
    shutil.copytree(store, other)
    with inject_failure(after=1), pytest.raises(RuntimeError, match="injected"):
        perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0, block_chunks=1)
    with pytest.raises(StoreError, match="incomplete"):
        perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0)
    perturb_store(other, mode="balanced", sigmas=mode_sigmas("balanced"), seed=0, workers=0, block_chunks=1,
                  resume=True)
    assert _view_digest(other, "perturbed/balanced") == _view_digest(pstore, "perturbed/balanced")


def test_existing_view_is_kept_without_overwrite(pstore):
    before = _view_digest(pstore, "perturbed/balanced")
    r = CliRunner().invoke(cli, ["perturb", str(pstore), "--mode", "balanced", "--workers", "0", "--quiet"])
    assert r.exit_code != 0 and "--overwrite" in r.output
    assert _view_digest(pstore, "perturbed/balanced") == before


def test_view_equals_smplx_on_its_noisy_parameters(pstore, grab_root, smplx_layers):
    g = zarr.open_group(str(pstore), mode="r")
    sg = g["test"]
    vg = sg["perturbed/balanced"]
    for hand in ("right", "left"):
        rows = np.flatnonzero(sg["sequences/hand"][:] == hand)
        if not len(rows):
            continue
        row = rows[0]
        frames = np.flatnonzero(sg["frame/sequence"][:] == row)[::5]
        raw = raw_sequence(grab_root, sg["sequences/name"][row])
        key = "rhand" if hand == "right" else "lhand"
        go = vg["hand/params/global_orient"].get_orthogonal_selection((frames,))
        hp = vg["hand/params/hand_pose"].get_orthogonal_selection((frames,))
        tr = vg["hand/params/transl"].get_orthogonal_selection((frames,))
        v, _ = smplx_forward(smplx_layers[hand], grab_root / raw[key]["vtemp"], go, hp, tr)
        if hand == "left":
            v = v * [-1, 1, 1]
        np.testing.assert_allclose(vg["hand/verts"].get_orthogonal_selection((frames,)), v, atol=2e-5)
        # the noise itself: rot/pose/trans deviations have the stated sigmas' scale
        clean_hp = sg["hand/params/hand_pose"].get_orthogonal_selection((frames,))
        assert 0.15 < np.std(hp - clean_hp) < 0.45


def test_pose_mode_leaves_translation_alone(store, tmp_path):
    other = tmp_path / "pose.zarr"
    shutil.copytree(store, other)
    r = CliRunner().invoke(cli, ["perturb", str(other), "--mode", "pose", "--sigma-pose", "0.5", "--name", "pose-0.5",
                                 "--splits", "test", "--workers", "0", "--quiet"])
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(other), mode="r")
    vg = g["test/perturbed/pose-0.5"]
    assert vg.attrs["sigmas"] == {"trans": 0.0, "rot": 0.0, "pose": 0.5} and vg.attrs["complete"]
    np.testing.assert_array_equal(vg["hand/params/transl"][:], g["test/hand/params/transl"][:])
    np.testing.assert_array_equal(vg["hand/params/global_orient"][:], g["test/hand/params/global_orient"][:])
    assert "perturbed" not in g["train"]


def test_perturbed_store_validates(pstore):
    assert validate_store(pstore) == []


def test_unknown_split_and_bad_name(pstore):
    with pytest.raises(StoreError, match="split 'nope'"):
        perturb_store(pstore, mode="pose", sigmas=Sigmas(pose=0.3), splits=["nope"], workers=0)
    with pytest.raises(StoreError, match="--name"):
        perturb_store(pstore, mode="pose", sigmas=Sigmas(pose=0.3), name="../x", workers=0)


def test_alternative_anchors(pstore):
    r = CliRunner().invoke(cli, ["features", str(pstore), "--view", "perturbed/balanced", "--anchor", "bbox-corners",
                                 "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(cli, ["features", str(pstore), "--view", "perturbed/balanced", "--anchor", "object-center",
                                 "--splits", "test", "--quiet"])
    assert r.exit_code == 0, r.output
    g = zarr.open_group(str(pstore), mode="r")
    sg = g["test"]
    vg = sg["perturbed/balanced"]
    f = sg["hand/verts"].shape[0] // 3
    o = int(sg["frame/object"][f])
    pts = g["objects/points"][o].astype(np.float64)
    R, t = sg["object/rotation"][f].astype(np.float64), sg["object/translation"][f].astype(np.float64)
    h = vg["hand/verts"][f].astype(np.float64)
    centre = pts.mean(axis=0) @ R + t
    np.testing.assert_allclose(vg["features/object_center_offset"][f], centre - h, atol=1e-6)
    corners = np.array([[x, y, z] for x in (pts[:, 0].min(), pts[:, 0].max()) for y in (pts[:, 1].min(), pts[:, 1].max())
                        for z in (pts[:, 2].min(), pts[:, 2].max())]) @ R + t
    got = vg["features/bbox_corners_offset"][f].reshape(778, 8, 3)
    np.testing.assert_allclose(got, corners[None] - h[:, None], atol=1e-6)
    assert tuple(vg["features/bbox_corners_offset"].metadata.dimension_names) == ("frame", "vertex", "anchor_xyz")
